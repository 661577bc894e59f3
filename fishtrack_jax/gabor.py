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
convolution) with a reflect-101 border (OpenCV's default), by FFT over the batch and bank: one
forward real FFT a frame shared by the bank, one real inverse a (frame, filter), the bank's
maximum fused with the crop, a few frames an inverse-FFT call (what was measured and kept,
and what not: ``_correlate_frames``). ``filter2d_stream`` keeps batches in flight on several
devices, each batch whole on one (the way to fill two CPU cores with this op).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Iterable, Iterator, Sequence

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec
from jaxtyping import Array, Float

from fishtrack.core.config.features import GaborConfig, GaborFftConfig, ProjectionConfig
from fishtrack.core.types import GaborParams  # one definition for both backends

from .sharding import frame_mesh

__all__ = [
    "GaborParams",
    "params_from_config",
    "gabor_kernel",
    "gabor_bank",
    "fft_sizes",
    "filter2d",
    "filter2d_stream",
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


def fft_sizes(h: int, w: int, kh: int, kw: int) -> tuple[int, int]:
    """FFT lengths (ny, nx) for correlating an h × w frame with a kh × kw kernel.

    The smallest 2^a 3^b 5^c ≥ h + kh − 1 and ≥ w + kw − 1 (``cv2.getOptimalDFTSize``, which
    OpenCV's own DFT-based filters use): no circular wrap reaches the kept h × w corner. Measured
    against other lengths at 640×480 (512×675 vs 512×700/720/768, 540×675; ducc, one thread)
    and 320×240 (270×360 vs 270×350/375/384, 288×360): none was faster by more than the
    noise; powers of two were up to 2× slower (cache-set conflicts of 2^k strides).
    """
    return cv2.getOptimalDFTSize(h + kh - 1), cv2.getOptimalDFTSize(w + kw - 1)


def _fft_input(images: jax.Array, ry: int, rx: int, ny: int, nx: int, border: str) -> jax.Array:
    """(B, ny, nx): the frame with its ry/rx border (reflect-101 or zeros) in the top-left
    corner and zeros to the FFT size, written by concatenates of (reversed) slices that XLA
    fuses into one pass; ``jnp.pad(mode="reflect")`` then the FFT's zero padding took three
    passes (~8 % of ``filter2d`` at 640×480, batch 8, 8 filters; identical values)."""
    b, h, w = images.shape
    dt = images.dtype
    if border == "reflect":  # reflect-101: row −i is row i, row h−1+i is row h−1−i
        top = jnp.flip(images[:, 1 : ry + 1], axis=1)
        bottom = jnp.flip(images[:, h - 1 - ry : h - 1], axis=1)
    else:
        top = bottom = jnp.zeros((b, ry, w), dt)
    rows = jnp.concatenate([top, images, bottom, jnp.zeros((b, ny - h - 2 * ry, w), dt)], axis=1)
    if border == "reflect":
        left = jnp.flip(rows[:, :, 1 : rx + 1], axis=2)
        right = jnp.flip(rows[:, :, w - 1 - rx : w - 1], axis=2)
    else:
        left = right = jnp.zeros((b, ny, rx), dt)
    return jnp.concatenate([left, rows, right, jnp.zeros((b, ny, nx - w - 2 * rx), dt)], axis=2)


def _check_filter_args(images, kernels, border: str, method: str) -> None:
    if images.ndim != 3:
        raise ValueError(f"filter2d: expected (B, H, W), got shape {images.shape}")
    if kernels.ndim != 3 or kernels.shape[1] % 2 != 1 or kernels.shape[2] % 2 != 1:
        raise ValueError(f"filter2d: expected (K, kh, kw) with odd sides, got {kernels.shape}")
    if border not in ("reflect", "constant"):
        raise ValueError(f"filter2d: border must be 'reflect' or 'constant', got {border!r}")
    if method not in ("fft", "direct"):
        raise ValueError(f"filter2d: method must be 'fft' or 'direct', got {method!r}")
    h, w = images.shape[1], images.shape[2]
    kh, kw = kernels.shape[1], kernels.shape[2]
    if border == "reflect" and (kh // 2 >= h or kw // 2 >= w):
        raise ValueError(f"filter2d: kernel {kh}x{kw} too large for {h}x{w} reflect border")


def _kernel_spectra(kernels, ny: int, nx: int) -> jax.Array:
    """(K, ny, nx//2+1): conj(F(kernel)) at the FFT size, the correlation's multiplier."""
    return jnp.conj(jnp.fft.rfft2(kernels, s=(ny, nx)))


def _correlate_frames(images, kernels, border: str, combine, pair: bool | None = None,
                      spectra: jax.Array | None = None) -> jax.Array:
    """``combine(full, offset)`` for each frame, where ``full`` (n, K, ny, nx) is the circular
    correlation at the FFT size of n frames with the bank and ``offset`` (n, K) the constant
    to add to it (``full[..., :h, :w] + offset`` is ``filter2d``); frames go through
    ``lax.map`` in chunks of ``_frames_per_fft_chunk(K)``.

    One forward real FFT per frame, shared by every filter (the bank's K spectra are taken
    once per call, or given: ``spectra``, ``_kernel_spectra`` of ``kernels`` at this FFT size,
    used when no filters are paired), a real inverse FFT per (frame, filter) (or, with
    ``pair``, a complex one per (frame, pair of filters)). Correlation: IFFT(F(P)·conj(F(K)));
    indices i + u stay below h + kh − 1 ≤ ny, so the wrap never reaches the kept corner.

    Why chunks: ducc's multi-axis inverse transforms the whole batch along one axis before
    the next, so a (B·K)-transform call streams B·K spectra through memory twice; at 640×480
    the inverse of 64 spectra cost 5.5–6.1 ms CPU each against 2.3–2.9 ms in calls of 8
    (same run, load 14); chunked, ``filter2d`` at batch 8 × 8 filters fell from 9.4–10.6 to
    6.5–6.9 ms CPU a (frame, filter) (load 9–11). XLA:CPU's FFT thunk runs ducc without a
    thread pool (``FftThunk`` passes no run options), and chunks of one program do not run
    concurrently, so the second core is reached only through a second CPU device
    (``_split_over_devices``).
    Two filters a complex inverse (``GaborFftConfig.pair_filters``, **off**; ``pair``
    overrides it): r₁ + i·r₂ = IFFT(F·(conj K₁ + i·conj K₂)) for the real responses r₁, r₂,
    from the frame's full spectrum F (its real FFT completed by Hermitian symmetry); the same
    flops as two real inverses, 1.12× less CPU for ``filter2d`` and 1.06× for the feature
    path (round 14, interleaved A/Bs at load 7–8; an earlier round's try had measured it
    within the noise), but its results vary by an ulp from run to run (seen: one evidence
    mean of one frame in 480, 3e-8), which the resumable runs' byte-for-byte contract cannot
    take; the real inverses gave the same bytes every time.
    Measured and not kept (640×480, 8 filters, batch 8, ducc FFT on one thread, CPU time):
    1-D passes pruning the cropped rows (−6 %
    at 640×480, +23 % at 320×240), overlap-save tiles of 90–270 rows or 128² (equal to 2×
    slower: more flops, gathers), and SVD low-rank 1-D passes (the rotated anisotropic
    kernels of the thesis and tuned banks need rank 9–25 for an error bound Σσᵢ‖uᵢ‖₁‖vᵢ‖₁ of
    5e-6 on [0, 1] images: > 550 MACs a pixel against ~20 flops a pixel for the FFT).
    """
    b, h, w = images.shape
    k, kh, kw = kernels.shape
    dt = jnp.result_type(images.dtype, kernels.dtype, jnp.float32)
    ny, nx = fft_sizes(h, w, kh, kw)
    images = images.astype(dt)
    kernels = kernels.astype(dt)
    pairs = k // 2 if (_PAIR_FILTERS if pair is None else pair) else 0
    if spectra is not None and not pairs:
        fk = spectra.astype(jnp.result_type(dt, jnp.complex64))
    else:
        fk = _kernel_spectra(kernels[2 * pairs:], ny, nx)  # the filters of real inverses
    if pairs:  # (pairs, ny, nx): conj(F(K₁)) + i·conj(F(K₂)), the full (two-sided) spectra
        full_k = jnp.conj(jnp.fft.fft2(kernels[: 2 * pairs], s=(ny, nx)))
        fk2 = full_k[0::2] + 1j * full_k[1::2]
    ksum = jnp.sum(kernels, axis=(1, 2))

    def chunk(frames):  # (n, h, w) -> combine(...)
        # Filter the frame minus its mean c and add c·Σk back (exact for the reflect border,
        # whose pixels are the frame's: correlation is linear, and the zeros beyond the border
        # never reach the kept corner; a zero border would not stay zero, so it keeps c = 0).
        # The FFT's rounding error grows with the signal's magnitude, which the DC term
        # dominates: against cv2.filter2D in float64 at 640×480 (photographs, noise frames)
        # 8.9e-6 fell to 5.8e-6.
        n = frames.shape[0]
        mean = (jnp.mean(frames, axis=(1, 2)) if border == "reflect"
                else jnp.zeros((n,), dt))
        padded = _fft_input(frames - mean[:, None, None], kh // 2, kw // 2, ny, nx, border)
        fp = jnp.fft.rfft2(padded)  # (n, ny, nx//2+1)
        parts = []
        if pairs:  # r₁ + i·r₂ = IFFT(F·(conj K₁ + i·conj K₂)), F the frame's whole spectrum
            z = jnp.fft.ifft2(_full_spectrum(fp, nx)[:, None] * fk2[None])  # (n, pairs, ny, nx)
            parts.append(jnp.stack([z.real, z.imag], axis=2).reshape(n, 2 * pairs, ny, nx))
        if k > 2 * pairs:
            parts.append(jnp.fft.irfft2(fp[:, None, :, :] * fk[None, :, :, :], s=(ny, nx)))
        full = (parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=1)).astype(dt)
        return combine(full, mean[:, None] * ksum[None, :])

    per = _frames_per_fft_chunk(k)
    if b <= per:
        return chunk(images)
    if per == 1:  # a frame a step: scan the frames as they are (round 18)
        # ``batch_size=1`` reshaped them to (B, 1, H, W) in a layout of XLA's choosing, a copy
        # of the batch into the loop (9.8 MB at 640×480, batch 8) which kept the scratch above
        # glibc's 32 MB mmap ceiling: 29,700 page faults a call against 19,200 now, ``filter2d``
        # (8 filters) 130.5 → 121.3 CPU-ms a batch, the bank's maximum 109.4 → 102.7, the same
        # bits (docs/batch.md, "Round 18").
        return jax.lax.map(lambda f: _squeeze0(chunk(f[None])), images)
    # lax.map's batch_size vmaps ``chunk`` over ``per`` frames a step (and the remainder).
    return jax.lax.map(lambda f: _squeeze0(chunk(f[None])), images, batch_size=per)


#: ``GaborFftConfig.pair_filters``: read when a program is traced.
_PAIR_FILTERS = GaborFftConfig().pair_filters


def _full_spectrum(half: jax.Array, nx: int) -> jax.Array:
    """(…, ny, nx) spectrum of a real array from its ``rfft2`` (…, ny, nx//2+1), by Hermitian
    symmetry: X[u, v] = conj(X[−u mod ny, nx − v]) for the columns v > nx // 2."""
    tail = jnp.conj(jnp.flip(half[..., 1 : nx - nx // 2], axis=-1))  # columns nx−v, v descending
    tail = jnp.roll(jnp.flip(tail, axis=-2), 1, axis=-2)  # rows −u mod ny
    return jnp.concatenate([half, tail], axis=-1)


def _squeeze0(x: jax.Array) -> jax.Array:
    return x[0]


def _frames_per_fft_chunk(n_filters: int) -> int:
    """Frames per inverse-FFT call: ``GaborFftConfig.transforms_per_call`` spectra a call."""
    return max(1, GaborFftConfig().transforms_per_call // max(1, int(n_filters)))


def _split_over_devices(fn, static: tuple, images, *arrays):
    """``fn(images, *arrays, *static)``, with ``jax.shard_map`` when ``images`` (concrete) is
    split along its frame axis over several devices (``fishtrack_jax.sharding.shard_frames``),
    else directly. XLA's automatic partitioner gathers the whole batch onto every device before
    an FFT (each device then does all the work), so the split is explicit: each device filters
    its own frames and the result stays split the same way. Under an outer ``jax.jit`` the
    frames are tracers and this cannot see their split: put the ``shard_map`` around the
    whole jitted function there (as ``fishtrack_jax.backend`` does); ``jax.jit(filter2d)`` of
    split frames had each of two CPU devices filter the whole batch (1.8× the CPU time of
    one device, which the benchmark's split rows measured until this round)."""
    split = None if isinstance(images, jax.core.Tracer) else frame_mesh(images)
    if split is None:
        return fn(images, *arrays, *static)
    mesh, axis = split
    return _split_program(fn, static, mesh, axis, len(arrays))(images, *arrays)


@functools.lru_cache(maxsize=64)
def _split_program(fn, static: tuple, mesh, axis, n_arrays: int):
    """One compiled ``shard_map`` program per (function, static arguments, mesh): built once,
    so a split call costs a dispatch, not a trace."""
    spec = PartitionSpec(axis)
    rep = tuple(PartitionSpec() for _ in range(n_arrays))
    return jax.jit(jax.shard_map(lambda x, *a: fn(x, *a, *static), mesh=mesh,
                                 in_specs=(spec,) + rep, out_specs=spec))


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
        images: (B, H, W) float. A batch split along B over several devices
            (``fishtrack_jax.sharding.shard_frames``) is filtered on each device in parallel.
        kernels: (K, kh, kw) float, odd sides.
        border: "reflect" or "constant".
        method: "fft" (batched real FFT over the padded frame; fastest on CPU for 31×31
            kernels) or "direct" (``lax.conv_general_dilated``).

    Returns:
        (B, K, H, W), float32 (float64 when both inputs are float64).
    """
    _check_filter_args(images, kernels, border, method)
    return _split_over_devices(_filter2d, (border, method), images, jnp.asarray(kernels))


def filter2d_stream(
    batches: Iterable,
    kernels,
    border: str = "reflect",
    method: str = "fft",
    devices: Sequence[jax.Device] | None = None,
) -> Iterator[np.ndarray]:
    """``filter2d`` of each batch of a stream, batches in flight on several devices at once:
    yields each batch's (B, K, H, W) responses as a host numpy array, in the stream's order.

    Batch i goes whole to ``devices[i % L]`` (L = ``len(devices)``, default every local device:
    on a CPU, one per ``jax_num_cpu_devices``) as a one-device program, and is read back only
    once batch i + L is queued behind it, so every device has work queued while the host takes
    a result. This is the way to fill two CPU cores with this op: a batch split over both CPU
    devices (``filter2d`` of ``shard_frames(x)``) is one ``shard_map`` program, which XLA's CPU
    client launches on every device together and waits on (the dispatch blocks until the last
    device is done, so no second batch is queued, and the device that finishes its half first
    idles), and its result is a split array that becomes one host array only by a copy. The
    lanes of ``fishtrack run``'s Gabor stage do the same (``fishtrack.tracker``). Measured
    against the split in docs/batch.md ("Round 18"): the same CPU time a batch as one device,
    the split 1.7–2.4× more (glibc's default malloc). A third of what is left is the kernel zero-filling each result's
    freshly mapped 79 MB (at 640×480, 8 frames, 8 filters); a process that runs this for long
    can have glibc keep freed memory instead (``fishtrack.batch.malloc.keep_freed_memory``).

    Args:
        batches: an iterable of (B, H, W) float arrays (numpy or JAX); shapes may vary
            (each shape compiles once).
        kernels: (K, kh, kw) float, odd sides; put on each device once, and their FFT
            spectra taken once a (device, frame size) instead of once a batch (16 forward
            FFTs a batch of 8 frames and 8 filters become 8, and 22 MB less scratch).
        border, method: as in ``filter2d``.
        devices: the devices (lanes) to alternate over; a device may be repeated.

    Yields:
        (B, K, H, W) numpy arrays, one per batch, in order; each the same values as
        ``filter2d`` of that batch on one device (the same compiled program).

    Raises:
        ValueError: a bad batch (its index named) or bad kernels, when that batch is reached.
    """
    devices = list(devices) if devices is not None else list(jax.local_devices())
    if not devices:
        raise ValueError("filter2d_stream: no devices given")
    kernels_host = np.asarray(kernels)
    on_device = {}
    pending: deque = deque()
    for i, batch in enumerate(batches):
        batch = batch if hasattr(batch, "ndim") else np.asarray(batch)
        try:
            _check_filter_args(batch, kernels_host, border, method)
        except ValueError as exc:
            raise ValueError(f"filter2d_stream: batch {i}: {exc}") from None
        dev = devices[i % len(devices)]
        if dev not in on_device:
            on_device[dev] = jax.device_put(kernels_host, dev)
        kern = on_device[dev]
        x = jax.device_put(batch, dev)
        if method == "fft" and not _PAIR_FILTERS:  # the bank's spectra once a (device, size)
            key = (dev, x.shape[1], x.shape[2], np.result_type(x.dtype, kern.dtype).str)
            if key not in on_device:
                on_device[key] = _stream_spectra(x.shape[1], x.shape[2])(x, kern)
            pending.append(_stream_program(border, method)(x, kern, on_device[key]))
        else:
            pending.append(_stream_program(border, method)(x, kern, None))
        while len(pending) > len(devices):
            yield np.asarray(pending.popleft())
    while pending:
        yield np.asarray(pending.popleft())


@functools.lru_cache(maxsize=16)
def _stream_program(border: str, method: str):
    """``filter2d``'s one-device program (runs where its inputs are committed), given the
    bank's spectra (or None)."""
    return jax.jit(lambda x, k, fk: _filter2d(x, k, border, method, fk))


@functools.lru_cache(maxsize=16)
def _stream_spectra(h: int, w: int):
    """The bank's spectra for h × w frames, as ``_correlate_frames`` takes them itself."""
    def spectra(x, k):
        dt = jnp.result_type(x.dtype, k.dtype, jnp.float32)
        return _kernel_spectra(k.astype(dt), *fft_sizes(h, w, k.shape[1], k.shape[2]))

    return jax.jit(spectra)


def _filter2d(images, kernels, border: str, method: str, spectra=None) -> jax.Array:
    h, w = images.shape[1], images.shape[2]
    if method == "fft":
        return _correlate_frames(
            images, kernels, border,
            lambda full, offset: full[:, :, :h, :w] + offset[:, :, None, None], spectra=spectra)
    _, kh, kw = kernels.shape
    ry, rx = kh // 2, kw // 2
    padded = jnp.pad(images, ((0, 0), (ry, ry), (rx, rx)),
                     mode="reflect" if border == "reflect" else "constant")
    dt = jnp.result_type(padded.dtype, kernels.dtype, jnp.float32)
    return jax.lax.conv_general_dilated(
        padded.astype(dt)[:, None], kernels.astype(dt)[:, None], (1, 1), "VALID",
        dimension_numbers=("NCHW", "OIHW", "NCHW"),
        precision=jax.lax.Precision.HIGHEST,
    )


def _bank_max(images, kernels, method: str) -> jax.Array:
    # The maximum over the bank as an unrolled elementwise chain on the uncropped FFT output:
    # XLA fuses the crop into it. ``jnp.max(axis=1)`` of the cropped (B, K, H, W) made a
    # sliced copy and a reduction over a non-minor axis that cost more than the inverse FFTs
    # themselves (per-frame, 320×240, 4 filters: the Gabor stage 35 % faster; same values).
    if method != "fft":
        return jnp.max(_filter2d(images, kernels, "reflect", method), axis=1)
    h, w = images.shape[1], images.shape[2]

    def maximum(full, offset):
        out = full[:, 0, :h, :w] + offset[:, 0, None, None]
        for k in range(1, full.shape[1]):
            out = jnp.maximum(out, full[:, k, :h, :w] + offset[:, k, None, None])
        return out

    return _correlate_frames(images, kernels, "reflect", maximum)


def _oriented_bank_max(images, kernels, polarity: int, method: str) -> jax.Array:
    return _bank_max(1.0 - images if polarity < 0 else images, kernels, method)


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
        images: (B, H, W) float in [0, 1] (the pre-processed frames); a batch split along B
            over several devices is filtered on each device in parallel.
        config: ``GaborConfig`` (static: ksize, zero_mean, polarity, bank size).
        params: traced float parameters (K,) overriding the config's floats (for gradients);
            K must equal ``config.bank_size``.
        method: "fft" or "direct", see ``filter2d``.

    Returns:
        (B, H, W) float32 raw response (not normalised).
    """
    cfg = config or GaborConfig()
    if params is None:  # the bank is built inside the (split) program: no eager dispatches
        _check_filter_args(images, np.empty((cfg.bank_size, cfg.ksize, cfg.ksize), np.float32),
                           "reflect", method)
        return _split_over_devices(_config_bank_max, (cfg, method), images)
    kernels = gabor_bank(params, cfg.ksize, cfg.zero_mean)
    _check_filter_args(images, kernels, "reflect", method)
    return _split_over_devices(_oriented_bank_max, (int(cfg.polarity), method), images, kernels)


def _config_bank_max(images, cfg: GaborConfig, method: str) -> jax.Array:
    kernels = gabor_bank(params_from_config(cfg), cfg.ksize, cfg.zero_mean)
    return _oriented_bank_max(images, kernels, int(cfg.polarity), method)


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
