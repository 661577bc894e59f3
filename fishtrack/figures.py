"""Matplotlib figures drawn off-screen without touching pyplot's process-wide backend.

A ``matplotlib.figure.Figure`` with its own Agg canvas renders to PNG whatever backend the
user's session has chosen; ``matplotlib.use("Agg")`` inside a library call would switch an
interactive session's backend behind its back.
"""

from __future__ import annotations

from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["agg_subplots"]


def agg_subplots(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] | None = None,
                 **subplots_kw: Any) -> tuple[Figure, Any]:
    """``pyplot.subplots`` for off-screen use: a Figure on an Agg canvas and its axes.

    Nothing is registered with pyplot, so there is nothing to close: the figure goes with its
    last reference.
    """
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **subplots_kw)
