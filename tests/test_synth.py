"""Synthetic dives: determinism, exact projection truth, rendering statistics, presets
(issue 2, item 6)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fishtrack.core.config.camera import FishPrior
from fishtrack.dive import open_dive
from fishtrack.synth import (
    SCENARIOS,
    TRUTH_COLUMNS,
    FishTrajectory,
    get_scenario,
    load_truth_masks,
    make_dive,
)
from fishtrack.synth import _make
from fishtrack.cli.synth import add_parser, parse_size, run

CONTRACT_PREFIX = ("frame,time_s,visible,x_px,y_px,range_m,bearing_rad,depth_m,heading_rad,"
                   "length_px")
EXTRA = ("side_on,fully_visible,bbox_x,bbox_y,bbox_w,bbox_h,x_cam_m,y_cam_m,z_cam_m,tail_x0,"
         "tail_y0,tail_x1,tail_y1,body_x0,body_y0,body_x1,body_y1,tail_length_px,"
         "body_width_px")


def _all_frames(dive) -> np.ndarray:
    return np.concatenate([b.frames for b in dive.frames(batch_size=32)])


def _gray(frames: np.ndarray) -> np.ndarray:
    """Eq. 2.1 grayscale in [0, 1], float64."""
    f = frames.astype(np.float64) / 255.0
    return 0.30 * f[..., 0] + 0.59 * f[..., 1] + 0.11 * f[..., 2]


@pytest.fixture(scope="session")
def clear_dive(tmp_path_factory) -> Path:
    return make_dive(tmp_path_factory.mktemp("clear"), "clear", seconds=1.5, seed=0,
                     sonar=False)


@pytest.fixture(scope="session")
def clear_data(clear_dive):
    dive = open_dive(clear_dive)
    return dive, dive.truth, _all_frames(dive), load_truth_masks(clear_dive)


def test_folder_layout_and_metadata(clear_dive, clear_data):
    dive, truth, frames, masks = clear_data
    meta = dive.metadata
    assert (clear_dive / "metadata.json").is_file() and (clear_dive / "truth.csv").is_file()
    assert meta.fps == 30.0 and meta.n_frames == 45 and (meta.width, meta.height) == (320, 240)
    assert meta.synthetic["scenario"] == "clear" and meta.synthetic["seed"] == 0
    assert meta.camera_mounting.translation_m == (0.20, 0.0, 0.05)
    assert meta.sonar_mounting.translation_m == (0.15, 0.0, -0.10)
    header = (clear_dive / "truth.csv").read_text().splitlines()[0]
    assert header.startswith(CONTRACT_PREFIX + "," + EXTRA)
    assert tuple(header.split(",")) == TRUTH_COLUMNS
    assert frames.shape == (45, 240, 320, 3) and masks.shape == (45, 240, 320)
    assert len(truth) == 45 and dive.problems == []


def test_same_seed_same_dive_other_seed_differs(tmp_path, clear_data):
    _, truth, frames, masks = clear_data
    again = open_dive(make_dive(tmp_path / "a", "clear", seconds=0.5, seed=0, sonar=False))
    # Frame k depends only on (seed, k): a shorter dive is a prefix of the longer one.
    np.testing.assert_array_equal(_all_frames(again), frames[:15])
    for name in TRUTH_COLUMNS:
        np.testing.assert_array_equal(again.truth[name], truth[name][:15], err_msg=name)
    np.testing.assert_array_equal(load_truth_masks(again.path), masks[:15])
    other = open_dive(make_dive(tmp_path / "b", "clear", seconds=0.5, seed=1, sonar=False))
    assert not np.array_equal(_all_frames(other), frames[:15])
    assert not np.allclose(other.truth["x_cam_m"], truth["x_cam_m"][:15])


def test_projection_truth_is_exact(clear_data):
    dive, t, _, _ = clear_data
    cam = dive.metadata.camera
    X, Y, Z = t["x_cam_m"], t["y_cam_m"], t["z_cam_m"]
    np.testing.assert_allclose(t["x_px"], cam.cx + cam.focal_px * Y / X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t["y_px"], cam.cy + cam.focal_px * Z / X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t["range_m"], np.sqrt(X**2 + Y**2 + Z**2), rtol=1e-12)
    np.testing.assert_allclose(t["bearing_rad"], np.arctan2(Y, X), rtol=1e-12)
    np.testing.assert_array_equal(t["depth_m"], Z)
    np.testing.assert_allclose(t["time_s"], t["frame"] / dive.metadata.fps, rtol=1e-12)
    # The truth is the scenario's trajectory evaluated at the frame times.
    state = get_scenario("clear").primary_trajectory(0).state(t["time_s"])
    np.testing.assert_allclose(np.stack([X, Y, Z], 1), state.position_m, rtol=1e-12)
    np.testing.assert_allclose(t["heading_rad"], state.heading_rad, rtol=1e-12)


def test_mask_matches_truth(clear_data):
    dive, t, frames, masks = clear_data
    sel = t["visible"] & t["fully_visible"]
    assert sel.sum() >= 0.8 * len(t)
    for k in np.nonzero(sel)[0]:
        ys, xs = np.nonzero(masks[k])
        # The body centre is on the fish; the mask centroid lies behind it (the tail adds
        # area at the back) but well within a fifth of the fish's length.
        assert masks[k][int(round(t["y_px"][k])), int(round(t["x_px"][k]))]
        d = math.hypot(xs.mean() - t["x_px"][k], ys.mean() - t["y_px"][k])
        assert d < 0.2 * t["length_px"][k], (k, d)
        # The bounding box encloses the mask.
        assert xs.min() >= t["bbox_x"][k] and xs.max() < t["bbox_x"][k] + t["bbox_w"][k]
        assert ys.min() >= t["bbox_y"][k] and ys.max() < t["bbox_y"][k] + t["bbox_h"][k]
        # The mask's horizontal extent is the projected length for a side-on fish.
        if t["side_on"][k]:
            extent = xs.max() - xs.min() + 1
            assert abs(extent - t["length_px"][k] * abs(math.sin(t["heading_rad"][k]))) \
                < 0.1 * t["length_px"][k] + 2, k


def test_feature_sizes_scale_with_range(clear_data):
    dive, t, _, _ = clear_data
    f, fish = dive.metadata.camera.focal_px, dive.metadata.fish
    side = t["side_on"].astype(bool)
    assert side.sum() > 0.8 * len(t)
    X, h = t["x_cam_m"][side], t["heading_rad"][side]
    # length_px ≈ f·L·|sin h| / X (small pitch and bearing; perspective is first order).
    np.testing.assert_allclose(t["length_px"][side], f * fish.length_m * np.abs(np.sin(h)) / X,
                               rtol=0.08)
    np.testing.assert_allclose(t["tail_length_px"][side], f * fish.tail_length_m / X, rtol=0.08)
    np.testing.assert_allclose(t["body_width_px"][side], f * fish.body_line_width_m / X,
                               rtol=0.08)
    # The tail line is (nearly) vertical and meets the body line at its rear end.
    assert np.all(np.abs(t["tail_x1"] - t["tail_x0"]) < 0.3 * t["tail_length_px"])
    mid = np.stack([(t["tail_x0"] + t["tail_x1"]) / 2, (t["tail_y0"] + t["tail_y1"]) / 2], 1)
    # (Projection does not keep midpoints exactly; 0.05 px is far below a pixel.)
    np.testing.assert_allclose(mid, np.stack([t["body_x1"], t["body_y1"]], 1), atol=0.05)


def test_range_and_view(clear_data):
    _, t, _, _ = clear_data
    assert np.all((t["range_m"] >= 0.5) & (t["range_m"] <= 2.0))
    # Long-run: every seed stays 0.5–2 m away and mostly inside a 60° × 46° view.
    times = np.arange(0.0, 300.0, 0.1)
    for seed in range(5):
        st = FishTrajectory(seed=seed).state(times)
        p = st.position_m
        r = np.linalg.norm(p, axis=1)
        assert r.min() >= 0.5 and r.max() <= 2.0
        assert np.all(np.abs(np.arctan2(p[:, 1], p[:, 0])) < math.radians(30))
        assert np.all(np.abs(np.arctan2(p[:, 2], p[:, 0])) < math.radians(23))
        assert np.linalg.norm(st.velocity_m_s, axis=1).max() < 0.8
    # Smooth: the velocity is the derivative of the position (central differences, 10 ms).
    fine = np.arange(0.0, 20.0, 0.01)
    st = FishTrajectory(seed=0).state(fine)
    fd = np.gradient(st.position_m, fine, axis=0)
    np.testing.assert_allclose(st.velocity_m_s[1:-1], fd[1:-1], atol=1e-4)


def test_low_contrast_underwater_look(clear_data):
    _, t, frames, masks = clear_data
    g = _gray(frames)
    p5, p50, p95 = np.percentile(g.reshape(len(g), -1), [5, 50, 95], axis=1)
    assert np.all(p95 - p5 < 0.35)
    assert np.all((p50 > 0.1) & (p50 < 0.3))
    # Veiling light is non-uniform: the top of the frame is brighter than the bottom
    # (mildly in "clear"; "murky" is checked in test_every_scenario_renders).
    assert np.all(g[:, :40].mean(axis=(1, 2)) > g[:, -40:].mean(axis=(1, 2)) + 0.004)


def test_tail_and_body_bands_are_dark(clear_data):
    _, t, frames, masks = clear_data
    g = _gray(frames)
    for k in range(0, len(t), 5):
        if not (t["fully_visible"][k] and t["side_on"][k]):
            continue
        on_fish = g[k][masks[k]].mean()
        s = np.linspace(0.15, 0.85, 20)
        tx = np.round(t["tail_x0"][k] + s * (t["tail_x1"][k] - t["tail_x0"][k])).astype(int)
        ty = np.round(t["tail_y0"][k] + s * (t["tail_y1"][k] - t["tail_y0"][k])).astype(int)
        bx = np.round(t["body_x0"][k] + s * (t["body_x1"][k] - t["body_x0"][k])).astype(int)
        by = np.round(t["body_y0"][k] + s * (t["body_y1"][k] - t["body_y0"][k])).astype(int)
        assert g[k][ty, tx].mean() < on_fish - 0.04, k
        assert g[k][by, bx].mean() < on_fish - 0.02, k


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_every_scenario_renders(tmp_path, scenario):
    path = make_dive(tmp_path / scenario, scenario, seconds=0.4, seed=3, sonar=False)
    dive = open_dive(path)
    t = dive.truth
    frames = _all_frames(dive)
    assert frames.shape == (12, 240, 320, 3) and len(t) == 12
    g = _gray(frames)
    p5, p95 = np.percentile(g, [5, 95])
    assert p95 - p5 < 0.35
    assert np.all(np.isfinite(t["x_px"])) and np.all(t["visible"])
    if scenario == "head_on":
        assert not t["side_on"].any()
        assert np.all(np.abs(np.cos(t["heading_rad"])) > math.cos(math.radians(30)))
    if scenario == "occluded":
        # The kelp passes over the fish mid-dive: visible, but not fully.
        mid = len(t) // 2
        assert t["visible"][mid] and not t["fully_visible"][mid]
    if scenario == "murky":
        assert g[:, :40].mean() > g[:, -40:].mean() + 0.05
    if scenario == "seaweed":
        # Weed and floor darken the bottom rows' texture: more local variance there.
        assert g[:, -30:].std() > g[:, 100:130].std()


def test_640x480_preset_is_20hz(tmp_path):
    dive = open_dive(make_dive(tmp_path / "big", size=(640, 480), seconds=0.25, sonar=False))
    assert dive.metadata.fps == 20.0 and dive.n_frames == 5
    batch = next(iter(dive.frames(batch_size=8)))
    assert batch.frames.shape == (5, 480, 640, 3)
    t = dive.truth
    cam = dive.metadata.camera
    np.testing.assert_allclose(t["x_px"], cam.cx + cam.focal_px * t["y_cam_m"] / t["x_cam_m"])
    # Twice the resolution, twice the pixels per metre.
    assert cam.focal_px == pytest.approx(2 * make_focal_320())


def make_focal_320() -> float:
    return 160.0 / math.tan(math.radians(30.0))


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="clear"):
        make_dive(tmp_path / "x", scenario="sunny")
    with pytest.raises(ValueError):
        make_dive(tmp_path / "x", seconds=0)
    with pytest.raises(ValueError):
        make_dive(tmp_path / "x", fps=-1)


def test_sonar_hook_is_called_and_recorded(tmp_path, monkeypatch):
    calls = {}

    def fake_writer(dive_dir, trajectory, metadata, seconds, seed):
        calls.update(dir=dive_dir, traj=trajectory, meta=metadata, seconds=seconds, seed=seed)
        (dive_dir / "sonar.ftsonar").write_bytes(b"x")
        (dive_dir / "sonar_truth.csv").write_text("time_s,bearing_rad,in_beam,range_m\n")
        return {"capture": "sonar.ftsonar", "range_m": 5.0}

    monkeypatch.setattr(_make, "_sonar_writer", lambda: fake_writer)
    path = make_dive(tmp_path / "s", seconds=0.1, seed=4)
    meta = json.loads((path / "metadata.json").read_text())
    assert meta["sonar"] == {"capture": "sonar.ftsonar", "range_m": 5.0}
    assert meta["sonar_truth"] == "sonar_truth.csv"
    assert calls["seed"] == 4 and calls["seconds"] == 0.1 and calls["dir"] == path
    assert isinstance(calls["traj"], FishTrajectory) and calls["meta"].fps == 30.0
    dive = open_dive(path)
    assert dive.sonar_capture_path == path / "sonar.ftsonar"
    # sonar=False skips it.
    calls.clear()
    path = make_dive(tmp_path / "n", seconds=0.1, sonar=False)
    assert not calls and json.loads((path / "metadata.json").read_text())["sonar"] == {
        "capture": None}


def test_real_sonar_half_when_available(tmp_path):
    # Integration with the sonar writer (fishtrack.sonar.synth), which ships with the package.
    dive = open_dive(make_dive(tmp_path / "s", seconds=1.0, seed=2))
    assert dive.sonar_capture_path is not None and dive.sonar_capture_path.is_file()
    assert dive.sonar_truth is not None and len(dive.sonar_truth) > 0
    pings = dive.sonar_pings()
    assert len(pings) > 0


def test_sonar_sweep_period_is_the_dives_own(tmp_path):
    # issue 12's calibration sets vary the sonar's sweep per dive (fewer contacts per second):
    # the head takes sonar_sweep_s per sector, so over the same second it pings half as often
    # at 8 s as at the thesis's 4 s, and the metadata records the period
    fast = open_dive(make_dive(tmp_path / "f", seconds=1.0, seed=2, size=(32, 24)))
    slow = open_dive(make_dive(tmp_path / "s", seconds=1.0, seed=2, size=(32, 24), sonar_sweep_s=8.0))
    assert fast.metadata.sonar["sweep_s"] == 4.0 and slow.metadata.sonar["sweep_s"] == 8.0
    n_fast, n_slow = len(fast.sonar_truth), len(slow.sonar_truth)
    assert n_slow == pytest.approx(n_fast / 2, abs=1), (n_fast, n_slow)
    with pytest.raises(ValueError, match="sonar_sweep_s must be positive, got -1"):
        make_dive(tmp_path / "x", seconds=0.1, sonar_sweep_s=-1.0)


def test_no_sonar_means_no_pings(clear_data):
    dive = clear_data[0]
    assert dive.sonar_capture_path is None and dive.sonar_pings() is None
    assert dive.sonar_truth is None


def test_cli_synth(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="fishtrack")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["synth", str(tmp_path / "c"), "--scenario", "murky",
                              "--seconds", "0.2", "--seed", "2", "--size", "160x120",
                              "--fps", "15", "--no-sonar", "--quiet"])
    assert run(args) == 0
    meta = json.loads((tmp_path / "c" / "metadata.json").read_text())
    assert meta["width"] == 160 and meta["fps"] == 15.0 and meta["n_frames"] == 3
    assert meta["synthetic"]["scenario"] == "murky"
    assert parse_size("640x480") == (640, 480)
    with pytest.raises(argparse.ArgumentTypeError):
        parse_size("big")


def test_custom_fish_prior_is_rendered(tmp_path):
    fish = FishPrior(length_m=0.40, tail_length_m=0.12)
    dive = open_dive(make_dive(tmp_path / "f", seconds=0.1, fish=fish, sonar=False))
    assert dive.metadata.fish == fish
    t = dive.truth
    f = dive.metadata.camera.focal_px
    np.testing.assert_allclose(t["tail_length_px"], f * 0.12 / t["x_cam_m"], rtol=0.08)
