"""``fishtrack tune-gabor``: fit the Gabor filter's σx, σy, period and orientation by gradient.

The thesis picked σx = 1, σy = 4, T = 8 px, φ = π/3 by eye (§2.3, Fig. 2.8). Here the four
float parameters are fitted to a dive with fish masks (a synthetic dive's
``truth_masks.npz``, or any (N, H, W) masks) by maximising how well the normalised Gabor
response separates fish pixels from background — the Fisher criterion

    J = (μ_fish − μ_background)² / (σ²_fish + σ²_background)

of the normalised response after the §2.2 pre-processing, taken through the jit-compiled
filter bank. Positive parameters are optimised in log space; the orientation freely. The
optimiser is optimistix's BFGS. The result is written as JSON that ``fishtrack run
--gabor-config`` reads; the thesis values and the fitted ones are scored on held-out frames.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import numpy as np

from .backends import get as get_backend
from .core.config.features import FeatureConfig, GaborConfig


def _fisher(norm: np.ndarray, masks: np.ndarray) -> float:
    """J = (μ_fish − μ_background)² / (σ²_fish + σ²_background) of normalised responses."""
    m = np.asarray(masks, bool)
    norm = np.asarray(norm, np.float64)
    n_in = max(int(m.sum()), 1)
    n_out = max(int((~m).sum()), 1)
    mu_in = float(norm[m].sum()) / n_in
    mu_out = float(norm[~m].sum()) / n_out
    var_in = float(((norm[m] - mu_in) ** 2).sum()) / n_in
    var_out = float(((norm[~m] - mu_out) ** 2).sum()) / n_out
    return (mu_in - mu_out) ** 2 / (var_in + var_out + 1e-8)


def fisher_score(enhanced, masks, gabor_cfg: GaborConfig, backend: str = "jax") -> float:
    """The Fisher criterion J of one Gabor configuration on pre-processed frames.

    Args:
        enhanced: (N, H, W) pre-processed frames (``backends.get(...).preprocess``).
        masks: (N, H, W) bool, True on fish pixels.
        gabor_cfg: the Gabor stage to score.
        backend: "jax" or "torch" for the filter bank.
    """
    norm, _ = get_backend(backend).gabor_response(np.asarray(enhanced, np.float32), gabor_cfg)
    return _fisher(norm, masks)


def tune_gabor(frames: np.ndarray, masks: np.ndarray, config: FeatureConfig | None = None, *,
               max_steps: int = 60, rtol: float = 1e-4, atol: float = 1e-5) -> dict[str, Any]:
    """Fit σx, σy, T and φ of the (single-filter or bank) Gabor stage to fish masks.

    Args:
        frames: (N, H, W, 3) uint8 RGB or (N, H, W) float frames.
        masks: (N, H, W) bool, True on fish pixels.
        config: the starting ``FeatureConfig`` (``FeatureConfig.tuned()`` when None, the
            tracker's default); its static settings (kernel size, bank layout, polarity) are
            kept. A bank's filters keep their layout: σ and periods scale together and the
            orientations rotate together.
        max_steps, rtol, atol: BFGS settings.

    Returns:
        dict with ``gabor`` (the fitted ``GaborConfig``), ``initial_score`` and
        ``fitted_score`` (Fisher J on these frames), ``steps`` and ``result`` (optimistix's
        status as text).

    Raises:
        ValueError: shapes that disagree, or masks with no fish pixel.
    """
    cfg = config or FeatureConfig.tuned()
    frames = np.asarray(frames)
    masks = np.asarray(masks, bool)
    if frames.shape[:3] != masks.shape:
        raise ValueError(f"tune_gabor: frames {frames.shape} and masks {masks.shape} disagree")
    if not masks.any():
        raise ValueError("tune_gabor: the masks contain no fish pixel")
    x = frames.astype(np.float32) / 255.0 if frames.dtype == np.uint8 else frames.astype(np.float32)
    # The fit needs gradients through the filter bank: a JAX-only entry point of the backend.
    jax_backend = get_backend("jax")
    enhanced, _ = jax_backend.preprocess(x, cfg.preprocess)
    return jax_backend.fit_gabor(enhanced, masks, cfg.gabor, max_steps=max_steps, rtol=rtol,
                                 atol=atol)


def save_feature_config(path: str | pathlib.Path, gabor_cfg: GaborConfig,
                        extra: dict[str, Any] | None = None) -> pathlib.Path:
    """Write the Gabor settings as JSON (``{"gabor": {...}, ...extra}``)."""
    path = pathlib.Path(path)
    doc = {"gabor": dataclasses.asdict(gabor_cfg), **(extra or {})}
    path.write_text(json.dumps(doc, indent=2) + "\n")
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


def _sample_frames(dive, n: int, masks: np.ndarray, offset: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    visible = np.flatnonzero(masks.reshape(masks.shape[0], -1).any(axis=1))
    if visible.size == 0:
        raise ValueError(f"{dive.path}: no frame shows the fish")
    pick = visible[offset::2][:n] if visible.size > 2 * n else visible[offset::2]
    frames = []
    wanted = set(int(i) for i in pick)
    for batch in dive.frames(32):
        for f, i in zip(batch.frames, batch.index):
            if int(i) in wanted:
                frames.append(f)
    return np.stack(frames), masks[pick], pick


def heldout_detection(frames: np.ndarray, truth_rows: np.ndarray, config: FeatureConfig) -> float:
    """Fraction of frames where the whole feature path puts the fish within 10 % of its
    length of the truth (the issue's acceptance measure), with ``config``."""
    obs = get_backend("jax").extract_features(frames, config)
    xy = np.asarray(obs.position_xy, np.float64)
    err = np.hypot(xy[:, 0] - truth_rows["x_px"], xy[:, 1] - truth_rows["y_px"])
    hit = obs.valid & (err <= 0.10 * truth_rows["length_px"])
    return float(hit.mean())
