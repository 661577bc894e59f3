"""Round 17 of issue 12: the veto's reachability check between sonar contacts
(``fishtrack_jax.estimation.identity.unreachable_frames``; ``FusionConfig.sonar_veto_reach_speed_mps``,
``sonar_veto_reach_rows``).

References: hand-built tracklets and contacts whose margins are exact arithmetic (a contact
1 m away at the image centre, an object 100 px = 0.5 m to the side); a plain float64 loop
over frames, tracklets and contacts (offline and online) on random tracklets; and a simulated
dive (``simulate_dive``, exact truth) whose video, between two contacts and outside both
windows, is moved three fish lengths to the side (another object no contact checks)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig
from _veto_dives import simulated_veto_dive, zero_lever_geometry

E = pytest.importorskip("fishtrack_jax.estimation")
identity = pytest.importorskip("fishtrack_jax.estimation.identity")

CFG = FusionConfig(video_sonar_veto=True, sonar_veto_rule="nearest")
REACH = dataclasses.replace(CFG, sonar_veto_reach_speed_mps=0.1)
WIDTH = 320
FOCAL = 200.0
FPS = 30.0


def _scene():
    # the fish at the centre column all along (label 0) except two stretches on an object
    # 100 px to the side (0.5 m at the contacts' 1 m): B just after the contact at 0 s,
    # C just before the contact at 10 s
    t = np.arange(0.0, 10.0 + 1e-9, 1.0 / FPS)
    u = np.full(t.size, 160.0)
    lab = np.zeros(t.size, np.int64)
    b = (t >= 1.0) & (t < 1.5)
    c = (t >= 8.0) & (t < 8.5)
    u[b | c] += 100.0
    lab[b], lab[c] = 1, 2
    contacts = (np.array([0.0, 10.0]), np.array([160.0, 160.0]), np.array([1.0, 1.0]), np.array([0.15, 0.15]))
    return t, u, lab, b, c, contacts


def test_an_object_too_far_for_the_speed_is_unreachable_offline_from_either_side():
    t, u, lab, b, c, (c_t, c_u, c_x, tol) = _scene()
    got = identity.unreachable_frames(t, u, lab, c_t, c_u, c_x, tol, FOCAL, 0.1, 10)
    # B: 0.5 m − 0.1 m/s × (1.0 … 1.3 s, median 1.15) = 0.385 m > 0.15; C from the 10 s
    # contact: 0.5 − 0.1 × 1.65 = 0.335 > 0.15; the fish (label 0) is on the contacts' column
    np.testing.assert_array_equal(got, b | c)
    # at 0.4 m/s both are reachable (B: 0.5 − 0.4 × 1.15 = 0.04 m; C: 0.5 − 0.4 × 1.65 < 0)
    np.testing.assert_array_equal(identity.unreachable_frames(t, u, lab, c_t, c_u, c_x, tol, FOCAL, 0.4, 10),
                                  np.zeros(t.size, bool))
    # a wider tolerance at the 0 s contact (its 2σ band, 0.45 m) takes B back: 0.385 < 0.45
    got = identity.unreachable_frames(t, u, lab, c_t, c_u, c_x, np.array([0.45, 0.15]), FOCAL, 0.1, 10)
    np.testing.assert_array_equal(got, c)
    # frames a check judged (label −1) are never touched
    assert not identity.unreachable_frames(t, u, np.where(b | c, -1, lab), c_t, c_u, c_x, tol, FOCAL, 0.1, 10).any()


def test_online_only_the_contacts_before_count():
    t, u, lab, b, c, (c_t, c_u, c_x, tol) = _scene()
    got = identity.unreachable_frames(t, u, lab, c_t, c_u, c_x, tol, FOCAL, 0.1, 10, causal=True)
    # B follows the 0 s contact: unreachable from its first frame; C's contact is still to come
    # (from the 0 s one, 8 s back, it is reachable: 0.5 − 0.8 < 0.15)
    np.testing.assert_array_equal(got, b)


def _reference(times, u, labels, c_t, c_u, c_x, tol, focal, speed, rows, causal):
    out = np.zeros(len(times), bool)
    for i in range(len(times)):
        if labels[i] < 0 or not np.isfinite(u[i]):
            continue
        own = [j for j in range(len(times)) if labels[j] == labels[i] and np.isfinite(u[j])
               and (not causal or times[j] <= times[i])]
        own.sort(key=lambda j: (times[j], j))
        for k in range(len(c_t)):
            if causal and c_t[k] > times[i]:
                continue
            dt = [abs(times[j] - c_t[k]) for j in own]
            order = sorted(range(len(own)), key=lambda m: (dt[m], m))[:rows]
            s = [c_x[k] * abs(u[own[m]] - c_u[k]) / focal - speed * dt[m] for m in order]
            if float(np.median(s)) > tol[k]:
                out[i] = True
                break
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unreachable_frames_follow_the_reference_loop(seed):
    rng = np.random.default_rng(seed)
    n = 160
    times = np.sort(rng.uniform(0, 12, n))
    labels = rng.integers(-1, 6, n)
    u = rng.uniform(0, 320, n)
    u[rng.uniform(size=n) < 0.05] = np.nan  # a few positions missing
    c = 4
    c_t = rng.uniform(0, 12, c)
    c_u = rng.uniform(60, 260, c)
    c_x = rng.uniform(0.6, 2.0, c)
    tol = rng.uniform(0.05, 0.3, c)
    for causal in (False, True):
        for rows in (1, 4, 10):
            got = identity.unreachable_frames(times, u, labels, c_t, c_u, c_x, tol, FOCAL, 0.15, rows, causal=causal)
            want = _reference(times, u, labels, c_t, c_u, c_x, tol, FOCAL, 0.15, rows, causal)
            np.testing.assert_array_equal(got, want, err_msg=f"causal={causal} rows={rows}")
            assert want.any() and not want.all()  # both verdicts occur


@pytest.mark.parametrize("speed", [0.05, 0.3, 1.0])
def test_the_exact_pruning_of_far_contacts_changes_no_verdict(speed):
    # the function skips (tracklet, contact) pairs whose bound c_x·max|u − c_u|/f − speed·(time
    # gap) is within the tolerance; over a 60 s span with contacts throughout most pairs are
    # skipped at 0.3 and 1 m/s, and the verdicts must still be the reference loop's
    rng = np.random.default_rng(7)
    n = 150
    times = np.sort(rng.uniform(0, 60, n))
    labels = np.minimum(times // 4, 13).astype(np.int64)  # tracklets of about 4 s
    labels[rng.uniform(size=n) < 0.1] = -1
    u = rng.uniform(0, 320, n)
    c_t = np.sort(rng.uniform(0, 60, 9))
    c_u = rng.uniform(60, 260, 9)
    c_x = rng.uniform(0.6, 3.0, 9)
    tol = rng.uniform(0.05, 0.3, 9)
    for causal in (False, True):
        got = identity.unreachable_frames(times, u, labels, c_t, c_u, c_x, tol, FOCAL, speed, 4, causal=causal)
        want = _reference(times, u, labels, c_t, c_u, c_x, tol, FOCAL, speed, 4, causal)
        np.testing.assert_array_equal(got, want, err_msg=f"causal={causal}")
        assert want.any()


@pytest.fixture(scope="module")
def dive():
    return simulated_veto_dive(E)


def _geometry(d):
    return zero_lever_geometry(E, d)


def test_the_veto_removes_exactly_an_unchecked_object_beside_the_fish(dive):
    # 0.8–1.7 s after contact 1 (outside its 0.5 s window, and far from contact 2's) the video
    # is on an object three fish lengths to the side: a tracklet no contact checks. With the
    # reachability check exactly its frames go, offline and online; without it none; the
    # fish's own rows (checked by the contacts) all stay
    d = dive
    t = np.asarray(d.video_times)
    valid = np.asarray(d.video_valid, bool)
    c1 = float(d.sonar_times[1])
    stretch = (t >= c1 + 0.8) & (t <= c1 + 1.7)
    L_px = d.focal_px * CFG.sonar_veto_fish_length_m / np.asarray(d.truth_range)
    xy = np.array(d.video_xy, float)
    xy[stretch, 0] += 3.0 * L_px[stretch]
    args = (t, xy, valid, d.sonar_times, d.sonar_range, d.sonar_bearing, d.sonar_bearing_sd, _geometry(d), WIDTH)
    plain = identity.sonar_veto(*args, CFG)
    assert not plain.vetoed.any() and not plain.checked[stretch].any()
    for causal in (False, True):
        got = identity.sonar_veto(*args, REACH, causal=causal)
        np.testing.assert_array_equal(got.vetoed, stretch & valid, err_msg=f"causal={causal}")
        np.testing.assert_array_equal(got.checked, identity.sonar_veto(*args, CFG, causal=causal).checked)
    # the true positions: nothing is unreachable (the fish's tracklets are checked, and none is off)
    true_args = (t, np.asarray(d.video_xy, float), *args[2:])
    assert not identity.sonar_veto(*true_args, REACH).vetoed.any()
    assert not identity.sonar_veto(*true_args, REACH, causal=True).vetoed.any()
    # a fast enough fish could have been there (3 L ≈ 0.9 m in ≥ 0.8 s): at 2 m/s nothing goes
    fast = dataclasses.replace(REACH, sonar_veto_reach_speed_mps=2.0)
    assert not identity.sonar_veto(*args, fast).vetoed.any()


def test_config_rejects_bad_reach_settings():
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sonar_veto_reach_speed_mps must be >= 0 and finite"):
            FusionConfig(sonar_veto_reach_speed_mps=bad)
    with pytest.raises(ValueError, match="sonar_veto_reach_rows must be >= 1"):
        FusionConfig(sonar_veto_reach_rows=0)
    assert FusionConfig().sonar_veto_reach_speed_mps == 0.0  # off by default
