"""Target contacts from a sonar capture: the sonar path of thesis ch. 4 end to end.

``find_contacts(source)`` reads pings (a capture path or a sequence of SonarPing), groups them
into scans, runs stage 1 (the image chain up to the regions, batched over scans on the
accelerator: ``fishtrack_jax.sonar`` or ``fishtrack_torch.sonar``) and then stage 2, the
sequential and cheap part: target identification per scan with a gate from the previous
contact (and the video estimate, when given), in time order. Each contact's time is when the
beam crossed the target (the ping times interpolated at the target's bearing row).
"""

from __future__ import annotations

import importlib
import math
import os
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np

from fishtrack.core.config.sonar import SonarProcessingConfig

from .ping import SonarPing
from .scans import Scan, ScanBatch, pings_to_scans, polar_to_cartesian, scans_to_batch

__all__ = ["SonarContact", "find_contacts", "contacts_from_scans", "contact_xy", "batch_for_processing"]

#: Scans per batch of stage 1; the last batch is padded with empty scans so that every batch
#: has the same shape (one compilation).
_BATCH = 16


class SonarContact(NamedTuple):
    """One target contact, in the sonar's frame.

    Attributes:
        time_s: when the beam crossed the target (capture clock).
        range_m: range of the target (eq. 5.6, bin centres, ADInterval spacing).
        bearing_rad: bearing (0 ahead, + starboard).
        range_sd_m, bearing_sd_rad: standard deviations (region extent + quantisation).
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
    if name not in ("jax", "torch"):
        raise ValueError(f"find_contacts: backend must be 'jax' or 'torch', got {name!r}")
    # Imported on demand: fishtrack itself never imports torch; the caller asked for it.
    return importlib.import_module(f"fishtrack_{name}.sonar")


def batch_for_processing(scans: Sequence[Scan], config: SonarProcessingConfig, *, pad: bool = True) -> ScanBatch:
    """``scans_to_batch`` on the config's processing grid; with ``pad``, padded with empty
    scans to a multiple of the fixed batch size (so that jit compiles once)."""
    n_rows = config.n_bearings
    if scans:
        # Wider sectors than the config's capacity (e.g. a 200° field sector, or 360°) get more
        # rows, rounded up to a multiple of 64 so that few shapes (compilations) occur.
        step = config.polar_bearing_step_rad or min(s.step_rad for s in scans if s.step_rad > 0)
        span = max(float(s.bearings_rad.max() - s.bearings_rad.min()) for s in scans)
        need = int(math.ceil(span / step - 1e-6)) + 1
        if need > n_rows:
            n_rows = 64 * int(math.ceil(need / 64))
    batch = scans_to_batch(scans, n_rows, config.n_bins, bearing_step_rad=config.polar_bearing_step_rad,
                           bin_spacing_m=config.polar_bin_m)
    n = len(scans)
    if pad and n % _BATCH:
        extra = _BATCH - n % _BATCH
        batch = ScanBatch(*[np.concatenate([a, np.zeros((extra,) + a.shape[1:], a.dtype)]) for a in batch])
        batch = batch._replace(bin_spacing_m=np.where(batch.bin_spacing_m > 0, batch.bin_spacing_m, 1.0),
                               bearing_step_rad=np.where(batch.bearing_step_rad > 0, batch.bearing_step_rad, 1.0))
    return batch


def _stage1(batch: ScanBatch, config: SonarProcessingConfig, backend: str):
    """Regions for a batch of scans (numpy arrays out)."""
    mod = _backend(backend)
    if backend == "jax":
        out = mod.process_scans(batch.polar, batch.valid, batch.bin_spacing_m, batch.bearing0_rad,
                                batch.bearing_step_rad, config)
        return type(out.regions)(*[np.asarray(a) for a in out.regions])
    import torch

    out = mod.process_scans(torch.from_numpy(batch.polar)[:, None], torch.from_numpy(batch.valid)[:, None],
                            batch.bin_spacing_m, batch.bearing0_rad, batch.bearing_step_rad, config)
    return type(out.regions)(*[a.numpy() for a in out.regions])


def _stage2_one(regions, k: int, grid: tuple, gate: tuple, radius, config: SonarProcessingConfig, backend: str):
    """identify_target for scan k of a stage-1 batch, with its gates (G,) arrays and radii."""
    mod = _backend(backend)
    regs = type(regions)(*[a[k:k + 1] for a in regions])
    dr, b0, st = (np.asarray([v], np.float32) for v in grid)
    gr, gb, gv = (np.asarray(a)[None, :] for a in gate)
    gr, gb, rad = gr.astype(np.float32), gb.astype(np.float32), np.asarray(radius, np.float32)[None, :]
    kw = dict(gate_radius_m=rad, echo_bearing_tol_rad=np.float32(config.echo_bearing_tol_rad),
              echo_range_tol_m=np.float32(config.echo_range_tol_m),
              echo_source_fraction=np.float32(config.echo_source_fraction), min_region_px=config.min_region_px)
    if backend == "jax":
        t = mod.identify_target(regs, dr, b0, st, gr, gb, gv, **kw)  # jit-compiled
        return type(t)(*[np.asarray(a)[0] for a in t])
    import torch

    regs = type(regions)(*[torch.from_numpy(np.asarray(a)) for a in regs])
    kw["gate_radius_m"] = torch.from_numpy(rad)
    kw["echo_bearing_tol_rad"] = float(config.echo_bearing_tol_rad)
    kw["echo_range_tol_m"] = float(config.echo_range_tol_m)
    kw["echo_source_fraction"] = float(config.echo_source_fraction)
    t = mod.identify_target(regs, dr, b0, st, torch.from_numpy(gr), torch.from_numpy(gb), torch.from_numpy(gv), **kw)
    return type(t)(*[a.numpy()[0] for a in t])


def _row_time(row_times: np.ndarray, row: float) -> float:
    ok = np.isfinite(row_times)
    if not ok.any():
        return float("nan")
    rows = np.nonzero(ok)[0].astype(float)
    return float(np.interp(row, rows, row_times[ok]))


def contacts_from_scans(scans: Sequence[Scan], config: SonarProcessingConfig | None = None,
                        backend: str = "jax", *,
                        video_estimates: Callable[[float], tuple[float, float] | None] | None = None,
                        scan_offset: int = 0) -> list[SonarContact]:
    """Contacts for scans already grouped (see :func:`find_contacts`)."""
    cfg = config or SonarProcessingConfig()
    contacts: list[SonarContact] = []
    last: SonarContact | None = None
    for start in range(0, len(scans), _BATCH):
        chunk = list(scans[start:start + _BATCH])
        n_real = len(chunk)
        batch = batch_for_processing(chunk, cfg, pad=backend == "jax")
        regions = _stage1(batch, cfg, backend)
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
            grid = (batch.bin_spacing_m[k], batch.bearing0_rad[k], batch.bearing_step_rad[k])
            t = _stage2_one(regions, k, grid, (np.array(gr), np.array(gb), np.array(gv)), radius, cfg, backend)
            if not bool(t.valid):
                continue
            c = SonarContact(
                time_s=_row_time(batch.row_times_s[k], float(t.row)),
                range_m=float(t.range_m), bearing_rad=float(t.bearing_rad),
                range_sd_m=float(math.sqrt(max(float(t.range_var_m2), 0.0))),
                bearing_sd_rad=float(math.sqrt(max(float(t.bearing_var_rad2), 0.0))),
                strength=float(t.strength), scan_index=scan_offset + start + k)
            contacts.append(c)
            last = c
    contacts.sort(key=lambda c: c.time_s)
    return contacts


def find_contacts(source: str | os.PathLike | Sequence[SonarPing], config: SonarProcessingConfig | None = None,
                  backend: str = "jax", *,
                  video_estimates: Callable[[float], tuple[float, float] | None] | None = None
                  ) -> list[SonarContact]:
    """Find the target fish in every scan of a sonar recording (thesis §4.3.2, eq. 5.6–5.7).

    Args:
        source: a capture path (anything ``fishtrack.sonar.open_pings`` reads: ``.ftsonar``,
            SeaNet ``.V4LOG``, the UDP-hub CSV) or a sequence of :class:`SonarPing`.
        config: :class:`~fishtrack.core.config.SonarProcessingConfig` (default: thesis settings).
        backend: "jax" or "torch" for stage 1 and identification.
        video_estimates: optional callable ``time_s -> (range_m, bearing_rad)`` in the sonar
            frame, or None when the video has no estimate then; used as a gate (§4.3.2:
            "according to the fish position … in the current video image frame").

    Returns:
        the contacts, in time order (at most one per scan).

    Raises:
        ValueError: unknown backend; whatever the capture reader raises for a bad file.
        TypeError: a source that is neither a path nor a sequence of SonarPing.
    """
    if isinstance(source, (str, os.PathLike)):
        from . import open_pings

        pings: Sequence[Any] = open_pings(source)
    else:
        pings = list(source)
        if pings and not all(isinstance(p, SonarPing) for p in pings):
            bad = next(type(p).__name__ for p in pings if not isinstance(p, SonarPing))
            raise TypeError(f"find_contacts: source must be a capture path or SonarPings, got a {bad}")
    _backend(backend)
    return contacts_from_scans(pings_to_scans(pings), config, backend, video_estimates=video_estimates)
