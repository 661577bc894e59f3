"""SIFT tracking (``method="sift"``) against synthetic truth on a held-out dive.

Seed 7 of the "clear" scenario was not used to set anything on the SIFT path (the pixel
noise preset ``FusionConfig.sift_tracking()`` comes from seeds 0, 1, 2). Over its
9 s the fish approaches from ~60 px to ~117 px long and retreats again — the scale change
that a recognition loop refreshing its model frame by frame has to follow.

* The default suite runs the recognition loop on its first 5 s (the approach to twice the
  size) with OpenCV's SIFT as the detector (seconds, no JAX SIFT compile): detection, the
  body-centre error and the box's scale.
* ``-m slow`` runs the whole engine (JAX SIFT, sonar, EKF) on the 9 s dive and checks
  detection, image error and honest 2σ coverage of bearing, range and depth.
"""

import numpy as np
import pytest

import fishtrack
from fishtrack.sift_tracker import track_sift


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


@pytest.mark.slow
def test_sift_engine_on_held_out_clear_dive(tmp_path, request):
    """The whole engine, JAX SIFT; slow (SIFT on 270 frames, ~3 min on 2 cores)."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow (JAX SIFT on a 9 s dive): run with -m slow")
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
    for name in ("range_m", "bearing_rad", "depth_m"):
        assert ev[f"{name}_within_2sd"] >= 0.70, (name, ev)
