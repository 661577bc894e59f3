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

Stage 1 runs in a backend reached through :func:`fishtrack.backends.get` (numpy in, numpy
out); stage 2 is :mod:`fishtrack.fusion` (the EKF of :mod:`fishtrack_jax.estimation`) on the
monocular ranges of :mod:`fishtrack.monocular`. Scoring against truth is
:mod:`fishtrack.evaluation`.

Nothing computed is lost to bad input: an unreadable frame becomes an invalid row and a line
in ``Track.problems``; a sonar capture that cannot be read leaves a video-only track and a
line saying why.
"""

from __future__ import annotations

import json
import pathlib
import time
from typing import Any, Callable

import numpy as np

from .backends import BACKENDS
from .backends import get as get_backend
from .confidence import gabor_confidence, sift_confidence
from .core.config.batch import BatchConfig
from .core.config.features import ConfidenceConfig
from .dive import Dive, open_dive
from .evaluation import evaluate
from .fusion import dive_geometry, fuse
from .monocular import box_monocular_ranges, gabor_monocular_ranges, monocular_ranges
from .progress import progress
from .tracks import Track

__all__ = ["track", "finish_track", "gabor_observations", "gabor_frame_validity", "sift_start", "sift_observations", "evaluate", "write_summary", "monocular_ranges", "box_monocular_ranges",
           "METHODS", "BACKENDS", "ESTIMATORS"]

# the former private names, kept for callers that reach in (tests/test_tracking_bias.py)
_estimate = fuse
_geometry = dive_geometry

METHODS = ("gabor", "sift")
ESTIMATORS = ("ekf", "hold-last", "none")


def _pad_batch(frames: np.ndarray, batch_size: int) -> np.ndarray:
    """Pad a short last batch with black frames so every call has the same shape."""
    n = frames.shape[0]
    if n == batch_size:
        return frames
    pad = np.zeros((batch_size - n,) + frames.shape[1:], frames.dtype)
    return np.concatenate([frames, pad], axis=0)


def gabor_observations(ops, batches, batch_size: int, config,
                       on_frames: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Stage 1 of the Gabor path over frame batches: the observation columns, row per frame.

    The one batching loop of ``fishtrack.track`` and of ``fishtrack run``'s chunks
    (:mod:`fishtrack.batch`): each batch of ``batches`` (``Dive.frames``' ``FrameBatch``es,
    maybe from a prefetch thread) goes through ``ops.extract_features`` at ``batch_size``
    (a short last batch padded with black frames, so one compiled shape serves the whole
    recording), and the rows of the real frames are kept, with ``frame`` and ``frame_ok``.
    ``on_frames(m)`` is called after each batch of m frames. Returns {} when there was none.

    Batches are kept in flight. With one lane (``ops.feature_lanes()``: one device, or the
    torch twin), batch k + 1 is handed to the backend (``submit_features``: JAX dispatches it
    to the device(s) and returns) before batch k's results are read back, so the device does
    not wait for the host between batches. With several (JAX's CPU devices under ``fishtrack
    run``), batch k goes whole to lane k mod L (``submit_features(..., lane=)``: a
    one-device program) and is read back only once batch k + L has been handed to the same
    lane behind it, so every device has its next batch queued while the host reads, pads and
    collects: a split batch (one program over all devices) cannot be queued on XLA's CPU
    client, and its faster half waits for the slower. Rows are collected in batch order, and
    each batch is the same one-frame-a-step program on the same frames, so the rows are those
    of one batch at a time bit for bit (``tests/test_features_submit.py``). ``on_frames`` is
    called as each batch is read back (at most L batches after it was handed over). A batch
    that fails raises its error when it is read back, in batch order (what was read before
    it is returned by nobody: the chunk is not written).
    """
    from collections import deque

    rows: dict[str, list[np.ndarray]] = {}
    submit = getattr(ops, "submit_features", None)
    lanes_fn = getattr(ops, "feature_lanes", None)
    lanes = max(1, int(lanes_fn())) if submit is not None and lanes_fn is not None else 1

    def collect(result: Callable[[], Any], fb) -> None:
        m = len(fb)
        try:
            obs = result()
        except Exception as exc:  # the batch's own error, with the frames it was computing
            if len(fb.index):
                exc.add_note(f"while computing the Gabor features of frames "
                             f"{int(fb.index[0])}-{int(fb.index[-1])}")
            raise
        for k, v in obs._asdict().items():
            rows.setdefault(k, []).append(np.asarray(v)[:m])
        rows.setdefault("frame", []).append(fb.index)
        rows.setdefault("frame_ok", []).append(fb.ok)
        if on_frames is not None:
            on_frames(m)

    pending: deque = deque()
    for k, fb in enumerate(batches):
        frames = _pad_batch(fb.frames, batch_size)
        if submit is None:  # a backend without it: one batch at a time
            obs = ops.extract_features(frames, config)
            result = lambda obs=obs: obs  # noqa: E731
        elif lanes > 1:
            result = submit(frames, config, lane=k % lanes)
        else:
            result = submit(frames, config)
        pending.append((result, fb))
        while len(pending) > lanes:
            collect(*pending.popleft())
    while pending:
        collect(*pending.popleft())
    return {k: np.concatenate(v, axis=0) for k, v in rows.items()}


