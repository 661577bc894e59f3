"""Tracking presets of `fishtrack.synth` (issue 11): shapes, exact truth against the rendered
pixels, the camera homography against warped frames, the approach's growth, crossings, bad
input. Small sizes and few frames; the 1920x1080 render is marked slow."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import types

import cv2
import numpy as np
import pytest

from fishtrack.synth import (
    TRACKING_PRESETS,
    TrackingScene,
    get_tracking_preset,
    tracking_sequence,
)
from fishtrack.synth import textures as textures_module
from fishtrack.cli.synth import add_parser, run
from fishtrack.synth.presets import CameraMotion, Distractors
from fishtrack.synth.sequence import CAMERA_COLUMNS, TRACK_TRUTH_COLUMNS

SMALL = (320, 180)


def _clean(name: str, **camera) -> object:
    """The preset with noise, optical blur, vignetting and the veiling gradient off (and the
    camera fields given), so that pixels can be compared exactly or warped."""
    p = get_tracking_preset(name)
    water = dataclasses.replace(p.water, noise_sd=0.0, blur_sigma_px=0.0, vignette=0.0,
                                veil_top_gain=0.0)
    return dataclasses.replace(p, water=water, camera=dataclasses.replace(p.camera, **camera))


@pytest.mark.parametrize("name", sorted(TRACKING_PRESETS))
def test_every_preset_renders_small(name):
    frames, truth = tracking_sequence(name, seed=1, size=SMALL, seconds=0.1)
    assert isinstance(frames, types.GeneratorType)          # streaming, not a list
    images = list(frames)
    assert len(images) == truth.n_frames == 3
    for im in images:
        assert im.shape == (180, 320, 3) and im.dtype == np.uint8
        assert 20 < im.mean() < 235 and im.std() > 5       # a textured, exposed image
    F = TRACKING_PRESETS[name].n_fish
    assert 4 <= F <= 5 and truth.n_fish == F and truth.target_id == 0
    assert truth.boxes.shape == (3, F, 4) and truth.homography.shape == (3, 3, 3)
    assert all(s.startswith("skimage.data.") for s in truth.textures), truth.textures
    # In frame <=> a box; visibility is a fraction of the silhouette.
    np.testing.assert_array_equal(np.isfinite(truth.boxes[..., 0]),
                                  np.isfinite(truth.boxes).all(-1))
    assert ((truth.visible_fraction >= 0) & (truth.visible_fraction <= 1)).all()
    assert not (truth.visible & ~np.isfinite(truth.boxes[..., 0])).any()


@pytest.mark.parametrize("size", [(640, 360), (1280, 720),
                                  pytest.param((1920, 1080), marks=pytest.mark.slow)])
def test_preset_renders_at_each_size(size):
    scene = TrackingScene("aquarium_pan", seed=0, size=size, seconds=1 / 30)
    image = scene.render(0)
    assert image.shape == (size[1], size[0], 3) and image.dtype == np.uint8
    # The same scene at another size: the target's box scales with the width.
    small = TrackingScene("aquarium_pan", seed=0, size=(640, 360), seconds=1 / 30)
    ratio = scene.truth.target_boxes[0, 2] / small.truth.target_boxes[0, 2]
    assert abs(ratio - size[0] / 640) < 0.06 * size[0] / 640


def test_same_seed_same_sequence():
    a = TrackingScene("aquarium_crossing", seed=3, size=SMALL, seconds=0.2)
    b = TrackingScene("aquarium_crossing", seed=3, size=SMALL, seconds=0.2)
    c = TrackingScene("aquarium_crossing", seed=4, size=SMALL, seconds=0.2)
    np.testing.assert_array_equal(a.render(5), b.render(5))
    np.testing.assert_array_equal(a.truth.boxes, b.truth.boxes)
    assert not np.array_equal(a.truth.boxes, c.truth.boxes, equal_nan=True)


@pytest.mark.parametrize("name", ["aquarium_pan", "seagrass_approach"])
def test_truth_boxes_hold_exactly_the_rendered_fish(name):
    # Render each frame with and without fish i: the pixels it changes are its own. They lie
    # in its truth box grown by the soft rim of sub-half coverage (a bilinear warp of a
    # pyramid level: at most 2 px), and the box is tight (to the same rim): each of its
    # edges holds a changed pixel. `test_layers_and_visible_fraction_agree` pins the box to
    # the mask exactly.
    # Occlusion: the pixels the truth calls hidden by a nearer fish (away from its soft
    # edge) do not change, and those it calls visible do.
    scene = TrackingScene(_clean(name, exposure=0.0), seed=2, size=SMALL, seconds=2.0)
    t = scene.truth
    checked = 0
    kernel = np.ones((5, 5), np.uint8)
    for k in (0, 20, 33, 45):
        full, layers = scene.render(k, layers=True)
        full = full.astype(np.int16)
        for i in range(t.n_fish):
            box = t.boxes[k, i]
            without = scene.render(k, hide=(i,)).astype(np.int16)
            changed = np.abs(full - without).max(axis=-1) > 0
            hidden = cv2.erode((layers.full[i] & ~layers.visible[i]).astype(np.uint8), kernel)
            assert not changed[hidden > 0].any(), (k, i)
            shown = cv2.erode(layers.visible[i].astype(np.uint8), kernel) > 0
            if shown.any():
                assert changed[shown].mean() > 0.95, (k, i)
            if not np.isfinite(box[0]):
                assert not changed.any(), (k, i)
                continue
            x, y, w, h = (int(v) for v in box)
            grown = np.zeros_like(changed)
            grown[max(0, y - 2):y + h + 2, max(0, x - 2):x + w + 2] = True
            assert not (changed & ~grown).any(), (k, i)
            if t.visible_fraction[k, i] > 0.9:    # not hidden by a nearer fish
                inner = changed[y:y + h, x:x + w]
                assert inner[0].any() and inner[-1].any(), (k, i)
                assert inner[:, 0].any() and inner[:, -1].any(), (k, i)
                checked += 1
    assert checked >= 5


def test_occlusion_among_fish_of_equal_depth():
    # Two crossing fish of the same depth meet at the same place and time: the truth's
    # visible masks must follow the drawing order there too.
    p = _clean("aquarium_crossing", exposure=0.0)
    p = dataclasses.replace(p, distractors=Distractors(crossing_times_s=(1.0, 1.0),
                                                       depths=(0.7, 0.7), offset=(0.0, 0.0)))
    scene = TrackingScene(p, seed=0, size=SMALL, seconds=1.2)
    full, layers = scene.render(30, layers=True)
    overlap = layers.full[1] & layers.full[2]
    assert overlap.sum() > 20
    kernel = np.ones((5, 5), np.uint8)
    for i in (1, 2):
        changed = np.abs(full.astype(int) - scene.render(30, hide=(i,))).max(-1) > 0
        hidden = cv2.erode((layers.full[i] & ~layers.visible[i]).astype(np.uint8), kernel)
        shown = cv2.erode((layers.visible[i] & overlap).astype(np.uint8), kernel) > 0
        assert not changed[hidden > 0].any(), i
        if shown.any():                         # the one drawn on top there
            assert changed[shown].mean() > 0.9, i    # similar fish: a few pixels coincide
    assert ((layers.full[1] & ~layers.visible[1]) | (layers.full[2] & ~layers.visible[2])
            )[overlap].all()                    # the overlap is hidden in one of them


def test_layers_and_visible_fraction_agree():
    scene = TrackingScene("aquarium_crossing", seed=0, size=SMALL, seconds=2.0)
    t = scene.truth
    for k in (15, 36, 57):
        _, layers = scene.render(k, layers=True)
        union = np.zeros(layers.full[0].shape, int)
        for i in range(t.n_fish):
            ys, xs = np.nonzero(layers.full[i])
            if len(xs):
                assert (xs.min(), ys.min(), xs.max() - xs.min() + 1,
                        ys.max() - ys.min() + 1) == tuple(t.boxes[k, i])
            assert not (layers.visible[i] & ~layers.full[i]).any()
            union += layers.visible[i]
        assert union.max() <= 1      # a pixel shows one fish at most


def test_camera_homography_maps_background_points():
    # No fish, no image-space shading: frame k must be frame 0 warped by the truth's
    # homography (to interpolation), and not frame 0 unwarped.
    scene = TrackingScene(_clean("aquarium_pan", exposure=0.0), seed=0, size=SMALL,
                          seconds=1.0)
    everyone = tuple(range(scene.truth.n_fish))
    f0 = scene.render(0, hide=everyone).astype(np.float32)
    for k in (10, 29):
        fk = scene.render(k, hide=everyone).astype(np.float32)
        H = scene.truth.frame_to_frame(0, k)
        warped = cv2.warpPerspective(f0, H, SMALL, flags=cv2.INTER_LINEAR)
        valid = cv2.warpPerspective(np.ones(f0.shape[:2], np.float32), H, SMALL,
                                    flags=cv2.INTER_NEAREST) > 0
        valid = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert valid.mean() > 0.6
        err = np.abs(warped - fk).mean(axis=-1)[valid].mean()
        unwarped = np.abs(f0 - fk).mean(axis=-1)[valid].mean()
        assert err < 2.5 and unwarped > 4 * err, (k, err, unwarped)
    # The pan moved the view: background points travel several pixels.
    corner = scene.truth.frame_to_frame(0, 29) @ np.array([0.0, 0.0, 1.0])
    assert np.hypot(*(corner[:2] / corner[2])) > 5


def test_homography_of_a_still_camera_is_identity():
    p = dataclasses.replace(get_tracking_preset("aquarium_crossing"), camera=CameraMotion())
    truth = TrackingScene(p, seed=0, size=SMALL, seconds=0.3).truth
    np.testing.assert_allclose(truth.homography, np.broadcast_to(np.eye(3), (9, 3, 3)),
                               atol=1e-12)


def test_approach_box_doubles_in_two_seconds():
    fps = 30.0
    truth = TrackingScene("seagrass_approach", seed=0, size=(640, 360), seconds=2.5).truth
    a, b = int(0.25 * fps), int(2.25 * fps)
    assert truth.target_visible[a] and truth.target_visible[b]
    wa, ha = truth.target_boxes[a, 2:]
    wb, hb = truth.target_boxes[b, 2:]
    growth = math.sqrt(wb * hb / (wa * ha))
    assert 1.8 <= growth <= 2.2, growth
    assert 1.8 <= wb / wa <= 2.2, (wa, wb)
    np.testing.assert_allclose(truth.lengths_px[b, 0] / truth.lengths_px[a, 0], 2.0)


@pytest.mark.parametrize("seed", [0, 7])
@pytest.mark.parametrize("name", sorted(TRACKING_PRESETS))
def test_similar_fish_cross_the_target(name, seed):
    truth = TrackingScene(name, seed=seed, size=SMALL, seconds=4.0).truth
    tgt = truth.target_boxes
    crossed = 0
    for i in range(truth.n_fish):
        if i == truth.target_id:
            continue
        b = truth.boxes[:, i]
        overlap = (np.minimum(tgt[:, 0] + tgt[:, 2], b[:, 0] + b[:, 2])
                   > np.maximum(tgt[:, 0], b[:, 0])) \
            & (np.minimum(tgt[:, 1] + tgt[:, 3], b[:, 1] + b[:, 3])
               > np.maximum(tgt[:, 1], b[:, 1]))
        crossed += bool(overlap.any())
        # Similar fish: within 15 % of the target's length (before any approach).
        assert abs(truth.lengths_px[0, i] / truth.lengths_px[0, 0] - 1) <= 0.15
    assert crossed >= 3, crossed
    # Nearer crossing fish hide part of the target: where the target stays wholly inside the
    # frame (its visible fraction then drops only by occlusion), it must drop.
    inside = (tgt[:, 0] > 0) & (tgt[:, 1] > 0) & (tgt[:, 0] + tgt[:, 2] < SMALL[0]) \
        & (tgt[:, 1] + tgt[:, 3] < SMALL[1])
    assert (truth.visible_fraction[inside, 0] < 0.9).any()


def test_diagonal_target_box_is_mostly_background():
    scene = TrackingScene("aquarium_pan", seed=0, size=(640, 360), seconds=2.0)
    fill = []
    for k in (10, 25, 40):
        _, layers = scene.render(k, layers=True)
        x, y, w, h = (int(v) for v in scene.truth.target_boxes[k])
        fill.append(layers.full[0][y:y + h, x:x + w].mean())
    assert max(fill) < 0.5, fill


@pytest.mark.parametrize("name", ["aquarium_pan", "handheld_shake"])
def test_target_leaves_and_reenters(name):
    vis = TrackingScene(name, seed=0, size=SMALL, seconds=4.0).truth.target_visible
    first_gone = np.argmax(~vis)
    assert vis[0] and not vis.all()
    assert vis[first_gone:].any(), "the target never comes back"
    assert (~vis).sum() >= 10          # out for a third of a second at least


def test_bad_preset_size_and_duration():
    with pytest.raises(ValueError, match="unknown tracking preset 'reef'.*aquarium_pan"):
        tracking_sequence("reef")
    with pytest.raises(ValueError, match="outside the presets' range"):
        tracking_sequence("aquarium_pan", size=(100, 50))
    with pytest.raises(ValueError, match="outside the presets' range"):
        tracking_sequence("aquarium_pan", size=(8000, 4000))
    with pytest.raises(ValueError, match="two integers"):
        tracking_sequence("aquarium_pan", size="640x360")
    with pytest.raises(ValueError, match="two integers"):
        tracking_sequence("aquarium_pan", size=(640.5, 360))
    with pytest.raises(ValueError, match="seconds must be positive"):
        tracking_sequence("aquarium_pan", seconds=0)
    with pytest.raises(ValueError, match="fps must be positive"):
        tracking_sequence("aquarium_pan", fps=-2)
    with pytest.raises(ValueError, match="one depth per crossing"):
        Distractors(crossing_times_s=(1.0,), depths=())
    scene = TrackingScene("aquarium_pan", size=SMALL, seconds=0.1)
    with pytest.raises(IndexError, match="frame 3 outside 0 … 2"):
        scene.render(3)


def test_textures_load_offline_and_fall_back(monkeypatch):
    for name in textures_module.TEXTURE_NAMES:
        tex = textures_module.natural_texture(name)
        assert tex.source == f"skimage.data.{name}"
        assert tex.image.dtype == np.float32 and tex.image.shape == (512, 512)
    # Without scikit-image: the procedural stand-in, said so in the source.
    import builtins

    real_import = builtins.__import__

    def no_skimage(name, *args, **kwargs):
        if name.startswith("skimage"):
            raise ImportError("no skimage here")
        return real_import(name, *args, **kwargs)

    textures_module._load.cache_clear()
    monkeypatch.setattr(builtins, "__import__", no_skimage)
    try:
        tex = textures_module.natural_texture("gravel")
        assert tex.source == "procedural:gravel" and tex.image.shape == (512, 512)
        assert 0.0 <= tex.image.min() and tex.image.max() <= 1.0 and tex.image.std() > 0.1
    finally:
        monkeypatch.undo()
        textures_module._load.cache_clear()
    with pytest.raises(ValueError, match="unknown texture 'moss'"):
        textures_module.natural_texture("moss")


def test_cli_writes_a_tracking_sequence(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="fishtrack")
    add_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "seq"
    args = parser.parse_args(["synth", str(out), "--scenario", "handheld_shake",
                              "--seconds", "0.1", "--size", "320x180", "--seed", "5",
                              "--quiet"])
    assert run(args) == 0
    meta = json.loads((out / "sequence.json").read_text())
    assert meta["preset"] == "handheld_shake" and meta["size"] == [320, 180]
    assert meta["n_frames"] == 3 and meta["target_id"] == 0
    with (out / "truth.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == TRACK_TRUTH_COLUMNS and len(rows) == 1 + 3 * meta["n_fish"]
    with (out / "camera.csv").open() as fh:
        cam = list(csv.reader(fh))
    assert tuple(cam[0]) == CAMERA_COLUMNS and len(cam) == 4
    np.testing.assert_allclose(np.array(cam[1][2:], float).reshape(3, 3), np.eye(3),
                               atol=1e-9)
    scene = TrackingScene("handheld_shake", seed=5, size=(320, 180), seconds=0.1)
    truth = scene.truth
    first = [r for r in rows[1:] if r[0] == "0" and r[3] == "1"][0]
    np.testing.assert_allclose([float(v) for v in first[6:10]], truth.target_boxes[0])
    cap = cv2.VideoCapture(str(out / meta["video"]))
    ok, bgr = cap.read()
    cap.release()
    assert ok and bgr.shape == (180, 320, 3)
    decoded = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(int)
    assert np.abs(decoded - scene.render(0)).mean() < 2.0
    # A bad size is refused with the range in the message, not a traceback.
    args = parser.parse_args(["synth", str(tmp_path / "bad"), "--scenario", "aquarium_pan",
                              "--size", "100x50", "--quiet"])
    assert run(args) == 1
    assert "outside the presets' range" in capsys.readouterr().err
