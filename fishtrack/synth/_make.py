"""`make_dive`: write a complete synthetic dive folder (video, metadata, truth, masks, sonar)."""

from __future__ import annotations

import collections
import csv
import dataclasses
import importlib
import importlib.util
import math
from pathlib import Path

import numpy as np

from ..core.config.camera import (
    DEFAULT_CAMERA_MOUNTING,
    DEFAULT_SONAR_MOUNTING,
    CameraIntrinsics,
    FishPrior,
)
from ..core.config.synthetic_dive import DEFAULT_DIVE_CONFIG
from ..dive import METADATA_NAME, VIDEO_CRC32_NAME, DiveMetadata, write_frame_crc32
from ..video import VideoWriter
from .render import DiveRenderer
from .scenarios import get_scenario

__all__ = ["make_dive", "load_truth_masks", "TRUTH_COLUMNS", "default_fps",
           "TRUTH_NAME", "MASKS_NAME"]

TRUTH_NAME = "truth.csv"
MASKS_NAME = "truth_masks.npz"

#: truth.csv columns, in order (the first ten are the public contract in the README's Conventions).
TRUTH_COLUMNS = (
    "frame", "time_s", "visible", "x_px", "y_px", "range_m", "bearing_rad", "depth_m",
    "heading_rad", "length_px",
    "side_on", "fully_visible", "bbox_x", "bbox_y", "bbox_w", "bbox_h",
    "x_cam_m", "y_cam_m", "z_cam_m",
    "tail_x0", "tail_y0", "tail_x1", "tail_y1", "body_x0", "body_y0", "body_x1", "body_y1",
    "tail_length_px", "body_width_px", "pitch_rad", "tail_beat_rad",
)

#: Frame-rate presets by image size (the thesis's cameras): 320×240 at 30 Hz, 640×480 at 20 Hz.
_FPS_PRESETS = {(320, 240): 30.0, (640, 480): 20.0}


def default_fps(size: tuple[int, int]) -> float:
    """The preset frame rate for an image size: 20 Hz for 640×480, else 30 Hz."""
    return _FPS_PRESETS.get((int(size[0]), int(size[1])), 30.0)


def _format(value) -> str:
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return "" if math.isnan(value) else repr(value)
    return str(int(value)) if isinstance(value, (bool, np.integer, np.bool_)) else str(value)


def _sonar_writer():
    """`fishtrack.sonar.synth.write_dive_sonar` when that module exists, else None."""
    try:
        if importlib.util.find_spec("fishtrack.sonar.synth") is None:
            return None
    except (ImportError, ValueError):
        return None
    module = importlib.import_module("fishtrack.sonar.synth")
    return getattr(module, "write_dive_sonar", None)


def _render_block(renderer: DiveRenderer, start: int, stop: int) -> list[tuple]:
    """Frames start … stop − 1: (image, truth row, bit-packed mask) each."""
    out = []
    for index in range(start, stop):
        image, truth = renderer.render(index)
        out.append((image, truth.row, np.packbits(truth.mask, axis=-1)))
    return out


def _render_block_in_worker(renderer_args: tuple, start: int, stop: int) -> list[tuple]:
    """`_render_block` in a worker process, with a renderer of its own (frame k depends only
    on the renderer's arguments and k, so any process renders it alike)."""
    *args, target_fish = renderer_args
    return _render_block(DiveRenderer(*args, target_fish=target_fish), start, stop)


def _pooled_blocks(renderer_args: tuple, n_frames: int, workers: int, chunk: int):
    """Yield the dive's frame blocks in order, rendered by *workers* spawned processes with
    at most two blocks per worker in flight."""
    import concurrent.futures
    import multiprocessing

    # "spawn": a forked child of a process that has started JAX's threads may deadlock.
    context = multiprocessing.get_context("spawn")
    starts = list(range(0, n_frames, chunk))
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        pending = collections.deque()
        for start in starts:
            pending.append(pool.submit(_render_block_in_worker, renderer_args, start,
                                       min(start + chunk, n_frames)))
            if len(pending) >= 2 * workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def load_truth_masks(dive_dir: str | Path) -> np.ndarray:
    """The per-frame target-fish masks of a synthetic dive, (N, H, W) bool.

    A pixel is True where at least half of its area shows the target fish (not hidden by
    the second fish or the occluder). Stored bit-packed in ``truth_masks.npz``.
    """
    with np.load(Path(dive_dir) / MASKS_NAME) as data:
        packed, width = data["masks_packed"], int(data["width"])
    return np.unpackbits(packed, axis=-1, count=width).astype(bool)


