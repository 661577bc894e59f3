"""Gauss–Markov bias states against the inflation preset on the tracker's held-out dive.

The bias preset below was derived on the training dives only (synthetic "clear", seeds 0, 1
and 2, 9 s, 320×240, tuned Gabor path) from the autocorrelation of the video measurements'
errors against truth, pooled over the three dives (lags 1–120 frames, fitted as
σ_w² δ + σ_b² e^(−|lag|/τ)):

* image column: RMS 6.0 px = white 5.2 px + bias 2.9 px, τ 3.1 s;
* image row: RMS 3.0 px = white 1.5 px + bias 2.6 px, τ 2.2 s (τ 3 s taken for both);
* log monocular range about the dive's mean (the mean is the EKF's size state κ): RMS 0.21,
  almost all of it a bias with τ 0.6 s (0.8 s taken; 0.9 s about zero); its white part is
  ~2 %, where eq. 5.13's propagation with the video preset's σ_l = 4.3 px gives ~19 %, so
  the propagated variance is scaled by 0.25 (of 0.07, 0.25 and 1, the best mean smoothed
  range RMSE on the training dives).

Measured (smoothed = the tracker's default, online = ``smooth=False``), held-out seed 7:

================  ==========  ==========  ==========
preset            range m     bearing °   depth m
================  ==========  ==========  ==========
video_tracking    .083/.155   0.53/0.62   .011/.010
bias              .039/.063   0.51/0.57   .013/.012
bias + ct         .057/.059   0.48/0.53   .012/.012
================  ==========  ==========  ==========

(The video_tracking row is from before issue 12; round 14's preset, with the tail + extent
monocular range, gives range 0.029 / 0.061 m here.) 2σ coverage is 1.00 for all but the
inflation preset's smoothed depth (0.73). The bias preset is not made the default: on training seed 1 its range RMSE is 0.059 m (smoothed) / 0.078 m
(online) against the inflation preset's 0.005 / 0.064 m, and on held-out seed 7 its depth
RMSE is 2 mm worse; it is far better where the inflation preset is worst (seed 2: 0.21 m
against 0.35 m, range coverage 0.89 against 0.62).
"""

import math

import numpy as np
import pytest

import fishtrack
from fishtrack.core.config import FusionConfig

#: The bias preset derived on the training dives (see the module docstring).
BIAS = dict(pixel_sd_u_px=5.2, pixel_sd_v_px=1.5, pixel_bias=True, pixel_bias_sd_u_px=2.9,
            pixel_bias_sd_v_px=2.6, pixel_bias_tau_s=3.0, mono_bias=True, mono_bias_sd=0.21,
            mono_bias_tau_s=0.8, tail_length_sd_px=4.3, body_line_width_sd_px=1.5,
            mono_range_var_scale=0.25)
PRESETS = {"inflation": FusionConfig.video_tracking(), "bias": FusionConfig(**BIAS),
           "bias_ct": FusionConfig(**BIAS, motion_model="ct")}

#: The project's targets on a clear dive (as tests/test_tracking_quality.py): range 0.10 m,
#: bearing 1°, depth 0.05 m, the truth inside the reported 2σ band at least 70 % of the time.
TARGETS = {"range_m_rmse": 0.10, "bearing_rad_rmse": math.radians(1.0), "depth_m_rmse": 0.05}
MIN_2SD_COVERAGE = 0.70
#: P(|e| <= 2σ) of a normal error: what a consistent filter's 2σ band holds.
GAUSS_2SD = math.erf(2 / math.sqrt(2))


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    """The public tracker on the held-out dive (seed 7), per preset and mode."""
    path = fishtrack.make_dive(tmp_path_factory.mktemp("b") / "clear", scenario="clear",
                               seconds=9.0, seed=7, size=(320, 240))
    dive = fishtrack.open_dive(path)
    out = {}
    for name, fc in PRESETS.items():
        for smooth in (True, False):
            tr = fishtrack.track(dive, batch_size=16, fusion_config=fc, smooth=smooth,
                                 show_progress=False)
            out[name, smooth] = fishtrack.evaluate(tr, dive)
    return out


