"""Fish detection in synthetic sonar scans with exact truth (thesis §4.3.2, eq. 5.6–5.7)."""

import csv
import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

from fishtrack.core.config import SonarProcessingConfig
from fishtrack.sonar import open_pings
from fishtrack.sonar.contacts import SonarContact, find_contacts
from fishtrack.sonar.synth import SonarScene, write_dive_sonar
from fishtrack_jax import sonar as SJ

SECONDS = 60.0  # 15 sweeps of ~4 s
#: These tests reproduce the thesis's chain on thesis-like synthetic scans.
THESIS = SonarProcessingConfig.thesis()


class _State(NamedTuple):
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    heading_rad: np.ndarray
    pitch_rad: np.ndarray


class _Cruise:
    """A fish cruising slowly (≤ 0.1 m/s) through the sonar's view, in the camera frame."""

    def __init__(self, x0=1.1, ax=0.4, bearing_deg=25.0, z=0.0, phase=0.0):
        self.x0, self.ax, self.b, self.z, self.phase = x0, ax, math.radians(bearing_deg), z, phase

    def _pos(self, t):
        x = self.x0 + self.ax * np.sin(2 * np.pi * t / 41.0 + self.phase)
        brg = self.b * np.sin(2 * np.pi * t / 57.0 + 1.0 + self.phase)
        return np.stack([x, x * np.tan(brg), self.z + 0.04 * np.sin(2 * np.pi * t / 23.0)], 1)

    def state(self, times_s):
        t = np.atleast_1d(np.asarray(times_s, float))
        p = self._pos(t)
        v = (self._pos(t + 1e-4) - self._pos(t - 1e-4)) / 2e-4
        return _State(p, v, np.arctan2(v[:, 1], v[:, 0]), np.zeros_like(t))


