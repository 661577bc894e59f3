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

import argparse
import dataclasses
import json
import math
import pathlib
from typing import Any

import numpy as np

from .core.config.features import FeatureConfig, GaborConfig


#: Search bounds (px) for σx, σy and the period T. Unbounded, the Fisher criterion on a
#: fish silhouette drifts towards huge blurs (σy ≫ the 31-px kernel) that fill the
#: silhouette but erase the stripes the projection search needs; the bounds keep the filter
#: a stripe detector that fits its kernel.
BOUNDS = {"sigma_x": (0.5, 4.0), "sigma_y": (1.0, 10.0), "period": (3.0, 24.0)}


def _to_unbounded(value: float, name: str) -> float:
    lo, hi = BOUNDS[name]
    if not lo < value < hi:
        raise ValueError(f"tune_gabor: starting {name}={value} lies outside the search bounds "
                         f"{BOUNDS[name]}")
    u = (value - lo) / (hi - lo)
    return math.log(u / (1.0 - u))


def _to_bounded(z, name: str):
    import jax

    lo, hi = BOUNDS[name]
    return lo + (hi - lo) * jax.nn.sigmoid(z)


def _fisher_loss(z_sx, z_sy, z_t, phi, enhanced, masks, gabor_cfg):
    import jax.numpy as jnp

    return _fisher_loss_params(jnp.log(_to_bounded(z_sx, "sigma_x")),
                               jnp.log(_to_bounded(z_sy, "sigma_y")),
                               jnp.log(_to_bounded(z_t, "period")), phi, enhanced, masks, gabor_cfg)


def _fisher_loss_params(log_sx, log_sy, log_t, phi, enhanced, masks, gabor_cfg):
    import jax.numpy as jnp

    from fishtrack_jax import gabor

    # A bank keeps its layout: every filter's σ scale together, the periods scale by the
    # fitted factor, and the orientations rotate together with φ (φ + kπ/n, GaborConfig).
    base = gabor.params_from_config(gabor_cfg)
    params = gabor.GaborParams(
        sigma_x=jnp.exp(log_sx) * base.sigma_x / gabor_cfg.sigma_x,
        sigma_y=jnp.exp(log_sy) * base.sigma_y / gabor_cfg.sigma_y,
        period=jnp.exp(log_t) * base.period / gabor_cfg.period,
        orientation=base.orientation + (phi - gabor_cfg.orientation))
    resp = gabor.gabor_filter(enhanced, gabor_cfg, params)
    norm, _ = gabor.normalize_response(resp)
    m = masks.astype(norm.dtype)
    n_in = jnp.maximum(m.sum(), 1.0)
    n_out = jnp.maximum((1.0 - m).sum(), 1.0)
    mu_in = (norm * m).sum() / n_in
    mu_out = (norm * (1.0 - m)).sum() / n_out
    var_in = (((norm - mu_in) ** 2) * m).sum() / n_in
    var_out = (((norm - mu_out) ** 2) * (1.0 - m)).sum() / n_out
    fisher = (mu_in - mu_out) ** 2 / (var_in + var_out + 1e-8)
    return -jnp.log(fisher + 1e-12)


