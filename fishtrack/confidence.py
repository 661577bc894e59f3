"""Detection confidence of the two video paths: P(the frame's detection is the fish), issue 12.

Each path's stage-1 output (the dict ``fishtrack.tracker`` builds) carries per-frame cues;
a logistic map turns them into a probability in [0, 1], fitted on a calibration set of
synthetic dives with and without the fish (``python -m benchmarks.calibrate_confidence``,
which also draws the reliability diagram on a disjoint held-out set). A frame whose
confidence is below the path's threshold (``ConfidenceConfig``) is invalid.

Gabor path (thesis ch. 2) cues, from ``FishObservation`` (lines, lengths, ``evidence``):

- ``log_tail_over_body``, and its square: the tail's height against the body line's length
  (a bass's proportions; rock edges give any ratio);
- ``log_width_over_tail``, and its square: the lateral band's width against the tail height;
- ``sin_cross``: |sin| of the angle between the tail and body lines (side-on fish: near 1);
- ``off_centre``: how far along the tail line the body line meets it, |t − ½| (a fish's
  lateral band meets the tail near its middle);
- ``log_fill``: thresholded pixels in the roi over tail height × body length (threshold
  area against the area a fish of those sizes has);
- ``roi_share``: the share of the frame's thresholded pixels inside the roi (one compact
  fish against texture everywhere);
- ``contrast``: mean normalised response in the roi minus in a ring around it;
- ``log_size``: the body line's length over the frame width.

SIFT path (thesis ch. 3) cues, from ``track_sift``'s columns: the tracker's own confidence
(inliers and appearance correlation, :class:`fishtrack.sift_tracker.SiftTracker`),
log(1 + inliers), inliers over matches, log(1 + matches), and whether the tracker calls the
fish lost.

A frame that the path already marks invalid gets confidence 0. Everything is vectorised
numpy over frames (stage 2 of the tracker; no backend is imported).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .core.config.features import ConfidenceConfig

__all__ = [
    "GABOR_CUES", "SIFT_CUES", "gabor_cues", "sift_cues", "logistic", "gabor_confidence",
    "sift_confidence", "fit_logistic", "reliability_table", "confidence_pixel_sd",
]

GABOR_CUES = ("log_tail_over_body", "log_tail_over_body_sq", "log_width_over_tail",
              "log_width_over_tail_sq", "sin_cross", "off_centre", "log_fill", "roi_share",
              "contrast", "log_size")
SIFT_CUES = ("tracker_confidence", "log_inliers", "inlier_ratio", "log_matches", "lost")

_TINY = 1e-6


def _safe_log(x: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(np.nan_to_num(x, nan=_TINY, posinf=1e6), _TINY))


def gabor_cues(obs: Mapping[str, np.ndarray], frame_width: int) -> np.ndarray:
    """(N, len(GABOR_CUES)) float64 cues of the Gabor path's stage-1 output (finite).

    Args:
        obs: the ``FishObservation`` fields as numpy arrays with leading axis N
            (``tail_line``, ``body_line``, ``intersection_xy``, ``tail_span_px``,
            ``body_width_px``, ``evidence``).
        frame_width: image width in pixels (for the size cue).
    """
    tail = np.asarray(obs["tail_line"], np.float64)       # (N, 2, 2) top, bottom
    body = np.asarray(obs["body_line"], np.float64)       # (N, 2, 2) tail side, head side
    inter = np.asarray(obs["intersection_xy"], np.float64)
    span = np.asarray(obs["tail_span_px"], np.float64)
    width = np.asarray(obs["body_width_px"], np.float64)
    ev = np.asarray(obs["evidence"], np.float64)
    body_len = np.linalg.norm(body[:, 1] - inter, axis=1)
    r1 = _safe_log(span / np.maximum(body_len, _TINY))
    r2 = _safe_log(width / np.maximum(span, _TINY))
    tv = tail[:, 1] - tail[:, 0]
    bv = body[:, 1] - body[:, 0]
    cross = np.abs(tv[:, 0] * bv[:, 1] - tv[:, 1] * bv[:, 0])
    norms = np.linalg.norm(tv, axis=1) * np.linalg.norm(bv, axis=1)
    sin_cross = np.where(norms > _TINY, cross / np.maximum(norms, _TINY), 0.0)
    dy = tail[:, 1, 1] - tail[:, 0, 1]
    t = np.where(np.abs(dy) > _TINY, (inter[:, 1] - tail[:, 0, 1]) / np.where(
        np.abs(dy) > _TINY, dy, 1.0), 0.0)
    off_centre = np.minimum(np.abs(t - 0.5), 2.0)
    fill = _safe_log(ev[:, 0] / np.maximum(span * body_len, 1.0))
    share = ev[:, 0] / np.maximum(ev[:, 1], 1.0)
    contrast = ev[:, 2] - ev[:, 3]
    size = _safe_log(body_len / float(frame_width))
    cues = np.stack([r1, r1 * r1, r2, r2 * r2, sin_cross, off_centre, fill, share, contrast,
                     size], axis=1)
    return np.nan_to_num(cues, nan=0.0, posinf=0.0, neginf=0.0)


def sift_cues(cols: Mapping[str, np.ndarray]) -> np.ndarray:
    """(N, len(SIFT_CUES)) float64 cues from ``track_sift``'s columns (finite)."""
    n = len(np.asarray(cols["valid"]))

    def col(name: str, fill: float) -> np.ndarray:
        a = cols.get(name)
        return np.full(n, fill) if a is None else np.nan_to_num(
            np.asarray(a, np.float64), nan=fill)

    conf = np.clip(col("confidence", 0.0), 0.0, 1.0)
    inl = np.maximum(col("n_inliers", 0.0), 0.0)
    mat = np.maximum(col("n_matches", 0.0), 0.0)
    lost = col("lost", 0.0)
    return np.stack([conf, np.log1p(inl), inl / np.maximum(mat, 1.0), np.log1p(mat), lost],
                    axis=1)


