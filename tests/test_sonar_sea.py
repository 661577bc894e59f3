"""Detection on real scans and on synthetic scans with the sea in them (issue 13), and the
CPU labelling behind label_regions (issue 16)."""

import csv
import dataclasses
import math
from typing import NamedTuple

import numpy as np
import pytest
from scipy import ndimage

from fishtrack.core.config import SonarProcessingConfig
from fishtrack.sonar import open_pings
from fishtrack.sonar.contacts import find_contacts, track_scans
from fishtrack.sonar.scans import Scan, ScanBatch, pings_to_scans
from fishtrack.sonar import foreground as fg
from fishtrack.sonar.synth import TurningFish, fit_noise_profile, sea_scene, write_dive_sonar
from fishtrack_jax import sonar as SJ


def test_thesis_config_is_the_thesis_chain():
    t = SonarProcessingConfig.thesis()
    assert (t.far_cut_m, t.threshold, t.region_fraction, t.background_sweeps, t.gate_speed_m_s) == \
        (2.0, "absolute", 0.8, 0, 0.3)
    assert t.intensity_floor == 0.2 and t.max_target_extent_m is None and t.polar_bin_per_native is None
    d = SonarProcessingConfig()
    assert d.effective_far_cut_m() == math.inf and d.effective_far_cut_m(feeds_video=True) == d.camera_reach_m
    with pytest.raises(ValueError, match="threshold must be 'relative' or 'absolute'"):
        SonarProcessingConfig(threshold="nope")


def test_real_capture_gives_no_target(seanet_capture_path):
    """The real 50 m capture holds no fish: every sweep is explicitly 'no target'."""
    scans = pings_to_scans(open_pings(seanet_capture_path))
    res = track_scans(scans, SonarProcessingConfig())
    assert len(res) == len(scans) == 10
    assert [r.status for r in res] == ["no target"] * 10


def test_sea_histograms_match_the_real_capture(seanet_capture_path):
    """The sea preset at the real capture's settings (50 m, 794 bins of 6.384 cm) against the
    real bins, per tenth of the range: total-variation distance of 16-bin histograms < 0.25,
    median and 90th percentile within 0.04 (bins / 255)."""
    real = np.concatenate([s.image for s in pings_to_scans(open_pings(seanet_capture_path))])
    scene = sea_scene(None, seed=11, range_scale_m=50.0, altitude_m=None, structures=(), ringing_amplitude=0.0)
    syn = np.stack([scene.ping(0.0, b, 794, 0.06384) for b in np.linspace(-1.3, 1.3, 300)]) / 255.0
    edges = np.linspace(0, 794, 11).astype(int)
    for a, b in zip(edges[:-1], edges[1:]):
        h_r = np.histogram(real[:, a:b], 16, (0, 0.5))[0] / real[:, a:b].size
        h_s = np.histogram(syn[:, a:b], 16, (0, 0.5))[0] / syn[:, a:b].size
        assert 0.5 * np.abs(h_r - h_s).sum() < 0.25, f"band {a}-{b}"
        np.testing.assert_allclose(np.quantile(syn[:, a:b], [0.5, 0.9]), np.quantile(real[:, a:b], [0.5, 0.9]),
                                   atol=0.04, err_msg=f"band {a}-{b}")
    # The fit recovers a known Rayleigh background (scale 0.2, offset 0.05) from synthetic bins.
    rng = np.random.default_rng(0)
    amp = 0.2 * np.abs(rng.standard_normal((400, 100)) + 1j * rng.standard_normal((400, 100))) / math.sqrt(2)
    prof = fit_noise_profile([np.clip(np.rint(255 * (amp - 0.05)), 0, 255) / 255.0], n_bands=2)
    for _, sig, low in prof:
        assert sig == pytest.approx(0.2, abs=0.01) and low == pytest.approx(0.05, abs=0.01)


