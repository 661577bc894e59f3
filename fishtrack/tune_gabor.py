"""Fit the Gabor stage to a user's labels (``fishtrack tune-gabor``, ``fishtrack label``).

The thesis picked σx = 1, σy = 4, T = 8 px, φ = π/3 by eye (§2.3, Fig. 2.8). Here σx, σy, T,
φ and the carrier phase ψ are fitted by gradient to labelled frames (boxes or polygons of
the fish, frames with no fish as negatives, optionally boxes or polygons named "tail" and
"body" of its bands; :mod:`fishtrack.labels` reads COCO, CVAT and CSV) through a soft mirror of the whole feature path — bank → normalisation → annealed
sigmoid threshold → soft projection curves and band selection → position — whose loss
compares with the labels (``fishtrack_jax.gabor_fit``; torch twin
``fishtrack_torch.gabor_fit``), reached through the backend's ``fit_gabor``. The labelled
frames are split into fit and held-out frames; the fitted filter is judged on the held-out
ones by the **hard** path (the backend's ``extract_features``): detection rate (the position
falls inside the label's box), position error, false alarms on negatives. It is kept only
when the held-out detection rate improves; otherwise the preset is written and the numbers
say why. The JSON is what ``fishtrack run --gabor-config`` reads
(:func:`load_feature_config`).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import numpy as np

from .backends import get as get_backend
from .core.config.features import FeatureConfig, GaborConfig
from .core.config.tuning import TuneConfig
from .labels import Labels, labels_from_masks, rasterize, read_labels, write_coco_template

__all__ = ["BAND_NAMES", "label_arrays", "band_arrays", "split_labelled", "tune_gabor",
           "heldout_scores", "judge_fit",
           "save_feature_config", "load_feature_config", "read_frames", "write_figures",
           "write_label_template", "tune_from_labels"]


def label_arrays(labels: Labels, indices, height: int, width: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The fit's label arrays for ``indices``: (mask (N, H, W) float32, centre (N, 2), long
    side (N,), positive (N,) float32, box (N, 4) x0, y0, x1, y1). A frame with several fish
    uses the largest (the tracker follows one fish)."""
    n = len(indices)
    mask = np.zeros((n, height, width), np.float32)
    centre = np.zeros((n, 2), np.float32)
    side = np.ones(n, np.float32)
    pos = np.zeros(n, np.float32)
    box = np.zeros((n, 4), np.float32)
    for k, i in enumerate(indices):
        fish = [a for a in labels.frames[int(i)] if a.name.strip().lower() not in BAND_NAMES]
        if not fish:
            continue
        f = max(fish, key=lambda a: a.box[2] * a.box[3])
        x, y, w, h = f.box
        if x + w <= 0 or y + h <= 0 or x >= width or y >= height:
            raise ValueError(f"{labels.source}: frame {i}: box {f.box} lies outside the "
                             f"{width}x{height} frame")
        mask[k] = rasterize((f,), height, width)
        centre[k] = f.centre
        side[k] = max(w, h)
        pos[k] = 1.0
        box[k] = (x, y, x + w, y + h)
    return mask, centre, side, pos, box


#: Label names (any case) that mark a fish's tail band and body band, not a fish: the
#: index of their plane in :func:`band_arrays`.
BAND_NAMES = {"tail": 0, "body": 1}


def band_arrays(labels: Labels, indices, height: int, width: int) -> np.ndarray | None:
    """(N, 2, H, W) float32 masks of the tail and body bands drawn on frames ``indices`` (a
    box or polygon named "tail" or "body" beside the fish), or None when no frame has one;
    an empty plane is a band not drawn on that frame.

    Raises:
        ValueError: a band drawn on a frame without a fish (named).
    """
    out = np.zeros((len(indices), 2, height, width), np.float32)
    seen = False
    for k, i in enumerate(indices):
        shapes = labels.frames[int(i)]
        bands = [a for a in shapes if a.name.strip().lower() in BAND_NAMES]
        if bands and len(bands) == len(shapes):
            raise ValueError(f"{labels.source}: frame {i}: a tail/body band is drawn but no fish")
        for a in bands:
            j = BAND_NAMES[a.name.strip().lower()]
            out[k, j] = np.maximum(out[k, j], rasterize((a,), height, width))
            seen = True
    return out if seen else None


