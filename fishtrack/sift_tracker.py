"""SIFT fish tracker for real video: OpenCV-tracker-shaped API, says when it has lost the fish.

:class:`SiftTracker` has the shape of OpenCV's trackers — ``init(frame, box) -> bool``,
``update(frame) -> (ok, box)`` with boxes (x, y, w, h) in pixels — with ``ok`` False and
``box`` None while the fish is lost, and :attr:`SiftTracker.state` /
:attr:`SiftTracker.confidence` after each step. Its parts live in :mod:`fishtrack.tracking`
(camera motion, motion filter, search windows, recogniser, figure motion, appearance);
:func:`track_sift` runs it over a recording and writes a :class:`fishtrack.tracks.Track`.

Frames are H×W×3 uint8 colour (``color="rgb"``, the default, or ``"bgr"`` as
``cv2.VideoCapture`` gives them), H×W(×1) uint8 gray, or H×W float gray in [0, 1]; they are
made gray with eq. 2.1's weights (0.30 R + 0.59 G + 0.11 B) and contrast-stretched per frame
(eq. 2.3, ``RecognitionConfig.contrast_percentiles``) before SIFT.

The keypoint detector is the backend's ``detect_and_compute`` (``fishtrack.backends.get``)
by default; ``detector="opencv"`` uses OpenCV's SIFT packed into the same fields
(:func:`opencv_sift`), and any callable ``(images (B, S, S) float32 [0, 1]) -> keypoints``
with those fields also works.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

import numpy as np

from fishtrack.core.equations import THESIS_GRAY_WEIGHTS
from fishtrack.keypoints import SiftKeypoints, from_cv2_keypoints, stack_keypoints
from fishtrack.core.config.recognition import RecognitionConfig, TrackerConfig
from fishtrack.tracking.appearance import AppearanceModel
from fishtrack.tracking.box_extent import BoxExtent, region_motion
from fishtrack.tracking.camera_motion import (apply_homography, camera_carried_keypoints, camera_image,
                                              estimate_camera_motion, knn_ratio_match)
from fishtrack.tracking.figure_flow import figure_motion
from fishtrack.tracking.fish_model import FishModel, keypoints_in_box, keypoints_in_ellipse, to_numpy
from fishtrack.tracking.identity import IdentityWatch, figure_is_fast, pose_agrees
# MAD_TO_SD: a normal sample's median absolute deviation times it is its sd (one home: motion_blob).
from fishtrack.tracking.motion_blob import (MAD_TO_SD, MotionBackground, choose_blob, clip_blobs, ellipse_mask,
                                            moving_blobs,
                                            noise_floor)
from fishtrack.tracking.motion_filter import FishMotionFilter
from fishtrack.tracking.point_tracks import PointTracks
from fishtrack.tracking.recogniser import Recogniser, Recognition
from fishtrack.tracking.search_window import FrameKeypoints, StretchedFrame, WindowDetector, lost_search_due

__all__ = ["OpenCVKeypoints", "SiftTracker", "contrast_stretch", "ground_model_keypoints", "is_ground_pose",
           "opencv_sift", "opencv_sift_all", "to_gray", "track_sift"]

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
#: (same fields as ``fishtrack.core.types.Keypoints``), shaped (B, K, …).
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


def opencv_sift_all(image, keep=None) -> FrameKeypoints:
    """OpenCV's SIFT on one (H, W) float [0, 1] image with no budget, converted as
    :func:`opencv_sift` converts them (its quantisation, ``pt`` − 0.25, σ = size / 2,
    radians, unit descriptors), in OpenCV's order: the whole-frame search's single call
    (``TrackerConfig.whole_frame_single_call``).

    ``keep(xy, response, valid) -> sorted indices``: only those keypoints are described and
    returned (OpenCV's ``detect``, then ``compute`` on them: the same pyramid, from the
    ×2-upsampled image, and so the descriptors ``detectAndCompute`` gives them, for the
    cost of the descriptors kept); None: all, by ``detectAndCompute``."""
    import cv2

    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"opencv_sift_all: expected an (H, W) gray image, got shape {img.shape}")
    kps, desc = [], None
    if np.all(np.isfinite(img)):
        u8 = np.clip(np.rint(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        sift = cv2.SIFT_create(nfeatures=0)
        if keep is None:
            kps, desc = sift.detectAndCompute(u8, None)
        else:
            kps = list(sift.detect(u8, None))
            found = from_cv2_keypoints(kps, None, len(kps), offset=OPENCV_PT_OFFSET)
            kps = [kps[i] for i in keep(found.xy, found.response, found.valid)]
            if kps:
                described, desc = sift.compute(u8, kps)
                if len(described) != len(kps):
                    raise RuntimeError(f"opencv_sift_all: OpenCV described {len(described)} of {len(kps)} keypoints")
                kps = list(described)
        if desc is None:
            kps = []
    kps = list(kps)
    k = from_cv2_keypoints(kps, desc if kps else None, len(kps), offset=OPENCV_PT_OFFSET)
    return FrameKeypoints(xy=k.xy, scale=k.scale, angle=k.angle, descriptors=k.descriptors, valid=k.valid,
                          response=k.response)


#: Colour orders a colour frame may come in: the library's RGB, or OpenCV's BGR
#: (``cv2.VideoCapture``, ``cv2.imread``).
COLOR_ORDERS = ("rgb", "bgr")


def to_gray(frame, color: str = "rgb") -> np.ndarray:
    """One frame → (H, W) float32 gray in [0, 1] (eq. 2.1 weights for colour).

    Args:
        frame: H×W×3 uint8 / float [0, 1] colour in ``color`` order, H×W×1 or H×W gray.
        color: "rgb" (default, the library's order) or "bgr" (OpenCV's).

    Raises:
        ValueError / TypeError: not H×W, H×W×3 or H×W×1; an unsupported dtype or colour order.
    """
    if color not in COLOR_ORDERS:
        raise ValueError(f"color must be one of {COLOR_ORDERS}, got {color!r}")
    f = np.asarray(frame)
    if f.ndim == 3 and f.shape[-1] == 1:
        f = f[..., 0]
    if f.ndim == 3 and f.shape[-1] == 3:
        import cv2

        if f.dtype == np.uint8:
            unit = 1.0 / 255.0
        elif np.issubdtype(f.dtype, np.floating):
            unit = 1.0
        else:
            raise TypeError(f"colour frame must be uint8 or float in [0, 1], got {f.dtype}")
        if color == "bgr":
            # Reorder to RGB, never the weights: the channel sum then runs in one order,
            # so a frame gives bitwise the same gray in either order (reversed weights
            # round differently: ~150 of a 640×360 frame's uint8 pixels moved by one,
            # enough to send a run down another path).
            f = f[..., ::-1]
        # OpenCV's per-pixel channel mix: a tenth of numpy's (H, W, 3) @ (3,) time.
        m = (np.asarray(GRAY_WEIGHTS, np.float64) * unit).astype(np.float32)[None]
        f = cv2.transform(np.ascontiguousarray(f, dtype=np.float32), m).reshape(f.shape[:2])
    elif f.ndim == 2:
        if f.dtype == np.uint8:
            f = f.astype(np.float32) / 255.0
        elif np.issubdtype(f.dtype, np.floating):
            f = f.astype(np.float32)
        else:
            raise TypeError(f"gray frame must be uint8 or float in [0, 1], got {f.dtype}")
    else:
        raise ValueError(f"frame must be H×W gray or H×W×3 colour, got shape {f.shape}")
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


def _make_detector(backend: str, detector) -> Callable[[np.ndarray, int], Any]:
    """A function ((B, S, S) float32 numpy, capacity) → batched keypoints."""
    if callable(detector):
        return lambda images, capacity: detector(images)
    if detector == "opencv":
        return opencv_sift
    if detector is not None:
        raise ValueError(f"detector must be None, 'opencv' or a callable, got {detector!r}")
    if backend not in ("jax", "torch"):
        raise ValueError(f"backend must be 'jax' or 'torch', got {backend!r}")
    from fishtrack.backends import get as get_backend

    ops = get_backend(backend)
    return lambda images, capacity: ops.detect_and_compute(np.asarray(images, np.float32), max_keypoints=capacity)


#: What :attr:`SiftTracker.state` says after each step.
STATES = ("tracking", "lost", "reacquired")


class SiftTracker:
    """Follow one fish through video; OpenCV-tracker API; says when it has lost the fish.

    Each step (thesis §3.5, made robust for real footage; README, "Architecture"):

    1. **camera motion**: a homography of the background between the last frame and this
       one (:mod:`fishtrack.tracking.camera_motion`, OpenCV RANSAC on tracked corners
       outside the fish's box);
    2. **prediction**: the fish's image motion = the camera's + its own, a constant-velocity
       filter in the compensated frame (:mod:`fishtrack.tracking.motion_filter`);
    3. **keypoints where the fish is**: full-density SIFT in a search window around the
       prediction, sized from the box and the prediction's sd
       (:mod:`fishtrack.tracking.search_window`);
    4. **identity**: the keypoint model recognised by descriptors, Hough pose clustering
       and a verified similarity/affine (:class:`fishtrack.tracking.recogniser.Recogniser`),
       gated by the prediction (motion continuity); where the fish has too few keypoints,
       a dense appearance model (a template correlated around the prediction with a motion
       prior, :mod:`fishtrack.tracking.appearance`) places it instead;
    5. **figure and ground**: the keypoint model is refreshed from keypoints in the new box
       that do *not* move with the camera (matched to the last frame, displacement ≠ the
       homography's); before the fish has moved relative to the background, the centre
       prior (the ellipse inscribed in the box) alone; once it has moved off the place a
       model was taken, a pose whose inliers stayed where the camera carries them is that
       place's background, not the fish, and is not taken (:func:`is_ground_pose`);
    6. **lost is a state**: a confidence in [0, 1] from the inliers and the correlation,
       decaying while there is no measurement; below ``TrackerConfig.lost_confidence``, or
       with the predicted centre outside the frame, or after ``pose_budget_frames``
       updates without a keypoint pose that moves unlike the camera (or the template as it
       was then agreeing: figure motion and the template alone follow whatever moves, a
       crossing fish included; :mod:`fishtrack.tracking.identity`), the fish is lost: ``update`` returns
       ``(False, None)`` and the whole frame is searched (tiles with a per-region budget)
       with the last good keypoint model until it verifies, with the appearance agreeing,
       ("reacquired").

    Example (frames from OpenCV are BGR)::

        cap = cv2.VideoCapture("fish.mp4")
        ok, frame = cap.read()
        tracker = SiftTracker(backend="jax", color="bgr")
        tracker.init(frame, (x, y, w, h))
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            found, box = tracker.update(frame)   # box None while lost
            print(tracker.state, tracker.confidence)

    Args:
        backend: ``"jax"`` or ``"torch"``: the SIFT detector (unless ``detector`` says
            otherwise) and the matching / Hough / affine ops.
        config: :class:`fishtrack.core.config.RecognitionConfig` (the recognition step).
        color: colour order of 3-channel frames: ``"rgb"`` (default, as the rest of the
            library) or ``"bgr"`` (``cv2.VideoCapture``, ``cv2.imread``). Gray frames
            (H×W or H×W×1) are accepted either way.
        tracker_config: :class:`fishtrack.core.config.TrackerConfig` (windows, camera
            motion, appearance, lost).
        detector: None (the backend's SIFT), ``"opencv"`` or a callable
            (B, S, S) float32 [0, 1] → keypoints (fields of ``fishtrack.keypoints.SiftKeypoints``).
        max_keypoints: kept for compatibility; capacities now follow the window size
            (``TrackerConfig.window_keypoints_per_kpx``, ``tile_capacity``).

    Attributes:
        state: None before :meth:`init`, then "tracking", "lost" or "reacquired" (the first
            frame found again after a loss).
        confidence: float in [0, 1] after each step (1 right after init).
        last: the :class:`fishtrack.tracking.recogniser.Recognition` of the last keypoint
            recognition (None when none ran).
        reason: why the last step was not ok ("" when it was).
    """

    def __init__(self, backend: str = "jax", config: RecognitionConfig | None = None, *, color: str = "rgb",
                 tracker_config: TrackerConfig | None = None, detector=None,
                 max_keypoints: int = DEFAULT_MAX_KEYPOINTS):
        if color not in COLOR_ORDERS:
            raise ValueError(f"color must be one of {COLOR_ORDERS}, got {color!r}")
        self.color = color
        self.tracker_config = tracker_config or TrackerConfig()
        self._recogniser = Recogniser(backend, config)
        self._detector = WindowDetector(_make_detector(backend, detector), self.tracker_config,
                                        detect_all=opencv_sift_all if detector == "opencv" else None)
        # The backend's own detector compiles per shape (JAX); OpenCV's and a callable do not.
        self._compiled_detector = detector is None and backend == "jax"
        self.backend = backend
        self.max_keypoints = max_keypoints
        self.state: str | None = None
        self.confidence = 0.0
        self.reason = ""
        self.last: Recognition | None = None
        self.model: FishModel | None = None
        self.initial_model: FishModel | None = None
        self._frame_shape: tuple[int, ...] | None = None

    @property
    def config(self) -> RecognitionConfig:
        return self._recogniser.config

    def _gray(self, frame, where: str) -> np.ndarray:
        gray = to_gray(frame, self.color)
        if not np.all(np.isfinite(gray)):
            raise ValueError(f"SiftTracker.{where}: the frame has non-finite pixels")
        return gray

    def _stretch(self, gray: np.ndarray) -> StretchedFrame:
        # Percentiles over every 4th pixel; applied where the detector reads (a window crop).
        return StretchedFrame(gray, self.config.contrast_percentiles)

    # ------------------------------------------------------------------ init
    def init(self, frame, box, point=None) -> bool:
        """Take the fish inside ``box`` (x, y, w, h), pixels, of ``frame`` as the model.

        Args:
            frame: H×W×3 uint8 colour (``color`` order), H×W(×1) uint8 gray or float gray
                in [0, 1]; every later frame must have the same shape.
            box: (x, y, w, h) of the fish, pixels; its centre must lie in the frame.
            point: optional (x, y) reference point of the fish to follow (:attr:`point`),
                e.g. its body centre; default the box centre.

        Returns:
            True (a model was built; errors raise).

        Raises:
            ValueError: a box that is not 4 finite numbers with w, h > 0; a box whose
                centre lies outside the frame; a box with fewer than
                ``min_model_keypoints`` SIFT keypoints *and* too flat for the appearance
                model (gray sd < ``min_template_sd``); a bad frame shape or non-finite
                pixels.
        """
        cfg, tc = self.config, self.tracker_config
        gray = self._gray(frame, "init")
        b = np.asarray(box, np.float64).reshape(-1) if np.size(box) == 4 else None
        if b is None or not np.all(np.isfinite(b)) or b[2] <= 0 or b[3] <= 0:
            raise ValueError(f"SiftTracker.init: box must be (x, y, w, h) with finite values and w, h > 0, got {box!r}")
        h, w = gray.shape
        cx, cy = b[0] + b[2] / 2 - 0.5, b[1] + b[3] / 2 - 0.5
        if not (-0.5 <= cx < w - 0.5 and -0.5 <= cy < h - 0.5):
            raise ValueError(f"SiftTracker.init: box {tuple(float(v) for v in b)} lies outside the "
                             f"{w}×{h} frame (its centre ({cx:.1f}, {cy:.1f}) is not in it)")
        if point is not None:
            point = np.asarray(point, np.float64).reshape(-1)
            if point.shape != (2,) or not np.all(np.isfinite(point)):
                raise ValueError(f"point must be a finite (x, y), got {point!r}")
        self._prepare_shapes(gray.shape)
        stretched = self._stretch(gray)
        side = max(b[2], b[3])
        win = self._detector.plan((cx, cy), self._detector.required_side(side))
        kps = self._detector.window(stretched, win)
        model = self._model_from(kps, b, None, point)
        appearance = AppearanceModel(gray, b, tc)
        if model.size < tc.min_model_keypoints and appearance.sd < tc.min_template_sd:
            raise ValueError(
                f"SiftTracker.init: box {tuple(round(float(v), 1) for v in b)} holds {model.size} SIFT keypoints "
                f"(need {tc.min_model_keypoints}) and is too flat for the appearance model (gray sd "
                f"{appearance.sd:.3f} < {tc.min_template_sd}): draw the box on the fish")
        self._frame_shape = np.shape(frame)
        self.model = self.initial_model = self.good_model = model
        self.appearance = appearance
        self._filter = FishMotionFilter((cx, cy), b[2:], velocity_sd=tc.initial_velocity_fraction * side,
                                        velocity_noise=tc.velocity_noise_fraction * side,
                                        log_rate_noise=cfg.scale_rate_sd)
        self._point_offset = model.point - np.array([cx, cy])
        self._prev_gray, self._prev_kps = gray, kps
        self._prev_gray_before = None
        self._prev_cam_image = camera_image(gray, tc)
        self._box = b.copy()
        self._lost_frames = 0
        self._n = 0
        self._since_keypoints = 0
        # The own motion of the figure points taken on the last figure frame
        # (``figure_mode_continuity``); None at the start and after a loss.
        self._last_own: np.ndarray | None = None
        # Updates since a keypoint pose last verified the fish (``pose_budget_frames``).
        self._identity = IdentityWatch(tc.pose_budget_frames, appearance)
        # Camera motion from ``_prev_kps``'s frame to this one (keypoints are not detected
        # on every frame); None where some step of it is unknown.
        self._kps_homography: np.ndarray | None = np.eye(3)
        # Camera motion from the anchor's (init) frame and from the current model's frame
        # to this one (the models' figure and ground, ``_prune_ground``); None: unknown.
        self._anchor_homography: np.ndarray | None = np.eye(3)
        self._model_homography: np.ndarray | None = np.eye(3)
        self.source = "init"
        self.state, self.confidence, self.reason, self.last = "tracking", 1.0, "", None
        # The moving-blob measurement (``TrackerConfig.motion_blob``): the compensated
        # running background, the expected blob area, and this frame's chosen blob.
        # The box's background is not known: the fish is there (its interior would be
        # taken as background).
        self._background = (MotionBackground(gray, tc, unknown=(np.ones((int(math.ceil(b[3])), int(math.ceil(b[2]))), bool),
                                                                (int(math.floor(b[0])), int(math.floor(b[1])))))
                            if tc.motion_blob else None)
        self._blob_area = tc.blob_initial_fill * float(b[2] * b[3])
        self._last_blob_area: float | None = None
        self._blob = None
        # Frames coasted through the current merge (``blob_merge_coast_frames``).
        self._merge_coast = 0
        self._residual = None
        # The reported box's size and shape (``TrackerConfig.box_extent``): the figure's
        # extent around the tracker's centre; the tracker's own box (``_box``) is unchanged.
        self._extent = BoxExtent(frame, b, tc) if tc.box_extent else None
        # Short point tracks labelled by motion continuity (``TrackerConfig.point_tracks``).
        self._points = PointTracks(gray, b, tc) if tc.point_tracks else None
        self._extent_prev_ok = True
        self._reported = b.copy()
        return True

    # ------------------------------------------------------------------ update
    def update(self, frame) -> tuple[bool, tuple[float, float, float, float] | None]:
        """Find the fish in the next frame.

        Returns:
            (ok, box): box (x, y, w, h) in pixels while the fish is followed; (False, None)
            while it is lost (never a stale box). :attr:`state`, :attr:`confidence` and
            :attr:`reason` say more.

        Raises:
            RuntimeError: before :meth:`init`.
            ValueError: a frame of another shape or channel count than the first.
        """
        if self.state is None:
            raise RuntimeError("SiftTracker.update called before init")
        self._blob, self.blob_reason = None, ""
        out = self._step(frame)
        if self._background is not None and self._residual is not None:
            # The chosen blob's pixels are the fish: they join the background slowly.
            if self._blob is not None:
                blobs, i = self._blob
                self._background.blend(blobs.mask(i), blobs.origin)
                rate = self.tracker_config.blob_area_rate
                self._blob_area += rate * (float(blobs.areas[i]) - self._blob_area)
                # The merge test's reference: the last blob taken (a merge joins a second
                # fish at once; a turning or start-up blob grows by less a frame).
                self._last_blob_area = float(blobs.areas[i])
            elif self.tracker_config.blob_protect_box and out[0]:
                # No blob chosen (the start, where the first background holds the fish; a
                # merge; a blob refused): the box's ellipse keeps the fish from being taken
                # into the background until it shows as a blob of its own again.
                self._background.blend(*ellipse_mask(self._box, self._residual.shape))
            else:
                self._background.blend()
        if self._extent is not None:
            out = self._extent_box(frame, out)
        elif out[0]:
            self._reported = self._box
        return out

    def _extent_box(self, frame, out):
        """The reported box: the tracker's centre, the figure's extent's size
        (:class:`fishtrack.tracking.box_extent.BoxExtent`)."""
        ok = out[0]
        if not ok:
            self._extent_prev_ok = False
            return out
        ext = self._extent
        if not self._extent_prev_ok:
            ext.reset_history()  # relative positions about another centre
        self._extent_prev_ok = True
        centre = self._box[:2] + self._box[2:] / 2
        if self.source == "blob":
            # The moving blob (``motion_blob``, off by default) measured the fish's shape
            # itself: its box is reported and the extent goes on from its size.
            ext.set_size(self._box[2:])
            self._reported = self._box
            return out
        motion = None
        cam = self._camera
        if cam.ok and self._prev_gray_before is not None:
            prev, gray, tc = self._prev_gray_before, self._prev_gray, self.tracker_config

            def motion(origin, shape):
                return region_motion(prev, gray, cam.homography, origin, shape, tc)
        m = ext.measure(frame, centre, self._box[2:], motion)
        ext.update(m, self._box[2:])
        c = centre
        pull = self.tracker_config.box_extent_centre_pull
        if m.ok and pull > 0:
            c = centre + pull * (m.box[:2] + m.box[2:] / 2 - centre)
        self._reported = ext.box_at(c)
        return True, tuple(float(v) for v in self._reported)

    def _step(self, frame):
        self._n += 1
        self._identity.tick()
        if self._identity.budget and self._identity.since == self._identity.budget + 1:
            # The budget has just run out: the template back to what it was at the last
            # verified pose (it may have been refreshed on whatever the figure motion
            # followed since, and would re-acquire that).
            self.appearance = self._identity.restore()
        if np.shape(frame) != self._frame_shape:
            raise ValueError(f"SiftTracker.update: frame {self._n} has shape {np.shape(frame)}, the tracker was "
                             f"started on {self._frame_shape} (same size and channel count needed)")
        gray = to_gray(frame, self.color)
        if not np.all(np.isfinite(gray)):
            self._filter.predict(None)
            self._residual = None
            return self._lose("the frame has non-finite pixels")
        prev, self._prev_gray = self._prev_gray, gray
        self._prev_gray_before = prev
        tracking = self.state != "lost"
        cam_image = camera_image(gray, self.tracker_config)
        cam = estimate_camera_motion(prev, gray, self._box if tracking else None, self.tracker_config,
                                     prev_image=self._prev_cam_image, cur_image=cam_image)
        self._prev_cam_image = cam_image
        self._camera = cam
        self._kps_homography = _chain(cam, self._kps_homography)
        self._anchor_homography = _chain(cam, self._anchor_homography)
        self._model_homography = _chain(cam, self._model_homography)
        self._filter.predict(cam.homography if cam.ok else None)
        if self._background is not None:
            self._residual = self._background.carry(gray, cam.homography if cam.ok else None)
        stretched = self._stretch(gray)
        if tracking:
            return self._track(gray, stretched, cam)
        self._lost_frames += 1
        if self._lost_frames <= self.tracker_config.local_search_frames:
            # A brief occlusion or a miss: the window around the prediction first.
            ok, box = self._track(gray, stretched, cam, lost_frames=self._lost_frames)
            if ok:
                self.state = "reacquired"
                self._identity.verified(self.appearance)  # a pose, or the template at >= reacquire_template_ncc
                return ok, box
        return self._reacquire(gray, stretched)

    def _lose(self, why: str, *, measured: float = 0.0):
        # Lost: the confidence is the failed measurement's, never above what it was.
        self.confidence = min(self.confidence * self.tracker_config.coast_decay, measured)
        if self.state != "lost":
            self._lost_frames = 0
        self._last_own = None
        if self._points is not None:
            self._points.forget()  # seeded again where the fish is next found
        self.state, self.reason = "lost", why
        return False, None

    def _found(self, box, state: str):
        self.state, self.reason = state, ""
        self._box = np.asarray(box, np.float64)
        self._lost_frames = 0
        return True, tuple(float(v) for v in self._box)

    def _app_confidence(self, ncc: float) -> float:
        tc = self.tracker_config
        return float(np.clip((ncc - tc.appearance_min_ncc) / (tc.appearance_full_ncc - tc.appearance_min_ncc), 0, 1))

    def _kp_confidence(self, n: int) -> float:
        return 1.0 - math.exp(-n / self.tracker_config.inlier_confidence_scale)

    def _recognise(self, model: FishModel, kps, max_scale=None, exclude=None, near=None,
                   near_radius: float = math.inf) -> Recognition:
        lw = math.log(float(self._filter.size[0]))
        return self._recogniser.recognise(model, kps, None, exclude, log_scale_prior=lw - math.log(model.box[2]),
                                          log_scale_prior_var=self._filter.log_size_var, max_scale=max_scale,
                                          near=near, near_radius=near_radius)

    def _track(self, gray, stretched, cam, lost_frames: int = 0):
        cfg, tc = self.config, self.tracker_config
        f = self._filter
        pred, size, sd = f.centre, f.size, f.position_sd
        side = float(max(size))
        h, w = gray.shape
        m = tc.outside_margin * side
        if not (-m <= pred[0] < w + m and -m <= pred[1] < h + m):
            return self._lose("the predicted box left the frame")
        reach = 2 * tc.window_sigmas * sd
        gate = max(tc.window_sigmas * sd, 0.5 * side)
        prior_sd = math.hypot(sd, 0.25 * side)
        half = (tc.window_factor - 1) * side / 2 + reach / 2
        memo: dict[str, Any] = {}
        # SIFT is the costly step: between keypoint frames (every ``keypoint_interval``-th
        # while followed) the fish is measured by its figure motion and its template
        # alone; a keypoint frame comes at once when those fail, after any loss, and
        # while the camera's motion is unknown.
        keypoint_frame = (lost_frames > 0 or not cam.ok or self._since_keypoints + 1 >= tc.keypoint_interval)
        meas = None
        # Past the pose budget only a verified pose keeps the fish: SIFT on every frame.
        keypoint_frame = keypoint_frame or self._identity.exhausted
        pm = self._point_measurement(gray, cam, lost_frames, side) if self._points is not None else None
        if pm is not None:
            # The points that moved with the fish measure it; SIFT on its schedule refreshes
            # the keypoint model only (``point_tracks``).
            meas, keypoint_frame = pm, self._since_keypoints + 1 >= tc.keypoint_interval
        elif not keypoint_frame:
            meas = self._measure(gray, None, cam, lost_frames, pred, size, sd, side, gate, prior_sd, half, memo)
            if isinstance(meas, str) or meas["conf"] < tc.lost_confidence:
                meas, keypoint_frame = None, True
            elif meas["source"] == "figure" and figure_is_fast(meas["fm"].own_p90, side, tc.figure_fast_fraction):
                meas, keypoint_frame = None, True  # a fast fish: the figure median lags it
        kps = ground = None
        if keypoint_frame:
            win = self._detector.plan(pred, self._detector.required_side(side, reach))
            kps = self._detector.window(stretched, win)
            # Figure and ground: keypoints moving with the camera are not the fish; they
            # take no part in recognising it nor in its model.
            ground = self._ground(kps)
            if pm is None:
                meas = self._measure(gray, kps, cam, lost_frames, pred, size, sd, side, gate, prior_sd, half, memo,
                                     ground=ground)
            self._since_keypoints = 0
        else:
            self._since_keypoints += 1
        if isinstance(meas, str):
            return self._lose(meas)
        verified = (meas["source"] == "keypoints" and not meas.get("still", False)) or (
            meas["source"] == "points" and tc.point_tracks_verify)
        if not verified and tc.pose_budget_template_ncc <= 1.0 and self._identity.budget:
            # The template as it was at the last verified state agrees at this box: a small
            # fish gives too few keypoints to verify often, its template holds (option).
            verified = self._identity.reference.ncc_at(gray, meas["box"]) >= tc.pose_budget_template_ncc
        if not verified and lost_frames == 0 and self._identity.exhausted:
            return self._lose_identity()
        self.last = meas["rec"]
        self.source = meas["source"]
        conf = self.confidence = meas["conf"]
        if conf < tc.lost_confidence:
            return self._lose(f"confidence {conf:.2f} < {tc.lost_confidence}", measured=conf)
        if meas["source"] == "coast":
            # No measurement: the prediction's centre stands, the box keeps its last size,
            # the models are not refreshed.
            f.hold_width(float(self._box[2]))
            return self._found(_box_at(meas["centre"], f.size), "tracking")
        f.update_position(meas["centre"], meas["meas_sd"])
        box = meas["box"]
        if not tc.box_size_from_filter:
            f.update_log_width(meas["log_w"], meas["log_var"])
        else:
            # The box's size is the size filter's: a pose from a few inliers measures the
            # scale with a bias above 1 on the real clip (1.02–1.4 against a refreshed
            # model), and a box set to each raw measurement, refreshed into the next
            # model, ratcheted up to 3–4× the fish in two seconds. A frame measured by its
            # figure motion measures no size at all (it fed back the prediction).
            if meas["source"] == "keypoints" or (meas["source"] == "appearance" and tc.appearance_measures_size):
                f.update_log_width(meas["log_w"], meas["log_var"])
            elif tc.size_rate_hold and meas["source"] not in ("blob", "points"):
                f.hold_rate_step()
            if meas["source"] in ("blob", "points"):
                # The blob's box is the fish's shape: the box turns with it (its width
                # and aspect taken, the approach rate left to the keypoint scales); the
                # point tracks' carried box likewise.
                lw = f.s[0]
                f.set_width(math.exp(lw + tc.blob_shape_rate * (math.log(meas["box"][2]) - lw)))
                f.update_aspect(meas["box"][3] / meas["box"][2], tc.blob_shape_rate)
            box = _box_at(meas["centre"], f.size)
        # The box's centre (and the refreshed model's) is the measurement, not the
        # filter's estimate: the model's keypoints and box must stay together, or any
        # offset is carried into every later frame; the filter predicts.
        out = self._found(box, "tracking")
        fm = meas["fm"]
        if meas["source"] == "figure" and fm.own is not None:
            self._last_own = fm.own
        if meas["source"] == "blob" and kps is not None:
            # The model from the blob's keypoints only: the rock of the box is left out.
            blobs, i = self._blob
            off = ~blobs.contains(i, to_numpy(kps.xy)) & np.asarray(kps.valid, bool)
            ground = off if ground is None else (ground | off)
        self._refresh(gray, kps, meas["rec"], meas["ncc"], ground,
                      figure=(fm is not None and fm.ok and fm.n_figure >= cfg.refresh_min_inliers)
                      or meas["source"] in ("blob", "points"))
        if verified:
            self._identity.verified(self.appearance)
        return out

    def _point_measurement(self, gray, cam, lost_frames: int, side: float):
        """``point_tracks``: this frame's measurement by the points that moved with the fish
        (:class:`fishtrack.tracking.point_tracks.PointTracks`), or None (none started, too
        few fish points, a loss, the camera's motion unknown: the other measurements)."""
        pts, tc = self._points, self.tracker_config
        if lost_frames > 0 or not cam.ok or self._prev_gray_before is None:
            pts.started = False
            return None
        if not pts.started:
            # Seeded in the last frame at the tracker's box (the centre prior: its ellipse).
            pts.follow(self._prev_gray_before, self._box)
        was = pts.started
        pm = pts.step(self._prev_gray_before, gray, cam.homography)
        if was and not pts.started and self._identity.budget:
            # The points that carried the fish's identity are gone (it left, or turned away):
            # the other measurements follow whatever moves, so only a few updates are left
            # before a verified pose must confirm the fish (``pose_budget_frames``).
            self._identity.since = max(self._identity.since,
                                       self._identity.budget - tc.point_tracks_confirm_frames)
        if pm.coasting:
            # The fish's points lost for a frame or two (a turning, blurred fish's corners):
            # the box goes on with the fish's last shift instead of the figure motion, which
            # lags it (round 13), while new points moving with that shift join.
            return dict(centre=pm.centre, box=pm.box, log_w=math.log(pm.box[2]), log_var=0.05 ** 2, ncc=0.0,
                        rec=None, fm=None, conf=self.confidence, meas_sd=0.0, source="coast")
        if not pm.ok:
            return None
        box, centre = pm.box, pm.centre
        ncc = self.appearance.ncc_at(gray, box)
        conf = max(1.0 - math.exp(-pm.n_fish / (2 * tc.inlier_confidence_scale)), self._app_confidence(ncc))
        return dict(centre=centre, box=box, log_w=math.log(box[2]), log_var=0.05 ** 2, ncc=ncc, rec=None, fm=None,
                    conf=conf, meas_sd=tc.position_noise_fraction * side, source="points")

    def _pose_agrees(self, gray, box) -> bool:
        """``pose_min_ncc``: the template *as it was at the last verified pose* correlates
        well enough at a pose's box (the current template is refreshed by figure-motion
        frames too, and takes on the rock or another fish with them)."""
        tc = self.tracker_config
        if tc.pose_min_ncc <= 0:
            return True
        return pose_agrees(self._identity.reference.ncc_at(gray, box), tc.pose_min_ncc)

    def _lose_identity(self):
        """``pose_budget_frames`` updates without a verified keypoint pose: lost (the
        template went back to the last verified pose's in :meth:`_step`)."""
        return self._lose(f"no verified keypoint pose in {self._identity.since} updates "
                          f"(pose_budget_frames {self._identity.budget})")

    def _measure(self, gray, kps, cam, lost_frames, pred, size, sd, side, gate, prior_sd, half, memo, ground=None):
        """This frame's measurement of the fish: a dict (centre, box, log width and its
        variance, position sd, confidence, correlation, source, recognition, figure
        motion), or why there is none (str). ``kps`` None: no keypoints this frame (the
        figure motion and the template only). ``memo`` keeps the figure motion and the
        template match for a second call on the same frame."""
        cfg, tc = self.config, self.tracker_config
        f = self._filter
        rec = None
        if self._residual is not None and lost_frames == 0 and cam.ok:
            if "blob" not in memo:
                memo["blob"] = self._blob_measurement(gray, pred, size, side, gate)
            if memo["blob"] is not None:
                return memo["blob"]
        if kps is not None:
            # The current model, and the anchor (the init model: its pose carries no drift
            # of the refreshed models' chain) preferred when it verifies well.
            # Motion continuity inside the pose choice: among the verified pose clusters
            # only those the prediction allows compete (a similar fish crossing, matched
            # by more keypoints, must not win and leave the fish to the template).
            near = pred if tc.gate_pose_clusters else None
            self._prune_models(kps, pred, side)
            cur = self._recognise(self.model, kps, exclude=ground, near=near, near_radius=gate)
            if (cur.ok and np.linalg.norm(cur.centre - pred) <= gate
                    and not self._ground_pose(cur, self.model, self._model_homography, kps, pred, side)):
                rec = cur
            if self.initial_model is not self.model and cfg.anchor_min_inliers > 0:
                anc = self._recognise(self.initial_model, kps, cfg.redetect_max_scale, exclude=ground, near=near,
                                      near_radius=gate)
                if (anc.ok and np.linalg.norm(anc.centre - pred) <= gate
                        and not self._ground_pose(anc, self.initial_model, self._anchor_homography, kps, pred, side)
                        and (rec is None or anc.n_inliers >= cfg.anchor_min_inliers)):
                    rec = anc._replace(source="initial")
        if rec is not None:
            model = self.model if rec.source == "model" else self.initial_model
            log_w, log_var = math.log(model.box[2] * rec.scale), rec.log_scale_var
            if tc.scale_from_keypoint_sizes:
                log_w, log_var = self._size_from_keypoint_scales(model, kps, rec, log_w, log_var)
            box = _box_at(rec.centre, np.exp(log_w) * np.array([1.0, f.aspect]))
            ncc = self.appearance.ncc_at(gray, box)
            if self._pose_agrees(gray, box):
                # ``pose_budget_moving``: a pose whose inliers the camera alone carries (the
                # rock, or a fish holding still) is taken but verifies nothing.
                still = tc.pose_budget_moving and is_ground_pose(
                    rec, model, self._model_homography if rec.source == "model" else self._anchor_homography,
                    kps, pred, 0.0, tc.model_ground_px)
                return dict(centre=rec.centre, box=box, log_w=log_w, log_var=log_var, ncc=ncc, rec=rec, fm=None,
                            conf=max(self._kp_confidence(rec.n_inliers), self._app_confidence(ncc)),
                            meas_sd=tc.position_noise_fraction * side, source="keypoints", still=still)
            # A pose the verified template disagrees with (the rock of the first box): not
            # the fish; the figure motion and the template measure this frame.
        if "fm" not in memo:
            fm = None
            if lost_frames == 0 and cam.ok:
                # The fish = the points that move together and unlike the camera.
                fm = figure_motion(self._prev_gray_before, gray, self._box, cam.homography, f.velocity, tc,
                                   last_own=self._last_own)
                if fm.ok:
                    x, y, bw, bh = self._box
                    c = np.array([x + bw / 2 - 0.5, y + bh / 2 - 0.5]) + fm.displacement
                    c = c + tc.figure_centroid_pull * (fm.centroid - c)
                    # Innovation gate: the figure measurement must agree with the prediction.
                    fig_gate = gate
                    if math.isfinite(tc.figure_gate_sigmas):
                        fig_gate = min(gate, tc.figure_gate_sigmas * math.hypot(sd, tc.position_noise_fraction * side))
                    fm = fm._replace(ok=False) if np.linalg.norm(c - pred) > fig_gate else fm
                    memo["fm_centre"] = c
            memo["fm"] = fm
        fm = memo["fm"]
        if fm is not None and fm.ok:
            centre = memo["fm_centre"]
            box = _box_at(centre, size)
            ncc = self.appearance.ncc_at(gray, box)
            if tc.figure_template_refine > 0:
                centre, box, ncc = self._refine_by_template(gray, centre, size, side, ncc)
            conf = max(1.0 - math.exp(-fm.n_figure / (2 * tc.inlier_confidence_scale)), self._app_confidence(ncc))
            # No scale measured: the prediction's.
            return dict(centre=centre, box=box, log_w=math.log(size[0]), log_var=0.1 ** 2, ncc=ncc, rec=None,
                        fm=fm, conf=conf, meas_sd=tc.position_noise_fraction * side, source="figure")
        if "app" not in memo:
            memo["app"] = self.appearance.match(gray, size, (pred[0] - half, pred[1] - half, 2 * half, 2 * half),
                                                pred, prior_sd)
        app = memo["app"]
        # After a loss the template alone must correlate as well as a whole-frame
        # re-acquisition by it needs (a coasting prediction drifts onto the background).
        need = tc.appearance_min_ncc if lost_frames == 0 else max(tc.appearance_min_ncc, tc.reacquire_template_ncc)
        if not np.isfinite(app.score) or app.ncc < need:
            return f"no keypoint pose and correlation {app.ncc:.2f} < {need}"
        return dict(centre=app.centre, box=_box_at(app.centre, size * app.scale),
                    log_w=math.log(size[0] * app.scale), log_var=0.05 ** 2, ncc=app.ncc, rec=None, fm=None,
                    conf=self._app_confidence(app.ncc), meas_sd=2 * tc.position_noise_fraction * side,
                    source="appearance")

    def _refine_by_template(self, gray, centre, size, side: float, ncc: float):
        """The figure motion's centre corrected by the masked template within
        ``figure_template_refine`` box sides of it: the figure points' drift (their median
        lagged the presets' fish every frame) does not accumulate where the fish's own
        appearance says where it is. Taken only where the template correlates better there
        than at the figure motion's box, and at least ``appearance_min_ncc``."""
        tc = self.tracker_config
        r = tc.figure_template_refine * side
        app = self.appearance.match(gray, size, (centre[0] - r, centre[1] - r, 2 * r, 2 * r), centre, math.inf,
                                    exact_window=True)
        if not np.isfinite(app.score) or app.ncc < max(tc.appearance_min_ncc, ncc):
            return centre, _box_at(centre, size), ncc
        c = np.asarray(app.centre, np.float64)
        return c, _box_at(c, size), float(app.ncc)

    def _blob_measurement(self, gray, pred, size, side, gate):
        """The moving blob that is the fish, as a measurement dict (None: no blob, a
        merge, or none of the fish's size near the prediction)."""
        tc = self.tracker_config
        half = tc.blob_window_factor * side / 2 + gate
        floor = noise_floor(self._residual, tc)
        close = max(1, int(round(tc.blob_close_fraction * side)) | 1)
        blobs = moving_blobs(self._residual, floor, (pred[0] - half, pred[1] - half, 2 * half, 2 * half), close,
                             tc.blob_capacity, fill_holes=tc.blob_fill_holes)
        whole = blobs
        grown = np.asarray(size, np.float64) * tc.blob_clip_factor
        blobs = clip_blobs(blobs, (pred[0] + 0.5 - grown[0] / 2, pred[1] + 0.5 - grown[1] / 2, grown[0], grown[1]))
        ncc = np.full(len(blobs.valid), np.nan)
        centres = blobs.boxes[:, :2] + blobs.boxes[:, 2:] / 2 - 0.5
        near = np.flatnonzero(blobs.valid & (np.linalg.norm(centres - pred, axis=1) <= gate))
        for i in near:  # a few blobs in the gate: the template at each one's box
            ncc[i] = self.appearance.ncc_at(gray, blobs.boxes[i])
        choice = choose_blob(blobs, pred, size, gate, self._blob_area, tc, appearance=ncc, whole=whole,
                             fish_area=self._last_blob_area)
        self.blob_reason = choice.reason
        if choice.ambiguous and self._merge_coast < tc.blob_merge_coast_frames:
            # Merged with another fish: the keypoints, figure motion and template drift onto
            # it, so the box goes where the fish's own (compensated) motion carries it, at
            # the confidence it had; when the blobs part, the choice above picks the fish.
            self._merge_coast += 1
            return dict(centre=pred, box=_box_at(pred, size), log_w=math.log(size[0]), log_var=0.0, ncc=float("nan"),
                        rec=None, fm=None, conf=self.confidence, meas_sd=math.inf, source="coast")
        if choice.index < 0:
            return None
        self._merge_coast = 0
        self._blob = (blobs, choice.index)
        box = choice.box
        a = ncc[choice.index]
        return dict(centre=choice.centre, box=box, log_w=math.log(box[2]), log_var=0.0,
                    ncc=float(a), rec=None, fm=None,
                    conf=max(tc.blob_confidence, self._app_confidence(a)),
                    meas_sd=tc.position_noise_fraction * side, source="blob")

    def _size_from_keypoint_scales(self, model: FishModel, kps, rec: Recognition, log_w: float, log_var: float):
        """The box width from the inliers' SIFT scale ratios (median of log σ_frame / σ_model)
        and its variance from their spread (1.4826 MAD)² / n: a mismatched keypoint lands
        anywhere in the search window, a larger area than the model's box, so the
        least-squares similarity's scale is biased above 1 by its spread; a σ ratio is not."""
        inl = np.flatnonzero(rec.inliers)
        if len(inl) < 3:
            return log_w, log_var
        fs = np.asarray(kps.scale, np.float64)[np.asarray(rec.match_index)[inl]]
        r = np.log(fs / np.asarray(model.scale, np.float64)[inl])
        med = float(np.median(r))
        mad = MAD_TO_SD * float(np.median(np.abs(r - med)))
        var = max(mad * mad / len(inl), self.config.keypoint_sd_px ** 2 / max(float(model.box[2]), 1.0) ** 2)
        return math.log(model.box[2]) + med, var

    def _refresh(self, gray, kps, rec, ncc, ground, figure: bool = False):
        """Figure and ground: the keypoint model from the box's keypoints that do not move
        with the camera; the template blended in on confident frames."""
        cfg, tc = self.config, self.tracker_config
        box = self._box
        refresh_model = (rec is not None and rec.n_inliers >= cfg.refresh_min_inliers) or figure or ncc >= tc.appearance_full_ncc
        if kps is not None and refresh_model:
            new = self._model_from(kps, box, ground)
            if new.size >= tc.min_model_keypoints:
                self.model, self._model_homography = new, np.eye(3)
                if rec is not None and rec.n_inliers >= tc.reacquire_min_inliers:
                    self.good_model = new
        if ncc >= tc.appearance_min_ncc or figure:
            if self._camera.ok:
                self.appearance.observe_motion(gray, self._prev_gray_before, self._camera.homography, box)
            self.appearance.refresh(gray, box)
        if kps is not None:
            self._prev_kps, self._kps_homography = kps, np.eye(3)

    def _prepare_shapes(self, shape) -> None:
        """Fixed shapes: the recognition step's frame keypoints padded to a few capacities,
        and (``precompile_shapes``) every shape compiled now, once per process (the JAX
        detector's too with ``precompile_detector``)."""
        tc = self.tracker_config
        buckets = self._detector.keypoint_buckets(shape)
        self._recogniser.frame_capacities = buckets
        if tc.precompile_shapes:
            if self._compiled_detector and tc.precompile_detector:
                self._detector.warm_up(shape)
            self._recogniser.precompile(_model_capacities(self.config), buckets)

    def _model_from(self, kps, box, exclude, point=None) -> FishModel:
        """The model from the keypoints in ``box``'s ellipse (``exclude`` left out); its
        capacity the next power of two holding them all (at least ``model_capacity``, at
        most 4×: a fish 200 px long holds hundreds; fixed shapes per power of two)."""
        cfg = self.config
        sel = kps.valid if exclude is None else kps.valid & ~exclude
        region = keypoints_in_ellipse if cfg.model_region == "ellipse" else keypoints_in_box
        n = int(region(kps.xy, sel, box).sum())
        caps = _model_capacities(cfg)
        cap = next((c for c in caps if c >= n), caps[-1])
        return FishModel.from_keypoints(kps, box, cap, cfg.model_region, exclude=exclude, point=point)

    def _prune_models(self, kps, pred, side: float) -> None:
        """Figure and ground of the models themselves (the anchor, the refreshed model and
        the last good one): see :func:`ground_model_keypoints`."""
        tc = self.tracker_config
        if not tc.prune_ground_model:
            return
        ratio = self.config.ratio
        anchor = self.initial_model
        pruned = ground_model_keypoints(anchor, self._anchor_homography, kps, pred,
                                        tc.model_ground_min_motion * side, tc.model_ground_px, ratio)
        if pruned is not anchor:
            self.initial_model = pruned
            if self.good_model is anchor:
                self.good_model = pruned
            if self.model is anchor:
                self.model = pruned
        if self.model is not self.initial_model:
            self.model = ground_model_keypoints(self.model, self._model_homography, kps, pred,
                                                tc.model_ground_min_motion * side, tc.model_ground_px, ratio)

    def _ground_pose(self, rec, model, homography, kps, fish_centre, side: float) -> bool:
        """:func:`is_ground_pose` with this tracker's settings (False when switched off)."""
        tc = self.tracker_config
        if not tc.reject_ground_poses:
            return False
        return is_ground_pose(rec, model, homography, kps, fish_centre, tc.model_ground_min_motion * side,
                              tc.model_ground_px)

    def _ground(self, kps) -> np.ndarray | None:
        """(K,) bool: keypoints whose motion since the last frame is the camera's."""
        tc = self.tracker_config
        if self._kps_homography is None:
            return None  # the camera's motion is unknown: the centre prior only
        prev = self._prev_kps
        if prev is None:
            return None
        # Only keypoints with a camera-carried neighbour are matched (the same mask).
        return camera_carried_keypoints(kps, prev, self._kps_homography, tc.ground_px, self.config.ratio)

    def _reacquire(self, gray, stretched):
        cfg, tc = self.config, self.tracker_config
        self._prev_kps = None
        if not lost_search_due(tc, self._lost_frames):
            self.confidence *= tc.coast_decay
            return False, None
        kps = self._detector.whole_frame(stretched)
        best = None
        # Where the fish was last (the coasting filter): a pose that is the rock of a
        # model's box, carried by the camera, is not the fish coming back.
        last_seen, side = self._filter.centre, float(max(self._filter.size))
        # The initial model is recognised again only where it is another model than the
        # good one (the same model gives the same pose: recognise changes no state).
        models = (self.good_model,) if self.good_model is self.initial_model else (self.good_model, self.initial_model)
        for model in models:
            if model.size < tc.min_model_keypoints:
                continue
            r = self._recogniser.recognise(model, kps, None, max_scale=cfg.redetect_max_scale)
            hom = (self._anchor_homography if model is self.initial_model
                   else self._model_homography if model is self.model else None)
            if self._ground_pose(r, model, hom, kps, last_seen, side):
                continue
            if r.ok and r.n_inliers >= tc.reacquire_min_inliers and (best is None or r.n_inliers > best[0].n_inliers):
                best = (r, model)
        self._prev_kps, self._kps_homography = kps, np.eye(3)
        if best is None:
            return self._reacquire_by_template(gray)
        rec, model = best
        size = np.array(model.box[2:]) * rec.scale
        ncc = self.appearance.ncc_at(gray, _box_at(rec.centre, size))
        if not self._pose_agrees(gray, _box_at(rec.centre, size)):
            self.confidence *= tc.coast_decay
            self.reason = f"keypoints verified but the verified template disagrees (pose_min_ncc {tc.pose_min_ncc})"
            return False, None
        if ncc < tc.reacquire_min_ncc:
            self.confidence *= tc.coast_decay
            self.reason = f"keypoints verified but correlation {ncc:.2f} < {tc.reacquire_min_ncc}"
            return False, None
        self.last = rec
        self._filter.reset(rec.centre, size, velocity_sd=tc.initial_velocity_fraction * float(max(size)))
        self.confidence = max(self._kp_confidence(rec.n_inliers), self._app_confidence(ncc))
        self.model = model
        self._model_homography = self._anchor_homography if model is self.initial_model else None
        self._identity.verified(self.appearance)
        return self._found(_box_at(rec.centre, size), "reacquired")

    def _reacquire_by_template(self, gray):
        """No verified keypoint pose (a small, smooth fish gives few SIFT matches): the
        template over the whole frame, taken only where it correlates well *and* clearly
        better than anywhere else one box away (among similar fish it stays lost)."""
        tc = self.tracker_config
        self.confidence *= tc.coast_decay
        if tc.reacquire_template_ncc > 1.0:
            return False, None
        size = np.asarray(self._filter.size, np.float64)
        app, second = self.appearance.distinct_match(gray, size)
        if app.ncc < tc.reacquire_template_ncc or app.ncc - second < tc.reacquire_template_margin:
            self.reason = (f"no verified keypoint pose; template {app.ncc:.2f} (next {second:.2f}) short of "
                           f"{tc.reacquire_template_ncc} by a margin of {tc.reacquire_template_margin}")
            return False, None
        size = size * app.scale
        self.last = None
        self.source = "appearance"
        self._filter.reset(app.centre, size, velocity_sd=tc.initial_velocity_fraction * float(max(size)))
        self.confidence = self._app_confidence(app.ncc)
        # Re-acquired by the template (as it was at the last verified pose, once the budget
        # ran out) where it stands out from everything else: a new budget.
        self._identity.verified(self.appearance)
        return self._found(_box_at(app.centre, size), "reacquired")

    @property
    def box(self) -> tuple[float, float, float, float] | None:
        """The last box while followed; None while lost or before init."""
        if self.state in (None, "lost"):
            return None
        return tuple(float(v) for v in self._reported)

    @property
    def log_scale_var(self) -> float:
        """Variance of the filtered log box width (the box size's relative variance)."""
        return self._filter.log_size_var if self.state is not None else 0.0

    @property
    def point(self) -> tuple[float, float] | None:
        """Reference point (x, y), pixels: the box centre plus init's offset scaled with the box."""
        if self.state in (None, "lost"):
            return None
        x, y, w, h = self._box
        c = (x + w / 2 - 0.5, y + h / 2 - 0.5)
        k = w / self.initial_model.box[2]
        return (float(c[0] + k * self._point_offset[0]), float(c[1] + k * self._point_offset[1]))


#: A model's capacity grows (doubling) with its keypoint count up to this × ``model_capacity``.
MODEL_CAPACITY_GROWTH = 4


def _model_capacities(cfg: RecognitionConfig) -> tuple[int, ...]:
    """The model capacities :meth:`SiftTracker._model_from` uses: ``model_capacity`` doubled
    up to ``MODEL_CAPACITY_GROWTH`` × it (fixed shapes, one per power of two)."""
    caps = [cfg.model_capacity]
    while caps[-1] < MODEL_CAPACITY_GROWTH * cfg.model_capacity:
        caps.append(caps[-1] * 2)
    return tuple(caps)


def _ratio_match(a, b, ratio: float):
    """Nearest neighbour of each valid keypoint of ``a`` among ``b``'s with Lowe's ratio test
    (``camera_motion.knn_ratio_match``): ((len a,) index into ``b``, −1 where not valid; ok)."""
    index = np.full(len(a.valid), -1, np.int64)
    ok = np.zeros(len(a.valid), bool)
    ia, ib = np.flatnonzero(a.valid), np.flatnonzero(b.valid)
    if len(ia) == 0 or len(ib) < 2:
        return index, ok
    j, good = knn_ratio_match(np.asarray(a.descriptors)[ia], np.asarray(b.descriptors)[ib], ratio)
    index[ia] = ib[j]
    ok[ia] = good
    return index, ok


def ground_model_keypoints(model: FishModel, homography: np.ndarray | None, kps, predicted_centre,
                           min_motion_px: float, ground_px: float, ratio: float) -> FishModel:
    """The model without its keypoints that are background (figure and ground, §3.5 made
    robust): once the fish's predicted centre lies at least ``min_motion_px`` from the
    model box's centre carried by the camera's motion since the model was taken
    (``homography``, the model's frame → this one), a model keypoint whose ratio-test match
    in this frame lies within ``ground_px`` of where the camera alone carries it did not
    move with the fish: it is the rock the user's box held. Returns ``model`` itself when
    nothing is removed (or the motion is unknown / too small to tell), else a copy with
    those slots invalid (never fewer than 3 left: a model that small is left as it is)."""
    if homography is None or model.size < 3:
        return model
    carried = apply_homography(homography, model.centre[None])[0]
    if min_motion_px > 0 and np.linalg.norm(np.asarray(predicted_centre, np.float64) - carried) < min_motion_px:
        return model
    index, ok = _ratio_match(model, kps, ratio)
    at = to_numpy(kps.xy).astype(np.float64)[np.clip(index, 0, None)]
    ground = ok & model.valid & (np.linalg.norm(at - apply_homography(homography, model.xy), axis=1) < ground_px)
    if not ground.any() or model.size - int(ground.sum()) < 3:
        return model
    return model._replace(valid=model.valid & ~ground)


def is_ground_pose(rec: Recognition, model: FishModel, homography: np.ndarray | None, kps, fish_centre,
                   min_motion_px: float, ground_px: float) -> bool:
    """Whether a verified pose of ``model`` is the background its box held, not the fish.

    The pose is ground when at least half of its inliers lie within ``ground_px`` of where
    the camera's motion since the model was taken (``homography``, the model's frame →
    this one) alone carries their model keypoints, *and* the fish (``fish_centre``: the
    prediction) lies at least ``min_motion_px`` from the model box's centre carried the
    same way: the fish has moved off the place where the model was taken, and these
    matches stayed there. Where the fish has not moved relative to the background (or the
    motion is unknown) the two cannot be told apart and the pose is not called ground.

    Args:
        rec: the verified :class:`Recognition` (not ok: False).
        model: the model it recognised.
        homography: (3, 3) camera motion from the model's frame, or None (unknown).
        kps: this frame's keypoints (``rec.match_index`` indexes them).
        fish_centre: (2,) where the fish is expected, pixels.
        min_motion_px, ground_px: the two bounds above, pixels.
    """
    if not rec.ok or homography is None:
        return False
    carried = apply_homography(homography, model.centre[None])[0]
    if np.linalg.norm(np.asarray(fish_centre, np.float64) - carried) < min_motion_px:
        return False
    inl = np.flatnonzero(np.asarray(rec.inliers, bool) & (np.asarray(rec.match_index) >= 0))
    if len(inl) == 0:
        return False
    at = to_numpy(kps.xy).astype(np.float64)[np.asarray(rec.match_index)[inl]]
    stay = np.linalg.norm(at - apply_homography(homography, model.xy[inl]), axis=1) < ground_px
    return 2 * int(stay.sum()) >= len(inl)


def _chain(cam, homography: np.ndarray | None) -> np.ndarray | None:
    """A homography to the last frame extended by this step's camera motion (None once
    a step's motion is unknown)."""
    if homography is None or not cam.ok:
        return None
    return cam.homography @ homography


def _box_at(centre, size) -> np.ndarray:
    return np.array([centre[0] - size[0] / 2 + 0.5, centre[1] - size[1] / 2 + 0.5, size[0], size[1]])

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


#: :func:`track_sift`'s columns, in its order.
TRACK_COLUMNS = ("frame", "time_s", "valid", "x_px", "y_px", "bbox_x", "bbox_y", "bbox_w",
                 "bbox_h", "centroid_x_px", "centroid_y_px", "n_matches", "n_inliers",
                 "log_scale_sd", "confidence", "lost", "reacquired")


class SiftProgress:
    """A tracker part-way through a recording: what carries over from one stretch of frames
    to the next (:func:`step_frames`; a batch run saves it at each chunk boundary,
    :mod:`fishtrack.batch.sift_chunks`).

    Attributes:
        tracker: the :class:`SiftTracker`.
        index: rows the tracker has produced (its next row's ``frame``, counted from its start).
        started: whether ``init`` ran (the first frame).
    """

    def __init__(self, tracker: "SiftTracker", index: int = 0, started: bool = False):
        self.tracker = tracker
        self.index = int(index)
        self.started = bool(started)


def step_frames(progress: SiftProgress, batches: Iterable, init_box, init_point,
                problems: list[str], fps: float | None = None) -> dict[str, np.ndarray]:
    """Step a tracker through a stretch of frames; their rows of :func:`track_sift`'s columns.

    The one per-frame loop of :func:`track_sift` and of the resumable batch run. The first
    frame the tracker sees initialises it from *init_box* / *init_point*; an undecoded frame
    is stepped as NaN (reported as lost, a line in *problems*).

    Args:
        progress: the tracker and its row count, advanced in place.
        batches: (times or None, frames, decoded-ok or None) batches (see ``_batches``).
        init_box, init_point: the fish at the tracker's first frame.
        problems: list the per-frame problem lines are appended to.
        fps: frame rate for ``time_s`` where a batch carries no times (else NaN).

    Returns:
        The columns for these frames (``frame`` counted from the tracker's start); empty
        columns when there was no frame.

    Raises:
        ValueError: the tracker's first frame was not decoded, or it cannot start there.
    """
    tracker = progress.tracker
    rows: dict[str, list] = {k: [] for k in TRACK_COLUMNS}
    for times, batch, decoded in batches:
        for j in range(len(batch)):
            index = progress.index
            t = float(times[j]) if times is not None else (index / fps if fps else np.nan)
            usable = decoded is None or bool(decoded[j])
            if not progress.started:
                if not usable:
                    raise ValueError(f"frame {index}: the first frame was not decoded")
                try:
                    tracker.init(batch[j], init_box, init_point)
                except ValueError as e:
                    raise ValueError(f"frame {index}: {e}") from e
                progress.started, ok, box = True, True, tuple(float(v) for v in init_box)
            elif usable:
                ok, box = tracker.update(batch[j])
            else:
                problems.append(f"frame {index}: not decoded, reported as lost")
                ok, box = tracker.update(np.full(np.shape(batch[j]), np.nan, np.float32))
            res = tracker.last if index > 0 and ok else None
            point = tracker.point if ok else (np.nan, np.nan)
            rows["frame"].append(index)
            rows["time_s"].append(t)
            rows["valid"].append(bool(ok))
            rows["x_px"].append(point[0])
            rows["y_px"].append(point[1])
            for k, v in zip(("bbox_x", "bbox_y", "bbox_w", "bbox_h"), box if ok else (np.nan,) * 4):
                rows[k].append(v)
            cen = res.centroid if res is not None else [np.nan, np.nan]
            rows["centroid_x_px"].append(cen[0])
            rows["centroid_y_px"].append(cen[1])
            rows["n_matches"].append(res.n_matches if res is not None else 0)
            rows["n_inliers"].append(res.n_inliers if res is not None else 0)
            rows["log_scale_sd"].append(math.sqrt(tracker.log_scale_var) if ok else np.nan)
            rows["confidence"].append(float(tracker.confidence))
            rows["lost"].append(tracker.state == "lost")
            rows["reacquired"].append(tracker.state == "reacquired")
            progress.index += 1
    columns = {k: np.asarray(v) for k, v in rows.items()}
    columns["frame"] = columns["frame"].astype(np.int64)
    for k in ("valid", "lost", "reacquired"):
        columns[k] = columns[k].astype(bool)
    return columns


def track_sift(
    frames: Any,
    init_box,
    *,
    backend: str = "jax",
    config: RecognitionConfig | None = None,
    tracker_config: TrackerConfig | None = None,
    detector=None,
    batch_size: int = 16,
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    fps: float | None = None,
    init_point=None,
    color: str = "rgb",
):
    """Track the fish through a recording with :class:`SiftTracker`.

    Frames are read in batches (``dive.frames(16)``), the tracker steps through them one
    by one: each step's search window depends on the last step's prediction, so the
    detection is per frame (a window crop of fixed size), not per batch.

    Args:
        frames: an iterable of (times, frames) batches (e.g. ``dive.frames(16)``; a
            batch's ``ok`` flags mark undecodable frames, which are reported as lost),
            of single frames, or an array (N, H, W[, 3]) of frames.
        init_box: (x, y, w, h) of the fish in the first frame, pixels.
        backend: ``"jax"`` or ``"torch"``.
        config: :class:`fishtrack.core.config.RecognitionConfig`.
        tracker_config: :class:`fishtrack.core.config.TrackerConfig`.
        detector: None (backend SIFT), ``"opencv"`` or a callable (see :class:`SiftTracker`).
        batch_size: frames per batch when ``frames`` is an array.
        max_keypoints: kept for compatibility (see :class:`SiftTracker`).
        fps: frame rate for ``time_s`` when the input carries no times (else NaN).
        init_point: optional (x, y) reference point of the fish in the first frame (e.g.
            its body centre), reported as ``x_px, y_px``; default the box centre.
        color: colour order of 3-channel frames, "rgb" or "bgr".

    Returns:
        :class:`fishtrack.tracks.Track` (method "sift") with columns ``frame, time_s,
        valid, x_px, y_px`` (the reference point), ``bbox_x, bbox_y, bbox_w, bbox_h``,
        ``centroid_x_px, centroid_y_px`` (the matched keypoints' centroid, eq. 5.1–5.4;
        NaN where no keypoint pose), ``n_matches, n_inliers``, ``log_scale_sd`` (the
        size filter's sd of log box width), ``confidence`` (in [0, 1]), ``lost`` (True
        where the tracker says the fish is lost) and ``reacquired`` (True on the frame it
        was found again).

    Raises:
        ValueError: no frames; a bad box or one the tracker cannot build a model from
            (see :meth:`SiftTracker.init`), with the frame index.
    """
    from fishtrack.tracks import Track

    tracker = SiftTracker(backend, config, color=color, tracker_config=tracker_config, detector=detector,
                          max_keypoints=max_keypoints)
    problems: list[str] = []
    progress = SiftProgress(tracker)
    columns = step_frames(progress, _batches(frames, batch_size), init_box, init_point, problems, fps=fps)
    if not progress.started:
        raise ValueError("track_sift: no frames")
    return Track(columns=columns, method="sift", backend=backend, problems=problems,
                 info={"recognition_config": tracker.config, "tracker_config": tracker.tracker_config})