def fisher_score(enhanced, masks, gabor_cfg: GaborConfig) -> float:
    """The Fisher criterion J of one Gabor configuration on pre-processed frames."""
    import jax.numpy as jnp

    loss = _fisher_loss_params(jnp.log(gabor_cfg.sigma_x), jnp.log(gabor_cfg.sigma_y),
                        jnp.log(gabor_cfg.period), jnp.asarray(gabor_cfg.orientation),
                        jnp.asarray(enhanced), jnp.asarray(masks), gabor_cfg)
    return float(np.exp(-float(loss)))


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
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from fishtrack_jax import preprocess

    cfg = config or FeatureConfig.tuned()
    frames = np.asarray(frames)
    masks = np.asarray(masks, bool)
    if frames.shape[:3] != masks.shape:
        raise ValueError(f"tune_gabor: frames {frames.shape} and masks {masks.shape} disagree")
    if not masks.any():
        raise ValueError("tune_gabor: the masks contain no fish pixel")
    x = frames.astype(np.float32) / 255.0 if frames.dtype == np.uint8 else frames.astype(np.float32)
    enhanced, _ = preprocess.preprocess(jnp.asarray(x), cfg.preprocess)
    m = jnp.asarray(masks)
    g = cfg.gabor

    def loss(theta, _args):
        return _fisher_loss(theta[0], theta[1], theta[2], theta[3], enhanced, m, g)

    theta0 = jnp.array([_to_unbounded(g.sigma_x, "sigma_x"), _to_unbounded(g.sigma_y, "sigma_y"),
                        _to_unbounded(g.period, "period"),
                        g.orientation], jnp.float32)
    solver = optx.BFGS(rtol=rtol, atol=atol)
    sol = optx.minimise(jax.jit(loss), solver, theta0, max_steps=max_steps, throw=False)
    th = np.asarray(sol.value, np.float64)
    if not np.all(np.isfinite(th)):
        th = np.asarray(theta0, np.float64)
    sx, sy, t = (float(_to_bounded(th[i], n)) for i, n in enumerate(("sigma_x", "sigma_y", "period")))
    t_scale = t / g.period
    fitted = dataclasses.replace(g, sigma_x=sx, sigma_y=sy, period=t,
                                 periods=tuple(float(t * t_scale) for t in g.periods),
                                 orientation=float(math.remainder(th[3], math.pi)))
    return {
        "gabor": fitted,
        "initial_score": float(np.exp(-float(loss(theta0, None)))),
        "fitted_score": float(np.exp(-float(loss(jnp.asarray(th, jnp.float32), None)))),
        "steps": int(sol.stats.get("num_steps", -1)),
        "result": str(sol.result),
    }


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


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune-gabor", help="fit the Gabor parameters to a dive's fish masks",
                       description="Fit σx, σy, period and orientation of the Gabor stage by "
                                   "gradient (optimistix BFGS) so that its normalised response "
                                   "best separates fish from background on a synthetic dive "
                                   "(truth_masks.npz); writes JSON for 'fishtrack run "
                                   "--gabor-config'.")
    p.add_argument("dive", type=pathlib.Path, help="a dive folder with truth_masks.npz")
    p.add_argument("--out", type=pathlib.Path, required=True, help="output JSON")
    p.add_argument("--frames", type=int, default=16, help="frames to fit on (default 16)")
    p.add_argument("--max-steps", type=int, default=60)
    p.add_argument("--features", choices=("tuned", "thesis"), default="tuned",
                   help="the preset to start from (default: tuned, the tracker's default)")
    p.set_defaults(func=run)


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
    from fishtrack_jax import features

    obs = features.extract_features(frames, config)
    xy = np.asarray(obs.position_xy, np.float64)
    err = np.hypot(xy[:, 0] - truth_rows["x_px"], xy[:, 1] - truth_rows["y_px"])
    hit = np.asarray(obs.valid) & (err <= 0.10 * truth_rows["length_px"])
    return float(hit.mean())


def run(args: argparse.Namespace) -> int:
    import dataclasses as dc

    from .dive import open_dive
    from .synth import load_truth_masks

    dive = open_dive(args.dive)
    try:
        masks = load_truth_masks(args.dive)
    except FileNotFoundError as exc:
        raise ValueError(f"{args.dive}: no truth_masks.npz (tune-gabor needs fish masks)") from exc
    train_f, train_m, _ = _sample_frames(dive, args.frames, masks, 0)
    test_f, test_m, test_idx = _sample_frames(dive, args.frames, masks, 1)
    cfg = FeatureConfig.tuned() if args.features == "tuned" else FeatureConfig.thesis()
    res = tune_gabor(train_f, train_m, cfg, max_steps=args.max_steps)
    import jax.numpy as jnp

    from fishtrack_jax import preprocess

    enh, _ = preprocess.preprocess(jnp.asarray(test_f.astype(np.float32) / 255.0), cfg.preprocess)
    held_initial = fisher_score(enh, test_m, cfg.gabor)
    held_fitted = fisher_score(enh, test_m, res["gabor"])
    # The Fisher criterion is a proxy; what matters is the whole path finding the fish. Keep
    # the fitted filter only if it does at least as well on held-out frames.
    extra: dict[str, Any] = {
        "start": args.features, "fisher_train_start": res["initial_score"],
        "fisher_train_fitted": res["fitted_score"], "fisher_heldout_start": held_initial,
        "fisher_heldout_fitted": held_fitted, "steps": res["steps"], "result": res["result"],
        "dive": str(args.dive)}
    g = res["gabor"]
    kept = g
    if dive.truth is not None:
        rows = dive.truth[test_idx]
        det0 = heldout_detection(test_f, rows, cfg)
        det1 = heldout_detection(test_f, rows, dc.replace(cfg, gabor=g))
        extra.update(heldout_detection_start=det0, heldout_detection_fitted=det1)
        if det1 < det0:
            kept = cfg.gabor
        print(f"held-out detection within 10% of length: {args.features} {det0:.1%} -> "
              f"fitted {det1:.1%}")
    extra["kept"] = "fitted" if kept is g else "start"
    save_feature_config(args.out, kept, extra)
    print(f"fitted: sigma_x={g.sigma_x:.3f} sigma_y={g.sigma_y:.3f} period={g.period:.3f} "
          f"orientation={g.orientation:.3f} rad ({res['steps']} steps)")
    print(f"Fisher separation, held-out frames: {args.features} {held_initial:.4f} -> fitted "
          f"{held_fitted:.4f}")
    if kept is not g:
        print(f"the fitted filter finds the fish less often than the '{args.features}' preset on "
              "held-out frames: kept the preset's Gabor settings")
    print(f"wrote {args.out}")
    return 0
