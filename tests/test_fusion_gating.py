"""Gating, lost state and NIS consistency of the EKF (issue 12), on simulated dives with exact
truth (``fishtrack_jax.estimation.simulate``): no video needed."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig

E = pytest.importorskip("fishtrack_jax.estimation")

SECONDS = 20.0


@pytest.fixture(scope="module")
def dive():
    return E.simulate_dive(SECONDS, seed=1)


def _geometry(d):
    return E.make_geometry(d.focal_px, d.cx, d.cy,
                           camera_mounting=E.mounting(d.camera_T, (0.0, 0.0, 0.0)),
                           sonar_mounting=E.mounting(d.sonar_T, (0.0, 0.0, 0.0)))


def _run(d, xy=None, valid=None, config=None, confidence=None, sonar_until=np.inf):
    cfg = FusionConfig() if config is None else config
    keep = d.sonar_times <= sonar_until
    s = E.build_stream(d.video_times, d.video_xy if xy is None else xy,
                       d.video_valid if valid is None else valid,
                       d.sonar_times[keep], d.sonar_range[keep], d.sonar_bearing[keep],
                       mono_range=d.mono_range, mono_range_var=d.mono_range_var_pixel, config=cfg,
                       video_confidence=np.ones(len(d.video_times)) if confidence is None else confidence)
    est, out, _ = E.run_ekf(s, _geometry(d), cfg, n_frames=len(d.video_times))
    return s, est, out


def _frame_rows(s, out):
    frame = np.asarray(s.frame)
    rows = np.flatnonzero(frame >= 0)
    order = np.argsort(frame[rows])
    return rows[order]


BURST = slice(200, 212)  # 12 frames (0.4 s), fewer than reacquire_after_camera


def _burst(d):
    xy = d.video_xy.copy()
    xy[BURST, 0] += 60.0  # the detector jumped to a rock 60 px to the side
    return xy


def test_gate_rejects_an_outlier_burst(dive):
    assert dive.video_valid[BURST].all()
    s, est, out = _run(dive, xy=_burst(dive))
    rows = _frame_rows(s, out)[BURST]
    flags = np.asarray(out.flags)[rows]
    assert (flags & E.FLAG_GATED).all(), flags
    assert not np.asarray(out.accepted)[rows].any()
    # 60 px is ~11° at this focal length: accepted, the burst would drag the bearing off
    gate = [E.chi2_quantile(FusionConfig.gate_probability, int(m)) for m in np.asarray(out.dof)[rows]]
    assert (np.asarray(out.nis)[rows] > np.asarray(gate)).all()
    err = np.degrees(np.abs(np.asarray(est.bearing_rad) - dive.truth_bearing))[BURST]
    assert err.max() < 1.0, err


def test_low_confidence_frames_are_rejected_and_others_down_weighted_when_asked(dive):
    conf = np.ones(len(dive.video_times))
    conf[BURST] = 0.2  # the video path doubts these frames
    s, est, out = _run(dive, xy=_burst(dive), confidence=conf)
    rows = _frame_rows(s, out)[BURST]
    flags = np.asarray(out.flags)[rows]
    # rejected for their confidence, before (and so without) the innovation gate
    assert (flags & E.FLAG_LOW_CONFIDENCE).all() and not (flags & E.FLAG_GATED).any()
    assert not np.asarray(out.accepted)[rows].any()
    err = np.degrees(np.abs(np.asarray(est.bearing_rad) - dive.truth_bearing))[BURST]
    assert err.max() < 1.0
    # above the threshold: S = H P Hᵀ + R / c, so the same row's S grows as c falls
    k = 150
    conf2 = np.ones(len(dive.video_times))
    conf2[k] = 0.6
    weighted = FusionConfig(video_confidence_weighting=True)
    s2, _, out2 = _run(dive, confidence=conf2, config=weighted)
    s1, _, out1 = _run(dive, config=weighted)
    r1, r2 = _frame_rows(s1, out1)[k], _frame_rows(s2, out2)[k]
    R = np.asarray(s1.R)[r1]
    S1, S2 = np.asarray(out1.S)[r1], np.asarray(out2.S)[r2]
    np.testing.assert_allclose(S2 - S1, R / 0.6 - R, rtol=1e-3, atol=1e-4)


def _fake_dive(d):
    # fishtrack.fusion.fuse reads only the camera intrinsics and mountings
    m = types.SimpleNamespace
    return m(metadata=m(camera=m(focal_px=d.focal_px, cx=d.cx, cy=d.cy),
                        camera_mounting=m(translation_m=tuple(d.camera_T), rotation_rpy_rad=(0, 0, 0)),
                        sonar_mounting=m(translation_m=tuple(d.sonar_T), rotation_rpy_rad=(0, 0, 0))))


@pytest.mark.parametrize("smooth", [False, True])
def test_lost_state_after_the_timeout_has_nan_columns(dive, smooth):
    from fishtrack.fusion import STATE_COLUMNS, fuse

    d = dive
    cut = 300  # the video loses the fish at frame 300 (10 s); the sonar's last contact is before
    valid = d.video_valid.copy()
    valid[cut:] = False
    # contacts after 8 s carry no range (an unusable echo): the same shapes as the other tests
    contacts = [types.SimpleNamespace(time_s=t, range_m=r if t <= 8.0 else np.nan, bearing_rad=b,
                                      range_sd_m=d.sonar_range_sd, bearing_sd_rad=d.sonar_bearing_sd)
                for t, r, b in zip(d.sonar_times, d.sonar_range, d.sonar_bearing)]
    cfg = FusionConfig()
    mono = (d.mono_range, d.mono_range_var, d.mono_range_var_pixel)
    diag: dict = {}
    cols = fuse(_fake_dive(d), d.video_times, d.video_xy, valid, mono, contacts, "ekf", smooth, cfg, None,
                confidence=np.ones(len(valid)), diagnostics=diag)
    last_confirmed = d.video_times[np.flatnonzero(valid)[-1]]
    expected_lost = d.video_times > last_confirmed + cfg.lost_after_s
    first_lost = int(np.argmax(expected_lost))
    assert expected_lost.any() and not expected_lost[:cut].any()
    state_valid = cols["state_valid"]
    assert not state_valid[expected_lost].any()
    for name in STATE_COLUMNS:
        assert np.isnan(cols[name][expected_lost]).all(), name
    # the frames up to the timeout are still reported (a short prediction: values, not NaN)
    assert state_valid[:cut].all() and state_valid[cut:cut + 15].all()
    assert np.isfinite(cols["range_m"][:first_lost]).all()
    # lost from where the state stopped being usable (its sd too large, or the timeout)
    k = diag["lost_from_frame"]
    assert cut < k <= first_lost and state_valid[k - 1] and not state_valid[k:].any()
    assert diag["frames"] == len(d.video_times)
    assert diag["tracked_frames"] == int(state_valid.sum())
    assert diag["lost_spans"][-1] == (k, len(d.video_times) - 1)


def test_nis_on_a_consistent_stream_is_95_percent_inside(dive):
    _, _, out = _run(dive)
    c = E.nis_consistency(out, FusionConfig())
    cam = c["sensors"]["camera+range"]
    assert cam["rows"] >= 500
    assert 0.92 <= cam["inside_band"] <= 0.98, cam
    assert 0.8 <= cam["mean_nis_per_dof"] <= 1.2, cam
    assert c["consistent"] and c["warning"] == ""


@pytest.mark.parametrize("factor", [1 / 3, 3.0])
def test_nis_warns_when_the_noise_is_mis_set_3x(dive, factor):
    cfg = FusionConfig(pixel_sd_u_px=2.0 * factor, pixel_sd_v_px=2.0 * factor,
                       sonar_range_sd_m=0.03 * factor, sonar_bearing_sd_rad=math.radians(1.5) * factor)
    _, _, out = _run(dive, config=cfg)
    c = E.nis_consistency(out, cfg)
    assert not c["consistent"]
    assert c["sensors"]["camera+range"]["consistent"] is False
    assert "camera+range" in c["warning"]
    assert ("too small" if factor < 1 else "too large") in c["warning"]


def test_nis_band_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    for m in (1, 2, 3):
        lo, hi = E.nis_band(m, 0.95)
        assert lo == pytest.approx(stats.chi2.ppf(0.025, m), rel=1e-6)
        assert hi == pytest.approx(stats.chi2.ppf(0.975, m), rel=1e-6)


def test_innovation_plot_is_written(dive, tmp_path):
    from fishtrack.figures import plot_innovations
    from fishtrack.fusion import fuse

    d = dive
    contacts = [types.SimpleNamespace(time_s=t, range_m=r, bearing_rad=b, range_sd_m=d.sonar_range_sd,
                                      bearing_sd_rad=d.sonar_bearing_sd)
                for t, r, b in zip(d.sonar_times, d.sonar_range, d.sonar_bearing)]
    cols = fuse(_fake_dive(d), d.video_times, d.video_xy, d.video_valid,
                (d.mono_range, d.mono_range_var, d.mono_range_var_pixel), contacts, "ekf", False,
                FusionConfig(), None, confidence=np.ones(len(d.video_times)))
    assert np.isfinite(cols["nis_sonar"]).sum() == len(contacts)
    assert np.isfinite(cols["nis_video"]).sum() == int(d.video_valid.sum())
    cols["time_s"] = d.video_times
    path = plot_innovations(cols, tmp_path / "innovations.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
