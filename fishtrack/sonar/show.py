"""``fishtrack sonar show CAPTURE --out DIR``: PNGs of a sonar capture for people to look at.

Writes, with matplotlib's Agg backend (no display needed):

* ``fans.png``: a grid of the scans' Cartesian fan images (plan view, forward up), each with
  the contact found in it (if any) circled;
* ``waterfall.png``: every ping in time order (rows) against range (columns), with the contact
  times and ranges marked;
* ``polar_NNN.png`` for the first few scans with a target (else the first scans): the image
  the chain ran on, the filtered and opened images and the regions, side by side — what the
  tracker saw (``fishtrack.sonar.contacts.iter_sweeps``: the same background model, contacts
  kept out of it and second look inside the gate);
* ``contacts.csv``: the contacts found.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .contacts import SweepView
from .scans import fan_pixel, pings_to_scans, polar_to_fan, waterfall

__all__ = ["show_capture", "add_show_parser", "run_show"]

#: At most this many scans in the fan grid (the first ones), and this many polar panels.
_MAX_FANS = 24
_MAX_POLAR = 3


def _plt():
    """pyplot's few calls used here, on off-screen figures (fishtrack.figures): no global
    backend switch."""
    import types

    from matplotlib.patches import Circle

    from ..figures import agg_subplots

    return types.SimpleNamespace(subplots=agg_subplots, Circle=Circle, close=lambda fig: None)


def show_capture(capture_path: str | os.PathLike, out_dir: str | os.PathLike, *, backend: str = "jax",
                 config=None, max_range_m: float | None = None) -> list[Path]:
    """Write PNG views of a sonar capture (and its detections) into ``out_dir``.

    Args:
        capture_path: anything ``fishtrack.sonar.open_pings`` reads.
        out_dir: output folder (created).
        backend: "jax" or "torch" for the detection chain.
        config: ``SonarProcessingConfig`` (default thesis settings).
        max_range_m: range shown in the fan images (default: the configured far cut T1 ×
            1.5, at most the pings' full range).

    Returns:
        the paths written.

    Raises:
        ValueError: the capture holds no pings.
    """
    from fishtrack.core.config.sonar import SonarProcessingConfig

    from .capture import open_pings
    from .contacts import iter_sweeps

    cfg = config or SonarProcessingConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pings = list(open_pings(capture_path))
    if not pings:
        raise ValueError(f"{capture_path}: no sonar pings in the capture")
    scans = pings_to_scans(pings)
    # The tracker itself (fishtrack.sonar.contacts.iter_sweeps): the panels show what it saw,
    # with the background learned and the contacts kept out of it exactly as when tracking.
    # Panels: the first sweeps with a target (else the first sweeps).
    first, with_target = [], []
    contacts = []
    for r, v in iter_sweeps(scans, cfg, backend, views=True):
        if r.contact is not None:
            contacts.append(r.contact)
            if len(with_target) < _MAX_POLAR:
                with_target.append((r.scan_index, v))
        if len(first) < _MAX_POLAR:
            first.append((r.scan_index, v))
    views = with_target or first
    contacts.sort(key=lambda c: c.time_s)
    by_scan = {c.scan_index: c for c in contacts}
    plt = _plt()
    written: list[Path] = []

    # --- fans ----------------------------------------------------------------------------
    if scans:
        full = max(s.image.shape[1] * s.bin_spacing_m for s in scans)
        rmax = min(full, max_range_m or 1.5 * cfg.effective_far_cut_m())
        shown = scans[:_MAX_FANS]
        t0 = float(pings[0].time_s)
        n = len(shown)
        cols = min(6, n)
        rows = int(math.ceil(n / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.3 * rows), squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for k, s in enumerate(shown):
            ax = axes.ravel()[k]
            fan, geom = polar_to_fan(s.image, s.bearings_rad, s.bin_spacing_m, width=240, max_range_m=rmax)
            ax.imshow(fan, cmap="magma", vmin=0, vmax=1)
            c = by_scan.get(k)
            if c is not None:
                x, y = fan_pixel(c.range_m, c.bearing_rad, geom)
                ax.add_patch(plt.Circle((x, y), 8, fill=False, color="cyan", lw=1.2))
            ax.set_title(f"scan {k}  t={s.times_s[0] - t0:.1f}s", fontsize=7)
        fig.suptitle(f"{Path(capture_path).name}: {len(scans)} scans, {len(contacts)} contacts "
                     f"(fan to {rmax:.1f} m)", fontsize=9)
        fig.tight_layout()
        p = out / "fans.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)

    # --- waterfall -------------------------------------------------------------------------
    img, times, _ = waterfall(pings)
    spacing = float(pings[0].bin_spacing_m)
    fig, ax = plt.subplots(figsize=(6, 8))
    ax.imshow(img, aspect="auto", cmap="magma", vmin=0, vmax=1,
              extent=(0, img.shape[1] * spacing, times[-1] - times[0], 0))
    if contacts:
        ax.scatter([c.range_m for c in contacts], [c.time_s - times[0] for c in contacts], s=14,
                   facecolors="none", edgecolors="cyan", label="contacts")
        ax.legend(loc="lower right", fontsize=7)
    ax.set_xlabel("range (m)")
    ax.set_ylabel("time since first ping (s)")
    ax.set_title("waterfall (one row per ping)", fontsize=9)
    fig.tight_layout()
    p = out / "waterfall.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    written.append(p)

    # --- polar panels: what the chain saw ------------------------------------------------------
    if views:
        written += _polar_panels(views, out, by_scan)

    # --- contacts.csv -------------------------------------------------------------------------
    p = out / "contacts.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "range_m", "bearing_rad", "range_sd_m", "bearing_sd_rad", "strength", "scan_index"])
        for c in contacts:
            w.writerow([f"{c.time_s:.6f}", f"{c.range_m:.4f}", f"{c.bearing_rad:.5f}", f"{c.range_sd_m:.4f}",
                        f"{c.bearing_sd_rad:.5f}", f"{c.strength:.3f}", c.scan_index])
    written.append(p)
    return written


def _polar_panels(views: Sequence[tuple[int, SweepView]], out: Path, by_scan: dict) -> list[Path]:
    """One figure per sweep view: the chain's input, filtered, opened images and regions."""
    plt = _plt()
    paths = []
    for k, v in views:
        batch = v.batch
        rows_ok = batch.valid[0].any(axis=1)
        r0 = int(np.argmax(rows_ok)) if rows_ok.any() else 0
        n_rows = int(rows_ok.sum()) or batch.polar.shape[1]
        b_lo = batch.bearing0_rad[0] + r0 * batch.bearing_step_rad[0]
        ext = (0, batch.polar.shape[2] * batch.bin_spacing_m[0],
               math.degrees(b_lo + n_rows * batch.bearing_step_rad[0]), math.degrees(b_lo))
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.4))
        for ax, im, title in zip(axes, (batch.polar[0], v.filtered, v.opened, v.labels),
                                 ("chain input", "thresholded + median", "opened (disk)", "regions")):
            ax.imshow(im[r0:r0 + n_rows], aspect="auto", extent=ext, cmap="tab20" if title == "regions" else "magma",
                      interpolation="nearest")
            ax.set_title(title, fontsize=8)
            ax.set_xlabel("range (m)", fontsize=7)
        axes[0].set_ylabel("bearing (deg)", fontsize=7)
        c = by_scan.get(k)
        if c is not None:
            for ax in axes:
                ax.plot(c.range_m, math.degrees(c.bearing_rad), "c+", ms=10)
        fig.tight_layout()
        p = out / f"polar_{k:03d}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths
