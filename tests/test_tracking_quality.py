"""The whole engine against synthetic truth on a held-out seed (the video-path presets were
set on seed 0): detection, image error, and fused range/bearing/depth with honest 2σ."""

import numpy as np
import pytest

import fishtrack


@pytest.fixture(scope="module")
def clear_run(tmp_path_factory):
    path = fishtrack.make_dive(tmp_path_factory.mktemp("q") / "clear", scenario="clear",
                               seconds=9.0, seed=7, size=(320, 240))
    dive = fishtrack.open_dive(path)
    tr = fishtrack.track(dive, batch_size=16, show_progress=False)
    return dive, tr, fishtrack.evaluate(tr, dive)


def test_clear_dive_detection_and_image_error(clear_run):
    _, _, ev = clear_run
    assert ev["eligible_frames"] > 100
    assert ev["detection_within_10pct_rate"] >= 0.90, ev
    assert ev["false_positive_rate"] <= 0.05, ev


def test_clear_dive_fused_state(clear_run):
    _, tr, ev = clear_run
    assert len(tr.contacts) >= 2, "the sonar should cross the fish about every 4 s"
    # Sonar contacts are sparse here (two in 9 s while the fish swims 1.25 → 0.72 → 1.34 m),
    # so the monocular range carries much of it; the estimation module's own tests check the
    # 5 cm target with a contact every sweep.
    assert ev["range_m_rmse"] <= 0.10, ev
    assert np.degrees(ev["bearing_rad_rmse"]) <= 1.0, ev
    assert ev["depth_m_rmse"] <= 0.05, ev
    # honest uncertainty: the truth inside the reported 2σ band most of the time
    for name in ("range_m", "bearing_rad", "depth_m"):
        assert ev[f"{name}_within_2sd"] >= 0.70, (name, ev)


def test_thesis_hold_last_rule_runs_and_is_reported(clear_run):
    dive, _, _ = clear_run
    tr = fishtrack.track(dive, batch_size=16, estimator="hold-last", show_progress=False)
    ev = fishtrack.evaluate(tr, dive)
    assert np.isfinite(ev["range_m_rmse"]) and ev["range_m_rmse"] < 0.5, ev


@pytest.mark.slow  # end to end through the CLI (~40-90 s); the commands' pieces are in test_fitting.py / test_tune_cli.py
def test_fit_fusion_end_to_end_feeds_back_into_run(clear_run, tmp_path):
    from fishtrack.cli.fit_fusion import run_fit_fusion
    from fishtrack.estimation_io import load_fusion_params

    dive, _, ev0 = clear_run
    path = run_fit_fusion(dive.path, tmp_path / "fusion.json", max_steps=30)
    fitted = load_fusion_params(path)
    for v in (fitted.pixel_sd_u_px, fitted.pixel_sd_v_px, fitted.mono_range_var_scale):
        assert np.isfinite(v) and v > 0
    tr = fishtrack.track(dive, batch_size=16, fusion_params=fitted, show_progress=False)
    ev = fishtrack.evaluate(tr, dive)
    assert np.isfinite(ev["range_m_rmse"]) and ev["range_m_rmse"] <= 0.15, ev
    assert np.degrees(ev["bearing_rad_rmse"]) <= 1.5, ev


def _heldout_detection_rate(dive, config) -> float:
    """The test's own measure on the CLI's documented held-out frames (every other frame that
    shows the fish, from the second; the first 4): fish found within 10 % of its true length."""
    from fishtrack.synth import load_truth_masks
    from fishtrack_jax import features

    masks = load_truth_masks(dive.path)
    visible = np.flatnonzero(masks.reshape(masks.shape[0], -1).any(axis=1))
    held = visible[1::2][:4]
    frames = {}
    for batch in dive.frames(32):
        for f, i in zip(batch.frames, batch.index):
            if int(i) in set(held.tolist()):
                frames[int(i)] = f
    obs = features.extract_features(np.stack([frames[int(i)] for i in held]), config)
    truth = dive.truth[held]
    xy = np.asarray(obs.position_xy, np.float64)
    err = np.hypot(xy[:, 0] - truth["x_px"], xy[:, 1] - truth["y_px"])
    return float(np.mean(np.asarray(obs.valid) & (err <= 0.10 * truth["length_px"])))


@pytest.mark.slow  # end to end through the CLI (~40-90 s); the commands' pieces are in test_fitting.py / test_tune_cli.py
def test_tune_gabor_cli_never_writes_a_worse_filter(clear_run, tmp_path):
    """The written filter finds the fish on the held-out frames at least as often as the
    preset it started from, measured here against the dive's truth (not the CLI's report)."""
    import json
    import subprocess
    import sys

    from fishtrack.core.config import FeatureConfig
    from fishtrack.tune_gabor import load_feature_config

    dive, _, _ = clear_run
    out = tmp_path / "gabor.json"
    r = subprocess.run([sys.executable, "-m", "fishtrack.cli", "tune-gabor", str(dive.path),
                        "--out", str(out), "--frames", "4", "--max-steps", "8"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    preset = FeatureConfig.tuned()  # the CLI's default --features
    written = load_feature_config(out, preset)  # what run --gabor-config reads
    # The file says which filter it holds, and holds that one.
    assert (written.gabor == preset.gabor) == (doc["kept"] == "start"), (doc, written.gabor)
    assert _heldout_detection_rate(dive, written) >= _heldout_detection_rate(dive, preset), doc
