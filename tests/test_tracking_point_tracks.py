"""Point tracks labelled by motion continuity (``TrackerConfig.point_tracks``, issue 11, round 16).

Exact synthetic truth: over a still textured rock, the target (a textured ellipse) swims right
at 4 px a frame; an identical fish — the same texture, so descriptors and template cannot tell
them apart — swims down at 4 px a frame and crosses *in front of* the target's rear half
(frames ~6–16). The target's points that the crossing fish covers are dragged with it and leave
the target's label; the crossing fish's points, arriving with another velocity, never join it.
"""

import math

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.point_tracks import PointTracks, _moves_with, oriented_box_bounds
from _textures import blurred_noise as _texture
from _textures import ellipse_mask as _ellipse

W, H = 224, 160
FISH = (56, 26)                   # (length, height) px, both fish
TARGET_AT = np.array([24.0, 70.0])      # top-left corner, frame 0
TARGET_MOVE = np.array([4.0, 0.0])
OTHER_AT = np.array([62.0, 8.0])
OTHER_MOVE = np.array([0.0, 4.0])
N = 24


ROCK = 0.15 + 0.6 * _texture((H, W), 1, 1.2)
SKIN = 0.35 + 0.5 * _texture(FISH[::-1], 2, 1.2)   # one texture for both fish


def _boxes(k: int):
    """True (x, y, w, h) of the target and the crossing fish in frame k."""
    t = TARGET_AT + k * TARGET_MOVE
    o = OTHER_AT + k * OTHER_MOVE
    return np.r_[t, FISH], np.r_[o, FISH[::-1]]


def _frame(k: int) -> np.ndarray:
    """Frame k (float gray in [0, 1]): the rock, the target, the crossing fish in front
    (turned upright: it swims down)."""
    import cv2

    out = ROCK.copy()
    t, o = _boxes(k)
    m = np.float32([[1, 0, t[0]], [0, 1, t[1]]])
    a = cv2.warpAffine(_ellipse(FISH), m, (W, H))
    out = out * (1 - a) + cv2.warpAffine(SKIN, m, (W, H)) * a
    # The crossing fish: the same skin turned by 90° (rows become columns).
    mo = np.float32([[1, 0, o[0]], [0, 1, o[1]]])
    a = cv2.warpAffine(np.ascontiguousarray(_ellipse(FISH).T), mo, (W, H))
    out = out * (1 - a) + cv2.warpAffine(np.ascontiguousarray(SKIN.T), mo, (W, H)) * a
    return out.astype(np.float32)


def _inside(c, box) -> bool:
    return box[0] <= c[0] + 0.5 <= box[0] + box[2] and box[1] <= c[1] + 0.5 <= box[1] + box[3]


@pytest.fixture(scope="module")
def frames():
    return [_frame(k) for k in range(N + 1)]


def test_the_scene_crosses(frames):
    """The premise: the crossing fish covers part of the target's box on several frames."""
    overlap = 0
    for k in range(N + 1):
        t, o = _boxes(k)
        ix = min(t[0] + t[2], o[0] + o[2]) - max(t[0], o[0])
        iy = min(t[1] + t[3], o[1] + o[3]) - max(t[1], o[1])
        overlap += ix > 0 and iy > 0
    assert overlap >= 6


def test_point_tracks_keep_the_target_through_the_crossing(frames):
    """Camera still (exact identity homography): the points' centre stays in the target's true
    box on every frame, it is measured (ok) on at least 3 in 4 frames after the start, and its
    own motion is the target's to 0.5 px wherever measured; no point of the crossing fish (its
    true box, away from the target's) carries the target's label."""
    tc = TrackerConfig(point_tracks=True)
    pts = PointTracks(frames[0], _boxes(0)[0], tc)
    oks = 0
    for k in range(1, N + 1):
        m = pts.step(frames[k - 1], frames[k], np.eye(3))
        t, o = _boxes(k)
        assert _inside(m.centre, t), (k, m.centre, t)
        if m.ok:
            oks += 1
            assert np.linalg.norm(m.own - TARGET_MOVE) < 0.5, (k, m.own)
            fish = pts.xy[pts.fish]
            in_other = ((fish[:, 0] >= o[0]) & (fish[:, 0] <= o[0] + o[2]) & (fish[:, 1] >= o[1])
                        & (fish[:, 1] <= o[1] + o[3]))
            in_target = ((fish[:, 0] >= t[0]) & (fish[:, 0] <= t[0] + t[2]) & (fish[:, 1] >= t[1])
                         & (fish[:, 1] <= t[1] + t[3]))
            assert not np.any(in_other & ~in_target), (k, fish[in_other & ~in_target])
    assert oks >= 0.75 * (N - tc.point_tracks_confirm_frames), oks


