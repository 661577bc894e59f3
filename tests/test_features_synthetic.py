"""The Gabor feature path on synthetic dives (``fishtrack.synth``) against their exact truth.

Issue 2: in the "clear" preset the fish is found in at least 90 % of the frames where it is
side-on and fully visible, with the position within 10 % of the fish's length of truth. The
"head_on" and "two_fish" presets break the thesis's assumptions (one fish, side-on, tail
visible): they must run without a crash and their rates are reported, not asserted.

The detector sees only the video frames; truth is read afterwards to score it. The dives use
seeds the tuned settings (``FeatureConfig.tuned``, fitted on clear seeds 0–3) were not fitted on.
"""

import json
import math

import numpy as np
import pytest

from fishtrack.core.config.features import FeatureConfig
from fishtrack.dive import open_dive
from fishtrack.synth import make_dive
from fishtrack_jax import features as fj

BATCH = 30  # one compile: every batch has this shape (the last one is padded)
MIN_RATE = 0.90
MAX_ERR_FRACTION = 0.10


def run_dive(path, cfg):
    dive = open_dive(path)
    valid, pos = [], []
    for batch in dive.frames(BATCH):
        frames = np.asarray(batch.frames)
        n = frames.shape[0]
        if n < BATCH:
            frames = np.concatenate([frames, np.zeros((BATCH - n,) + frames.shape[1:], frames.dtype)])
        obs = fj.extract_features(frames, cfg)
        valid.append(np.asarray(obs.valid)[:n])
        pos.append(np.asarray(obs.position_xy)[:n])
    return np.concatenate(valid), np.concatenate(pos)


def load_truth(path):
    import csv

    with open(path / "truth.csv") as fh:
        rows = list(csv.DictReader(fh))

    def col(name):
        return np.array([float(r[name]) if r[name] not in ("", None) else math.nan for r in rows])

    return {k: col(k) for k in ("x_px", "y_px", "length_px", "side_on", "fully_visible", "visible")}


def score(path, cfg):
    valid, pos = run_dive(path, cfg)
    t = load_truth(path)
    assert len(valid) == len(t["x_px"])
    sel = (t["side_on"] == 1) & (t["fully_visible"] == 1)
    err = np.hypot(pos[:, 0] - t["x_px"], pos[:, 1] - t["y_px"]) / t["length_px"]
    good = valid & (err <= MAX_ERR_FRACTION)
    return {
        "frames": int(len(valid)),
        "side_on_fully_visible": int(sel.sum()),
        "detection_rate": float(valid[sel].mean()) if sel.any() else None,
        "found_within_10pct_rate": float(good[sel].mean()) if sel.any() else None,
        "median_error_fraction": float(np.median(err[sel & valid])) if (sel & valid).any() else None,
        "valid_rate_all_frames": float(valid.mean()),
        "valid_rate_fish_invisible": float(valid[t["visible"] == 0].mean())
        if (t["visible"] == 0).any() else None,
    }


@pytest.fixture(scope="module")
def dives(tmp_path_factory):
    root = tmp_path_factory.mktemp("dives")
    return {
        "clear": make_dive(root / "clear", "clear", seconds=3.0, seed=11, sonar=False),
        "head_on": make_dive(root / "head_on", "head_on", seconds=1.0, seed=11, sonar=False),
        "two_fish": make_dive(root / "two_fish", "two_fish", seconds=1.0, seed=11, sonar=False),
    }


def test_clear_preset_found_and_located(dives):
    r = score(dives["clear"], FeatureConfig.tuned())
    print("clear:", json.dumps(r))
    assert r["side_on_fully_visible"] >= 30
    assert r["found_within_10pct_rate"] >= MIN_RATE, r


def test_head_on_and_two_fish_run_and_are_reported(dives):
    for name in ("head_on", "two_fish"):
        r = score(dives[name], FeatureConfig.tuned())
        # Reported, not asserted: the thesis's assumptions fail in these presets.
        print(f"{name}:", json.dumps(r))
        assert r["frames"] > 0
