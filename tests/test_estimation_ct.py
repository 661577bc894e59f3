"""The nearly-constant-turn motion model: transition vs an independent complex-number numpy
form, the EKF / extended RTS smoother vs filterpy's ExtendedKalmanFilter and a float64 numpy
smoother, and a turning dive on which it beats constant velocity."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from fishtrack.core.config import FusionConfig
from fishtrack_jax import estimation as E

from _ekf_reference import CAM_T, NumpySensors, cv_process_noise, float64_stream, residual



# --- independent numpy float64 model -----------------------------------------------------------
def np_ct(x, dt, tau):
    """(f(x), F) of the coordinated turn, written with complex numbers: c′ = e^(λΔt) c,
    p′ = p + (e^(λΔt) − 1)/λ · c, λ = iω − 1/τ."""
    w = x[7]
    lam = 1j * w - (0.0 if tau is None else 1.0 / tau)
    e = np.exp(lam * dt)
    if abs(lam * dt) < 1e-2:  # the closed forms cancel: power series of the complex function
        ks = np.arange(10)
        fact = np.array([math.factorial(k + 1) for k in ks], float)
        a = dt * np.sum((lam * dt) ** ks / fact)
        da = 1j * dt ** 2 * np.sum(ks[1:] * (lam * dt) ** (ks[1:] - 1) / fact[1:])
    else:
        a = (e - 1.0) / lam
        da = 1j * (dt * e * lam - (e - 1.0)) / lam ** 2  # d/dω
    de = 1j * dt * e
    c = x[3] + 1j * x[4]
    if tau is None:
        fpz, fvz = dt, 1.0
    else:
        fpz, fvz = tau * (1 - math.exp(-dt / tau)), math.exp(-dt / tau)
    out = x.copy()
    out[0], out[1] = x[0] + (a * c).real, x[1] + (a * c).imag
    out[3], out[4] = (e * c).real, (e * c).imag
    out[2], out[5] = x[2] + fpz * x[5], fvz * x[5]
    F = np.eye(x.size)
    F[0:2, 3] = a.real, a.imag
    F[0:2, 4] = (1j * a).real, (1j * a).imag
    F[0:2, 7] = (da * c).real, (da * c).imag
    F[3:5, 3] = e.real, e.imag
    F[3:5, 4] = (1j * e).real, (1j * e).imag
    F[3:5, 7] = (de * c).real, (de * c).imag
    F[2, 5], F[5, 5] = fpz, fvz
    return out, F


def np_Q(dt, q, qw):
    out = cv_process_noise(dt, q, 8)
    out[7, 7] = qw * dt
    return out


class _TurnEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction (its documented extension point)."""

    dt = 0.0
    tau = None

    def predict_x(self, u=0):
        self.x, _ = np_ct(self.x, self.dt, self.tau)


# --- tests ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("tau", [None, 4.0])
def test_ct_transition_matches_numpy_and_reduces_to_cv(tau):
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        for w in (0.7, -1.3, 1e-7, 0.0):
            x = np.concatenate([rng.normal(size=7), [w]])
            for dt in (0.0, 1 / 60, 0.5, 4.0):
                ref_f, ref_F = np_ct(x, dt, tau)
                layout = E.state_layout("ct")
                f, F = E.transition(jnp.asarray(x), jnp.asarray(dt), layout, None, tau)
                np.testing.assert_allclose(np.asarray(f), ref_f, rtol=1e-10, atol=1e-12)
                np.testing.assert_allclose(np.asarray(F), ref_F, rtol=1e-8, atol=1e-11)
        # ω = 0: exactly the constant-velocity (or decaying-velocity) model
        x = np.concatenate([rng.normal(size=7), [0.0]])
        f, F = E.transition(jnp.asarray(x), jnp.asarray(0.7), E.state_layout("ct"), None, tau)
        F_cv = np.asarray(E.cv_transition(jnp.asarray(0.7), tau))
        np.testing.assert_allclose(np.asarray(f)[:7], F_cv @ x[:7], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.asarray(F)[:7, :7], F_cv, rtol=1e-12, atol=1e-14)
    # float32 around the series switch |ωΔt| = 1e-3 stays accurate
    for w in (0.029, 0.031):
        x = np.array([1.0, 0.1, 0.0, 0.2, -0.1, 0.0, 0.0, w])
        f32, _ = E.transition(jnp.asarray(x, jnp.float32), jnp.asarray(1 / 30, jnp.float32),
                              E.state_layout("ct"), None, None)
        np.testing.assert_allclose(np.asarray(f32, np.float64), np_ct(x, 1 / 30, None)[0], atol=1e-6)


