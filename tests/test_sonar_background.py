"""The background model over sweeps is causal (issue 13): a sweep's background, foreground and
contact come from past sweeps only, so they never change when later sweeps arrive (live on a
serial port, ``fishtrack sonar track`` on a growing capture)."""

import numpy as np
import pytest

from fishtrack.core.config import SonarProcessingConfig
from fishtrack.sonar import foreground as fg
from fishtrack.sonar import open_pings
from fishtrack.sonar.contacts import prepare_batches, processing_grid, track_scans
from fishtrack.sonar.scans import pings_to_scans
from fishtrack.sonar.synth import TurningFish, sea_scene, write_dive_sonar


@pytest.fixture(scope="module")
def sea_scans(tmp_path_factory):
    """About 10 sweeps of the sea preset with a fish at 1 m/s (clutter, piles, ringing)."""
    d = tmp_path_factory.mktemp("sea_bg")
    traj = TurningFish(phase=0.5)
    info = write_dive_sonar(d, traj, None, 40.0, 7, scene=sea_scene(traj, seed=7))
    return pings_to_scans(open_pings(d / info["capture"]))


def _foregrounds(scans, cfg):
    grid = processing_grid(scans, cfg)
    return grid, np.concatenate([b.polar[:n] for _, n, b in prepare_batches(scans, cfg, grid, pad=True)])


def test_appending_later_sweeps_changes_nothing_before_them(sea_scans):
    cfg = SonarProcessingConfig()
    n = 6
    assert len(sea_scans) >= n + 3
    g_short, f_short = _foregrounds(sea_scans[:n], cfg)
    g_long, f_long = _foregrounds(sea_scans, cfg)
    assert g_short == g_long
    # The background model is on and does something here (the foregrounds are not the bare contrast).
    bare = _foregrounds(sea_scans, SonarProcessingConfig(background_sweeps=0))[1]
    assert np.any(f_long[1:n] != bare[1:n])
    np.testing.assert_array_equal(f_short, f_long[:n])
    a = track_scans(sea_scans[:n], SonarProcessingConfig(background_warmup_sweeps=0))
    b = track_scans(sea_scans, SonarProcessingConfig(background_warmup_sweeps=0))[:n]
    assert a == b


def _reference_background(cells, k, min_sweeps):
    """Float64 brute force: per sweep, the min_sweeps-th largest over the k previous sweeps of
    each cell's 3 × 3 maximum (edge cells: the neighbourhood clipped to the grid), 0 where
    unknown."""
    n, h, w = cells.shape
    c = np.where(np.isnan(cells), -np.inf, cells.astype(np.float64))
    grown = np.full_like(c, -np.inf)
    for i in range(h):
        for j in range(w):
            grown[:, i, j] = c[:, max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].max(axis=(1, 2))
    out = np.zeros((n, h, w))
    for s in range(n):
        past = grown[max(0, s - k):s]
        if len(past) == 0:
            continue
        m = min(min_sweeps, len(past))
        v = -np.sort(-past, axis=0)[m - 1]
        out[s] = np.where(np.isfinite(v), v, 0.0)
    return out


@pytest.mark.parametrize("k,min_sweeps", [(8, 2), (3, 3), (4, 1)])
def test_running_background_fed_in_any_chunks_matches_brute_force(k, min_sweeps):
    rng = np.random.default_rng(k * 10 + min_sweeps)
    cells = rng.normal(2.0, 3.0, (12, 5, 7)).astype(np.float32)
    cells[rng.random(cells.shape) < 0.15] = np.nan
    cells[3, :, :2] = np.nan
    ref = _reference_background(cells, k, min_sweeps)
    for chunks in ([12], [1] * 12, [1, 4, 7], [5, 2, 5]):
        model = fg.RunningBackground(k, min_sweeps)
        edges = np.cumsum([0] + chunks)
        got = np.concatenate([model.step(cells[a:b]) for a, b in zip(edges[:-1], edges[1:])])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6, err_msg=str(chunks))
        assert model.n_past == min(k, 12)


def test_warm_up_sweeps_report_no_target(sea_scans):
    cfg = SonarProcessingConfig()
    res = track_scans(sea_scans, cfg)
    w = cfg.background_warmup_sweeps
    assert [r.warming_up for r in res] == [True] * w + [False] * (len(res) - w)
    assert all(r.contact is None and r.status == "no target" for r in res[:w])
    off = track_scans(sea_scans, SonarProcessingConfig(background_sweeps=0))
    assert not any(r.warming_up for r in off)
    # Contacts that feed the video tracker (cut at 2 m, gated by the fusion filter): no warm-up.
    assert not any(r.warming_up for r in track_scans(sea_scans, cfg, feeds_video=True))
    with pytest.raises(ValueError, match="background_warmup_sweeps must be >= 0"):
        SonarProcessingConfig(background_warmup_sweeps=-1)


def test_excluded_target_cells_stay_out_of_the_model():
    """A contact's cells of the last sweep are forgotten (NaN): the reference with those cells
    missing gives the same backgrounds for the later sweeps."""
    rng = np.random.default_rng(3)
    cells = rng.normal(2.0, 3.0, (6, 5, 7)).astype(np.float32)
    model = fg.RunningBackground(4, 1)
    out = []
    for i in range(6):
        out.append(model.step(cells[i:i + 1]))
        if i == 2:
            model.exclude_last(slice(1, 3), slice(2, 5))
    masked = cells.copy()
    masked[2, 1:3, 2:5] = np.nan
    np.testing.assert_allclose(np.concatenate(out), _reference_background(masked, 4, 1), atol=1e-6)
    assert not np.allclose(_reference_background(masked, 4, 1), _reference_background(cells, 4, 1))