@pytest.mark.slow  # six tracker runs: several minutes on the shared 2-core machine
@pytest.mark.parametrize("smooth", [True, False], ids=["smoothed", "online"])
def test_bias_preset_against_inflation_on_heldout_dive(heldout, smooth):
    cur, bias, ct = (heldout[n, smooth] for n in ("inflation", "bias", "bias_ct"))
    # Until round 13 the bias states (on the tail-only monocular range) beat the inflation
    # preset's range here. Since round 14 the shipped preset divides the tail and the fish's
    # extent (FusionConfig.mono_length_cue), and its range is the better one on this held-out
    # dive smoothed (round 15: 0.029 / 0.061 m smoothed / online against the bias preset's
    # 0.048 / 0.064; round 17's preset 0.043 / 0.082). Online: see the next test.
    if smooth:
        assert cur["range_m_rmse"] <= bias["range_m_rmse"], (cur, bias)
    for ev in (bias, ct):
        for key, target in TARGETS.items():
            assert ev[key] <= target, (key, ev)
        for name in ("range_m", "bearing_rad", "depth_m"):
            assert ev[f"{name}_within_2sd"] >= MIN_2SD_COVERAGE, (name, ev)


@pytest.mark.slow  # the same six tracker runs (module fixture)
@pytest.mark.xfail(strict=True, reason="round 17's preset (pixel sds 23.3 / 13.9 px, monocular x235, the reachability "
                   "check on, from 246 calibration dives) online: range RMSE 0.082 m on this dive against the bias "
                   "preset's 0.064 (the same 0.082 with the check off and sds 33.3 / 22.1 px; round 16's preset "
                   "0.066, round 15's 0.061)")
def test_shipped_preset_online_range_against_bias_preset_on_heldout_dive(heldout):
    cur, bias = heldout["inflation", False], heldout["bias", False]
    assert cur["range_m_rmse"] <= bias["range_m_rmse"], (cur["range_m_rmse"], bias["range_m_rmse"])


def _coverage_lower_bound(n_eff: float, z: float = 3.0) -> float:
    """Lowest 2σ coverage a consistent filter shows, z binomial sds below GAUSS_2SD, with n_eff
    independent errors."""
    return GAUSS_2SD - z * math.sqrt(GAUSS_2SD * (1 - GAUSS_2SD) / n_eff)


def test_bias_preset_is_honest_on_errors_with_the_measured_statistics():
    """An EKF-only dive whose video errors are white + AR(1) with the statistics of the bias
    preset: the preset's model is then the simulator's model, so its filter is consistent and
    its 2σ band holds the truth as often as a normal error's does (within the binomial spread of
    the few independent errors a 3 s correlation leaves in 25 s). The inflation preset has no
    bias states: it averages correlated errors as if independent, so its bands hold less often."""
    from fishtrack_jax import estimation as E

    seconds, start_s = 30.0, 5.0  # 5 s of convergence are left out
    d = E.simulate_dive(seconds, seed=5, mono="white", pixel_sd=(BIAS["pixel_sd_u_px"], BIAS["pixel_sd_v_px"]),
                        pixel_bias_sd=(BIAS["pixel_bias_sd_u_px"], BIAS["pixel_bias_sd_v_px"]),
                        pixel_bias_tau_s=BIAS["pixel_bias_tau_s"], mono_bias_sd=BIAS["mono_bias_sd"],
                        mono_bias_tau_s=BIAS["mono_bias_tau_s"])
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var)
    start = int(np.searchsorted(d.video_times, d.video_times[0] + start_s))
    # Errors decorrelate over about 2τ of the slowest bias (pixel, τ = 3 s).
    n_eff = (seconds - start_s) / (2 * BIAS["pixel_bias_tau_s"])
    cover = {}
    # the simulator draws the white monocular noise at the propagated variance: scale 1
    for name, cfg in (("bias", FusionConfig(**{**BIAS, "mono_range_var_scale": 1.0})),
                      ("inflation", FusionConfig.video_tracking())):
        est = E.run_ekf(s, g, cfg, n_frames=d.video_times.size)[0]
        for out, truth, val, sd in (("range", d.truth_range, est.range_m, est.range_sd_m),
                                    ("bearing", d.truth_bearing, est.bearing_rad, est.bearing_sd_rad),
                                    ("depth", d.truth_depth, est.depth_m, est.depth_sd_m)):
            e = (np.asarray(val) - truth)[start:]
            cover[name, out] = float(np.mean(np.abs(e) <= 2 * np.asarray(sd)[start:]))
    for out in ("range", "bearing", "depth"):
        assert cover["bias", out] >= _coverage_lower_bound(n_eff), (out, cover)
    assert cover["inflation", "bearing"] < cover["bias", "bearing"], cover
