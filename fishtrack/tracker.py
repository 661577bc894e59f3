"""The engine that runs a recording: ``fishtrack.track`` and ``fishtrack run``.

Two stages, kept apart on purpose (README, Architecture):

1. **Per-frame perception, batched.** Frames stream from the dive in batches of a fixed
   size (the last one padded, so one jit compile serves the whole recording) through the
   Gabor feature path (``method="gabor"``, thesis ch. 2) or SIFT recognition
   (``method="sift"``, ch. 3) in the chosen backend; sonar scans go through the scan
   processing chain (ch. 4) into contacts.
2. **Sequential estimation, cheap.** The per-frame image positions, the monocular feature
   ranges (eq. 5.10–5.12) and the sonar contacts are merged into one time-sorted measurement
   stream and fused by the extended Kalman filter (forward, or RTS-smoothed for batch
   reprocessing) into range, bearing and depth with standard deviations (ch. 5, §6.2).
   The thesis's own hold-last rule is available as ``estimator="hold-last"``.

Nothing computed is lost to bad input: an unreadable frame becomes an invalid row and a line
in ``Track.problems``; a sonar capture that cannot be read leaves a video-only track and a
line saying why.
"""

from __future__ import annotations

import json
import pathlib
import time
from typing import Any

import numpy as np

from .dive import Dive, open_dive
from .progress import progress
from .tracks import Track

METHODS = ("gabor", "sift")


BACKENDS = ("jax", "torch")
ESTIMATORS = ("ekf", "hold-last", "none")


def _load_backend_features(backend: str):
    if backend == "jax":
        from fishtrack_jax import features
    elif backend == "torch":
        try:
            from fishtrack_torch import features
        except ImportError as exc:  # torch is an optional extra
            raise ImportError("backend='torch' needs the optional extra: "
                              "pip install 'fishtrack[torch]'") from exc
    else:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    return features


def _pad_batch(frames: np.ndarray, batch_size: int) -> np.ndarray:
    """Pad a short last batch with black frames so every call has the same shape."""
    n = frames.shape[0]
    if n == batch_size:
        return frames
    pad = np.zeros((batch_size - n,) + frames.shape[1:], frames.dtype)
    return np.concatenate([frames, pad], axis=0)


def _features_batch(features_mod, backend: str, frames: np.ndarray, config) -> dict[str, np.ndarray]:
    if backend == "jax":
        obs = features_mod.extract_features(frames, config)
        return {k: np.asarray(v) for k, v in obs._asdict().items()}
    import torch

    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)
    obs = features_mod.extract_features(x, config)
    return {k: v.detach().cpu().numpy() for k, v in obs._asdict().items()}


def _gabor_stage(dive: Dive, backend: str, batch_size: int, config, show_progress: bool,
                 problems: list[str]) -> dict[str, np.ndarray]:
    features_mod = _load_backend_features(backend)
    n = dive.n_frames
    rows: dict[str, list[np.ndarray]] = {}
    index_parts, ok_parts = [], []
    bar = progress(n, f"gabor/{backend}", enabled=show_progress)
    t0 = time.perf_counter()
    for batch in dive.frames(batch_size):
        m = len(batch)
        obs = _features_batch(features_mod, backend, _pad_batch(batch.frames, batch_size), config)
        for k, v in obs.items():
            rows.setdefault(k, []).append(v[:m])
        index_parts.append(batch.index)
        ok_parts.append(batch.ok)
        bar.update(m)
    bar.close()
    elapsed = time.perf_counter() - t0
    if not index_parts:
        raise ValueError(f"{dive.path}: the video yielded no frames")
    out = {k: np.concatenate(v, axis=0) for k, v in rows.items()}
    out["frame"] = np.concatenate(index_parts)
    out["frame_ok"] = np.concatenate(ok_parts)
    out["valid"] = out["valid"] & out["frame_ok"]
    out["_elapsed_s"] = np.array(elapsed)
    return out


