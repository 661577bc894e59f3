"""Stage 2 of a track: sensor geometry, the measurement stream and the estimator run.

The per-frame results of stage 1 (image positions, monocular feature ranges, sonar contacts:
numpy, from the backends) are merged into one time-sorted measurement stream and fused into
range, bearing and depth with standard deviations (thesis ch. 5, §6.2) by the extended Kalman
filter of :mod:`fishtrack_jax.estimation` (forward, or RTS-smoothed for batch reprocessing),
or by the thesis's hold-last rule (§5.3.3). Estimation has one implementation, in JAX; the
application reaches it here, by a direct import (README, "Architecture").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .core.config.fusion import FusionConfig
from .dive import Dive

__all__ = ["dive_geometry", "fuse"]


def dive_geometry(dive: Dive):
    """The dive's ``SensorGeometry`` (camera intrinsics, camera and sonar mountings)."""
    from fishtrack_jax.estimation import make_geometry, mounting

    meta = dive.metadata
    cam = meta.camera
    return make_geometry(
        cam.focal_px, cam.cx, cam.cy,
        camera_mounting=mounting(meta.camera_mounting.translation_m,
                                 meta.camera_mounting.rotation_rpy_rad),
        sonar_mounting=mounting(meta.sonar_mounting.translation_m,
                                meta.sonar_mounting.rotation_rpy_rad))


def fuse(dive: Dive, times: np.ndarray, xy: np.ndarray, valid: np.ndarray,
         mono: tuple[np.ndarray, np.ndarray, np.ndarray] | None, contacts: list, estimator: str,
         smooth: bool, fusion_config, fusion_params) -> dict[str, np.ndarray]:
    """Stage 2: fuse a track's image positions, monocular ranges and sonar contacts.

    Args:
        dive: the dive (camera and mountings: :func:`dive_geometry`).
        times, xy, valid: (F,) frame times s, (F, 2) image positions px, (F,) valid.
        mono: None or (range_m, var_m2, var_pixel_m2), each (F,) (``fishtrack.monocular``).
        contacts: sonar contacts (``fishtrack.sonar.contacts.SonarContact``), time-ordered.
        estimator: "ekf" (forward, or RTS-smoothed with ``smooth``) or "hold-last" (§5.3.3).
        fusion_config: ``FusionConfig``; fusion_params: a fitted one that replaces it.

    Returns:
        the fused state's track columns (range, bearing, depth, body-frame position and
        velocity, each with its sd; ``sensors``, ``state_valid``), numpy (F,).
    """
    from fishtrack_jax import estimation as est  # stage 2 is JAX-only (README, Architecture)

    geometry = dive_geometry(dive)
    c_t = np.array([c.time_s for c in contacts], np.float64)
    c_r = np.array([c.range_m for c in contacts], np.float64)
    c_b = np.array([c.bearing_rad for c in contacts], np.float64)
    c_rsd = np.array([c.range_sd_m for c in contacts], np.float64)
    c_bsd = np.array([c.bearing_sd_rad for c in contacts], np.float64)
    kwargs: dict[str, Any] = {}
    if mono is not None:
        kwargs.update(mono_range=mono[0], mono_range_var=mono[2])
    if fusion_params is not None:
        # fitted values (``fishtrack fit-fusion`` writes a whole FusionConfig) replace the
        # configured ones everywhere: pixel noise, sonar noise, process noise.
        fusion_config = fusion_params
    kwargs["config"] = fusion_config
    if len(contacts) and fusion_params is None:
        # each contact's own sds (from its echo's extent); fitted values replace them
        kwargs.update(sonar_range_sd=c_rsd, sonar_bearing_sd=c_bsd)
    n = len(times)
    if estimator == "ekf":
        stream = est.build_stream(times, np.where(valid[:, None], xy, np.nan), valid,
                                  c_t, c_r, c_b, **kwargs)
        frames, _, _ = est.run_ekf(stream, geometry, fusion_config, n_frames=n, smooth=smooth)
    else:
        hl: dict[str, Any] = {}
        if mono is not None:
            hl.update(mono_range=mono[0], mono_range_var=mono[1])
        # without contacts the range sd is never read; it is the config's all the same
        range_sd = c_rsd if len(contacts) else (fusion_config or FusionConfig()).sonar_range_sd_m
        frames = est.hold_last_estimates(times, np.where(valid[:, None], xy, np.nan), valid,
                                         c_t, c_r, range_sd, geometry=geometry,
                                         config=fusion_config, **hl)
    f = {k: np.asarray(v) for k, v in frames._asdict().items()}
    out = {
        "range_m": f["range_m"], "bearing_rad": f["bearing_rad"], "depth_m": f["depth_m"],
        "x_b_m": f["position_b"][:, 0], "y_b_m": f["position_b"][:, 1],
        "z_b_m": f["position_b"][:, 2],
        "range_m_sd": f["range_sd_m"], "bearing_rad_sd": f["bearing_sd_rad"],
        "depth_m_sd": f["depth_sd_m"],
        "x_b_m_sd": f["position_sd_b"][:, 0], "y_b_m_sd": f["position_sd_b"][:, 1],
        "z_b_m_sd": f["position_sd_b"][:, 2],
        "vx_b_m_s": f["velocity_b"][:, 0], "vy_b_m_s": f["velocity_b"][:, 1],
        "vz_b_m_s": f["velocity_b"][:, 2],
        "sensors": f["sensors"].astype(np.int64), "state_valid": f["valid"].astype(bool),
    }
    return out
