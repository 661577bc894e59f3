"""Round 15 of issue 12: the sonar veto's range check, cut contacts that check by range only,
and rival tracklets (``fishtrack_jax.estimation.identity``; ``FusionConfig.sonar_veto_range_log``,
``sonar_veto_cut_range_only``, ``sonar_veto_rivals``).

References: a simulated dive (``simulate_dive``, exact truth) whose video is moved, around a
sonar contact, onto a "second fish" at the same column but one body length higher in the image
(another elevation the 2-D sonar cannot see) and nearer (its monocular range a known factor
short), so the frames that must be vetoed are known; the rival rule against a plain float64
loop over frames."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig
from _veto_dives import simulated_veto_dive, zero_lever_geometry

E = pytest.importorskip("fishtrack_jax.estimation")
identity = pytest.importorskip("fishtrack_jax.estimation.identity")

CFG = FusionConfig(video_sonar_veto=True, sonar_veto_rule="nearest")
RANGE = dataclasses.replace(CFG, sonar_veto_range_log=0.3)
WIDTH = 320


@pytest.fixture(scope="module")
def dive():
    return simulated_veto_dive(E)


def _geometry(d):
    return zero_lever_geometry(E, d)


def _above(d, log_short, *, k=1):
    # frames around contact k moved one fish length up in the image (same column) with their
    # monocular range exp(log_short) times the true one's
    t_c = float(d.sonar_times[k])
    t = np.asarray(d.video_times)
    stretch = (t >= t_c - 1.0) & (t <= t_c + 1.5)
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    xy = np.array(d.video_xy, float)
    xy[stretch, 1] -= L_px[stretch]
    mono = np.array(d.mono_range, float)
    mono[stretch] *= math.exp(log_short)
    return xy, mono, stretch, t_c


def _veto(d, xy, cfg, mono=None, **kw):
    return identity.sonar_veto(d.video_times, xy, d.video_valid, d.sonar_times, d.sonar_range, d.sonar_bearing,
                               d.sonar_bearing_sd, _geometry(d), WIDTH, cfg, mono_range=mono, **kw)


def test_the_range_check_vetoes_a_fish_at_the_same_column_and_another_elevation(dive):
    d = dive
    valid = np.asarray(d.video_valid, bool)
    xy, mono, stretch, t_c = _above(d, -0.5)
    labels = identity.video_tracklets(d.video_times, xy, valid, WIDTH, CFG)
    assert len(np.unique(labels[stretch & valid])) == 1  # the stretch is one tracklet of its own
    assert not (set(labels[stretch & valid]) & set(labels[~stretch & valid]))
    # the column check alone confirms it (same column), with or without the ranges
    assert not _veto(d, xy, CFG).vetoed.any()
    assert not _veto(d, xy, CFG, mono).vetoed.any()
    # the range check: exactly the stretch; online from the contact on
    np.testing.assert_array_equal(_veto(d, xy, RANGE, mono).vetoed, stretch & valid)
    np.testing.assert_array_equal(_veto(d, xy, RANGE, mono, causal=True).vetoed,
                                  stretch & valid & (np.asarray(d.video_times) >= t_c))
    # without ranges there is nothing to check; a range 0.2 (log) short is within 0.3
    assert not _veto(d, xy, RANGE).vetoed.any()
    assert not _veto(d, xy, RANGE, _above(d, -0.2)[1]).vetoed.any()
    # the true ranges everywhere: nothing (on the fish the median log ratio is small)
    assert not _veto(d, np.asarray(d.video_xy, float), RANGE, np.asarray(d.mono_range, float)).vetoed.any()


def test_the_range_check_needs_enough_rows_with_a_range(dive):
    d = dive
    valid = np.asarray(d.video_valid, bool)
    xy, mono, stretch, t_c = _above(d, -0.5)
    window = np.abs(np.asarray(d.video_times) - t_c) <= RANGE.sonar_veto_window_s
    in_window = np.flatnonzero(window & stretch & valid)
    assert in_window.size > 10
    for n_rows, vetoed in ((3, False), (4, True)):
        m = mono.copy()
        m[in_window[n_rows:]] = np.nan  # only n_rows rows in the window have a range
        got = _veto(d, xy, RANGE, m).vetoed
        assert got.any() == vetoed, n_rows
        if vetoed:
            np.testing.assert_array_equal(got, stretch & valid)
    # the median, not the mean: one wild range among many right ones contradicts nothing
    m = np.array(d.mono_range, float)
    m[in_window[0]] *= 0.1
    assert not _veto(d, np.asarray(d.video_xy, float), RANGE, m).vetoed.any()


def test_a_cut_contact_checks_by_its_range_only_and_never_confirms(dive):
    # the recording ends 0.3 s after contact 1: with the whole-window rule it checks nothing;
    # with sonar_veto_cut_range_only it contradicts a stretch whose range is wrong (whatever
    # its column) and leaves one whose range agrees unchecked (even one a length off in column)
    d = dive
    t = np.asarray(d.video_times)
    valid = np.asarray(d.video_valid, bool)
    whole = dataclasses.replace(RANGE, sonar_veto_whole_window=True)
    cut_only = dataclasses.replace(whole, sonar_veto_cut_range_only=True)
    xy, mono, stretch, t_c = _above(d, -0.5)
    keep = t <= t_c + 0.3
    geo = _geometry(d)

    def veto(cfg, xy_, mono_):
        return identity.sonar_veto(t[keep], xy_[keep], valid[keep], d.sonar_times, d.sonar_range, d.sonar_bearing,
                                   d.sonar_bearing_sd, geo, WIDTH, cfg, mono_range=mono_[keep])

    assert not veto(whole, xy, mono).vetoed.any()
    got = veto(cut_only, xy, mono)
    np.testing.assert_array_equal(got.vetoed, (stretch & valid)[keep])
    # a stretch one length off in column with the right range: the cut contact says nothing
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    side = np.array(d.video_xy, float)
    side[stretch, 0] += L_px[stretch]
    right = veto(cut_only, side, np.asarray(d.mono_range, float))
    assert not right.vetoed.any()
    assert not right.checked[(stretch & valid)[keep]].any()  # not confirmed either
    # without the range check the option changes nothing (the whole-window rule as before)
    no_range = dataclasses.replace(cut_only, sonar_veto_range_log=0.0)
    assert not veto(no_range, xy, mono).vetoed.any()


def _reference_rivals(times, labels, checked, vetoed, window, causal):
    out = np.zeros(len(times), bool)
    for i in range(len(times)):
        if labels[i] < 0 or checked[i]:
            continue
        for j in range(len(times)):
            if labels[j] < 0 or labels[j] == labels[i] or not checked[j] or vetoed[j]:
                continue
            dt = times[j] - times[i]
            if -window <= dt <= (0.0 if causal else window):
                out[i] = True
                break
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_rival_frames_follow_the_reference_loop(seed):
    rng = np.random.default_rng(seed)
    n = 200
    times = np.sort(rng.uniform(0, 20, n))
    labels = rng.integers(-1, 5, n)
    checked = rng.uniform(size=n) < 0.5
    # a tracklet's frames share their checked state, as sonar_veto's
    lab_checked = rng.uniform(size=5) < 0.5
    checked = np.where(labels >= 0, lab_checked[np.maximum(labels, 0)], False)
    vetoed = checked & (rng.uniform(size=n) < 0.3)
    for causal in (False, True):
        got = identity.rival_frames(times, labels, checked, vetoed, 1.0, causal=causal)
        np.testing.assert_array_equal(got, _reference_rivals(times, labels, checked, vetoed, 1.0, causal))


def test_rivals_veto_an_unchecked_object_seen_beside_the_confirmed_fish(dive):
    # between contacts 1 and 2 every third frame is on an object two lengths to the side:
    # its own tracklet, checked by no contact; with sonar_veto_rivals those frames go
    d = dive
    t = np.asarray(d.video_times)
    valid = np.asarray(d.video_valid, bool)
    c = np.asarray(d.sonar_times)
    mid = (t > c[1] + 1.0) & (t < c[2] - 1.0) & (np.arange(t.size) % 3 == 0)
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    xy = np.array(d.video_xy, float)
    xy[mid, 0] += 2.0 * L_px[mid]
    plain = _veto(d, xy, CFG)
    assert not plain.vetoed.any() and not plain.checked[mid].any()
    riv = _veto(d, xy, dataclasses.replace(CFG, sonar_veto_rivals=True))
    np.testing.assert_array_equal(riv.vetoed, mid & valid)
    online = _veto(d, xy, dataclasses.replace(CFG, sonar_veto_rivals=True), causal=True)
    np.testing.assert_array_equal(online.vetoed, mid & valid)  # the fish's frames just before each


def test_config_rejects_bad_range_check_settings():
    with pytest.raises(ValueError, match="sonar_veto_range_log must be >= 0"):
        FusionConfig(sonar_veto_range_log=-0.1)
    with pytest.raises(ValueError, match="sonar_veto_range_min_rows must be >= 1"):
        FusionConfig(sonar_veto_range_min_rows=0)
    with pytest.raises(ValueError, match="sonar_veto_rival_s must be positive"):
        FusionConfig(sonar_veto_rival_s=0.0)


def test_unchecked_short_tracklets_go_and_checked_or_long_ones_stay(dive):
    # between contacts 1 and 2 two frames jump two lengths to one side (a 2-frame tracklet no
    # contact checks) and, later, six frames to the other (a 6-frame one); near contact 3 the fish itself
    # is seen in only two frames (a 2-frame tracklet the contact confirms)
    d = dive
    t = np.asarray(d.video_times)
    c = np.asarray(d.sonar_times)
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    xy = np.array(d.video_xy, float)
    valid = np.asarray(d.video_valid, bool).copy()
    i0 = int(np.searchsorted(t, c[1] + 1.0))
    i1 = int(np.searchsorted(t, c[2] - 1.5))
    short, long_ = np.zeros(t.size, bool), np.zeros(t.size, bool)
    short[i0:i0 + 2] = True
    long_[i1:i1 + 6] = True
    xy[short, 0] += 2.0 * L_px[short]  # on either side of the fish: two objects, two tracklets
    xy[long_, 0] -= 2.0 * L_px[long_]
    # around contact 3 only two frames valid, 2 s of nothing either side
    near3 = np.abs(t - c[3]) <= 2.0
    keep3 = near3 & (np.abs(t - c[3]) <= 0.05)
    valid &= ~near3 | keep3
    assert keep3.sum() == 2 or keep3.sum() == 3
    args = (t, xy, valid, c, d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd, _geometry(d), WIDTH)
    plain = identity.sonar_veto(*args, CFG)
    assert not plain.vetoed.any() and plain.checked[keep3].all()
    cfg = dataclasses.replace(CFG, sonar_veto_unchecked_min_frames=3)
    got = identity.sonar_veto(*args, cfg)
    np.testing.assert_array_equal(got.vetoed, short & valid)
    # online a tracklet's first two frames are short so far: every tracklet not yet checked
    # loses them (the 6-frame one, the fish's before its first contact and after the gap)
    online = identity.sonar_veto(*args, cfg, causal=True)
    labels = identity.video_tracklets(t, xy, valid, WIDTH, cfg)
    want = np.zeros(t.size, bool)
    seen: dict = {}
    for i in np.flatnonzero(valid):
        seen[labels[i]] = seen.get(labels[i], 0) + 1
        want[i] = seen[labels[i]] < 3 and not online.checked[i]
    np.testing.assert_array_equal(online.vetoed, want)
    assert want[long_].sum() == 2 and want[short].all() and not want[keep3 & (t >= c[3])].any()
    with pytest.raises(ValueError, match="sonar_veto_unchecked_min_frames must be >= 0"):
        FusionConfig(sonar_veto_unchecked_min_frames=-1)


def test_a_monocular_range_of_another_length_is_refused(dive):
    d = dive
    with pytest.raises(ValueError, match=r"mono_range has 3 values for \d+ frames"):
        _veto(d, np.asarray(d.video_xy, float), RANGE, np.ones(3))
