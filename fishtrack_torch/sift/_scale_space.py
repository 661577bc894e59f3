"""Gaussian and difference-of-Gaussian scale space in PyTorch (thesis §3.2.1, eq. 3.1-3.6).

Twin of :mod:`fishtrack_jax.sift._scale_space`; the same shapes with tensors:

* input images ``(B, H, W)`` (the public functions take kornia's ``(B, 1, H, W)`` and drop
  the channel);
* Gaussian octave ``o``: ``(B, S + 3, H_o, W_o)``; DoG octave ``o``: ``(B, S + 2, H_o, W_o)``.

The blurs are OpenCV's (kernel ``round(8σ + 1) | 1``, reflect-101 borders, incremental
σ's). Why not ``kornia.filters.gaussian_blur2d`` / ``filter2d_separable``: they give the same
numbers but run single-channel ``conv2d``, which on this CPU is about 4× slower than banded
matrix products (measured in ``/tmp`` on one 1280×960 frame, σ = 2.45, under load, wall
time: conv2d 450-690 ms, kornia 560 ms, tiled matmul 125-140 ms, cv2 13 ms; after removing
copies, 11-13 ms of CPU time per blur against cv2's 4 ms). Each 1-D pass is GEMMs with
constant Toeplitz blocks (see :func:`gaussian_blur`); reflect-101 padding is one index
gather, valid for any kernel radius (torch's ``F.pad(mode="reflect")`` is not, and small
octaves need radii above their side).

The ×2 expansion is ``kornia.geometry.resize(..., "bilinear", align_corners=False)``, which
is the exact half-pixel mapping (output u samples input (u + 0.5)/2 − 0.5, clamped): equal to
``cv2.resize(INTER_LINEAR)`` and to the JAX twin within 1.2e-7 (checked in the tests).
"""

from __future__ import annotations

import functools

import kornia
import numpy as np
import torch

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.plans import level_sigmas, octave_shapes  # shared static plan

from ._flat import FlatLayout, flat_buffer, flatten_octaves

__all__ = [
    "gaussian_kernel_1d",
    "upsample2x",
    "gaussian_blur",
    "octave_shapes",
    "level_sigmas",
    "build_gaussian_pyramid",
    "build_dog_pyramid",
    "build_dog_flat",
]

# Output samples per tile of the banded-matmul blur (fastest of 32/64/128 here).
_TILE = 32


def gaussian_kernel_1d(sigma: float) -> np.ndarray:
    """OpenCV's ``getGaussianKernel(round(8σ + 1) | 1, σ)`` for float images, float64."""
    ksize = int(round(sigma * 8 + 1)) | 1
    x = np.arange(ksize, dtype=np.float64) - (ksize - 1) / 2
    k = np.exp(-(x * x) / (2.0 * sigma * sigma))
    return k / k.sum()


@functools.lru_cache(maxsize=256)
def _reflect101_index(n: int, r: int, n_out: int | None = None) -> np.ndarray:
    """Source indices of a reflect-101 padded axis of length n + 2r (any r), extended to
    n_out + 2r entries by repeating index 0 (those outputs are cut off after the blur)."""
    idx = np.arange(-r, n + r)
    if n == 1:
        idx = np.zeros_like(idx)
    else:
        period = 2 * (n - 1)
        idx = np.mod(idx, period)
        idx = np.where(idx >= n, period - idx, idx)
    if n_out is not None and n_out > n:
        idx = np.concatenate([idx, np.zeros(n_out - n, idx.dtype)])
    return idx


@functools.lru_cache(maxsize=64)
def _band_matrix(sigma: float, tile: int) -> np.ndarray:
    """(tile + 2r, tile) matrix M with M[t + j, t] = k[j]: one tile of the 1-D correlation."""
    k = gaussian_kernel_1d(sigma)
    r = len(k) // 2
    m = np.zeros((tile + 2 * r, tile))
    for t in range(tile):
        m[t:t + 2 * r + 1, t] = k
    return m


@functools.lru_cache(maxsize=64)
def _pair_blocks(sigma: float, blk: int) -> tuple[np.ndarray, np.ndarray]:
    """Top and bottom (blk, blk) halves of the (2·blk, blk) matrix M[q + t, q] = k[t]."""
    k = gaussian_kernel_1d(sigma)
    m = np.zeros((2 * blk, blk))
    for q in range(blk):
        m[q:q + len(k), q] = k
    return m[:blk], m[blk:]


