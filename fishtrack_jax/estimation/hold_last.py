"""The thesis's asynchronous fusion rule (§5.3.3): hold the last sonar range.

Per video frame: the range comes from the latest sonar contact at or before the frame, held
until the next one (for at most ``FusionConfig.hold_timeout_s``); without one, the monocular
feature-scaling range (eq. 5.10–5.12) is used; yaw and depth come from the frame's image
position (eq. 5.9). Where the frame has no fish, the last estimate is carried forward with
valid False.

Geometry (done exactly rather than with the thesis's P_b = T + P_i shortcut): the fish lies on
the camera's viewing ray through its pixel, c + t·w (c = T_c, w = R_c·ray in the body frame), and
at the held slant range ρ from the sonar's origin s = T_s: |c + t·w − s| = ρ gives
t = −b + √(b² − |c − s|² + ρ²) with b = w·(c − s) (the far root; if the ray misses the sphere,
the closest point, flagged by a small ``valid``-independent clamp). The monocular range is a
plane distance along the optical axis (``camera.point_from_plane_distance``).

Uncertainty: Σ = J C Jᵀ (eq. 5.13) with J from ``jax.jacfwd`` of (u, v, range) → outputs and
C = diag(σu², σv², σ_range²); a held sonar range's variance grows as σρ² + (r·age)², r =
``hold_range_drift_sd_mps`` (the fish keeps moving while the range is held). This rule has no
velocity: ``velocity_b`` and its sd are NaN (and so are ``size_scale`` and its sd).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from fishtrack.core.config import FusionConfig

from .camera import point_from_plane_distance, ray_direction
from .ekf import (SENSOR_CAMERA, SENSOR_MONO, SENSOR_SONAR, FrameEstimate, require_finite_estimates,
                  with_time_origin)
from .frames import SensorGeometry, body_to_sensor, sensor_to_body
from .image_plane import to_image_frame
from .propagation import propagate

__all__ = ["hold_last", "hold_last_estimates"]


def _outputs(p_b, g: SensorGeometry):
    p = body_to_sensor(p_b, g.camera)
    return jnp.concatenate([p_b, jnp.stack([jnp.sqrt(jnp.sum(p ** 2)), jnp.arctan2(p[1], p[0]), p[2]])])


def _from_sonar(m, g: SensorGeometry):
    xy_i = to_image_frame(m[:2], g.cx, g.cy)
    w = g.camera.R @ ray_direction(xy_i, g.focal_px)
    cs = g.camera.T - g.sonar.T
    b = w @ cs
    disc = b ** 2 - cs @ cs + m[2] ** 2
    t = -b + jnp.sqrt(jnp.maximum(disc, 1e-12))
    return _outputs(g.camera.T + t * w, g)


def _from_mono(m, g: SensorGeometry):
    xy_i = to_image_frame(m[:2], g.cx, g.cy)
    return _outputs(sensor_to_body(point_from_plane_distance(xy_i, m[2], g.focal_px), g.camera), g)


@functools.partial(jax.jit, static_argnames=("hold_timeout_s", "drift_sd"))
def hold_last(video_times, video_xy, video_valid, mono_range, mono_var, mono_valid, sonar_times,
              sonar_range, sonar_range_var, geometry: SensorGeometry, pixel_var, *,
              hold_timeout_s: float = FusionConfig.hold_timeout_s, drift_sd: float = 0.1) -> FrameEstimate:
    """The hold-last rule on arrays (jit; see ``hold_last_estimates`` for the friendly form).

    Args:
        video_times: (F,) s. video_xy: (F, 2) pixels. video_valid: (F,) bool.
        mono_range, mono_var, mono_valid: (F,) monocular plane distance (m), variance (m²), bool.
        sonar_times: (C,) contact times, sorted ascending (invalid contacts removed), C ≥ 1
            (pad with one contact at +inf for none).
        sonar_range, sonar_range_var: (C,) slant range (m) and its variance (m²).
        geometry: ``SensorGeometry``.
        pixel_var: (2,) σu², σv².
        hold_timeout_s: longest hold, s (static). drift_sd: held-range drift rate sd, m/s.

    Returns:
        ``FrameEstimate`` (velocity NaN).
    """
    dtype = video_xy.dtype
    idx = jnp.searchsorted(sonar_times, video_times, side="right") - 1
    has_c = idx >= 0
    i = jnp.maximum(idx, 0)
    age = video_times - sonar_times[i]
    use_sonar = has_c & (age <= hold_timeout_s) & jnp.isfinite(age)
    use_mono = ~use_sonar & mono_valid
    ok = video_valid & (use_sonar | use_mono)
    rng = jnp.where(use_sonar, sonar_range[i], jnp.where(use_mono, mono_range, 1.0))
    var = jnp.where(use_sonar, sonar_range_var[i] + (drift_sd * jnp.where(use_sonar, age, 0.0)) ** 2,
                    jnp.where(use_mono, mono_var, 1.0))
    xy = jnp.where(video_valid[:, None], video_xy, jnp.stack([geometry.cx, geometry.cy]))
    m = jnp.concatenate([xy, rng[:, None]], axis=1).astype(dtype)
    cov = jax.vmap(jnp.diag)(jnp.concatenate([jnp.broadcast_to(pixel_var, (xy.shape[0], 2)),
                                              var[:, None]], axis=1)).astype(dtype)
    val_s, cov_s = jax.vmap(lambda a, c: propagate(lambda q: _from_sonar(q, geometry), a, c))(m, cov)
    val_m, cov_m = jax.vmap(lambda a, c: propagate(lambda q: _from_mono(q, geometry), a, c))(m, cov)
    val = jnp.where(use_sonar[:, None], val_s, val_m)
    cv = jnp.where(use_sonar[:, None, None], cov_s, cov_m)
    # Frames without an estimate carry the last one forward (valid False).
    n = video_times.shape[0]
    last = jax.lax.cummax(jnp.where(ok, jnp.arange(n), -1))
    src = jnp.maximum(last, 0)
    have = last >= 0
    val = jnp.where(have[:, None], val[src], 0.0)
    cv = jnp.where(have[:, None, None], cv[src], 0.0)
    sd = jnp.sqrt(jnp.maximum(jnp.diagonal(cv, axis1=1, axis2=2), 0.0))
    sensors = (jnp.where(ok, SENSOR_CAMERA, 0) | jnp.where(ok & use_sonar, SENSOR_SONAR, 0)
               | jnp.where(ok & use_mono, SENSOR_MONO, 0)).astype(jnp.int32)
    nan3 = jnp.full((n, 3), jnp.nan, dtype)
    nan1 = jnp.full((n,), jnp.nan, dtype)
    return FrameEstimate(video_times, val[:, :3], cv[:, :3, :3], sd[:, :3], nan3, nan3, val[:, 3], val[:, 4],
                         val[:, 5], sd[:, 3], sd[:, 4], sd[:, 5], sensors,
                         ok & jnp.all(jnp.isfinite(val), axis=1), nan1, nan1)


def hold_last_estimates(video_times, video_xy, video_valid=None, sonar_times=(), sonar_range=(),
                        sonar_range_sd=0.03, *, mono_range=None, mono_range_var=None,
                        geometry: SensorGeometry, config=None, dtype=jnp.float32) -> FrameEstimate:
    """The thesis's hold-last rule (§5.3.3) on numpy inputs.

    Args:
        video_times: (F,) s; video_xy: (F, 2) pixels (NaN where not seen); video_valid: (F,).
        sonar_times, sonar_range: (C,) contacts (any order; non-finite ones dropped).
        sonar_range_sd: (C,) or scalar, m.
        mono_range, mono_range_var: optional (F,) monocular plane distance and variance
            (scaled by ``config.mono_range_var_scale``).
        geometry: ``SensorGeometry``.
        config: ``FusionConfig`` (pixel sds, hold timeout, drift rate).

    Returns:
        ``FrameEstimate`` per video frame; ``time`` float64 on the caller's clock. Times are
        computed relative to the earliest finite video or sonar time (subtracted in float64
        before the float32 cast: POSIX clock times would lose whole minutes).

    Raises:
        ValueError: every frame's estimate is NaN (naming the likely cause).
    """
    from fishtrack.core.config import FusionConfig

    config = FusionConfig() if config is None else config
    vt = np.asarray(video_times, np.float64)
    f = vt.size
    xy = np.asarray(video_xy, np.float64).reshape(f, 2)
    vv = np.all(np.isfinite(xy), axis=1) if video_valid is None else np.asarray(video_valid, bool) & np.all(np.isfinite(xy), axis=1)
    if mono_range is None:
        md, mv, mok = np.ones(f), np.ones(f), np.zeros(f, bool)
    else:
        md = np.asarray(mono_range, np.float64)
        mv = np.asarray(mono_range_var, np.float64) * config.mono_range_var_scale
        mok = np.isfinite(md) & (md > 0) & np.isfinite(mv) & (mv > 0)
        md, mv = np.where(mok, md, 1.0), np.where(mok, mv, 1.0)
    st = np.asarray(sonar_times, np.float64).reshape(-1)
    sr = np.asarray(sonar_range, np.float64).reshape(-1)
    ss = np.broadcast_to(np.asarray(sonar_range_sd, np.float64), st.shape)
    keep = np.isfinite(st) & np.isfinite(sr) & (sr > 0) & np.isfinite(ss)
    order = np.argsort(st[keep], kind="stable")
    st, sr, ss = st[keep][order], sr[keep][order], ss[keep][order]
    finite = np.concatenate([vt[np.isfinite(vt)], st])
    origin = float(finite.min()) if finite.size else 0.0
    vt_rel, st = vt - origin, st - origin  # float64, before the cast
    if st.size == 0:
        st, sr, ss = np.array([np.inf]), np.array([1.0]), np.array([1.0])
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    pix = a([config.pixel_sd_u_px ** 2, config.pixel_sd_v_px ** 2])
    est = hold_last(a(vt_rel), a(np.where(vv[:, None], xy, 0.0)), jnp.asarray(vv), a(md), a(mv),
                    jnp.asarray(mok), a(st), a(sr), a(ss ** 2), geometry, pix,
                    hold_timeout_s=float(config.hold_timeout_s), drift_sd=float(config.hold_range_drift_sd_mps))
    est = with_time_origin(est, origin)
    require_finite_estimates(est, "hold_last_estimates", lambda: (
        "non-finite pixel positions, ranges or geometry (the rule has no state to diverge)"),
        has=np.asarray(est.sensors) != 0)
    return est
