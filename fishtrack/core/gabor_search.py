"""The Gabor fit's search space, shared by both backends' ``gabor_fit`` (issue 15).

Pure Python/numpy, no array library: the (lo, hi) bounds of σx, σy and the period T for a
kernel size, the unconstrained coordinates θ = (z_σx, z_σy, z_T, φ, ψ) a config maps to (a
logistic map inside the bounds; the orientation φ and the carrier phase ψ free, wrapped when
a config is made of θ), and the multi-start grid over
orientation × period the fit begins from (the loss is periodic in φ and multi-modal).
The backends turn θ back into physical parameters with their own differentiable ops.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .config.features import GaborConfig
from .config.tuning import TuneConfig

__all__ = ["bounds", "theta_from_gabor", "starts", "screen_candidates", "wrap_phase", "N_THETA"]

#: θ's length: z_σx, z_σy, z_T, φ, ψ.
N_THETA = 5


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


def wrap_phase(psi: float) -> float:
    """ψ wrapped into [−π, π) (the carrier is 2π-periodic in ψ)."""
    return float((psi + math.pi) % (2.0 * math.pi) - math.pi)


def theta_from_gabor(gabor_cfg: GaborConfig, tune: TuneConfig) -> np.ndarray:
    """θ = (z_σx, z_σy, z_T, φ, ψ) of a config (values outside the bounds are clipped in)."""
    b = bounds(gabor_cfg, tune)
    return np.array([_logit(gabor_cfg.sigma_x, *b["sigma_x"]),
                     _logit(gabor_cfg.sigma_y, *b["sigma_y"]),
                     _logit(gabor_cfg.period, *b["period"]), gabor_cfg.orientation,
                     gabor_cfg.carrier_phase], np.float64)


def starts(gabor_cfg: GaborConfig, tune: TuneConfig) -> np.ndarray:
    """(S, 5) starting θ: orientations over one bank spacing × the period factors (σ and the
    phase ψ as the preset's)."""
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


def screen_candidates(gabor_cfg: GaborConfig, tune: TuneConfig) -> np.ndarray:
    """(S', 5) θ the fit's screen scores: the starts without those equal to the preset, then
    the preset itself, last (its loss is the fit's ``initial_loss``)."""
    preset = theta_from_gabor(gabor_cfg, tune)
    grid = starts(gabor_cfg, tune)
    keep = ~np.all(np.isclose(grid, preset[None], rtol=0.0, atol=1e-9), axis=1)
    return np.concatenate([grid[keep], preset[None]])
