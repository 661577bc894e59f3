"""The Gabor path's image position against the true body centre (issue 12, thesis §5.2), slow.

Synthetic dives with exact truth (``fishtrack.synth``; seeds the position model was not
fitted on — it was fitted on seeds 100–103): on side-on, fully visible frames where the path
is valid and on the fish, the median |error| is ≤ 3 % of the fish's length, and the mean
error vector in every heading bin (8 bins, ≥ 5 frames) is ≤ 1 % of the length.
"""

import numpy as np
import pytest

from fishtrack.core.config.features import FeatureConfig

pytestmark = pytest.mark.slow
BATCH = 16


@pytest.fixture(scope="module")
def errors(tmp_path_factory):
    from fishtrack.backends import get
    from fishtrack.dive import open_dive
    from fishtrack.synth import make_dive

    root = tmp_path_factory.mktemp("bias")
    ops = get("jax")
    cfg = FeatureConfig.tuned()
    rows = []
    for scenario, seed in (("clear", 301), ("clear", 302), ("occluded", 303), ("two_fish", 304),
                           ("murky", 305)):
        dive = open_dive(make_dive(root / f"{scenario}{seed}", scenario, seconds=6.0, seed=seed,
                                   fps=10.0, sonar=False))
        pos, valid = [], []
        for b in dive.frames(BATCH):
            f = b.frames
            m = len(f)
            if m < BATCH:
                f = np.concatenate([f, np.zeros((BATCH - m,) + f.shape[1:], f.dtype)])
            obs = ops.extract_features(f, cfg)
            pos.append(np.asarray(obs.position_xy)[:m])
            valid.append(np.asarray(obs.valid)[:m])
        pos, valid = np.concatenate(pos).astype(np.float64), np.concatenate(valid)
        t = dive.truth
        L = np.asarray(t["length_px"], np.float64)
        ex = pos[:, 0] - t["x_px"]
        ey = pos[:, 1] - t["y_px"]
        sel = (valid & t["side_on"].astype(bool) & t["fully_visible"].astype(bool)
               & (np.hypot(ex, ey) <= 0.25 * L))
        rows.append(np.stack([ex[sel], ey[sel], L[sel], t["heading_rad"][sel]], axis=1))
    return np.concatenate(rows)


def test_median_position_error_within_3_percent_of_length(errors):
    ex, ey, L, _ = errors.T
    assert len(L) >= 100
    med = float(np.median(np.hypot(ex, ey) / L))
    assert med <= 0.03, f"median |error| {med:.2%} of the length"


@pytest.mark.xfail(strict=True, reason="issue 12 target not reached (held-out worst heading bin "
                   "3.0 % L, calibration 1.6 %): the 45° bins split the side-on frames by the yaw's "
                   "sign, and perspective moves any image-anchored point by ~(L/4)·sin(yaw)/Z of the "
                   "fish length with that sign — even the true silhouette's extent midpoint moves "
                   "2.6-3.9 % L between yaw bins (benchmarks/position_bias_sources.py); the rest is "
                   "the body line's far end (along error -3.6 % to +2.9 % L over its length's "
                   "terciles). See README 'When there is no fish'")
def test_no_heading_dependent_offset_above_1_percent(errors):
    ex, ey, L, hd = errors.T
    edges = np.linspace(-np.pi, np.pi, 9)
    idx = np.clip(np.digitize(hd, edges[1:-1]), 0, 7)
    worst = 0.0
    for b in range(8):
        m = idx == b
        if m.sum() >= 5:
            worst = max(worst, float(np.hypot(np.mean(ex[m] / L[m]), np.mean(ey[m] / L[m]))))
    assert worst <= 0.01, f"heading-bin mean offset {worst:.2%} of the length"
