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

2σ coverage is 1.00 for all but the inflation preset's smoothed depth (0.73). The bias preset
is not made the default: on training seed 1 its range RMSE is 0.059 m (smoothed) / 0.078 m
(online) against the inflation preset's 0.005 / 0.064 m, and on held-out seed 7 its depth
RMSE is 2 mm worse; it is far better where the inflation preset is worst (seed 2: 0.21 m
against 0.35 m, range coverage 0.89 against 0.62).
"""

import numpy as np
import pytest

import fishtrack
from fishtrack.core.config import FusionConfig
from fishtrack.tracker import _estimate, monocular_ranges

#: The bias preset derived on the training dives (see the module docstring).
BIAS = dict(pixel_sd_u_px=5.2, pixel_sd_v_px=1.5, pixel_bias=True, pixel_bias_sd_u_px=2.9,
            pixel_bias_sd_v_px=2.6, pixel_bias_tau_s=3.0, mono_bias=True, mono_bias_sd=0.21,
            mono_bias_tau_s=0.8, tail_length_sd_px=4.3, body_line_width_sd_px=1.5,
            mono_range_var_scale=0.25)
PRESETS = {"inflation": FusionConfig.video_tracking(), "bias": FusionConfig(**BIAS),
           "bias_ct": FusionConfig(**BIAS, motion_model="ct")}


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    """Perception once on the held-out dive (seed 7), then the EKF per preset and mode."""
    path = fishtrack.make_dive(tmp_path_factory.mktemp("b") / "clear", scenario="clear",
                               seconds=9.0, seed=7, size=(320, 240))
    dive = fishtrack.open_dive(path)
    base = fishtrack.track(dive, batch_size=16, estimator="none", show_progress=False)
    c = base.columns
    valid = np.asarray(c["valid"], bool)
    xy = np.stack([c["x_px"], c["y_px"]], axis=1)
    out = {}
    for name, fc in PRESETS.items():
        # the tracker's estimation stage (fishtrack.track(fusion_config=fc)) without
        # re-running perception for every preset
        mono = monocular_ranges(dive, c["tail_span_px"], c["body_width_px"], valid, fc)
        for smooth in (True, False):
            cols = dict(c)
            cols.update(_estimate(dive, np.asarray(c["time_s"]), xy, valid, mono, base.contacts,
                                  "ekf", smooth, fc, None))
            tr = fishtrack.Track(columns=cols, method="gabor", contacts=base.contacts)
            out[name, smooth] = fishtrack.evaluate(tr, dive)
    return out


@pytest.mark.slow  # ~55 s of CPU, 100 s wall on the shared 2-core machine
@pytest.mark.parametrize("smooth", [True, False], ids=["smoothed", "online"])
def test_bias_preset_against_inflation_on_heldout_dive(heldout, smooth):
    cur, bias, ct = (heldout[n, smooth] for n in ("inflation", "bias", "bias_ct"))
    # range: the bias states halve it (measured 0.47× smoothed, 0.41× online)
    assert bias["range_m_rmse"] <= 0.7 * cur["range_m_rmse"], (bias, cur)
    assert ct["range_m_rmse"] <= 0.8 * cur["range_m_rmse"], (ct, cur)
    # bearing: slightly better (measured 0.95–0.92×)
    for ev in (bias, ct):
        assert ev["bearing_rad_rmse"] <= 1.0 * cur["bearing_rad_rmse"], (ev, cur)
        assert np.degrees(ev["bearing_rad_rmse"]) <= 1.0, ev
    # depth: no better (measured 0.011 → 0.013 m smoothed): one reason it is not the default
    for ev in (bias, ct):
        assert ev["depth_m_rmse"] <= 1.4 * cur["depth_m_rmse"], (ev, cur)
        assert ev["depth_m_rmse"] <= 0.05, ev
    # honest 2σ on every output, and never worse than the inflation preset's (its smoothed
    # depth covers 0.73, the bias presets' 1.00)
    for name in ("range_m", "bearing_rad", "depth_m"):
        for ev in (bias, ct):
            assert ev[f"{name}_within_2sd"] >= max(0.9, cur[f"{name}_within_2sd"] - 0.02), (name, ev, cur)
        assert cur[f"{name}_within_2sd"] >= 0.7, (name, cur)


def test_bias_preset_is_honest_on_errors_with_the_measured_statistics():
    """Quick check (~10 s): an EKF-only dive whose video errors are white + AR(1) with the
    statistics measured on the training dives; the bias preset's 2σ bands hold, the inflation
    preset's bearing band does not (on the tracker's dives it does: their errors are less
    persistent than this fit, see the module docstring)."""
    from fishtrack_jax import estimation as E

    d = E.simulate_dive(30.0, seed=5, mono="white", pixel_sd=(BIAS["pixel_sd_u_px"], BIAS["pixel_sd_v_px"]),
                        pixel_bias_sd=(BIAS["pixel_bias_sd_u_px"], BIAS["pixel_bias_sd_v_px"]),
                        pixel_bias_tau_s=BIAS["pixel_bias_tau_s"], mono_bias_sd=BIAS["mono_bias_sd"],
                        mono_bias_tau_s=BIAS["mono_bias_tau_s"])
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var)
    start = 150  # 5 s of convergence
    q = {}
    # the simulator draws the white monocular noise at the propagated variance: scale 1
    for name, cfg in (("bias", FusionConfig(**{**BIAS, "mono_range_var_scale": 1.0})),
                      ("inflation", FusionConfig.video_tracking())):
        est = E.run_ekf(s, g, cfg, n_frames=d.video_times.size)[0]
        for out, truth, sd in (("range", d.truth_range, est.range_sd_m),
                               ("bearing", d.truth_bearing, est.bearing_sd_rad),
                               ("depth", d.truth_depth, est.depth_sd_m)):
            val = np.asarray({"range": est.range_m, "bearing": est.bearing_rad, "depth": est.depth_m}[out])
            e = (val - truth)[start:]
            q[name, out] = (float(np.sqrt(np.mean(e ** 2))),
                            float(np.mean(np.abs(e) <= 2 * np.asarray(sd)[start:])))
    # measured: bias coverage 1.00 / 0.89 / 0.99, inflation 0.99 / 0.51 / 0.86
    for out in ("range", "bearing", "depth"):
        assert q["bias", out][1] >= 0.85, q
        assert q["bias", out][0] <= 1.15 * q["inflation", out][0], q
    assert q["inflation", "bearing"][1] < 0.7, q
