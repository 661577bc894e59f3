"""What a person would rather look at than read: track plots and annotated video."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

from .dive import Dive
from .progress import progress
from .tracks import Track


def plot_track(track: Track, truth: np.ndarray | None, path: str | pathlib.Path,
               title: str = "") -> pathlib.Path:
    """PNG: image-plane track against truth, and (when fused) range / bearing / depth ± 2σ."""
    from .figures import agg_subplots, envelope_indices, save_png

    path = pathlib.Path(path)
    fused = track.has_fused_state
    n_rows = 2 if fused else 1
    fig, axes = agg_subplots(n_rows, 3, figsize=(15, 4.2 * n_rows), squeeze=False)
    t = track["time_s"]
    tr = truth[track["frame"]] if truth is not None else None
    n = len(t)
    # a long recording draws each series' per-run extremes only (PlotConfig.max_points)
    ax = axes[0, 0]
    if tr is not None:
        vis = tr["visible"].astype(bool)
        tx, ty = np.where(vis, tr["x_px"], np.nan), np.where(vis, tr["y_px"], np.nan)
        i = envelope_indices(n, tx, ty)
        ax.plot(tx[i], ty[i], "-", color="0.6", lw=2, label="truth")
    i = envelope_indices(n, track["x_px"], track["y_px"])
    ax.plot(track["x_px"][i], track["y_px"][i], ".", ms=3, color="C0", label="track")
    ax.invert_yaxis()
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    ax.set_title("image plane")
    ax.legend(loc="best")
    for j, name in ((1, "x_px"), (2, "y_px")):
        ax = axes[0, j]
        if tr is not None:
            ty = np.where(tr["visible"].astype(bool), tr[name], np.nan)
            i = envelope_indices(n, ty)
            ax.plot(t[i], ty[i], "-", color="0.6", lw=2, label="truth")
        i = envelope_indices(n, track[name])
        ax.plot(t[i], track[name][i], ".", ms=3, color="C0", label="track")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(name)
        ax.legend(loc="best")
    if fused:
        for j, (name, unit, scale) in enumerate((("range_m", "m", 1.0),
                                                 ("bearing_rad", "deg", 180 / np.pi),
                                                 ("depth_m", "m", 1.0))):
            ax = axes[1, j]
            v = track[name] * scale
            sd = track[f"{name}_sd"] * scale
            ok = track["state_valid"]
            lo, hi, mid = (np.where(ok, v - 2 * sd, np.nan), np.where(ok, v + 2 * sd, np.nan),
                           np.where(ok, v, np.nan))
            i = envelope_indices(n, lo, hi, mid)
            ax.fill_between(t[i], lo[i], hi[i], color="C1", alpha=0.25, label="±2σ")
            ax.plot(t[i], mid[i], "-", color="C1", label="estimate")
            if tr is not None:
                tv = tr[name] * scale
                i = envelope_indices(n, tv)
                ax.plot(t[i], tv[i], "--", color="k", lw=1, label="truth")
            if name == "range_m" and len(track.contacts):
                ct = np.array([c.time_s for c in track.contacts])
                cr = np.array([c.range_m for c in track.contacts])
                ax.plot(ct, cr, "v", color="C3", ms=6, label="sonar (slant, sonar frame)")
            ax.set_xlabel("time (s)")
            ax.set_ylabel(f"{name.split('_')[0]} ({unit})")
            ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_png(fig, path)
    return path


def _pt(x: float, y: float) -> tuple[int, int]:
    return int(round(x)), int(round(y))


#: The annotation's colours, RGB (:func:`_draw_frame` swaps them for a BGR image).
_WHITE, _MAGENTA, _CYAN, _YELLOW, _GREEN = ((255, 255, 255), (255, 0, 255), (0, 255, 255),
                                            (255, 255, 0), (0, 255, 0))


def _draw_frame(img: np.ndarray, idx: int, i: int | None, s: float, cols, truth, fps: float,
                fused: bool, bgr: bool) -> None:
    """Draw frame *idx*'s annotation (track row *i*, coordinates × *s*) onto *img* in place.

    ``bgr``: *img* is in OpenCV's BGR order and the colours are swapped to match. Every
    drawing call writes each channel from that channel's colour value alone (anti-aliased
    text too), so drawing BGR colours on the BGR image gives, bit for bit, the RGB drawing
    converted to BGR (``tests/test_faults_annotate.py``) — without converting the large
    (2×) frame."""
    def c(rgb):
        return (rgb[2], rgb[1], rgb[0]) if bgr else rgb

    if truth is not None and truth["visible"][idx]:
        tx, ty = truth["x_px"][idx] * s, truth["y_px"][idx] * s
        cv2.drawMarker(img, _pt(tx, ty), c(_WHITE), cv2.MARKER_CROSS, 8, 1)
    if i is not None and cols["valid"][i]:
        if "tail_x0" in cols:
            cv2.line(img, _pt(cols["tail_x0"][i] * s, cols["tail_y0"][i] * s),
                     _pt(cols["tail_x1"][i] * s, cols["tail_y1"][i] * s), c(_MAGENTA), 2)
            cv2.line(img, _pt(cols["body_x0"][i] * s, cols["body_y0"][i] * s),
                     _pt(cols["body_x1"][i] * s, cols["body_y1"][i] * s), c(_CYAN), 2)
        x, y = cols["x_px"][i] * s, cols["y_px"][i] * s
        cv2.rectangle(img, _pt(x - 4, y - 4), _pt(x + 4, y + 4), c(_YELLOW), 2)
        if "orientation_rad" in cols and np.isfinite(cols["orientation_rad"][i]):
            a = cols["orientation_rad"][i]
            cv2.arrowedLine(img, _pt(x, y), _pt(x + 25 * np.cos(a), y + 25 * np.sin(a)),
                            c(_YELLOW), 1, tipLength=0.3)
        if "box_w" in cols and np.isfinite(cols["box_w"][i]):
            cv2.rectangle(img, _pt(cols["box_x"][i] * s, cols["box_y"][i] * s),
                          _pt((cols["box_x"][i] + cols["box_w"][i]) * s,
                              (cols["box_y"][i] + cols["box_h"][i]) * s), c(_GREEN), 1)
    caption = f"t={idx / fps:6.2f}s"
    if i is not None and fused and cols["state_valid"][i]:
        caption += (f"  range {cols['range_m'][i]:.2f}±{cols['range_m_sd'][i]:.2f} m"
                    f"  bearing {np.degrees(cols['bearing_rad'][i]):+.1f} deg"
                    f"  depth {cols['depth_m'][i]:+.2f} m")
    cv2.putText(img, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, c(_WHITE), 1,
                cv2.LINE_AA)


def annotate_video(dive: Dive, track: Track, path: str | pathlib.Path, *,
                   show_progress: bool = True) -> pathlib.Path:
    """Write the dive's frames with the track drawn on them (``.mp4``, mp4v).

    Drawn: tail line (magenta), body line (cyan), fish position (yellow square), the
    orientation (an arrow along the body line), the truth position (small white cross, when
    synthetic), and a caption with time, range, bearing and depth when fused.

    The video is written under a temporary name beside *path* and renamed on success
    (`fishtrack.atomic.atomic_path`): an interrupted run leaves no *path* (an older one stays).
    Each frame is turned into the encoder's BGR order at its own size, before the 2×
    enlargement of small frames (nearest neighbour: the same pixels as converting after),
    and drawn on in BGR; decoding and encoding run in threads of their own
    (:class:`~fishtrack.video.BackgroundVideoWriter`).
    """
    from .atomic import atomic_path
    from .batch.reader import prefetch
    from .video import BackgroundVideoWriter, VideoWriter

    path = pathlib.Path(path)
    meta = dive.metadata
    truth = dive.truth
    cols = track.columns
    scale = 2 if meta.width <= 400 else 1  # small frames are drawn at 2× so text stays legible
    size = (meta.width * scale, meta.height * scale)
    bar = progress(len(track), "annotate", enabled=show_progress)
    row_of = {int(f): i for i, f in enumerate(cols["frame"])}
    fused = track.has_fused_state
    # Decoding and encoding (two background threads) overlap the drawing: OpenCV's decoder
    # and encoder release the GIL. The same frames reach the encoder in the same order.
    with atomic_path(path) as tmp, \
            BackgroundVideoWriter(VideoWriter(tmp, meta.fps, size, checksums=False),
                                  name=path) as writer:
        for batch in prefetch(dive.frames(32)):
            for frame, idx in zip(batch.frames, batch.index):
                img = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR)  # a new array
                if scale > 1:
                    img = cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)
                _draw_frame(img, int(idx), row_of.get(int(idx)), float(scale), cols, truth,
                            meta.fps, fused, bgr=True)
                writer.write(img, bgr=True)
                bar.update(1)
    bar.close()
    return path
