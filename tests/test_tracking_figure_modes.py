"""The fish's figure points by the modes of their own motion (fishtrack.tracking.figure_modes).

Exact synthetic truth: a pale, weakly textured elliptical "fish" moves a known (6, −4) px
over a textured rock under a still camera, rendered with and without a motion-blur streak
(the exposure averaged along the motion). The rock corners at the fish's outline and in its
streak are dragged part of the way; the fish's own corners move exactly with it. The
presets' failure (issue 11, round 13, seed 0 looked at point by point): the median of all
figure points lagged the fish by a share of its motion every frame.
"""

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.figure_flow import figure_motion
from fishtrack.tracking.figure_modes import choose_own_motion_mode, own_motion_modes
from _textures import blurred_noise as _texture

W, H = 240, 160
FISH = (70, 24)           # (length, height) px
MOVE = np.array([6.0, -4.0])
START = (60.0, 80.0)      # the fish's top-left corner in the first frame


def _frame(x: float, y: float, blur_px: float) -> np.ndarray:
    """Rock with the fish at (x, y), averaged over the exposure: the last ``blur_px`` of its motion."""
    import cv2

    rock = 0.15 + 0.6 * _texture((H, W), 1, 1.2)
    fish = 0.75 + 0.15 * _texture(FISH[::-1], 2, 2.5)  # pale, weakly textured
    yy, xx = np.mgrid[0:FISH[1], 0:FISH[0]]
    mask = (((xx - FISH[0] / 2 + 0.5) / (FISH[0] / 2)) ** 2
            + ((yy - FISH[1] / 2 + 0.5) / (FISH[1] / 2)) ** 2 <= 1).astype(np.float32)
    u = MOVE / np.linalg.norm(MOVE)
    steps = np.linspace(-blur_px, 0.0, max(1, int(blur_px) + 1))
    out = np.zeros((H, W), np.float32)
    for s in steps:
        m = np.float32([[1, 0, x + s * u[0]], [0, 1, y + s * u[1]]])
        a = cv2.warpAffine(mask, m, (W, H))
        out += rock * (1 - a) + cv2.warpAffine(fish, m, (W, H)) * a
    return out / len(steps)


@pytest.fixture(scope="module")
def blurred_pair():
    x, y = START
    return _frame(x, y, 4.0), _frame(x + MOVE[0], y + MOVE[1], 4.0)


def _box():
    # The box drawn a little larger than the fish (it holds rock around it).
    return (START[0] - 8, START[1] - 10, FISH[0] + 16, FISH[1] + 20)


def test_modes_measure_the_blurred_fish_the_median_lags(blurred_pair):
    """The prediction lags (own motion 0, as after a few lagging frames): the modes give
    the fish's displacement to 0.3 px; the median of the figure points near the prediction
    (``figure_mode_radius_px=0``, main's rule) falls short by more than 0.5 px."""
    a, b = blurred_pair
    modes = figure_motion(a, b, _box(), np.eye(3), np.zeros(2), TrackerConfig(figure_mode_radius_px=1.5))
    median = figure_motion(a, b, _box(), np.eye(3), np.zeros(2), TrackerConfig(figure_mode_radius_px=0.0))
    assert modes.ok and median.ok
    assert np.linalg.norm(modes.displacement - MOVE) < 0.3, modes
    assert np.linalg.norm(median.displacement - MOVE) > 0.5, median


def test_modes_keep_an_unblurred_fish():
    x, y = START
    a, b = _frame(x, y, 0.0), _frame(x + MOVE[0], y + MOVE[1], 0.0)
    fm = figure_motion(a, b, _box(), np.eye(3), np.zeros(2), TrackerConfig(figure_mode_radius_px=1.5))
    assert fm.ok and np.linalg.norm(fm.displacement - MOVE) < 0.3, fm


def test_mode_choice_follows_the_prediction_among_two_fish():
    """Two tight clusters (the fish and a crossing fish) and a diffuse cloud near zero: the
    cloud is never the fish; the prediction picks between the fish; exact membership."""
    rng = np.random.default_rng(0)
    fish = np.array([6.0, -4.0]) + rng.normal(0, 0.3, (20, 2))
    other = np.array([-1.0, 8.0]) + rng.normal(0, 0.3, (16, 2))
    drag = rng.uniform(-1.5, 1.5, (25, 2))
    own = np.vstack([fish, other, drag])
    truth = np.r_[np.ones(20, bool), np.zeros(41, bool)]
    for pred in ([0.0, 0.0], [5.0, -3.0]):  # a lagging prediction, a good one
        got = choose_own_motion_mode(own, pred, radius=1.5, min_points=4, moving_px=3.0, agree_px=9.0)
        assert np.array_equal(got, truth), pred
    got = choose_own_motion_mode(own, [-1.0, 7.0], radius=1.5, min_points=4, moving_px=3.0, agree_px=9.0)
    assert np.array_equal(got, np.r_[np.zeros(20, bool), np.ones(16, bool), np.zeros(25, bool)])
    # No mode with the support: none.
    assert not choose_own_motion_mode(own[:3], [0, 0], 1.5, 4, 3.0, 9.0).any()


def test_own_motion_modes_of_two_clusters():
    own = np.r_[np.full((5, 2), [1.0, 1.0]), np.full((3, 2), [10.0, 0.0])]
    modes, support = own_motion_modes(own, 1.0)
    assert np.allclose(modes, [[1.0, 1.0], [10.0, 0.0]]) and support.tolist() == [5, 3]


def test_mode_settings_are_checked():
    with pytest.raises(ValueError, match="figure_mode_radius_px, figure_mode_moving_px and figure_template_refine "
                                         "must be >= 0, got -1.0, 3.0, 0.0"):
        TrackerConfig(figure_mode_radius_px=-1.0)
    with pytest.raises(ValueError, match="figure_template_refine must be >= 0"):
        TrackerConfig(figure_template_refine=-0.1)