def split_labelled(labels: Labels, heldout_fraction: float = TuneConfig.heldout_fraction
                   ) -> tuple[list[int], list[int]]:
    """(fit frames, held-out frames): positives and negatives each split evenly in frame
    order (with 1/2, every second frame from the second is held out).

    Raises:
        ValueError: fewer than two frames with a fish (one to fit, one to judge).
    """
    fit: list[int] = []
    held: list[int] = []
    for group in (labels.positives, labels.negatives):
        for k, i in enumerate(group):
            (held if int((k + 1) * heldout_fraction) > int(k * heldout_fraction) else fit).append(i)
    if len([i for i in fit if labels.frames[i]]) < 1 or len([i for i in held if labels.frames[i]]) < 1:
        raise ValueError(f"{labels.source}: need at least 2 labelled frames with a fish "
                         f"(got {len(labels.positives)}): one to fit, one to judge the fit")
    return sorted(fit), sorted(held)


def tune_gabor(frames: np.ndarray, mask, centre, side, positive, config: FeatureConfig | None = None,
               tune: TuneConfig | None = None, backend: str = "jax", *,
               bands: np.ndarray | None = None) -> dict[str, Any]:
    """Fit σx, σy, T, φ and ψ of ``config.gabor`` to labelled frames.

    Args:
        frames: (N, H, W, 3) uint8 RGB or (N, H, W) float frames.
        mask, centre, side, positive: from :func:`label_arrays`.
        config: the preset to start from (``FeatureConfig.tuned()`` when None); its static
            layout (kernel size, bank, polarity, threshold) is kept.
        tune: ``TuneConfig``. backend: "jax" (optimistix BFGS) or "torch" (LBFGS).
        bands: optional (N, 2, H, W) tail and body band masks (:func:`band_arrays`).

    Returns:
        the backend's ``fit_gabor`` dict (``gabor``, ``initial_loss``, ``fitted_loss``,
        ``steps``, ``theta``, ``starts``).

    Raises:
        ValueError: shapes that disagree, or no frame with a fish.
    """
    cfg = config or FeatureConfig.tuned()
    frames = np.asarray(frames)
    mask = np.asarray(mask, np.float32)
    if frames.shape[:3] != mask.shape:
        raise ValueError(f"tune_gabor: frames {frames.shape} and label masks {mask.shape} disagree")
    if not np.asarray(positive).any():
        raise ValueError("tune_gabor: no labelled frame shows the fish")
    x = frames.astype(np.float32) / 255.0 if frames.dtype == np.uint8 else frames.astype(np.float32)
    be = get_backend(backend)
    enhanced, _ = be.preprocess(x, cfg.preprocess)
    if bands is not None and np.shape(bands) != (mask.shape[0], 2) + mask.shape[1:]:
        raise ValueError(f"tune_gabor: band masks {np.shape(bands)} and label masks "
                         f"{mask.shape} disagree")
    return be.fit_gabor(enhanced, mask, centre, side, positive, cfg, tune or TuneConfig(),
                        bands=bands)


def heldout_scores(frames: np.ndarray, box: np.ndarray, positive: np.ndarray,
                   config: FeatureConfig, backend: str = "jax") -> dict[str, float]:
    """The hard path's score on labelled frames: ``detection`` (share of frames with a fish
    where a valid position falls inside the label's box), ``position_error_px`` (mean
    distance to the box centre over the valid ones, NaN if none), ``false_alarm`` (share of
    negatives with a valid observation, NaN if none)."""
    obs = get_backend(backend).extract_features(frames, config)
    xy = np.asarray(obs.position_xy, np.float64)
    valid = np.asarray(obs.valid, bool)
    pos = np.asarray(positive) > 0
    inside = ((xy[:, 0] >= box[:, 0]) & (xy[:, 0] <= box[:, 2])
              & (xy[:, 1] >= box[:, 1]) & (xy[:, 1] <= box[:, 3]))
    cx, cy = 0.5 * (box[:, 0] + box[:, 2]), 0.5 * (box[:, 1] + box[:, 3])
    err = np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)
    vp = valid & pos
    return {
        "detection": float(np.sum(vp & inside) / np.sum(pos)) if pos.any() else float("nan"),
        "position_error_px": float(err[vp].mean()) if vp.any() else float("nan"),
        "false_alarm": float(valid[~pos].mean()) if (~pos).any() else float("nan"),
    }


