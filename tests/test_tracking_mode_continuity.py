"""The figure modes chosen by continuity with the last figure frame's own motion
(``TrackerConfig.figure_mode_continuity``, issue 11, round 15).

Exact synthetic truth: a slow, textured target fish moves a known (1.5, 0.5) px over a still
textured rock; a smaller similar fish crosses the target's box at (5, −3) px a frame. The
figure points of the target's box hold both. The round-13 mode rule prefers the mode that
moves clearly (≥ ``figure_mode_moving_px`` from zero) and takes the crossing fish — real
track 5's loss at its frames 97–103 (the target slowed to ~1 px a frame while a crossing
fish's corners moved 3–5 px a frame). With continuity, the mode nearest the own motion
measured on the last figure frame is the target.
"""

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.figure_flow import figure_motion
from fishtrack.tracking.figure_modes import choose_own_motion_mode
from _textures import blurred_noise as _texture
from _textures import ellipse_mask as _ellipse

W, H = 240, 160
TARGET = (80, 36)                # (length, height) px
TARGET_AT = (60.0, 60.0)         # top-left corner, first frame
TARGET_MOVE = np.array([1.5, 0.5])
OTHER = (44, 20)
OTHER_AT = (108.0, 78.0)         # inside the target's box (its lower right), in front
OTHER_MOVE = np.array([5.0, -3.0])


def _frame(k: int) -> np.ndarray:
    """Frame k: the rock, the target moved k × its motion, the crossing fish in front."""
    import cv2

    out = 0.15 + 0.6 * _texture((H, W), 1, 1.2)
    # The target weakly textured (few strong corners, as a small smooth fish), the
    # crossing fish strongly: its corners are a fifth or more of the box's figure points.
    for size, at, move, seed, base, amp in ((TARGET, TARGET_AT, TARGET_MOVE, 2, 0.55, 0.2),
                                            (OTHER, OTHER_AT, OTHER_MOVE, 3, 0.5, 0.5)):
        m = np.float32([[1, 0, at[0] + k * move[0]], [0, 1, at[1] + k * move[1]]])
        a = cv2.warpAffine(_ellipse(size), m, (W, H))
        tex = cv2.warpAffine(base + amp * _texture(size[::-1], seed, 1.5), m, (W, H))
        out = out * (1 - a) + tex * a
    return out.astype(np.float32)


def _box():
    return (TARGET_AT[0] - 6, TARGET_AT[1] - 8, TARGET[0] + 12, TARGET[1] + 16)


@pytest.fixture(scope="module")
def pair():
    return _frame(0), _frame(1)


def _fm(pair, continuity: bool, last_own):
    a, b = pair
    tc = TrackerConfig(figure_mode_radius_px=1.5, figure_mode_continuity=continuity)
    return figure_motion(a, b, _box(), np.eye(3), np.zeros(2), tc, last_own=last_own)


def test_continuity_keeps_the_slow_target_the_moving_mode_rule_takes_the_crossing_fish(pair):
    """Last figure frame's own motion = the target's: with continuity the displacement is
    the target's to 0.3 px; the round-13 rule (continuity off) measures the crossing fish
    (within 1 px of its motion) — the mechanism of real track 5's loss."""
    kept = _fm(pair, True, TARGET_MOVE)
    taken = _fm(pair, False, TARGET_MOVE)
    assert kept.ok and taken.ok
    assert np.linalg.norm(kept.displacement - TARGET_MOVE) < 0.3, kept
    assert np.linalg.norm(kept.own - TARGET_MOVE) < 0.3, kept
    assert np.linalg.norm(taken.displacement - OTHER_MOVE) < 1.0, taken


def test_without_a_last_motion_continuity_is_the_moving_mode_rule(pair):
    """No last own motion (the start, after a loss): both settings give the same points."""
    a, b = _fm(pair, True, None), _fm(pair, False, None)
    assert a.ok and b.ok and np.array_equal(a.displacement, b.displacement) and a.n_figure == b.n_figure


def test_mode_choice_by_continuity_exact_membership():
    """A slow fish's tight cluster near zero, a crossing fish's moving cluster: the last
    own motion picks the slow fish's points exactly; a last motion near the crossing
    fish's picks that; one near neither falls back to the moving-mode rule."""
    rng = np.random.default_rng(1)
    slow = np.array([1.2, 0.3]) + rng.normal(0, 0.2, (14, 2))
    cross = np.array([4.5, -2.0]) + rng.normal(0, 0.2, (8, 2))
    own = np.vstack([slow, cross])
    is_slow = np.r_[np.ones(14, bool), np.zeros(8, bool)]
    args = dict(radius=1.5, min_points=4, moving_px=3.0, agree_px=6.0)
    assert np.array_equal(choose_own_motion_mode(own, [0.8, 0.0], last_own=[1.0, 0.2], **args), is_slow)
    assert np.array_equal(choose_own_motion_mode(own, [0.8, 0.0], last_own=[4.0, -2.5], **args), ~is_slow)
    # Main's rule (no last own motion): the moving mode, whatever the slow fish's support.
    assert np.array_equal(choose_own_motion_mode(own, [0.8, 0.0], **args), ~is_slow)
    # Several modes near the last motion: the most supported, not the nearest (a few
    # corners near the last motion must not lead the box off the fish).
    few = np.array([-0.8, -1.3]) + rng.normal(0, 0.1, (5, 2))
    own3 = np.vstack([slow, few])
    got = choose_own_motion_mode(own3, [0.8, 0.0], last_own=[-0.5, -1.0], **args)
    assert np.array_equal(got, np.r_[np.ones(14, bool), np.zeros(5, bool)])
    # The continuing mode holds fewer points than the rule's choice: it gives way (a few
    # corners kept by continuity must not lead the box off the fish).
    big = np.array([4.5, -2.0]) + rng.normal(0, 0.2, (20, 2))
    small = np.array([1.2, 0.3]) + rng.normal(0, 0.2, (6, 2))
    got = choose_own_motion_mode(np.vstack([big, small]), [0.8, 0.0], last_own=[1.0, 0.2], **args)
    assert np.array_equal(got, np.r_[np.ones(20, bool), np.zeros(6, bool)])
    # A last motion far from every mode: the rule above.
    assert np.array_equal(choose_own_motion_mode(own, [0.8, 0.0], last_own=[-9.0, 9.0], **args), ~is_slow)
