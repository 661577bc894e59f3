"""Even-symmetric Gabor kernels, banks and batched filtering (thesis §2.3, eq. 2.10–2.12, §2.4).

The kernel is eq. 2.12 with the ½ that the thesis's h_y drops::

    h(x, y) = exp(−x_φ² / 2σx²) · cos(2π x_φ / T) · exp(−y_φ² / 2σy²)
    x_φ = x cos φ + y sin φ,   y_φ = −x sin φ + y cos φ                 (eq. 2.11)

on a ksize × ksize grid of pixel offsets x (columns) and y (rows, down), centre at
(ksize // 2, ksize // 2). Matching peers: ``cv2.getGaborKernel((k, k), σx, φ, T, σx/σy, 0)``
is the same array; ``skimage.filters.gabor_kernel(1/T, φ, sigma_x=σx, sigma_y=σy)`` is
complex with real part h / (2π σx σy) on its own grid size.

The float parameters are traced (``GaborParams``), so ``jax.grad`` flows through σx, σy, T and
φ; the kernel size and bank size are static ints, so changing a float never recompiles.
Filtering is correlation (as ``cv2.filter2D``; for these point-symmetric kernels it equals
convolution) with a reflect-101 border (OpenCV's default), by FFT over the batch and bank.
"""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from fishtrack.core.config.features import GaborConfig, ProjectionConfig
from fishtrack.core.types import GaborParams  # one definition for both backends

__all__ = [
    "GaborParams",
    "params_from_config",
    "gabor_kernel",
    "gabor_bank",
    "filter2d",
    "gabor_filter",
    "normalize_response",
    "hard_threshold",
    "soft_threshold",
]


def params_from_config(config: GaborConfig | None = None) -> GaborParams:
    """The bank's (orientations × periods) parameters from a ``GaborConfig``, as (K,) arrays.

    Orientation varies fastest: filter k has orientation index k % n_orientations and period
    index k // n_orientations.
    """
    cfg = config or GaborConfig()
    phis, ts = [], []
    for t in cfg.bank_periods:
        for phi in cfg.bank_orientations:
            phis.append(phi)
            ts.append(t)
    k = len(phis)
    f32 = jnp.float32
    return GaborParams(
        sigma_x=jnp.full((k,), cfg.sigma_x, f32),
        sigma_y=jnp.full((k,), cfg.sigma_y, f32),
        period=jnp.asarray(ts, f32),
        orientation=jnp.asarray(phis, f32),
        phase=jnp.full((k,), cfg.carrier_phase, f32),
    )


def gabor_kernel(
    sigma_x: float | jax.Array,
    sigma_y: float | jax.Array,
    period: float | jax.Array,
    orientation: float | jax.Array,
    ksize: int = 31,
    zero_mean: bool = False,
    phase: float | jax.Array = GaborConfig.carrier_phase,
) -> Float[Array, "k k"]:
    """One even-symmetric Gabor kernel, eq. 2.12 (with the ½ in h_y).

    Args:
        sigma_x, sigma_y: σx, σy in pixels (> 0); scalars, may be traced.
        period: T in pixels (thesis 8; its "T = 1/8" is the frequency).
        orientation: φ in radians.
        ksize: odd kernel side (static).
        zero_mean: subtract ``mean(h)/mean(w)·w`` (w the Gaussian envelope) so that the
            kernel sums to 0 — removes the DC gain exp(−2π²σx²/T²) of the thesis's filter.
        phase: ψ in radians, cos(2π x_φ / T + ψ) (``cv2.getGaborKernel``'s psi); 0, the
            default, is the even filter of eq. 2.12.

    Returns:
        (ksize, ksize) float32; row index is y + ksize//2, column index x + ksize//2.
    """
    if int(ksize) % 2 != 1 or int(ksize) < 1:
        raise ValueError(f"gabor_kernel: ksize must be a positive odd int, got {ksize}")
    r = int(ksize) // 2
    # float32 normally; float64 when the parameters are (x64 gradient checks).
    dt = jnp.result_type(*(jnp.asarray(v) for v in (sigma_x, sigma_y, period, orientation)))
    dt = dt if jnp.issubdtype(dt, jnp.floating) else jnp.float32
    coords = jnp.arange(-r, r + 1, dtype=dt)
    y = coords[:, None]
    x = coords[None, :]
    c = jnp.cos(orientation)
    s = jnp.sin(orientation)
    xp = x * c + y * s  # eq. 2.11
    yp = -x * s + y * c
    env = jnp.exp(-0.5 * (xp**2 / sigma_x**2 + yp**2 / sigma_y**2))  # eq. 2.10, ½ included
    h = env * jnp.cos(2.0 * math.pi * xp / period + phase)  # eq. 2.12 (ψ = 0)
    if zero_mean:
        h = h - env * (jnp.sum(h) / jnp.sum(env))
    return h