def _sift_stage(dive: Dive, backend: str, batch_size: int, init_box, show_progress: bool,
                problems: list[str], init_point=None) -> dict[str, np.ndarray]:
    from .sift_tracker import track_sift

    if init_box is None:
        truth = dive.truth
        if truth is None:
            raise ValueError("method='sift' needs an initial box (x, y, w, h): pass init_box= "
                             "(or --init-box) for a dive without truth")
        first = np.flatnonzero(truth["visible"].astype(bool))
        if first.size == 0:
            raise ValueError(f"{dive.path}: the fish is never visible in truth.csv")
        r = truth[first[0]]
        init_box = (float(r["bbox_x"]), float(r["bbox_y"]), float(r["bbox_w"]), float(r["bbox_h"]))
        if init_point is None:
            # truth's x_px, y_px is the body centre, not the box centre (0.17 L apart)
            init_point = (float(r["x_px"]), float(r["y_px"]))
        init_frame = int(first[0])
    else:
        init_frame = 0
    t0 = time.perf_counter()
    result = track_sift(dive.frames(batch_size, start=init_frame), init_box, backend=backend,
                        batch_size=batch_size, fps=dive.metadata.fps, init_point=init_point)
    elapsed = time.perf_counter() - t0
    cols = result.columns
    n_before = init_frame
    def _pre(a, fill):
        a = np.asarray(a)
        return np.concatenate([np.full((n_before,) + a.shape[1:], fill, dtype=a.dtype), a])
    out = {
        "frame": np.concatenate([np.arange(n_before, dtype=np.int64),
                                 np.asarray(cols["frame"], np.int64)]),
        "valid": _pre(np.asarray(cols["valid"], bool), False),
        "position_xy": _pre(np.stack([cols["x_px"], cols["y_px"]], axis=1).astype(np.float64),
                            np.nan),
    }
    for src, dst in (("bbox_x", "box_x"), ("bbox_y", "box_y"), ("bbox_w", "box_w"),
                     ("bbox_h", "box_h"), ("n_matches", "n_matches"), ("n_inliers", "n_inliers"),
                     ("log_scale_sd", "log_scale_sd")):
        if src in cols:
            out[dst] = _pre(np.asarray(cols[src], np.float64), np.nan)
    problems.extend(result.problems)
    out["_init_box"] = np.asarray(init_box, np.float64)
    out["_elapsed_s"] = np.array(elapsed)
    return out


def _sonar_stage(dive: Dive, backend: str, problems: list[str]) -> list:
    path = dive.sonar_capture_path
    if path is None:
        return []
    from .sonar.contacts import find_contacts

    try:
        contacts = find_contacts(path, backend=backend)
    except Exception as exc:  # noqa: BLE001 - keep the video track, say why sonar is missing
        problems.append(f"{path}: sonar capture not used: {exc}")
        return []
    offset = float((dive.metadata.sonar or {}).get("time_offset_s", 0.0))
    if offset:
        contacts = [c._replace(time_s=c.time_s - offset) for c in contacts]
    return contacts


def _geometry(dive: Dive):
    from fishtrack_jax.estimation import make_geometry, mounting

    meta = dive.metadata
    cam = meta.camera
    return make_geometry(
        cam.focal_px, cam.cx, cam.cy,
        camera_mounting=mounting(meta.camera_mounting.translation_m,
                                 meta.camera_mounting.rotation_rpy_rad),
        sonar_mounting=mounting(meta.sonar_mounting.translation_m,
                                meta.sonar_mounting.rotation_rpy_rad))