def make_dive(
    path: str | Path,
    scenario: str = "clear",
    seconds: float = 10.0,
    seed: int = 0,
    size: tuple[int, int] = (320, 240),
    fps: float | None = None,
    *,
    sonar: bool = True,
    fish: FishPrior = FishPrior(),
    camera: CameraIntrinsics | None = None,
    progress: bool = False,
    target_fish: bool = True,
    workers: int = 1,
    sonar_sweep_s: float | None = None,
) -> Path:
    """Synthesise a dive folder: video, metadata, per-frame truth and masks, sonar.

    Writes ``video.mkv`` (`fishtrack.video.VideoWriter`: HuffYUV, lossless, intra-only, so
    damage stays in its frame), ``video_crc32.txt`` (each frame's CRC-32, checked on read by
    `fishtrack.dive.Dive.frames`), ``metadata.json`` (`fishtrack.dive`),
    ``truth.csv`` (below), ``truth_masks.npz`` (the target fish's visible pixels per frame;
    read with `load_truth_masks`), and, when the sonar simulator is installed and *sonar* is
    True, the sonar capture and ``sonar_truth.csv`` written by
    ``fishtrack.sonar.synth.write_dive_sonar`` (its returned dict becomes the metadata's
    "sonar" entry). Frames are rendered one at a time, or by *workers* processes in blocks
    of `RenderSettings.pool_chunk_frames` (a few blocks in flight, so memory stays bounded),
    and written in order; the files are the same either way.

    Deterministic: the same arguments give byte-identical frames and truth, and frame k
    depends only on (scenario, seed, k) — a shorter dive is a prefix of a longer one (the
    "occluded" kelp sweep is timed by *seconds*, the one exception).

    ``truth.csv`` has one row per frame, with these columns (camera frame: X forward along
    the optical axis, Y starboard, Z down; pixels: x = column, y = row, origin top-left):

    - ``frame``, ``time_s`` (= frame / fps);
    - ``visible``: 1 if any pixel shows the target fish;
    - ``x_px``, ``y_px``: pinhole projection (eq. 5.8) of the fish's **body centre** (the
      centre of the body, 0.17 L ahead of the length's midpoint, see `fishtrack.synth.render`);
      ``u = cx + f·Y/X``, ``v = cy + f·Z/X`` with the metadata intrinsics, exactly;
    - ``range_m`` = |(X, Y, Z)|, the Euclidean distance camera → body centre;
    - ``bearing_rad`` = atan2(Y, X), positive to starboard; ``depth_m`` = Z, positive down,
      relative to the camera;
    - ``heading_rad``: yaw of the fish's snout direction (cos h, sin h, 0) in the camera's
      X–Y plane: ±π/2 swims across the view (side-on), π at the camera, 0 away;
    - ``length_px``: image distance between the projected snout and tail tip;
    - ``side_on``: 1 if |sin(heading)| > cos 30°, i.e. within 30° of swimming straight across;
    - ``fully_visible``: 1 if the whole fish is inside the frame (its silhouette touches no
      image border) and no pixel of it is hidden by the occluder or the second fish;
    - ``bbox_x, bbox_y, bbox_w, bbox_h``: bounding box of the fish's whole (unoccluded)
      silhouette, clipped to the image, in pixels (empty: blank cells);
    - ``x_cam_m, y_cam_m, z_cam_m``: the body centre (X, Y, Z) in metres;
    - ``tail_x0, tail_y0`` → ``tail_x1, tail_y1``: the tail line (centre line of the dark
      band across the caudal fin), top end → bottom end, projected;
    - ``body_x0, body_y0`` → ``body_x1, body_y1``: the body line (centre of the lateral band
      on the flank facing the camera), front end → where it meets the tail line;
    - ``tail_length_px``: projected tail-line length (l in eq. 5.10, real length L = 9 cm);
    - ``body_width_px``: f·S / X of the body line's midpoint (s in eq. 5.10, S = 0.7 cm);
    - ``pitch_rad``: body pitch, positive nose up;
    - ``tail_beat_rad``: yaw of the caudal fin about the peduncle (±15° at 2 Hz); the tail
      line and tail tip above include it.

    Args:
        path: the dive folder to create (may exist; its files are overwritten).
        scenario: a preset of `fishtrack.synth.SCENARIOS`: "clear", "murky", "seaweed",
            "two_fish", "occluded", "head_on".
        seconds: duration, > 0.
        seed: integer seed.
        size: (width, height); (320, 240) and (640, 480) are the thesis presets.
        fps: frame rate; None takes the preset (20 Hz at 640×480, 30 Hz otherwise).
        sonar: also write the sonar capture and sonar_truth.csv when
            `fishtrack.sonar.synth.write_dive_sonar` is available.
        fish: the fish size prior; the rendered fish has exactly these sizes.
        camera: intrinsics; None = a 60° horizontal view centred on the image.
        progress: show a tqdm progress bar (frames, fps, ETA) on stderr.
        workers: processes that render frames (1: this process; more pay off on dives of a
            few hundred frames and more on otherwise idle cores, each worker starting in a
            second or two). The workers are spawned, so a script that calls this with
            workers > 1 needs the ``if __name__ == "__main__":`` guard.
        target_fish: False writes a **no-fish dive**: the scenario's water, snow, weed,
            kelp and second fish without the target bass. ``truth.csv`` then has
            ``visible`` = 0 and blank fish columns in every row, the masks are empty, the
            metadata's ``synthetic`` entry says ``"target_fish": false``, and no sonar
            capture is written (the sonar simulator would put the fish in its scans).
        sonar_sweep_s: seconds the simulated head takes per sweep of its sector (None: the
            thesis's ~4 s per 90°, `fishtrack.sonar.synth.SWEEP_S`); a slower sweep gives
            fewer contacts per second (the calibration sets vary it per dive, issue 12).

    Returns:
        The dive folder as a Path.

    Raises:
        ValueError: unknown scenario, non-positive seconds, fps, size or sonar_sweep_s,
            workers < 1.

    Example:
        >>> d = make_dive("/tmp/dive", seconds=1.0)     # doctest: +SKIP
    """
    preset = get_scenario(scenario)
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be positive, got {seconds}")
    width, height = int(size[0]), int(size[1])
    if width < 16 or height < 16:
        raise ValueError(f"size must be at least 16x16, got {size}")
    rate = default_fps((width, height)) if fps is None else float(fps)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers}")
    if sonar_sweep_s is not None and not (math.isfinite(sonar_sweep_s) and sonar_sweep_s > 0):
        raise ValueError(f"sonar_sweep_s must be positive, got {sonar_sweep_s}")
    if camera is None:
        camera = CameraIntrinsics.default(width, height)
    elif (camera.width, camera.height) != (width, height):
        raise ValueError(f"camera is {camera.width}x{camera.height} but size is {size}")
    n_frames = max(1, int(round(seconds * rate)))
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)

    renderer_args = (preset, camera, fish, int(seed), float(seconds), rate, bool(target_fish))
    renderer = DiveRenderer(*renderer_args[:6], target_fish=target_fish)
    video_name = "video.mkv"
    writer = VideoWriter(out / video_name, rate, (width, height))
    if not writer.lossless:  # pragma: no cover - depends on the OpenCV build
        writer.close()
        (out / video_name).unlink(missing_ok=True)
        video_name = "video.avi"
        writer = VideoWriter(out / video_name, rate, (width, height))
    packed = np.zeros((n_frames, height, (width + 7) // 8), np.uint8)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames, desc=f"synth {scenario}", unit="frame")
    with writer, (out / TRUTH_NAME).open("w", newline="", encoding="utf-8") as fh:
        rows = csv.writer(fh)
        rows.writerow(TRUTH_COLUMNS)
        if workers == 1:
            blocks = (_render_block(renderer, k, k + 1) for k in range(n_frames))
        else:
            blocks = _pooled_blocks(renderer_args, n_frames, int(workers),
                                    DEFAULT_DIVE_CONFIG.render.pool_chunk_frames)
        index = 0
        for block in blocks:
            for image, row, mask_bits in block:
                writer.write(image)
                rows.writerow([_format(row[c]) for c in TRUTH_COLUMNS])
                packed[index] = mask_bits
                index += 1
            if bar is not None:
                bar.update(len(block))
    if bar is not None:
        bar.close()
    np.savez_compressed(out / MASKS_NAME, masks_packed=packed, width=np.int64(width))
    crc_name = None
    if writer.lossless:  # a lossy video decodes to other pixels than were written
        crc_name = write_frame_crc32(out / VIDEO_CRC32_NAME, writer.frame_crc32).name

    meta = DiveMetadata(
        video=video_name, camera=camera, fps=rate, n_frames=n_frames,
        camera_mounting=DEFAULT_CAMERA_MOUNTING, sonar_mounting=DEFAULT_SONAR_MOUNTING,
        fish=fish, sonar={"capture": None}, truth=TRUTH_NAME, sonar_truth=None,
        video_crc32=crc_name,
        synthetic={"scenario": scenario, "seed": int(seed), "seconds": float(seconds),
                   "masks": MASKS_NAME, "target_fish": bool(target_fish)},
    )
    meta.save(out / METADATA_NAME)
    write_sonar = _sonar_writer() if sonar and target_fish else None
    if write_sonar is not None:
        sweep = {} if sonar_sweep_s is None else {"sweep_s": float(sonar_sweep_s)}
        entry = write_sonar(out, renderer.trajectory, meta, float(seconds), int(seed), **sweep)
        entry = dict(entry or {})
        entry.setdefault("capture", None)
        sonar_truth = "sonar_truth.csv" if (out / "sonar_truth.csv").is_file() else None
        meta = dataclasses.replace(meta, sonar=entry, sonar_truth=sonar_truth)
        meta.save(out / METADATA_NAME)
    return out