def _gabor_stage(dive: Dive, backend: str, batch_size: int, config, show_progress: bool,
                 problems: list[str], confidence_config=None) -> dict[str, np.ndarray]:
    ops = get_backend(backend)  # first: a missing backend says what to install, before any work
    bar = progress(dive.n_frames, f"gabor/{backend}", enabled=show_progress)
    t0 = time.perf_counter()
    out = gabor_observations(ops, dive.frames(batch_size), batch_size, config, bar.update)
    bar.close()
    elapsed = time.perf_counter() - t0
    if not out:
        raise ValueError(f"{dive.path}: the video yielded no frames")
    out = gabor_frame_validity(out, dive, confidence_config)
    out["_elapsed_s"] = np.array(elapsed)
    return out


def gabor_frame_validity(out: dict[str, np.ndarray], dive: Dive,
                         confidence_config=None) -> dict[str, np.ndarray]:
    """The Gabor path's per-frame ``valid`` after the frame decoded and the detection
    confidence (issue 12: P(on the fish); below the threshold the frame is invalid), with the
    ``confidence`` column added. Row-wise, so a chunk of a recording (``fishtrack run``) gets
    the same rows as the whole of it (``fishtrack.track``)."""
    confidence_config = confidence_config or ConfidenceConfig()
    out["valid"] = out["valid"] & out["frame_ok"]
    out["confidence"] = gabor_confidence(out, dive.metadata.camera.width, confidence_config)
    out["valid"] = out["valid"] & (out["confidence"] >= confidence_config.gabor_threshold)
    return out


def sift_start(dive: Dive, init_box, init_point=None) -> tuple[tuple, Any, int]:
    """Where the SIFT tracker starts: (init_box, init_point, first frame).

    Without ``init_box`` the truth box of the first frame where the fish is visible (a
    synthetic dive), with truth's body centre as the point; else frame 0.

    Raises:
        ValueError: no box and no truth, or a fish that is never visible.
    """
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
        return tuple(init_box), init_point, int(first[0])
    return tuple(init_box), init_point, 0


def sift_observations(cols: dict[str, np.ndarray], first_frame: int, n_before: int,
                      confidence_config=None) -> dict[str, np.ndarray]:
    """Stage-1 observation columns of the SIFT path from ``track_sift``'s columns.

    Row-wise, so a chunk of the tracker's rows (``fishtrack run``) gives the rows of the
    whole. ``first_frame``: the recording frame of the first output row; ``n_before``: rows
    before the tracker started (invalid, NaN), prepended; the tracker's rows follow, its
    ``frame`` (counted from its start) shifted to recording frames.
    """
    confidence_config = confidence_config or ConfidenceConfig()

    def _pre(a, fill):
        a = np.asarray(a)
        return np.concatenate([np.full((n_before,) + a.shape[1:], fill, dtype=a.dtype), a])

    start = int(first_frame) + int(n_before)
    out = {
        "frame": np.concatenate([np.arange(first_frame, start, dtype=np.int64),
                                 start + np.asarray(cols["frame"], np.int64)
                                 - (int(cols["frame"][0]) if len(cols["frame"]) else 0)]),
        "valid": _pre(np.asarray(cols["valid"], bool), False),
        "position_xy": _pre(np.stack([cols["x_px"], cols["y_px"]], axis=1).astype(np.float64),
                            np.nan),
    }
    for src, dst in (("bbox_x", "box_x"), ("bbox_y", "box_y"), ("bbox_w", "box_w"),
                     ("bbox_h", "box_h"), ("n_matches", "n_matches"), ("n_inliers", "n_inliers"),
                     ("log_scale_sd", "log_scale_sd")):
        if src in cols:
            out[dst] = _pre(np.asarray(cols[src], np.float64), np.nan)
    # issue 12: P(on the fish) per frame; below the threshold the frame is invalid
    out["confidence"] = _pre(sift_confidence(cols, confidence_config), 0.0)
    out["valid"] = out["valid"] & (out["confidence"] >= confidence_config.sift_threshold)
    return out