def monocular_ranges(dive: Dive, tail_span_px: np.ndarray, body_width_px: np.ndarray,
                     valid: np.ndarray, fusion_config=None):
    """Feature-scaling ranges of every frame (eq. 5.10–5.12) with the dive's fish prior.

    Args:
        dive: the dive (intrinsics and fish-size prior from its metadata).
        tail_span_px, body_width_px: (F,) the whole fitted tail line and the body-line width
            in pixels, NaN (or ≤ 0) where not measured.
        valid: (F,) the frame's observation is valid.
        fusion_config: ``FusionConfig`` for the pixel sds of the two sizes.

    Returns:
        (range_m, var_m2, var_pixel_m2), each (F,), NaN where no feature was measured:
        ``var_m2`` includes the size prior's variance, ``var_pixel_m2`` only the per-frame
        measurement part (what the EKF takes, as it estimates the size bias as a state).

    §5.3.2 measures l from the tail's topmost point to the tail/body intersection, but the
    prior it divides (L = 9 cm, §5.4) is the tail's whole length; l and L must describe the
    same segment, so the whole fitted tail line is used.
    """
    from fishtrack_jax.estimation import monocular_range

    from .core.config.fusion import FusionConfig

    fc = fusion_config or FusionConfig.video_tracking()
    fish = dive.metadata.fish
    tail_px = np.asarray(tail_span_px, np.float64)
    width_px = np.asarray(body_width_px, np.float64)
    valid = np.asarray(valid, bool)
    tail_ok = valid & np.isfinite(tail_px) & (np.nan_to_num(tail_px) > 0)
    width_ok = valid & np.isfinite(width_px) & (np.nan_to_num(width_px) > 0)
    mono = monocular_range(
        np.where(tail_ok, tail_px, 1.0), np.where(width_ok, width_px, 1.0),
        dive.metadata.camera.focal_px, tail_valid=tail_ok, width_valid=width_ok,
        tail_length_m=fish.tail_length_m, tail_length_var_m2=fish.tail_length_var_m2,
        body_width_m=fish.body_line_width_m, body_width_var_m2=fish.body_line_width_var_m2,
        tail_sd_px=fc.tail_length_sd_px, width_sd_px=fc.body_line_width_sd_px)
    ok = np.asarray(mono.valid, bool)
    return (np.where(ok, np.asarray(mono.range_m, np.float64), np.nan),
            np.where(ok, np.asarray(mono.var_m2, np.float64), np.nan),
            np.where(ok, np.asarray(mono.var_pixel_m2, np.float64), np.nan))


def _monocular(dive: Dive, obs: dict[str, np.ndarray], fusion_config):
    tail_px = obs["tail_span_px"] if "tail_span_px" in obs else obs["tail_length_px"]
    v = obs["valid"].astype(bool)
    return monocular_ranges(dive, np.where(obs["tail_valid"] & v, tail_px, np.nan),
                            np.where(obs["body_valid"] & v, obs["body_width_px"], np.nan), v,
                            fusion_config)


