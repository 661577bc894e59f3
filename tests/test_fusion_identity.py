"""The video path's tracklets and the sonar's veto of stretches on another object
(``fishtrack_jax.estimation.identity``, ``FusionConfig.video_sonar_veto``; issue 12).

References: the labelling rule written here as a plain float64 loop; a simulated dive
(``simulate_dive``, exact truth) whose video is moved onto a "second fish" one body length
away for a stretch around a sonar contact, so the frames that must be vetoed are known."""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig
from _veto_dives import simulated_veto_dive, zero_lever_geometry

E = pytest.importorskip("fishtrack_jax.estimation")
identity = pytest.importorskip("fishtrack_jax.estimation.identity")

CFG = FusionConfig(video_sonar_veto=True, sonar_veto_rule="nearest")
WIDTH = 320


def _reference_labels(times, xy, valid, width, cfg):
    # the rule of identity.video_tracklets, one frame at a time in float64
    slots = [None] * cfg.tracklet_slots  # (x, y, t, label)
    out, next_label = [], 0
    for t, p, ok in zip(times, xy, valid):
        if not ok:
            out.append(-1)
            continue
        best, best_d = None, math.inf
        for k, s in enumerate(slots):
            if s is None:
                continue
            dt = t - s[2]
            d = math.hypot(p[0] - s[0], p[1] - s[1])
            if dt <= cfg.tracklet_max_gap_s and d <= width * (cfg.tracklet_jump_width + cfg.tracklet_speed_width_s * dt) \
                    and d < best_d:
                best, best_d = k, d
        if best is None:
            empty = [k for k, s in enumerate(slots) if s is None]
            best = empty[0] if empty else min(range(len(slots)), key=lambda k: slots[k][2])
            label, next_label = next_label, next_label + 1
        else:
            label = slots[best][3]
        slots[best] = (p[0], p[1], t, label)
        out.append(label)
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracklets_follow_the_reference_rule_and_separate_two_objects(seed):
    rng = np.random.default_rng(seed)
    n = 240
    t = np.arange(n) / 30.0
    a = np.stack([100 + 30 * np.sin(t), 120 + 10 * np.cos(0.7 * t)], 1)
    b = a + np.array([90.0, -40.0])  # another object, 98 px from the first
    which = rng.uniform(size=n) < 0.3
    xy = np.where(which[:, None], b, a) + rng.normal(0, 1.0, (n, 2))
    valid = rng.uniform(size=n) > 0.2
    labels = identity.video_tracklets(t, xy, valid, WIDTH, CFG)
    np.testing.assert_array_equal(labels, _reference_labels(t, xy, valid, WIDTH, CFG))
    assert (labels[~valid] == -1).all()
    # each tracklet holds one object's frames only, and there are exactly two
    for lab in np.unique(labels[valid]):
        assert len(np.unique(which[labels == lab])) == 1
    assert len(np.unique(labels[valid])) == 2


@pytest.fixture(scope="module")
def dive():
    return simulated_veto_dive(E)


def _geometry(d):
    return zero_lever_geometry(E, d)


def _on_second_fish(d, lengths):
    # a stretch of frames around the second contact moved by `lengths` fish lengths sideways
    t_c = float(d.sonar_times[1])
    stretch = (d.video_times >= t_c - 1.0) & (d.video_times <= t_c + 1.5)
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    xy = np.array(d.video_xy, float)
    xy[stretch, 0] += lengths * L_px[stretch]
    return xy, stretch, t_c


def _veto(d, xy, **kw):
    return identity.sonar_veto(d.video_times, xy, d.video_valid, d.sonar_times, d.sonar_range, d.sonar_bearing,
                               d.sonar_bearing_sd, _geometry(d), WIDTH, CFG, **kw)


