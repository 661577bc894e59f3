"""Issue 12, round 14: the fish's extent along its body axis as a second length cue of the
monocular range (``FusionConfig.mono_length_cue = "tail+extent"``), its guard against a
foreshortened or cut extent, and its fit in ``benchmarks.calibrate_fusion`` step 2b. Each
against float64 references or exact synthetic truth."""

from __future__ import annotations

import types

import numpy as np
import pytest

from fishtrack.core.config.camera import FishPrior
from fishtrack.core.config.fusion import FusionConfig

FOCAL_PX = 200.0


def _dive():
    return types.SimpleNamespace(metadata=types.SimpleNamespace(
        fish=FishPrior(), camera=types.SimpleNamespace(focal_px=FOCAL_PX)))


def test_extent_is_tail_midpoint_to_the_far_end_of_the_body_line():
    from fishtrack.monocular import column_extent_px, extent_px_from_lines

    # a side-on fish along a 30° axis: the tail line 12 px tall across the axis at the
    # origin, the body line from 2 px to 40 px along the axis (either end first)
    u = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    n = np.array([-u[1], u[0]])
    t0, t1 = 6.0 * n, -6.0 * n
    b_near, b_far = 2.0 * u + 0.5 * n, 40.0 * u + 0.5 * n
    want = np.hypot(40.0, 0.5)
    got = extent_px_from_lines(*t0, *t1, *b_near, *b_far)
    assert got == pytest.approx(want, rel=1e-12)
    assert extent_px_from_lines(*t0, *t1, *b_far, *b_near) == pytest.approx(want, rel=1e-12)
    cols = dict(zip(("tail_x0", "tail_y0", "tail_x1", "tail_y1", "body_x0", "body_y0", "body_x1", "body_y1"),
                    (np.array([v, np.nan]) for v in (*t0, *t1, *b_near, *b_far))))
    e = column_extent_px(cols)
    assert e[0] == pytest.approx(want, rel=1e-12) and np.isnan(e[1])
    assert column_extent_px({"tail_x0": np.ones(2)}) is None


def test_tail_plus_extent_is_the_weighted_log_mean_with_its_variance():
    from fishtrack.monocular import monocular_ranges

    cfg = FusionConfig(tail_length_offset_px=1.0, tail_length_per_span_px=0.9, tail_length_sd_px=1.5,
                       mono_length_cue="tail+extent", extent_length_fraction=0.8, extent_rel_sd=0.07,
                       extent_weight=0.8, extent_guard_log=0.5)
    span = np.array([10.0, 20.0, 20.0, 20.0, 30.0])
    #                 agree  E nearer E much farther (guard)  missing  tail missing
    extent = np.array([0.0, 70.0, 20.0, np.nan, 60.0])
    prior = FishPrior()
    l = 1.0 + 0.9 * span
    d_t = FOCAL_PX * prior.tail_length_m / l
    extent[0] = FOCAL_PX * 0.8 * prior.length_m / d_t[0]  # the extent reading exactly the tail's range
    span[4] = np.nan
    valid = np.ones(5, bool)
    rng, var, var_pix = monocular_ranges(_dive(), span, np.full(5, np.nan), valid, cfg, extent_px=extent,
                                         padding=None)
    tail_only = monocular_ranges(_dive(), span, np.full(5, np.nan), valid,
                                 FusionConfig(tail_length_offset_px=1.0, tail_length_per_span_px=0.9,
                                              tail_length_sd_px=1.5), padding=None)
    # float64 reference of eq. 5.10 on both lengths, in log
    d_e = FOCAL_PX * 0.8 * prior.length_m / extent
    rel_t = (1.5 * 0.9 / l) ** 2
    rel_prior = prior.tail_length_var_m2 / prior.tail_length_m ** 2
    for i in (0, 1):
        d = np.exp(0.8 * np.log(d_e[i]) + 0.2 * np.log(d_t[i]))
        assert rng[i] == pytest.approx(d, rel=1e-5)
        assert var_pix[i] == pytest.approx(d ** 2 * (0.8 ** 2 * 0.07 ** 2 + 0.2 ** 2 * rel_t[i]), rel=1e-4)
        assert var[i] == pytest.approx(var_pix[i] + d ** 2 * rel_prior, rel=1e-4)
    assert rng[0] == pytest.approx(d_t[0], rel=1e-5)  # two cues that agree give that range
    # log(D_E / D_T) > 0.5: the extent is foreshortened or cut, the tail's range alone
    assert np.log(d_e[2] / d_t[2]) > 0.5
    for k in range(3):
        assert tail_only[k][2] == pytest.approx(([rng, var, var_pix][k])[2], rel=1e-12)
        assert tail_only[k][3] == pytest.approx(([rng, var, var_pix][k])[3], rel=1e-12)
    # no tail range: nothing (the extent alone is not trusted)
    assert np.isnan(rng[4]) and np.isnan(var[4]) and np.isnan(var_pix[4])


def test_tail_plus_extent_needs_the_extent_and_bad_settings_are_named():
    from fishtrack.monocular import monocular_ranges

    cfg = FusionConfig(mono_length_cue="tail+extent")
    with pytest.raises(ValueError, match="'tail\\+extent' needs extent_px"):
        monocular_ranges(_dive(), np.ones(3) * 10, np.full(3, np.nan), np.ones(3, bool), cfg, padding=None)
    with pytest.raises(ValueError, match="extent_px has shape"):
        monocular_ranges(_dive(), np.ones(3) * 10, np.full(3, np.nan), np.ones(3, bool), cfg,
                         extent_px=np.ones(2), padding=None)
    with pytest.raises(ValueError, match="FusionConfig.mono_length_cue must be one of"):
        FusionConfig(mono_length_cue="body")
    with pytest.raises(ValueError, match="FusionConfig.extent_weight must be in"):
        FusionConfig(extent_weight=1.5)
    with pytest.raises(ValueError, match="FusionConfig.extent_guard_log must be positive"):
        FusionConfig(extent_guard_log=0.0)


def test_fit_extent_recovers_a_known_fraction_and_sd():
    from benchmarks.calibrate_fusion import fit_extent

    rng = np.random.default_rng(14)
    length = rng.uniform(20.0, 90.0, 4000)
    extent = 0.78 * length * np.exp(rng.normal(0.0, 0.06, length.size))
    bad = rng.random(length.size) < 0.1  # 10 % of band ends cut short
    extent[bad] *= rng.uniform(0.3, 0.7, bad.sum())
    fit = fit_extent(extent, length)
    # the median and MAD, robust to the cut tenth: within a few % of the truth
    assert fit["extent_length_fraction"] == pytest.approx(0.78, rel=0.02)
    assert fit["extent_rel_sd"] == pytest.approx(0.06, rel=0.2)
    with pytest.raises(ValueError, match="fit_extent: needs at least 10"):
        fit_extent(extent[:5], length[:5])
