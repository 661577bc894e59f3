"""One recording, resumably: stage 1 in checksummed chunks, stage 2 once at the end.

:func:`process_recording` is what ``fishtrack run`` does for each recording, in this process
or in a Dask worker (:mod:`.distributed`): open and validate the dive (all metadata, truth
length) before the first frame; compute the stage-1 chunks the folder does not already hold
(:class:`.store.ChunkStore`), decoding ahead in a background thread (:mod:`.reader`); then
read the chunks back and run stage 2 (:func:`fishtrack.tracker.finish_track`: monocular
ranges, sonar contacts, the EKF and RTS smoother of :mod:`fishtrack.fusion`) and write the
outputs, each write-then-rename.

Nothing here changes a number: a chunk is a whole number of batches, so the batches — and
every per-frame result — are those of :func:`fishtrack.track` with the same batch size.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import platform
import time
import traceback
from typing import Any, Callable

import numpy as np

from ..core.config.batch import BatchConfig
from ..core.config.features import ConfidenceConfig
from . import atomic
from .forward_store import ForwardPassStore
from .malloc import fix_mmap_threshold
from .reader import prefetch
from .recordings import VIDEO_SUFFIXES
from .store import ChunkStore

__all__ = ["RecordingResult", "process_recording", "plan_batches", "RecordingError",
           "PreparedRecording", "prepare_recording", "chunks_by_task", "compute_chunk"]

#: Called as ``on_event(kind, **fields)``; kinds: "start", "frames", "stage", "done".
EventFn = Callable[..., None]


class RecordingError(ValueError):
    """A recording that ran but gave no usable result (e.g. no valid frame at all)."""


@dataclasses.dataclass
class RecordingResult:
    """What became of one recording (picklable: it comes back from Dask workers).

    Attributes:
        name: the output folder's name; source: the path given.
        ok: whether every output was written and the track has valid frames.
        message: one line: what failed and where, or "" when ok.
        out: the recording's output folder; summary: summary.json's contents (or None).
    """

    name: str
    source: str
    ok: bool
    message: str
    out: str
    summary: dict[str, Any] | None = None


def plan_batches(n_frames: int, batch_size: int, chunk_frames: int) -> tuple[int, int, list[str]]:
    """The batch size and chunk size actually used, and what was changed and why.

    The batch is capped at the recording's length (a 300-frame dive is not padded to
    ``--batch-size 4096``: memory and compute scale with the batch); a chunk is a whole
    number of batches, so chunking never changes a batch."""
    notes = []
    batch = int(batch_size)
    if n_frames > 0 and batch > n_frames:
        notes.append(f"batch size capped at the recording's {n_frames} frames (asked "
                     f"{batch_size}): a larger batch would only be padding")
        batch = n_frames
    chunk = int(chunk_frames)
    if chunk % batch:
        chunk = -(-chunk // batch) * batch
        notes.append(f"chunk size rounded up from {chunk_frames} to {chunk} frames, a whole "
                     f"number of {batch}-frame batches")
    return batch, chunk, notes


def _config_dict(cfg: Any) -> Any:
    if cfg is None:
        return None
    if dataclasses.is_dataclass(cfg):
        return json.loads(json.dumps(dataclasses.asdict(cfg), default=_jsonable))
    return cfg


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)


def _input_files(dive) -> dict[str, dict[str, Any]]:
    meta = dive.metadata
    paths = {"metadata": dive.path / "metadata.json", "video": dive.video_path}
    if meta.truth:
        paths["truth"] = dive.path / meta.truth
    if dive.sonar_capture_path is not None:
        paths["sonar_capture"] = dive.sonar_capture_path
    if meta.sonar_truth:
        paths["sonar_truth"] = dive.path / meta.sonar_truth
    out = {}
    for key, p in paths.items():
        if p.is_file():
            out[key] = {"path": str(p), "bytes": p.stat().st_size,
                        "sha256": atomic.sha256_file(p)}
        else:
            out[key] = {"path": str(p), "missing": True}
    return out


#: The folder inside a plain video's output folder that holds the dive description made for
#: it (metadata.json: the camera and fish prior from the options, the video by path).
PLAIN_VIDEO_DIVE = "recording"


def _plain_video_dive(video: pathlib.Path, out: pathlib.Path,
                      opts: dict[str, Any]) -> tuple[pathlib.Path, dict[str, Any]]:
    """A dive folder for a video without metadata, inside its output folder.

    The camera (``focal_px`` or ``hfov_deg``), the fish length prior (``fish_length_m``,
    ``fish_length_sd_m``) and ``fps`` come from *opts* (``fishtrack run``'s options), each
    default made explicit and said where it came from, as ``fishtrack track`` does
    (:func:`fishtrack.video_tracking.resolve_settings`). No truth, no sonar.

    Returns:
        (the dive folder, what was assumed: camera, fish, fps, each with its source).
    """
    from ..dive import create_dive_from_video
    from ..video_tracking import open_frame_source, resolve_settings

    source = open_frame_source(video)
    # the box is fishtrack track's start; a run's gabor path needs none (sift: --init-box)
    s = resolve_settings(source, {**opts, "box": (0.0, 0.0, 0.0, 0.0)})
    if not s.fps > 0:
        raise RecordingError(f"{video}: the video declares no frame rate; pass --fps")
    folder = out / PLAIN_VIDEO_DIVE
    create_dive_from_video(video.resolve(), folder, focal_px=s.focal_px, fps=s.fps,
                           fish=s.fish_prior())
    d = s.to_dict()
    assumed = {"camera": d["camera"], "fish": d["fish"], "fps": d["fps"],
               "fps_source": d["fps_source"]}
    return folder, assumed


def _validate_before_frames(dive) -> None:
    """Fail now, not after the whole pass: truth that cannot be read or is too short."""
    truth = dive.truth  # reads and parses truth.csv (DiveError names file and line)
    if truth is not None and len(truth) < dive.n_frames:
        raise RecordingError(f"{dive.path / dive.metadata.truth}: has {len(truth)} rows but "
                             f"the video has {dive.n_frames} frames; fix or drop 'truth' in "
                             "metadata.json")


def _resolve_configs(kw: dict[str, Any]) -> tuple[Any, Any]:
    from ..core.config.features import FeatureConfig
    from ..core.config.fusion import FusionConfig

    method = kw.get("method", "gabor")
    fc = kw.get("feature_config") or FeatureConfig.tuned()
    fus = kw.get("fusion_config")
    if fus is None and kw.get("fusion_params") is None:
        fus = FusionConfig.sift_tracking() if method == "sift" else FusionConfig.video_tracking()
    return fc, fus


def _compile_cache_state() -> dict[str, Any]:
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    state: dict[str, Any] = {"enabled": bool(folder), "folder": folder}
    if folder and os.path.isdir(folder):
        state["entries"] = sum(1 for _ in os.scandir(folder))
    return state


def _gabor_chunk(ops, dive, first: int, stop: int, batch: int, config, depth: int,
                 on_frames: Callable[[int], None], confidence_config=None) -> dict[str, np.ndarray]:
    from ..tracker import gabor_frame_validity, gabor_observations

    out = gabor_observations(ops, prefetch(dive.frames(batch, start=first, stop=stop), depth),
                             batch, config, on_frames)
    return gabor_frame_validity(out, dive, confidence_config) if out else {}


def _stage1(dive, store: ChunkStore, kw: dict[str, Any], batch: int, chunk: int,
            bcfg: BatchConfig, emit: EventFn) -> dict[str, Any]:
    """Compute the chunks the store lacks; returns counts and the perception time."""
    from ..backends import get as get_backend

    method = kw.get("method", "gabor")
    n = dive.n_frames
    n_chunks = max(1, -(-n // chunk))
    done = store.done_chunks()
    reused = [i for i in range(n_chunks) if i in done]
    frames_done = sum(done[i]["rows"] for i in reused)
    emit("frames", done=frames_done, total=n)
    computed, t_compute = 0, 0.0
    if store.manifest["stage1"].get("complete"):
        return {"chunks": n_chunks, "chunks_reused": len(reused), "chunks_computed": 0,
                "perception_s": 0.0}
    feature_config, _ = _resolve_configs(kw)
    if method == "gabor":
        ops = get_backend(kw.get("backend", "jax"))
        for i in range(n_chunks):
            if i in done:
                continue
            first, stop = i * chunk, min(n, (i + 1) * chunk)
            n_problems = len(dive.problems)
            t0 = time.perf_counter()

            def on_frames(m: int) -> None:
                nonlocal frames_done
                frames_done += m
                emit("frames", done=frames_done, total=n)

            cols = _gabor_chunk(ops, dive, first, stop, batch, feature_config,
                                bcfg.prefetch_batches, on_frames, kw.get("confidence_config"))
            t_compute += time.perf_counter() - t0
            if not cols:  # the video ended before this chunk (dive.problems says so)
                break
            store.write_chunk(i, first, int(cols["frame"][-1]) + 1, cols,
                              dive.problems[n_problems:])
            computed += 1
            if int(cols["frame"][-1]) + 1 < stop:
                break  # ended early inside this chunk: nothing after it to read
    else:
        computed, frames_done, t_compute = _sift_chunks(dive, store, kw, batch, chunk, bcfg,
                                                        emit, n_chunks, done, frames_done)
    store.mark_stage1_complete({"frames": int(frames_done)})
    return {"chunks": n_chunks, "chunks_reused": len(reused), "chunks_computed": computed,
            "perception_s": t_compute}


def _sift_chunks(dive, store: ChunkStore, kw: dict[str, Any], batch: int, chunk: int,
                 bcfg: BatchConfig, emit: EventFn, n_chunks: int, done: dict[int, Any],
                 frames_done: int) -> tuple[int, int, float]:
    """SIFT stage 1 chunk by chunk, the tracker's state saved with each (:mod:`.sift_chunks`).

    The tracker carries its state from frame to frame, so chunks are computed in order: a
    resumed run continues after the leading finished chunks from the last one's saved
    state (all from the start when that state is missing or altered). Returns (chunks
    computed, frames done, seconds)."""
    from ..tracker import sift_observations, sift_start
    from . import sift_chunks

    backend = kw.get("backend", "jax")
    init_box, init_point, init_frame = sift_start(dive, kw.get("init_box"), kw.get("init_point"))
    extra = {"init_box": [float(x) for x in init_box]}
    n = dive.n_frames
    k = 0  # leading finished chunks
    while k in done:
        k += 1
    progress = None
    if k >= n_chunks:
        return 0, frames_done, 0.0
    if k:
        last = done[k - 1]
        if "state_file" in last:
            progress = sift_chunks.load_state(store.folder / last["state_file"],
                                              last["state_sha256"])
        elif int(last["stop_frame"]) <= init_frame:
            progress = sift_chunks.new_progress(backend)  # the tracker had not started yet
    if progress is None:
        k, frames_done = 0, 0
        progress = sift_chunks.new_progress(backend)
    emit("frames", done=frames_done, total=n)
    computed, t_compute = 0, 0.0
    for i in range(k, n_chunks):
        first, stop = i * chunk, min(n, (i + 1) * chunk)
        n_problems = len(dive.problems)
        problems: list[str] = []
        t0 = time.perf_counter()
        n_before = max(0, min(stop, init_frame) - first)
        cols = {name: np.zeros(0) for name in sift_chunks.TRACK_COLUMNS}
        stepped = 0

        def on_frames(m: int) -> None:  # progress per batch of updates, not per chunk
            nonlocal stepped
            stepped += m
            emit("frames", done=frames_done + n_before + stepped, total=n)

        if first + n_before < stop:
            cols = sift_chunks.step_frames(
                progress, prefetch(dive.frames(batch, start=first + n_before, stop=stop),
                                   bcfg.prefetch_batches),
                init_box, init_point, problems, on_frames)
        obs = sift_observations(cols, first, n_before, kw.get("confidence_config"))
        t_compute += time.perf_counter() - t0
        rows = len(obs["frame"])
        if not rows:  # the video ended before this chunk (dive.problems says so)
            break
        stop_frame = int(obs["frame"][-1]) + 1
        state = {}
        if progress.started and stop_frame < n:
            rel = f"stage1/sift-state-{i:05d}.pkl"
            sha = sift_chunks.save_state(store.folder / rel, progress)
            state = {"state_file": rel, "state_sha256": sha}
        store.write_chunk(i, first, stop_frame, obs, problems + dive.problems[n_problems:],
                          {**extra, **state})
        if i:
            store.drop_state(i - 1)
        computed += 1
        frames_done += rows
        emit("frames", done=frames_done, total=n)
        if stop_frame < stop:
            break  # ended early inside this chunk: nothing after it to read
    return computed, frames_done, t_compute


def process_recording(source: str | os.PathLike, out: str | os.PathLike, kw: dict[str, Any],
                      *, name: str | None = None, video: bool = True, force: bool = False,
                      batch_config: BatchConfig | None = None,
                      on_event: EventFn | None = None) -> RecordingResult:
    """Track one recording into *out*, resuming what an earlier run there finished.

    Args:
        source: a dive folder (or its metadata.json).
        out: the recording's output folder.
        kw: :func:`fishtrack.track`'s keyword arguments (``fishtrack.cli.run.tracking_kwargs``).
        name: the recording's name in messages and progress (default: the folder's).
        video: write annotated.mp4 (False removes one left by an earlier run).
        force: replace a run with other settings in *out*.
        batch_config: chunking/streaming settings (``BatchConfig()``).
        on_event: progress callback, ``on_event(kind, name=..., **fields)``.

    Returns:
        :class:`RecordingResult`; a bad recording is a result with ``ok=False`` and a
        one-line message, never an exception (the other recordings of a batch go on).
    """
    source = pathlib.Path(source)
    out = pathlib.Path(out)
    name = name or source.name
    bcfg = batch_config or BatchConfig()

    def emit(kind: str, **fields) -> None:
        if on_event is not None:
            on_event(kind, name=name, **fields)

    fix_mmap_threshold(bcfg.malloc_mmap_threshold_bytes)  # a flat peak over long dives
    t_start = time.perf_counter()
    try:
        return _process(source, out, kw, name, video, force, bcfg, emit, t_start)
    except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the batch
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if os.environ.get("FISHTRACK_TRACEBACK") == "1":
            traceback.print_exc()
        emit("done", ok=False, message=msg)
        return RecordingResult(name=name, source=str(source), ok=False, message=msg,
                               out=str(out))


@dataclasses.dataclass
class PreparedRecording:
    """A recording opened and checked before its first frame (:func:`prepare_recording`).

    Attributes:
        dive: the open :class:`~fishtrack.dive.Dive`; dive_folder: its folder (for a plain
            video, the one made for it inside the output folder).
        settings: everything that decides the outputs (the store's fingerprint).
        batch, chunk: frames per perception call and per stored chunk; n_chunks: chunks.
        notes: what :func:`plan_batches` changed; assumed: a plain video's camera and fish
            prior (None for a dive folder); inputs: the input files' sizes and checksums;
        open_problems: problems found while opening; t_open: seconds spent opening.
    """

    dive: Any
    dive_folder: pathlib.Path
    settings: dict[str, Any]
    batch: int
    chunk: int
    n_chunks: int
    notes: list[str]
    assumed: dict[str, Any] | None
    inputs: dict[str, Any]
    open_problems: list[str]
    t_open: float


def prepare_recording(source: str | os.PathLike, out: str | os.PathLike, kw: dict[str, Any],
                      batch_config: BatchConfig | None = None) -> PreparedRecording:
    """Open *source* and check all of it that can be checked before the first frame.

    Raises:
        FileNotFoundError, RecordingError, DiveError: with the file (and key) named.
    """
    from .. import __version__
    from ..dive import open_dive

    source, out = pathlib.Path(source), pathlib.Path(out)
    bcfg = batch_config or BatchConfig()
    if not source.exists():
        raise FileNotFoundError(f"{source}: no such dive folder or file")
    assumed = None
    if source.is_file() and source.suffix.lower() in VIDEO_SUFFIXES:
        dive_folder, assumed = _plain_video_dive(source, out, kw.get("plain_video") or {})
    elif source.is_file() and source.name != "metadata.json":
        raise RecordingError(f"{source} is neither a dive folder (a folder with "
                             f"metadata.json) nor a video ({', '.join(VIDEO_SUFFIXES)})")
    elif source.is_dir() and not (source / "metadata.json").is_file():
        raise RecordingError(f"{source}: not a recording (no metadata.json in the folder)")
    else:
        dive_folder = source
    t0 = time.perf_counter()
    dive = open_dive(dive_folder, sonar_offset_s=kw.get("sonar_offset_s"))
    open_problems = list(dive.problems)  # found while opening (frame-count mismatch, ...)
    _validate_before_frames(dive)
    n = dive.n_frames
    if not n or n < 1:
        raise RecordingError(f"{dive.video_path}: the video has no frames")
    batch, chunk, notes = plan_batches(n, kw.get("batch_size", 16), bcfg.chunk_frames)
    feature_config, fusion_config = _resolve_configs(kw)
    method = kw.get("method", "gabor")
    inputs = _input_files(dive)
    t_open = time.perf_counter() - t0
    settings = {
        "fishtrack_version": __version__,
        "method": method, "backend": kw.get("backend", "jax"), "batch_size": batch,
        "chunk_frames": chunk, "estimator": kw.get("estimator", "ekf"),
        "smooth": bool(kw.get("smooth", True)), "use_sonar": bool(kw.get("use_sonar", True)),
        "init_box": None if kw.get("init_box") is None else [float(v) for v in kw["init_box"]],
        "feature_config": _config_dict(feature_config) if method == "gabor" else None,
        "fusion_config": _config_dict(fusion_config),
        "fusion_params": _config_dict(kw.get("fusion_params")),
        "confidence_config": _config_dict(kw.get("confidence_config") or ConfidenceConfig()),
        "recording": dive.metadata.to_dict(),  # camera, fish prior, mountings, sonar offset
        "assumed": assumed,  # a plain video's camera and fish prior, and where each came from
        "inputs": {k: {kk: vv for kk, vv in v.items() if kk != "path"}
                   for k, v in inputs.items()},
    }
    return PreparedRecording(dive=dive, dive_folder=dive_folder, settings=settings,
                             batch=batch, chunk=chunk, n_chunks=max(1, -(-n // chunk)),
                             notes=notes, assumed=assumed, inputs=inputs,
                             open_problems=open_problems, t_open=t_open)


def chunks_by_task(prep: PreparedRecording, kw: dict[str, Any]) -> bool:
    """Whether stage 1 of this recording may run as one task per chunk: the Gabor path is
    per-frame, so any chunk can be computed anywhere; the SIFT tracker carries its state from
    frame to frame (its chunks follow one another, :func:`process_recording`)."""
    return kw.get("method", "gabor") == "gabor" and prep.n_chunks > 1


def compute_chunk(dive_folder: str | os.PathLike, out: str | os.PathLike, kw: dict[str, Any],
                  settings: dict[str, Any], index: int,
                  batch_config: BatchConfig | None = None) -> int | None:
    """Stage 1 of chunk *index* of a Gabor recording as a task of its own (Dask).

    The chunk goes to ``out/stage1-parts/`` (:func:`.store.write_part`), to be adopted by the
    recording's stage-2 task; *settings* are :func:`prepare_recording`'s (made once, by the
    caller: the input checksums are not recomputed per chunk). Returns the chunk's rows, or
    None when the video ended before it or the chunk failed — the stage-2 task then computes
    (or reports) it itself, so a failure here costs time, never a result.
    """
    from ..backends import get as get_backend
    from ..dive import open_dive
    from .store import fingerprint, write_part

    bcfg = batch_config or BatchConfig()
    fix_mmap_threshold(bcfg.malloc_mmap_threshold_bytes)  # a Dask worker's chunk task too
    try:
        dive = open_dive(dive_folder, sonar_offset_s=kw.get("sonar_offset_s"))
        n_open = len(dive.problems)
        batch, chunk = int(settings["batch_size"]), int(settings["chunk_frames"])
        first, stop = index * chunk, min(dive.n_frames, (index + 1) * chunk)
        feature_config, _ = _resolve_configs(kw)
        cols = _gabor_chunk(get_backend(kw.get("backend", "jax")), dive, first, stop, batch,
                            feature_config, bcfg.prefetch_batches, lambda m: None,
                            kw.get("confidence_config"))
        if not cols:
            return None
        write_part(out, fingerprint(settings), index, first, int(cols["frame"][-1]) + 1, cols,
                   dive.problems[n_open:])
        return int(len(cols["frame"]))
    except Exception:  # noqa: BLE001 - the stage-2 task redoes the chunk and reports it
        if os.environ.get("FISHTRACK_TRACEBACK") == "1":
            traceback.print_exc()
        return None


def _process(source, out, kw, name, video, force, bcfg, emit, t_start) -> RecordingResult:
    from ..tracker import SonarStage

    prep = prepare_recording(source, out, kw, bcfg)
    dive, settings = prep.dive, prep.settings
    n = dive.n_frames
    store = ChunkStore(out, settings, force=force)
    emit("start", total=n, out=str(out))
    if store.outputs_intact() and (("annotated.mp4" in store.manifest["outputs"]) == video):
        summary = json.loads((out / "summary.json").read_text())
        emit("done", ok=True, message="", skipped="already finished")
        return RecordingResult(name=name, source=str(source), ok=True, message="",
                               out=str(out), summary=summary)
    store.clear_outputs()
    adopted = store.adopt_parts()  # chunks computed by tasks of their own (Dask), if any
    # The sonar chain needs only the capture: it runs in a thread while stage 1 decodes and
    # extracts (its contacts and problem lines are collected in stage 2, in the same place).
    sonar = (SonarStage(dive, settings["backend"])
             if settings["use_sonar"] and dive.sonar_capture_path is not None
             and bcfg.sonar_in_background else None)
    try:
        return _process_stages(source, out, kw, name, video, bcfg, emit, t_start, prep, store,
                               adopted, sonar)
    finally:
        if sonar is not None:
            sonar.join()  # never left running behind a failed recording


def _process_stages(source, out, kw, name, video, bcfg, emit, t_start, prep, store, adopted,
                    sonar) -> RecordingResult:
    from .. import __version__
    from ..report import annotate_video, plot_track
    from ..tracker import evaluate, finish_track

    dive, settings, batch, chunk = prep.dive, prep.settings, prep.batch, prep.chunk
    notes, assumed, inputs = prep.notes, prep.assumed, prep.inputs
    open_problems, t_open = prep.open_problems, prep.t_open
    _, fusion_config = _resolve_configs(kw)
    method = kw.get("method", "gabor")
    emit("stage", stage="perception")
    warmup = None
    stage1_emit = emit
    if bcfg.warm_up_stage2:  # stage 2's imports while stage 1 runs (fishtrack.batch.warmup)
        from .warmup import Warmup

        warmup = Warmup(start=False)

        def stage1_emit(kind: str, **fields) -> None:
            # started once stage 1's first frames are done (its own imports are behind it)
            if kind == "frames" and fields.get("done", 0) > 0 and not warmup.started:
                warmup.start()
            emit(kind, **fields)
    try:
        s1 = _stage1(dive, store, kw, batch, chunk, bcfg, stage1_emit)
    finally:
        if warmup is not None:
            warmup.join()  # nothing is imported beside stage 2's own work
    s1["chunks_reused"] -= len(adopted)

    emit("stage", stage="estimation")
    t0 = time.perf_counter()
    obs = store.read_columns()
    obs.pop("frame_ok", None)
    problems = open_problems + [p for p in store.problems() if p not in open_problems]
    init_box = None
    if method == "sift":
        ib = store.manifest["chunks"][0].get("init_box")
        init_box = None if ib is None else np.asarray(ib, np.float64)
    forward = ForwardPassStore(store)  # the EKF's forward pass in chunks on disk
    tr = finish_track(dive, obs, method=method, backend=settings["backend"],
                      problems=problems, perception_s=s1["perception_s"],
                      fusion_config=fusion_config, fusion_params=kw.get("fusion_params"),
                      estimator=settings["estimator"], smooth=settings["smooth"],
                      use_sonar=settings["use_sonar"], sift_init_box=init_box,
                      stage2_chunks={"storage": forward, "chunk_rows": bcfg.stage2_chunk_rows},
                      sonar=sonar)
    del obs
    t_estimate = time.perf_counter() - t0
    n_valid = int(np.count_nonzero(tr["valid"]))
    skipped = list(notes)
    if not settings["use_sonar"]:
        skipped.append("sonar: --no-sonar")
    elif dive.sonar_capture_path is None:
        skipped.append("sonar: the recording has no sonar capture")
    if dive.truth is None:
        skipped.append("evaluation: the recording has no truth")
    if not video:
        skipped.append("annotated.mp4: --no-video")

    t0 = time.perf_counter()
    with atomic.atomic_path(out / "track.parquet") as tmp:
        _write_track_parquet(tr, tmp)
    tr.to_csv(out / "track.csv")  # atomic itself, with its rows/sha256 sidecar .meta.json
    t_export = time.perf_counter() - t0
    evaluation = None
    if dive.truth is not None and n_valid:
        evaluation = evaluate(tr, dive)
    t0 = time.perf_counter()
    with atomic.atomic_path(out / "track.png") as tmp:
        plot_track(tr, dive.truth, tmp, title=f"{name}: {tr.method}/{tr.backend}")
    written = ["track.parquet", "track.csv", "track.csv.meta.json", "track.png"]
    if "nis_video" in tr.columns:  # the EKF's consistency over time (issue 12)
        from ..figures import plot_innovations

        with atomic.atomic_path(out / "innovations.png") as tmp:
            plot_innovations(tr, tmp, title=f"{name}: NIS per sensor")
        written.append("innovations.png")
    t_plot = time.perf_counter() - t0
    t_video = 0.0
    if video and n_valid:
        t0 = time.perf_counter()
        annotate_video(dive, tr, out / "annotated.mp4", show_progress=False)  # atomic itself
        t_video = time.perf_counter() - t0
        written.append("annotated.mp4")
    summary = {
        "recording": name, "source": str(source), "fishtrack_version": __version__,
        "frames": len(tr), "valid_frames": n_valid, "n_contacts": tr.info["n_contacts"],
        "method": tr.method, "backend": tr.backend,
        # how much of the recording was really tracked, and whether the filter was
        # consistent (fishtrack.fusion.fuse's diagnostics)
        **{k: tr.info[k] for k in ("tracked_frames", "lost_from_frame", "lost_spans",
                                   "consistency", "video_vetoed_frames", "video_vetoed_spans")
           if k in tr.info},
        **({"assumed": assumed} if assumed is not None else {}),
        "settings": settings, "inputs": inputs, "problems": tr.problems, "skipped": skipped,
        "outputs": written + ["summary.json"],
        "evaluation": evaluation,
        # below: how this run went, not what it computed (differs between a clean and a
        # resumed run; everything above does not)
        "timings_s": {"open_and_checksum": t_open, "perception": s1["perception_s"],
                      "estimation": t_estimate, "sonar_in_estimation": tr.info["sonar_s"],
                      "export": t_export, "plot": t_plot,
                      "annotate": t_video, "total": time.perf_counter() - t_start},
        "run": {"chunks": s1["chunks"], "chunks_reused": s1["chunks_reused"],
                "chunks_computed": s1["chunks_computed"],
                "chunks_by_tasks": len(adopted), "discarded": store.discarded,
                "stage2_chunks_reused": forward.reused, "stage2_chunks_computed": forward.computed,
                "perception_fps": (len(tr) / s1["perception_s"]
                                   if s1["perception_s"] > 0 else None),
                "stage1_devices": _stage1_devices(settings), "compile_cache": _compile_cache_state(),
                "host": platform.node(),
                "pid": os.getpid()},
    }
    atomic.write_text(out / "summary.json", json.dumps(summary, indent=2, default=_jsonable)
                      + "\n")
    if not n_valid:
        raise RecordingError(f"{name}: no frame of {len(tr)} gave a valid fish position "
                             "(all-NaN track); outputs written but the recording counts as "
                             "failed")
    forward.clear()  # a finished recording needs no stored forward pass
    store.record_outputs(written + ["summary.json"])
    emit("done", ok=True, message="")
    return RecordingResult(name=name, source=str(source), ok=True, message="", out=str(out),
                           summary=summary)


def _stage1_devices(settings: dict) -> dict | None:
    """The JAX devices stage 1's batches were split over (platform, count); None for torch."""
    if settings.get("backend", "jax") != "jax":
        return None
    from .devices import stage1_devices

    return stage1_devices()


def _write_track_parquet(tr, path: pathlib.Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = tr.ordered_names()
    pq.write_table(pa.table({n: np.asarray(tr.columns[n]) for n in names}), path,
                   compression="zstd")
