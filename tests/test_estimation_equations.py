"""Thesis ch. 5 equations (fishtrack_jax.estimation) against independent numpy float64 code."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fishtrack.core.config import FusionConfig
from fishtrack_jax import estimation as E
import importlib

hl = importlib.import_module("fishtrack_jax.estimation.hold_last")

FOCAL = 277.128  # 320 px, 60° horizontal view
CX, CY = 159.5, 119.5


def test_region_centroid_matches_numpy_and_is_not_u_squared():
    rng = np.random.default_rng(0)
    mask = rng.uniform(size=(3, 40, 56)) ** 4  # soft weights
    mask[1] = 0.0
    mask[2] = 0.0
    mask[2, 10:14, 30:41] = 1.0
    c = E.region_centroid(jnp.asarray(mask, jnp.float32))
    vv, uu = np.mgrid[0:40, 0:56].astype(np.float64)
    for b in (0, 2):
        a = mask[b].sum()
        np.testing.assert_allclose(np.asarray(c.xy[b]), [(uu * mask[b]).sum() / a, (vv * mask[b]).sum() / a],
                                   rtol=1e-5)
        np.testing.assert_allclose(float(c.weight[b]), a, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(c.xy[2]), [35.0, 11.5], atol=1e-5)  # box centre
    assert not bool(c.valid[1]) and np.all(np.isfinite(np.asarray(c.xy)))
    g = jax.grad(lambda m: E.region_centroid(m).xy[0, 0])(jnp.asarray(mask, jnp.float32))
    assert np.all(np.isfinite(np.asarray(g)))
    cb = E.region_centroid(jnp.asarray(mask > 0.5))
    assert cb.xy.dtype == jnp.float32


def test_keypoint_centroid_weighted():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 300, size=(2, 9, 2))
    valid = rng.uniform(size=(2, 9)) > 0.4
    valid[1] = False
    w = rng.uniform(0.1, 1, size=(2, 9))
    c = E.keypoint_centroid(jnp.asarray(xy), jnp.asarray(valid), jnp.asarray(w))
    ww = w[0] * valid[0]
    np.testing.assert_allclose(np.asarray(c.xy[0]), (xy[0] * ww[:, None]).sum(0) / ww.sum(), rtol=1e-5)
    assert bool(c.valid[0]) and not bool(c.valid[1])


def test_image_frame_eq_5_5_round_trip():
    uv = np.array([[0.0, 0.0], [319.0, 239.0], [100.25, 30.5]])
    cx, cy = E.image_centre(320, 240)
    assert (cx, cy) == ((320 - 1) / 2, (240 - 1) / 2)
    xy = np.asarray(E.to_image_frame(jnp.asarray(uv), cx, cy))
    np.testing.assert_allclose(xy, np.stack([uv[:, 0] - cx, -(uv[:, 1] - cy)], 1))
    np.testing.assert_allclose(np.asarray(E.from_image_frame(jnp.asarray(xy), cx, cy)), uv, atol=1e-4)


def test_camera_eq_5_9_axes_and_slant_range():
    rng = np.random.default_rng(2)
    p = np.stack([rng.uniform(0.5, 3, 50), rng.uniform(-1, 1, 50), rng.uniform(-0.5, 0.5, 50)], 1)
    uv = np.stack([CX + FOCAL * p[:, 1] / p[:, 0], CY + FOCAL * p[:, 2] / p[:, 0]], 1)
    xy_i = E.to_image_frame(jnp.asarray(uv, jnp.float32), CX, CY)
    # Plane distance (the thesis's D = X): Y = x_i/d·D (lateral), Z = −y_i/d·D (down).
    y, z = E.offsets_from_plane_distance(xy_i, jnp.asarray(p[:, 0], jnp.float32), FOCAL)
    np.testing.assert_allclose(np.asarray(y), p[:, 1], atol=2e-5)
    np.testing.assert_allclose(np.asarray(z), p[:, 2], atol=2e-5)
    # Exact pinhole with the Euclidean range.
    q = E.point_from_slant_range(xy_i, jnp.asarray(np.linalg.norm(p, axis=1), jnp.float32), FOCAL)
    np.testing.assert_allclose(np.asarray(q), p, atol=3e-5)
    np.testing.assert_allclose(np.asarray(E.bearing_from_optical_axis(xy_i, FOCAL)),
                               np.arctan2(p[:, 1], p[:, 0]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(E.elevation_from_optical_axis(xy_i, FOCAL)),
                               np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])), atol=1e-6)
    np.testing.assert_allclose(np.asarray(E.project(jnp.asarray(p, jnp.float32), FOCAL, CX, CY)), uv, rtol=1e-5)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the numpy reference divides by s = 0
def test_feature_scaling_eq_5_10_to_5_12():
    l = np.array([20.0, 35.0, 12.0, np.nan, 15.0])
    s = np.array([1.6, 2.5, np.nan, 2.0, 0.0])
    cfg = FusionConfig()
    m = E.monocular_range(jnp.asarray(l), jnp.asarray(s), FOCAL, tail_sd_px=cfg.tail_length_sd_px,
                          width_sd_px=cfg.body_line_width_sd_px)
    d_t = FOCAL * 0.09 / l
    d_b = FOCAL * 0.007 / s
    v_t = d_t ** 2 * (0.5e-4 / 0.09 ** 2 + 1.0 / l ** 2)
    v_b = d_b ** 2 * (0.05e-4 / 0.007 ** 2 + 0.25 ** 2 / s ** 2)
    k = v_t / (v_t + v_b)
    both = np.array([True, True, False, False, False])
    np.testing.assert_allclose(np.asarray(m.range_m)[both], (d_t + k * (d_b - d_t))[both], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(m.var_m2)[both], (v_t * v_b / (v_t + v_b))[both], rtol=1e-5)
    pix = (1 - k) ** 2 * d_t ** 2 * 1.0 / l ** 2 + k ** 2 * d_b ** 2 * 0.25 ** 2 / s ** 2
    np.testing.assert_allclose(np.asarray(m.var_pixel_m2)[both], pix[both], rtol=1e-5)
    # Only one feature: that feature's range (Fig. 5.8's note); none: invalid.
    np.testing.assert_allclose(float(m.range_m[2]), d_t[2], rtol=1e-5)
    np.testing.assert_allclose(float(m.var_m2[2]), v_t[2], rtol=1e-5)
    np.testing.assert_allclose(float(m.range_m[3]), d_b[3], rtol=1e-5)
    np.testing.assert_allclose(float(m.range_m[4]), d_t[4], rtol=1e-5)
    assert np.asarray(m.valid).tolist() == [True, True, True, True, True]
    none = E.monocular_range(jnp.asarray([np.nan]), jnp.asarray([0.0]), FOCAL)
    assert not bool(none.valid[0]) and np.isfinite(float(none.range_m[0]))
    g = jax.grad(lambda a: E.monocular_range(a, jnp.asarray(s), FOCAL).range_m.sum())(jnp.asarray(l))
    assert np.all(np.isfinite(np.asarray(g)))


def test_propagation_eq_5_13_against_monte_carlo():
    # (u, v, D) → (X, Y, Z, ψ) with thesis-sized errors: 2 px, a 10 % monocular range.
    m = np.array([230.0, 60.0, 1.3])
    c = np.diag([2.0 ** 2, 2.0 ** 2, 0.13 ** 2])
    c[0, 2] = c[2, 0] = 0.3 * 2.0 * 0.13  # a correlated case
    for slant in (False, True):
        state, sigma = E.camera_state(jnp.asarray(m[None, :2]), jnp.asarray(m[None, 2]), jnp.asarray(c[None]),
                                      FOCAL, CX, CY, slant=slant)
        rng = np.random.default_rng(3)
        s = rng.multivariate_normal(m, c, size=100_000)
        xi, yi, d = s[:, 0] - CX, -(s[:, 1] - CY), s[:, 2]
        if slant:
            n = np.sqrt(FOCAL ** 2 + xi ** 2 + yi ** 2)
            out = np.stack([d * FOCAL / n, d * xi / n, -d * yi / n, np.arctan2(xi, FOCAL)], 1)
        else:
            out = np.stack([d, xi / FOCAL * d, -yi / FOCAL * d, np.arctan2(xi, FOCAL)], 1)
        mc = np.cov(out.T)
        sig = np.asarray(sigma[0], np.float64)
        np.testing.assert_allclose(np.sqrt(np.diag(sig)), np.sqrt(np.diag(mc)), rtol=0.05)
        corr = lambda a: a / np.sqrt(np.outer(np.diag(a), np.diag(a)))  # noqa: E731
        np.testing.assert_allclose(corr(sig), corr(mc), atol=0.05)


def test_rotation_and_frames_eq_5_14():
    rpy = (0.1, -0.2, 0.3)
    r = np.asarray(E.rotation_from_rpy(*rpy), np.float64)
    ref = Rotation.from_euler("ZYX", [rpy[2], rpy[1], rpy[0]]).as_matrix()
    np.testing.assert_allclose(r, ref, atol=1e-6)
    m = E.mounting((0.2, 0.01, 0.05), rpy)
    p = jnp.asarray([[1.0, 0.3, -0.2], [2.0, -0.1, 0.4]])
    pb = np.asarray(E.sensor_to_body(p, m))
    np.testing.assert_allclose(pb, np.asarray(p) @ ref.T + np.array([0.2, 0.01, 0.05]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(E.body_to_sensor(jnp.asarray(pb), m)), np.asarray(p), atol=1e-5)
    g = E.make_geometry(FOCAL, CX, CY)  # defaults: eq. 5.14, P_b = T + P_i
    np.testing.assert_allclose(np.asarray(g.camera.T), [0.20, 0.0, 0.05], atol=1e-7)
    np.testing.assert_allclose(np.asarray(g.sonar.T), [0.15, 0.0, -0.10], atol=1e-7)
    np.testing.assert_allclose(np.asarray(g.camera.R), np.eye(3), atol=1e-7)


@pytest.mark.parametrize("dof", [1, 2, 3])
def test_chi2_gate_quantile(dof):
    for p in (0.9, 0.99, 0.999):
        assert abs(E.chi2_quantile(p, dof) - chi2.ppf(p, dof)) < 1e-9 * max(1, chi2.ppf(p, dof))


@pytest.mark.parametrize("tau", [None, 4.0, 0.5])
@pytest.mark.parametrize("dt", [1 / 30, 0.5, 4.0])
def test_motion_model_discretisation_van_loan(tau, dt):
    # Van Loan: expm of [[-A, G Gᵀ q], [0, Aᵀ]] Δt gives F and Q of dx = A x dt + G dW.
    with jax.enable_x64(True):
        q = 0.02
        beta = 0.0 if tau is None else 1.0 / tau
        a = np.array([[0.0, 1.0], [0.0, -beta]])
        gq = np.array([[0.0, 0.0], [0.0, q]])
        big = expm(np.block([[-a, gq], [np.zeros((2, 2)), a.T]]) * dt)
        f = big[2:, 2:].T
        qd = f @ big[:2, 2:]
        F = np.asarray(E.cv_transition(jnp.asarray(dt, jnp.float64), tau))
        Q = np.asarray(E.cv_process_noise(jnp.asarray(dt, jnp.float64), q, tau))
        np.testing.assert_allclose(F[[0, 3]][:, [0, 3]], f, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(Q[[0, 3]][:, [0, 3]], qd, rtol=1e-6, atol=1e-14)
    # float32 near the series switch stays accurate
    Q32 = np.asarray(E.cv_process_noise(jnp.asarray(dt, jnp.float32), q, tau), np.float64)
    np.testing.assert_allclose(Q32[[0, 3]][:, [0, 3]], qd, rtol=2e-3)


def test_hold_last_ray_meets_sonar_sphere():
    g = E.make_geometry(FOCAL, CX, CY)
    p_b = np.array([1.4, 0.25, 0.12])
    pc = p_b - np.array([0.20, 0.0, 0.05])
    uv = np.array([CX + FOCAL * pc[1] / pc[0], CY + FOCAL * pc[2] / pc[0]])
    rho = np.linalg.norm(p_b - np.array([0.15, 0.0, -0.10]))
    out = np.asarray(hl._from_sonar(jnp.asarray([uv[0], uv[1], rho], jnp.float32), g))
    np.testing.assert_allclose(out[:3], p_b, atol=1e-5)
    np.testing.assert_allclose(out[3:], [np.linalg.norm(pc), np.arctan2(pc[1], pc[0]), pc[2]], atol=1e-5)