def logistic(cues: np.ndarray, weights, bias: float) -> np.ndarray:
    """σ(cues · weights + bias), (N,) in [0, 1]."""
    w = np.asarray(weights, np.float64)
    if cues.shape[1] != w.shape[0]:
        raise ValueError(f"logistic: {cues.shape[1]} cues but {w.shape[0]} weights")
    z = np.clip(cues @ w + float(bias), -40.0, 40.0)
    return 1.0 / (1.0 + np.exp(-z))


def gabor_confidence(obs: Mapping[str, np.ndarray], frame_width: int,
                     config: ConfidenceConfig | None = None) -> np.ndarray:
    """P(the Gabor path's detection is on the fish) per frame; 0 where ``obs["valid"]`` is False."""
    cfg = config or ConfidenceConfig()
    p = logistic(gabor_cues(obs, frame_width), cfg.gabor_weights, cfg.gabor_bias)
    return np.where(np.asarray(obs["valid"], bool), p, 0.0)


def sift_confidence(cols: Mapping[str, np.ndarray],
                    config: ConfidenceConfig | None = None) -> np.ndarray:
    """P(the SIFT track's box is on the fish) per frame; 0 where ``cols["valid"]`` is False."""
    cfg = config or ConfidenceConfig()
    p = logistic(sift_cues(cols), cfg.sift_weights, cfg.sift_bias)
    return np.where(np.asarray(cols["valid"], bool), p, 0.0)


def fit_logistic(cues: np.ndarray, labels: np.ndarray, l2: float = 1e-2,
                 iters: int = 50) -> tuple[np.ndarray, float]:
    """Ridge-penalised logistic regression by Newton's method (IRLS) in float64.

    The cues are standardised for the fit and the result folded back, so the returned
    (weights, bias) apply to the raw cues. ``l2`` penalises the standardised weights (not
    the bias).
    """
    x = np.asarray(cues, np.float64)
    y = np.asarray(labels, np.float64)
    if x.ndim != 2 or len(x) != len(y) or len(y) == 0:
        raise ValueError(f"fit_logistic: cues {x.shape} and labels {y.shape} do not match")
    mu = x.mean(axis=0)
    sd = x.std(axis=0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    z = np.concatenate([(x - mu) / sd, np.ones((len(x), 1))], axis=1)
    beta = np.zeros(z.shape[1])
    pen = np.full(z.shape[1], float(l2) * len(y))
    pen[-1] = 0.0
    for _ in range(int(iters)):
        p = 1.0 / (1.0 + np.exp(-np.clip(z @ beta, -40, 40)))
        g = z.T @ (p - y) + pen * beta
        hess = (z * (p * (1 - p))[:, None]).T @ z + np.diag(pen) + 1e-9 * np.eye(len(beta))
        step = np.linalg.solve(hess, g)
        beta -= step
        if np.max(np.abs(step)) < 1e-8:
            break
    w = beta[:-1] / sd
    b = beta[-1] - float(np.sum(beta[:-1] * mu / sd))
    return w, b


def reliability_table(prob: np.ndarray, labels: np.ndarray, n_bins: int = 10) -> dict:
    """Reliability diagram numbers: per equal-width bin of predicted probability, the count,
    mean prediction and observed frequency; plus the expected calibration error (ECE,
    count-weighted |observed − predicted|) and the Brier score."""
    p = np.asarray(prob, np.float64)
    y = np.asarray(labels, np.float64)
    edges = np.linspace(0.0, 1.0, int(n_bins) + 1)
    idx = np.clip(np.digitize(p, edges[1:-1]), 0, n_bins - 1)
    count = np.bincount(idx, minlength=n_bins)
    mean_p = np.bincount(idx, weights=p, minlength=n_bins) / np.maximum(count, 1)
    freq = np.bincount(idx, weights=y, minlength=n_bins) / np.maximum(count, 1)
    ece = float(np.sum(count * np.abs(freq - mean_p)) / max(len(p), 1))
    return {"edges": edges.tolist(), "count": count.tolist(), "mean_predicted": mean_p.tolist(),
            "observed": freq.tolist(), "ece": ece,
            "brier": float(np.mean((p - y) ** 2)) if len(p) else float("nan"), "n": int(len(p))}


def confidence_pixel_sd(fusion_config, confidence) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame pixel sds (σ_u, σ_v) of the video rows: σ · c^(−γ) with c the frame's
    detection confidence and γ = ``FusionConfig.video_confidence_noise_exponent`` (0: the
    config's sds on every frame). c is clipped to [0.01, 1] (a frame below the path's
    threshold is invalid anyway; the clip only keeps the sd finite); NaN counts as 0.01.

    Returns two (F,) float64 arrays, as ``build_stream(pixel_sd=...)`` takes them.
    """
    c = np.asarray(confidence, np.float64).reshape(-1)
    c = np.clip(np.where(np.isfinite(c), c, 0.0), 0.01, 1.0)
    factor = c ** (-float(fusion_config.video_confidence_noise_exponent))
    return fusion_config.pixel_sd_u_px * factor, fusion_config.pixel_sd_v_px * factor
