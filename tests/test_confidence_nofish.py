"""No-fish behaviour of the Gabor path with its detection confidence (issue 12), slow.

* Synthetic dives without the target fish (``make_dive(target_fish=False)``; seeds no
  calibration used): valid in ≤ 2 % of frames.
* The real aquarium clip in ``shared/data/footage/`` (no largemouth bass in it; five other
  fish a frame): the frames the path marks valid lie on a fish box of ``detections.csv`` in
  ≥ 90 % of cases, or the path reports the fish absent in ≥ 95 % of frames. The video is read
  with OpenCV, independently of ``fishtrack.video``.
"""

import numpy as np
import pytest

from conftest import SHARED, require_shared
from fishtrack.confidence import gabor_confidence
from fishtrack.core.config.features import ConfidenceConfig, FeatureConfig

pytestmark = pytest.mark.slow
FOOTAGE = SHARED / "data" / "footage" / "aquarium"
BATCH = 16


def _gabor_valid(frames_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(valid after the confidence threshold, positions, confidence) of the Gabor path."""
    from fishtrack.backends import get

    ops = get("jax")
    cfg = FeatureConfig.tuned()
    parts: dict[str, list] = {}
    for s in range(0, len(frames_rgb), BATCH):
        chunk = frames_rgb[s:s + BATCH]
        m = len(chunk)
        if m < BATCH:
            chunk = np.concatenate([chunk, np.zeros((BATCH - m,) + chunk.shape[1:], chunk.dtype)])
        obs = ops.extract_features(chunk, cfg)._asdict()
        for k, v in obs.items():
            parts.setdefault(k, []).append(np.asarray(v)[:m])
    obs = {k: np.concatenate(v) for k, v in parts.items()}
    conf = gabor_confidence(obs, frames_rgb.shape[2])
    valid = obs["valid"] & (conf >= ConfidenceConfig().gabor_threshold)
    return valid, obs["position_xy"], conf


@pytest.mark.parametrize("scenario", ["clear", "murky", "seaweed", "occluded"])
def test_synthetic_dive_without_fish_is_rarely_valid(tmp_path, scenario):
    from fishtrack.dive import open_dive
    from fishtrack.synth import make_dive

    path = make_dive(tmp_path / scenario, scenario, seconds=4.0, seed=9001, fps=10.0,
                     sonar=False, target_fish=False)
    dive = open_dive(path)
    frames = np.concatenate([b.frames for b in dive.frames(BATCH)])
    valid, _, _ = _gabor_valid(frames)
    assert valid.mean() <= 0.02, f"{scenario}: valid in {valid.mean():.1%} of frames without a fish"


def test_real_clip_valid_frames_lie_on_a_fish_or_absent():
    import csv

    import cv2

    video = require_shared(FOOTAGE / "aquarium_640x360.mp4")
    boxes: dict[int, list] = {}
    with open(require_shared(FOOTAGE / "detections.csv")) as fh:
        for r in csv.DictReader(fh):
            boxes.setdefault(int(r["frame"]), []).append(
                [float(r["x0"]), float(r["y0"]), float(r["x1"]), float(r["y1"])])
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    cap.release()
    assert len(frames) == 418, f"{video}: read {len(frames)} frames, the README says 418"
    step = 2  # every other frame: half the time, the same scenes
    idx = np.arange(0, len(frames), step)
    valid, pos, _ = _gabor_valid(np.stack([frames[i] for i in idx]))
    absent = 1.0 - valid.mean()
    on_box = []
    for k in np.flatnonzero(valid):
        x, y = pos[k]
        on_box.append(any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in boxes.get(int(idx[k]), [])))
    share_on = float(np.mean(on_box)) if on_box else 1.0
    assert share_on >= 0.90 or absent >= 0.95, (
        f"valid in {valid.sum()} of {len(idx)} frames, {share_on:.0%} of them on a fish box; "
        f"absent in {absent:.1%}")