def box_monocular_ranges(dive: Dive, box_w_px: np.ndarray, log_scale_sd: np.ndarray,
                         init_box, valid: np.ndarray, fusion_config=None):
    """Monocular ranges of the SIFT path from its tracked box scale (eq. 5.10 on the whole fish).

    The fish's apparent length is the initial box's length (its longer side: a side-on
    fish) times the tracked scale (box width / initial box width), and D = d·L/l with the
    fish's body length prior L (``dive.metadata.fish.length_m``), through the same scaling
    function as the Gabor path (``fishtrack_jax.estimation.monocular_range``, tail term
    only). The size prior's relative variance is the tail prior's (σ_L/L of §5.4: the
    fish's size, one ratio κ for all its parts). The per-frame length sd is the scale
    filter's relative sd times l, plus ``fusion_config.tail_length_sd_px`` in quadrature
    (the box's own pixel error; the filter's variance is 0 right after init).

    Args:
        dive: the dive (focal length and fish prior from its metadata).
        box_w_px: (F,) tracked box width, px; NaN where not tracked.
        log_scale_sd: (F,) the scale filter's sd of log box width.
        init_box: (x, y, w, h) the track started from.
        valid: (F,) the frame's observation is valid.
        fusion_config: ``FusionConfig`` (``tail_length_sd_px``); None takes
            ``FusionConfig.sift_tracking()``.

    Returns:
        (range_m, var_m2, var_pixel_m2) as :func:`monocular_ranges`; the EKF takes
        ``var_pixel_m2`` (× ``mono_range_var_scale``) as for the Gabor path.
    """
    from fishtrack_jax.estimation import monocular_range

    from .core.config.fusion import FusionConfig

    fc = fusion_config or FusionConfig.sift_tracking()
    fish = dive.metadata.fish
    _, _, w0, h0 = (float(v) for v in init_box)
    length_px = max(w0, h0) * np.asarray(box_w_px, np.float64) / w0
    rel_sd = np.nan_to_num(np.asarray(log_scale_sd, np.float64), nan=0.0)
    ok = np.asarray(valid, bool) & np.isfinite(length_px) & (np.nan_to_num(length_px) > 0)
    l = np.where(ok, length_px, 1.0)
    sd_px = np.sqrt((l * rel_sd) ** 2 + fc.tail_length_sd_px ** 2)
    rel_prior_var = fish.tail_length_var_m2 / fish.tail_length_m ** 2
    mono = monocular_range(
        l, np.ones_like(l), dive.metadata.camera.focal_px, tail_valid=ok,
        width_valid=np.zeros_like(ok), tail_length_m=fish.length_m,
        tail_length_var_m2=rel_prior_var * fish.length_m ** 2, tail_sd_px=sd_px)
    ok = np.asarray(mono.valid, bool)
    return (np.where(ok, np.asarray(mono.range_m, np.float64), np.nan),
            np.where(ok, np.asarray(mono.var_m2, np.float64), np.nan),
            np.where(ok, np.asarray(mono.var_pixel_m2, np.float64), np.nan))


def _estimate(dive: Dive, times: np.ndarray, xy: np.ndarray, valid: np.ndarray,
              mono: tuple[np.ndarray, np.ndarray] | None, contacts: list, estimator: str,
              smooth: bool, fusion_config, fusion_params) -> dict[str, np.ndarray]:
    from fishtrack_jax import estimation as est

    geometry = _geometry(dive)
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
        from fishtrack_jax.estimation.hold_last import hold_last_estimates

        hl: dict[str, Any] = {}
        if mono is not None:
            hl.update(mono_range=mono[0], mono_range_var=mono[1])
        frames = hold_last_estimates(times, np.where(valid[:, None], xy, np.nan), valid,
                                     c_t, c_r, c_rsd if len(contacts) else 0.03,
                                     geometry=geometry, config=fusion_config, **hl)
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