def _read_truth(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    d = tmp_path_factory.mktemp("sonar_dive")
    traj = _Cruise()
    info = write_dive_sonar(d, traj, None, SECONDS, seed=3)
    return d, traj, info


@pytest.fixture(scope="module")
def contacts(dive):
    d, _, info = dive
    return find_contacts(d / info["capture"], THESIS)


def test_capture_and_truth_files(dive):
    d, traj, info = dive
    pings = open_pings(d / info["capture"])
    truth = _read_truth(d / info["sonar_truth"])
    assert len(pings) == info["n_pings"] == truth["time_s"].size
    assert list(truth)[:4] == ["time_s", "bearing_rad", "in_beam", "range_m"]
    np.testing.assert_allclose([p.time_s for p in pings], truth["time_s"], atol=1e-6)
    np.testing.assert_allclose([p.bearing_rad for p in pings], truth["bearing_rad"], atol=1e-5)
    # Thesis settings: 90° sector, 5 m range, ~4 s per sweep.
    b = truth["bearing_rad"]
    assert b.min() == pytest.approx(-math.pi / 4, abs=1e-3) and b.max() == pytest.approx(math.pi / 4, abs=1e-3)
    assert pings[0].range_scale_m == pytest.approx(5.0)
    assert info["sweep_s"] == pytest.approx(4.0)
    # Range truth = |P_cam + T_cam - T_sonar| (both mountings unrotated).
    p = traj.state(truth["time_s"]).position_m + np.array([0.05, 0.0, 0.15])
    np.testing.assert_allclose(truth["range_m"], np.linalg.norm(p, axis=1), atol=1e-5)
    assert truth["in_beam"].sum() > 0


def test_detection_range_5cm_bearing_2deg_in_90_percent(dive, contacts):
    d, traj, info = dive
    scene = SonarScene(trajectory=traj)
    cfg = SonarProcessingConfig.thesis()
    from fishtrack.sonar.scans import pings_to_scans

    scans = pings_to_scans(open_pings(d / info["capture"]))
    by_scan = {c.scan_index: c for c in contacts}
    good = total = 0
    for k, s in enumerate(scans):
        # Where the fish is when the beam crosses it: the ping nearest its bearing.
        f_all = scene.fish_in_sonar(s.times_s)
        j = int(np.argmin(np.abs(f_all.bearing_rad - s.bearings_rad)))
        r, b, e = f_all.range_m[j], f_all.bearing_rad[j], f_all.elevation_rad[j]
        in_sector = s.bearings_rad.min() + 0.1 < b < s.bearings_rad.max() - 0.1
        detectable = (in_sector and abs(e) < 0.4 * scene.beam_v_rad
                      and cfg.near_cut_m + 0.2 < r < cfg.far_cut_m - 0.2 and r < scene.seabed_onset_m() - 0.1)
        if not detectable:
            continue
        total += 1
        c = by_scan.get(k)
        if c is None:
            continue
        ft = scene.fish_in_sonar([c.time_s])
        if abs(c.range_m - ft.range_m[0]) <= 0.05 and abs(c.bearing_rad - ft.bearing_rad[0]) <= math.radians(2.0):
            good += 1
    assert total >= 10
    assert good >= 0.9 * total, f"{good}/{total} scans within 5 cm / 2°"


def test_contacts_in_time_order_with_sane_uncertainty(contacts):
    assert len(contacts) >= 10
    t = [c.time_s for c in contacts]
    assert t == sorted(t)
    for c in contacts:
        assert isinstance(c, SonarContact)
        assert 0.005 < c.range_sd_m < 0.2 and math.radians(0.1) < c.bearing_sd_rad < math.radians(6)
        assert 0 < c.strength <= 1


@pytest.mark.torch
def test_same_contacts_from_pings_and_from_torch(dive, contacts):
    d, _, info = dive
    pings = open_pings(d / info["capture"])[:250]  # the first sweeps keep torch quick
    from_pings = find_contacts(list(pings), THESIS)
    torch_c = find_contacts(list(pings), THESIS, backend="torch")
    first = [c for c in contacts if c.scan_index < len(from_pings) + 1 and c.time_s < pings[-1].time_s]
    assert [c.scan_index for c in from_pings] == [c.scan_index for c in torch_c]
    for a, b in zip(from_pings, torch_c):
        assert a.range_m == pytest.approx(b.range_m, abs=1e-5)
        assert a.bearing_rad == pytest.approx(b.bearing_rad, abs=1e-5)
    for a, b in zip(from_pings, first):
        assert a.range_m == pytest.approx(b.range_m, abs=1e-6)


def test_no_fish_no_contact(tmp_path):
    info = write_dive_sonar(tmp_path, None, None, 12.0, seed=5)
    assert find_contacts(tmp_path / info["capture"], THESIS) == []


def test_multiple_echoes_not_reported(tmp_path):
    """Multiple echoes as strong as the fish and smeared wider (at 2× and 3× its range on its
    bearing) are inside the 2 m cut and win the 80 % grouping; none may become a contact.
    Without gating, so that only the echo rules stand between them and a report."""
    traj = _Cruise(x0=0.62, ax=0.05, bearing_deg=15.0)
    scene = SonarScene(trajectory=traj, seed=9, multiple_gain=1.0, n_multiples=2)
    info = write_dive_sonar(tmp_path, traj, None, 16.0, seed=9, scene=scene)
    cfg = dataclasses.replace(THESIS, gate_max_age_s=0.0)
    cs = find_contacts(tmp_path / info["capture"], cfg)
    assert len(cs) >= 1
    for c in cs:
        r_true = scene.fish_in_sonar([c.time_s]).range_m[0]
        assert abs(c.range_m - r_true) < 0.08, (c.range_m, r_true)
    # Control: with both echo rules off the echoes are reported, so the rules did the work.
    off = dataclasses.replace(THESIS, gate_max_age_s=0.0, echo_range_tol_m=0.0, echo_source_fraction=10.0)
    cs_off = find_contacts(tmp_path / info["capture"], off)
    assert any(abs(c.range_m - 2 * scene.fish_in_sonar([c.time_s]).range_m[0]) < 0.1 for c in cs_off)


def _regions(rng_rows_cols_areas, K=4):
    """Regions with given (row, col, area) per region, for identify_target alone."""
    n = len(rng_rows_cols_areas)
    wc = np.zeros((1, K, 2), np.float32)
    area = np.zeros((1, K), np.int32)
    for i, (r, c, a) in enumerate(rng_rows_cols_areas):
        wc[0, i] = (r, c)
        area[0, i] = a
    valid = area > 0
    z = np.zeros((1, K), np.float32)
    return SJ.Regions(labels=jnp.zeros((1, 4, 4), jnp.int32), label=jnp.asarray(np.arange(K)[None] * valid),
                      area=jnp.asarray(area), centroid=jnp.asarray(wc), weighted_centroid=jnp.asarray(wc),
                      variance=jnp.ones((1, K, 2)), peak=jnp.asarray(z + valid), strength=jnp.asarray(z + area),
                      bbox=jnp.zeros((1, K, 4), jnp.int32), echo_ratio=jnp.zeros((1, K)),
                      valid=jnp.asarray(valid)), n


def test_identify_rejects_equally_spaced_echo_even_when_larger():
    # Bin spacing 1 cm: region 0 at 0.605 m, region 1 at 1.205 m (2×) on the same bearing and
    # larger, so without the echo rule it would win on size.
    regs, _ = _regions([(50, 60, 20), (50.5, 120, 40)])
    args = (jnp.array([0.01]), jnp.array([-0.5]), jnp.array([0.01]))
    t = SJ.identify_target(regs, *args, min_region_px=4)
    assert bool(t.valid[0]) and int(t.region[0]) == 0
    assert float(t.range_m[0]) == pytest.approx(0.605, abs=1e-6)
    # Control: on a different bearing the far region is no echo and wins on size.
    regs2, _ = _regions([(50, 60, 20), (80, 120, 40)])
    assert int(SJ.identify_target(regs2, *args, min_region_px=4).region[0]) == 1
    # Minimum size: a region smaller than min_region_px is abandoned.
    regs3, _ = _regions([(50, 60, 3)])
    assert not bool(SJ.identify_target(regs3, *args, min_region_px=4).valid[0])


def test_identify_gate_picks_the_region_near_the_gate():
    regs, _ = _regions([(10, 50, 40), (80, 100, 20)])
    args = (jnp.array([0.01]), jnp.array([-0.5]), jnp.array([0.01]))
    rng1, brg1 = (100 + 0.5) * 0.01, -0.5 + 80 * 0.01
    t = SJ.identify_target(regs, *args, jnp.array([[rng1 + 0.05]]), jnp.array([[brg1]]), jnp.array([[True]]),
                           gate_radius_m=0.3, min_region_px=4)
    assert int(t.region[0]) == 1
    t = SJ.identify_target(regs, *args, jnp.array([[rng1 + 0.05]]), jnp.array([[brg1]]), jnp.array([[False]]),
                           gate_radius_m=0.3, min_region_px=4)
    assert int(t.region[0]) == 0  # gate not valid: the largest region
    t = SJ.identify_target(regs, *args, jnp.array([[3.0]]), jnp.array([[0.0]]), jnp.array([[True]]),
                           gate_radius_m=0.3, min_region_px=4)
    assert not bool(t.valid[0])  # nothing inside the gate


def test_show_capture_writes_pngs(dive, tmp_path):
    from fishtrack.sonar.show import show_capture

    d, _, info = dive
    written = show_capture(d / info["capture"], tmp_path / "show")
    names = {p.name for p in written}
    assert {"fans.png", "waterfall.png", "contacts.csv"} <= names
    # Polar panels of the first sweeps with a target (named by sweep), else of the first sweeps.
    import csv

    with open(tmp_path / "show" / "contacts.csv") as fh:
        hit = [int(r["scan_index"]) for r in csv.DictReader(fh)][:3]
    assert sorted(n for n in names if n.startswith("polar_")) == [f"polar_{k:03d}.png" for k in (hit or [0, 1, 2])]
    for p in written:
        assert p.stat().st_size > 100
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # a 160° sector: its own (wider) batch shape, so its own compilation
def test_real_micron_capture_runs_through(seanet_capture_path):
    """The field capture (50 m range, ADInterval 133 ≈ 6.4 cm bins): the chain runs, and every
    contact lies inside the special-threshold band, in time order."""
    cfg = SonarProcessingConfig.thesis()
    cs = find_contacts(seanet_capture_path, cfg)
    assert [c.time_s for c in cs] == sorted(c.time_s for c in cs)
    for c in cs:
        assert cfg.near_cut_m <= c.range_m <= cfg.far_cut_m
        assert -math.pi / 2 < c.bearing_rad < math.pi / 2


@pytest.mark.slow
def test_detection_on_synth_fish_trajectories(tmp_path):
    """The dive generator's own trajectories (faster, wandering fish): ≥ 90 % within 5 cm / 2°."""
    from fishtrack.sonar.scans import pings_to_scans
    from fishtrack.synth.trajectory import FishTrajectory

    cfg = SonarProcessingConfig.thesis()
    good = total = 0
    for seed in range(3):
        d = tmp_path / f"d{seed}"
        d.mkdir()
        traj = FishTrajectory(seed=seed)
        info = write_dive_sonar(d, traj, None, 60.0, seed)
        scene = SonarScene(trajectory=traj)
        scans = pings_to_scans(open_pings(d / info["capture"]))
        cs = {c.scan_index: c for c in find_contacts(d / info["capture"], cfg)}
        for k, s in enumerate(scans):
            f = scene.fish_in_sonar(s.times_s)
            j = int(np.argmin(np.abs(f.bearing_rad - s.bearings_rad)))
            if not (s.bearings_rad.min() + 0.1 < f.bearing_rad[j] < s.bearings_rad.max() - 0.1
                    and abs(f.elevation_rad[j]) < 0.4 * scene.beam_v_rad and 0.3 < f.range_m[j] < 1.8):
                continue
            total += 1
            c = cs.get(k)
            if c is not None:
                ft = scene.fish_in_sonar([c.time_s])
                good += (abs(c.range_m - ft.range_m[0]) <= 0.05
                         and abs(c.bearing_rad - ft.bearing_rad[0]) <= math.radians(2.0))
    assert total >= 30 and good >= 0.9 * total, f"{good}/{total}"


def test_video_estimate_gates_the_search(dive, contacts):
    """§4.3.2: only regions near the previous sonar fix or the current video estimate count."""
    d, traj, info = dive
    scene = SonarScene(trajectory=traj)

    def at_fish(t):
        f = scene.fish_in_sonar([t])
        return float(f.range_m[0]), float(f.bearing_rad[0])

    gated = find_contacts(d / info["capture"], THESIS, video_estimates=at_fish)
    assert [c.scan_index for c in gated] == [c.scan_index for c in contacts]
    # A video estimate far from the fish (and no earlier sonar fix): nothing is accepted.
    assert find_contacts(d / info["capture"], THESIS, video_estimates=lambda t: (1.9, -0.7)) == []
    # No estimate at some times (None) is no gate then.
    assert len(find_contacts(d / info["capture"], THESIS, video_estimates=lambda t: None)) == len(contacts)
