"""Pings → scans: sweep splitting, batching onto a bearing grid, fan geometry, waterfall."""

import math

import numpy as np
import pytest

from fishtrack.sonar import SonarPing
from fishtrack.sonar.scans import (bin_range_m, fan_pixel, pings_to_scans, polar_to_cartesian,
                                   polar_to_fan, range_to_bin, scans_to_batch, split_sweeps,
                                   waterfall)

STEP = math.radians(0.9)


def _pings(bearings, n_bins=50, spacing=0.02, fill=None):
    out = []
    for k, b in enumerate(bearings):
        bins = np.full(n_bins, k % 256, np.uint8) if fill is None else fill(k, b)
        out.append(SonarPing(time_s=0.04 * k, bearing_rad=float(b), bins=bins, bin_spacing_m=spacing,
                             range_scale_m=5.0))
    return out


def test_ping_pong_splits_at_reversals():
    fwd = -math.pi / 4 + STEP * np.arange(101)
    back = fwd[::-1][1:]
    seq = np.concatenate([fwd, back, fwd[1:]])
    sweeps = split_sweeps(seq)
    assert sweeps == [(0, 101), (101, 201), (201, 301)]
    scans = pings_to_scans(_pings(seq))
    assert [s.direction for s in scans] == [1, -1, 1]
    assert [s.image.shape[0] for s in scans] == [101, 100, 100]
    assert scans[1].first_ping == 101
    assert scans[0].step_rad == pytest.approx(STEP)


def test_one_way_sector_splits_at_fly_back():
    fwd = -math.pi / 4 + STEP * np.arange(101)
    seq = np.concatenate([fwd, fwd, fwd])
    assert split_sweeps(seq) == [(0, 101), (101, 202), (202, 303)]


def test_continuous_splits_each_full_turn_through_the_wrap():
    n = 400  # 0.9° steps: 400 pings = one turn
    b = -math.pi + 0.3 + STEP * np.arange(2 * n + 10)
    wrapped = (b + math.pi) % (2 * math.pi) - math.pi
    sweeps = split_sweeps(wrapped)
    assert [e - s for s, e in sweeps][:2] == [n, n]
    scans = pings_to_scans(_pings(wrapped))
    assert np.all(np.diff(scans[0].bearings_rad) > 0)  # unwrapped within the scan


def test_settings_change_starts_a_new_scan():
    fwd = STEP * np.arange(20)
    pings = _pings(fwd[:10], n_bins=50) + _pings(fwd[10:], n_bins=60)
    scans = pings_to_scans(pings)
    assert [s.image.shape for s in scans] == [(10, 50), (10, 60)]


def test_repeated_bearing_stays_in_the_scan():
    seq = np.concatenate([STEP * np.arange(10), [9 * STEP], STEP * np.arange(10, 15)])
    assert split_sweeps(seq) == [(0, 16)]


def test_batch_native_flips_port_sweeps_and_marks_invalid_rows():
    fwd = -0.2 + STEP * np.arange(30)
    seq = np.concatenate([fwd, fwd[::-1][1:]])
    scans = pings_to_scans(_pings(seq, fill=lambda k, b: np.full(50, k, np.uint8)))
    batch = scans_to_batch(scans, 40, 64)
    assert batch.polar.shape == (2, 40, 64)
    np.testing.assert_allclose(batch.bearing0_rad, [-0.2, -0.2])
    # Row r of the port-running sweep is its ping at bearing -0.2 + r·step: ping index 58 - r.
    np.testing.assert_allclose(batch.polar[1, :29, 0] * 255, 58 - np.arange(29), atol=1e-4)
    assert batch.valid[0, :30, :50].all() and not batch.valid[0, 30:].any()
    assert batch.valid[1, :29, :50].all() and not batch.valid[1, 29:].any()
    assert not batch.valid[:, :, 50:].any()
    np.testing.assert_allclose(batch.row_times_s[1, :29], 0.04 * (58 - np.arange(29)))