#: The SIFT stage's window detector (``SiftTracker(detector=...)``): OpenCV's SIFT on the
#: host, as the tracker's own benchmarks and real-track figures use, not the backend's JAX
#: SIFT (``None``), whose every window side compiles on first need (~20 CPU-s each; a
#: 10 s recording was mostly that) and which ran slower per frame (real track 3: 8.7
#: against 12.4 updates per CPU-s). Judged on synthetic dives against their truth
#: (docs/batch.md, "The SIFT stage at 320×240"). The resumable run builds its tracker so too.
RUN_SIFT_DETECTOR = "opencv"


def _sift_stage(dive: Dive, backend: str, batch_size: int, init_box, show_progress: bool,
                problems: list[str], init_point=None,
                confidence_config=None) -> dict[str, np.ndarray]:
    from .sift_tracker import track_sift

    init_box, init_point, init_frame = sift_start(dive, init_box, init_point)
    t0 = time.perf_counter()
    result = track_sift(dive.frames(batch_size, start=init_frame), init_box, backend=backend,
                        detector=RUN_SIFT_DETECTOR, batch_size=batch_size, fps=dive.metadata.fps, init_point=init_point)
    elapsed = time.perf_counter() - t0
    out = sift_observations(result.columns, 0, init_frame, confidence_config)
    problems.extend(result.problems)
    out["_init_box"] = np.asarray(init_box, np.float64)
    out["_elapsed_s"] = np.array(elapsed)
    return out


def _sonar_stage(dive: Dive, backend: str, problems: list[str]) -> list:
    path = dive.sonar_capture_path
    if path is None:
        return []
    import warnings

    from .sonar import open_pings
    from .sonar.contacts import find_contacts

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the damage goes to the problem lines, record by record
            pings = open_pings(path)
        contacts = find_contacts(pings, backend=backend, feeds_video=True)
    except Exception as exc:  # noqa: BLE001 - keep the video track, say why sonar is missing
        problems.append(f"{path}: sonar capture not used: {exc}")
        return []
    # A damaged capture keeps its good records (issue 13): say which bytes were dropped.
    problems.extend(f"{path}: byte offset {off}: {n} bytes dropped ({why}); the other records used"
                    for off, n, why in getattr(pings, "problems", []))
    if getattr(pings, "truncated_at", None) is not None:
        problems.append(f"{path}: capture ends early at byte offset {pings.truncated_at}; the records before it used")
    offset = float((dive.metadata.sonar or {}).get("time_offset_s", 0.0))
    if offset:
        contacts = [c._replace(time_s=c.time_s - offset) for c in contacts]
    return contacts


