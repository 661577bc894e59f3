"""The dive renderer's scene numbers (`fishtrack.core.config.synthetic_dive`, issue 17): the defaults are
what the renderer uses, and each part of the config reaches the part of the image it names."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fishtrack.core.config.camera import CameraIntrinsics, FishPrior
from fishtrack.synth import DEFAULT_DIVE_CONFIG, SCENARIOS, DiveRenderer
from fishtrack.core.config.synthetic_dive import DiveConfig, FishLook, FishProportions
from fishtrack.synth.fish import FishGeometry
from fishtrack.synth.presets import TROUT_PROPORTIONS


def _render(config=None, scenario="clear", k=6):
    cam = CameraIntrinsics.default(160, 120)
    kwargs = {} if config is None else {"config": config}
    r = DiveRenderer(SCENARIOS[scenario], cam, FishPrior(), 1, 1.0, 30.0, **kwargs)
    return r.render(k)


@pytest.mark.parametrize("proportions", [FishProportions(), TROUT_PROPORTIONS])
def test_geometry_spans_the_prior_length(proportions):
    prior = FishPrior(length_m=0.42, tail_length_m=0.1)
    g = FishGeometry.from_prior(prior, proportions)
    assert g.snout_s - g.tail_tip_s == pytest.approx(0.42, rel=1e-12)
    assert 2 * g.tail_half_height == pytest.approx(0.1)
    assert g.tail_tip_s < g.fin_full_s < g.fin_start_s < g.peduncle_start_s < 0 < g.snout_s


def test_default_config_is_the_renderers_default():
    img, truth = _render()
    img2, truth2 = _render(DEFAULT_DIVE_CONFIG)
    np.testing.assert_array_equal(img, img2)
    assert truth.row == truth2.row


def test_fish_look_changes_only_the_fish():
    img, truth = _render()
    red = dataclasses.replace(DEFAULT_DIVE_CONFIG,
                              look=FishLook(flank_rgb=(0.9, 0.1, 0.1), back_rgb=(0.9, 0.1, 0.1)))
    img2, truth2 = _render(red)
    assert truth.row == truth2.row                  # same geometry and truth
    diff = np.abs(img.astype(int) - img2.astype(int)).max(-1) > 0
    mask = truth.mask
    assert diff[mask].mean() > 0.5                  # the fish changed colour
    # Away from the fish (beyond the blur and antialiasing), not a pixel changed.
    ys, xs = np.nonzero(mask)
    far = np.ones_like(mask)
    far[max(0, ys.min() - 4):ys.max() + 5, max(0, xs.min() - 4):xs.max() + 5] = False
    assert not diff[far].any()
    assert img2[mask][:, 0].mean() > img[mask][:, 0].mean() + 10


def test_scene_config_reaches_the_scene():
    # Seaweed: a wider sway moves the strands; the fish and its truth stay.
    img, truth = _render(scenario="seaweed")
    cfg = DiveConfig(scene=dataclasses.replace(DEFAULT_DIVE_CONFIG.scene, weed_sway_px=30.0))
    img2, truth2 = _render(cfg, scenario="seaweed")
    assert truth.row == truth2.row
    bottom = slice(int(0.6 * img.shape[0]), None)
    assert np.abs(img[bottom].astype(int) - img2[bottom].astype(int)).mean() > 0.5


@pytest.mark.parametrize("stripes", [(0.5,), (0.5, 0.0), (0.5, -0.1), (float("nan"), 0.1), (0.5, float("inf"))])
def test_flank_stripes_must_be_an_angle_and_a_positive_period(stripes):
    with pytest.raises(ValueError, match=r"flank_stripes must be None or \(angle rad, period > 0"):
        dataclasses.replace(DEFAULT_DIVE_CONFIG.proportions, flank_stripes=stripes)