def test_batch_resampled_interpolates_bins_and_bearings():
    fwd = STEP * np.arange(11)
    # Bin value grows linearly in range and in bearing: bilinear resampling is exact.
    fill = lambda k, b: np.clip(np.arange(40) * 3 + k * 5, 0, 255).astype(np.uint8)  # noqa: E731
    scans = pings_to_scans(_pings(fwd, n_bins=40, spacing=0.025, fill=fill))
    batch = scans_to_batch(scans, 40, 90, bearing_step_rad=STEP / 3, bin_spacing_m=0.01)
    rows = np.arange(31)
    cols = range_to_bin((np.arange(90) + 0.5) * 0.01, 0.025)
    ok = (cols >= 0) & (cols <= 39)
    expect = (cols[None, :] * 3 + (rows[:, None] / 3) * 5) / 255
    np.testing.assert_allclose(batch.polar[0, :31][:, ok], expect[:, ok], atol=1e-5)
    assert batch.valid[0, :31].all() and not batch.valid[0, 31:].any()
    np.testing.assert_allclose(batch.row_times_s[0, :31], 0.04 * rows / 3)


def test_bin_range_convention_and_cartesian():
    assert bin_range_m(0, 0.02) == pytest.approx(0.01)
    assert range_to_bin(bin_range_m(17.3, 0.025), 0.025) == pytest.approx(17.3)
    # Eq. 5.7 with φ_s = φ + 180°: X = ρ sin(270° − φ_s), Y = ρ cos(270° − φ_s).
    rho, phi = 1.7, math.radians(23.0)
    phis = phi + math.pi
    x, y = polar_to_cartesian(rho, phi)
    assert x == pytest.approx(rho * math.sin(1.5 * math.pi - phis))
    assert y == pytest.approx(rho * math.cos(1.5 * math.pi - phis))


@pytest.mark.parametrize("rng_m,brg_deg", [(1.0, 0.0), (1.6, 30.0), (0.7, -40.0), (1.9, 44.0)])
def test_fan_places_a_point_at_its_range_and_bearing(rng_m, brg_deg):
    bearings = np.radians(np.linspace(-45, 45, 101))
    spacing = 0.02
    img = np.zeros((101, 100), np.float32)
    k = int(np.argmin(np.abs(bearings - math.radians(brg_deg))))
    j = int(round(range_to_bin(rng_m, spacing)))
    img[k, j] = 1.0
    fan, geom = polar_to_fan(img, bearings, spacing, width=500, interpolation=0)
    x, y = fan_pixel(bin_range_m(j, spacing), bearings[k], geom)
    yy, xx = np.nonzero(fan > 0.5)
    assert yy.size > 0
    # The lit cell's centroid lies within a pixel of where the geometry says it is.
    assert abs(xx.mean() - x) < 1.5 and abs(yy.mean() - y) < 1.5


def test_fan_apex_and_forward_direction():
    bearings = np.radians(np.linspace(-45, 45, 91))
    img = np.ones((91, 50), np.float32)
    fan, geom = polar_to_fan(img, bearings, 0.04, width=301)
    # Straight ahead runs up the image from the apex; outside the sector is 0.
    ax, ay = int(round(geom.apex_x)), int(round(geom.apex_y))
    assert fan[ay - 10, ax] > 0.9 and fan[5, ax] > 0.9
    assert fan[ay - 5, 0] == 0.0  # far to the side near the apex: beyond ±45°
    assert ax == 150


def test_waterfall_rows_are_pings():
    pings = _pings(STEP * np.arange(5), n_bins=10)
    img, t, b = waterfall(pings)
    assert img.shape == (5, 10)
    np.testing.assert_allclose(img[:, 0] * 255, np.arange(5), atol=1e-4)
    np.testing.assert_allclose(t, 0.04 * np.arange(5))