def test_the_veto_rejects_exactly_the_stretch_a_contact_contradicts(dive):
    d = dive
    assert len(d.sonar_times) >= 3
    xy, stretch, t_c = _on_second_fish(d, 1.0)
    out = _veto(d, xy)
    valid = np.asarray(d.video_valid, bool)
    np.testing.assert_array_equal(out.vetoed, stretch & valid)
    # online: only the stretch's frames from the contradicting contact on
    online = _veto(d, xy, causal=True)
    np.testing.assert_array_equal(online.vetoed, stretch & valid & (d.video_times >= t_c))
    # a contact without a range checks nothing: with the contradicting one's range unknown
    # only the other contacts judge, and none of them is near the stretch
    r = np.array(d.sonar_range, float)
    r[1] = np.nan
    no_range = identity.sonar_veto(d.video_times, xy, d.video_valid, d.sonar_times, r, d.sonar_bearing,
                                   d.sonar_bearing_sd, _geometry(d), WIDTH, CFG)
    assert not no_range.vetoed.any()
    # the truth's own positions, and a stretch only a fifth of a length off, are not vetoed
    assert not _veto(d, np.asarray(d.video_xy, float)).vetoed.any()
    assert not _veto(d, _on_second_fish(d, 0.2)[0]).vetoed.any()


@pytest.mark.slow
def test_the_veto_brings_the_bearing_back_and_needs_the_sonar(dive):
    import benchmarks.calibrate_fusion as cf

    d = dive
    xy, stretch, _ = _on_second_fish(d, 1.0)
    rec = cf.from_simulated("second_fish", d, xy=xy)
    off = dataclasses.replace(CFG, video_sonar_veto=False)
    before, after = cf.score(rec, off)["eval"], cf.score(rec, CFG)["eval"]
    # the same as a run without those frames
    gap = d._replace(video_valid=np.asarray(d.video_valid, bool) & ~stretch)
    without = cf.score(cf.from_simulated("without", gap, xy=xy), off)["eval"]
    assert after["bearing_rad_rmse"] < 0.5 * before["bearing_rad_rmse"]
    for q in ("range_m", "bearing_rad", "depth_m"):
        assert after[f"{q}_rmse"] == pytest.approx(without[f"{q}_rmse"], rel=1e-6)
    assert not cf.vetoed_frames(rec, CFG, sonar=False).any()
    assert cf.vetoed_frames(rec, CFG).sum() == int((stretch & d.video_valid).sum())


def test_fuse_leaves_vetoed_frames_out_and_says_so(dive):
    from fishtrack.fusion import fuse

    d = dive
    xy, stretch, _ = _on_second_fish(d, 1.0)
    m = types.SimpleNamespace
    fake = m(metadata=m(camera=m(focal_px=d.focal_px, cx=d.cx, cy=d.cy, width=WIDTH),
                        camera_mounting=m(translation_m=tuple(d.camera_T), rotation_rpy_rad=(0, 0, 0)),
                        sonar_mounting=m(translation_m=tuple(d.sonar_T), rotation_rpy_rad=(0, 0, 0))))
    contacts = [m(time_s=t, range_m=r, bearing_rad=b, range_sd_m=d.sonar_range_sd, bearing_sd_rad=d.sonar_bearing_sd)
                for t, r, b in zip(d.sonar_times, d.sonar_range, d.sonar_bearing)]
    diag: dict = {}
    cols = fuse(fake, d.video_times, xy, np.asarray(d.video_valid, bool), None, contacts, "ekf", True, CFG, None,
                diagnostics=diag)
    n_stretch = int((stretch & d.video_valid).sum())
    assert diag["video_vetoed_frames"] == n_stretch
    first, last = np.flatnonzero(stretch & d.video_valid)[[0, -1]]
    assert diag["video_vetoed_spans"][0][0] == first and diag["video_vetoed_spans"][-1][1] == last
    # the vetoed frames are not measurements: their NIS is not computed
    assert np.isnan(cols["nis_video"][stretch & d.video_valid]).all()
    e = cols["bearing_rad"] - np.asarray(d.truth_bearing)
    assert np.sqrt(np.nanmean(e[stretch] ** 2)) < math.radians(3.0)


