"""The Gabor fit's search space, shared by both backends' ``gabor_fit`` (issue 15).

Pure Python/numpy, no array library: the (lo, hi) bounds of σx, σy and the period T for a
kernel size, the unconstrained coordinates θ = (z_σx, z_σy, z_T, φ) a config maps to (a
logistic map inside the bounds; the orientation free), and the multi-start grid over
orientation × period the fit begins from (the loss is periodic in φ and multi-modal).
The backends turn θ back into physical parameters with their own differentiable ops.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .config.features import GaborConfig
from .config.tuning import TuneConfig

__all__ = ["bounds", "theta_from_gabor", "starts"]


def bounds(gabor_cfg: GaborConfig, tune: TuneConfig) -> dict[str, tuple[float, float]]:
    """The (lo, hi) search bounds of σx, σy and T for this kernel size."""
    k = float(gabor_cfg.ksize)
    s_hi = k * tune.sigma_max_fraction
    return {"sigma_x": (tune.sigma_min, s_hi), "sigma_y": (tune.sigma_min, s_hi),
            "period": (tune.period_min, k * tune.period_max_fraction)}


def _logit(v: float, lo: float, hi: float) -> float:
    u = (min(max(v, lo), hi) - lo) / (hi - lo)
    u = min(max(u, 1e-4), 1.0 - 1e-4)  # a preset on a bound starts just inside it
    return math.log(u / (1.0 - u))


def theta_from_gabor(gabor_cfg: GaborConfig, tune: TuneConfig) -> np.ndarray:
    """θ = (z_σx, z_σy, z_T, φ) of a config (values outside the bounds are clipped in)."""
    b = bounds(gabor_cfg, tune)
    return np.array([_logit(gabor_cfg.sigma_x, *b["sigma_x"]),
                     _logit(gabor_cfg.sigma_y, *b["sigma_y"]),
                     _logit(gabor_cfg.period, *b["period"]), gabor_cfg.orientation], np.float64)


def starts(gabor_cfg: GaborConfig, tune: TuneConfig) -> np.ndarray:
    """(S, 4) starting θ: orientations over one bank spacing × the period factors."""
    spacing = math.pi / int(gabor_cfg.n_orientations)
    lo, hi = bounds(gabor_cfg, tune)["period"]
    out = []
    for f in tune.period_factors:
        t = min(max(gabor_cfg.period * f, lo * 1.01), hi * 0.99)
        for k in range(int(tune.orientation_starts)):
            phi = gabor_cfg.orientation + k * spacing / int(tune.orientation_starts)
            out.append(theta_from_gabor(dataclasses.replace(gabor_cfg, period=t,
                                                            orientation=phi), tune))
    return np.stack(out)
