"""Detection confidence (issue 12): the logistic fit, the reliability numbers, the Gabor
path's evidence against float64 numpy, and no-fish synthetic dives against the same dive
with the fish."""

import math

import numpy as np
import pytest

from fishtrack.confidence import (GABOR_CUES, SIFT_CUES, fit_logistic, gabor_confidence,
                                  gabor_cues, logistic, reliability_table, sift_confidence)
from fishtrack.core.config.features import ConfidenceConfig, FeatureConfig
from test_features import CASES, make_fish


def test_fit_logistic_recovers_known_model():
    rng = np.random.default_rng(0)
    n = 20000
    x = rng.normal(size=(n, 3)) * np.array([1.0, 5.0, 0.2]) + np.array([0.0, 10.0, 1.0])
    w_true, b_true = np.array([1.5, -0.4, 3.0]), 0.7
    p = 1.0 / (1.0 + np.exp(-(x @ w_true + b_true)))
    y = (rng.random(n) < p).astype(float)
    w, b = fit_logistic(x, y, l2=0.0)
    # standard errors from the Fisher information at the truth (float64 numpy)
    z = np.concatenate([x, np.ones((n, 1))], axis=1)
    se = np.sqrt(np.diag(np.linalg.inv((z * (p * (1 - p))[:, None]).T @ z)))
    assert (np.abs(np.append(w, b) - np.append(w_true, b_true)) < 4 * se).all(), (w, b, se)
    err = np.abs(logistic(x, w, b) - p)
    assert err.mean() < 0.02 and err.max() < 0.1


def test_fit_logistic_rejects_mismatched_input():
    with pytest.raises(ValueError, match="do not match"):
        fit_logistic(np.zeros((5, 2)), np.zeros(4))


def test_reliability_table_counts_by_hand():
    p = np.array([0.05, 0.15, 0.12, 0.95, 0.91, 0.55])
    y = np.array([0, 0, 1, 1, 1, 0])
    t = reliability_table(p, y, n_bins=10)
    assert t["count"] == [1, 2, 0, 0, 0, 1, 0, 0, 0, 2]
    np.testing.assert_allclose(t["observed"][1], 0.5)
    np.testing.assert_allclose(t["mean_predicted"][9], 0.93)
    ece = (1 * 0.05 + 2 * abs(0.5 - 0.135) + 1 * 0.55 + 2 * abs(1 - 0.93)) / 6
    np.testing.assert_allclose(t["ece"], ece)
    np.testing.assert_allclose(t["brier"], np.mean((p - y) ** 2))


def test_config_shapes_and_threshold_checked():
    cfg = ConfidenceConfig()
    assert len(cfg.gabor_weights) == len(GABOR_CUES)
    assert len(cfg.sift_weights) == len(SIFT_CUES)
    with pytest.raises(ValueError, match="gabor_threshold"):
        ConfidenceConfig(gabor_threshold=1.5)
    with pytest.raises(ValueError, match="10 Gabor weights"):
        ConfidenceConfig(gabor_weights=(1.0,))


@pytest.fixture(scope="module")
def maps():
    from fishtrack_jax import features as fj

    imgs = np.stack([make_fish(**c)[0] for c in CASES[:3]] + [np.zeros_like(make_fish()[0])])
    return fj.feature_maps(imgs, FeatureConfig.tuned())


