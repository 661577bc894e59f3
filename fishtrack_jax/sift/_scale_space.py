"""Gaussian and difference-of-Gaussian scale space (thesis §3.2.1, eq. 3.1-3.6).

Shapes (B frames, S = ``config.n_scales_per_octave``):

* input images ``(B, H, W)`` float32 in [0, 1];
* base image ``(B, H0, W0)``: ``(2H, 2W)`` when ``config.double_image`` else ``(H, W)``;
* Gaussian octave ``o``: ``(B, S + 3, H_o, W_o)`` with ``H_o = H0 // 2**o`` (each octave's
  first image is image S of the previous octave, taken every second sample starting at 0);
* DoG octave ``o``: ``(B, S + 2, H_o, W_o)`` (eq. 3.6).

The level blurs follow OpenCV exactly: the base image gets sqrt(σ0² − (2·assumed_blur)²)
(the doubled image carries twice the assumed blur), level i of an octave is level i − 1
blurred by sqrt(σ_i² − σ_{i−1}²), σ_i = σ0·2^(i/S) (incremental, eq. 3.1-3.2), each blur a
separable Gaussian (eq. 3.4-3.5) with OpenCV's kernel size ``round(8σ + 1) | 1`` and
reflect-101 borders.

The x pass of the separable blur is a block-Toeplitz matrix product, the y pass a sum of
row-shifted slices (see ``_blur_axis``). On this 2-core CPU one σ = 3.09 blur of a
1280×960 frame takes ~3.3 ms this way, ~4.7 ms as two products, ~10× that with
``lax.conv_general_dilated``; with both passes as shifted sums XLA fuses the chain of blurs
into huge kernels (40 s to compile a pyramid instead of ~4 s).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.plans import level_sigmas, octave_shapes  # shared static plan

__all__ = [
    "gaussian_kernel_1d",
    "upsample2x",
    "gaussian_blur",
    "octave_shapes",
    "level_sigmas",
    "build_gaussian_pyramid",
    "build_dog_pyramid",
]

def gaussian_kernel_1d(sigma: float) -> np.ndarray:
    """OpenCV's ``getGaussianKernel(round(8σ + 1) | 1, σ)`` for float images, float64."""
    ksize = int(round(sigma * 8 + 1)) | 1
    x = np.arange(ksize, dtype=np.float64) - (ksize - 1) / 2
    k = np.exp(-(x * x) / (2.0 * sigma * sigma))
    return k / k.sum()


def _reflect101_index(n: int, r: int) -> np.ndarray:
    """Source indices of a reflect-101 padded axis of length n + 2r (any r)."""
    idx = np.arange(-r, n + r)
    if n == 1:
        return np.zeros_like(idx)
    period = 2 * (n - 1)
    idx = np.mod(idx, period)
    return np.where(idx >= n, period - idx, idx)


def _toeplitz_block(k: np.ndarray, block: int) -> np.ndarray:
    """(2·block, block) matrix T with T[q + t, q] = k[t]: one output block from two input blocks."""
    t = np.zeros((2 * block, block), np.float32)
    for q in range(block):
        t[q:q + len(k), q] = k
    return t


#: Reflect-pad the x pass's rows by a concatenation of slices (the same samples as the
#: ``take`` of reflected indices; module-level so the A/B benchmark can switch it).
_PAD_BY_SLICES = True


def _reflect_pad_minor(x: Array, r: int, extra: int) -> Array:
    """``x`` reflect-101 padded by ``r`` samples on both ends of the last axis, then ``extra``
    zeros after: ``(..., r + n + r + extra)``.

    Where the reflection stays inside the row (r < n), it is the concatenation of the
    reversed border slices, the row and the zeros: copies of contiguous runs. The ``take``
    of reflected indices (the general form, any r) gives the same samples, but XLA CPU ran
    it as a per-sample gather fused with the zero padding (octave 0's pads ≈ 12 of the
    640×480 detector's ≈ 165 op-ms a frame at load 10). As slices the detector took 78.1
    instead of 80.4 CPU-ms a frame (batch 16, interleaved in one process, outputs
    bit-identical; docs/batch.md, round 18).
    """
    n = x.shape[-1]
    zeros = jnp.zeros(x.shape[:-1] + (extra,), x.dtype)
    if not _PAD_BY_SLICES or r >= n or n < 2:
        xp = jnp.take(x, jnp.asarray(_reflect101_index(n, r)), axis=-1)
        return jnp.concatenate([xp, zeros], axis=-1)
    if r == 0:
        return jnp.concatenate([x, zeros], axis=-1)
    left = lax.rev(lax.slice_in_dim(x, 1, r + 1, axis=-1), (x.ndim - 1,))
    right = lax.rev(lax.slice_in_dim(x, n - 1 - r, n - 1, axis=-1), (x.ndim - 1,))
    return jnp.concatenate([left, x, right, zeros], axis=-1)


