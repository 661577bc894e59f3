"""Correlated video errors: Gauss–Markov bias states against synthetic dives whose pixel and
monocular errors are AR(1) sequences of known parameters (white noise + bias)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from fishtrack.core.config import FusionConfig
from fishtrack_jax import estimation as E

WHITE_PX = 1.0
BIAS_PX = (4.0, 3.0)
BIAS_TAU = 2.0
MONO_BIAS = 0.08
MONO_TAU = 3.0
START = 150  # 5 s: the first sonar contacts and the filter's convergence


@pytest.fixture(scope="module")
def ar1_dive():
    d = E.simulate_dive(60.0, seed=3, mono="white", pixel_sd=(WHITE_PX, WHITE_PX), pixel_bias_sd=BIAS_PX,
                        pixel_bias_tau_s=BIAS_TAU, mono_bias_sd=MONO_BIAS, mono_bias_tau_s=MONO_TAU)
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var)
    return d, g, s


def _quality(est, d):
    out = {}
    for name, truth, sd in (("range", d.truth_range, est.range_sd_m), ("bearing", d.truth_bearing, est.bearing_sd_rad),
                            ("depth", d.truth_depth, est.depth_sd_m)):
        val = np.asarray(getattr(est, "range_m" if name == "range" else f"{name}_{'rad' if name == 'bearing' else 'm'}"))
        e = val[START:] - truth[START:]
        out[name] = (float(np.sqrt(np.mean(e ** 2))), float(np.mean(np.abs(e) <= 2 * np.asarray(sd)[START:])))
    return out


def test_ar1_generator_has_the_asked_statistics():
    rng = np.random.default_rng(0)
    b = E.ar1(200_000, 1 / 30, 3.0, 2.0, rng)
    assert abs(np.std(b) / 3.0 - 1) < 0.05
    lag = 60  # 2 s = τ: autocorrelation e⁻¹
    r = np.corrcoef(b[:-lag], b[lag:])[0, 1]
    assert abs(r - math.exp(-1)) < 0.03, r
    # the dive's biases are the difference to the same seed without them
    d0 = E.simulate_dive(5.0, seed=3, mono="white", pixel_sd=(WHITE_PX, WHITE_PX))
    d1 = E.simulate_dive(5.0, seed=3, mono="white", pixel_sd=(WHITE_PX, WHITE_PX), pixel_bias_sd=BIAS_PX,
                         mono_bias_sd=MONO_BIAS)
    np.testing.assert_allclose(d1.video_xy - d0.video_xy, d1.truth_pixel_bias, atol=1e-9)
    np.testing.assert_allclose(d1.mono_range, d0.mono_range * np.exp(-d1.truth_mono_bias), rtol=1e-12)


def test_bias_states_give_honest_2sigma_and_lower_rmse(ar1_dive):
    d, g, s = ar1_dive
    n = d.video_times.size
    white = FusionConfig(pixel_sd_u_px=WHITE_PX, pixel_sd_v_px=WHITE_PX)
    # white noise with the errors' whole sd (white part + bias), the honest white-noise choice
    total = FusionConfig(pixel_sd_u_px=math.hypot(WHITE_PX, BIAS_PX[0]), pixel_sd_v_px=math.hypot(WHITE_PX, BIAS_PX[1]))
    bias = FusionConfig(pixel_sd_u_px=WHITE_PX, pixel_sd_v_px=WHITE_PX, pixel_bias=True, pixel_bias_sd_u_px=BIAS_PX[0],
                        pixel_bias_sd_v_px=BIAS_PX[1], pixel_bias_tau_s=BIAS_TAU, mono_bias=True,
                        mono_bias_sd=MONO_BIAS, mono_bias_tau_s=MONO_TAU)
    q = {name: _quality(E.run_ekf(s, g, cfg, n_frames=n)[0], d)
         for name, cfg in (("white", white), ("total", total), ("bias", bias))}
    for name in ("range", "bearing", "depth"):
        assert 0.90 <= q["bias"][name][1] <= 0.99, q  # 2σ coverage in the 95 % band
    for name in ("range", "bearing"):
        assert q["bias"][name][0] < 0.95 * min(q["white"][name][0], q["total"][name][0]), q
    assert q["bias"]["depth"][0] < 1.1 * min(q["white"]["depth"][0], q["total"]["depth"][0]), q
    # the white-noise filters are overconfident: 30 correlated frames a second taken as independent
    for name in ("white", "total"):
        assert q[name]["bearing"][1] < 0.75 and q[name]["range"][1] < 0.85, q


@pytest.mark.slow
def test_fit_recovers_pixel_bias_parameters(request):
    """Pixel white variances, bias variances and τ_b (and q) by the likelihood, each within 3
    of its Cramér–Rao standard errors (~2 min of CPU: slow).

    τ_b = 0.5 s here: with τ_b = 2 s a 60 s dive leaves (σ_b², τ_b) on a flat ridge (a slow bias is
    hard to tell from the fish's own motion), the Hessian at the optimum is not positive definite
    and the standard errors come back NaN."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow: run with -m slow")
    tau = 0.5
    d = E.simulate_dive(60.0, seed=3, mono="white", pixel_sd=(WHITE_PX, WHITE_PX), pixel_bias_sd=BIAS_PX,
                        pixel_bias_tau_s=tau)
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var)
    init = FusionConfig(pixel_bias=True, pixel_bias_sd_u_px=2.0, pixel_bias_sd_v_px=2.0, pixel_bias_tau_s=1.0)
    fit = ("pixel_var_u", "pixel_var_v", "pixel_bias_var_u", "pixel_bias_var_v", "pixel_bias_tau", "accel_psd")
    res = E.fit_variances(s, g, init, fit=fit, rtol=1e-6, atol=1e-6)
    truth = dict(pixel_var_u=WHITE_PX ** 2, pixel_var_v=WHITE_PX ** 2, pixel_bias_var_u=BIAS_PX[0] ** 2,
                 pixel_bias_var_v=BIAS_PX[1] ** 2, pixel_bias_tau=tau)
    vals = res.params._asdict()
    rel = res.log_std_errors._asdict()
    assert res.converged and res.fitted == fit
    for name, t in truth.items():
        assert np.isfinite(rel[name]) and rel[name] > 0, rel
        assert abs(math.log(float(vals[name]) / t)) <= 3 * rel[name], (name, float(vals[name]), t, rel[name])
    # measured: white variances to ~10 %, bias variances and τ_b to ~30 % from 60 s
    assert rel["pixel_var_u"] < 0.15 and rel["pixel_bias_var_u"] < 0.5
