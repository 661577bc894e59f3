"""The summary plots of a long recording draw a reduced series that keeps every run's extremes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from fishtrack.core.config.batch import PlotConfig
from fishtrack.figures import envelope_indices


def _brute_force_extremes(y: np.ndarray, n_runs: int) -> list[tuple[float, float] | None]:
    """float64 min and max of each of n_runs equal runs (ceil-sized), None for a NaN-only run
    (one entry per run, so that the list's index is the run's)."""
    k = -(-len(y) // n_runs)
    out = []
    for r in range(n_runs):
        part = y[r * k:(r + 1) * k]
        part = part[~np.isnan(part)]
        out.append((float(part.min()), float(part.max())) if len(part) else None)
    return out


@settings(max_examples=40, deadline=None)
# a case with NaN-only runs before the last (a skipped run once shifted the brute force's index)
@example(n=491, max_points=328, seed=1, nan_fraction=0.3)
@given(n=st.integers(1, 5000), max_points=st.integers(16, 600), seed=st.integers(0, 2**31 - 1),
       nan_fraction=st.sampled_from([0.0, 0.3, 1.0]))
def test_every_runs_min_and_max_are_kept_within_the_budget(n, max_points, seed, nan_fraction):
    rng = np.random.default_rng(seed)
    y = rng.standard_normal(n)
    y[rng.random(n) < nan_fraction] = np.nan
    z = np.cumsum(rng.standard_normal(n))
    idx = envelope_indices(n, y, z, max_points=max_points)
    assert np.all(np.diff(idx) > 0) and idx.min() >= 0 and idx.max() < n
    if n <= max_points:
        assert np.array_equal(idx, np.arange(n))
        return
    n_runs = max(1, max_points // 4)
    assert len(idx) <= 4 * n_runs <= max_points  # one min and one max per run and series
    k = -(-n // n_runs)
    for series in (y, z):
        kept = series[idx]
        for r, extremes in enumerate(_brute_force_extremes(series, n_runs)):
            if extremes is None:  # a NaN-only run: the test below
                continue
            in_run = (idx >= r * k) & (idx < (r + 1) * k)
            assert extremes[0] in kept[in_run] and extremes[1] in kept[in_run]


def test_a_nan_only_run_keeps_its_first_row_so_the_gap_is_drawn():
    y = np.arange(100.0)
    y[40:60] = np.nan
    idx = envelope_indices(100, y, max_points=20)  # 10 runs of 10 rows
    assert 40 in idx and 50 in idx and np.isnan(y[[40, 50]]).all()


def test_plot_config_rejects_values_out_of_range():
    with pytest.raises(ValueError, match="max_points must be >= 16"):
        PlotConfig(max_points=4)
    with pytest.raises(ValueError, match="png_compress_level must be in 0..9"):
        PlotConfig(png_compress_level=11)
