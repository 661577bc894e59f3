"""Gradient fit of the Gabor stage to labels in PyTorch: twin of :mod:`fishtrack_jax.gabor_fit`.

The same soft mirror of the feature path and the same loss (see the JAX module's docstring),
with ``torch.optim.LBFGS`` (strong-Wolfe line search) in place of optimistix BFGS: the same
reparametrisation θ = (z_σx, z_σy, z_T, φ, ψ), screen of the starts, annealed temperatures
and selection of the best start (the refined starts one after another: LBFGS has no batch),
and the same texture stage first (``texture_loss``, ``TuneConfig.texture_stage``).
Images (B, H, W) as at the seam (the channel axis is added here).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np
import torch

from fishtrack.core.config.features import FeatureConfig, GaborConfig
from fishtrack.core.config.tuning import TuneConfig
# The search space (bounds, θ of a config, the start grid) is array-library free: one home.
from fishtrack.core.gabor_search import (bounds, screen_candidates, starts,
                                         theta_from_gabor, wrap_phase)

from . import gabor

__all__ = ["bounds", "theta_from_gabor", "gabor_from_theta", "bank_params", "SoftPath",
           "image_spectra", "bank_response", "soft_run_around", "count_above",
           "count_at_least", "soft_dilate", "soft_close", "soft_extent", "soft_search",
           "soft_lines", "soft_path", "surrogate_loss", "loss_and_grad", "starts", "fit_gabor",
           "label_power", "texture_loss", "texture_loss_and_grad"]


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


class SoftPath(NamedTuple):
    """The soft mirror's intermediate results, as :class:`fishtrack_jax.gabor_fit.SoftPath`."""

    soft: torch.Tensor
    rows: torch.Tensor
    tail_cols: torch.Tensor
    body_cols: torch.Tensor
    fish_cols: torch.Tensor
    position: torch.Tensor
    tail_line: torch.Tensor
    body_line: torch.Tensor
    intersection: torch.Tensor
    found: torch.Tensor
    side_right: torch.Tensor


#: Added to the sums of soft masses that divide (an empty row or column).
_TINY = 1e-12
#: Floor of 1 − w before its logarithm in :func:`soft_extent`.
_OFF_FLOOR = 1e-7


