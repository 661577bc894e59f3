"""``fishtrack sonar track CAPTURE --out DIR``: sonar-only tracking of a capture.

Runs the detection chain (``SonarProcessingConfig()``: relative thresholds, background model,
whole range; ``--thesis`` for the thesis's chain) over every sweep and writes into DIR:

* ``contacts.csv``: one row per sweep — ``scan_index, time_s, status`` ("target" or
  "no target"), and for a target ``range_m, bearing_rad, x_m, y_m, range_sd_m,
  bearing_sd_rad, strength``;
* ``fans/fan_NNNN.png``: each sweep's fan (plan view, forward up) with the contact circled;
* ``track.png``: the waterfall (one row per ping against range, contacts marked) beside the
  plan-view track of the contacts.

A progress bar on stderr counts the sweeps (``--quiet``: none).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from .scans import fan_pixel, pings_to_scans, polar_to_cartesian, polar_to_fan, waterfall

__all__ = ["track_capture", "add_track_parser", "run_track"]

_CSV_FIELDS = ("scan_index", "time_s", "status", "range_m", "bearing_rad", "x_m", "y_m", "range_sd_m",
               "bearing_sd_rad", "strength")


def _plt():
    from matplotlib.figure import Figure  # the OO interface: no process-wide backend switch

    return Figure


def track_capture(capture_path: str | os.PathLike, out_dir: str | os.PathLike, *, config=None,
                  backend: str = "jax", fan_width: int = 360, progress=None) -> dict:
    """Track the target through a capture; write the CSV, fans and track plot (module notes).

    Returns:
        ``{"sweeps": n, "targets": n_with_target, "written": [paths]}``.

    Raises:
        ValueError: the capture holds no pings or no complete sweep.
    """
    from fishtrack.core.config.sonar import SonarProcessingConfig

    from . import open_pings
    from .contacts import track_scans

    cfg = config or SonarProcessingConfig()
    out = Path(out_dir)
    (out / "fans").mkdir(parents=True, exist_ok=True)
    pings = list(open_pings(capture_path))
    if not pings:
        raise ValueError(f"{capture_path}: no sonar pings in the capture")
    scans = pings_to_scans(pings)
    if not scans:
        raise ValueError(f"{capture_path}: {len(pings)} pings but no complete sweep")
    results = track_scans(scans, cfg, backend, progress=progress)
    written: list[Path] = []

    p = out / "contacts.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(_CSV_FIELDS)
        for r in results:
            c = r.contact
            if c is None:
                w.writerow([r.scan_index, f"{r.time_s:.6f}", r.status] + [""] * 7)
                continue
            x, y = polar_to_cartesian(c.range_m, c.bearing_rad)
            w.writerow([r.scan_index, f"{c.time_s:.6f}", r.status, f"{c.range_m:.4f}", f"{c.bearing_rad:.5f}",
                        f"{float(x):.4f}", f"{float(y):.4f}", f"{c.range_sd_m:.4f}", f"{c.bearing_sd_rad:.5f}",
                        f"{c.strength:.3f}"])
    written.append(p)

    Figure = _plt()
    far = cfg.effective_far_cut_m()
    t0 = float(pings[0].time_s)
    for s, r in zip(scans, results):
        rmax = min(s.image.shape[1] * s.bin_spacing_m, far)
        fan, geom = polar_to_fan(s.image, s.bearings_rad, s.bin_spacing_m, width=fan_width, max_range_m=rmax)
        fig = Figure(figsize=(fan.shape[1] / 80, fan.shape[0] / 80 + 0.4), dpi=80)
        ax = fig.add_axes((0, 0, 1, fan.shape[0] / (fan.shape[0] + 32)))
        ax.imshow(fan, cmap="magma", vmin=0, vmax=max(float(np.quantile(s.image, 0.999)), 1e-3))
        ax.axis("off")
        title = f"sweep {r.scan_index}  t={s.times_s[0] - t0:.1f} s  {r.status}"
        if r.contact is not None:
            x, y = fan_pixel(r.contact.range_m, r.contact.bearing_rad, geom)
            ax.add_patch(_circle(float(x), float(y), 9))
            title += f"  {r.contact.range_m:.2f} m {math.degrees(r.contact.bearing_rad):+.1f}°"
        fig.suptitle(title, fontsize=8, y=0.995)
        p = out / "fans" / f"fan_{r.scan_index:04d}.png"
        fig.savefig(p)
        written.append(p)

    img, times, _ = waterfall(pings)
    spacing = float(pings[0].bin_spacing_m)
    hits = [r.contact for r in results if r.contact is not None]
    fig = Figure(figsize=(11, 6), dpi=90)
    ax0, ax1 = fig.subplots(1, 2)
    ax0.imshow(img, aspect="auto", cmap="magma", vmin=0, vmax=max(float(np.quantile(img, 0.999)), 1e-3),
               extent=(0, img.shape[1] * spacing, times[-1] - times[0], 0))
    if hits:
        ax0.scatter([c.range_m for c in hits], [c.time_s - times[0] for c in hits], s=16,
                    facecolors="none", edgecolors="cyan", label="target")
        ax0.legend(loc="lower right", fontsize=7)
    ax0.set_xlabel("range (m)")
    ax0.set_ylabel("time since first ping (s)")
    ax0.set_title("waterfall (one row per ping)", fontsize=9)
    if hits:
        xs, ys = polar_to_cartesian(np.array([c.range_m for c in hits]), np.array([c.bearing_rad for c in hits]))
        sc = ax1.scatter(ys, xs, c=[c.time_s - t0 for c in hits], cmap="viridis", s=18)
        ax1.plot(ys, xs, "-", color="0.6", lw=0.6)
        fig.colorbar(sc, ax=ax1, label="time (s)")
    ax1.plot([0], [0], "k^", ms=7)
    ax1.set_aspect("equal")
    ax1.set_xlabel("starboard (m)")
    ax1.set_ylabel("forward (m)")
    ax1.set_title(f"track: {len(hits)} of {len(results)} sweeps with a target", fontsize=9)
    fig.tight_layout()
    p = out / "track.png"
    fig.savefig(p)
    written.append(p)
    return {"sweeps": len(results), "targets": len(hits), "written": written}


def _circle(x: float, y: float, r: float):
    from matplotlib.patches import Circle

    return Circle((x, y), r, fill=False, color="cyan", lw=1.2)
