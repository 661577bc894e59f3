"""Image pre-processing of the feature path (thesis §2.2): grayscale, contrast stretch, equalise.

All functions are batched: colour images (B, H, W, 3) RGB or gray images (B, H, W), float32 in
[0, 1]. They are pure and jit-compatible; shape-determining settings (histogram sizes) are
Python ints.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from fishtrack.core.config.features import PreprocessConfig
from fishtrack.core.equations import THESIS_GRAY_WEIGHTS

__all__ = [
    "grayscale",
    "histogram",
    "percentiles",
    "contrast_stretch",
    "equalize_hist",
    "preprocess",
]



def _check_gray(images: jax.Array, name: str) -> None:
    if images.ndim != 3:
        raise ValueError(f"{name}: expected gray images (B, H, W), got shape {images.shape}")
    if not jnp.issubdtype(images.dtype, jnp.floating):
        raise TypeError(f"{name}: expected float images in [0, 1], got dtype {images.dtype}")


def grayscale(
    images: Float[Array, "B H W 3"], weights: tuple[float, float, float] = THESIS_GRAY_WEIGHTS
) -> Float[Array, "B H W"]:
    """Luminance I = T·c of eq. 2.1, I = 0.30 R + 0.59 G + 0.11 B by default.

    Args:
        images: (B, H, W, 3) RGB, float in [0, 1].
        weights: (w_R, w_G, w_B); pass (0.299, 0.587, 0.114) for OpenCV's ``cvtColor``.

    Returns:
        (B, H, W) float32 gray images.

    Raises:
        ValueError: not (B, H, W, 3). TypeError: not floating point.
    """
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"grayscale: expected (B, H, W, 3) RGB, got shape {images.shape}")
    if not jnp.issubdtype(images.dtype, jnp.floating):
        raise TypeError(f"grayscale: expected float images in [0, 1], got {images.dtype}")
    x = images.astype(jnp.float32)
    # An elementwise weighted sum fuses with its neighbours; an einsum becomes a slow dot.
    return x[..., 0] * weights[0] + x[..., 1] * weights[1] + x[..., 2] * weights[2]


def histogram(images: Float[Array, "B H W"], bins: int) -> Float[Array, "B L"]:
    """Per-frame histogram h(r_k) = n_k of eq. 2.2 over [0, 1] with ``bins`` levels.

    Level k holds the values that round to k / (bins − 1), so for images made from 8-bit data
    (u / 255) and bins = 256 level k counts exactly the pixels whose byte was k. Values outside
    [0, 1] are clipped.

    Returns:
        (B, bins) float32 counts.
    """
    _check_gray(images, "histogram")
    return _counts(_levels(images, bins).reshape(images.shape[0], -1), bins)


def _levels(images: jax.Array, levels: int) -> jax.Array:
    # Round-to-nearest quantisation: x = k/(L-1) is level k exactly.
    x = jnp.clip(jnp.nan_to_num(images, nan=0.0), 0.0, 1.0)
    return jnp.clip(jnp.floor(x * (levels - 1) + 0.5), 0, levels - 1).astype(jnp.int32)


def percentiles(
    images: Float[Array, "B H W"], qs: tuple[float, ...], bins: int = 4096
) -> Float[Array, "B Q"]:
    """Percentiles of each frame read from a ``bins``-level histogram (for eq. 2.3).

    Linear interpolation between histogram levels, numpy's default ("linear") definition
    on the quantised values: the error against ``numpy.percentile`` is at most one level,
    1 / (bins − 1).

    Args:
        images: (B, H, W) float in [0, 1].
        qs: percentiles in [0, 100].
        bins: histogram size (static).

    Returns:
        (B, len(qs)) float32.
    """
    h = histogram(images, bins)
    cdf = jnp.cumsum(h, axis=1)  # (B, L): number of values <= level k
    n = cdf[:, -1:]
    q = jnp.asarray(qs, jnp.float32)[None, :] / 100.0  # (1, Q)
    # numpy "linear": position p = q (n − 1) in the sorted array; value = sorted[floor p]
    # interpolated to sorted[floor p + 1]. sorted[i] is the first level with cdf > i.
    pos = q * (n - 1.0)
    lo = jnp.floor(pos)
    frac = pos - lo

    def order_stat(i: jax.Array) -> jax.Array:  # (B, Q) indices -> (B, Q) levels
        # compare_all: the count of cdf values <= i, one pass over the bins, where the
        # default binary search is a while loop of ~12 small steps per call; the same index.
        return jax.vmap(lambda c, ii: jnp.searchsorted(c, ii, side="right",
                                                       method="compare_all"))(cdf, i)

    v0 = order_stat(lo).astype(jnp.float32)
    v1 = order_stat(jnp.minimum(lo + 1.0, n - 1.0)).astype(jnp.float32)
    return (v0 + frac * (v1 - v0)) / (bins - 1)


def contrast_stretch(
    images: Float[Array, "B H W"],
    low_percentile: float = PreprocessConfig.low_percentile,
    high_percentile: float = PreprocessConfig.high_percentile,
    bins: int = 4096,
    eps: float = 1e-6,
) -> tuple[Float[Array, "B H W"], Float[Array, "B"]]:
    """Linear contrast stretch of eq. 2.3 with a, b the frame's percentiles, c = 0, d = 1.

    g = (d − c) / (b − a) · (f − a) + c, clipped to [0, 1]; a and b are the
    ``low_percentile`` and ``high_percentile`` of the frame (§2.2.2: 5th and 95th).

    Args:
        images: (B, H, W) float in [0, 1].
        low_percentile, high_percentile: percentiles for a and b.
        bins: histogram size for the percentiles (static).
        eps: b − a is floored at eps (a flat frame maps to 0 instead of NaN).

    Returns:
        (stretched (B, H, W), spread b − a (B,)); a spread near 0 marks a flat frame.
    """
    _check_gray(images, "contrast_stretch")
    ab = percentiles(images, (low_percentile, high_percentile), bins)
    a = ab[:, 0, None, None]
    spread = ab[:, 1] - ab[:, 0]
    scale = 1.0 / jnp.maximum(spread, eps)[:, None, None]
    return jnp.clip((images - a) * scale, 0.0, 1.0), spread


def equalize_hist(
    images: Float[Array, "B H W"], levels: int = 256, subtract_min: bool = True
) -> Float[Array, "B H W"]:
    """Histogram equalisation, eq. 2.5: s_k = Σ_{i≤k} n_i / N, per frame.

    Input values are quantised to ``levels`` grey levels (round to nearest). With
    ``subtract_min`` (default) the map is (cdf_k − cdf_min) / (N − cdf_min) rounded to the
    ``levels`` grid — OpenCV's ``equalizeHist`` for 8-bit images; with False it is eq. 2.5
    literally, cdf_k / N, rounded to the grid. A frame with a single level maps to that level.

    Args:
        images: (B, H, W) float in [0, 1].
        levels: grey levels L (thesis: 256), static.
        subtract_min: OpenCV's convention (True) or eq. 2.5 as written (False).

    Returns:
        (B, H, W) float32 in [0, 1], on the grid k / (L − 1).
    """
    _check_gray(images, "equalize_hist")
    return _apply_lut(images, _equalize_lut(images, levels, subtract_min), levels)


def _equalize_lut(images: jax.Array, levels: int, subtract_min: bool) -> jax.Array:
    """(B, levels) float32: ``equalize_hist``'s map from grey level k to its output value."""
    b = images.shape[0]
    flat = _levels(images, levels).reshape(b, -1)
    hist = _counts(flat, levels)
    cdf = jnp.cumsum(hist, axis=1)
    n = cdf[:, -1:]
    if subtract_min:
        # cdf at the first non-empty level (OpenCV's hist[i_min]).
        cmin = jnp.min(jnp.where(hist > 0, cdf, n), axis=1, keepdims=True)
        denom = n - cmin
        single = denom <= 0
        lut = (cdf - cmin) / jnp.where(single, 1.0, denom)
        # A one-level frame keeps its level (OpenCV sets dst to i_min).
        ident = jnp.arange(levels, dtype=jnp.float32)[None, :] / (levels - 1)
        lut = jnp.where(single, ident, lut)
    else:
        lut = cdf / n
    return jnp.round(lut * (levels - 1)) / (levels - 1)