@pytest.fixture(scope="module")
def ct_filterpy_case():
    d = E.simulate_dive(8.0, seed=3, camera_T=tuple(CAM_T), trajectory="turning")
    cfg = FusionConfig(motion_model="ct", velocity_tau_s=None, use_gate=False, turn_rate_psd_rad2ps3=0.2)
    with jax.enable_x64(True):
        g, s, params, x0, p0 = float64_stream(d, cfg)
        x0 = x0.at[:3].set(jnp.asarray(d.truth_p_b[0]) + 0.05).at[3:5].set(
            jnp.asarray(d.truth_v_b[0, :2])).at[7].set(0.5)
        out = E.ekf_filter(s, g, params, x0, p0, use_gate=False, model="ct")
        sm = E.rts_smooth(out)
        got = tuple(np.asarray(a) for a in (out.x, out.P, sm.x, sm.P))
        rows = tuple(np.asarray(a) for a in (s.times, s.kind, s.z, s.R, s.valid))
        x0, p0 = np.asarray(x0), np.asarray(p0)
    return d, cfg, got, rows, x0, p0


def test_ct_ekf_and_smoother_match_filterpy_float64(ct_filterpy_case):
    d, cfg, (got_x, got_p, got_xs, got_ps), (t, kind, z, r, ok), x0, p0 = ct_filterpy_case
    sensors = NumpySensors(d.focal_px, d.cx, d.cy, extra=1)
    assert (kind == E.KIND_SONAR).sum() >= 1 and (kind == E.KIND_CAMERA_RANGE).sum() > 50
    ekf = _TurnEKF(dim_x=8, dim_z=3)
    ekf.x, ekf.P = x0.copy(), p0.copy()
    clock = t[0]
    xs, ps, xp, pp, fs = [], [], [], [], []
    for k in range(t.size):
        ekf.dt = t[k] - clock
        clock = t[k]
        _, ekf.F = np_ct(ekf.x, ekf.dt, None)  # Jacobian at the filtered state
        ekf.Q = np_Q(ekf.dt, cfg.accel_psd_m2ps3, cfg.turn_rate_psd_rad2ps3)
        ekf.predict()
        xp.append(ekf.x.copy())
        pp.append(ekf.P.copy())
        fs.append(ekf.F.copy())
        if ok[k]:
            m = 3 if kind[k] == E.KIND_CAMERA_RANGE else 2
            ekf.update(z[k, :m], lambda x, kk=kind[k]: sensors.H(x, kk), lambda x, kk=kind[k]: sensors.h(x, kk),
                       R=r[k, :m, :m], residual=residual(kind[k]))
        xs.append(ekf.x.copy())
        ps.append(ekf.P.copy())
    np.testing.assert_allclose(got_x, np.array(xs), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(got_p, np.array(ps), rtol=1e-6, atol=1e-10)
    # extended RTS: C = P_k F_{k+1}ᵀ P_{k+1|k}⁻¹ with the filter's Jacobians and predictions
    sx, sp = xs[-1].copy(), ps[-1].copy()
    ref_xs, ref_ps = [sx], [sp]
    for k in range(t.size - 2, -1, -1):
        c = ps[k] @ fs[k + 1].T @ np.linalg.inv(pp[k + 1])
        sx = xs[k] + c @ (sx - xp[k + 1])
        sp = ps[k] + c @ (sp - pp[k + 1]) @ c.T
        ref_xs.append(sx)
        ref_ps.append(sp)
    np.testing.assert_allclose(got_xs, np.array(ref_xs[::-1]), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(got_ps, np.array(ref_ps[::-1]), rtol=1e-6, atol=1e-10)
    # the turn rate is estimated (truth ±0.8 rad/s, sign flipping each circle of 7.9 s)
    assert abs(got_xs[len(got_xs) // 2, 7] - 0.8) < 0.4, got_xs[len(got_xs) // 2, 7]


def _runs(stream, g, model, grid):
    # {kw: (loglik, FilterOutput)} for each noise setting (values are traced: one compilation
    # per model).
    out = {}
    for kw in grid:
        cfg = FusionConfig(motion_model=model, velocity_tau_s=None, use_gate=False, **dict(kw))
        x0, p0 = E.initial_state(g, cfg)
        f = E.ekf_filter(stream, g, E.params_from_config(cfg), x0, p0, use_gate=False, model=model)
        out[kw] = (float(jnp.sum(f.loglik)), f)
    return out


def test_ct_beats_cv_on_a_turning_dive():
    """A figure eight (turn rate ±0.8 rad/s), camera + monocular range + sonar: each model's
    process noise chosen by its innovation likelihood; then CV at the turn model's q."""
    d = E.simulate_dive(60.0, seed=1, trajectory="turning")
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var_pixel)
    qs = (0.001, 0.002, 0.005, 0.01, 0.02)
    cv = _runs(s, g, "cv", [(("accel_psd_m2ps3", q),) for q in qs])
    ct = _runs(s, g, "ct", [(("accel_psd_m2ps3", q), ("turn_rate_psd_rad2ps3", qw)) for q in qs for qw in (0.1, 0.5)])
    video = np.asarray(s.frame) >= 0
    start = 150

    def stats(out):
        x = np.asarray(out.x, np.float64)[video][start:]
        p = np.asarray(out.P, np.float64)[video][start:, :3, :3]
        e = x[:, :3] - d.truth_p_b[start:]
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(p), e)
        return (float(np.sqrt(np.mean(np.sum(e ** 2, 1)))), float(np.mean(nees)),
                float(np.mean(nees <= chi2.ppf(0.95, 3))))

    kw_cv = max(cv, key=lambda k: cv[k][0])
    kw_ct = max(ct, key=lambda k: ct[k][0])
    (rmse_cv, nees_cv, in_cv), (rmse_ct, nees_ct, in_ct) = stats(cv[kw_cv][1]), stats(ct[kw_ct][1])
    info = dict(cv=(kw_cv, cv[kw_cv][0], rmse_cv, nees_cv, in_cv), ct=(kw_ct, ct[kw_ct][0], rmse_ct, nees_ct, in_ct))
    assert ct[kw_ct][0] > cv[kw_cv][0] + 50, info  # the data prefer the turn model by far
    # seeds 1, 2, 5: 18 %, 17 %, 8 % lower (the monocular range's noise dominates what is left)
    assert rmse_ct <= 0.95 * rmse_cv, info
    assert 0.93 <= in_ct <= 0.99 and 2.0 <= nees_ct <= 4.0, info  # and it is consistent
    # With the small acceleration noise the turn model gets away with, CV is overconfident: the
    # turn's centripetal acceleration (0.16 m/s²) is not in its model.
    rmse_cv_q, nees_cv_q, in_cv_q = stats(cv[kw_ct[:1]][1])
    assert in_cv_q < 0.90 and nees_cv_q > 4.0, (kw_ct, rmse_cv_q, nees_cv_q, in_cv_q)