class SonarStage:
    """The sonar stage (:func:`_sonar_stage`: capture → contacts) in a thread of its own.

    It needs only the capture, so ``fishtrack run`` starts it before perception and collects
    it in stage 2 (:func:`finish_track`'s ``sonar``): the sonar chain's compile and its host
    labelling overlap the video's decoding and the feature path. The contacts and problem
    lines are those of :func:`_sonar_stage` on the same capture; an exception raised in the
    thread is raised again by :meth:`__call__`.
    """

    def __init__(self, dive: Dive, backend: str):
        import threading

        self._problems: list[str] = []
        self._result: list | None = None
        self._error: BaseException | None = None
        self.seconds = 0.0

        def work() -> None:
            t0 = time.perf_counter()
            try:
                self._result = _sonar_stage(dive, backend, self._problems)
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller
                self._error = exc
            self.seconds = time.perf_counter() - t0

        self._thread = threading.Thread(target=work, name="fishtrack-sonar", daemon=True)
        self._thread.start()

    def join(self) -> None:
        """Wait for the thread (also after a failure elsewhere: nothing is left running)."""
        self._thread.join()

    def __call__(self) -> tuple[list, list[str], float]:
        """(contacts, problem lines, seconds the stage ran), once it has finished."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return list(self._result or []), list(self._problems), self.seconds


def track(dive_or_path: Dive | str | pathlib.Path, backend: str = "jax", method: str = "gabor",
          *, batch_size: int = 16, feature_config=None, fusion_config=None,
          fusion_params=None, estimator: str = "ekf", smooth: bool = True,
          use_sonar: bool = True, init_box=None, init_point=None,
          show_progress: bool = True, confidence_config=None) -> Track:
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
        confidence_config: ``fishtrack.core.config.ConfidenceConfig``, the detection
            confidence's maps and thresholds (None: the calibrated defaults). A frame whose
            confidence is below the path's threshold is invalid.

    With the JAX backend's Gabor path, a call that is the process's first JAX work gives JAX
    one CPU device per core (``fishtrack.batch.use_cpu_devices``; ``$JAX_NUM_CPU_DEVICES``
    overrides) and each batch is split over them: the outputs are the same as on one.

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
    if backend == "jax" and method == "gabor":  # one CPU device per core, if JAX has not
        # started yet (else its count stays): the batch is split over them, same outputs
        from .batch.devices import use_cpu_devices

        use_cpu_devices()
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
        obs = _gabor_stage(dive, backend, batch_size, feature_config, show_progress, problems,
                           confidence_config)
    else:
        obs = _sift_stage(dive, backend, batch_size, init_box, show_progress, problems, init_point,
                          confidence_config)
    problems.extend(dive.problems)
    elapsed = float(obs.pop("_elapsed_s"))
    sift_init_box = obs.pop("_init_box", None)
    return finish_track(dive, obs, method=method, backend=backend, problems=problems,
                        perception_s=elapsed, fusion_config=fusion_config,
                        fusion_params=fusion_params, estimator=estimator, smooth=smooth,
                        use_sonar=use_sonar, sift_init_box=sift_init_box)


def finish_track(dive: Dive, obs: dict[str, np.ndarray], *, method: str, backend: str,
                 problems: list[str], perception_s: float, fusion_config, fusion_params,
                 estimator: str, smooth: bool, use_sonar: bool, sift_init_box=None,
                 stage2_chunks: dict[str, Any] | None = None,
                 sonar: Callable[[], tuple[list, list[str], float]] | None = None) -> Track:
    """Stage 2 of :func:`track`: the track columns, monocular ranges, sonar and fusion.

    ``obs`` is stage 1's per-frame output (the Gabor observation columns, or the SIFT
    tracker's, with ``frame`` and ``valid``), held in memory or read back from the chunks
    of a batch run (:mod:`fishtrack.batch`); ``fusion_config`` must already be resolved
    (:func:`track` picks the method's default). ``stage2_chunks``: the EKF's forward pass in
    chunks in a store (``fishtrack.fusion.fuse``'s ``chunked``; the batch runner's on disk);
    None: the same chunks in memory, so that a track and a batch run of one recording share
    one computation (the per-frame read-out of a chunk is compiled for the chunk's length, and
    XLA may round a norm differently at another length: 1 ulp of float32 in range).
    ``sonar``: the sonar stage already started elsewhere (``fishtrack run`` runs it in a
    thread during perception, :class:`SonarStage`): called for (contacts, its problem lines,
    seconds), the lines appended where the stage itself would have appended them."""
    elapsed = float(perception_s)
    if stage2_chunks is None:
        from fishtrack_jax.estimation.chunked import MemoryChunkStorage

        stage2_chunks = {"storage": MemoryChunkStorage(), "chunk_rows": BatchConfig().stage2_chunk_rows}

    frame = obs["frame"].astype(np.int64)
    times = frame.astype(np.float64) / dive.metadata.fps
    valid = obs["valid"].astype(bool)
    xy = np.asarray(obs["position_xy"], np.float64)
    columns: dict[str, np.ndarray] = {
        "frame": frame, "time_s": times, "valid": valid,
        "confidence": np.asarray(obs["confidence"], np.float64),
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
        mono = gabor_monocular_ranges(dive, obs, fusion_params or fusion_config)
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

    if use_sonar and sonar is not None:
        contacts, sonar_problems, t_sonar = sonar()
        problems.extend(sonar_problems)
    else:
        t_sonar = time.perf_counter()
        contacts = _sonar_stage(dive, backend, problems) if use_sonar else []
        t_sonar = time.perf_counter() - t_sonar
    fused_info: dict[str, Any] = {}
    if estimator != "none":
        # confidence: the video path's per-frame detection confidence (absent: 1 where valid)
        columns.update(fuse(dive, times, xy, valid, mono, contacts, estimator, smooth,
                            fusion_config, fusion_params, confidence=obs.get("confidence"),
                            diagnostics=fused_info, chunked=stage2_chunks))
    info = {"frames": int(len(frame)), "perception_s": elapsed,
            "perception_fps": len(frame) / elapsed if elapsed > 0 else float("nan"),
            "n_contacts": len(contacts), "estimator": estimator, "smooth": bool(smooth),
            "sonar_s": t_sonar,  # the scan chain's share of stage 2 (its compile included)
            **fused_info}
    return Track(columns=columns, method=method, backend=backend, problems=problems,
                 contacts=contacts, info=info)


def write_summary(path: str | pathlib.Path, summary: dict[str, Any]) -> pathlib.Path:
    path = pathlib.Path(path)
    path.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return path