def track(dive_or_path: Dive | str | pathlib.Path, backend: str = "jax", method: str = "gabor",
          *, batch_size: int = 16, feature_config=None, fusion_config=None,
          fusion_params=None, estimator: str = "ekf", smooth: bool = True,
          use_sonar: bool = True, init_box=None, init_point=None,
          show_progress: bool = True) -> Track:
    """Track the fish through a whole recording (the engine behind ``fishtrack run``).

    Args:
        dive_or_path: a :class:`~fishtrack.dive.Dive` or a dive folder path.
        backend: "jax" (core) or "torch" (optional extra) for the perception ops.
        method: "gabor" (feature extraction, thesis ch. 2) or "sift" (recognition, ch. 3).
        batch_size: frames per perception call; the last batch is padded to this size.
        feature_config: ``fishtrack.core.config.FeatureConfig`` for the Gabor path, e.g. one
            written by ``fishtrack tune-gabor``. None takes ``FeatureConfig.tuned()`` (a
            zero-mean 4-orientation bank): the thesis's literal single filter,
            ``FeatureConfig.thesis()``, is nearly an oriented blur and on our synthetic dives
            segments the darkest background region instead of the fish.
        fusion_config: ``fishtrack.core.config.FusionConfig``; None takes
            ``FusionConfig.video_tracking()`` for ``method="gabor"`` and
            ``FusionConfig.sift_tracking()`` for ``method="sift"``: the measurement noise of
            each video path as measured on synthetic dives (correlated errors inflated so
            that the reported uncertainty stays honest).
        fusion_params: a fitted ``FusionConfig`` (``fishtrack fit-fusion``, read with
            ``fishtrack.estimation_io.load_fusion_params``) that replaces ``fusion_config``.
        estimator: "ekf" (extended Kalman filter), "hold-last" (the thesis's rule, §5.3.3)
            or "none" (image positions only).
        smooth: with the EKF, report the RTS-smoothed state (offline reprocessing); False
            reports the forward (online) filter.
        use_sonar: use the dive's sonar capture when it has one.
        init_box: (x, y, w, h) of the fish in the first frame for ``method="sift"``
            (default: the truth box of the first visible frame of a synthetic dive).
        init_point: (x, y) of the fish's body centre in that frame for ``method="sift"``,
            the point the track reports (default: truth's body centre when the box comes
            from truth, else the box centre, which lies 0.17 L behind the body centre).
        show_progress: progress bar (frames, fps, ETA) on stderr.

    Returns:
        :class:`~fishtrack.tracks.Track`, one row per frame.

    Raises:
        ValueError: unknown backend, method or estimator; a dive that cannot be opened
            (:class:`~fishtrack.dive.DiveError` names the file and key).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    dive = dive_or_path if isinstance(dive_or_path, Dive) else open_dive(dive_or_path)
    problems: list[str] = []

    if fusion_config is None and fusion_params is None:
        from .core.config.fusion import FusionConfig

        fusion_config = (FusionConfig.sift_tracking() if method == "sift"
                         else FusionConfig.video_tracking())
    if method == "gabor":
        if feature_config is None:
            from .core.config.features import FeatureConfig

            feature_config = FeatureConfig.tuned()
        obs = _gabor_stage(dive, backend, batch_size, feature_config, show_progress, problems)
    else:
        obs = _sift_stage(dive, backend, batch_size, init_box, show_progress, problems, init_point)
    problems.extend(dive.problems)
    elapsed = float(obs.pop("_elapsed_s"))
    sift_init_box = obs.pop("_init_box", None)

    frame = obs["frame"].astype(np.int64)
    times = frame.astype(np.float64) / dive.metadata.fps
    valid = obs["valid"].astype(bool)
    xy = np.asarray(obs["position_xy"], np.float64)
    columns: dict[str, np.ndarray] = {
        "frame": frame, "time_s": times, "valid": valid,
        "x_px": np.where(valid, xy[:, 0], np.nan), "y_px": np.where(valid, xy[:, 1], np.nan),
    }
    mono = None
    if method == "gabor":
        columns["orientation_rad"] = np.where(valid, obs["orientation_rad"], np.nan)
        columns["tail_length_px"] = np.where(obs["tail_valid"] & valid, obs["tail_length_px"], np.nan)
        if "tail_span_px" in obs:
            columns["tail_span_px"] = np.where(obs["tail_valid"] & valid, obs["tail_span_px"], np.nan)
        columns["body_width_px"] = np.where(obs["body_valid"] & valid, obs["body_width_px"], np.nan)
        for name, k in (("tail_x0", (0, 0)), ("tail_y0", (0, 1)), ("tail_x1", (1, 0)),
                        ("tail_y1", (1, 1))):
            columns[name] = np.where(valid, obs["tail_line"][:, k[0], k[1]], np.nan)
        for name, k in (("body_x0", (0, 0)), ("body_y0", (0, 1)), ("body_x1", (1, 0)),
                        ("body_y1", (1, 1))):
            columns[name] = np.where(valid, obs["body_line"][:, k[0], k[1]], np.nan)
        mono = _monocular(dive, obs, fusion_params or fusion_config)
        columns["mono_range_m"] = mono[0]
        columns["mono_range_m_sd"] = np.sqrt(mono[1])
    else:
        for name in ("box_x", "box_y", "box_w", "box_h", "n_matches", "n_inliers"):
            if name in obs:
                columns[name] = obs[name]
        if "log_scale_sd" in obs:
            mono = box_monocular_ranges(dive, obs["box_w"], obs["log_scale_sd"], sift_init_box,
                                        valid, fusion_params or fusion_config)
            columns["mono_range_m"] = mono[0]
            columns["mono_range_m_sd"] = np.sqrt(mono[1])

    contacts = _sonar_stage(dive, backend, problems) if use_sonar else []
    if estimator != "none":
        columns.update(_estimate(dive, times, xy, valid, mono, contacts, estimator, smooth,
                                 fusion_config, fusion_params))
    info = {"frames": int(len(frame)), "perception_s": elapsed,
            "perception_fps": len(frame) / elapsed if elapsed > 0 else float("nan"),
            "n_contacts": len(contacts), "estimator": estimator, "smooth": bool(smooth)}
    return Track(columns=columns, method=method, backend=backend, problems=problems,
                 contacts=contacts, info=info)


def evaluate(track_: Track, dive: Dive) -> dict[str, float]:
    """Compare a track with a synthetic dive's truth: detection rate, image and 3-D errors.

    Returns a dict: ``detection_rate`` (valid frames among side-on, fully visible ones),
    ``false_positive_rate`` (valid frames where the fish is not visible), image-position error
    median and 90th percentile in pixels and as a fraction of the fish length, and, when
    the track has a fused state, range / bearing / depth RMSE and the fraction of frames
    whose truth lies inside the reported 2σ interval of each.
    """
    truth = dive.truth
    if truth is None:
        raise ValueError(f"{dive.path}: no truth.csv to evaluate against")
    frames = track_["frame"]
    if len(frames) and int(frames.max()) >= len(truth):
        raise ValueError(f"{dive.path}: truth.csv has {len(truth)} rows but the track reaches "
                         f"frame {int(frames.max())}")
    t = truth[frames]
    names = t.dtype.names or ()
    missing = [c for c in ("frame", "visible", "x_px", "y_px", "length_px") if c not in names]
    if missing:
        raise ValueError(f"{dive.path}: truth.csv lacks the columns {missing}")
    visible = t["visible"].astype(bool)
    good = visible.copy()
    # synthetic dives mark the frames the thesis's assumptions hold in; a hand-made truth
    # file may not, and then every visible frame counts
    for flag in ("side_on", "fully_visible"):
        if flag in names:
            good &= t[flag].astype(bool)
    valid = track_["valid"]
    err = np.hypot(track_["x_px"] - t["x_px"], track_["y_px"] - t["y_px"])
    rel = err / np.maximum(t["length_px"], 1e-6)
    hit = valid & good
    out: dict[str, float] = {
        "frames": float(len(frames)),
        "eligible_frames": float(good.sum()),  # side-on, fully visible (where marked)
        "detection_rate": float(hit.sum() / max(good.sum(), 1)),
        "detection_within_10pct_rate": float((hit & (rel <= 0.10)).sum() / max(good.sum(), 1)),
        "false_positive_rate": float((valid & ~visible).sum() / max((~visible).sum(), 1)),
        "position_err_px_median": float(np.nanmedian(err[hit])) if hit.any() else float("nan"),
        "position_err_px_p90": float(np.nanpercentile(err[hit], 90)) if hit.any() else float("nan"),
        "position_err_rel_median": float(np.nanmedian(rel[hit])) if hit.any() else float("nan"),
    }
    if track_.has_fused_state:
        sv = track_["state_valid"] & visible
        for name in ("range_m", "bearing_rad", "depth_m"):
            if name not in names:
                continue
            e = track_[name] - t[name]
            sd = track_[f"{name}_sd"]
            ok = sv & np.isfinite(e)
            out[f"{name}_rmse"] = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")
            out[f"{name}_within_2sd"] = (float(np.mean(np.abs(e[ok]) <= 2 * sd[ok]))
                                         if ok.any() else float("nan"))
        out["state_valid_rate"] = float(sv.sum() / max(visible.sum(), 1))
    return out


def write_summary(path: str | pathlib.Path, summary: dict[str, Any]) -> pathlib.Path:
    path = pathlib.Path(path)
    path.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return path