def gabor_bank(
    params: GaborParams | GaborConfig | None = None, ksize: int = 31, zero_mean: bool = False
) -> Float[Array, "K k k"]:
    """A bank of kernels, one per entry of ``params`` (or of the config's bank).

    Args:
        params: ``GaborParams`` with (K,) fields, or a ``GaborConfig`` (whose ksize and
            zero_mean then override the arguments), or None for the thesis filter.
        ksize, zero_mean: as in ``gabor_kernel`` when params is ``GaborParams``.

    Returns:
        (K, ksize, ksize) float32 (float64 for float64 params).
    """
    if params is None or isinstance(params, GaborConfig):
        cfg = params or GaborConfig()
        ksize, zero_mean = cfg.ksize, cfg.zero_mean
        params = params_from_config(cfg)
    def fn(sx, sy, t, phi, psi):
        return gabor_kernel(sx, sy, t, phi, ksize, zero_mean, psi)

    sx = jnp.atleast_1d(params.sigma_x)
    return jax.vmap(fn)(
        sx,
        jnp.atleast_1d(params.sigma_y),
        jnp.atleast_1d(params.period),
        jnp.atleast_1d(params.orientation),
        jnp.broadcast_to(jnp.asarray(params.phase, sx.dtype), sx.shape),  # scalar ψ: one for all
    )


def filter2d(
    images: Float[Array, "B H W"],
    kernels: Float[Array, "K kh kw"],
    border: str = "reflect",
    method: str = "fft",
) -> Float[Array, "B K H W"]:
    """2-D correlation of each image with each kernel, same size out (``cv2.filter2D``).

    out[b, k, i, j] = Σ_{u,v} kernel[k, u, v] · img[b, i + u − kh//2, j + v − kw//2], with the
    image extended by reflect-101 (``border="reflect"``, OpenCV's BORDER_DEFAULT / BORDER_
    REFLECT_101: …cb|abc…) or zeros (``border="constant"``).

    Args:
        images: (B, H, W) float.
        kernels: (K, kh, kw) float, odd sides.
        border: "reflect" or "constant".
        method: "fft" (batched real FFT over the padded frame; fastest on CPU for 31×31
            kernels) or "direct" (``lax.conv_general_dilated``).

    Returns:
        (B, K, H, W), float32 (float64 when both inputs are float64).
    """
    if images.ndim != 3:
        raise ValueError(f"filter2d: expected (B, H, W), got shape {images.shape}")
    if kernels.ndim != 3 or kernels.shape[1] % 2 != 1 or kernels.shape[2] % 2 != 1:
        raise ValueError(f"filter2d: expected (K, kh, kw) with odd sides, got {kernels.shape}")
    b, h, w = images.shape
    _, kh, kw = kernels.shape
    ry, rx = kh // 2, kw // 2
    if border == "reflect":
        if ry >= h or rx >= w:
            raise ValueError(f"filter2d: kernel {kh}x{kw} too large for {h}x{w} reflect border")
        padded = jnp.pad(images, ((0, 0), (ry, ry), (rx, rx)), mode="reflect")
    elif border == "constant":
        padded = jnp.pad(images, ((0, 0), (ry, ry), (rx, rx)))
    else:
        raise ValueError(f"filter2d: border must be 'reflect' or 'constant', got {border!r}")
    dt = jnp.result_type(padded.dtype, kernels.dtype, jnp.float32)
    padded = padded.astype(dt)
    kernels = kernels.astype(dt)
    if method == "direct":
        out = jax.lax.conv_general_dilated(
            padded[:, None], kernels[:, None], (1, 1), "VALID",
            dimension_numbers=("NCHW", "OIHW", "NCHW"),
            precision=jax.lax.Precision.HIGHEST,
        )
        return out
    if method != "fft":
        raise ValueError(f"filter2d: method must be 'fft' or 'direct', got {method!r}")
    # Fast FFT lengths (2^a 3^b 5^c >= n), as OpenCV's own DFT-based filters pad.
    ny, nx = cv2.getOptimalDFTSize(h + kh - 1), cv2.getOptimalDFTSize(w + kw - 1)
    # Correlation through the FFT: corr = IFFT(F(P) · conj(F(K))). Indices i + u stay below
    # h + kh − 1 ≤ ny, so the circular wrap never reaches the kept (h, w) corner.
    fp = jnp.fft.rfft2(padded, s=(ny, nx))  # (B, ny, nx//2+1)
    fk = jnp.conj(jnp.fft.rfft2(kernels, s=(ny, nx)))  # (K, ny, nx//2+1)
    prod = fp[:, None, :, :] * fk[None, :, :, :]
    out = jnp.fft.irfft2(prod, s=(ny, nx))[:, :, :h, :w]
    return out.astype(dt)