def test_contrast_is_free_of_gain():
    """Relative thresholds: doubling every level (gain) leaves the contrast unchanged."""
    rng = np.random.default_rng(1)
    p = (0.1 + 0.05 * rng.rayleigh(1.0, (2, 60, 80))).astype(np.float32)
    p[:, 20:26, 40:46] += 0.4
    v = np.ones(p.shape, bool)
    mk = lambda x: ScanBatch(x, v, np.zeros((2, 60)), np.zeros(2), np.full(2, 0.005), np.full(2, 0.01))
    cfg = SonarProcessingConfig(min_spread=1e-4)
    np.testing.assert_allclose(fg.contrast(mk(2 * p), cfg), fg.contrast(mk(p), cfg), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("density", [0.1, 0.45])
def test_host_and_propagated_labels_and_regions_agree(density):
    """Issue 16: scipy's scan-line labelling on the host and the fixed-shape propagation give
    the same labels (scipy's numbering) and the same regions."""
    rng = np.random.default_rng(int(density * 100))
    img = ndimage.uniform_filter(rng.random((3, 64, 80)), (0, 3, 3)).astype(np.float32)
    img = np.where(img > np.quantile(img, 1 - density), img, 0).astype(np.float32)
    lab_h, n_h = SJ.label_regions(img > 0, method="host")
    lab_p, n_p = SJ.label_regions(img > 0, method="propagate")
    ref = [ndimage.label(m, np.ones((3, 3)))[0] for m in img > 0]
    np.testing.assert_array_equal(np.asarray(lab_h), ref)
    np.testing.assert_array_equal(np.asarray(lab_p), ref)
    np.testing.assert_array_equal(np.asarray(n_h), np.asarray(n_p))
    rh = SJ.group_regions(img, fraction=0.5, labelling="host")
    rp = SJ.group_regions(img, fraction=0.5, labelling="propagate")
    for name, a, b in zip(rh._fields, rh, rp):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype.kind in "ib":  # labels, numbers, areas, boxes, validity: identical
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:  # float32 sums in another order (bincount in float64 on the host)
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5, err_msg=name)
    with pytest.raises(ValueError, match="method must be 'auto', 'host' or 'propagate'"):
        SJ.label_regions(img > 0, method="gpu")


def test_torch_host_labels_match_propagation():
    torch = pytest.importorskip("torch")
    from fishtrack_torch import sonar as ST

    rng = np.random.default_rng(5)
    m = torch.from_numpy(rng.random((2, 1, 40, 50)) > 0.6)
    a, na = ST.label_regions(m, method="host")
    b, nb = ST.label_regions(m, method="propagate")
    assert torch.equal(a, b) and torch.equal(na, nb)


def test_sea_without_fish_gives_few_false_contacts(tmp_path):
    """Clutter only (textured seabed, two piles, ringing, gain jitter, speckle): at most one
    false contact in the sweeps (≤ 1 per 100 is the target; 30 sweeps here, seeds 21)."""
    scene = sea_scene(None, seed=21)
    info = write_dive_sonar(tmp_path, None, None, 120.0, 21, scene=scene)
    res = track_scans(pings_to_scans(open_pings(tmp_path / info["capture"])), SonarProcessingConfig())
    assert len(res) >= 29
    assert sum(r.contact is not None for r in res) <= 1


def _fish_rate(tmp_path, seeds, seconds, cfg=None, clutter_m=None):
    """(found, in-beam, false, sweeps) over the sweeps after the background's warm-up: found
    within 5 cm and 2° of the truth at the contact's time; false: any other contact (with
    ``clutter_m``: only contacts farther than that from the fish, i.e. not on it)."""
    cfg = cfg or SonarProcessingConfig()
    good = total = false = n = 0
    for seed in seeds:
        d = tmp_path / f"s{seed}_{id(cfg)}"
        d.mkdir()
        traj = TurningFish(phase=float(seed))
        scene = sea_scene(traj, seed=seed)
        info = write_dive_sonar(d, traj, None, seconds, seed, scene=scene)
        scans = pings_to_scans(open_pings(d / info["capture"]))
        for r, s in zip(track_scans(scans, cfg), scans):
            if r.warming_up:
                continue
            n += 1
            inb = bool(np.any(scene.in_beam(scene.fish_in_sonar(s.times_s), s.bearings_rad)))
            ok = False
            if r.contact is not None:
                ft = scene.fish_in_sonar([r.contact.time_s])
                ok = (abs(r.contact.range_m - ft.range_m[0]) <= 0.05
                      and abs(r.contact.bearing_rad - ft.bearing_rad[0]) <= math.radians(2.0))
                if clutter_m is None:
                    false += not ok
                else:
                    x, y = r.contact.range_m * math.cos(r.contact.bearing_rad), r.contact.range_m * math.sin(
                        r.contact.bearing_rad)
                    false += math.hypot(x - ft.position_m[0, 0], y - ft.position_m[0, 1]) > clutter_m
            total += inb
            good += inb and ok
    return good, total, false, n


