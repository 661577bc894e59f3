"""The SIFT pipeline in PyTorch: detect and describe, batched (thesis §3.2).

Twin of :mod:`fishtrack_jax.sift._detect` (same stages, capacities, tie-breaking and outputs):

1. ``build_gaussian_pyramid`` / ``build_dog_pyramid`` → O octaves of ``(B, S + 3 | S + 2, H_o,
   W_o)``.
2. ``find_extrema`` over all octaves → ``(B, C)`` candidate slots (raster order).
3. ``refine_extrema`` on the flat DoG buffer → accepted slots ``(B, C)``.
4. The K accepted slots with the largest |D(x̂)| (ties: lower slot index first).
5. ``orientation_histograms`` / ``orientation_peaks`` → ``(B, K, P)``; the K (location,
   orientation) pairs with the largest response (ties: lower ``slot·P + peak``) are kept.
6. ``descriptor_histograms`` + ``normalize_descriptors`` → ``(B, K, 128)``.

Differences from ``kornia.feature.SIFTFeature`` (DESIGN.md §4): it has no contrast or edge
rejection, no iterated Taylor refinement and one orientation per keypoint, so only the
Gaussian blur building blocks and the bilinear ×2 resize come from kornia here.

Coordinates: a keypoint at octave position p has input position x = 2^(o + o_min)·p + δ with
o_min = −1, δ = −0.25 when doubling (else 0, 0); OpenCV's ``pt`` is our x + 0.25.
"""

from __future__ import annotations

import numpy as np
import torch

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.types import Keypoints  # one definition for both backends

from ._descriptor import histograms_from_planes as descriptor_histograms
from ._descriptor import normalize_descriptors
from ._extrema import find_extrema
from ._orientation import gradient_buffer, orientation_peaks
from ._orientation import histograms_from_planes as orientation_histograms
from ._refine import refine_extrema
from ._scale_space import build_dog_flat, build_gaussian_pyramid, octave_shapes

__all__ = ["Keypoints", "detect_and_compute", "compute_descriptors", "input_offset"]

# Input pixels per chunk of frames on a CPU (see detect_and_compute).
_CPU_CHUNK_PIXELS = 400_000


def input_offset(config: SiftConfig) -> tuple[int, float]:
    """(o_min, δ): octave 0's index relative to the input and the half-pixel offset."""
    return (-1, -0.25) if config.double_image else (0, 0.0)


def _check_images(images) -> torch.Tensor:
    """(B, 1, H, W) float tensor → (B, H, W); float64 is kept (for gradcheck), else float32."""
    if not isinstance(images, torch.Tensor):
        images = torch.as_tensor(np.asarray(images))
    shape = tuple(images.shape)
    if len(shape) != 4 or shape[1] != 1:
        raise ValueError(f"images must be shaped (B, 1, H, W), got shape {shape}")
    if not images.is_floating_point():
        raise TypeError(f"images must be float32 in [0, 1], got dtype {images.dtype}")
    if shape[0] == 0 or shape[2] == 0 or shape[3] == 0:
        raise ValueError(f"images must be non-empty, got shape {shape}")
    if images.dtype != torch.float64:
        images = images.to(torch.float32)
    return images[:, 0]


def _empty(b: int, k: int, config: SiftConfig, device, dtype=torch.float32) -> Keypoints:
    z = torch.zeros((b, k), dtype=dtype, device=device)
    zi = torch.zeros((b, k), dtype=torch.int32, device=device)
    return Keypoints(xy=torch.zeros((b, k, 2), dtype=dtype, device=device), scale=z,
                     angle=z.clone(), response=z.clone(), octave=zi, layer=zi.clone(),
                     descriptors=torch.zeros((b, k, config.descriptor_size), dtype=dtype,
                                             device=device),
                     valid=torch.zeros((b, k), dtype=torch.bool, device=device))


