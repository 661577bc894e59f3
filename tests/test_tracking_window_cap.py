"""The search window's margin cap (``TrackerConfig.window_max_margin``) and the box side it
starts at (``window_max_margin_from_side``)."""

import math

import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.search_window import WindowDetector


def _side(box_side, reach=10.0, **kw):
    return WindowDetector(lambda images, capacity: None, TrackerConfig(**kw)).required_side(box_side, reach)


def test_without_the_cap_the_window_is_the_factor_times_the_box_plus_the_reach():
    f = TrackerConfig().window_factor
    for side in (20.0, 90.0, 200.0):
        assert _side(side, window_max_margin=math.inf) == f * side + 10.0
        assert _side(side, window_max_margin=math.inf, window_max_margin_from_side=0.0) == f * side + 10.0


def test_the_default_caps_big_fish_only():
    cfg = TrackerConfig()
    assert (cfg.window_max_margin, cfg.window_max_margin_from_side) == (96.0, 128.0)
    assert _side(90.0) == cfg.window_factor * 90.0 + 10.0   # a 90-px fish: 2.5 × its box
    assert _side(200.0) == 200.0 + 96.0 + 10.0              # a 200-px one: its box + 96 px


def test_the_cap_applies_from_its_box_side_on():
    f = TrackerConfig().window_factor
    kw = dict(window_max_margin=96.0, window_max_margin_from_side=128.0)  # the default, said
    assert _side(90.0, **kw) == f * 90.0 + 10.0          # a small fish: the factor (track 4's)
    assert _side(127.9, **kw) == f * 127.9 + 10.0
    assert _side(128.0, **kw) == 128.0 + 96.0 + 10.0      # from the side on: the cap
    assert _side(200.0, **kw) == 200.0 + 96.0 + 10.0
    assert _side(40.0, **kw) == f * 40.0 + 10.0
    # Without a side: every box capped (round 13's option).
    assert _side(90.0, window_max_margin=96.0, window_max_margin_from_side=0.0) == 90.0 + 96.0 + 10.0


def test_a_negative_side_is_refused():
    with pytest.raises(ValueError, match="window_max_margin_from_side"):
        TrackerConfig(window_max_margin_from_side=-1.0)
