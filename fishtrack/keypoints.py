"""Exact conversions between fishtrack's SIFT keypoints and OpenCV's (numpy, backend-neutral).

Conventions (the keypoints of :class:`fishtrack.core.types.Keypoints`, what every backend's
``detect_and_compute`` returns):

* Position: fishtrack's ``xy`` puts pixel centres at integers with the exact half-pixel
  doubling, so the doubled image's sample u is the input's u/2 − 0.25. OpenCV's SIFT
  reports ``pt`` = u/2 for that same sample (its ``createInitialImage`` upsamples with the
  half-pixel ``resize`` but divides coordinates by 2 without the offset), so
  ``pt = xy + 0.25``. This is what OpenCV samples: ``SIFT.compute`` at ``pt`` reads the
  doubled image at 2·pt, the input's pt − 0.25. (With OpenCV's ``enable_precise_upscale``
  or ``double_image=False`` the offset is 0: pass ``offset=0``.)
* Scale: ``KeyPoint.size`` = 2σ with σ in input pixels (OpenCV: σ_oct·2^octave·2, halved for
  the doubled base).
* Angle: OpenCV's ``KeyPoint.angle`` (degrees) is 360° minus its y-up histogram angle, which
  is the gradient direction atan2(gy, gx) measured with y down — fishtrack's ``angle`` in
  radians: ``angle_deg = degrees(angle) mod 360``.
* Octave: OpenCV packs ``octave & 255`` (−1 = doubled image, as a signed byte), the layer in
  bits 8-15 and round((x̂_σ + 0.5)·255) in bits 16-23.
* Descriptors: OpenCV returns round(min(512·d, 255)) of the unit-norm descriptor d (as
  float32, or uint8), same 128-entry layout (cell row, cell column, orientation bin).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.types import Keypoints

__all__ = [
    "SiftKeypoints",
    "CV2_OFFSET",
    "to_cv2_keypoints",
    "from_cv2_keypoints",
    "to_cv2_descriptors",
    "from_cv2_descriptors",
    "stack_keypoints",
]

#: OpenCV's ``pt`` minus fishtrack's ``xy`` for its default (doubled, half-pixel) pipeline.
CV2_OFFSET = 0.25
#: OpenCV's ``SIFT_INT_DESCR_FCTR``: unit descriptors are scaled by this before rounding.
_INT_DESCR_FACTOR = 512.0


#: The keypoint type holding numpy arrays, shaped (K, …) or (B, K, …): the one definition in
#: :mod:`fishtrack.core.types` (what both backends return), under this module's former name.
SiftKeypoints = Keypoints


def _pack_octave(octave: int, layer: int, xi: float) -> int:
    frac = int(min(max(round((xi + 0.5) * 255.0), 0), 255))
    return (int(octave) & 255) | ((int(layer) & 255) << 8) | (frac << 16)


def _unpack_octave(packed: int) -> tuple[int, int, float]:
    octave = packed & 255
    octave = octave - 256 if octave >= 128 else octave
    return octave, (packed >> 8) & 255, ((packed >> 16) & 255) / 255.0 - 0.5


def to_cv2_keypoints(kp, b: int | None = None, *, config: SiftConfig | None = None,
                     offset: float = CV2_OFFSET) -> list:
    """The valid keypoints of frame ``b`` as a list of ``cv2.KeyPoint``.

    Args:
        kp: keypoints with fields shaped (B, K, …) (JAX, torch or numpy arrays), or
            (K, …) when ``b`` is None.
        b: frame index.
        config: the detection config (σ0, S) used to recover the sub-layer offset packed in
            ``KeyPoint.octave``; default :class:`SiftConfig`.
        offset: ``pt − xy`` (0.25 for OpenCV's default SIFT).

    Returns:
        ``list[cv2.KeyPoint]`` in the order of ``kp`` (invalid slots skipped).
    """
    import cv2

    config = config or SiftConfig()

    def a(x):
        x = np.asarray(x)
        return x if b is None else x[b]

    xy, scale, angle, resp = a(kp.xy), a(kp.scale), a(kp.angle), a(kp.response)
    octave, layer, valid = a(kp.octave), a(kp.layer), a(kp.valid).astype(bool)
    out = []
    s = config.n_scales_per_octave
    for i in np.flatnonzero(valid):
        sig_oct = float(scale[i]) / 2.0 ** int(octave[i])
        xi = s * math.log2(sig_oct / config.sigma0) - int(layer[i])
        deg = math.degrees(float(angle[i])) % 360.0
        out.append(cv2.KeyPoint(float(xy[i, 0]) + offset, float(xy[i, 1]) + offset,
                                2.0 * float(scale[i]), deg, float(resp[i]),
                                _pack_octave(int(octave[i]), int(layer[i]), xi)))
    return out


def to_cv2_descriptors(descriptors, dtype=np.float32) -> np.ndarray:
    """Unit-norm descriptors (N, 128) → OpenCV's round(min(512·d, 255)) (float32 or uint8)."""
    d = np.asarray(descriptors, np.float32)
    return np.clip(np.round(d * _INT_DESCR_FACTOR), 0, 255).astype(dtype)


def from_cv2_descriptors(descriptors) -> np.ndarray:
    """OpenCV descriptors (N, 128) (float32 or uint8) → float32 unit L2 norm (zeros stay 0)."""
    d = np.asarray(descriptors, np.float32)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(n > 0, d / np.where(n > 0, n, 1.0), 0.0).astype(np.float32)


def from_cv2_keypoints(keypoints: Sequence, descriptors=None, capacity: int | None = None, *,
                       offset: float = CV2_OFFSET) -> SiftKeypoints:
    """A list of ``cv2.KeyPoint`` (and optional descriptors) → padded :class:`SiftKeypoints`.

    Args:
        keypoints: OpenCV SIFT keypoints (their packed ``octave`` gives octave and layer).
        descriptors: optional (N, 128) OpenCV descriptors; converted to unit norm.
        capacity: K ≥ N, the padded size; default N. More keypoints than K → ValueError.
        offset: ``pt − xy`` (0.25 for OpenCV's default SIFT).

    Returns:
        :class:`SiftKeypoints` with (K, …) fields; pass ``stack_keypoints([...])`` for
        (B, K, …), e.g. to ``fishtrack.backends.get(name).compute_descriptors``.
    """
    n = len(keypoints)
    k = n if capacity is None else int(capacity)
    if n > k:
        raise ValueError(f"{n} keypoints do not fit capacity {k}")
    xy = np.zeros((k, 2), np.float32)
    scale = np.zeros(k, np.float32)
    angle = np.zeros(k, np.float32)
    resp = np.zeros(k, np.float32)
    octave = np.zeros(k, np.int32)
    layer = np.zeros(k, np.int32)
    if n:
        # One pass reading the attributes (float64 holds OpenCV's float32 fields and the
        # packed octave exactly), then whole-array arithmetic: the per-keypoint loop's
        # values bit for bit (np.mod and np.radians are Python's % and math.radians).
        f = np.array([(p.pt[0], p.pt[1], p.size, p.angle, p.response, p.octave) for p in keypoints], np.float64)
        xy[:n] = f[:, :2] - offset
        scale[:n] = f[:, 2] / 2.0
        angle[:n] = np.radians(np.mod(f[:, 3], 360.0))
        resp[:n] = f[:, 4]
        packed = f[:, 5].astype(np.int64)
        o = packed & 255
        octave[:n] = np.where(o >= 128, o - 256, o)
        layer[:n] = (packed >> 8) & 255
    desc = np.zeros((k, 128), np.float32)
    if descriptors is not None and n:
        d = from_cv2_descriptors(descriptors)
        if d.shape[0] != n:
            raise ValueError(f"{d.shape[0]} descriptors for {n} keypoints")
        desc = np.zeros((k, d.shape[1]), np.float32)
        desc[:n] = d
    valid = np.arange(k) < n
    return SiftKeypoints(xy, scale, angle, resp, octave, layer, desc, valid)


def stack_keypoints(frames: Sequence[SiftKeypoints]) -> SiftKeypoints:
    """Stack per-frame (K, …) keypoints of equal capacity into (B, K, …)."""
    return SiftKeypoints(*[np.stack(f) for f in zip(*frames)])