def _pad2d(x: torch.Tensor, r: int, rows: int, cols: int) -> torch.Tensor:
    """Reflect-101 pad the last two axes of ``(N, H, W)`` by r into ``(N, rows, cols)``
    (rows ≥ H + 2r, cols ≥ W + 2r; the fill beyond is zeros: it only feeds outputs that are
    cut, but must be finite, as a GEMM multiplies it by zero weights).

    One copy of x plus small flipped edge copies (an ``index_select`` along the last axis,
    a gather, was 12× slower here: 7.2 vs 0.6 ms for a 1280×960 image, r = 12). The row
    padding is done on the padded rows, so the W pass blurs it too (row reflection and a
    row-wise blur commute), and the H pass reads its windows straight from the W pass's
    output. Radii at or above a side (tiny octaves) use an index gather (any r).
    """
    n, h, w = x.shape
    if r >= h or r >= w:
        rix = torch.as_tensor(_reflect101_index(h, r, rows - 2 * r), device=x.device)
        cix = torch.as_tensor(_reflect101_index(w, r, cols - 2 * r), device=x.device)
        return x.index_select(1, rix).index_select(2, cix)
    out = x.new_empty((n, rows, cols))
    mid = out[:, r:r + h]
    mid[:, :, r:r + w] = x
    if r:
        mid[:, :, :r] = x[:, :, 1:r + 1].flip(2)
        mid[:, :, r + w:r + w + r] = x[:, :, w - r - 1:w - 1].flip(2)
    mid[:, :, w + 2 * r:] = 0
    if r:
        out[:, :r] = out[:, r + 1:2 * r + 1].flip(1)
        out[:, r + h:2 * r + h] = out[:, h - 1:r + h - 1].flip(1)
    out[:, h + 2 * r:] = 0
    return out