def judge_fit(frames: np.ndarray, box: np.ndarray, positive: np.ndarray, start: FeatureConfig,
              fitted: FeatureConfig, backend: str = "jax"
              ) -> tuple[bool, dict[str, float], dict[str, float]]:
    """The command's decision: (keep the fit?, the start's :func:`heldout_scores`, the fit's)
    on held-out frames. The fit is kept only when the hard path, run here on both, detects
    the fish more often with it; a fit that equals the start is never "kept"."""
    before = heldout_scores(frames, box, positive, start, backend)
    if fitted.gabor == start.gabor:
        return False, before, dict(before)
    after = heldout_scores(frames, box, positive, fitted, backend)
    return bool(after["detection"] > before["detection"]), before, after


def save_feature_config(path: str | pathlib.Path, gabor_cfg: GaborConfig,
                        extra: dict[str, Any] | None = None) -> pathlib.Path:
    """Write the Gabor settings as JSON (``{"gabor": {...}, ...extra}``)."""
    path = pathlib.Path(path)
    doc = {"gabor": dataclasses.asdict(gabor_cfg), **(extra or {})}
    path.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return path


def load_feature_config(path: str | pathlib.Path, base: FeatureConfig | None = None) -> FeatureConfig:
    """Read a JSON written by :func:`save_feature_config` into a ``FeatureConfig``.

    Raises:
        ValueError: unreadable JSON, or keys that ``GaborConfig`` does not have (named).
    """
    path = pathlib.Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read Gabor config: {exc}") from exc
    g = doc.get("gabor")
    if not isinstance(g, dict):
        raise ValueError(f"{path}: no 'gabor' object")
    names = {f.name for f in dataclasses.fields(GaborConfig)}
    unknown = sorted(set(g) - names)
    if unknown:
        raise ValueError(f"{path}: unknown GaborConfig keys {unknown}")
    for key, value in list(g.items()):
        if isinstance(value, list):
            g[key] = tuple(value)
    base = base or FeatureConfig()
    return dataclasses.replace(base, gabor=dataclasses.replace(base.gabor, **g))


# --- frames of a dive or a video ------------------------------------------------------------

def _is_dive(path: pathlib.Path) -> bool:
    return path.is_dir()


def read_frames(source: str | pathlib.Path, indices) -> np.ndarray:
    """(N, H, W, 3) uint8 RGB frames ``indices`` of a dive folder or a video file.

    Raises:
        ValueError: a frame the source does not have, or could not decode (named).
    """
    source = pathlib.Path(source)
    wanted = sorted(set(int(i) for i in indices))
    if not wanted:
        return np.zeros((0, 1, 1, 3), np.uint8)
    got: dict[int, np.ndarray] = {}
    if _is_dive(source):
        from .dive import open_dive

        dive = open_dive(source)
        for batch in dive.frames(32, start=wanted[0], stop=wanted[-1] + 1):
            for f, i, ok in zip(batch.frames, batch.index, batch.ok):
                if int(i) in wanted and ok:
                    got[int(i)] = f
    else:
        from .video import VideoReader

        reader = VideoReader(source)
        for i, f in reader.frames(wanted[0], wanted[-1] + 1):
            if i in wanted and f is not None:
                got[i] = f
    missing = [i for i in wanted if i not in got]
    if missing:
        raise ValueError(f"{source}: frames {missing[:8]}{' …' if len(missing) > 8 else ''} "
                         "are labelled but missing or undecodable in the video")
    return np.stack([got[int(i)] for i in indices])


def _dive_labels(source: pathlib.Path, n: int) -> Labels:
    """Exact labels of a synthetic dive: ``n`` visible frames to fit and ``n`` held out (every
    second visible frame from the first / second), plus up to n frames without the fish."""
    from .dive import open_dive
    from .synth import load_truth_masks

    try:
        masks = load_truth_masks(source)
    except FileNotFoundError as exc:
        raise ValueError(f"{source}: no --labels and no truth_masks.npz (a synthetic dive's "
                         "exact labels)") from exc
    visible = np.flatnonzero(masks.reshape(masks.shape[0], -1).any(axis=1))
    if visible.size < 2:
        raise ValueError(f"{source}: fewer than 2 frames show the fish")
    pick = np.sort(np.concatenate([visible[0::2][:n], visible[1::2][:n]]))
    hidden = np.flatnonzero(~masks.reshape(masks.shape[0], -1).any(axis=1))[:n]
    truth = open_dive(source).truth
    pts = None
    if truth is not None and {"x_px", "y_px"} <= set(truth.dtype.names or ()):
        pts = np.stack([truth["x_px"][pick], truth["y_px"][pick]], 1)
    lab = labels_from_masks(masks[pick], pick, f"{source} (truth masks)", pts)
    frames = dict(lab.frames)
    frames.update({int(i): () for i in hidden})
    return Labels(frames, lab.source)