def test_a_cluster_with_another_motion_does_not_restart_the_track(frames):
    """Started on the target and then forced to start again (no fish points), with the
    target's last shift kept: the points restart on the target, never on the crossing fish."""
    tc = TrackerConfig(point_tracks=True)
    pts = PointTracks(frames[0], _boxes(0)[0], tc)
    for k in range(1, 6):
        pts.step(frames[k - 1], frames[k], np.eye(3))
    assert pts.started and pts.last_shift is not None
    # Lose the fish points and re-seed around the crossing fish's box (what a drifting
    # measurement would hand over), the target's last shift kept.
    o = _boxes(5)[1]
    pts.fish[:] = False
    pts.started = False
    pts.follow(frames[5], o)
    for k in range(6, 6 + tc.point_tracks_confirm_frames + 2):
        m = pts.step(frames[k - 1], frames[k], np.eye(3))
        assert not m.ok, k  # the crossing fish's cluster moves (0, 4), not the target's (4, 0)
        pts.follow(frames[k], o + np.r_[0.0, 4.0 * (k - 5), 0.0, 0.0])
    pts.last_shift = None  # forgotten (a loss): the same cluster may start it
    started = False
    for k in range(6 + tc.point_tracks_confirm_frames + 2, N):
        m = pts.step(frames[k - 1], frames[k], np.eye(3))
        started = started or m.started
    assert started


def test_moves_with_is_local():
    """A turning body: each point moves like its neighbours though the ends move unlike the
    middle; a point moving otherwise beside them does not."""
    x = np.arange(0.0, 41.0, 2.0)                  # a body along x, turning: own motion 0.2 px per px
    xy = np.r_[np.c_[x, np.zeros_like(x)], [[20.0, 1.0]]]
    own = np.r_[np.c_[np.zeros_like(x), 0.2 * (x - 20)], [[4.0, 0.0]]]   # the ends ±4 px; an intruder
    ref = np.r_[np.ones(len(x), bool), False]
    ok = _moves_with(xy, own, ref, 1.5, 12.0)
    assert ok[:-1].all() and not ok[-1]
    # A single shift for the whole body would not do: the ends are 4 px off the median.
    assert np.abs(own[:-1, 1] - np.median(own[:-1, 1])).max() > 1.5 * 2


def test_oriented_box_bounds():
    b = oriented_box_bounds((50.0, 40.0), (30.0, 10.0), math.pi / 2)
    np.testing.assert_allclose(b, [50 - 10 + 0.5, 40 - 30 + 0.5, 20, 60], atol=1e-9)


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="point_tracks_confirm_frames"):
        TrackerConfig(point_tracks_confirm_frames=0)
    with pytest.raises(ValueError, match="point_tracks_max_points"):
        TrackerConfig(point_tracks_max_points=2)


# --------------------------------------------------------------------------- the turn
TURN_N = 16
TURN_FISH = (64, 22)
TURN_C0 = np.array([80.0, 90.0])
TURN_MOVE = np.array([3.0, -1.0])


def _turn_angle(k: int) -> float:
    """Upright (90°) at frame 0, turned to 20° by frame 8 (70° in 8 frames), then level-ish."""
    return math.radians(90.0 - 70.0 * min(k, 8) / 8)


def _turn_truth(k: int):
    """Centre and true (x, y, w, h) of the turning fish in frame k (the rotated ellipse's
    bounds, in the tracker's box convention)."""
    c = TURN_C0 + k * TURN_MOVE
    a, b, th = TURN_FISH[0] / 2, TURN_FISH[1] / 2, _turn_angle(k)
    hw = math.sqrt((a * math.cos(th)) ** 2 + (b * math.sin(th)) ** 2)
    hh = math.sqrt((a * math.sin(th)) ** 2 + (b * math.cos(th)) ** 2)
    return c, np.array([c[0] - hw + 0.5, c[1] - hh + 0.5, 2 * hw, 2 * hh])