def gaussian_blur(x: torch.Tensor, sigma: float, *, out: torch.Tensor | None = None
                  ) -> torch.Tensor:
    """Separable Gaussian blur of the last two axes (eq. 3.4-3.5), reflect-101 borders.

    Args:
        x: images ``(..., H, W)``, float32 or float64 (any strides).
        sigma: standard deviation in samples (Python float).
        out: optional tensor of x's shape to write the result into (any strides; the
            pyramid passes its level views, which saves a stacking copy).

    Returns:
        The blurred images, same shape and dtype; matches ``cv2.GaussianBlur(x, (0, 0), σ)``.
    """
    k = gaussian_kernel_1d(float(sigma))
    r = len(k) // 2
    dt, dev = x.dtype, x.device
    lead = x.shape[:-2]
    h, w = x.shape[-2:]
    x3 = x.reshape((-1, h, w))
    n = x3.shape[0]
    # Layout of the padded buffer: rows of `cols` samples = (nb + 1) blocks of `blk`
    # (W pass), and n_t2 whole tiles of _TILE rows per image, n_t of which are output
    # tiles (H pass).
    blk = max(_TILE, -(-2 * r // 8) * 8)
    nb = -(-w // blk)
    cols = (nb + 1) * blk
    n_t = -(-h // _TILE)
    n_t2 = -(-(n_t * _TILE + 2 * r) // _TILE)
    rows = n_t2 * _TILE
    xp = _pad2d(x3, r, rows, cols).reshape(-1, blk)
    # Along W: output block j is block j @ top + block j + 1 @ bottom of the (2·blk, blk)
    # Toeplitz matrix: two plain GEMMs over the contiguous buffer (no overlapping-window
    # copy). The second accumulates into the first's output shifted by one block (addmm_,
    # beta = 1) instead of a separate add pass; the block after each row's last is garbage
    # and cut. Output column c of a row sits at q[row, blk + c].
    top, bottom = (torch.as_tensor(m, dtype=dt, device=dev)
                   for m in _pair_blocks(float(sigma), blk))
    q = xp @ bottom
    q[1:].addmm_(xp[:-1], top)
    # Along H: bandᵀ @ (T + 2r, W) windows, strided views of q, one every _TILE rows over
    # all images at once (each image holds n_t2 tiles, so the window stride is uniform);
    # windows that start in an image's fill rows are garbage and dropped.
    band = torch.as_tensor(_band_matrix(float(sigma), _TILE), dtype=dt, device=dev)
    m = (n - 1) * n_t2 + n_t
    win = q.as_strided((m, _TILE + 2 * r, w), (_TILE * cols, cols, 1), blk)
    if torch.is_grad_enabled() and q.requires_grad:  # out= is not differentiable
        z = torch.cat([torch.matmul(band.t(), win), q.new_zeros((n_t2 - n_t, _TILE, w))])
    else:
        z = q.new_empty((n * n_t2, _TILE, w))
        torch.matmul(band.t(), win, out=z[:m])
    res = z.view(n, n_t2 * _TILE, w)[:, :h].view(lead + (h, w))
    if out is not None:
        out.copy_(res)
        return out
    return res.contiguous()


def upsample2x(images: torch.Tensor) -> torch.Tensor:
    """Bilinear ×2 expansion of ``(B, H, W)`` with the exact half-pixel mapping (§3.2.1).

    Output sample u takes the input at (u + 0.5)/2 − 0.5, clamped at the edges (=
    ``cv2.resize(INTER_LINEAR)``); kornia's resize with ``align_corners=False`` is exactly
    this mapping.
    """
    h, w = images.shape[-2:]
    up = kornia.geometry.resize(images[:, None], (2 * h, 2 * w), interpolation="bilinear",
                                align_corners=False, antialias=False)
    return up[:, 0]


def build_gaussian_pyramid(images: torch.Tensor, config: SiftConfig) -> list[torch.Tensor]:
    """Gaussian scale space f(x, y, σ(o, s)) (eq. 3.1-3.2) of ``(B, H, W)`` images: a list
    over octaves of ``(B, S + 3, H_o, W_o)`` tensors (level s has blur σ0·2^(s/S) in octave
    samples; each octave starts from level S of the previous one, every second sample)."""
    shapes = octave_shapes(images.shape[-2], images.shape[-1], config)
    s = config.n_scales_per_octave
    base_sigma, inc = level_sigmas(config)
    x = upsample2x(images) if config.double_image else images
    octaves: list[torch.Tensor] = []
    for o, (h, w) in enumerate(shapes):
        # Levels are written straight into the octave's stack (no torch.stack copy).
        oct_ = x.new_empty((x.shape[0], s + 3, h, w))
        if o == 0:
            gaussian_blur(x, base_sigma, out=oct_[:, 0])
        else:
            oct_[:, 0] = octaves[-1][:, s, ::2, ::2][:, :h, :w]
        for i, sig in enumerate(inc):
            gaussian_blur(oct_[:, i], sig, out=oct_[:, i + 1])
        octaves.append(oct_)
    return octaves


def build_dog_pyramid(gaussians: list[torch.Tensor]) -> list[torch.Tensor]:
    """D(x, y, σ(s, o)) = f(σ(s + 1, o)) − f(σ(s, o)) (eq. 3.6): ``(B, S + 2, H_o, W_o)``."""
    return [g[:, 1:] - g[:, :-1] for g in gaussians]


def build_dog_flat(gaussians: list[torch.Tensor]
                   ) -> tuple[torch.Tensor, list[torch.Tensor], FlatLayout]:
    """:func:`build_dog_pyramid` written into one flat ``(B, T)`` buffer.

    Returns ``(flat, octaves, layout)``; the octaves are views of ``flat`` with the same
    values as ``build_dog_pyramid`` and ``flatten_octaves`` of them (no concatenation).
    """
    if torch.is_grad_enabled() and gaussians[0].requires_grad:
        # out= is not differentiable (and in-place writes into views of one buffer
        # confuse autograd's view tracking): concatenate, then view.
        flat, layout = flatten_octaves(build_dog_pyramid(gaussians))
        views = [flat[:, int(o0):int(o0) + int(l * h * w)].view(-1, int(l), int(h), int(w))
                 for o0, l, h, w in zip(*layout)]
        return flat, views, layout
    b = gaussians[0].shape[0]
    shapes = [(g.shape[1] - 1,) + tuple(g.shape[2:]) for g in gaussians]
    flat, views, layout = flat_buffer(b, shapes, gaussians[0])
    for g, v in zip(gaussians, views):
        torch.sub(g[:, 1:], g[:, :-1], out=v)
    return flat, views, layout
