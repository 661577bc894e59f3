"""A fixed-shape, time-sorted stream of camera and sonar measurements for the filters.

Each row is one measurement at its own time with its own covariance: a video frame (the fish's
pixel position, optionally with a monocular range) or a sonar contact (slant range and bearing).
Every video frame gets a row, visible or not (``valid`` False where the fish was not seen), so
the filter's output can be read back per frame.

Padding: z is (N, 3) and R (N, 3, 3); a camera row without range and a sonar row use the first
two values; the rest is zero and ignored by the filter (see ``sensor_models.dim_mask``).

Times: the filters run in float32, whose 24-bit mantissa cannot hold POSIX clock times
(~1.8e9 s: a 128 s step) or their differences. ``build_stream`` therefore subtracts a time
origin in float64 before casting — by default the earliest finite time of the stream — and
keeps it in ``MeasurementStream.time_origin_s``; ``times`` and everything the filters return
per row are seconds since that origin. ``run_ekf`` and ``hold_last_estimates`` add it back to
their per-frame times (float64 numpy). Over a recording of T seconds the relative times keep
a resolution of T·6e-8 s (0.2 ms at an hour).

Monocular-range variance: R[:, 2, 2] holds the variance as given (for the EKF, the per-frame
pixel part of eq. 5.10–5.13); the filter multiplies it by ``FusionParams.mono_var_scale``
(fitted against the sonar).
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .params import FusionParams
from .sensor_models import KIND_CAMERA, KIND_CAMERA_RANGE, KIND_SONAR, M_MAX

__all__ = ["MeasurementStream", "build_stream", "apply_variances", "pad_stream", "KIND_CAMERA", "KIND_CAMERA_RANGE", "KIND_SONAR",
           "M_MAX"]


class MeasurementStream(NamedTuple):
    """Measurements in time order (a pytree of arrays).

    Attributes:
        times: (N,) seconds since ``time_origin_s`` (see the module docstring).
        kind: (N,) int32, ``KIND_CAMERA`` / ``KIND_CAMERA_RANGE`` / ``KIND_SONAR``.
        z: (N, 3) padded measurement values (u px, v px[, D m]) or (ρ m, φ rad).
        R: (N, 3, 3) padded measurement covariances.
        valid: (N,) bool, False for frames without a fish (and anything to be skipped).
        frame: (N,) int32 video-frame index of the row, −1 for sonar rows.
        contact: (N,) int32 sonar-contact index of the row, −1 for video rows.
        time_origin_s: the time origin, seconds on the callers' clock (a Python float, held
            in float64; the filters never use it).
        confidence: (N,) detection confidence in [0, 1] of the video rows (1 for sonar rows),
            or None (every row fully confident). The EKF rejects camera rows below
            ``FusionConfig.min_video_confidence`` (and down-weights the others, R / confidence,
            with ``FusionConfig.video_confidence_weighting``).
    """

    times: Float[Array, " N"]
    kind: Int[Array, " N"]
    z: Float[Array, "N 3"]
    R: Float[Array, "N 3 3"]
    valid: Bool[Array, " N"]
    frame: Int[Array, " N"]
    contact: Int[Array, " N"]
    time_origin_s: float = 0.0
    confidence: Float[Array, " N"] | None = None


def _vec(name, a, n, dtype=np.float64):
    a = np.asarray(a, dtype)
    if a.ndim == 0:
        a = np.full(n, a, dtype)
    if a.shape != (n,):
        raise ValueError(f"build_stream: {name} must have shape ({n},), got {a.shape}")
    return a


def _warn_if_clocks_disjoint(video_t: np.ndarray, sonar_t: np.ndarray) -> None:
    # Video and sonar that never overlap in time are almost always two clocks that were not
    # aligned (a POSIX-stamped capture against video time from 0): the filter then runs the
    # sonar rows long after the last frame and the track gets nothing from them.
    if video_t.size and sonar_t.size and (sonar_t.min() > video_t.max() or sonar_t.max() < video_t.min()):
        warnings.warn(f"build_stream: the sonar times ({sonar_t.min():.6g}..{sonar_t.max():.6g} s) do not "
                      f"overlap the video times ({video_t.min():.6g}..{video_t.max():.6g} s): the two "
                      "clocks are not aligned (a dive sets the offset in its metadata key "
                      "'sonar.time_offset_s', the sonar clock's reading at video time 0)", stacklevel=3)


def build_stream(video_times, video_xy, video_valid=None, sonar_times=(), sonar_range=(),
                 sonar_bearing=(), sonar_range_sd=None, sonar_bearing_sd=None, *,
                 mono_range=None, mono_range_var=None, mono_valid=None,
                 pixel_sd=None, config=None, sort: bool = True, video_confidence=None,
                 dtype=jnp.float32, time_origin_s: float | None = None) -> MeasurementStream:
    """Merge per-frame video observations and sonar contacts into one stream.

    Args:
        video_times: (F,) frame times, s.
        video_xy: (F, 2) fish pixel position (u, v) per frame (NaN allowed where not seen).
        video_valid: (F,) bool, the fish was found; default: xy finite.
        sonar_times, sonar_range, sonar_bearing: (C,) contact times (s), slant ranges (m),
            bearings (rad, 0 ahead, + starboard).
        sonar_range_sd, sonar_bearing_sd: (C,) or scalar standard deviations (m, rad);
            default: the config's.
        mono_range: optional (F,) monocular plane distance D (eq. 5.10–5.12), m.
        mono_range_var: (F,) its variance, m² (required with ``mono_range``). For the EKF pass
            the per-frame part, ``scaling.MonocularRange.var_pixel_m2``: the EKF carries the
            size prior's error as its log-size state (passing ``var_m2`` counts it twice,
            which is conservative, not wrong).
        mono_valid: (F,) bool; default: mono_range finite and > 0.
        pixel_sd: (σu, σv) in pixels, scalars or (F,) arrays; default: the config's.
        config: ``FusionConfig`` for the defaults (default ``FusionConfig()``).
        video_confidence: optional (F,) per-frame detection confidence in [0, 1] of the video
            path (NaN counts as 0); default: none (every valid frame fully confident).
        sort: stable-sort the rows by time (merging the two sensors; within one sensor the
            given order is kept for equal times). ``sort=False`` keeps the given order
            (video rows then sonar rows unless already interleaved): use it to feed a
            recording exactly as it was logged, clock jumps included.
        dtype: float dtype of the stream.
        time_origin_s: the origin subtracted (in float64) from every time before the cast;
            default: the earliest finite time of all rows (0 if none is finite).

    Returns:
        ``MeasurementStream`` with F + C rows.

    Warns:
        UserWarning: the sonar and video times do not overlap at all (unaligned clocks).

    Raises:
        ValueError: on inconsistent shapes or a monocular range without its variance.
    """
    from fishtrack.core.config import FusionConfig

    config = FusionConfig() if config is None else config
    pixel_sd = (config.pixel_sd_u_px, config.pixel_sd_v_px) if pixel_sd is None else pixel_sd
    sonar_range_sd = config.sonar_range_sd_m if sonar_range_sd is None else sonar_range_sd
    sonar_bearing_sd = config.sonar_bearing_sd_rad if sonar_bearing_sd is None else sonar_bearing_sd
    vt = np.asarray(video_times, np.float64).reshape(-1)
    f = vt.shape[0]
    xy = np.asarray(video_xy, np.float64)
    if xy.shape != (f, 2):
        raise ValueError(f"build_stream: video_xy must be ({f}, 2), got {xy.shape}")
    vv = np.all(np.isfinite(xy), axis=1) if video_valid is None else _vec("video_valid", video_valid, f, bool)
    su = _vec("pixel_sd[0]", pixel_sd[0], f)
    sv = _vec("pixel_sd[1]", pixel_sd[1], f)
    if mono_range is not None:
        if mono_range_var is None:
            raise ValueError("build_stream: mono_range needs mono_range_var")
        md = _vec("mono_range", mono_range, f)
        mv = _vec("mono_range_var", mono_range_var, f)
        mok = (np.isfinite(md) & (md > 0) & np.isfinite(mv) & (mv > 0)) if mono_valid is None \
            else _vec("mono_valid", mono_valid, f, bool) & np.isfinite(md) & np.isfinite(mv)
    else:
        md = np.zeros(f)
        mv = np.ones(f)
        mok = np.zeros(f, bool)
    if video_confidence is not None:
        conf_v = _vec("video_confidence", video_confidence, f)
        conf_v = np.clip(np.where(np.isfinite(conf_v), conf_v, 0.0), 0.0, 1.0)
    st = np.asarray(sonar_times, np.float64).reshape(-1)
    c = st.shape[0]
    sr = _vec("sonar_range", sonar_range, c)
    sb = _vec("sonar_bearing", sonar_bearing, c)
    srs = _vec("sonar_range_sd", sonar_range_sd, c)
    sbs = _vec("sonar_bearing_sd", sonar_bearing_sd, c)

    n = f + c
    z = np.zeros((n, M_MAX))
    r = np.zeros((n, M_MAX, M_MAX))
    kind = np.empty(n, np.int32)
    z[:f, 0], z[:f, 1] = np.where(vv, xy[:, 0], 0.0), np.where(vv, xy[:, 1], 0.0)
    z[:f, 2] = np.where(mok, md, 0.0)
    r[:f, 0, 0], r[:f, 1, 1] = su ** 2, sv ** 2
    r[:f, 2, 2] = np.where(mok, mv, 1.0)
    kind[:f] = np.where(mok, KIND_CAMERA_RANGE, KIND_CAMERA)
    z[f:, 0], z[f:, 1] = sr, sb
    r[f:, 0, 0], r[f:, 1, 1], r[f:, 2, 2] = srs ** 2, sbs ** 2, 1.0
    kind[f:] = KIND_SONAR
    _warn_if_clocks_disjoint(vt[vv & np.isfinite(vt)], st[np.isfinite(st)])
    times = np.concatenate([vt, st])
    if time_origin_s is None:
        finite = times[np.isfinite(times)]
        time_origin_s = float(finite.min()) if finite.size else 0.0
    elif not math.isfinite(time_origin_s):
        raise ValueError(f"build_stream: time_origin_s must be finite, got {time_origin_s}")
    times = times - float(time_origin_s)  # float64, before any cast to the stream's dtype
    valid = np.concatenate([vv & np.isfinite(vt), np.isfinite(st) & np.isfinite(sr) & np.isfinite(sb)
                            & np.isfinite(srs) & np.isfinite(sbs) & (sr > 0)])
    frame = np.concatenate([np.arange(f), np.full(c, -1)]).astype(np.int32)
    contact = np.concatenate([np.full(f, -1), np.arange(c)]).astype(np.int32)
    conf = None if video_confidence is None else np.concatenate([conf_v, np.ones(c)])
    if sort:
        # NaN times sort last; the filter skips them (flagged) without moving its clock.
        order = np.argsort(np.where(np.isfinite(times), times, np.inf), kind="stable")
        times, kind, z, r, valid, frame, contact = (a[order] for a in (times, kind, z, r, valid, frame, contact))
        conf = None if conf is None else conf[order]
    # Cast in numpy, then one transfer each: jnp.asarray(x, dtype) of a host array of another
    # dtype (or int64 with x64 off) compiles a conversion per stream length, so a second
    # recording's length compiled five small programs despite the padding.
    def put(a, dt=None):
        a = np.asarray(a)
        return jax.device_put(np.asarray(a, jax.dtypes.canonicalize_dtype(a.dtype if dt is None else dt)))

    return MeasurementStream(put(times, dtype), put(kind), put(z, dtype), put(r, dtype), put(valid),
                             put(frame), put(contact), float(time_origin_s),
                             None if conf is None else put(conf, dtype))


def apply_variances(stream: MeasurementStream, params: FusionParams) -> MeasurementStream:
    """The stream with every row's R rebuilt from ``params`` (monocular variance kept; the
    filter scales it by ``params.mono_var_scale``)."""
    dtype = stream.R.dtype
    sonar = stream.kind == KIND_SONAR
    d0 = jnp.where(sonar, params.sonar_range_var, params.pixel_var_u).astype(dtype)
    d1 = jnp.where(sonar, params.sonar_bearing_var, params.pixel_var_v).astype(dtype)
    d2 = jnp.where(sonar, 1.0, stream.R[:, 2, 2]).astype(dtype)
    r = jax.vmap(jnp.diag)(jnp.stack([d0, d1, d2], axis=-1))
    return stream._replace(R=r)


def pad_stream(stream: MeasurementStream, n_rows: int) -> MeasurementStream:
    """The stream with no-op rows appended up to ``n_rows`` rows (one compiled shape for many).

    ``jax.jit`` compiles the filter and smoother once per stream length, which costs more than
    filtering a whole recording; padding every stream to one of a few fixed lengths lets a
    second recording, and a second run (persistent cache), reuse the program. Each padding row
    is invalid (predict only, never accepted: ``FLAG_INVALID``), belongs to no frame and no
    contact (index −1), and sits at the last real row's time (Δt = 0) after every real row,
    so the filter's real rows are exactly those of the unpadded stream; give the real count
    to ``run_ekf(..., n_rows=)`` so that the smoother starts at the last real row.

    Raises:
        ValueError: ``n_rows`` below the stream's length.
    """
    n = int(stream.times.shape[0])
    if n_rows < n:
        raise ValueError(f"pad_stream: n_rows={n_rows} is below the stream's {n} rows")
    k = n_rows - n
    if k == 0:
        return stream
    t = np.asarray(stream.times)
    finite = t[np.isfinite(t)]
    t_pad = finite.max() if finite.size else 0.0

    # in numpy, then one transfer: an eager jnp.concatenate would compile per padding length
    def cat(a, fill):
        a = np.asarray(a)
        return jnp.asarray(np.concatenate([a, np.full((k,) + a.shape[1:], fill, a.dtype)]))

    r = np.asarray(stream.R)
    eye = np.broadcast_to(np.eye(M_MAX, dtype=r.dtype), (k, M_MAX, M_MAX))
    return stream._replace(
        times=cat(stream.times, t_pad), kind=cat(stream.kind, KIND_CAMERA),
        z=cat(stream.z, 0.0), R=jnp.asarray(np.concatenate([r, eye])),
        valid=cat(stream.valid, False), frame=cat(stream.frame, -1),
        contact=cat(stream.contact, -1),
        confidence=None if stream.confidence is None else cat(stream.confidence, 0.0))