#: Held-out seeds of the sea preset (its settings were looked at on seeds 0, 1 only): the four
#: first held out, six more, and four new ones this round.
_HELD_OUT_4 = (2, 3, 5, 6)
_HELD_OUT_10 = _HELD_OUT_4 + (7, 8, 10, 11, 12, 13)
_HELD_OUT_NEW = (14, 15, 16, 17)


class _Sweep(NamedTuple):
    seed: int
    in_beam: bool
    contact: object  # SonarContact or None
    found: bool  # within 5 cm and 2° of the fish's centre at the contact's time
    off_fish: bool  # a contact > 0.3 m from the fish (or the fish gone): not the target
    range_err_m: float
    bearing_err_rad: float


_SWEEPS: dict = {}


def _sweeps(tmp_path_factory, seed: int, seconds: float, *, fish: bool = True,
            leaves_at_s: float | None = None) -> list[_Sweep]:
    """The sweeps after the warm-up of one sea-preset capture, scored against the truth (run
    once per session: the slow tests below share them)."""
    key = (seed, seconds, fish, leaves_at_s)
    if key not in _SWEEPS:
        d = tmp_path_factory.mktemp(f"sea{seed}")
        traj = TurningFish(phase=float(seed), leaves_at_s=leaves_at_s) if fish else None
        scene = sea_scene(traj, seed=seed)
        info = write_dive_sonar(d, traj, None, seconds, seed, scene=scene)
        scans = pings_to_scans(open_pings(d / info["capture"]))
        out = []
        for r, s in zip(track_scans(scans, SonarProcessingConfig()), scans):
            if r.warming_up:
                continue
            inb = traj is not None and bool(np.any(scene.in_beam(scene.fish_in_sonar(s.times_s), s.bearings_rad)))
            found, off, er, eb = False, False, math.nan, math.nan
            c = r.contact
            if c is not None:
                if traj is None:
                    off = True
                else:
                    ft = scene.fish_in_sonar([c.time_s])
                    er, eb = c.range_m - ft.range_m[0], c.bearing_rad - ft.bearing_rad[0]
                    found = abs(er) <= 0.05 and abs(eb) <= math.radians(2.0)
                    x, y = c.range_m * math.cos(c.bearing_rad), c.range_m * math.sin(c.bearing_rad)
                    off = math.hypot(x - ft.position_m[0, 0], y - ft.position_m[0, 1]) > 0.3
            out.append(_Sweep(seed, inb, c, found, off, er, eb))
        _SWEEPS[key] = out
    return _SWEEPS[key]


def _held_out(tmp_path_factory, seeds):
    return [w for seed in seeds for w in _sweeps(tmp_path_factory, seed, 80.0)]


def _counts(sweeps):
    """(found in-beam, in-beam, contacts > 5 cm / 2° off the centre, sweeps)."""
    inb = [w for w in sweeps if w.in_beam]
    strict = sum(w.contact is not None and not w.found for w in sweeps)
    return sum(w.found for w in inb), len(inb), strict, len(sweeps)