def _turn_frame(k: int) -> np.ndarray:
    import cv2

    c, _ = _turn_truth(k)
    L = TURN_FISH[0]
    skin = 0.35 + 0.5 * _texture((L, L), 4, 1.2)
    mask = np.zeros((L, L), np.float32)
    cv2.ellipse(mask, (L // 2, L // 2), (TURN_FISH[0] // 2, TURN_FISH[1] // 2), 0, 0, 360, 1.0, -1)
    # Rotate the level sprite by the angle (image y down: a positive angle turns x towards y)
    # and place its centre at c.
    rot = cv2.getRotationMatrix2D((L / 2 - 0.5, L / 2 - 0.5), -math.degrees(_turn_angle(k)), 1.0)
    rot[:, 2] += c - (L / 2 - 0.5)
    a = cv2.warpAffine(mask, rot, (W, H))
    s = cv2.warpAffine(skin, rot, (W, H))
    return (ROCK * (1 - a) + s * a).astype(np.float32)


def _iou(a, b) -> float:
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


@pytest.fixture(scope="module")
def turn_frames():
    return [_turn_frame(k) for k in range(TURN_N + 1)]


def test_the_turn_scene(turn_frames):
    """The premise: upright at frame 0 (box 22 × 64), level-ish by frame 8 (box ~61 × 31)."""
    _, b0 = _turn_truth(0)
    _, b8 = _turn_truth(8)
    assert b0[3] > 2.5 * b0[2] and b8[2] > 1.8 * b8[3]


def test_point_tracks_box_turns_with_the_fish(turn_frames):
    """The point tracks' carried box turns with the fish: over the last 6 frames its IoU with
    the true box is ≥ 0.5 and it is wider than tall, where the box kept upright (``init``'s
    shape at the true centre) has IoU < 0.35; its centre stays in the true box throughout."""
    tc = TrackerConfig(point_tracks=True)
    _, b0 = _turn_truth(0)
    pts = PointTracks(turn_frames[0], b0, tc)
    ious, kept = [], []
    for k in range(1, TURN_N + 1):
        m = pts.step(turn_frames[k - 1], turn_frames[k], np.eye(3))
        c, b = _turn_truth(k)
        assert _inside(m.centre, b), (k, m.centre, b)
        if k > TURN_N - 6:
            ious.append(_iou(m.box, b))
            kept.append(_iou(np.r_[c - b0[2:] / 2 + 0.5, b0[2:]], b))
            assert m.box[2] > m.box[3], (k, m.box)
    assert min(ious) >= 0.5, ious
    assert max(kept) < 0.35, kept


def test_the_trackers_own_box_turns_with_the_fish(turn_frames):
    """The whole tracker (OpenCV SIFT, keypoint_interval 3) on the turn: with point tracks its
    own box (the one that places the search window and the models) keeps IoU ≥ 0.6 with the
    fish over the last 6 frames, where main's (``point_tracks`` off: ``init``'s aspect, fixed)
    falls below 0.35; the centre stays in the true box on every frame with both."""
    from fishtrack import SiftTracker

    ious = {}
    for on in (False, True):
        tr = SiftTracker(backend="jax", detector="opencv",
                         tracker_config=TrackerConfig(keypoint_interval=3, point_tracks=on))
        _, b0 = _turn_truth(0)
        tr.init(turn_frames[0], tuple(b0))
        ious[on] = []
        for k in range(1, TURN_N + 1):
            ok, _ = tr.update(turn_frames[k])
            c, b = _turn_truth(k)
            assert ok and _inside(tr._box[:2] + tr._box[2:] / 2 - 0.5, b), (on, k, tr._box, b)
            ious[on].append(_iou(tr._box, b))
    assert min(ious[True][-6:]) >= 0.6, ious[True]
    assert max(ious[False][-6:]) < 0.35, ious[False]
