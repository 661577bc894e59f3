"""The outlier-robust video update (two-component on-fish / off-fish mixture,
``FusionConfig.video_outlier_model``) and the heading-dependent image anchor
(``FusionConfig.video_heading_anchor``), issue 12.

References: one update step against a float64 numpy mixture written here from the equations
(Gaussian sum of two Kalman updates, moment-matched); simulated dives with exact truth and a
known outlier fraction (``simulate_dive(outlier_prob=...)``); the anchor against a float64
numpy projection of the fish's two ends and the README's (L/4)·sin δ / Z approximation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig

E = pytest.importorskip("fishtrack_jax.estimation")
jax = pytest.importorskip("jax")
jnp = pytest.importorskip("jax.numpy")
cf = pytest.importorskip("benchmarks.calibrate_fusion")

EPS, SD_RATIO = 0.3, 5.0       # the simulated outlier fraction and sd ratio
PIXEL_SD, OUTLIER_SD = 2.0, 10.0


def _linear_h(x, kind, g):
    # a linear camera: u = 100 x0 + 3 x1, v = 100 x2 (the filter's Jacobian is then exact)
    return jnp.stack([100.0 * x[0] + 3.0 * x[1], 100.0 * x[2], jnp.zeros((), x.dtype)])


def _one_row_stream(z, r_diag):
    return E.MeasurementStream(times=jnp.zeros(1), kind=jnp.asarray([E.KIND_CAMERA], jnp.int32),
                               z=jnp.asarray([[z[0], z[1], 0.0]], jnp.float32),
                               R=jnp.asarray([np.diag([r_diag[0], r_diag[1], 0.0])], jnp.float32),
                               valid=jnp.asarray([True]), frame=jnp.asarray([0], jnp.int32),
                               contact=jnp.asarray([-1], jnp.int32))


def _numpy_mixture(x, P, z, R, H, eps, ratio):
    # float64: the two components' Kalman updates, weighted by their posterior probabilities
    y = z - H @ x
    comps = []
    for w_prior, Rk in ((1 - eps, R), (eps, ratio * R)):
        S = H @ P @ H.T + Rk
        K = P @ H.T @ np.linalg.inv(S)
        ll = -0.5 * (y @ np.linalg.solve(S, y) + np.log(np.linalg.det(S)) + 2 * np.log(2 * np.pi))
        comps.append((w_prior * np.exp(ll), x + K @ y, (np.eye(len(x)) - K @ H) @ P))
    total = comps[0][0] + comps[1][0]
    xm = sum(w * xk for w, xk, _ in comps) / total
    Pm = sum(w * (Pk + np.outer(xk - xm, xk - xm)) for w, xk, Pk in comps) / total
    return xm, Pm, math.log(total), comps[1][0] / total


@pytest.mark.parametrize("z", [(2.0, 1.0), (30.0, -25.0)])  # near the prediction / far off
def test_one_mixture_step_equals_float64_numpy(z):
    rng = np.random.default_rng(3)
    x0 = np.array([0.01, 0.02, -0.01, 0.1, 0.0, 0.05, 0.0])
    A = rng.normal(size=(7, 7)) * 0.005
    P0 = A @ A.T + np.diag([1e-4, 2e-4, 1e-4, 0.05, 0.05, 0.05, 0.01])  # the pixel prediction ±1-2 px
    r = (4.0, 9.0)
    params = E.params_from_config(FusionConfig(video_outlier_prob=0.2, video_outlier_sd_ratio=6.0))
    g = E.make_geometry(300.0, 160.0, 120.0)
    out = E.ekf_filter(_one_row_stream(z, r), g, params, jnp.asarray(x0, jnp.float32),
                       jnp.asarray(P0, jnp.float32), use_gate=False, measure_fn=_linear_h, model="cv",
                       video_outliers=True)
    H = np.zeros((2, 7))
    H[0, 0], H[0, 1], H[1, 2] = 100.0, 3.0, 100.0
    xm, Pm, ll, w_off = _numpy_mixture(x0, P0, np.asarray(z), np.diag(r), H, 0.2, 36.0)
    np.testing.assert_allclose(np.asarray(out.x[0]), xm, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.P[0]), Pm, rtol=1e-3, atol=1e-7)
    assert float(out.loglik[0]) == pytest.approx(ll, rel=1e-5, abs=1e-4)
    # the far row is taken for an off-fish one, the near row for an on-fish one
    assert (w_off > 0.99) if abs(z[0]) > 10 else (w_off < 0.5)
    # without the mixture the update is the plain Kalman one (the on-fish component alone)
    plain = E.ekf_filter(_one_row_stream(z, r), g, params, jnp.asarray(x0, jnp.float32),
                         jnp.asarray(P0, jnp.float32), use_gate=False, measure_fn=_linear_h, model="cv")
    xp, Pp, _, _ = _numpy_mixture(x0, P0, np.asarray(z), np.diag(r), H, 0.0, 36.0)
    np.testing.assert_allclose(np.asarray(plain.x[0]), xp, rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def outlier_dives():
    # 20 s at 30 Hz, 30 % of the frames with a 10 px error instead of 2 px (exact truth)
    return [cf.from_simulated(f"out{k}", E.simulate_dive(20.0, seed=k, mono="white", pixel_sd=(PIXEL_SD,) * 2,
                                                         outlier_prob=EPS, outlier_sd_px=OUTLIER_SD))
            for k in (1, 2)]


def _pooled(dives, cfg):
    return cf.pooled([cf.score(d, cfg) for d in dives])


def test_the_simulated_outliers_are_the_asked_fraction():
    d = E.simulate_dive(20.0, seed=1, outlier_prob=EPS, outlier_sd_px=OUTLIER_SD)
    hit = d.truth_video_outlier[d.video_valid]
    assert abs(hit.mean() - EPS) < 0.05
    err = d.video_xy[d.video_valid] - d.truth_uv[d.video_valid]
    assert np.std(err[hit]) == pytest.approx(OUTLIER_SD, rel=0.15)
    assert np.std(err[~hit]) == pytest.approx(PIXEL_SD, rel=0.15)


def test_mixture_covers_where_the_white_model_does_not(outlier_dives):
    white = FusionConfig(pixel_sd_u_px=PIXEL_SD, pixel_sd_v_px=PIXEL_SD)
    rms = math.sqrt((1 - EPS) * PIXEL_SD ** 2 + EPS * OUTLIER_SD ** 2)
    white_rms = dataclasses.replace(white, pixel_sd_u_px=rms, pixel_sd_v_px=rms)
    mixture = dataclasses.replace(white, video_outlier_model=True, video_outlier_prob=EPS,
                                  video_outlier_sd_ratio=SD_RATIO)
    got = {name: _pooled(outlier_dives, c) for name, c in
           (("white", white), ("white_rms", white_rms), ("mixture", mixture))}
    cov = {n: g["bearing_rad"]["coverage_2sd"] for n, g in got.items()}
    rmse = {n: g["bearing_rad"]["rmse"] for n, g in got.items()}
    # the clean frames' sd under-covers (measured 0.88 on 3 dives of 30 s)
    assert cov["white"] < 0.90, cov
    # the mixture with the true ε and ratio covers nominally (measured 0.96)
    assert 0.90 <= cov["mixture"] <= 0.98, cov
    assert 0.90 <= got["mixture"]["depth_m"]["coverage_2sd"] <= 0.99
    # one white sd that covers (the errors' RMS) pays for it in accuracy (×1.8 measured)
    assert rmse["mixture"] < 0.8 * rmse["white_rms"], rmse


@pytest.mark.slow  # compiles the gradient of the scan (~1 min loaded)
def test_mixture_likelihood_is_differentiable_in_its_parameters(outlier_dives):
    d = outlier_dives[0]
    s = cf._stream(d, FusionConfig(pixel_sd_u_px=PIXEL_SD, pixel_sd_v_px=PIXEL_SD))
    x0, P0 = E.initial_state(d.geometry, FusionConfig())
    base = E.params_from_config(FusionConfig())

    def nll(theta):
        p = base._replace(video_outlier_prob=jax.nn.sigmoid(theta[0]), video_outlier_var_ratio=jnp.exp(theta[1]))
        out = E.ekf_filter(s, d.geometry, p, x0, P0, use_gate=False, model="cv_image",
                           velocity_tau_s=4.0, video_outliers=True)
        return -jnp.sum(out.loglik) / jnp.sum(out.accepted)

    theta = jnp.asarray([math.log(EPS / (1 - EPS)), math.log(SD_RATIO ** 2)])
    g = np.asarray(jax.grad(nll)(theta))
    h = 0.05
    fd = [(float(nll(theta.at[i].add(h))) - float(nll(theta.at[i].add(-h)))) / (2 * h) for i in range(2)]
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, fd, rtol=0.1, atol=2e-3)


@pytest.mark.slow  # a pooled BFGS fit of five parameters over two dives (~1 min loaded)
def test_pooled_fit_recovers_the_outlier_fraction_and_ratio():
    # pixel rows only: the simulated outliers are pixel errors, and the off-fish component
    # widens a frame's monocular range with its pixels (a fooled frame's size is off too)
    dives = []
    for k in (1, 2):
        d = E.simulate_dive(20.0, seed=k, pixel_sd=(PIXEL_SD,) * 2, outlier_prob=EPS, outlier_sd_px=OUTLIER_SD)
        dives.append(cf.from_simulated(f"px{k}", d._replace(mono_range=np.full(len(d.video_times), np.nan))))
    base = FusionConfig(pixel_sd_u_px=6.0, pixel_sd_v_px=6.0, video_outlier_prob=0.1, video_outlier_sd_ratio=10.0)
    rep, cfg = cf.pooled_fit(dives, base, noise_model="mixture", max_steps=60)
    white, _ = cf.pooled_fit(dives, base, noise_model="white", max_steps=60)
    assert rep["nll"] < white["nll"]
    assert cfg.video_outlier_model
    assert cfg.pixel_sd_u_px == pytest.approx(PIXEL_SD, rel=0.2)
    assert cfg.video_outlier_prob == pytest.approx(EPS, abs=0.1)
    assert cfg.video_outlier_sd_ratio == pytest.approx(SD_RATIO, rel=0.3)


def test_outlier_settings_are_checked():
    with pytest.raises(ValueError, match=r"video_outlier_prob must be in \(0, 1\), got 1.5"):
        FusionConfig(video_outlier_prob=1.5)
    with pytest.raises(ValueError, match="video_outlier_sd_ratio must be positive and finite, got -2.0"):
        FusionConfig(video_outlier_sd_ratio=-2.0)
    assert not FusionConfig().video_outlier_model and not FusionConfig().video_heading_anchor


def _project(p, f, cx, cy):
    return np.array([cx + f * p[1] / p[0], cy + f * p[2] / p[0]])


@pytest.mark.parametrize("yaw_deg", [-30.0, -10.0, 0.0, 20.0])
def test_heading_anchor_is_the_mean_of_the_projected_ends(yaw_deg):
    f, cx, cy, L, Z = 277.0, 159.5, 119.5, 0.3, 1.2
    g = E.make_geometry(f, cx, cy, camera_mounting=E.mounting((0.2, 0.0, 0.05), (0.0, 0.0, 0.0)))
    centre_c = np.array([Z, 0.05, -0.03])
    d = math.radians(yaw_deg)
    heading_c = np.array([math.sin(d), math.cos(d), 0.0])  # swimming to +u; + yaw: the snout farther
    speed = 0.3
    p_b = centre_c + np.array([0.2, 0.0, 0.05])
    uv = np.asarray(E.heading_anchor_pixel(jnp.asarray(p_b, jnp.float32), jnp.asarray(speed * heading_c, jnp.float32),
                                           L, 0.05, g))
    v_hat = heading_c * speed / math.sqrt(speed ** 2 + 0.05 ** 2)
    want = 0.5 * (_project(centre_c + 0.5 * L * v_hat, f, cx, cy) + _project(centre_c - 0.5 * L * v_hat, f, cx, cy))
    np.testing.assert_allclose(uv, want, atol=1e-3)
    # the README's first-order shift: −(L'/4)·sin δ / Z of the image length, towards the nearer end
    centre_px = _project(centre_c, f, cx, cy)
    l_eff = L * speed / math.sqrt(speed ** 2 + 0.05 ** 2)
    image_len = f * l_eff * math.cos(d) / Z
    approx = -(l_eff / 4) * math.sin(d) / Z * image_len
    assert uv[0] - centre_px[0] == pytest.approx(approx, abs=0.03 * abs(approx) + 0.02)
    # at rest the anchor is the centre
    rest = np.asarray(E.heading_anchor_pixel(jnp.asarray(p_b, jnp.float32), jnp.zeros(3), L, 0.05, g))
    np.testing.assert_allclose(rest, centre_px, atol=1e-3)