def gabor_filter(
    images: Float[Array, "B H W"],
    config: GaborConfig | None = None,
    params: GaborParams | None = None,
    method: str = "fft",
) -> Float[Array, "B H W"]:
    """Filter frames with the config's Gabor filter or bank and combine the bank (§2.3).

    With ``polarity == −1`` the inverted image 1 − I is filtered, so dark stripes (the fish's
    lateral band and tail band) give high responses. A bank's responses are combined by the
    maximum over filters.

    Args:
        images: (B, H, W) float in [0, 1] (the pre-processed frames).
        config: ``GaborConfig`` (static: ksize, zero_mean, polarity, bank size).
        params: traced float parameters (K,) overriding the config's floats (for gradients);
            K must equal ``config.bank_size``.
        method: "fft" or "direct", see ``filter2d``.

    Returns:
        (B, H, W) float32 raw response (not normalised).
    """
    cfg = config or GaborConfig()
    if params is None:
        params = params_from_config(cfg)
    kernels = gabor_bank(params, cfg.ksize, cfg.zero_mean)
    x = 1.0 - images if cfg.polarity < 0 else images
    resp = filter2d(x, kernels, border="reflect", method=method)
    return jnp.max(resp, axis=1)


def normalize_response(
    response: Float[Array, "B H W"], eps: float = 1e-4
) -> tuple[Float[Array, "B H W"], Float[Array, "B"]]:
    """Min–max normalise each frame's response to [0, 1] (§2.4: "the normalised response").

    Returns:
        (normalised (B, H, W), span max − min (B,)). A span below eps (a flat frame) maps to
        zeros; the caller marks such frames invalid.
    """
    lo = jnp.min(response, axis=(1, 2), keepdims=True)
    hi = jnp.max(response, axis=(1, 2), keepdims=True)
    span = hi - lo
    safe = jnp.where(span > eps, span, 1.0)
    out = jnp.where(span > eps, (response - lo) / safe, 0.0)
    return out, span[:, 0, 0]


def hard_threshold(response: jax.Array, threshold: float = ProjectionConfig.threshold) -> jax.Array:
    """Binary image of §2.4: 1 where response > threshold, else 0 (float32)."""
    return (response > threshold).astype(jnp.float32)


def soft_threshold(
    response: jax.Array, threshold: float | jax.Array = ProjectionConfig.threshold, temperature: float | jax.Array = 0.02
) -> jax.Array:
    """Differentiable twin of ``hard_threshold``: sigmoid((response − threshold) / temperature).

    As temperature → 0 it tends to the hard threshold (0.5 exactly at the threshold).
    """
    return jax.nn.sigmoid((response - threshold) / temperature)