def test_evidence_matches_float64_numpy(maps):
    obs, m = maps
    binary = np.asarray(m.binary, np.float64)
    norm = np.asarray(m.response, np.float64)
    roi = np.asarray(obs.roi)
    ev = np.asarray(obs.evidence, np.float64)
    ring = FeatureConfig().evidence_ring_px
    found = np.asarray(obs.tail_valid) | np.asarray(obs.body_valid)
    assert found[:3].sum() >= 2 and not found[3]
    for k in np.flatnonzero(found):
        x0, y0, x1, y1 = roi[k]
        h, w = binary.shape[1:]
        box = np.zeros((h, w), bool)
        box[y0:y1 + 1, x0:x1 + 1] = True
        big = np.zeros((h, w), bool)
        big[max(y0 - ring, 0):y1 + ring + 1, max(x0 - ring, 0):x1 + ring + 1] = True
        around = big & ~box
        want = [binary[k][box].sum(), binary[k].sum(), norm[k][box].mean(), norm[k][around].mean()]
        np.testing.assert_allclose(ev[k], want, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(ev[~found], 0.0)


def test_confidence_in_unit_interval_zero_where_invalid(maps):
    obs, _ = maps
    d = {k: np.asarray(v) for k, v in obs._asdict().items()}
    cues = gabor_cues(d, 160)
    assert cues.shape == (4, len(GABOR_CUES)) and np.isfinite(cues).all()
    c = gabor_confidence(d, 160)
    assert ((c >= 0) & (c <= 1)).all()
    assert c[3] == 0.0  # the black frame
    d["valid"] = np.zeros(4, bool)
    np.testing.assert_array_equal(gabor_confidence(d, 160), 0.0)


def test_sift_confidence_zero_where_invalid_and_monotone_in_inliers():
    cols = {"valid": np.array([True, True, True, False]),
            "confidence": np.array([0.9, 0.9, 0.2, 0.9]),
            "n_inliers": np.array([30, 5, 5, 30]), "n_matches": np.array([40, 40, 40, 40]),
            "lost": np.array([False, False, False, False])}
    c = sift_confidence(cols)
    assert c[3] == 0.0 and ((c >= 0) & (c <= 1)).all()
    assert c[0] >= c[2]


@pytest.fixture(scope="module")
def fish_and_nofish(tmp_path_factory):
    from fishtrack.dive import open_dive
    from fishtrack.synth import load_truth_masks, make_dive

    root = tmp_path_factory.mktemp("nofish")
    kw = dict(scenario="seaweed", seconds=0.3, seed=7, size=(96, 72), fps=10.0, sonar=False)
    a = make_dive(root / "fish", **kw)
    b = make_dive(root / "nofish", target_fish=False, **kw)
    return open_dive(a), open_dive(b), load_truth_masks(a), load_truth_masks(b)


def test_nofish_dive_truth_and_metadata(fish_and_nofish):
    _, nofish, _, masks = fish_and_nofish
    t = nofish.truth
    assert not t["visible"].astype(bool).any()
    assert np.isnan(t["x_px"]).all() and np.isnan(t["range_m"]).all()
    assert not masks.any()
    assert nofish.metadata.synthetic["target_fish"] is False
    assert nofish.sonar_capture_path is None


def test_nofish_dive_differs_only_where_the_fish_was(fish_and_nofish):
    import cv2

    fish, nofish, masks, _ = fish_and_nofish
    a = next(iter(fish.frames(8))).frames.astype(int)
    b = next(iter(nofish.frames(8))).frames.astype(int)
    assert a.shape == b.shape and masks[:len(a)].any()
    for k in range(len(a)):
        # the fish's pixels, widened by the blur (σ ≈ 0.2 px here) and the fish's
        # semi-transparent fins' antialiasing: 3 px
        near = cv2.dilate(masks[k].astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        diff = np.abs(a[k] - b[k]).max(axis=-1)
        assert diff[~near].max() == 0, f"frame {k}: background changed"
        assert diff[masks[k]].mean() > 2, f"frame {k}: no fish drawn in the fish dive"


def test_track_carries_confidence_and_gates_valid(fish_and_nofish):
    from fishtrack import track

    fish, nofish, _, _ = fish_and_nofish
    thr = ConfidenceConfig().gabor_threshold
    for dive in (fish, nofish):
        cols = track(dive, estimator="none", show_progress=False, batch_size=4).columns
        c = cols["confidence"]
        assert len(c) == dive.n_frames and ((c >= 0) & (c <= 1)).all()
        assert not (cols["valid"] & (c < thr)).any()
    # a threshold of 1 leaves nothing valid
    cols = track(fish, estimator="none", show_progress=False, batch_size=4,
                 confidence_config=ConfidenceConfig(gabor_threshold=1.0)).columns
    assert not cols["valid"].any()


def test_the_paths_thresholds_sit_at_or_above_the_filters_floor():
    # one concept, two places it is applied: the video paths invalidate frames below their
    # calibrated thresholds, the EKF rejects rows below its floor (FusionConfig); a path
    # threshold under the floor would let the filter silently drop frames the path kept
    from fishtrack.core.config import ConfidenceConfig, FusionConfig

    floor = FusionConfig().min_video_confidence
    assert ConfidenceConfig().gabor_threshold >= floor
    assert ConfidenceConfig().sift_threshold >= floor


def test_the_threshold_rule_picks_the_smallest_threshold_reaching_the_precision():
    from benchmarks.calibrate_confidence import rule_threshold

    # 10 frames per level: at p = 0.5 half are on the fish, 0.6 → 8 of 10, 0.7 → all.
    p = np.repeat([0.5, 0.6, 0.7], 10)
    labels = np.concatenate([np.r_[np.ones(5), np.zeros(5)], np.r_[np.ones(8), np.zeros(2)],
                             np.ones(10)])
    r = rule_threshold(p, labels, grid=(0.5, 0.6, 0.7), precision=0.9)
    # kept at 0.5: 23 of 30 on the fish (0.767); at 0.6: 18 of 20 (0.9): the rule's answer
    assert r["threshold"] == 0.6
    rows = {row["threshold"]: row for row in r["grid"]}
    assert rows[0.5]["precision"] == pytest.approx(23 / 30)
    assert rows[0.6]["kept"] == 20 and rows[0.6]["recall"] == pytest.approx(18 / 23)
    assert rows[0.7]["precision"] == 1.0
    # none reaches 0.95 except 0.7; none at all when nothing is on the fish
    assert rule_threshold(p, labels, grid=(0.5, 0.6), precision=0.95)["threshold"] is None
    assert rule_threshold(p, np.zeros(30), grid=(0.5, 0.6, 0.7))["threshold"] is None