def _sanitize(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Non-finite frames are computed as zeros and flagged (no keypoints)."""
    ok = torch.isfinite(images).all(dim=2).all(dim=1)
    clean = torch.where(ok[:, None, None], torch.nan_to_num(images), torch.zeros_like(images))
    return clean, ok


def _top_k_stable(score: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the k largest scores per row, ties by lower index (as the JAX twin)."""
    n = score.shape[1]
    order = torch.argsort(-score, dim=1, stable=True)
    if k <= n:
        return order[:, :k]
    return torch.cat([order, order[:, :1].expand(score.shape[0], k - n)], 1)


def _describe(planes, layout, octave, layer, pos, sigma_oct, angle, valid, config):
    hist = descriptor_histograms(planes, layout, octave, layer, pos, sigma_oct, angle,
                                 valid, config)
    return normalize_descriptors(hist, config)


def _take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``take_along_axis(x, idx, axis=1)`` for (B, N) or (B, N, C) x."""
    if x.ndim == 2:
        return torch.gather(x, 1, idx)
    return torch.gather(x, 1, idx[..., None].expand(idx.shape + x.shape[2:]))


def _detect_and_compute(images: torch.Tensor, config: SiftConfig, k: int) -> Keypoints:
    b = images.shape[0]
    s = config.n_scales_per_octave
    images, frame_ok = _sanitize(images)
    gauss = build_gaussian_pyramid(images, config)
    # DoG and gradients go straight into the flat buffers the later stages index (no
    # concatenation copies); the Gaussian levels are not needed after that.
    dog_flat, dogs, dog_layout = build_dog_flat(gauss)
    grad_planes, grad_layout = gradient_buffer(gauss, config)
    del gauss
    cand = find_extrema(dogs, config)
    valid = cand.valid & frame_ok[:, None]
    ref = refine_extrema(dog_flat, dog_layout, cand.octave, cand.layer, cand.row, cand.col,
                         valid, config)

    # Stage 4: the K strongest accepted locations.
    neg_inf = torch.full_like(ref.contrast, -np.inf)
    score = torch.where(ref.valid, torch.abs(ref.contrast), neg_inf).detach()
    sel = _top_k_stable(score, k)
    octave, layer, row, col = (_take(ref.octave, sel), _take(ref.layer, sel),
                               _take(ref.row, sel), _take(ref.col, sel))
    off = _take(ref.offset, sel)
    contrast, loc_ok = _take(ref.contrast, sel), _take(ref.valid, sel)
    sigma_oct = config.sigma0 * 2.0 ** ((layer.to(off.dtype) + off[..., 2]) / s)

    # Stage 5: orientations (gradients of Gaussian levels 1 … S, as the JAX twin's).
    hist = orientation_histograms(grad_planes, grad_layout, octave, layer, row, col, sigma_oct,
                                  loc_ok, config)
    angles, peak_ok = orientation_peaks(hist, config)
    p = angles.shape[-1]
    pair_ok = peak_ok & loc_ok[..., None]
    pair_score = torch.where(pair_ok, torch.abs(contrast.detach())[..., None],
                             torch.full_like(angles, -np.inf)).reshape(b, k * p)
    sel2 = _top_k_stable(pair_score, k)
    loc = sel2 // p
    octave, layer = _take(octave, loc), _take(layer, loc)
    row, col = _take(row, loc), _take(col, loc)
    off = _take(off, loc)
    contrast, sigma_oct = _take(contrast, loc), _take(sigma_oct, loc)
    angle = _take(angles.reshape(b, k * p), sel2)
    ok = _take(pair_ok.reshape(b, k * p), sel2)

    # Stage 6: descriptors.
    pos = torch.stack([col + off[..., 0], row + off[..., 1]], dim=-1)
    desc = _describe(grad_planes, grad_layout, octave, layer, pos, sigma_oct, angle, ok, config)
    o_min, delta = input_offset(config)
    factor = 2.0 ** (octave + o_min).to(pos.dtype)
    xy = pos * factor[..., None] + delta
    zero = torch.zeros_like(contrast)
    return Keypoints(
        xy=torch.where(ok[..., None], xy, torch.zeros_like(xy)),
        scale=torch.where(ok, sigma_oct * factor, zero),
        angle=torch.where(ok, angle, zero),
        response=torch.where(ok, torch.abs(contrast), zero),
        octave=torch.where(ok, octave + o_min, torch.zeros_like(octave)).to(torch.int32),
        layer=torch.where(ok, layer, torch.zeros_like(layer)).to(torch.int32),
        descriptors=torch.where(ok[..., None], desc, torch.zeros_like(desc)),
        valid=ok,
    )


def detect_and_compute(images: torch.Tensor, config: SiftConfig | None = None,
                       max_keypoints: int | None = None) -> Keypoints:
    """Detect SIFT keypoints and compute their descriptors, batched (thesis §3.2).

    Args:
        images: ``(B, 1, H, W)`` float32 grey images in [0, 1], one size per batch (float64
            is computed in float64).
        config: :class:`~fishtrack.core.config.SiftConfig`; default the thesis's settings.
        max_keypoints: capacity K per frame (top-K by response); default
            ``config.max_keypoints``.

    Returns:
        :class:`Keypoints` with ``(B, K, …)`` fields on the images' device; frames too small
        for one octave, and frames with non-finite pixels, have no valid keypoints.
        Descriptors (and positions, scales, angles) carry autograd history to ``images``.

    Raises:
        ValueError: images not shaped (B, 1, H, W) or empty, or max_keypoints < 1.
        TypeError: non-float images.

    Example:
        >>> import torch
        >>> kp = detect_and_compute(torch.zeros(2, 1, 64, 64), max_keypoints=16)
        >>> tuple(kp.xy.shape), tuple(kp.descriptors.shape), int(kp.valid.sum())
        ((2, 16, 2), (2, 16, 128), 0)
    """
    config = config if config is not None else SiftConfig()
    k = int(max_keypoints if max_keypoints is not None else config.max_keypoints)
    if k < 1:
        raise ValueError(f"max_keypoints must be >= 1, got {k}")
    images = _check_images(images)
    b, h, w = images.shape
    if not octave_shapes(h, w, config):
        return _empty(b, k, config, images.device, images.dtype)
    if images.device.type != "cpu":
        return _detect_and_compute(images, config, k)
    # On a CPU, frames are processed in chunks of about _CPU_CHUNK_PIXELS input pixels: a
    # batch of 16 doubled 640×480 pyramids (≈ 0.5 GB of temporaries) runs out of cache and
    # was 1.9× slower per frame than one frame at a time here. Frames are independent, so
    # the outputs are the same as one call on the whole batch.
    step = max(1, _CPU_CHUNK_PIXELS // (h * w))
    if b <= step:
        return _detect_and_compute(images, config, k)
    parts = [_detect_and_compute(images[i:i + step], config, k) for i in range(0, b, step)]
    return Keypoints(*[torch.cat(f, 0) for f in zip(*parts)])


def compute_descriptors(images: torch.Tensor, keypoints: Keypoints,
                        config: SiftConfig | None = None) -> torch.Tensor:
    """Descriptors of the given keypoints (e.g. OpenCV's), differentiable in ``images``.

    Uses each keypoint's ``xy``, ``scale``, ``angle``, ``octave`` and ``layer`` (the
    Gaussian level sampled) and ``valid``; ``descriptors`` and ``response`` are ignored.

    Args:
        images: ``(B, 1, H, W)`` float32 in [0, 1] (float64 kept, e.g. for gradcheck).
        keypoints: :class:`Keypoints` with ``(B, K)`` fields (tensors or arrays).
        config: SIFT settings.

    Returns:
        ``(B, K, 128)`` unit-norm descriptors; zeros for invalid keypoints or keypoints
        outside the octaves built for this image size.
    """
    config = config if config is not None else SiftConfig()
    images = _check_images(images)
    dev, dt = images.device, images.dtype
    k = keypoints.xy.shape[1]
    if not octave_shapes(images.shape[1], images.shape[2], config):
        return torch.zeros((images.shape[0], k, config.descriptor_size), dtype=dt, device=dev)
    xy = torch.as_tensor(keypoints.xy, device=dev).to(dt)
    scale = torch.as_tensor(keypoints.scale, device=dev).to(dt)
    angle = torch.as_tensor(keypoints.angle, device=dev).to(dt)
    octave = torch.as_tensor(keypoints.octave, device=dev).long()
    layer = torch.as_tensor(keypoints.layer, device=dev).long()
    valid = torch.as_tensor(keypoints.valid, device=dev).bool()
    images, frame_ok = _sanitize(images)
    gauss = build_gaussian_pyramid(images, config)
    n_oct = len(gauss)
    s = config.n_scales_per_octave
    grad_planes, grad_layout = gradient_buffer(gauss, config)
    o_min, delta = input_offset(config)
    o = octave - o_min
    ok = valid & (o >= 0) & (o < n_oct) & (layer >= 1) & (layer <= s) & frame_ok[:, None]
    ok = ok & torch.isfinite(xy).all(-1) & torch.isfinite(scale) & torch.isfinite(angle)
    o = o.clamp(0, n_oct - 1)
    lay = layer.clamp(1, s)
    factor = 2.0 ** (o + o_min).to(dt)
    pos = (torch.where(ok[..., None], xy, torch.zeros_like(xy)) - delta) / factor[..., None]
    sigma_oct = torch.where(ok, scale, torch.ones_like(scale)) / factor
    desc = _describe(grad_planes, grad_layout, o, lay, pos, sigma_oct,
                     torch.where(ok, angle, torch.zeros_like(angle)), ok, config)
    return torch.where(ok[..., None], desc, torch.zeros_like(desc))