def image_spectra(enhanced: torch.Tensor, gabor_cfg: GaborConfig):
    """The frames' real FFTs as ``gabor.gabor_filter`` takes them (polarity, mean removed,
    reflect-101 border, ``gabor.fft_sizes``) and their means (B, 1, 1): taken once a fit."""
    x = 1.0 - enhanced if gabor_cfg.polarity < 0 else enhanced
    h, w = x.shape[1], x.shape[2]
    k = int(gabor_cfg.ksize)
    ny, nx = gabor.fft_sizes(h, w, k, k)
    mean = x.mean(dim=(1, 2), keepdim=True)
    padded = torch.nn.functional.pad((x - mean)[:, None], (k // 2,) * 4, mode="reflect")[:, 0]
    return torch.fft.rfft2(padded, s=(ny, nx)), mean


def bank_response(spectra, mean, kernels, h: int, w: int) -> torch.Tensor:
    """(B, H, W) the bank's maximum response from :func:`image_spectra`."""
    ny, nx = gabor.fft_sizes(h, w, kernels.shape[1], kernels.shape[2])
    fk = torch.conj(torch.fft.rfft2(kernels, s=(ny, nx)))
    full = torch.fft.irfft2(spectra[:, None] * fk[None], s=(ny, nx))[:, :, :h, :w]
    full = full + mean.reshape(-1, 1, 1, 1) * kernels.sum(dim=(1, 2))[None, :, None, None]
    return full.amax(dim=1)


def _take(a, idx):
    return torch.gather(a, 1, idx[:, None])[:, 0]


def soft_run_around(p: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """The smallest p from ``centre`` to each index (the JAX twin's soft run, the same
    masked minimum over (B, N, N))."""
    n = p.shape[1]
    c = centre.long()[:, None, None]
    x = torch.arange(n)[None, :, None]
    k = torch.arange(n)[None, None, :]
    between = (k >= torch.minimum(c, x)) & (k <= torch.maximum(c, x))
    return torch.where(between, p[:, None, :], torch.ones((), dtype=p.dtype)).amin(dim=2)


def count_above(h, a: float, tau: float):
    """Soft "count h > a", 1/2 midway between the integers around the threshold."""
    return torch.sigmoid((h - (math.floor(a) + 0.5)) / tau)


def count_at_least(h, c: float, tau: float):
    """Soft "count h ≥ c"."""
    return count_above(h, math.ceil(c) - 1.0, tau)


def _shift(x, s: int, fill: float):
    if s == 0:
        return x
    pad = torch.full((x.shape[0], abs(s)), fill, dtype=x.dtype)
    return torch.cat([pad, x[:, :-s]], 1) if s > 0 else torch.cat([x[:, -s:], pad], 1)


def soft_dilate(p, r: int):
    out = p
    for s in range(1, int(r) + 1):
        out = torch.maximum(out, torch.maximum(_shift(p, s, 0.0), _shift(p, -s, 0.0)))
    return out


def soft_close(p, gap: int):
    if gap <= 0:
        return p
    dil = soft_dilate(p, gap)
    ero = dil
    for s in range(1, int(gap) + 1):
        ero = torch.minimum(ero, torch.minimum(_shift(dil, s, 1.0), _shift(dil, -s, 1.0)))
    return torch.maximum(ero, p)


def soft_extent(weights, coords):
    """Soft (first, last) coordinate of the entries that are on (the JAX twin's)."""
    coords = coords.reshape((1,) * (weights.dim() - 1) + tuple(coords.shape))
    l1 = torch.log((1.0 - weights).clamp(_OFF_FLOOR, 1.0))
    cs = torch.cumsum(l1, dim=-1)
    p_first = weights * torch.exp(cs - l1)
    p_last = weights * torch.exp(cs[..., -1:] - cs)
    first = (p_first * coords).sum(-1) / (p_first.sum(-1) + _TINY)
    last = (p_last * coords).sum(-1) / (p_last.sum(-1) + _TINY)
    return first, last


def _weighted_line(t, s, w, eps: float):
    n = w.sum(1) + eps
    tm = (w * t).sum(1) / n
    sm = (w * s).sum(1) / n
    dt = t - tm[:, None]
    b = (w * dt * (s - sm[:, None])).sum(1) / ((w * dt * dt).sum(1) + eps)
    return sm - b * tm, b


def _robust_line(t, s, w0, fcfg: FeatureConfig, tune: TuneConfig):
    a, b = _weighted_line(t, s, w0, tune.mass_eps)
    w = w0
    for _ in range(int(fcfg.line_refits)):
        res = (s - (a[:, None] + b[:, None] * t)).abs()
        w = w0 * torch.sigmoid((fcfg.line_inlier_px - res) / tune.inlier_temperature)
        a, b = _weighted_line(t, s, w, tune.mass_eps)
    return a, b, w


def soft_search(s, feature_cfg: FeatureConfig, tune: TuneConfig):
    """Soft twin of ``projection.segment`` (the JAX twin's ``soft_search``)."""
    pc = feature_cfg.projection
    tc, tr = tune.count_temperature, tune.rows_temperature
    h, w = s.shape[1], s.shape[2]
    hv = s.sum(2)
    peak = hv.detach().argmax(1)
    above = count_above(hv, pc.tail_width_a, tc)
    rows0 = soft_run_around(soft_close(above, int(pc.tail_gap)), peak)
    hh = (s * rows0[:, :, None]).sum(1)
    xpk = hh.detach().argmax(1)
    hpk = hh.amax(1)
    tail_cols = soft_run_around(torch.sigmoid((hh - pc.tail_column_fraction * hpk[:, None]) / tc), xpk)
    present = count_at_least(hh, pc.body_min_count, tc)
    fish = soft_run_around(torch.maximum(soft_close(present, int(pc.body_gap)), tail_cols), xpk)
    cols = torch.arange(w)[None, :]
    left = (cols < xpk[:, None]).to(s.dtype) * fish * (1.0 - tail_cols)
    right = (cols > xpk[:, None]).to(s.dtype) * fish * (1.0 - tail_cols)
    side_right = torch.sigmoid(((right * hh).sum(1) - (left * hh).sum(1)) / tune.side_temperature)
    body_cols = present * (side_right[:, None] * right + (1.0 - side_right[:, None]) * left)
    strip = (s * tail_cols[:, None, :]).sum(2)
    strip_on = soft_close(count_at_least(strip, 1.0, tc), int(pc.tail_gap))
    centre = torch.where(_take(strip_on, peak).detach() > 0.5, peak, strip.detach().argmax(1))
    tail0 = _take(above, peak)
    rows = torch.maximum(rows0, soft_run_around(strip_on, centre) * tail0[:, None])
    n_rows = rows.sum(1)
    tail_found = (tail0 * count_at_least(n_rows, pc.min_tail_rows, tr)
                  * torch.sigmoid((pc.max_tail_fraction * h - n_rows) / tr))
    body_found = tail_found * count_at_least(body_cols.sum(1), pc.min_body_cols, tr)
    return rows, tail_cols, body_cols, fish, side_right, tail_found, body_found


def soft_lines(s, rows, tail_cols, body_cols, side_right, feature_cfg: FeatureConfig,
               tune: TuneConfig):
    """Soft centre points, lines and position (the JAX twin's ``soft_lines``)."""
    fc, tc = feature_cfg, tune.count_temperature
    h, w = s.shape[1], s.shape[2]
    ys = torch.arange(h, dtype=s.dtype)
    xs = torch.arange(w, dtype=s.dtype)
    tmask = s * soft_dilate(tail_cols, int(fc.tail_margin_px))[:, None, :]
    x_lo, x_hi = soft_extent(tmask, xs)
    w_tail = rows * count_at_least(tmask.sum(2), 2.0, tc)
    xc = torch.where(w_tail > _TINY, 0.5 * (x_lo + x_hi), torch.zeros((), dtype=s.dtype))
    bmask = s * rows[:, :, None] * body_cols[:, None, :]
    y_lo, y_hi = soft_extent(bmask.transpose(1, 2), ys)
    w_body = body_cols * count_at_least(bmask.sum(1), 2.0, tc)
    yc = torch.where(w_body > _TINY, 0.5 * (y_lo + y_hi), torch.zeros((), dtype=s.dtype))
    ta, tb, _ = _robust_line(ys[None, :].expand_as(xc), xc, w_tail, fc, tune)
    ba, bb, wb = _robust_line(xs[None, :].expand_as(yc), yc, w_body, fc, tune)
    den = 1.0 - tb * bb
    small = torch.where(den < 0, torch.full_like(den, -1e-3), torch.full_like(den, 1e-3))
    den = torch.where(den.abs() > 1e-3, den, small)
    ix = (ta + tb * ba) / den
    inter = torch.stack([ix, ba + bb * ix], 1)
    bx_lo, bx_hi = soft_extent(wb, xs)
    norm = torch.sqrt(1.0 + bb * bb)
    across = torch.stack([-bb, torch.ones_like(bb)], 1) / norm[:, None]

    def placed(far_x, sign):
        vec = torch.stack([far_x, ba + bb * far_x], 1) - inter
        length = torch.sqrt((vec * vec).sum(1) + 1e-6)
        dvec = sign * torch.stack([torch.ones_like(bb), bb], 1) / norm[:, None]
        return (inter + (fc.body_offset_fraction * length)[:, None] * dvec
                + (fc.body_offset_across_fraction * length)[:, None] * across)

    sr = side_right[:, None]
    position = sr * placed(bx_hi, 1.0) + (1.0 - sr) * placed(bx_lo, -1.0)
    return position, torch.stack([ta, tb], 1), torch.stack([ba, bb], 1), inter


def _soft_from_spectra(theta, spectra, mean, h, w, feature_cfg: FeatureConfig, tune: TuneConfig,
                       temperature) -> SoftPath:
    g, pc = feature_cfg.gabor, feature_cfg.projection
    kernels = _bank(bank_params(theta, g, tune), g.ksize, g.zero_mean)
    norm, _ = gabor.normalize_response(bank_response(spectra, mean, kernels, h, w)[:, None])
    s = torch.sigmoid((norm[:, 0] - pc.threshold) / temperature)
    rows, tcols, bcols, fish, side, tail_found, body_found = soft_search(s, feature_cfg, tune)
    pos, tl, bl, inter = soft_lines(s, rows, tcols, bcols, side, feature_cfg, tune)
    return SoftPath(s, rows, tcols, bcols, fish, pos, tl, bl, inter, body_found, side)


def soft_path(theta: torch.Tensor, enhanced: torch.Tensor, feature_cfg: FeatureConfig,
              tune: TuneConfig, temperature: float) -> SoftPath:
    """The soft mirror of the feature path (twin of the JAX ``soft_path``)."""
    spectra, mean = image_spectra(enhanced, feature_cfg.gabor)
    return _soft_from_spectra(theta, spectra, mean, enhanced.shape[1], enhanced.shape[2],
                              feature_cfg, tune, temperature)


def _soft_iou(region, mask, eps):
    inter = (region * mask).sum(dim=(1, 2))
    return inter / (region.sum(dim=(1, 2)) + mask.sum(dim=(1, 2)) - inter + eps)


def _loss(sp: SoftPath, label_mask, centre, scale, positive, bands, tune: TuneConfig):
    lm = label_mask.to(sp.soft.dtype)
    eps = tune.mass_eps
    region = sp.rows[:, :, None] * sp.fish_cols[:, None, :]
    iou = _soft_iou(region, lm, eps)
    m = sp.soft * region
    precision = (m * lm).sum(dim=(1, 2)) / (m.sum(dim=(1, 2)) + eps)
    if tune.position_estimate == "centroid":
        h, w = m.shape[1], m.shape[2]
        mass = m.sum(dim=(1, 2)) + eps
        ys = torch.arange(h, dtype=m.dtype)[None, :, None]
        xs = torch.arange(w, dtype=m.dtype)[None, None, :]
        pos = torch.stack([(m * xs).sum(dim=(1, 2)) / mass, (m * ys).sum(dim=(1, 2)) / mass], 1)
    else:
        pos = sp.position
    e2 = ((pos - centre) ** 2).sum(1) / scale.clamp(min=1.0) ** 2
    err = e2 / (1.0 + e2)
    pf = positive.to(m.dtype)
    per = (tune.weight_iou * (1.0 - iou) + tune.weight_precision * (1.0 - precision)
           + tune.weight_position * err)
    if bands is not None:
        bm = bands.to(m.dtype)
        has = (bm.sum(dim=(2, 3)) > 0).to(m.dtype)
        t_iou = _soft_iou(sp.rows[:, :, None] * sp.tail_cols[:, None, :], bm[:, 0], eps)
        b_iou = _soft_iou(sp.rows[:, :, None] * sp.body_cols[:, None, :], bm[:, 1], eps)
        per = per + tune.weight_band * (has[:, 0] * (1.0 - t_iou) + has[:, 1] * (1.0 - b_iou))
    fit = (pf * per).sum() / pf.sum().clamp(min=1.0)
    det = ((sp.found - pf) ** 2).mean()
    return fit + tune.weight_detection * det


def surrogate_loss(theta: torch.Tensor, enhanced, label_mask, centre, scale, positive,
                   feature_cfg: FeatureConfig, tune: TuneConfig, temperature: float,
                   bands=None) -> torch.Tensor:
    """The scalar loss of θ against the labels (twin of the JAX ``surrogate_loss``)."""
    sp = soft_path(theta, enhanced, feature_cfg, tune, temperature)
    return _loss(sp, label_mask, centre, scale, positive, bands, tune)


def _spectral_loss(theta, data, feature_cfg, tune, temperature):
    spectra, mean, label_mask, centre, scale, positive, bands = data
    sp = _soft_from_spectra(theta, spectra, mean, label_mask.shape[1], label_mask.shape[2],
                            feature_cfg, tune, temperature)
    return _loss(sp, label_mask, centre, scale, positive, bands, tune)


def _tensors(enhanced, label_mask, centre, scale, positive):
    f = lambda a: torch.from_numpy(np.array(a, np.float32))  # a writable copy  # noqa: E731
    return f(enhanced), f(label_mask), f(centre), f(scale), f(positive)


def loss_and_grad(theta, enhanced, label_mask, centre, scale, positive,
                  feature_cfg: FeatureConfig, tune: TuneConfig, temperature: float, bands=None):
    """(loss, dloss/dθ) as numpy (parity tests, the seam's ``surrogate_loss``)."""
    th = torch.tensor(np.asarray(theta, np.float32), requires_grad=True)
    bt = None if bands is None else torch.from_numpy(np.array(bands, np.float32))
    loss = surrogate_loss(th, *_tensors(enhanced, label_mask, centre, scale, positive),
                          feature_cfg, tune, float(temperature), bt)
    (g,) = torch.autograd.grad(loss, th)
    return float(loss.detach()), g.numpy()


def label_power(enhanced: torch.Tensor, label_mask: torch.Tensor) -> torch.Tensor:
    """(B,) the mean over each label of the frame's squared deviation from its mean (twin)."""
    x = enhanced - enhanced.mean(dim=(1, 2), keepdim=True)
    return (x * x * label_mask).sum(dim=(1, 2)) / (label_mask.sum(dim=(1, 2)) + _TINY)


def _texture_from_spectra(theta, spectra, mean, inside, power, positive,
                          gabor_cfg: GaborConfig, tune: TuneConfig):
    h, w = inside.shape[1], inside.shape[2]
    kernels = _bank(bank_params(theta, gabor_cfg, tune), gabor_cfg.ksize, gabor_cfg.zero_mean)
    e = bank_response(spectra, mean, kernels, h, w) ** 2
    e_in = (e * inside).sum(dim=(1, 2)) / (inside.sum(dim=(1, 2)) + tune.mass_eps)
    gain = e_in / ((kernels * kernels).sum(dim=(1, 2)).mean() * power + _TINY)
    per = 1.0 / (1.0 + gain)
    return (positive * per).sum() / positive.sum().clamp(min=1.0)


def texture_loss(theta: torch.Tensor, enhanced, label_mask, positive, gabor_cfg: GaborConfig,
                 tune: TuneConfig) -> torch.Tensor:
    """The texture stage's loss (twin of the JAX ``texture_loss``)."""
    spectra, mean = image_spectra(enhanced, gabor_cfg)
    return _texture_from_spectra(theta, spectra, mean, label_mask,
                                 label_power(enhanced, label_mask), positive, gabor_cfg, tune)


def texture_loss_and_grad(theta, enhanced, label_mask, positive, gabor_cfg: GaborConfig,
                          tune: TuneConfig):
    """(texture loss, its gradient) as numpy (parity tests)."""
    th = torch.tensor(np.asarray(theta, np.float32), requires_grad=True)
    f = lambda a: torch.from_numpy(np.array(a, np.float32))  # noqa: E731
    loss = texture_loss(th, f(enhanced), f(label_mask), f(positive), gabor_cfg, tune)
    (g,) = torch.autograd.grad(loss, th)
    return float(loss.detach()), g.numpy()


def _lbfgs(th: torch.Tensor, free: list[bool], loss_fn, tune: TuneConfig):
    """LBFGS on the coordinates of θ marked free (the others held): (θ, iterations)."""
    idx = torch.tensor([i for i, f in enumerate(free) if f])
    p = th[idx].clone().requires_grad_(True)
    opt = torch.optim.LBFGS([p], max_iter=int(tune.max_steps), tolerance_grad=tune.solver_atol,
                            tolerance_change=tune.solver_rtol * 1e-3,
                            line_search_fn="strong_wolfe")

    def full(q):
        out = th.clone()
        out[idx] = q
        return out

    def closure():
        opt.zero_grad()
        loss = loss_fn(full(p))
        loss.backward()
        return loss

    opt.step(closure)
    return full(p.detach()), int(opt.state[opt._params[0]].get("n_iter", 0))


def fit_gabor(enhanced, label_mask, centre, scale, positive, feature_cfg: FeatureConfig,
              tune: TuneConfig | None = None, bands=None) -> dict[str, Any]:
    """Fit σx, σy, T, φ and ψ of ``feature_cfg.gabor`` to labelled frames (LBFGS); the JAX
    twin's arguments and result."""
    tune = tune or TuneConfig()
    enh, lm, cen, sc, pos = _tensors(enhanced, label_mask, centre, scale, positive)
    spectra, mean = image_spectra(enh, feature_cfg.gabor)  # once: the frames do not change
    data = (spectra, mean, lm, cen, sc, pos,
            None if bands is None else torch.from_numpy(np.array(bands, np.float32)))
    temps = [float(t) for t in tune.temperatures]

    def value(th, t):
        with torch.no_grad():
            return float(_spectral_loss(th, data, feature_cfg, tune, t))

    th_preset = torch.tensor(theta_from_gabor(feature_cfg.gabor, tune), dtype=torch.float32)
    # The screen: every start and the preset (last) at the coldest temperature.
    cand = torch.tensor(screen_candidates(feature_cfg.gabor, tune), dtype=torch.float32)
    first = np.array([value(t, temps[-1]) for t in cand])
    initial = float(first[-1])
    first = np.where(np.isfinite(first), first, np.inf)
    order = np.argsort(first, kind="stable")[: int(tune.refine_starts)]
    starts0 = [(cand[int(i)].clone(), float(first[int(i)])) for i in order.tolist()]
    texture = None
    if tune.texture_stage != "off":  # stage 1, as the JAX twin: σx, σy, T, φ (ψ held)
        power = label_power(enh, lm)

        def tvalue(th):
            with torch.no_grad():
                return float(_texture_from_spectra(th, spectra, mean, lm, power, pos,
                                                   feature_cfg.gabor, tune))

        tfirst = np.array([tvalue(t) for t in cand])
        tfirst = np.where(np.isfinite(tfirst), tfirst, np.inf)
        truns = []
        for i in np.argsort(tfirst, kind="stable")[: int(tune.refine_starts)].tolist():
            th, n = _lbfgs(cand[int(i)].clone(), [True, True, True, True, False],
                           lambda q: _texture_from_spectra(q, spectra, mean, lm, power, pos,
                                                           feature_cfg.gabor, tune), tune)
            val = tvalue(th)
            truns.append((th, val if bool(torch.isfinite(th).all()) and np.isfinite(val)
                          else np.inf, n))
        th, val, n = min(truns, key=lambda r: r[1])
        texture = {"theta": th.numpy().astype(np.float64), "loss": float(val),
                   "initial_loss": float(tfirst[-1]), "steps": n,
                   "gabor": gabor_from_theta(th.numpy(), feature_cfg.gabor, tune)}
        tstart = (th.clone(), float("inf"))
        starts0 = [tstart] if tune.texture_stage == "hold" else [tstart] + starts0
    held = [True, True, not tune.texture_stage == "hold", not tune.texture_stage == "hold"]
    # as the JAX twin: ψ held through the warmer temperatures, freed in the coldest
    stages = [(t, held + [False]) for t in temps[:-1]] + [(temps[-1],
                                                           held + [bool(tune.fit_phase)])]
    runs = []
    for th0, loss0 in starts0:
        th = th0.clone()
        steps = 0
        loss_last = loss0 if len(stages) == 1 else float("inf")
        for j, (t, free) in enumerate(stages):
            new, n = _lbfgs(th, free, lambda q: _spectral_loss(q, data, feature_cfg, tune, t),
                            tune)
            steps += n
            val = value(new, t)
            if bool(torch.isfinite(new).all()) and np.isfinite(val):
                th = new
                if j == len(stages) - 1:
                    loss_last = val
        runs.append({"theta0": th0.tolist(), "theta": th.numpy().copy(),
                     "loss": loss_last, "steps": steps})
    best = min(runs, key=lambda r: r["loss"] if np.isfinite(r["loss"]) else np.inf)
    if tune.texture_stage != "hold" and not (best["loss"] < initial):  # as the JAX twin
        best = {"theta": th_preset.numpy(), "loss": initial, "steps": best["steps"]}
    return {
        "gabor": gabor_from_theta(best["theta"], feature_cfg.gabor, tune),
        "initial_loss": initial, "fitted_loss": float(best["loss"]), "steps": best["steps"],
        "theta": np.asarray(best["theta"], np.float64),
        "starts": [{"theta0": r["theta0"], "loss": r["loss"]} for r in runs],
        "texture": texture,
    }
