"""26-neighbour scale-space extrema in PyTorch (thesis §3.2.1, Fig. 3.2), fixed capacity.

Twin of :mod:`fishtrack_jax.sift._extrema`: a DoG sample of layers 1 … S, at least
``border`` samples from the edges, is a candidate when |D| > pre-threshold and D is ≥ (max)
or ≤ (min) all 26 neighbours (non-strict, as OpenCV). The cube max / min are a 3×3×3
max-pool with no padding (max is exact, so the mask is the JAX twin's bit for bit on the same
DoG), computed separably: three passes of a 3-wide max over layers, columns and rows, in
bands of rows (``F.max_pool3d`` gives the same numbers but was 8× slower on this CPU).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.types import Candidates  # one definition for both backends

__all__ = ["Candidates", "extrema_capacity", "extrema_mask", "find_extrema"]


def extrema_capacity(height: int, width: int, config: SiftConfig) -> int:
    """Static candidate capacity of an octave of ``height × width`` samples (as JAX)."""
    if config.extrema_capacity is not None:
        return int(config.extrema_capacity)
    n = config.n_scales_per_octave * height * width
    return int(max(64, min(n, -(-n // 256))))


# Output rows per band of the cube max / min: 32 rows of a 1280-wide octave keep the
# temporaries in L2 (16-32 rows: 46-49 ms per 1280×960 octave here, 128 rows: 62 ms).
_ROWS = 32


def _max3(x: torch.Tensor, axis: int, op) -> torch.Tensor:
    """3-wide running max (or min) along ``axis``, no padding (length n − 2)."""
    n = x.shape[axis]
    return op(op(x.narrow(axis, 0, n - 2), x.narrow(axis, 1, n - 2)), x.narrow(axis, 2, n - 2))


def extrema_mask(dog: torch.Tensor, config: SiftConfig) -> torch.Tensor:
    """Candidate mask over layers 1 … S of one DoG octave ``(B, S + 2, H, W)``.

    Returns ``(B, S, H, W)`` bool (layer index 0 of the result is DoG layer 1).
    """
    b, l, h, w = dog.shape
    bd = config.border
    thr = config.effective_pre_threshold
    d = dog.detach()
    out = torch.zeros((b, l - 2, h, w), dtype=torch.bool, device=dog.device)
    # Only samples at least `border` from the edges can be candidates: the bands cover
    # rows and columns bd … size − bd − 1 (plus their 1-sample neighbourhood) and write
    # straight into the mask (no border mask, concatenation or padding pass).
    r_end, c0, c1 = h - bd, bd - 1, w - bd + 1
    if r_end <= bd or c1 - c0 < 3:
        return out
    dc = d[..., c0:c1]
    # Bands of _ROWS output rows: the loop is over row bands, not pixels.
    for r0 in range(bd, r_end, _ROWS):
        r1 = min(r_end, r0 + _ROWS)
        band = dc[:, :, r0 - 1:r1 + 1]
        # layers first: 5 → 3 layers before the spatial passes (max is exact, any order)
        cmax = _max3(_max3(_max3(band, 1, torch.maximum), 3, torch.maximum), 2, torch.maximum)
        cmin = _max3(_max3(_max3(band, 1, torch.minimum), 3, torch.minimum), 2, torch.minimum)
        centre = band[:, 1:-1, 1:-1, 1:-1]
        out[:, :, r0:r1, bd:w - bd] = (((centre > thr) & (centre >= cmax))
                                       | ((centre < -thr) & (centre <= cmin)))
    return out


def find_extrema(dogs: list[torch.Tensor], config: SiftConfig,
                 capacity: int | None = None) -> Candidates:
    """Fixed-capacity 26-neighbour extrema of all DoG octaves ``O × (B, S + 2, H_o, W_o)``.

    As the JAX twin: the masks of every octave are concatenated and the first ``capacity``
    extrema of each frame are kept in raster order (octave, layer, row, col) (one
    ``nonzero``, as ``jnp.nonzero(size=capacity)``).

    Args:
        dogs: the DoG octaves (eq. 3.6).
        config: SIFT settings (pre-threshold, border).
        capacity: slots per frame; default the sum of :func:`extrema_capacity` over octaves.

    Returns:
        :class:`Candidates`; padding slots hold octave 0, layer 1, row = col = border.
    """
    b = dogs[0].shape[0]
    dev = dogs[0].device
    shapes = [tuple(d.shape[2:]) for d in dogs]
    cap = capacity if capacity is not None else sum(extrema_capacity(h, w, config)
                                                    for h, w in shapes)
    sizes = np.array([config.n_scales_per_octave * h * w for h, w in shapes], np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    mask = torch.cat([extrema_mask(d, config).reshape(b, -1) for d in dogs], dim=1)
    fr, idx = mask.nonzero(as_tuple=True)  # row-major: sorted by (frame, index)
    count = torch.bincount(fr, minlength=b)  # (a bool row sum is slower)
    first = torch.cumsum(count, 0) - count
    rank = torch.arange(fr.shape[0], device=dev) - first[fr]
    keep = rank < cap
    flat = torch.zeros((b, cap), dtype=torch.int64, device=dev)
    flat[fr[keep], rank[keep]] = idx[keep]
    valid = torch.arange(cap, device=dev)[None, :] < count[:, None]
    octave = torch.searchsorted(torch.as_tensor(starts[1:], device=dev), flat, right=True)
    start = torch.as_tensor(starts, device=dev)[octave]
    hs = torch.as_tensor([h for h, _ in shapes], device=dev)[octave]
    ws = torch.as_tensor([w for _, w in shapes], device=dev)[octave]
    local = flat - start
    layer = local // (hs * ws) + 1
    rem = local % (hs * ws)
    bd = config.border
    return Candidates(octave=octave, layer=torch.where(valid, layer, 1),
                      row=torch.where(valid, rem // ws, bd), col=torch.where(valid, rem % ws, bd),
                      valid=valid, count=count)
