"""SIFT fish tracker: OpenCV-tracker-shaped API and a batched offline entry point.

:class:`SiftTracker` has the shape of OpenCV's trackers — ``init(frame, box) -> bool``,
``update(frame) -> (ok, box)`` with boxes (x, y, w, h) in pixels — so it drops into code
written for them. :func:`track_sift` runs a whole recording in two visible stages
(README, Architecture):

* **stage 1** (parallel, on the accelerator): SIFT keypoints of a whole batch of frames
  in one ``detect_and_compute`` call;
* **stage 2** (sequential, cheap): dynamic recognition frame by frame against the
  continuously refreshed fish model (:class:`fishtrack.recognition.Recogniser`, §3.5).

Frames are H×W×3 uint8 RGB, H×W uint8 gray, or H×W float gray in [0, 1]; they are made
gray with eq. 2.1's weights (0.30 R + 0.59 G + 0.11 B) and contrast-stretched per frame
(eq. 2.3, ``RecognitionConfig.contrast_percentiles``) before SIFT. A frame that is not
finite (NaN, inf) is reported as a failure without running the detector.


The keypoint detector is the backend's ``sift.detect_and_compute`` by default
(``fishtrack_jax.sift`` or ``fishtrack_torch.sift``); ``detector="opencv"`` uses OpenCV's
SIFT packed into the same fields (:func:`opencv_sift`), and any callable
``(images (B, H, W) float32 [0, 1]) -> keypoints`` with those fields also works.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

import numpy as np

from fishtrack.core.equations import THESIS_GRAY_WEIGHTS
from fishtrack.keypoints import SiftKeypoints, from_cv2_keypoints, stack_keypoints
from fishtrack.recognition import Recogniser, Recognition, RecognitionConfig, to_numpy

__all__ = ["OpenCVKeypoints", "SiftTracker", "contrast_stretch", "opencv_sift", "to_gray", "track_sift"]

#: Grayscale weights of eq. 2.1.
GRAY_WEIGHTS = THESIS_GRAY_WEIGHTS
#: OpenCV's ``KeyPoint.pt`` minus the keypoint's position with pixel centres at integers:
#: OpenCV doubles the image with the half-pixel mapping but halves coordinates without
#: the offset (see ``fishtrack.keypoints``).
#: OpenCV's ``pt`` minus fishtrack's ``xy`` (``fishtrack.keypoints.CV2_OFFSET``).
OPENCV_PT_OFFSET = 0.25
#: Default keypoint capacity per frame (fixed shapes: one compilation per frame size).
DEFAULT_MAX_KEYPOINTS = 1024


#: The OpenCV adapter's output: the numpy keypoint structure of ``fishtrack.keypoints``
#: (same fields as ``fishtrack_jax.sift.Keypoints``), shaped (B, K, …).
OpenCVKeypoints = SiftKeypoints


def opencv_sift(images, max_keypoints: int = DEFAULT_MAX_KEYPOINTS) -> OpenCVKeypoints:
    """OpenCV's SIFT on a batch of gray images, padded to ``max_keypoints`` per frame.

    The conversion is ``fishtrack.keypoints.from_cv2_keypoints`` (position = ``pt`` − 0.25,
    σ = size / 2, angle in radians, unit-norm descriptors). Padded slots have ``valid``
    False and σ = 1 (so log-scale votes stay finite); a frame that is not finite gets none.

    Args:
        images: (B, H, W) float in [0, 1] (quantised to uint8 for OpenCV).
        max_keypoints: capacity K (OpenCV's ``nfeatures``: strongest K kept).

    Returns:
        :class:`OpenCVKeypoints`.
    """
    import cv2

    images = to_numpy(images)
    if images.ndim != 3:
        raise ValueError(f"opencv_sift: expected (B, H, W) gray images, got shape {images.shape}")
    k = max_keypoints
    sift = cv2.SIFT_create(nfeatures=k)
    frames = []
    for img in images:  # OpenCV takes one image per call
        kps, desc = [], None
        if np.all(np.isfinite(img)):
            u8 = np.clip(np.rint(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
            kps, desc = sift.detectAndCompute(u8, None)
            kps = list(kps)[:k]
            desc = None if desc is None or not kps else desc[: len(kps)]
            if desc is None:
                kps = []
        frames.append(from_cv2_keypoints(kps, desc, k, offset=OPENCV_PT_OFFSET))
    out = stack_keypoints(frames)
    return out._replace(scale=np.where(out.valid, out.scale, np.float32(1.0)).astype(np.float32))


def to_gray(frame) -> np.ndarray:
    """One frame → (H, W) float32 gray in [0, 1] (eq. 2.1 weights for RGB).

    Raises:
        ValueError / TypeError: not H×W, H×W×3 or H×W×1; an unsupported dtype.
    """
    f = np.asarray(frame)
    if f.ndim == 3 and f.shape[-1] == 1:
        f = f[..., 0]
    if f.ndim == 3 and f.shape[-1] == 3:
        if f.dtype == np.uint8:
            f = f.astype(np.float32) / 255.0
        elif not np.issubdtype(f.dtype, np.floating):
            raise TypeError(f"RGB frame must be uint8 or float in [0, 1], got {f.dtype}")
        f = f.astype(np.float32) @ np.asarray(GRAY_WEIGHTS, np.float32)
    elif f.ndim == 2:
        if f.dtype == np.uint8:
            f = f.astype(np.float32) / 255.0
        elif np.issubdtype(f.dtype, np.floating):
            f = f.astype(np.float32)
        else:
            raise TypeError(f"gray frame must be uint8 or float in [0, 1], got {f.dtype}")
    else:
        raise ValueError(f"frame must be H×W gray or H×W×3 RGB, got shape {f.shape}")
    return f


def contrast_stretch(gray: np.ndarray, percentiles: tuple[float, float] | None) -> np.ndarray:
    """Per-frame percentile stretch to [0, 1] (eq. 2.3) of (..., H, W) float gray frames."""
    if percentiles is None:
        return gray
    lo, hi = np.percentile(gray, percentiles, axis=(-2, -1))
    span = np.where(hi - lo > 1e-6, hi - lo, 1.0)
    out = (gray - lo[..., None, None]) / span[..., None, None]
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _slice(keypoints: Any, i: int) -> Any:
    """Frame ``i`` of batched keypoints, as numpy, same field names."""
    fields = getattr(keypoints, "_fields", None)
    if fields is None:
        raise TypeError(f"keypoints must be a NamedTuple with fields xy, scale, ...; got {type(keypoints)}")
    return type(keypoints)(*(to_numpy(getattr(keypoints, f))[i] for f in fields))


def _make_detector(backend: str, detector, max_keypoints: int) -> Callable[[np.ndarray], Any]:
    """A function (B, H, W) float32 numpy → batched keypoints."""
    if callable(detector):
        return detector
    if detector == "opencv":
        return lambda images: opencv_sift(images, max_keypoints)
    if detector is not None:
        raise ValueError(f"detector must be None, 'opencv' or a callable, got {detector!r}")
    if backend == "jax":
        import jax.numpy as jnp

        from fishtrack_jax.sift import detect_and_compute

        return lambda images: detect_and_compute(jnp.asarray(images), max_keypoints=max_keypoints)
    if backend == "torch":
        import torch

        from fishtrack_torch.sift import detect_and_compute

        return lambda images: detect_and_compute(torch.as_tensor(images)[:, None], max_keypoints=max_keypoints)
    raise ValueError(f"backend must be 'jax' or 'torch', got {backend!r}")


class SiftTracker:
    """Follow one fish by SIFT dynamic recognition (thesis §3.5); OpenCV-tracker API.

    Example::

        tracker = SiftTracker()
        tracker.init(first_frame, (x, y, w, h))
        for frame in frames:
            ok, box = tracker.update(frame)

    Args:
        backend: ``"jax"`` or ``"torch"``: the SIFT detector (unless ``detector`` says
            otherwise) and the matching / Hough / affine ops.
        config: :class:`fishtrack.recognition.RecognitionConfig`.
        detector: None (the backend's SIFT), ``"opencv"`` or a callable
            (B, H, W) float32 [0, 1] → keypoints.
        max_keypoints: keypoint capacity per frame.

    Attributes:
        last: the :class:`fishtrack.recognition.Recognition` of the last update (None
            after init or on a non-finite frame).
    """

    def __init__(self, backend: str = "jax", config: RecognitionConfig | None = None, *,
                 detector=None, max_keypoints: int = DEFAULT_MAX_KEYPOINTS):
        self._detect = _make_detector(backend, detector, max_keypoints)
        self._recogniser = Recogniser(backend, config)
        self.backend = backend
        self.last: Recognition | None = None

    def detect(self, grays: np.ndarray) -> Any:
        """Stage 1: keypoints of a batch of finite gray frames (B, H, W) float32 [0, 1]."""
        return self._detect(contrast_stretch(grays, self.config.contrast_percentiles))

    @property
    def config(self) -> RecognitionConfig:
        return self._recogniser.config

    @property
    def model(self):
        """The current :class:`fishtrack.recognition.FishModel`."""
        return self._recogniser.model

    def init(self, frame, box, point=None) -> bool:
        """Take the fish inside ``box`` (x, y, w, h), pixels, of ``frame`` as the model.

        Args:
            frame: H×W×3 uint8 RGB, H×W uint8 gray or H×W float gray in [0, 1].
            box: (x, y, w, h) of the fish, pixels.
            point: optional (x, y) reference point of the fish to follow (:attr:`point`),
                e.g. its body centre; default the box centre.

        Returns:
            True if the box holds at least 3 keypoints (enough to recognise it).

        Raises:
            ValueError: a bad box or frame shape; a non-finite frame.
        """
        gray = to_gray(frame)
        if not np.all(np.isfinite(gray)):
            raise ValueError("SiftTracker.init: the frame has non-finite pixels")
        kps = _slice(self.detect(gray[None]), 0)
        self.last = None
        return self._recogniser.init(kps, box, point)

    def update(self, frame) -> tuple[bool, tuple[float, float, float, float]]:
        """Find the fish in the next frame.

        Returns:
            (ok, box): box (x, y, w, h) in pixels; when not ok, the last known box.

        Raises:
            RuntimeError: before :meth:`init`.
        """
        if self._recogniser.model is None:
            raise RuntimeError("SiftTracker.update called before init")
        gray = to_gray(frame)
        if not np.all(np.isfinite(gray)):
            self.last = self._recogniser.update(None)
        else:
            self.last = self._recogniser.update(_slice(self.detect(gray[None]), 0))
        return self.last.ok, tuple(float(v) for v in self._recogniser.box)

    def update_keypoints(self, keypoints) -> Recognition:
        """Stage-2 step on precomputed keypoints of one frame (None = unusable frame)."""
        if self._recogniser.model is None:
            raise RuntimeError("SiftTracker.update_keypoints called before init")
        self.last = self._recogniser.update(keypoints)
        return self.last

    def init_keypoints(self, keypoints, box, point=None) -> bool:
        """:meth:`init` on precomputed keypoints of one frame."""
        self.last = None
        return self._recogniser.init(keypoints, box, point)

    @property
    def box(self) -> tuple[float, float, float, float] | None:
        b = self._recogniser.box
        return None if b is None else tuple(float(v) for v in b)

    @property
    def log_scale_var(self) -> float:
        """Variance of the scale filter's log box width (its posterior after the last
        update, the prediction after a failure), the box size's relative variance; 0 right
        after :meth:`init` (the initial box is taken as exact)."""
        return self._recogniser.log_scale_var

    @property
    def point(self) -> tuple[float, float] | None:
        """Last known reference point (x, y), pixels (the box centre unless init set one)."""
        p = self._recogniser.point
        return None if p is None else (float(p[0]), float(p[1]))


def _batches(frames: Any, batch_size: int) -> Iterable[tuple[np.ndarray | None, np.ndarray]]:
    """Normalise the input to (times or None, frames (B, H, W[, 3]), decoded-ok or None)."""
    if isinstance(frames, np.ndarray):
        if frames.ndim not in (3, 4):
            raise ValueError(f"an array of frames must be (N, H, W) or (N, H, W, 3), got {frames.shape}")
        for s in range(0, len(frames), batch_size):
            yield None, frames[s:s + batch_size], None
        return
    for item in frames:
        if isinstance(item, tuple) or hasattr(item, "times"):
            times, fr = item
            ok = getattr(item, "ok", None)  # fishtrack.dive.FrameBatch: undecodable frames
            yield np.asarray(times, np.float64), np.asarray(fr), ok
        else:
            yield None, np.asarray(item)[None], None


def track_sift(
    frames: Any,
    init_box,
    *,
    backend: str = "jax",
    config: RecognitionConfig | None = None,
    detector=None,
    batch_size: int = 16,
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    fps: float | None = None,
    init_point=None,
):
    """Track the fish through a recording by SIFT dynamic recognition (§3.5).

    Stage 1 computes the keypoints of each batch of frames in one detector call
    (batched on the accelerator); stage 2 runs the sequential recognition loop over the
    batch. The fish model is taken from the first frame inside ``init_box``.

    Args:
        frames: an iterable of (times, frames) batches (e.g. ``dive.frames(16)``; a
            batch's ``ok`` flags mark undecodable frames, which are skipped as failures),
            of single frames, or an array (N, H, W[, 3]) of frames.
        init_box: (x, y, w, h) of the fish in the first frame, pixels.
        backend: ``"jax"`` or ``"torch"``.
        config: :class:`fishtrack.recognition.RecognitionConfig`.
        detector: None (backend SIFT), ``"opencv"`` or a callable (see :class:`SiftTracker`).
        batch_size: frames per stage-1 batch when ``frames`` is an array.
        max_keypoints: keypoint capacity per frame.
        fps: frame rate for ``time_s`` when the input carries no times (else NaN).
        init_point: optional (x, y) reference point of the fish in the first frame (e.g.
            its body centre), reported as ``x_px, y_px``; default the box centre. A
            fish's box centre lies 0.17 L behind its body centre (the tail widens the
            box), so a box alone gives a biased body position.

    Returns:
        :class:`fishtrack.tracks.Track` (method "sift") with columns ``frame, time_s,
        valid, x_px, y_px`` (the reference point), ``bbox_x, bbox_y, bbox_w, bbox_h``,
        ``centroid_x_px, centroid_y_px`` (eq. 5.1–5.4 over the matched keypoints),
        ``n_matches, n_inliers`` and ``log_scale_sd``, the scale filter's sd of log box
        width (the box size's relative sd; NaN where not valid).

    Raises:
        ValueError: no frames, a bad box, or the first frame holds < 3 keypoints in the box.
    """
    from fishtrack.tracks import Track

    tracker = SiftTracker(backend, config, detector=detector, max_keypoints=max_keypoints)
    detect = tracker.detect
    rows: dict[str, list] = {k: [] for k in (
        "frame", "time_s", "valid", "x_px", "y_px", "bbox_x", "bbox_y", "bbox_w", "bbox_h",
        "centroid_x_px", "centroid_y_px", "n_matches", "n_inliers", "log_scale_sd")}
    problems: list[str] = []
    index = 0
    started = False
    for times, batch, decoded in _batches(frames, batch_size):
        grays = np.stack([to_gray(f) for f in batch])
        finite = np.all(np.isfinite(grays), axis=(1, 2))
        if decoded is not None:
            finite &= np.asarray(decoded, bool)
        # ---- stage 1: one batched detector call for the whole batch.
        keypoints = detect(np.where(finite[:, None, None], grays, 0.0).astype(np.float32))
        # ---- stage 2: sequential dynamic recognition.
        for j in range(len(batch)):
            kps = _slice(keypoints, j) if finite[j] else None
            t = float(times[j]) if times is not None else (index / fps if fps else np.nan)
            if not started:
                if kps is None or not tracker.init_keypoints(kps, init_box, init_point):
                    raise ValueError(f"frame {index}: the initial box {tuple(init_box)} holds fewer than 3 keypoints")
                started = True
                ok, box, res = True, np.asarray(init_box, np.float64), None
            else:
                res = tracker.update_keypoints(kps)
                ok, box = res.ok, np.asarray(tracker.box)
                if not finite[j]:
                    problems.append(f"frame {index}: not decoded or non-finite pixels, skipped")
            point = tracker.point
            rows["frame"].append(index)
            rows["time_s"].append(t)
            rows["valid"].append(bool(ok))
            rows["x_px"].append(point[0] if ok else np.nan)
            rows["y_px"].append(point[1] if ok else np.nan)
            for k, v in zip(("bbox_x", "bbox_y", "bbox_w", "bbox_h"), box):
                rows[k].append(v if ok else np.nan)
            cen = res.centroid if res is not None else [np.nan, np.nan]
            rows["centroid_x_px"].append(cen[0])
            rows["centroid_y_px"].append(cen[1])
            rows["n_matches"].append(res.n_matches if res is not None else 0)
            rows["n_inliers"].append(res.n_inliers if res is not None else 0)
            rows["log_scale_sd"].append(math.sqrt(tracker.log_scale_var) if ok else np.nan)
            index += 1
    if not started:
        raise ValueError("track_sift: no frames")
    columns = {k: np.asarray(v) for k, v in rows.items()}
    columns["frame"] = columns["frame"].astype(np.int64)
    columns["valid"] = columns["valid"].astype(bool)
    return Track(columns=columns, method="sift", backend=backend, problems=problems,
                 info={"recognition_config": tracker.config})
