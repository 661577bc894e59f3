"""Projection-curve segmentation (thesis §2.4, eq. 2.13–2.14) in PyTorch.

The twin of :mod:`fishtrack_jax.projection` (see there for the algorithm). Binary images are
(B, 1, H, W); histograms (B, H) and (B, W); masks (B, 1, H, W).
"""

from __future__ import annotations

import torch

from fishtrack.core.config.features import ProjectionConfig
from fishtrack.core.types import ProjectionResult  # one definition for both backends

__all__ = [
    "ProjectionResult",
    "projection_histograms",
    "run_around",
    "close_1d",
    "slope_test",
    "segment",
]


def projection_histograms(binary: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """H_v(y) (B, H) and H_h(x) (B, W) of a (B, 1, H, W) binary image."""
    return binary.sum(dim=(1, 3)), binary.sum(dim=(1, 2))


def run_around(indicator: torch.Tensor, centre: torch.Tensor):
    """Maximal run of True around ``centre`` per row: (start, stop, ok)."""
    n = indicator.shape[1]
    idx = torch.arange(n, device=indicator.device)[None, :]
    c = centre.long()[:, None]
    off = ~indicator
    before = torch.where(off & (idx <= c), idx, torch.full_like(idx, -1)).amax(dim=1)
    after = torch.where(off & (idx >= c), idx, torch.full_like(idx, n)).amin(dim=1)
    ok = torch.gather(indicator, 1, c)[:, 0]
    start = torch.where(ok, before + 1, centre.long())
    stop = torch.where(ok, after - 1, centre.long())
    return start, stop, ok


def _shift1d(x: torch.Tensor, s: int, fill: bool) -> torch.Tensor:
    if s == 0:
        return x
    n = x.shape[1]
    pad = torch.full((x.shape[0], abs(s)), fill, dtype=x.dtype, device=x.device)
    if s > 0:
        return torch.cat([pad, x[:, : n - s]], dim=1)
    return torch.cat([x[:, -s:], pad], dim=1)


def close_1d(indicator: torch.Tensor, gap: int) -> torch.Tensor:
    """1-D closing with window 2·gap + 1 (bridges short gaps), as the JAX twin."""
    if gap <= 0:
        return indicator
    dil = indicator
    for s in range(1, gap + 1):
        dil = dil | _shift1d(indicator, s, False) | _shift1d(indicator, -s, False)
    ero = dil
    for s in range(1, gap + 1):
        ero = ero & _shift1d(dil, s, True) & _shift1d(dil, -s, True)
    return ero | indicator


def slope_test(row_hist: torch.Tensor, peak: torch.Tensor, window: int, slope_max: float):
    """§2.4 slope test on H_v around y_max (relative slopes below m_min)."""
    n = row_hist.shape[1]
    p = peak.long()
    lo = (p - window).clamp(0, n - 1)
    hi = (p + window).clamp(0, n - 1)
    take = lambda i: torch.gather(row_hist, 1, i[:, None])[:, 0]  # noqa: E731
    hp = take(p)
    safe = hp.clamp(min=1e-6)
    left = (hp - take(lo)) / (p - lo).clamp(min=1) / safe
    right = (hp - take(hi)) / (hi - p).clamp(min=1) / safe
    return (left.abs() < slope_max) & (right.abs() < slope_max)


def _in_interval(n: int, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    idx = torch.arange(n, device=lo.device)[None, :]
    return (idx >= lo[:, None]) & (idx <= hi[:, None])


def segment(binary: torch.Tensor, config: ProjectionConfig | None = None) -> ProjectionResult:
    """Tail and body interval search (eq. 2.13–2.14, §2.4) on (B, 1, H, W) binary images."""
    if binary.ndim != 4 or binary.shape[1] != 1:
        raise ValueError(f"segment: expected (B, 1, H, W), got shape {tuple(binary.shape)}")
    cfg = config or ProjectionConfig()
    b, _, h, w = binary.shape
    img = binary[:, 0]
    hv = img.sum(dim=2)
    peak = hv.argmax(dim=1)
    ty0, ty1, ok_rows = run_around(close_1d(hv > cfg.tail_width_a, int(cfg.tail_gap)), peak)
    slope_ok = slope_test(hv, peak, int(cfg.slope_window), cfg.slope_max)
    tail_found = ok_rows & slope_ok  # the row count is tested after the refinement

    row_mask = _in_interval(h, ty0, ty1)
    hh = (img * row_mask[:, :, None].to(img.dtype)).sum(dim=1)
    xpk = hh.argmax(dim=1)
    hpk = hh.amax(dim=1)
    tx0, tx1, _ = run_around(hh > cfg.tail_column_fraction * hpk[:, None], xpk)
    tx0 = torch.where(hpk > 0, tx0, xpk)
    tx1 = torch.where(hpk > 0, tx1, xpk)

    present = hh >= cfg.body_min_count
    closed = close_1d(present, int(cfg.body_gap))
    fx0, fx1, _ = run_around(closed | _in_interval(w, tx0, tx1), xpk)
    cols = torch.arange(w, device=binary.device)[None, :]
    zero = torch.zeros_like(hh)
    left_mass = torch.where((cols >= fx0[:, None]) & (cols < tx0[:, None]), hh, zero).sum(1)
    right_mass = torch.where((cols > tx1[:, None]) & (cols <= fx1[:, None]), hh, zero).sum(1)
    right = right_mass >= left_mass
    bx0 = torch.where(right, tx1 + 1, fx0)
    bx1 = torch.where(right, fx1, tx0 - 1)
    in_body = (cols >= bx0[:, None]) & (cols <= bx1[:, None]) & present
    bx0t = torch.where(in_body, cols, torch.full_like(cols, w)).amin(dim=1)
    bx1t = torch.where(in_body, cols, torch.full_like(cols, -1)).amax(dim=1)
    has_body = bx1t >= bx0t
    bx0 = torch.where(has_body, bx0t, bx0)
    bx1 = torch.where(has_body, bx1t, bx1)
    body_found = tail_found & has_body & ((bx1 - bx0 + 1) >= cfg.min_body_cols)

    col_t = _in_interval(w, tx0, tx1)
    col_b = _in_interval(w, bx0, bx1)
    # Refinement of the tail rows within the tail's column strip (see the JAX twin).
    strip = (img * col_t[:, None, :].to(img.dtype)).sum(dim=2)
    strip_on = close_1d(strip >= 1.0, int(cfg.tail_gap))
    centre = torch.where(torch.gather(strip_on, 1, peak[:, None])[:, 0], peak, strip.argmax(dim=1))
    sy0, sy1, s_ok = run_around(strip_on, centre)
    ty0 = torch.where(s_ok & tail_found, torch.minimum(ty0, sy0), ty0)
    ty1 = torch.where(s_ok & tail_found, torch.maximum(ty1, sy1), ty1)
    row_mask = _in_interval(h, ty0, ty1)
    n_rows = ty1 - ty0 + 1
    # A "tail" taller than max_tail_fraction of the frame is texture (noise, weed), not a fish.
    tail_found = tail_found & (n_rows >= cfg.min_tail_rows) & (n_rows <= cfg.max_tail_fraction * h)
    body_found = body_found & tail_found
    tail_mask = row_mask[:, :, None] & col_t[:, None, :] & tail_found[:, None, None]
    body_mask = row_mask[:, :, None] & col_b[:, None, :] & body_found[:, None, None]
    return ProjectionResult(
        row_hist=hv,
        col_hist=hh,
        peak_row=peak,
        tail_rows=torch.stack([ty0, ty1], dim=1),
        tail_cols=torch.stack([tx0, tx1], dim=1),
        body_cols=torch.stack([bx0, bx1], dim=1),
        body_side=torch.where(right, 1, -1),
        slope_ok=slope_ok,
        tail_found=tail_found,
        body_found=body_found,
        tail_mask=tail_mask[:, None],
        body_mask=body_mask[:, None],
    )
