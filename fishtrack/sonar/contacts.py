"""Target contacts from a sonar capture: the sonar path of thesis ch. 4 end to end.

``find_contacts(source)`` reads pings (a capture path or a sequence of SonarPing), groups them
into scans, runs stage 1 (the image chain up to the regions, batched over scans on the
accelerator, through ``fishtrack.backends.get(name)``) and then stage 2, the
sequential and cheap part: target identification per scan with a gate from the previous
contact (and the video estimate, when given), in time order. Each contact's time is when the
beam crossed the target (the ping times interpolated at the target's bearing row), and its
range the target's echo at that row (``contact_range_window_pings``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import numpy as np

from fishtrack.core.config.sonar import SonarProcessingConfig

from .ping import SonarPing
from .scans import Scan, ScanBatch, pings_to_scans, polar_to_cartesian, scans_to_batch

__all__ = ["SonarContact", "ScanResult", "SweepView", "find_contacts", "contacts_from_scans", "track_scans",
           "iter_sweeps", "contact_xy",
           "batch_for_processing", "processing_grid", "ProcessingGrid", "backend_config", "prepare_batches"]

#: Scans per batch of stage 1; the last batch is padded with empty scans so that every batch
#: has the same shape (one compilation).
_BATCH = 16


class SonarContact(NamedTuple):
    """One target contact, in the sonar's frame.

    Attributes:
        time_s: when the beam crossed the target (capture clock).
        range_m: range of the target (eq. 5.6, bin centres, ADInterval spacing): its echo at
            the contact's bearing row (``contact_range_window_pings``), or the region's
            weighted centroid.
        bearing_rad: bearing (0 ahead, + starboard).
        range_sd_m, bearing_sd_rad: standard deviations (region extent + quantisation; the
            bearing's also the fish's motion during its echo, ``bearing_motion_sd_factor``).
        strength: peak intensity of the target's region in [0, 1].
        scan_index: index of the scan (sweep) in the source.
    """

    time_s: float
    range_m: float
    bearing_rad: float
    range_sd_m: float
    bearing_sd_rad: float
    strength: float
    scan_index: int


def contact_xy(contact: SonarContact) -> tuple[float, float]:
    """Sonar-frame Cartesian position (X fwd, Y stbd) of a contact (eq. 5.7's form)."""
    x, y = polar_to_cartesian(contact.range_m, contact.bearing_rad)
    return float(x), float(y)


def _backend(name: str):
    """The backend object at the numpy seam (fishtrack.backends): this module never imports
    torch or a backend package itself."""
    if name not in ("jax", "torch"):
        raise ValueError(f"find_contacts: backend must be 'jax' or 'torch', got {name!r}")
    from fishtrack import backends

    return backends.get(name)


class ProcessingGrid(NamedTuple):
    """The polar grid a capture's scans are processed on (one for the whole capture).

    Attributes:
        n_rows, n_cols: image shape (multiples of 64 beyond the config's capacity).
        bearing_step_rad, bin_m: pixel size.
        bearing_origin_rad: bearing of row 0 in every scan, or None (each scan's own start).
        far_cut_m: T1 in force (inf: the whole range).
        native_step_rad, native_bin_m: the head's own (coarsest) step and bin spacing.
    """

    n_rows: int
    n_cols: int
    bearing_step_rad: float | None
    bin_m: float | None
    bearing_origin_rad: float | None
    far_cut_m: float
    native_step_rad: float | None = None
    native_bin_m: float | None = None


def _round64(n: int) -> int:
    return 64 * int(math.ceil(n / 64))


def processing_grid(scans: Sequence[Scan], config: SonarProcessingConfig, *,
                    feeds_video: bool = False) -> ProcessingGrid:
    """The grid for ``scans``: rows cover the widest sector, columns the range kept (T1 or the
    whole range); a common bearing origin when the background model compares sweeps."""
    far = config.effective_far_cut_m(feeds_video)
    step = config.polar_bearing_step_rad
    bin_m = config.polar_bin_m
    if not scans:
        return ProcessingGrid(config.n_bearings, config.n_bins, step, bin_m, None, far)
    native = max(s.bin_spacing_m for s in scans)
    if bin_m is not None and config.polar_bin_per_native is not None:
        bin_m = max(bin_m, config.polar_bin_per_native * native)
    row_step = step or min(s.step_rad for s in scans if s.step_rad > 0)
    common = (step is not None and config.threshold == "relative" and config.background_sweeps > 0)
    if common:
        lo = min(float(s.bearings_rad.min()) for s in scans)
        hi = max(float(s.bearings_rad.max()) for s in scans)
        span = hi - lo
    else:
        lo = None
        span = max(float(s.bearings_rad.max() - s.bearings_rad.min()) for s in scans)
    need_rows = int(math.ceil(span / row_step - 1e-6)) + 1
    n_rows = config.n_bearings if need_rows <= config.n_bearings else _round64(need_rows)
    reach = min(far, max(s.image.shape[1] * s.bin_spacing_m for s in scans))
    need_cols = int(math.ceil(reach / (bin_m or native) - 1e-6))
    n_cols = config.n_bins if need_cols <= config.n_bins else _round64(need_cols)
    native_step = max(float(s.step_rad) for s in scans)
    return ProcessingGrid(n_rows, n_cols, step, bin_m, lo, far, native_step if native_step > 0 else None, native)


def batch_for_processing(scans: Sequence[Scan], config: SonarProcessingConfig, *, pad: bool = True,
                         grid: ProcessingGrid | None = None, batch_size: int = _BATCH) -> ScanBatch:
    """``scans_to_batch`` on the processing grid (default: :func:`processing_grid` of these
    scans); with ``pad``, padded with empty scans to a multiple of the fixed batch size (so
    that jit compiles once)."""
    g = grid or processing_grid(scans, config)
    if g.bin_m is None:
        batch = scans_to_batch(scans, g.n_rows, g.n_cols)
    else:
        batch = scans_to_batch(scans, g.n_rows, g.n_cols, bearing_step_rad=g.bearing_step_rad,
                               bin_spacing_m=g.bin_m, bearing_origin_rad=g.bearing_origin_rad)
    n = len(scans)
    if pad and n % batch_size:
        extra = batch_size - n % batch_size
        batch = ScanBatch(*[np.concatenate([a, np.zeros((extra,) + a.shape[1:], a.dtype)]) for a in batch])
        batch = batch._replace(bin_spacing_m=np.where(batch.bin_spacing_m > 0, batch.bin_spacing_m, 1.0),
                               bearing_step_rad=np.where(batch.bearing_step_rad > 0, batch.bearing_step_rad, 1.0))
    return batch


def backend_config(config: SonarProcessingConfig, grid: ProcessingGrid) -> SonarProcessingConfig:
    """The config the backend chain runs with: T1 in force; in relative mode the image is the
    foreground contrast (already thresholded), so T3 only drops exact zeros."""
    cfg = dataclasses.replace(config, far_cut_m=grid.far_cut_m)
    if config.threshold == "relative":
        cfg = dataclasses.replace(cfg, intensity_floor=1e-6)
    return cfg


def prepare_batches(scans: Sequence[Scan], config: SonarProcessingConfig, grid: ProcessingGrid, *,
                    pad: bool, batch_size: int = _BATCH, model=None) -> Iterator[tuple[int, int, ScanBatch]]:
    """Yield ``(start, n_real, batch)`` per chunk of ``_BATCH`` scans, the batch holding what the
    backend chain runs on: the raw intensities (absolute mode) or the foreground contrast with
    the background learned from the sweeps before each one taken off (relative mode; causal:
    a sweep's batch never depends on later sweeps). ``model``: the
    :class:`~fishtrack.sonar.foreground.RunningBackground` to use (the caller may then keep
    targets out of it between batches: the next batch is prepared only when asked for)."""
    from . import foreground as fg

    relative = config.threshold == "relative"
    use_bg = relative and config.background_sweeps > 0 and grid.bearing_origin_rad is not None
    cells = fg.cell_shape(grid.bearing_step_rad or 1.0, grid.bin_m or 1.0, config,
                          native_step_rad=grid.native_step_rad, native_bin_m=grid.native_bin_m)
    # Causal: each batch's background comes from the sweeps before it only (the running state).
    if model is None and use_bg:
        model = fg.RunningBackground(config.background_sweeps, config.background_min_sweeps)
    if not use_bg:
        model = None
    for start in range(0, len(scans), batch_size):
        chunk = list(scans[start:start + batch_size])
        batch = batch_for_processing(chunk, config, pad=pad, grid=grid, batch_size=batch_size)
        if relative:
            n = len(chunk)
            z = fg.contrast(batch, config)
            bg = None
            if model is not None:
                c = fg.background_cells(z[:n], batch.valid[:n], cells)
                bg = np.zeros((batch.polar.shape[0],) + c.shape[1:], np.float32)
                bg[:n] = model.step(c)
            batch = batch._replace(polar=fg.foreground(z, batch.valid, bg, cells, config))
        yield start, len(chunk), batch


def _stage1(batch: ScanBatch, config: SonarProcessingConfig, backend: str):
    """Stage 1 for a batch of scans (numpy arrays out), through the backend seam: the
    :class:`~fishtrack.core.types.ProcessedScans` (regions, filtered and opened images)."""
    return _backend(backend).process_scans(batch.polar, batch.valid, batch.bin_spacing_m, batch.bearing0_rad,
                                           batch.bearing_step_rad, config)


def _stage2_one(regions, k: int, grid: tuple, gate: tuple, radius, config: SonarProcessingConfig, backend: str):
    """identify_target for scan k of a stage-1 batch, with its gates (G,) arrays and radii."""
    regs = type(regions)(*[np.asarray(a)[k:k + 1] for a in regions])
    dr, b0, st = (np.asarray([v], np.float32) for v in grid)
    gr, gb, gv = (np.asarray(a)[None, :] for a in gate)
    t = _backend(backend).identify_target(regs, dr, b0, st, gr.astype(np.float32), gb.astype(np.float32),
                                          gv.astype(bool), config,
                                          gate_radius_m=np.asarray(radius, np.float32)[None, :])
    return type(t)(*[np.asarray(a)[0] for a in t])


def _echo_support(labels: np.ndarray, label: int, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the target's echo: the connected pixels of ``weights`` (> 0) that
    contain the region ``labels == label`` (8-connected)."""
    from scipy import ndimage

    region = labels == label
    support, _ = ndimage.label((weights > 0) | region, structure=np.ones((3, 3), bool))
    comp = np.unique(support[region])
    return np.nonzero(np.isin(support, comp[comp > 0]))


def _ping_gains(scan: Scan, window: int, exclude_m: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Each ping's gain relative to its neighbours (``ping_gain_window_pings``): its mean level
    over the median of the mean levels of the ``window`` pings around it, the bins whose range
    lies in ``exclude_m`` (the target's echo) left out of every mean. Returns the bearings in
    ascending order and the gains there (1 where a level is not positive)."""
    from scipy.ndimage import median_filter

    order = np.argsort(scan.bearings_rad, kind="stable")
    img = np.asarray(scan.image, np.float64)[order]
    ranges = (np.arange(img.shape[1]) + 0.5) * scan.bin_spacing_m
    keep = (ranges < exclude_m[0]) | (ranges > exclude_m[1])
    level = img[:, keep].mean(axis=1) if keep.any() else img.mean(axis=1)
    local = median_filter(level, size=min(window, level.size), mode="nearest")
    ok = (local > 0) & (level > 0)
    gain = np.where(ok, level / np.where(ok, local, 1.0), 1.0)
    return np.asarray(scan.bearings_rad, np.float64)[order], gain


def _echo_row(echo_rows: np.ndarray, echo_weights: np.ndarray, row_gain: np.ndarray) -> float:
    """The echo's intensity-weighted bearing row with each row's weight divided by its ping's
    gain (``row_gain``, (H,) per row of the grid)."""
    w = np.maximum(echo_weights.astype(np.float64), 0.0) / row_gain[echo_rows]
    if not np.sum(w) > 0:
        w = np.ones(echo_rows.size)
    return float(np.sum(w * echo_rows) / np.sum(w))


def _motion_bearing_sd(echo_rows: np.ndarray, range_m: float, step_rad: float, native_step_rad: float,
                       config: SonarProcessingConfig) -> float:
    """The bearing sd term for the fish's motion during its echo (``bearing_motion_sd_factor``):
    factor × (beam width + target length / range) / pings lit, the pings lit being the echo's
    extent in bearing rows (of ``step_rad``) in the head's own steps (at least one)."""
    if config.bearing_motion_sd_factor <= 0 or echo_rows.size == 0:
        return 0.0
    lit = max(1.0, (float(np.ptp(echo_rows)) + 1.0) * step_rad / native_step_rad)
    footprint = config.beam_width_rad + config.target_length_m / max(range_m, config.target_length_m)
    return float(config.bearing_motion_sd_factor * footprint / lit)


def _echo_range_at_row(labels: np.ndarray, label: int, weights: np.ndarray, row: float, half_rows: float,
                       bin_m: float) -> float:
    """Range of the target's echo at its bearing row (``contact_range_window_pings``).

    The echo is the target region's support: the connected pixels of ``weights`` (> 0, the
    filtered image its weighted centroid is taken over) that contain the region
    (``labels == label``). Its intensity-weighted column over the rows within ``half_rows`` of
    ``row`` (at least the nearest row holding a pixel) gives the range (bin centres).

    Args:
        labels: (H, W) int region labels of one sweep; label: the target region's number.
        weights: (H, W) float weights (the filtered image).
        row: fractional bearing row of the contact; half_rows: rows either side.
        bin_m: metres per column.
    """
    rr, cc = _echo_support(labels, label, weights)
    w = np.maximum(weights[rr, cc].astype(np.float64), 0.0)
    d = np.abs(rr - row)
    near = d <= max(half_rows, float(d.min()))
    if not np.any(w[near] > 0):
        w = np.ones_like(w)
    col = float(np.sum(w[near] * cc[near]) / np.sum(w[near]))
    return float((col + 0.5) * bin_m)


def _row_time(row_times: np.ndarray, row: float) -> float:
    ok = np.isfinite(row_times)
    if not ok.any():
        return float("nan")
    rows = np.nonzero(ok)[0].astype(float)
    return float(np.interp(row, rows, row_times[ok]))


class ScanResult(NamedTuple):
    """What one sweep gave: its contact, or explicitly none ("no target").

    Attributes:
        scan_index: index of the scan in the source.
        time_s: mean time of the scan's rows.
        contact: the target contact, or None when nothing stood out (or nothing in the gate).
        n_regions: regions that passed the size and extent checks (before gating).
        gated: whether a gate (previous contact or video estimate) was in force.
        warming_up: the background model had not yet seen ``background_warmup_sweeps``
            sweeps: no target is reported (relative mode with the model on).
    """

    scan_index: int
    time_s: float
    contact: SonarContact | None
    n_regions: int
    gated: bool
    warming_up: bool = False

    @property
    def status(self) -> str:
        return "target" if self.contact is not None else "no target"


def _drop_non_targets(regions, batch: ScanBatch, config: SonarProcessingConfig):
    """Regions that cannot be the target become invalid: longer along range than
    ``max_target_extent_m`` (not a fish), or (relative mode) not standing out (peak contrast
    below ``detect_sigma``)."""
    valid = np.asarray(regions.valid)
    if config.max_target_extent_m is not None:
        bbox = np.asarray(regions.bbox)
        ext = (bbox[..., 3] - bbox[..., 1] + 1) * np.asarray(batch.bin_spacing_m)[:, None]
        valid = valid & (ext <= config.max_target_extent_m)
    if config.threshold == "relative":
        from .foreground import region_stands_out

        valid = valid & region_stands_out(regions.peak, config)
    return regions._replace(valid=valid)


def _exclude_contact(model, c: SonarContact, bearing0: float, step: float, bin_m: float,
                     cells: tuple[int, int], cfg: SonarProcessingConfig) -> None:
    """Keep the contact's neighbourhood (``background_exclude_m`` of range and
    ``background_exclude_deg`` of bearing either side) out of the background model."""
    row = (c.bearing_rad - float(bearing0)) / float(step) / cells[0]
    col = c.range_m / float(bin_m) / cells[1]
    dr = math.radians(cfg.background_exclude_deg) / float(step) / cells[0]
    dc = cfg.background_exclude_m / float(bin_m) / cells[1]
    model.exclude_last(slice(max(0, int(math.floor(row - dr))), int(math.ceil(row + dr)) + 1),
                       slice(max(0, int(math.floor(col - dc))), int(math.ceil(col + dc)) + 1))


class SweepView(NamedTuple):
    """What the chain saw in one sweep (for ``fishtrack sonar show``): the image it ran on
    (relative mode: the foreground contrast, the background and the excluded contacts taken
    into account exactly as for tracking), the filtered and opened images and the labels, on
    the polar grid of ``batch`` (one scan)."""

    batch: ScanBatch
    filtered: np.ndarray
    opened: np.ndarray
    labels: np.ndarray


def _gated_config(cfg: SonarProcessingConfig) -> SonarProcessingConfig | None:
    """The chain run inside the gate of a recent contact when the sweep's own regions hold no
    target there: the opening element ``gate_opening_radius_px`` (relative mode only)."""
    if cfg.gate_opening_radius_px is None or cfg.threshold != "relative":
        return None
    return dataclasses.replace(cfg, opening_radius_px=cfg.gate_opening_radius_px)


def iter_sweeps(scans: Sequence[Scan], config: SonarProcessingConfig | None = None,
                backend: str = "jax", *,
                video_estimates: Callable[[float], tuple[float, float] | None] | None = None,
                feeds_video: bool = False, scan_offset: int = 0,
                progress: Callable[[int, int], None] | None = None,
                views: bool = False) -> Iterator[tuple["ScanResult", SweepView | None]]:
    """The sonar tracker, sweep by sweep: yields ``(ScanResult, view)`` in time order, ``view``
    a :class:`SweepView` when ``views`` (else None). The one implementation behind
    :func:`track_scans`, :func:`find_contacts` and ``fishtrack sonar show``: the background
    model, the contacts kept out of it, the gate and the gated second look are the same
    wherever the result is used.

    Stage 1 runs batched (``_BATCH`` sweeps) unless a contact must be kept out of the
    background model before the next sweep is prepared (relative mode with the model on and
    ``background_exclude_m`` > 0): then one sweep at a time (stage 1 compiles once for that
    shape)."""
    cfg = config or SonarProcessingConfig()
    to_video = feeds_video or video_estimates is not None
    grid = processing_grid(scans, cfg, feeds_video=to_video)
    bcfg = backend_config(cfg, grid)
    gcfg = _gated_config(cfg)
    gbcfg = None if gcfg is None else backend_config(gcfg, grid)
    last: SonarContact | None = None
    # The background model learns from past sweeps only: its first sweeps report no target.
    use_bg = cfg.threshold == "relative" and cfg.background_sweeps > 0 and grid.bearing_origin_rad is not None
    # Not when the contacts feed the video tracker: they are cut at the camera's reach and the
    # fusion filter gates them, and a short dive would otherwise have no sonar at all.
    warmup = cfg.background_warmup_sweeps if use_bg and not to_video else 0
    model, size = None, _BATCH
    if use_bg and cfg.background_exclude_m > 0:
        from .foreground import RunningBackground, cell_shape

        model, size = RunningBackground(cfg.background_sweeps, cfg.background_min_sweeps), 1
        cells = cell_shape(grid.bearing_step_rad or 1.0, grid.bin_m or 1.0, cfg,
                           native_step_rad=grid.native_step_rad, native_bin_m=grid.native_bin_m)
    for start, n_real, batch in prepare_batches(scans, cfg, grid, pad=backend == "jax", batch_size=size, model=model):
        out = _stage1(batch, bcfg, backend)
        regions = _drop_non_targets(out.regions, batch, cfg)
        for k in range(n_real):
            scan_t = float(np.nanmean(batch.row_times_s[k]))
            gr, gb, gv = [0.0, 0.0], [0.0, 0.0], [False, False]
            radius = [cfg.gate_radius_m, cfg.gate_radius_m]
            if last is not None and abs(scan_t - last.time_s) <= cfg.gate_max_age_s:
                gr[0], gb[0], gv[0] = last.range_m, last.bearing_rad, True
                radius[0] = cfg.gate_radius_m + cfg.gate_speed_m_s * abs(scan_t - last.time_s)
            if video_estimates is not None:
                est = video_estimates(scan_t)
                if est is not None and all(np.isfinite(est)):
                    gr[1], gb[1], gv[1] = float(est[0]), float(est[1]), True
            g = (batch.bin_spacing_m[k], batch.bearing0_rad[k], batch.bearing_step_rad[k])
            gates = (np.array(gr), np.array(gb), np.array(gv))
            t = _stage2_one(regions, k, g, gates, radius, cfg, backend)
            n_reg = int(np.sum(np.asarray(regions.valid[k]) & (np.asarray(regions.area[k]) >= cfg.min_region_px)))
            one = ScanBatch(*[np.asarray(a)[k:k + 1] for a in batch])
            seen = out if views else None
            t_from_first = True
            if not bool(t.valid) and any(gv) and gbcfg is not None:
                # A second look inside the gate only, with a smaller opening: a fish crossing
                # the beam against the scan is lit by one ping, an echo thinner than the
                # acquisition element (thin arcs); clutter elsewhere cannot be taken since
                # the gate filters, and without a recent contact this never runs.
                second = _stage1(one, gbcfg, backend)
                t = _stage2_one(_drop_non_targets(second.regions, one, cfg), 0, g, gates, radius, cfg, backend)
                t_from_first = False
                if views and bool(t.valid):
                    seen = second
            c = None
            warming = start + k < warmup
            if bool(t.valid) and not warming:
                range_m = float(t.range_m)
                bearing_sd = math.sqrt(max(float(t.bearing_var_rad2), 0.0))
                row, bearing = float(t.row), float(t.bearing_rad)
                if (cfg.contact_range_window_pings is not None or cfg.bearing_motion_sd_factor > 0
                        or cfg.ping_gain_window_pings is not None):
                    src, kk = (out, k) if t_from_first else (second, 0)
                    step = float(batch.bearing_step_rad[k])
                    native = grid.native_step_rad or step
                    labels_k = np.asarray(src.regions.labels)[kk]
                    label_k = int(np.asarray(src.regions.label)[kk][int(t.region)])
                    filtered_k = np.asarray(src.filtered)[kk]
                    echo_rows, echo_cols = _echo_support(labels_k, label_k, filtered_k)
                    if cfg.ping_gain_window_pings is not None:
                        bin_k = float(batch.bin_spacing_m[k])
                        echo_m = ((float(echo_cols.min()) + 0.5) * bin_k, (float(echo_cols.max()) + 0.5) * bin_k)
                        ping_b, ping_g = _ping_gains(scans[start + k], cfg.ping_gain_window_pings, echo_m)
                        row_b = float(batch.bearing0_rad[k]) + step * np.arange(labels_k.shape[0])
                        row = _echo_row(echo_rows, filtered_k[echo_rows, echo_cols], np.interp(row_b, ping_b, ping_g))
                        bearing = float(batch.bearing0_rad[k]) + row * step
                    if cfg.contact_range_window_pings is not None:
                        range_m = _echo_range_at_row(labels_k, label_k, filtered_k, row,
                                                     cfg.contact_range_window_pings * native / step,
                                                     float(batch.bin_spacing_m[k]))
                    bearing_sd = math.hypot(bearing_sd, _motion_bearing_sd(echo_rows, range_m, step, native, cfg))
                c = SonarContact(
                    time_s=_row_time(batch.row_times_s[k], row),
                    range_m=range_m, bearing_rad=bearing,
                    range_sd_m=float(math.sqrt(max(float(t.range_var_m2), 0.0))),
                    bearing_sd_rad=float(bearing_sd),
                    strength=float(t.strength), scan_index=scan_offset + start + k)
                if model is not None and (last is None or math.dist(contact_xy(c), contact_xy(last))
                                          >= cfg.background_exclude_min_move_m):
                    _exclude_contact(model, c, batch.bearing0_rad[k], batch.bearing_step_rad[k],
                                     batch.bin_spacing_m[k], cells, cfg)
                last = c
            view = None
            if views:
                kk = k if seen is out else 0
                view = SweepView(one, np.asarray(seen.filtered)[kk], np.asarray(seen.opened)[kk],
                                 np.asarray(seen.regions.labels)[kk])
            yield ScanResult(scan_offset + start + k, scan_t, c, n_reg, any(gv), warming), view
        if progress is not None:
            progress(start + n_real, len(scans))


def track_scans(scans: Sequence[Scan], config: SonarProcessingConfig | None = None,
                backend: str = "jax", *,
                video_estimates: Callable[[float], tuple[float, float] | None] | None = None,
                feeds_video: bool = False, scan_offset: int = 0,
                progress: Callable[[int, int], None] | None = None) -> list[ScanResult]:
    """One :class:`ScanResult` per scan (see :func:`find_contacts` and :func:`iter_sweeps`);
    ``progress(done, total)`` is called after each batch."""
    return [r for r, _ in iter_sweeps(scans, config, backend, video_estimates=video_estimates,
                                      feeds_video=feeds_video, scan_offset=scan_offset, progress=progress)]


def contacts_from_scans(scans: Sequence[Scan], config: SonarProcessingConfig | None = None,
                        backend: str = "jax", *,
                        video_estimates: Callable[[float], tuple[float, float] | None] | None = None,
                        feeds_video: bool = False, scan_offset: int = 0) -> list[SonarContact]:
    """Contacts for scans already grouped (see :func:`find_contacts`)."""
    res = track_scans(scans, config, backend, video_estimates=video_estimates, feeds_video=feeds_video,
                      scan_offset=scan_offset)
    contacts = [r.contact for r in res if r.contact is not None]
    contacts.sort(key=lambda c: c.time_s)
    return contacts


def find_contacts(source: str | os.PathLike | Sequence[SonarPing], config: SonarProcessingConfig | None = None,
                  backend: str = "jax", *,
                  video_estimates: Callable[[float], tuple[float, float] | None] | None = None,
                  feeds_video: bool = False) -> list[SonarContact]:
    """Find the target fish in every scan of a sonar recording (thesis §4.3.2, eq. 5.6–5.7).

    Args:
        source: a capture path (anything ``fishtrack.sonar.open_pings`` reads: ``.ftsonar``,
            SeaNet ``.V4LOG``, the UDP-hub CSV) or a sequence of :class:`SonarPing`.
        config: :class:`~fishtrack.core.config.SonarProcessingConfig` (default: thesis settings).
        backend: "jax" or "torch" for stage 1 and identification.
        video_estimates: optional callable ``time_s -> (range_m, bearing_rad)`` in the sonar
            frame, or None when the video has no estimate then; used as a gate (§4.3.2:
            "according to the fish position … in the current video image frame").
        feeds_video: the contacts feed the video tracker: the far cut T1 defaults to the
            camera's reach (``camera_reach_m``) instead of the whole range (also implied by
            ``video_estimates``).

    Returns:
        the contacts, in time order (at most one per scan).

    Raises:
        ValueError: unknown backend; whatever the capture reader raises for a bad file.
        TypeError: a source that is neither a path nor a sequence of SonarPing.
    """
    if isinstance(source, (str, os.PathLike)):
        from .capture import open_pings

        pings: Sequence[Any] = open_pings(source)
    else:
        pings = list(source)
        if pings and not all(isinstance(p, SonarPing) for p in pings):
            bad = next(type(p).__name__ for p in pings if not isinstance(p, SonarPing))
            raise TypeError(f"find_contacts: source must be a capture path or SonarPings, got a {bad}")
    _backend(backend)
    return contacts_from_scans(pings_to_scans(pings), config, backend, video_estimates=video_estimates,
                               feeds_video=feeds_video)
