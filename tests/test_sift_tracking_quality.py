"""SIFT tracking (``method="sift"``) against synthetic truth on a held-out dive.

Seed 7 of the "clear" scenario was not used to set anything on the SIFT path (the pixel
noise preset ``FusionConfig.sift_tracking()`` comes from seeds 0, 1, 2). Over its
9 s the fish approaches from ~60 px to ~117 px long and retreats again — the scale change
that a recognition loop refreshing its model frame by frame has to follow.

* The default suite runs the recognition loop on its first 5 s (the approach to twice the
  size) with OpenCV's SIFT as the detector (seconds, no JAX SIFT compile): detection, the
  body-centre error and the box's scale.
* ``-m slow`` runs the whole engine (its SIFT stage with OpenCV's detector since round 12, sonar, EKF) on the 9 s dive and checks
  detection, image error and honest 2σ coverage of bearing, range and depth, and the range
  RMSE that the box-scale monocular range brings (0.26 m without it, between contacts 4 s
  apart).
* The box-scale monocular range itself (``box_monocular_ranges``) against the truth's
  camera-frame distance and a float64 numpy propagation, on truth boxes.
"""

import numpy as np
import pytest

import fishtrack
from fishtrack.core.config.fusion import FusionConfig
from fishtrack.sift_tracker import track_sift
from fishtrack.tracker import box_monocular_ranges


def _truth_init(truth):
    first = int(np.flatnonzero(truth["visible"].astype(bool))[0])
    r = truth[first]
    box = tuple(float(r[k]) for k in ("bbox_x", "bbox_y", "bbox_w", "bbox_h"))
    return first, box, (float(r["x_px"]), float(r["y_px"]))


def test_sift_loop_follows_an_approaching_fish(tmp_path):
    path = fishtrack.make_dive(tmp_path / "clear", scenario="clear", seconds=5.0, seed=7,
                               size=(320, 240), sonar=False)
    dive = fishtrack.open_dive(path)
    truth = dive.truth
    first, box, point = _truth_init(truth)
    track = track_sift(dive.frames(16, start=first), box, detector="opencv", init_point=point)
    t = truth[first:]
    eligible = t["visible"].astype(bool) & t["side_on"].astype(bool) & t["fully_visible"].astype(bool)
    assert eligible.sum() > 100
    ok = track["valid"].astype(bool)
    err = np.hypot(track["x_px"] - t["x_px"], track["y_px"] - t["y_px"])
    assert (ok & eligible).sum() / eligible.sum() >= 0.90
    assert not ok[~t["visible"].astype(bool)].any()
    assert np.median(err[ok & eligible]) <= 5.0, np.median(err[ok & eligible])
    # Scale: the fish doubles in size; the box follows it (the old s^0.5 gain reached
    # only about √2). Compare over the closest second, where the fish is largest.
    near = ok & eligible & (t["length_px"] >= 0.9 * t["length_px"].max())
    assert near.sum() >= 10
    ratio = track["bbox_w"][near] / t["bbox_w"][near]
    assert 0.8 <= np.median(ratio) <= 1.2, np.median(ratio)


def test_box_monocular_range_on_truth_boxes(tmp_path):
    """Truth boxes as the tracked box: D = d·L/(box length) ≈ the fish's camera distance."""
    path = fishtrack.make_dive(tmp_path / "clear", scenario="clear", seconds=1.0, seed=3,
                               size=(320, 240), sonar=False)
    dive = fishtrack.open_dive(path)
    t = dive.truth
    first, box, _ = _truth_init(t)
    visible = t["visible"].astype(bool)
    rel_sd = np.linspace(0.0, 0.05, len(t))
    fc = FusionConfig.sift_tracking()
    rng, var, var_pix = box_monocular_ranges(dive, t["bbox_w"], rel_sd, box, visible, fc)
    assert np.all(np.isnan(rng[~visible]))
    ok = visible & t["side_on"].astype(bool)
    assert ok.sum() > 20
    ratio = rng[ok] / t["x_cam_m"][ok]
    assert np.all(np.abs(ratio - 1.0) <= 0.05), ratio
    # float64 propagation (eq. 5.13): relative prior variance + relative length variance
    fish = dive.metadata.fish
    l = max(box[2], box[3]) * t["bbox_w"] / box[2]
    d = dive.metadata.camera.focal_px * fish.length_m / l
    rel_len_var = rel_sd ** 2 + fc.tail_length_sd_px ** 2 / l ** 2
    prior = fish.tail_length_var_m2 / fish.tail_length_m ** 2
    np.testing.assert_allclose(rng[visible], d[visible], rtol=1e-5)
    np.testing.assert_allclose(var_pix[visible], (d ** 2 * rel_len_var)[visible], rtol=1e-4)
    np.testing.assert_allclose(var[visible], (d ** 2 * (rel_len_var + prior))[visible], rtol=1e-4)


@pytest.mark.slow
def test_sift_engine_on_held_out_clear_dive(tmp_path, request):
    """The whole engine (OpenCV SIFT windows); slow (SIFT on 270 frames, ~3 min on 2 cores)."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow (the SIFT stage on a 9 s dive): run with -m slow")
    path = fishtrack.make_dive(tmp_path / "clear", scenario="clear", seconds=9.0, seed=7,
                               size=(320, 240))
    dive = fishtrack.open_dive(path)
    tr = fishtrack.track(dive, method="sift", batch_size=16, show_progress=False)
    ev = fishtrack.evaluate(tr, dive)
    assert ev["eligible_frames"] > 200
    assert ev["detection_rate"] >= 0.90, ev
    assert ev["false_positive_rate"] <= 0.05, ev
    assert ev["position_err_px_median"] <= 5.0, ev
    assert np.degrees(ev["bearing_rad_rmse"]) <= 1.5, ev
    assert ev["range_m_rmse"] <= 0.10, ev  # 0.26 m without the box-scale monocular range
    for name in ("range_m", "bearing_rad", "depth_m"):
        assert ev[f"{name}_within_2sd"] >= 0.70, (name, ev)