# --- figures ---------------------------------------------------------------------------------

def _tile(images: list[np.ndarray], pad: int = 2) -> np.ndarray:
    h = max(a.shape[0] for a in images)
    cols = [np.pad(a, ((0, h - a.shape[0]), (0, pad))) for a in images]
    return np.concatenate(cols, axis=1)


def _to_u8(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float64)
    lo, hi = float(a.min()), float(a.max())
    return np.zeros(a.shape, np.uint8) if hi - lo < 1e-12 else ((a - lo) / (hi - lo) * 255).astype(np.uint8)


def write_figures(prefix: str | pathlib.Path, frames: np.ndarray, before: FeatureConfig,
                  after: FeatureConfig, backend: str = "jax") -> list[pathlib.Path]:
    """PNGs ``PREFIX_kernels.png`` (top row the preset's bank, bottom row the fit's, scaled
    ×4) and ``PREFIX_response.png`` (per frame: the frame, the normalised response and the
    thresholded mask before, then after)."""
    import cv2

    be = get_backend(backend)
    prefix = pathlib.Path(prefix)
    rows = []
    for cfg in (before, after):
        ks = [cv2.resize(_to_u8(k), None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
              for k in be.gabor_bank(cfg.gabor)]
        rows.append(_tile(ks, 8))
    width = max(r.shape[1] for r in rows)
    kern = np.concatenate([np.pad(r, ((0, 8), (0, width - r.shape[1]))) for r in rows], 0)
    out = [prefix.with_name(prefix.name + "_kernels.png"), prefix.with_name(prefix.name + "_response.png")]
    cv2.imwrite(str(out[0]), kern)
    x = frames.astype(np.float32) / 255.0 if frames.dtype == np.uint8 else frames
    lines = []
    for k in range(min(len(frames), 4)):
        tiles = [_to_u8(x[k].mean(axis=-1) if x.ndim == 4 else x[k])]
        for cfg in (before, after):
            enh, _ = be.preprocess(x[k:k + 1], cfg.preprocess)
            norm, _ = be.gabor_response(enh, cfg.gabor)
            tiles += [_to_u8(norm[0]), ((norm[0] > cfg.projection.threshold) * 255).astype(np.uint8)]
        lines.append(_tile(tiles, 4))
    cv2.imwrite(str(out[1]), np.concatenate([np.pad(a, ((0, 4), (0, 0))) for a in lines], 0))
    return out


# --- the two commands' work (their argument parsing is in fishtrack.cli) ----------------------

def write_label_template(source: str | pathlib.Path, indices, out: str | pathlib.Path
                         ) -> tuple[pathlib.Path, list[pathlib.Path]]:
    """Write frames ``indices`` of a video or dive as PNGs in ``OUT_STEM_frames/`` and a COCO
    template ``out`` listing them (``fishtrack label``). Returns (template, PNG paths).

    Raises:
        ValueError: no or negative indices, or a frame the source lacks (named).
    """
    import cv2

    idx = sorted({int(i) for i in indices})
    if not idx or idx[0] < 0:
        raise ValueError(f"frames {list(indices)}: need frame indices >= 0")
    out = pathlib.Path(out)
    frames = read_frames(source, idx)
    folder = out.with_name(out.stem + "_frames")
    folder.mkdir(parents=True, exist_ok=True)
    names, pngs = {}, []
    for i, f in zip(idx, frames):
        name = f"frame_{i:06d}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        names[i] = f"{folder.name}/{name}"
        pngs.append(folder / name)
    write_coco_template(out, names, (frames.shape[2], frames.shape[1]), str(source))
    return out, pngs


def _fmt(s: dict[str, float]) -> str:
    fa = "" if np.isnan(s["false_alarm"]) else f", false alarms {s['false_alarm']:.0%}"
    pe = "n/a" if np.isnan(s["position_error_px"]) else f"{s['position_error_px']:.1f} px"
    return f"detection {s['detection']:.0%}, position error {pe}{fa}"


def tune_from_labels(source: str | pathlib.Path, out: str | pathlib.Path,
                     labels: str | pathlib.Path | None = None, *, preset: str = "tuned",
                     dive_frames: int = 8, tune: TuneConfig | None = None, backend: str = "jax",
                     figures: str | pathlib.Path | None = None, echo=print) -> dict[str, Any]:
    """``fishtrack tune-gabor``: split the labelled frames, fit, judge on the held-out frames
    by the hard path, write the JSON (the fit only when held-out detection improves, else
    the preset) and the kernel/response PNGs.

    Args:
        source: a dive folder or a video file.
        out: the JSON to write (what ``fishtrack run --gabor-config`` reads).
        labels: a label file (COCO, CVAT, CSV), or None for a synthetic dive's truth masks
            (``dive_frames`` visible frames to fit and as many held out).
        preset: "tuned" or "thesis", the ``FeatureConfig`` to start from.
        tune: ``TuneConfig``. backend: "jax" or "torch".
        figures: prefix of the PNGs (default: ``out`` without its suffix).
        echo: where the report lines go.

    Returns:
        the JSON document's extra fields (``kept``, ``heldout_start``, ``heldout_fitted``, …).

    Raises:
        ValueError: bad labels (named file and line/element), too few labelled frames, a
            video without labels, frames the source lacks.
    """
    source, out = pathlib.Path(source), pathlib.Path(out)
    tune = tune or TuneConfig()
    if labels is not None:
        lab = read_labels(labels)
    elif _is_dive(source):
        lab = _dive_labels(source, int(dive_frames))
    else:
        raise ValueError(f"{source}: a video needs --labels (make them with 'fishtrack label')")
    fit_idx, held_idx = split_labelled(lab, tune.heldout_fraction)
    frames = read_frames(source, fit_idx + held_idx)
    h, w = frames.shape[1], frames.shape[2]
    fit_f, held_f = frames[: len(fit_idx)], frames[len(fit_idx):]
    mask, centre, side, pos, _ = label_arrays(lab, fit_idx, h, w)
    _, _, _, hpos, hbox = label_arrays(lab, held_idx, h, w)
    cfg = FeatureConfig.tuned() if preset == "tuned" else FeatureConfig.thesis()
    echo(f"{len(fit_idx)} frames to fit ({int(pos.sum())} with the fish), {len(held_idx)} held "
         f"out ({int(hpos.sum())} with the fish); backend {backend}")
    bands = band_arrays(lab, fit_idx, h, w)
    res = tune_gabor(fit_f, mask, centre, side, pos, cfg, tune, backend, bands=bands)
    fitted = dataclasses.replace(cfg, gabor=res["gabor"])
    improved, before, after = judge_fit(held_f, hbox, hpos, cfg, fitted, backend)
    g = res["gabor"]
    echo(f"fitted: sigma_x={g.sigma_x:.3f} sigma_y={g.sigma_y:.3f} period={g.period:.3f} "
         f"orientation={g.orientation:.3f} rad phase={g.carrier_phase:.3f} rad; surrogate loss "
         f"{res['initial_loss']:.4f} -> {res['fitted_loss']:.4f} ({res['steps']} steps)")
    echo(f"held-out, {preset} preset: {_fmt(before)}")
    echo(f"held-out, fitted:        {_fmt(after)}")
    extra: dict[str, Any] = {
        "start": preset, "kept": "fitted" if improved else "start",
        "fitted_gabor": dataclasses.asdict(g),
        "loss_start": res["initial_loss"], "loss_fitted": res["fitted_loss"],
        "steps": res["steps"], "heldout_start": before, "heldout_fitted": after,
        "fit_frames": fit_idx, "heldout_frames": held_idx, "source": str(source),
        "labels": str(lab.source), "backend": backend}
    save_feature_config(out, g if improved else cfg.gabor, extra)
    if not improved:
        echo(f"the fitted filter does not detect the fish more often on held-out frames "
             f"({after['detection']:.0%} vs {before['detection']:.0%}): kept the "
             f"'{preset}' preset's Gabor settings")
    prefix = pathlib.Path(figures) if figures is not None else out.with_suffix("")
    figs = write_figures(prefix, held_f if len(held_f) else fit_f, cfg, fitted, backend)
    echo(f"wrote {out}, {figs[0]}, {figs[1]}")
    return extra