def test_config_rejects_no_tracklet_slots():
    with pytest.raises(ValueError, match="tracklet_slots must be >= 1"):
        FusionConfig(tracklet_slots=0)
    with pytest.raises(ValueError, match="sonar_veto_lengths must be positive"):
        FusionConfig(sonar_veto_lengths=0.0)


def test_a_slide_onto_another_fish_nearest_vetoes_its_part_unanimous_nothing(dive):
    # the path drifts by one fish length over a second, after the second contact, and stays
    # there: one tracklet, confirmed by the first two contacts and contradicted by the rest
    d = dive
    t, c = np.asarray(d.video_times), np.asarray(d.sonar_times)
    assert len(c) >= 4
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    xy = np.array(d.video_xy, float)
    xy[:, 0] += np.clip((t - (c[1] + 0.5)) / 1.0, 0.0, 1.0) * L_px
    valid = np.asarray(d.video_valid, bool)
    nearest = dataclasses.replace(CFG, sonar_veto_rule="nearest")
    unanimous = dataclasses.replace(CFG, sonar_veto_rule="unanimous")
    labels = identity.video_tracklets(t, xy, valid, WIDTH, CFG)
    assert len(np.unique(labels[valid])) == 1
    nearest_contact = np.argmin(np.abs(t[:, None] - c[None, :]), axis=1)
    out = identity.sonar_veto(t, xy, valid, c, d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd, _geometry(d),
                              WIDTH, nearest)
    np.testing.assert_array_equal(out.vetoed, valid & (nearest_contact >= 2))
    online = identity.sonar_veto(t, xy, valid, c, d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd,
                                 _geometry(d), WIDTH, nearest, causal=True)
    np.testing.assert_array_equal(online.vetoed, valid & (t >= c[2]))
    for causal in (False, True):
        assert not identity.sonar_veto(t, xy, valid, c, d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd,
                                       _geometry(d), WIDTH, unanimous, causal=causal).vetoed.any()
    # a tracklet no contact confirms is vetoed by either rule (the stretch test above)
    xy2, stretch, _ = _on_second_fish(d, 1.0)
    for cfg in (nearest, unanimous):
        got = identity.sonar_veto(t, xy2, valid, c, d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd,
                                  _geometry(d), WIDTH, cfg).vetoed
        np.testing.assert_array_equal(got, stretch & valid)


def test_config_rejects_an_unknown_veto_rule():
    with pytest.raises(ValueError, match="sonar_veto_rule must be 'unanimous' or 'nearest'"):
        FusionConfig(sonar_veto_rule="majority")


def test_a_contact_whose_window_runs_past_the_recording_end_checks_nothing(dive):
    # the recording cut 0.3 s after the contradicting contact (its scan may be cut too): with
    # sonar_veto_whole_window that contact judges nothing and the stretch is kept; without
    # it the stretch's frames before the end are vetoed as in the uncut recording
    import dataclasses

    d = dive
    xy, stretch, t_c = _on_second_fish(d, 1.0)
    keep = np.asarray(d.video_times) <= t_c + 0.3
    args = (np.asarray(d.video_times)[keep], xy[keep], np.asarray(d.video_valid, bool)[keep], d.sonar_times,
            d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd, _geometry(d), WIDTH)
    plain = identity.sonar_veto(*args, CFG)
    np.testing.assert_array_equal(plain.vetoed, (stretch & np.asarray(d.video_valid, bool))[keep])
    whole = identity.sonar_veto(*args, dataclasses.replace(CFG, sonar_veto_whole_window=True))
    assert not whole.vetoed.any()
    # in the uncut recording the contact's window is inside it: the same verdicts either way
    full = dataclasses.replace(CFG, sonar_veto_whole_window=True)
    np.testing.assert_array_equal(_veto(d, xy).vetoed,
                                  identity.sonar_veto(d.video_times, xy, d.video_valid, d.sonar_times, d.sonar_range,
                                                      d.sonar_bearing, d.sonar_bearing_sd, _geometry(d), WIDTH,
                                                      full).vetoed)
