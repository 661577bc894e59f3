"""tune-gabor: fitting the Gabor parameters by gradient improves fish/background separation
and does at least as well as an independent grid search."""

import dataclasses
import json
import math

import numpy as np
import pytest

from fishtrack.core.config.features import FeatureConfig
from fishtrack.tune_gabor import fisher_score, load_feature_config, save_feature_config, tune_gabor

H = W = 64


def _striped_frames(phi_true: float, n: int = 3, seed: int = 0):
    """Noisy low-contrast frames with a patch of dark lines along (−sin φ, cos φ)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    frames, masks = [], []
    for i in range(n):
        cx, cy = 32 + rng.uniform(-4, 4), 32 + rng.uniform(-4, 4)
        # distance across the lines: along the x_phi axis (cos φ, sin φ)
        across = (xx - cx) * math.cos(phi_true) + (yy - cy) * math.sin(phi_true)
        along = -(xx - cx) * math.sin(phi_true) + (yy - cy) * math.cos(phi_true)
        patch = (np.abs(across) < 12) & (np.abs(along) < 14)
        lines = np.cos(2 * math.pi * across / 8.0) > 0.6
        img = 0.45 + 0.05 * rng.standard_normal((H, W))
        img = np.where(patch & lines, img - 0.25, img)
        frames.append(np.clip(img, 0, 1).astype(np.float32))
        masks.append(patch)
    return np.stack(frames), np.stack(masks)


def test_fit_improves_separation_and_beats_a_grid_search():
    phi_true = 0.5
    frames, masks = _striped_frames(phi_true)
    cfg = FeatureConfig()
    res = tune_gabor(frames, masks, cfg, max_steps=40)
    assert res["fitted_score"] > res["initial_score"] * 1.05
    g = res["gabor"]
    for v in (g.sigma_x, g.sigma_y, g.period):
        assert v > 0 and math.isfinite(v)
    # An independent brute-force search over the orientation alone (other parameters at the
    # thesis values) must not find a better filter than the 4-parameter gradient fit.
    from fishtrack_jax import preprocess

    enh, _ = preprocess.preprocess(frames, cfg.preprocess)
    grid = np.linspace(-math.pi / 2, math.pi / 2, 25)
    scores = [fisher_score(enh, masks, dataclasses.replace(cfg.gabor, orientation=float(p)))
              for p in grid]
    assert fisher_score(enh, masks, g) >= 0.98 * max(scores)
    # Scored on fresh frames, the fitted filter still separates better than the thesis's.
    f2, m2 = _striped_frames(phi_true, seed=1)
    enh2, _ = preprocess.preprocess(f2, cfg.preprocess)
    assert fisher_score(enh2, m2, g) > fisher_score(enh2, m2, cfg.gabor)


def test_config_json_round_trip_and_errors(tmp_path):
    g = dataclasses.replace(FeatureConfig().gabor, sigma_x=1.3, period=7.5)
    p = save_feature_config(tmp_path / "g.json", g, {"note": 1})
    cfg = load_feature_config(p)
    assert cfg.gabor == g
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"gabor": {"sigma_z": 1}}))
    with pytest.raises(ValueError, match="sigma_z"):
        load_feature_config(bad)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="junk.json"):
        load_feature_config(tmp_path / "junk.json")


def test_bad_input():
    frames, masks = _striped_frames(0.5, n=1)
    with pytest.raises(ValueError, match="disagree"):
        tune_gabor(frames, masks[:, :10])
    with pytest.raises(ValueError, match="no fish pixel"):
        tune_gabor(frames, np.zeros_like(masks))


def test_bank_keeps_its_layout_and_does_not_get_worse():
    frames, masks = _striped_frames(0.5, n=2)
    cfg = FeatureConfig.tuned()
    res = tune_gabor(frames, masks, cfg, max_steps=15)
    g = res["gabor"]
    assert g.n_orientations == cfg.gabor.n_orientations and g.zero_mean == cfg.gabor.zero_mean
    assert res["fitted_score"] >= res["initial_score"]
    # the bank's orientations stay evenly spread, rotated together
    diffs = np.diff(np.asarray(g.bank_orientations))
    np.testing.assert_allclose(diffs, math.pi / g.n_orientations, atol=1e-9)