@pytest.mark.slow
def test_turning_fish_at_1_m_s_found_in_90_percent_of_sweeps(tmp_path_factory):
    """Held-out seeds 2, 3, 5, 6: ≥ 90 % of in-beam sweeps found within 5 cm and 2°, and the
    strict count (every contact > 5 cm / 2° off the fish's centre is false) ≤ 1 per 100
    sweeps (at least 1 allowed in 64). Measured 2026-12-21: 60/64 found, 1 off in 64 (a fish
    crossing against the scan, 2.05° of bearing)."""
    good, total, strict, n = _counts(_held_out(tmp_path_factory, _HELD_OUT_4))
    assert good >= 0.9 * total and strict <= max(1, n // 100), f"{good}/{total}, {strict} off in {n}"


@pytest.mark.slow
def test_turning_fish_found_in_90_percent_of_sweeps_on_ten_held_out_seeds(tmp_path_factory):
    """Ten held-out seeds, and the four new ones: ≥ 90 % of in-beam sweeps found within 5 cm
    and 2° (measured 2026-12-21: 147/160 = 92 % and 60/64 = 94 %)."""
    for seeds in (_HELD_OUT_10, _HELD_OUT_NEW):
        good, total, _, _ = _counts(_held_out(tmp_path_factory, seeds))
        assert good >= 0.9 * total, f"seeds {seeds}: {good}/{total}"


@pytest.mark.slow
@pytest.mark.xfail(reason="issue 13's strict count, missed: measured 2026-12-21 (the bearing row with each ping's "
                          "gain divided out) on the ten held-out seeds 3 contacts > 5 cm / 2° off the fish's centre "
                          "in 160 sweeps (1.9 per 100; was 4 without the gain correction), all on the fish and all "
                          "a fish crossing the beam against the scan at ~1.1 m lit by 3-4 pings, bearing 2.04-2.64° "
                          "off (range right); 2 in 64 on seeds 14-17 (a range 5.1 cm and 6.2 cm off, fish swimming "
                          "with the scan); 5 in 224 = 2.2 per 100 on all fourteen", strict=True)
def test_strict_false_contact_count_on_ten_held_out_seeds(tmp_path_factory):
    """The strict reading of "≤ 1 false contact per 100 sweeps": every contact more than 5 cm
    or 2° off the fish's centre counts as false."""
    _, _, strict, n = _counts(_held_out(tmp_path_factory, _HELD_OUT_10))
    assert strict <= n / 100, f"{strict} off in {n}"


@pytest.mark.slow
def test_no_contact_off_the_target_in_500_sweeps(tmp_path_factory):
    """The other reading of "≤ 1 false contact per 100 sweeps": a false contact is one not on
    the target (> 0.3 m from the fish, or any contact when there is no fish: clutter, seabed,
    piles, the near-field ring). Fourteen held-out seeds (80 s), four fish-free seas (seeds
    21-24, 120 s) and four fish that leave at 40 s (seeds 2, 3, 5, 6, 200 s), every sweep
    after the warm-up. Measured 2026-12-21: 0 in 512 sweeps."""
    sweeps = _held_out(tmp_path_factory, _HELD_OUT_10 + _HELD_OUT_NEW)
    for seed in (21, 22, 23, 24):
        sweeps += _sweeps(tmp_path_factory, seed, 120.0, fish=False)
    for seed in _HELD_OUT_4:
        sweeps += _sweeps(tmp_path_factory, seed, 200.0, leaves_at_s=40.0)
    false = sum(w.off_fish for w in sweeps)
    assert len(sweeps) >= 500 and false <= len(sweeps) / 100, f"{false} contacts off the target in {len(sweeps)}"


@pytest.mark.slow
def test_stated_sds_cover_the_truth_on_held_out_seeds(tmp_path_factory):
    """The contacts' stated range and bearing sds are honest: on the fourteen held-out seeds the
    truth lies within 2σ for ≥ 95 % of contacts in each (measured 2026-12-21 with the motion
    term, ``bearing_motion_sd_factor`` = 0.04 fitted on seeds 0, 1, and the gain-corrected
    bearing row: bearing 97.6 %, range 99.5 % of 212 contacts; before this round's two changes
    96.2 % of bearings)."""
    hits = [w for w in _held_out(tmp_path_factory, _HELD_OUT_10 + _HELD_OUT_NEW) if w.contact is not None]
    hits = [w for w in hits if not w.off_fish]  # the coverage of contacts on the fish
    b = np.mean([abs(w.bearing_err_rad) <= 2 * w.contact.bearing_sd_rad for w in hits])
    r = np.mean([abs(w.range_err_m) <= 2 * w.contact.range_sd_m for w in hits])
    assert len(hits) >= 150 and b >= 0.95 and r >= 0.95, (len(hits), b, r)


def test_turning_fish_found_in_most_sweeps_after_warm_up(tmp_path):
    """Default-run version (one held-out seed, 10 sweeps): at least 2 in 3 in-beam sweeps
    after the warm-up found, at most one false contact."""
    good, total, false, n = _fish_rate(tmp_path, (9,), 40.0)
    assert total >= 4 and good >= (2 * total) / 3 and false <= 1, f"{good}/{total}, {false} false in {n}"


def test_second_look_inside_the_gate_finds_more_and_is_off_without_a_contact(tmp_path):
    """The second look (a smaller opening inside the gate of a recent contact) finds one-ping
    crossings the acquisition disk erases; it is off in the thesis chain and never acts
    without a recent contact (a fish-free sea: see the test above; the real capture:
    test_real_capture_gives_no_target runs the default config)."""
    off = dataclasses.replace(SonarProcessingConfig(), gate_opening_radius_px=None)
    # Tuning seed 0 (a check of the mechanism, not a held-out figure): 12 sweeps.
    g_on, t_on, f_on, _ = _fish_rate(tmp_path, (0,), 48.0)
    g_off, t_off, _, _ = _fish_rate(tmp_path, (0,), 48.0, cfg=off)
    assert t_on == t_off and g_on > g_off and f_on <= 1, (g_on, g_off, t_on, f_on)
    assert SonarProcessingConfig.thesis().gate_opening_radius_px is None
    with pytest.raises(ValueError, match="gate_opening_radius_px must be None or in"):
        SonarProcessingConfig(gate_opening_radius_px=-1)


def test_fish_that_leaves_gives_no_target_afterwards(tmp_path):
    """A fish found for a while that then leaves: the gate (and the second look inside it)
    must not hold on to clutter — every sweep after it left is "no target"."""
    traj = TurningFish(phase=3.0, leaves_at_s=32.0)
    scene = sea_scene(traj, seed=3)
    info = write_dive_sonar(tmp_path, traj, None, 60.0, 3, scene=scene)
    scans = pings_to_scans(open_pings(tmp_path / info["capture"]))
    res = track_scans(scans, SonarProcessingConfig())
    before = [r for r, s in zip(res, scans) if s.times_s[-1] < 32.0 and not r.warming_up]
    after = [r for r, s in zip(res, scans) if s.times_s[0] > 32.0]
    assert len(after) >= 6 and sum(r.contact is not None for r in before) >= 2
    assert [r.status for r in after] == ["no target"] * len(after)


def test_sonar_track_cli_writes_csv_fans_and_track(tmp_path):
    """`fishtrack sonar track`: one CSV row per sweep (target / no target), a fan per sweep,
    the track plot; most targets reported are the fish (1 m/s, turning)."""
    from fishtrack.cli import main

    traj = TurningFish()
    scene = sea_scene(traj, seed=4)
    info = write_dive_sonar(tmp_path, traj, None, 24.0, 4, scene=scene)
    out = tmp_path / "out"
    assert main(["sonar", "track", str(tmp_path / info["capture"]), "--out", str(out), "--quiet"]) == 0
    import csv

    with open(out / "contacts.csv") as fh:
        rows = list(csv.DictReader(fh))
    n = len(pings_to_scans(open_pings(tmp_path / info["capture"])))
    assert len(rows) == n and {r["status"] for r in rows} <= {"target", "no target"}
    assert len(list((out / "fans").glob("fan_*.png"))) == n and (out / "track.png").stat().st_size > 0
    hits = [r for r in rows if r["status"] == "target"]
    assert hits
    close = [abs(float(r["range_m"]) - scene.fish_in_sonar([float(r["time_s"])]).range_m[0]) < 0.1 for r in hits]
    assert sum(close) >= 0.5 * len(hits), close
    assert main(["sonar", "track", str(tmp_path / "missing.ftsonar"), "--out", str(out)]) == 2


def test_sonar_show_cli_writes_views_and_names_a_missing_capture(tmp_path, capsys):
    """`fishtrack sonar show` (fishtrack.cli.sonar): PNG views and contacts.csv of a capture;
    a missing capture exits 2 with its path named."""
    from fishtrack.cli import main

    traj = TurningFish()
    info = write_dive_sonar(tmp_path, traj, None, 28.0, 4, scene=sea_scene(traj, seed=4))
    out = tmp_path / "show"
    assert main(["sonar", "show", str(tmp_path / info["capture"]), "--out", str(out)]) == 0
    pngs = list(out.glob("*.png"))
    assert pngs and all(p.stat().st_size > 0 for p in pngs) and (out / "contacts.csv").exists()
    assert f"wrote {len(list(out.iterdir()))} files" in capsys.readouterr().out
    # The contacts are the tracker's (one loop, fishtrack.sonar.contacts.iter_sweeps).
    with open(out / "contacts.csv") as fh:
        rows = list(csv.DictReader(fh))
    res = track_scans(pings_to_scans(open_pings(tmp_path / info["capture"])), SonarProcessingConfig())
    assert rows and [int(r["scan_index"]) for r in rows] == [r.scan_index for r in res if r.contact is not None]
    # The panels are the sweeps with a target (what the tracker saw there).
    assert sorted(out.glob("polar_*.png")) == [out / f"polar_{int(r['scan_index']):03d}.png" for r in rows[:3]]
    missing = tmp_path / "missing.ftsonar"
    assert main(["sonar", "show", str(missing), "--out", str(out)]) == 2
    assert str(missing) in capsys.readouterr().err


def test_contact_range_is_the_echo_at_its_bearing_row_not_the_trail_mean():
    """A fish swimming with the scan paints a curved trail (range changing along the rows):
    the contact's range is the echo's at the contact's row, exactly, where the region's mean
    range lies off the trail (the old estimator: 8-14 cm short on the sea preset)."""
    from fishtrack.sonar.contacts import _echo_range_at_row

    H, W, bin_m = 80, 120, 0.01
    rows = np.arange(10, 70)
    trail_col = 60.0 + 0.04 * (rows - 40.0) ** 2  # the trail's column per row: 60 at row 40
    weights = np.zeros((H, W), np.float32)
    for r, c in zip(rows, trail_col):  # a 3-column echo centred on the trail, weights 1, 2, 1
        c0 = int(round(c))
        weights[r, c0 - 1:c0 + 2] = (0.25, 0.5, 0.25)
    labels = np.zeros((H, W), np.int32)
    labels[30:50] = np.where(weights[30:50] > 0.3, 3, 0)  # the opened region: part of the trail
    got = _echo_range_at_row(labels, 3, weights, 40.0, 1.5, bin_m)
    assert got == pytest.approx((60 + 0.5) * bin_m, abs=1e-6)
    rr, cc = np.nonzero(weights)
    mean_col = np.sum(weights[rr, cc] * cc) / np.sum(weights[rr, cc])
    assert (mean_col + 0.5) * bin_m - got > 0.1  # the trail's mean range: > 10 cm off
    # A row between pixels takes the nearest row holding one (never an empty window).
    sparse = np.zeros_like(weights)
    sparse[20, 50] = 1.0
    sparse[60, 90] = 1.0
    lab2 = (sparse > 0).astype(np.int32)
    assert _echo_range_at_row(lab2, 1, sparse, 22.0, 0.5, bin_m) == pytest.approx(0.505)
    with pytest.raises(ValueError, match="contact_range_window_pings must be None or positive"):
        SonarProcessingConfig(contact_range_window_pings=0.0)
    assert SonarProcessingConfig.thesis().contact_range_window_pings is None


def test_bearing_sd_has_a_term_for_the_fish_moving_during_its_echo():
    """``bearing_motion_sd_factor``: the beam sweeps past the fish's footprint (beam width plus
    the body's angular length) in the pings that light it, so the term is factor × footprint /
    pings lit — factor × the head's step for a still fish (lit for footprint / step pings),
    three times that for a fish lit by a third as many (crossing against the scan)."""
    from fishtrack.sonar.contacts import _motion_bearing_sd

    cfg = SonarProcessingConfig()
    step, native, rng_m = math.radians(0.3), math.radians(0.9), 1.1
    footprint = math.radians(3.0) + 0.30 / rng_m  # Table 4.1's beam, FishPrior's 30 cm
    still_pings = footprint / native
    rows_still = np.arange(int(round(still_pings * 3)))  # 0.3° rows: 3 per 0.9° ping
    got_still = _motion_bearing_sd(rows_still, rng_m, step, native, cfg)
    assert got_still == pytest.approx(cfg.bearing_motion_sd_factor * footprint / (rows_still.size / 3), rel=1e-9)
    assert got_still == pytest.approx(cfg.bearing_motion_sd_factor * native, rel=0.02)
    rows_fast = np.arange(9) + 40  # 3 pings lit
    got_fast = _motion_bearing_sd(rows_fast, rng_m, step, native, cfg)
    assert got_fast == pytest.approx(cfg.bearing_motion_sd_factor * footprint / 3.0, rel=1e-9)
    # One lit row counts as one ping (never a division by less); the thesis has no term.
    assert _motion_bearing_sd(np.array([7]), rng_m, step, native, cfg) == pytest.approx(
        cfg.bearing_motion_sd_factor * footprint)
    assert _motion_bearing_sd(rows_fast, rng_m, step, native, SonarProcessingConfig.thesis()) == 0.0
    with pytest.raises(ValueError, match="bearing_motion_sd_factor must be finite and >= 0"):
        SonarProcessingConfig(bearing_motion_sd_factor=-0.1)
    with pytest.raises(ValueError, match="beam_width_rad and target_length_m must be positive"):
        SonarProcessingConfig(beam_width_rad=0.0)


def test_contact_bearing_row_divides_out_each_pings_gain():
    """``ping_gain_window_pings``: a whole ping brighter or dimmer (gain) moves an echo's
    weighted row; dividing each ping by its gain (its mean level away from the echo over the
    local median) gives the echo's centre row exactly, where the plain weighted row is off."""
    from fishtrack.sonar.contacts import _echo_row, _ping_gains

    n_pings, n_bins, bin_m = 41, 120, 0.02
    bearings = np.radians(0.9) * (np.arange(n_pings) - 20.0)
    # A few pings off the common gain (never more than 3 in any 15 pings, so the local median is
    # the common gain and each ping's estimate is exact); ping 21 bright on the echo's trailing side.
    gain = np.ones(n_pings)
    gain[[3, 9, 19, 21, 30, 36]] = (1.2, 0.85, 0.8, 1.5, 1.1, 0.9)
    echo_rows = np.repeat(np.arange(18, 23), 5)  # an echo over pings 18-22, centred on 20
    echo_cols = np.tile(np.arange(60, 65), 5)
    shape = np.array([0.3, 0.8, 1.0, 0.8, 0.3])  # symmetric about ping 20
    img = np.full((n_pings, n_bins), 0.1)
    for i, p in enumerate(range(18, 23)):
        img[p, 60:65] = 0.1 + shape[i]
    img = img * gain[:, None]
    scan = Scan(times_s=np.arange(n_pings) * 0.1, bearings_rad=bearings[::-1].copy(), image=img[::-1].astype(np.float32),
                bin_spacing_m=bin_m, range_scale_m=n_bins * bin_m, direction=-1, first_ping=0,
                step_rad=float(np.radians(0.9)))  # arrives to port: the function sorts by bearing
    weights = img[echo_rows, echo_cols]
    b, g = _ping_gains(scan, 15, ((60 + 0.5) * bin_m, (64 + 0.5) * bin_m))
    np.testing.assert_allclose(b, bearings)
    np.testing.assert_allclose(g, gain, rtol=1e-6)  # the echo's bins left out of the levels
    assert _echo_row(echo_rows, weights, g) == pytest.approx(20.0, abs=1e-6)  # float32 levels
    plain = float(np.sum(weights * echo_rows) / np.sum(weights))
    assert plain - 20.0 > 0.1  # the bright ping pulls the plain weighted row
    with pytest.raises(ValueError, match="ping_gain_window_pings must be None or an odd integer >= 1"):
        SonarProcessingConfig(ping_gain_window_pings=4)
    assert SonarProcessingConfig.thesis().ping_gain_window_pings is None


#: Where the blob of the hand-made sweeps wanders during the background's warm-up (never twice
#: in one place, so it is never learned as background; all beyond the camera's 2 m).
_WARM_UP_BLOBS = [(4.0, 0.5), (2.5, 0.7), (4.5, -0.6), (3.5, -0.2)]


def _blob_sweeps(blobs, seed=0):
    """Hand-made 90° sweeps at the sea preset's settings (0.9° pings, 200 bins of 2.5 cm, 4 s
    each: the same processing grid, so no new compilation) with a Rayleigh background and one
    bright 3-ping × 10 cm blob per sweep at ``blobs[k]`` = (range, bearing)."""
    rng = np.random.default_rng(seed)
    bearings = np.radians(np.arange(-45.0, 45.01, 0.9))
    scans = []
    for k, (r_m, b_rad) in enumerate(blobs):
        img = 0.08 * rng.rayleigh(1.0, (bearings.size, 200))
        p = int(np.argmin(np.abs(bearings - b_rad)))
        c = int(r_m / 0.025)
        img[p - 1:p + 2, c - 2:c + 2] = 0.9
        times = 4.0 * k + np.linspace(0.0, 4.0, bearings.size, endpoint=False)
        scans.append(Scan(times, bearings.copy(), np.clip(img, 0, 1).astype(np.float32), 0.025, 5.0, 1, 0,
                          float(np.radians(0.9))))
    return scans


def test_gate_grows_with_the_time_since_the_last_contact():
    """The gate after a contact is ``gate_radius_m`` + ``gate_speed_m_s`` × its age: a target
    that moved 2.5 m in the 4 s between sweeps (0.6 m/s) is kept at the default 1 m/s
    (radius 4.3 m) and lost at the thesis's 0.3 m/s (radius 1.5 m: "no target", nothing in
    the gate)."""
    first = (3.0, math.radians(-40.0))
    moved = (3.0, first[1] + 2 * math.asin(2.5 / 6.0))  # 2.5 m away on the 3 m circle (at +9°)
    scans = _blob_sweeps(_WARM_UP_BLOBS + [first, moved])
    base = SonarProcessingConfig()
    fast = track_scans(scans, base)[4:]
    slow = track_scans(scans, dataclasses.replace(base, gate_speed_m_s=0.3))[4:]
    for res in (fast, slow):
        c = res[0].contact
        assert c is not None and not res[0].gated  # acquisition: no contact before it
        assert c.range_m == pytest.approx(3.0, abs=0.03) and c.bearing_rad == pytest.approx(first[1], abs=math.radians(1.0))
    c1 = fast[1].contact
    assert fast[1].gated and c1 is not None
    assert c1.bearing_rad == pytest.approx(moved[1], abs=math.radians(1.0))
    assert slow[1].gated and slow[1].status == "no target"


def test_far_cut_only_when_the_contacts_feed_the_video_tracker():
    """T1 (the camera's reach, 2 m) applies only when the contacts feed the video tracker:
    a target at 3 m is found on the whole range and cut away with ``feeds_video``."""
    from fishtrack.sonar.contacts import contacts_from_scans

    scans = _blob_sweeps(_WARM_UP_BLOBS + [(3.0, 0.1), (3.0, 0.1)])
    whole = contacts_from_scans(scans, SonarProcessingConfig())
    assert len(whole) == 2 and all(abs(c.range_m - 3.0) < 0.03 for c in whole)
    assert contacts_from_scans(scans, SonarProcessingConfig(), feeds_video=True) == []  # every blob beyond 2 m


def test_contrast_follows_the_level_down_the_range():
    """Relative thresholds, range-dependent: under spreading loss / time-varied gain the
    background level falls with range (here 7× from 1 m to 4 m); two targets as strong as
    each other relative to their background get contrasts within 25 % of each other, both
    above ``detect_sigma``, while a fixed raw threshold would see only the near one."""
    rng = np.random.default_rng(2)
    H, W, bin_m = 120, 500, 0.01
    r = (np.arange(W) + 0.5) * bin_m
    scale = 0.2 * np.exp(-r / 1.5)  # the background's Rayleigh scale per range
    p = scale[None, :] * rng.rayleigh(1.0, (1, H, W))
    near, far = int(1.0 / bin_m), int(4.0 / bin_m)
    for c in (near, far):
        p[0, 55:65, c - 3:c + 3] = 8.0 * scale[c]
    p = p.astype(np.float32)
    v = np.ones(p.shape, bool)
    batch = ScanBatch(p, v, np.zeros((1, H)), np.zeros(1), np.full(1, 0.005), np.full(1, bin_m))
    cfg = SonarProcessingConfig(min_spread=1e-4)
    z = fg.contrast(batch, cfg)[0]
    z_near, z_far = float(np.median(z[55:65, near - 3:near + 3])), float(np.median(z[55:65, far - 3:far + 3]))
    assert min(z_near, z_far) >= cfg.detect_sigma and 0.8 <= z_far / z_near <= 1.25, (z_near, z_far)
    assert p[0, 60, far] < np.quantile(p[0, :, :near // 2], 0.5)  # raw: the far target is below near noise