def _blur_axis(x: Array, k: np.ndarray, axis: int) -> Array:
    """1-D convolution along ``axis`` (one of the last two), reflect-101 borders.

    * Along x (axis −1, the minor axis) a block-Toeplitz matrix product: the padded axis is
      cut into blocks of ``block`` ≥ max(16, 2r) samples and output block j is
      [input block j, input block j + 1] @ T. A shifted-slice sum along the minor axis
      reads unaligned vectors and measured slower.
    * Along y (axis −2), a sum of row-shifted slices of the reflect-padded input, the symmetric
      taps folded (k[r + t]·(x[i − t] + x[i + t])). Every slice is whole rows apart, so the
      sum is one vectorised loop with ~r + 1 multiply-adds per sample instead of the
      product's 2·block (≥ 64), and there is no pairs copy: ~30 % faster than the block
      product on a 1280×960 frame, ~13 % faster for the 640×480 detector (in-process A/B).
      The x-pass product in between keeps XLA from fusing successive blurs into one huge
      kernel (which took 40 s to compile).
    """
    r = len(k) // 2
    n = x.shape[axis]
    if axis in (-2, x.ndim - 2):
        xp = jnp.take(x, jnp.asarray(_reflect101_index(n, r)), axis=axis)
        kf = k.astype(np.float32)
        acc = float(kf[r]) * lax.slice_in_dim(xp, r, r + n, axis=-2)
        for t in range(1, r + 1):
            acc = acc + float(kf[r + t]) * (lax.slice_in_dim(xp, r - t, r - t + n, axis=-2)
                                            + lax.slice_in_dim(xp, r + t, r + t + n, axis=-2))
        return acc
    if axis not in (-1, x.ndim - 1):
        raise ValueError(f"_blur_axis blurs one of the last two axes, got axis {axis}")
    # Blocks of 16 where the kernel fits (2r <= 16: four of an octave's six blurs) cost a
    # quarter of the multiply-adds of 32: the pyramid + DoG of a 640x480 frame took 139 vs
    # 150 ms CPU in benchmarks/bench_sift_pyramid.py (interleaved A/B, load ~3.7).
    block = max(16, -(-2 * r // 8) * 8)
    t = jnp.asarray(_toeplitz_block(k.astype(np.float32), block))
    nb = -(-n // block)
    xp = _reflect_pad_minor(x, r, (nb + 1) * block - (n + 2 * r))
    a = xp.reshape(x.shape[:-1] + (nb + 1, block))
    pairs = jnp.concatenate([a[..., :-1, :], a[..., 1:, :]], axis=-1)
    out = pairs @ t
    return out.reshape(x.shape[:-1] + (nb * block,))[..., :n]


def gaussian_blur(x: Float[Array, "... H W"], sigma: float) -> Float[Array, "... H W"]:
    """Separable Gaussian blur of the last two axes (eq. 3.4-3.5), reflect-101 borders.

    Args:
        x: images ``(..., H, W)``.
        sigma: standard deviation in samples (static Python float).

    Returns:
        The blurred images, same shape and dtype; matches ``cv2.GaussianBlur(x, (0, 0), σ)``.
    """
    k = gaussian_kernel_1d(float(sigma))
    return _blur_axis(_blur_axis(x, k, x.ndim - 1), k, x.ndim - 2)


def upsample2x(images: Float[Array, "B H W"]) -> Float[Array, "B 2H 2W"]:
    """Bilinear ×2 expansion with the exact half-pixel mapping (§3.2.1).

    Output sample u takes the input at (u + 0.5)/2 − 0.5, clamped at the edges: even
    outputs are 0.75·I[k] + 0.25·I[k − 1], odd ones 0.75·I[k] + 0.25·I[k + 1]. Equal to
    ``cv2.resize(img, (2W, 2H), interpolation=cv2.INTER_LINEAR)``.
    """

    def up(x: Array, axis: int) -> Array:
        n = x.shape[axis]
        prev = jnp.take(x, jnp.asarray(np.maximum(np.arange(n) - 1, 0)), axis=axis)
        nxt = jnp.take(x, jnp.asarray(np.minimum(np.arange(n) + 1, n - 1)), axis=axis)
        even = 0.75 * x + 0.25 * prev
        odd = 0.75 * x + 0.25 * nxt
        y = jnp.stack([even, odd], axis=axis + 1)
        shape = list(x.shape)
        shape[axis] = 2 * n
        return y.reshape(shape)

    return up(up(images, images.ndim - 1), images.ndim - 2)


def gaussian_levels(images: Float[Array, "B H W"],
                    config: SiftConfig) -> list[list[Float[Array, "B Ho Wo"]]]:
    """The levels of :func:`build_gaussian_pyramid`, unstacked: a list over octaves of S + 3
    ``(B, H_o, W_o)`` arrays. The detector reads them unstacked, because a stack is a copy of
    every level (and XLA materialised it once more for each shifted slice of it)."""
    shapes = octave_shapes(images.shape[-2], images.shape[-1], config)
    s = config.n_scales_per_octave
    base_sigma, inc = level_sigmas(config)
    x = upsample2x(images) if config.double_image else images
    octaves: list[list[Array]] = []
    for o, (h, w) in enumerate(shapes):
        if o == 0:
            x = gaussian_blur(x, base_sigma)
        else:
            x = octaves[-1][s][:, ::2, ::2][:, :h, :w]
        levels = [x]
        for sig in inc:
            levels.append(gaussian_blur(levels[-1], sig))
        octaves.append(levels)
    return octaves


def build_gaussian_pyramid(images: Float[Array, "B H W"],
                           config: SiftConfig) -> list[Float[Array, "B L Ho Wo"]]:
    """Gaussian scale space f(x, y, σ(o, s)) (eq. 3.1-3.2): a list over octaves of
    ``(B, S + 3, H_o, W_o)`` arrays (level s has blur σ0·2^(s/S) in octave samples)."""
    return [jnp.stack(levels, axis=1) for levels in gaussian_levels(images, config)]


def build_dog_pyramid(gaussians: list[Float[Array, "B L Ho Wo"]]
                      ) -> list[Float[Array, "B L1 Ho Wo"]]:
    """D(x, y, σ(s, o)) = f(σ(s + 1, o)) − f(σ(s, o)) (eq. 3.6): ``(B, S + 2, H_o, W_o)``."""
    return [g[:, 1:] - g[:, :-1] for g in gaussians]
