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

from .core.config.batch import StreamPaddingConfig
from .core.config.fusion import FusionConfig
from .dive import Dive

__all__ = ["dive_geometry", "fuse", "STATE_COLUMNS"]

#: The fused-state columns left empty (NaN) where the fish is lost.
STATE_COLUMNS = ("range_m", "bearing_rad", "depth_m", "x_b_m", "y_b_m", "z_b_m", "range_m_sd",
                 "bearing_rad_sd", "depth_m_sd", "x_b_m_sd", "y_b_m_sd", "z_b_m_sd", "vx_b_m_s",
                 "vy_b_m_s", "vz_b_m_s")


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
         smooth: bool, fusion_config, fusion_params, *, confidence: np.ndarray | None = None,
         diagnostics: dict | None = None,
         padding: StreamPaddingConfig | None = StreamPaddingConfig(),
         chunked: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    """Stage 2: fuse a track's image positions, monocular ranges and sonar contacts.

    Args:
        dive: the dive (camera and mountings: :func:`dive_geometry`).
        times, xy, valid: (F,) frame times s, (F, 2) image positions px, (F,) valid.
        mono: None or (range_m, var_m2, var_pixel_m2), each (F,) (``fishtrack.monocular``).
        contacts: sonar contacts (``fishtrack.sonar.contacts.SonarContact``), time-ordered.
        estimator: "ekf" (forward, or RTS-smoothed with ``smooth``) or "hold-last" (§5.3.3).
        fusion_config: ``FusionConfig``; fusion_params: a fitted one that replaces it.
        confidence: optional (F,) detection confidence in [0, 1] of the video path (None: 1
            where valid); the EKF rejects frames below ``min_video_confidence`` (and
            down-weights the rest with ``video_confidence_weighting``), hold-last drops them.
        diagnostics: optional dict, filled with ``frames``, ``tracked_frames``,
            ``lost_from_frame`` (start of the lost span that runs to the end, or None),
            ``lost_spans`` [(first, last)], and for the EKF ``consistency``
            (``diagnostics.nis_consistency``) and, with ``video_sonar_veto``,
            ``video_vetoed_frames`` / ``video_vetoed_spans`` (the video frames a sonar contact
            contradicted, left out of the filter) — for ``Track.info``.
        padding: the EKF's stream and frame count are padded to these fixed lengths so that
            recordings of other lengths reuse one compiled filter (the result is that of the
            unpadded stream, bit for bit); None pads nothing.
        chunked: None, or ``fishtrack_jax.estimation.chunked.run_ekf_chunked``'s
            ``storage``, ``chunk_rows`` (and ``on_chunk``): the EKF's forward pass in chunks in
            that store, not in memory (the same result; issue 14).

    Returns:
        the fused state's track columns (range, bearing, depth, body-frame position and
        velocity, each with its sd; ``sensors``, ``state_valid``; for the EKF ``nis_video``,
        ``nis_video_dof`` (the frame's NIS, NaN where not tried) and ``nis_sonar`` (the last
        sonar contact's since the previous frame)), numpy (F,). Where no sensor confirmed the
        fish for longer than ``lost_after_s`` the state is lost: ``state_valid`` False and
        the state columns NaN.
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
    cfg = fusion_config or FusionConfig()
    if confidence is not None and cfg.video_confidence_noise_exponent > 0:
        from .confidence import confidence_pixel_sd  # σ · c^(−γ) per frame (issue 12)

        kwargs["pixel_sd"] = confidence_pixel_sd(cfg, confidence)
    extra: dict[str, np.ndarray] = {}
    lost = np.zeros(n, bool)
    diag: dict[str, Any] = {}
    if estimator == "ekf" and cfg.tracklet_min_frames > 1:
        # frames of tracklets too short to be the fish (FusionConfig.tracklet_min_frames)
        from fishtrack_jax.estimation.identity import short_tracklet_frames, video_tracklets

        short = short_tracklet_frames(video_tracklets(times, xy, valid, dive.metadata.camera.width, cfg),
                                      cfg.tracklet_min_frames, causal=not smooth)
        valid = np.asarray(valid, bool) & ~short
        diag.update(video_short_tracklet_frames=int(short.sum()))
    if estimator == "ekf" and cfg.video_sonar_veto and len(contacts):
        # video stretches on another object: a sonar contact contradicts their tracklet
        # (fishtrack_jax.estimation.identity; online, only contacts already seen count)
        from fishtrack_jax.estimation.identity import sonar_veto

        vetoed = sonar_veto(times, xy, valid, c_t, c_r, c_b, c_bsd, geometry, dive.metadata.camera.width,
                            cfg, causal=not smooth, mono_range=None if mono is None else mono[0]).vetoed
        valid = np.asarray(valid, bool) & ~vetoed
        diag.update(video_vetoed_frames=int(vetoed.sum()), video_vetoed_spans=est.lost_spans(vetoed))
    if estimator == "ekf":
        stream = est.build_stream(times, np.where(valid[:, None], xy, np.nan), valid,
                                  c_t, c_r, c_b, video_confidence=confidence, **kwargs)
        n_rows = int(stream.times.shape[0])
        n_frames = n
        if padding is not None:  # one compiled shape for many recordings (StreamPaddingConfig)
            stream = est.pad_stream(stream, padding.bucket(n_rows))
            n_frames = padding.bucket(n)
        if chunked is None:
            frames, filtered, _ = est.run_ekf(stream, geometry, fusion_config, n_frames=n_frames,
                                              smooth=smooth, n_rows=n_rows)
        else:  # the forward pass stored in chunks (issue 14): same result, constant memory
            from fishtrack_jax.estimation.chunked import run_ekf_chunked

            frames, filtered = run_ekf_chunked(stream, geometry, fusion_config, n_frames=n_frames,
                                               smooth=smooth, n_rows=n_rows, **chunked)
        age = np.asarray(est.confirmation_age(stream, filtered, n_frames=n_frames,
                                              two_sided=smooth))[:n]
        # back to the real rows and frames: the padding is not part of the result
        frames = type(frames)(*(np.asarray(v)[:n] for v in frames))
        filtered = type(filtered)(*(np.asarray(v)[:n_rows] for v in filtered))
        stream = stream._replace(**{k: np.asarray(getattr(stream, k))[:n_rows]
                                    for k in ("times", "kind", "z", "R", "valid", "frame",
                                              "contact")})
        lost = ~(age <= cfg.lost_after_s)
        extra = _nis_columns(est, stream, filtered, n)
        diag["consistency"] = est.nis_consistency(filtered, cfg)
    else:
        if confidence is not None:
            conf = np.asarray(confidence, np.float64)
            valid = valid & (np.where(np.isfinite(conf), conf, 0.0) >= cfg.min_video_confidence)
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
        "sensors": f["sensors"].astype(np.int64), "state_valid": f["valid"].astype(bool) & ~lost,
    }
    for name in STATE_COLUMNS:
        out[name] = np.where(lost, np.nan, out[name])
    out.update(extra)
    if diagnostics is not None:
        spans = est.lost_spans(~out["state_valid"])
        diagnostics.update(frames=int(n), tracked_frames=int(out["state_valid"].sum()),
                           lost_from_frame=(spans[-1][0] if spans and spans[-1][1] == n - 1 else None),
                           lost_spans=spans, **diag)
    return out


def _nis_columns(est, stream, filtered, n: int) -> dict[str, np.ndarray]:
    # the NIS per frame: the frame's own video row, and the last sonar row before it
    frame = np.asarray(stream.frame)
    series_rows = (np.asarray(filtered.flags) & (est.FLAG_INVALID | est.FLAG_NAN | est.FLAG_LOW_CONFIDENCE)) == 0
    nis = np.asarray(filtered.nis, np.float64)
    dof = np.asarray(filtered.dof)
    video = np.full(n, np.nan)
    video_dof = np.zeros(n, np.int64)
    rows = np.flatnonzero((frame >= 0) & series_rows)
    video[frame[rows]] = nis[rows]
    video_dof[frame[rows]] = dof[rows]
    sonar = np.full(n, np.nan)
    srows = np.flatnonzero((np.asarray(stream.kind) == est.KIND_SONAR) & series_rows)
    if srows.size:
        # the frame row that follows each sonar row (its frame index); sonar after the last
        # frame goes to the last frame
        frame_rows = np.flatnonzero(frame >= 0)
        k = np.searchsorted(frame_rows, srows)
        target = np.where(k < frame_rows.size, frame[frame_rows[np.minimum(k, frame_rows.size - 1)]], n - 1)
        sonar[target] = nis[srows]
    return {"nis_video": video, "nis_video_dof": video_dof, "nis_sonar": sonar}
