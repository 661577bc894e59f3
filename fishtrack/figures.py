"""Matplotlib figures drawn off-screen without touching pyplot's process-wide backend.

A ``matplotlib.figure.Figure`` with its own Agg canvas renders to PNG whatever backend the
user's session has chosen; ``matplotlib.use("Agg")`` inside a library call would switch an
interactive session's backend behind its back.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fishtrack.core.config.batch import PlotConfig

__all__ = ["agg_subplots", "plot_innovations", "envelope_indices", "save_png"]


def envelope_indices(n: int, *series: Any, max_points: int = PlotConfig.max_points) -> np.ndarray:
    """Indices of at most ``max_points`` rows that draw like all ``n`` rows of ``series``.

    The rows are cut into equal runs and, of each run, the rows holding each series' minimum
    and maximum are kept (a run with only NaN keeps its first row, so a gap stays a gap).
    All rows when ``n <= max_points``. Sorted, unique."""
    if n <= max_points or not series:
        return np.arange(n)
    n_runs = max(1, max_points // (2 * len(series)))
    k = -(-n // n_runs)  # rows per run
    pad = n_runs * k - n
    base = np.arange(n_runs) * k
    keep = []
    for y in series:  # a NaN-only run: argmin/argmax of all ±inf is its first row
        y = np.asarray(y, np.float64)
        yp = np.concatenate([y, np.full(pad, np.nan)]).reshape(n_runs, k)
        nan = np.isnan(yp)
        keep.append(base + np.argmin(np.where(nan, np.inf, yp), axis=1))
        keep.append(base + np.argmax(np.where(nan, -np.inf, yp), axis=1))
    idx = np.unique(np.concatenate(keep))
    return idx[idx < n]


def save_png(fig: Figure, path: Any, *, dpi: int = 90,
             compress_level: int = PlotConfig.png_compress_level) -> None:
    """``fig.savefig`` as PNG with a fast zlib level (PlotConfig.png_compress_level)."""
    fig.savefig(path, dpi=dpi, format="png", pil_kwargs={"compress_level": compress_level})


def agg_subplots(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] | None = None,
                 **subplots_kw: Any) -> tuple[Figure, Any]:
    """``pyplot.subplots`` for off-screen use: a Figure on an Agg canvas and its axes.

    Nothing is registered with pyplot, so there is nothing to close: the figure goes with its
    last reference.
    """
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **subplots_kw)


def plot_innovations(track_, path, *, title: str = "", band_probability: float | None = None):
    """The EKF's normalised innovation squared (NIS) over time, per sensor, with the band a
    consistent filter's NIS stays inside for ``band_probability`` of rows (PNG at ``path``).

    Reads the track's ``nis_video``, ``nis_video_dof`` and ``nis_sonar`` columns
    (``fishtrack.fusion.fuse``); the bands are the chi-square quantiles of each row's dof.
    Returns the path.
    """
    import pathlib

    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack_jax.estimation import nis_band

    p = FusionConfig.nis_band_probability if band_probability is None else band_probability
    t = np.asarray(track_["time_s"], np.float64)
    fig, axes = agg_subplots(2, 1, figsize=(9, 5), sharex=True)
    video = np.asarray(track_["nis_video"], np.float64)
    dof = np.asarray(track_["nis_video_dof"])
    sonar = np.asarray(track_["nis_sonar"], np.float64)
    from matplotlib.ticker import LogFormatter, NullFormatter

    for ax, name, nis, dofs in ((axes[0], "video", video, dof),
                                (axes[1], "sonar", sonar, np.where(np.isfinite(sonar), 2, 0))):
        ok = np.isfinite(nis) & (dofs > 0)
        y = np.maximum(nis[ok], 1e-6)
        drawn = envelope_indices(len(y), np.log(y))
        ax.semilogy(t[ok][drawn], y[drawn], ".", ms=2 if name == "video" else 5,
                    label=f"NIS ({int(ok.sum())} rows)")
        # plain decade labels: the default 10^k labels start matplotlib's mathtext parser,
        # seconds of a short run's wall clock
        ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=True))
        ax.yaxis.set_minor_formatter(NullFormatter())
        for m in np.unique(dofs[ok]):
            lo, hi = nis_band(int(m), p)
            inside = float(np.mean((nis[ok & (dofs == m)] >= lo) & (nis[ok & (dofs == m)] <= hi)))
            ax.axhline(lo, ls="--", lw=0.8, color=f"C{int(m)}")
            ax.axhline(hi, ls="--", lw=0.8, color=f"C{int(m)}",
                       label=f"{p:.0%} band, dof {int(m)}: {inside:.0%} inside")
        ax.set_ylabel(f"{name} NIS")
        ax.legend(loc="upper right", fontsize=7)
    axes[1].set_xlabel("time (s)")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    path = pathlib.Path(path)
    save_png(fig, path)
    return path