def _apply_lut(images: jax.Array, lut: jax.Array, levels: int) -> jax.Array:
    """(B, H, W) float32: each pixel's grey level (``_levels``) looked up in its frame's ``lut``
    (B, levels)."""
    flat = _levels(images, levels).reshape(images.shape[0], -1)
    # _levels clips to [0, levels − 1]: no out-of-range index, so no bounds check.
    out = jnp.take_along_axis(lut, flat, axis=1, mode="promise_in_bounds")
    return out.reshape(images.shape).astype(jnp.float32)


def preprocess(
    images: jax.Array, config: PreprocessConfig | None = None
) -> tuple[Float[Array, "B H W"], Float[Array, "B"]]:
    """The §2.2 chain: grayscale (if colour) → contrast stretch → histogram equalisation.

    Args:
        images: (B, H, W, 3) RGB or (B, H, W) gray, float in [0, 1].
        config: ``PreprocessConfig`` (thesis defaults when None).

    Returns:
        (enhanced (B, H, W) float32 in [0, 1], spread (B,) the stretch interval b − a; with
        stretching off, the frame's max − min).
    """
    cfg = config or PreprocessConfig()
    gray = grayscale(images, cfg.gray_weights) if images.ndim == 4 else images
    _check_gray(gray, "preprocess")
    gray = gray.astype(jnp.float32)
    if cfg.stretch:
        gray, spread = contrast_stretch(
            gray, cfg.low_percentile, cfg.high_percentile, cfg.percentile_bins
        )
    else:
        spread = jnp.max(gray, axis=(1, 2)) - jnp.min(gray, axis=(1, 2))
    if cfg.equalize:
        gray = equalize_hist(gray, cfg.levels, cfg.equalize_subtract_min)
    return gray, spread


def _counts(flat: jax.Array, bins: int) -> jax.Array:
    """(B, bins) float32 counts of the levels ``flat`` (B, N) int32: a one-frame batch (the
    feature path's per-frame loop) scatters with 1-D indices instead of vmap's (batch, level)
    pairs, whose index array XLA built in a scalar loop. Counts are exact either way."""
    ones = jnp.ones(flat.shape[1], jnp.float32)
    if flat.shape[0] == 1:
        return jnp.zeros(bins, jnp.float32).at[flat[0]].add(ones)[None]
    return jax.vmap(lambda f: jnp.zeros(bins, jnp.float32).at[f].add(ones))(flat)
