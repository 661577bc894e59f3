"""Gradient fit of the Gabor stage to labels in PyTorch: twin of :mod:`fishtrack_jax.gabor_fit`.

The same soft mirror of the feature path and the same loss (see the JAX module's docstring),
with ``torch.optim.LBFGS`` (strong-Wolfe line search) in place of optimistix BFGS: the same
reparametrisation θ = (z_σx, z_σy, z_T, φ, ψ), screen of the starts, annealed temperatures
and selection of the best start (the refined starts one after another: LBFGS has no batch).
Images (B, H, W) as at the seam (the channel axis is added here).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from fishtrack.core.config.features import FeatureConfig, GaborConfig
from fishtrack.core.config.tuning import TuneConfig
# The search space (bounds, θ of a config, the start grid) is array-library free: one home.
from fishtrack.core.gabor_search import (bounds, screen_candidates, starts,
                                         theta_from_gabor, wrap_phase)

from . import gabor

__all__ = ["bounds", "theta_from_gabor", "gabor_from_theta", "bank_params", "soft_path",
           "surrogate_loss", "loss_and_grad", "starts", "fit_gabor"]


def _physical(theta: torch.Tensor, gabor_cfg: GaborConfig, tune: TuneConfig):
    b = bounds(gabor_cfg, tune)

    def squash(z, name):
        lo, hi = b[name]
        return lo + (hi - lo) * torch.sigmoid(z)

    return (squash(theta[0], "sigma_x"), squash(theta[1], "sigma_y"),
            squash(theta[2], "period"), theta[3], theta[4])


def gabor_from_theta(theta, gabor_cfg: GaborConfig, tune: TuneConfig) -> GaborConfig:
    """The ``GaborConfig`` θ stands for: the bank layout of ``gabor_cfg``, φ and ψ wrapped."""
    th = torch.as_tensor(np.asarray(theta, np.float64))
    sx, sy, t, phi, psi = (float(v) for v in _physical(th, gabor_cfg, tune))
    scale = t / gabor_cfg.period
    spacing = math.pi / int(gabor_cfg.n_orientations)
    return dataclasses.replace(gabor_cfg, sigma_x=sx, sigma_y=sy, period=t,
                               periods=tuple(float(p * scale) for p in gabor_cfg.periods),
                               orientation=float(phi % spacing), carrier_phase=wrap_phase(psi))


def bank_params(theta: torch.Tensor, gabor_cfg: GaborConfig, tune: TuneConfig) -> gabor.GaborParams:
    """(K,) bank parameters of θ (σ and ψ shared, periods scaled, orientations rotated), with grad."""
    sx, sy, t, phi, psi = _physical(theta, gabor_cfg, tune)
    base = gabor.params_from_config(gabor_cfg)
    one = torch.ones_like(base.period)
    return gabor.GaborParams(sigma_x=sx * one, sigma_y=sy * one,
                             period=base.period * (t / gabor_cfg.period),
                             orientation=base.orientation + (phi - gabor_cfg.orientation),
                             phase=psi * one)


def _bank(params: gabor.GaborParams, ksize: int, zero_mean: bool) -> torch.Tensor:
    # gabor.gabor_bank re-wraps its inputs as tensors; stacking per-filter kernels of the
    # traced parameters keeps the autograd graph.
    return torch.stack([gabor.gabor_kernel(sx, sy, t, p, ksize=ksize, zero_mean=zero_mean,
                                           phase=psi)
                        for sx, sy, t, p, psi in zip(params.sigma_x, params.sigma_y,
                                                     params.period, params.orientation,
                                                     params.phase)])


def soft_path(theta: torch.Tensor, enhanced: torch.Tensor, feature_cfg: FeatureConfig,
              tune: TuneConfig, temperature: float):
    """The soft mirror of the feature path: (S, M, position (B, 2), found (B,), band box R)."""
    g, pc = feature_cfg.gabor, feature_cfg.projection
    kernels = _bank(bank_params(theta, g, tune), g.ksize, g.zero_mean)
    x = 1.0 - enhanced if g.polarity < 0 else enhanced
    resp = gabor.filter2d(x[:, None], kernels, border="reflect").amax(dim=1, keepdim=True)
    norm, _ = gabor.normalize_response(resp)
    s = torch.sigmoid((norm[:, 0] - pc.threshold) / temperature)
    tc = tune.count_temperature
    hv = s.sum(dim=2)
    r = torch.sigmoid((hv - pc.tail_width_a) / tc)
    hh = (s * r[:, :, None]).sum(dim=1)
    c = torch.sigmoid((hh - pc.body_min_count) / tc)
    m = s * r[:, :, None] * c[:, None, :]
    h, w = s.shape[1], s.shape[2]
    ys = torch.arange(h, dtype=s.dtype)[None, :, None]
    xs = torch.arange(w, dtype=s.dtype)[None, None, :]
    mass = m.sum(dim=(1, 2)) + tune.mass_eps
    pos = torch.stack([(m * xs).sum(dim=(1, 2)) / mass, (m * ys).sum(dim=(1, 2)) / mass], 1)
    n_rows = r.sum(dim=1)
    tr = tune.rows_temperature
    found = (torch.sigmoid((n_rows - pc.min_tail_rows) / tr)
             * torch.sigmoid((pc.max_tail_fraction * h - n_rows) / tr))
    return s, m, pos, found, r[:, :, None] * c[:, None, :]


def surrogate_loss(theta: torch.Tensor, enhanced, label_mask, centre, scale, positive,
                   feature_cfg: FeatureConfig, tune: TuneConfig, temperature: float) -> torch.Tensor:
    """The scalar loss of θ against the labels (twin of the JAX ``surrogate_loss``)."""
    _, m, pos, found, region = soft_path(theta, enhanced, feature_cfg, tune, temperature)
    lm = label_mask.to(m.dtype)
    inter = (region * lm).sum(dim=(1, 2))
    union = region.sum(dim=(1, 2)) + lm.sum(dim=(1, 2)) - inter + tune.mass_eps
    iou = inter / union
    precision = (m * lm).sum(dim=(1, 2)) / (m.sum(dim=(1, 2)) + tune.mass_eps)
    err2 = ((pos - centre) ** 2).sum(dim=1) / scale.clamp(min=1.0) ** 2
    pf = positive.to(m.dtype)
    n_pos = pf.sum().clamp(min=1.0)
    fit = (pf * (tune.weight_iou * (1.0 - iou) + tune.weight_precision * (1.0 - precision)
                 + tune.weight_position * err2)).sum() / n_pos
    det = ((found - pf) ** 2).mean()
    return fit + tune.weight_detection * det


def _tensors(enhanced, label_mask, centre, scale, positive):
    f = lambda a: torch.from_numpy(np.array(a, np.float32))  # a writable copy  # noqa: E731
    return f(enhanced), f(label_mask), f(centre), f(scale), f(positive)


def loss_and_grad(theta, enhanced, label_mask, centre, scale, positive,
                  feature_cfg: FeatureConfig, tune: TuneConfig, temperature: float):
    """(loss, dloss/dθ) as numpy (parity tests, the seam's ``surrogate_loss``)."""
    th = torch.tensor(np.asarray(theta, np.float32), requires_grad=True)
    loss = surrogate_loss(th, *_tensors(enhanced, label_mask, centre, scale, positive),
                          feature_cfg, tune, float(temperature))
    (g,) = torch.autograd.grad(loss, th)
    return float(loss.detach()), g.numpy()


def fit_gabor(enhanced, label_mask, centre, scale, positive, feature_cfg: FeatureConfig,
              tune: TuneConfig | None = None) -> dict[str, Any]:
    """Fit σx, σy, T and φ of ``feature_cfg.gabor`` to labelled frames (LBFGS); the JAX
    twin's arguments and result."""
    tune = tune or TuneConfig()
    data = _tensors(enhanced, label_mask, centre, scale, positive)
    temps = [float(t) for t in tune.temperatures]

    def value(th, t):
        with torch.no_grad():
            return float(surrogate_loss(th, *data, feature_cfg, tune, t))

    th_preset = torch.tensor(theta_from_gabor(feature_cfg.gabor, tune), dtype=torch.float32)
    # The screen: every start and the preset (last) at the coldest temperature.
    cand = torch.tensor(screen_candidates(feature_cfg.gabor, tune), dtype=torch.float32)
    first = np.array([value(t, temps[-1]) for t in cand])
    initial = float(first[-1])
    first = np.where(np.isfinite(first), first, np.inf)
    order = np.argsort(first, kind="stable")[: int(tune.refine_starts)]
    runs = []
    for i in order.tolist():
        th = cand[int(i)].clone()
        steps = 0
        # as the JAX twin: ψ held through the anneal, then freed at the coldest temperature
        stages = [(t, False) for t in temps] + ([(temps[-1], True)] if tune.fit_phase else [])
        for t, free in stages:
            p = (th if free else th[:4]).clone().requires_grad_(True)
            psi = th[4:].clone()
            opt = torch.optim.LBFGS([p], max_iter=int(tune.max_steps), tolerance_grad=tune.solver_atol,
                                    tolerance_change=tune.solver_rtol * 1e-3,
                                    line_search_fn="strong_wolfe")

            def closure():
                opt.zero_grad()
                full = p if free else torch.cat([p, psi])
                loss = surrogate_loss(full, *data, feature_cfg, tune, t)
                loss.backward()
                return loss

            opt.step(closure)
            steps += int(opt.state[opt._params[0]].get("n_iter", 0))
            new = p.detach() if free else torch.cat([p.detach(), psi])
            if bool(torch.isfinite(new).all()) and np.isfinite(value(new, t)):
                th = new
        runs.append({"theta0": cand[int(i)].tolist(), "theta": th.numpy().copy(),
                     "loss": value(th, temps[-1]), "steps": steps})
    best = min(runs, key=lambda r: r["loss"] if np.isfinite(r["loss"]) else np.inf)
    if not (best["loss"] < initial):
        best = {"theta": th_preset.numpy(), "loss": initial, "steps": best["steps"]}
    return {
        "gabor": gabor_from_theta(best["theta"], feature_cfg.gabor, tune),
        "initial_loss": initial, "fitted_loss": float(best["loss"]), "steps": best["steps"],
        "theta": np.asarray(best["theta"], np.float64),
        "starts": [{"theta0": r["theta0"], "loss": r["loss"]} for r in runs],
    }
