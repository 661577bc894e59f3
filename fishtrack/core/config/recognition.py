"""Settings of SIFT recognition and the dynamic fish model (thesis §3.3–§3.5).

:class:`RecognitionConfig` sets the keypoint identity step (matching, Hough pose, verification,
model refresh, scale filter): :mod:`fishtrack.tracking.recogniser`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fishtrack.core import equations

__all__ = ["RecognitionConfig", "TrackerConfig"]


@dataclass(frozen=True)
class RecognitionConfig:
    """Settings of SIFT recognition and the dynamic model (thesis §3.3–§3.5).

    Frozen and hashable. Integer fields fix array shapes or loop bounds.
    """

    #: Lowe's ratio test threshold d1/d2 (thesis §3.3: 0.8, Lowe 2004).
    ratio: float = equations.LOWE_RATIO
    #: Also require the match to be mutual (not in the thesis; off by default).
    mutual: bool = False
    #: Orientation bins over 2π: 12 ↔ 30° (§3.4).
    orientation_bins: int = equations.HOUGH_ORIENTATION_BINS
    #: Scale bin width in octaves: 1 ↔ a factor 2 (§3.4).
    scale_bin_octaves: float = equations.HOUGH_SCALE_BIN_OCTAVES
    #: Location bin width as a fraction of the max model dimension at the predicted
    #: scale (§3.4: 0.25).
    location_bin_fraction: float = equations.HOUGH_LOCATION_BIN_FRACTION
    #: Clusters with fewer votes are rejected (§3.4: 3).
    min_votes: int = equations.HOUGH_MIN_VOTES
    #: Pose clusters verified per frame, largest first (disjoint); the verified one with
    #: the most inliers wins (Lowe 2004 §7.4 verifies every cluster, not only the top).
    max_clusters: int = 3
    #: Matches that must agree with the affine to accept the pose (§3.4: 3).
    min_inliers: int = 3
    #: Affine residual bound in pixels (Lowe 2004 §7.4 uses half the Hough location bin;
    #: a fixed bound, raised by ``residual_tol_fraction``, suits small fish better).
    residual_tol_px: float = 3.0
    #: ... or this fraction of the model's larger box side, whichever is larger.
    residual_tol_fraction: float = 0.05
    #: Bound on the affine outlier-removal iterations.
    max_iter: int = 8
    #: Model capacity: the model keeps at most this many keypoints (largest response).
    model_capacity: int = 256
    #: Refresh the model only when at least this many matches verify the pose (§3.5,
    #: with a margin over ``min_inliers`` so a marginal detection cannot replace it).
    refresh_min_inliers: int = 4
    #: Largest accepted scale change of the fish between two frames (factor).
    max_scale_step: float = 1.5
    #: Largest accepted ratio of the affine's singular values (shear/stretch bound).
    max_anisotropy: float = 2.0
    #: Largest accepted centre jump while tracking, in units of the box's larger side.
    max_jump: float = 1.5
    #: Search window while tracking: the last box grown by this factor (§3.5 step 4);
    #: when lost, the whole frame is searched.
    search_window: float = 3.0
    #: Try the initial model when the current one fails (re-detection after a loss).
    keep_initial_model: bool = True
    #: Also match the initial model (the anchor) in every frame's search window, and
    #: take its pose instead of the current model's when it verifies with at least
    #: ``anchor_min_inliers`` matches: the refreshed model's pose is a product of every
    #: frame's step, so its errors add up (a random walk of the box); the anchor's
    #: does not drift. 0: the anchor only re-detects after a loss.
    anchor_min_inliers: int = 4
    #: Which keypoints of a box form the model: "ellipse" (inside the ellipse inscribed
    #: in the box: a fish's bounding box corners are background, and background
    #: keypoints in the model drag the box) or "box" (all inside the box).
    model_region: str = "ellipse"
    #: Drop keypoints that move with the background rather than with the fish (matched
    #: to the previous frame, their displacement is nearer the background's — the median
    #: displacement of keypoints outside the box — than the fish's last velocity). Static
    #: water texture inside the box otherwise drags the box behind a swimming fish.
    reject_background: bool = True
    #: ... only when the fish's velocity differs from the background's by this much
    #: (pixels per frame); below it the two cannot be told apart, and need not be.
    background_separation_px: float = 1.0
    #: ... and only when at least this many keypoints outside the box are matched.
    min_background_matches: int = 5
    #: Smallest box side in pixels (a box never collapses below it).
    min_box_px: float = 8.0
    #: Which fit moves the box: "similarity" (least squares over the verified inliers;
    #: default, steadier with few matches on one part of the fish) or "affine" (the
    #: verified affine itself, as Lowe maps the model outline).
    box_transform: str = "similarity"
    #: Gain of a single recognition without a scale prediction (:meth:`Recogniser.recognise`
    #: called on its own): the box side is the model's × s^gain for a measured model →
    #: frame scale s. 1 takes the measurement as it is. The tracking loop instead filters
    #: the log scale (a Kalman filter with a rate state, below): a gain alone lags on an
    #: approach, as the box is a product of all past steps (it takes only s^gain of a
    #: growth s).
    scale_gain: float = 0.5
    #: Scale filter's process noise: standard deviation of the change of the log-scale
    #: rate per frame (chosen: a fish doubling its image size over ~3 s changes the rate
    #: by ~0.01 per frame within a second).
    scale_rate_sd: float = 0.003
    #: Scale filter's measurement noise: the measured log scale's variance is
    #: (``keypoint_sd_px`` or the inliers' RMS residual, the larger)² over the inliers'
    #: spread Σ|x − x̄|² in the model (least squares); a few matches close together
    #: measure the scale poorly and move the box little.
    keypoint_sd_px: float = 1.5
    #: When no pose cluster's affine verifies (or it fails the reflection / anisotropy
    #: checks), verify a least-squares similarity on each cluster instead (same residual
    #: bound, same outlier removal). A fish is long and thin and its few keypoints lie
    #: near one line, so the affine's extra freedom is often unconstrained where a
    #: similarity (shift, rotation, scale: what a swimming fish mostly does) is not.
    similarity_fallback: bool = True
    #: Centre the search window on the position predicted from the fish's last velocity
    #: (and size it with the predicted scale), not on the last box.
    predict_motion: bool = True
    #: Largest scale accepted when re-detecting with the initial model after a loss (the
    #: fish may have approached or retreated by far more than one frame's step since).
    redetect_max_scale: float = 3.0
    #: Contrast stretch of each frame before SIFT: these percentiles → [0, 1] (eq. 2.3;
    #: the thesis's 5/95 clips a small bright fish in open water, so 1/99 by default;
    #: §3.6: SIFT ran on pre-processed frames). None: no stretch.
    contrast_percentiles: tuple[float, float] | None = (1.0, 99.0)

    def __post_init__(self) -> None:
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 3 or self.min_votes < 1 or self.max_clusters < 1:
            raise ValueError("min_inliers must be >= 3, min_votes >= 1 and max_clusters >= 1")
        if self.model_capacity < 3:
            raise ValueError(f"model_capacity must be >= 3, got {self.model_capacity}")
        if self.max_scale_step < 1.0 or self.max_anisotropy < 1.0 or self.search_window <= 0:
            raise ValueError("max_scale_step and max_anisotropy must be >= 1, search_window > 0")
        if self.model_region not in ("ellipse", "box"):
            raise ValueError(f"model_region must be 'ellipse' or 'box', got {self.model_region!r}")
        if self.box_transform not in ("similarity", "affine"):
            raise ValueError(f"box_transform must be 'similarity' or 'affine', got {self.box_transform!r}")
        if not 0.0 <= self.scale_gain <= 1.0:
            raise ValueError(f"scale_gain must be in [0, 1], got {self.scale_gain}")
        if not (self.scale_rate_sd >= 0 and self.keypoint_sd_px > 0):
            raise ValueError("scale_rate_sd must be >= 0 and keypoint_sd_px > 0")
        if self.redetect_max_scale < 1.0:
            raise ValueError(f"redetect_max_scale must be >= 1, got {self.redetect_max_scale}")
        if self.contrast_percentiles is not None:
            lo, hi = self.contrast_percentiles
            if not 0.0 <= lo < hi <= 100.0:
                raise ValueError(f"contrast_percentiles must satisfy 0 <= lo < hi <= 100, got {self.contrast_percentiles}")



@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`fishtrack.SiftTracker` around the recognition step: where to look,
    the camera's motion, the appearance model, when the fish counts as lost.

    Frozen and hashable. Sizes are in pixels of the frame unless named otherwise; the
    defaults are chosen for fish 20–400 px long in 320×240 … 1920×1080 video, not for
    one clip.
    """

    # ---- where to look (keypoints where the fish is)
    #: Search window side = this × the box's larger side (plus the prediction's
    #: uncertainty, below): a fish moves well under one body length per frame.
    window_factor: float = 2.5
    #: ... plus this many standard deviations of the predicted position on each side.
    window_sigmas: float = 3.0
    #: Window crops are squares of one of these sides (fixed shapes: the detector compiles
    #: once per side); a window larger than the largest is downsampled to it.
    window_sides: tuple[int, ...] = (96, 128, 192, 256, 384, 512)
    #: Keypoint capacity of a window crop per 1000 pixels of crop area: full density on
    #: natural scenes (OpenCV's uncapped SIFT finds 3–5 per 1000 px² on the real aquarium
    #: rock; dense synthetic clutter reaches ~12 and needs 16 for the window to keep every
    #: keypoint). On the real clip 16 let more rock keypoints into the recognition and did
    #: worse on one track (0.52 vs 0.77 centre-inside), so 8.
    window_keypoints_per_kpx: float = 8.0
    #: While the fish is followed, SIFT runs on every this-many-th frame only (the costly
    #: step: ~60 % of a frame's time at 640×360); the frames between are measured by the
    #: figure motion and the template, and fall back to SIFT at once when those fail. 1:
    #: SIFT on every frame. 3 by default: on the real clip's five tracks (the clip the
    #: defaults were tuned on) it kept the fish as well as 1 or better (centre inside
    #: 0.66/0.98/0.99/1.00/0.39 against 0.45/0.53/0.99/0.76/0.33) and ran 1.8–3× as many
    #: updates per CPU-second (0.7× on track 2, whose 80 lost frames it searches whole;
    #: README, "Following a fish in real video").
    keypoint_interval: int = 3
    #: Identity among similar fish: only keypoint pose clusters whose model centre maps
    #: inside the prediction's gate (the larger of ``window_sigmas`` sd and half the box)
    #: compete for the pose (False: the cluster with the most verified inliers anywhere in
    #: the window, then rejected if outside the gate — a similar fish crossing, matched by
    #: more keypoints, then left the fish to the weaker figure/template measurements).
    gate_pose_clusters: bool = True
    #: Scale following: the reported box (and so the refreshed model's box) takes the
    #: size filter's width, each pose's scale weighed by its variance; frames measured by
    #: figure motion give no size measurement. False: the box is each frame's raw
    #: measured size (on the real clip it ratcheted up to 3–4× the fish: each pose's
    #: scale against the last refreshed model came out 1.02–1.4 with 3–7 inliers).
    box_size_from_filter: bool = True
    #: ... and on a frame that measures no size (figure motion; the template where
    #: ``appearance_measures_size`` is off) the box keeps its width: the size filter's
    #: rate is not extrapolated through it (round 15: real track 4 with the figure modes,
    #: a rate of −0.005…−0.024 a frame set by 3–5-inlier poses ran on through 10–15
    #: figure frames between them, 39 → 13 px in 50 frames, and the tiny box lost the
    #: fish; round 13 saw track 2's box fall to a tenth of the fish the same way). The
    #: rate is kept for the next measured frame. Tried alone on the tuning set (round 15):
    #: track 5 0.39 → 0.46, ``aquarium_pan`` seed 0 0.28 → 0.45, but real track 1 0.81 →
    #: 0.47, and an approaching fish's box then grows on keypoint frames only
    #: (``seagrass_approach`` IoU 0.44 → 0.13 in the judged combination): off.
    size_rate_hold: bool = False
    #: ... and each pose's size measurement is the median of its inliers' SIFT scale
    #: ratios (σ in the frame / σ in the model) instead of the least-squares similarity's
    #: scale, which mismatches spread over the search window bias above 1.
    scale_from_keypoint_sizes: bool = True
    #: ... and whether a frame measured by the template alone measures the size (False: the
    #: template is refreshed from each reported box and its best scale came out below 1
    #: frame after frame, so the box shrank with it (real track 4 with the models' ground
    #: pruning on: 34 → 6 px in 100 frames of a 45–100 px fish, then lost); True: the
    #: template's scale feeds the size filter (the default: tried and judged with
    #: ``figure_gate_sigmas=3``, not taken, see there).
    appearance_measures_size: bool = True
    #: Whole-frame search (re-acquisition): the frame is cut into square tiles of this
    #: side, detected in one batched call, each with its own budget (a per-region budget:
    #: no region of the frame can starve the others).
    tile_side: int = 256
    #: ... keypoints per tile.
    tile_capacity: int = 384
    #: With OpenCV's detector (``detector="opencv"``): the whole frame's keypoints from
    #: **one** SIFT call on the frame (its edges replicated by the tiles' margin, as the
    #: tiles see them) instead of one call per tile, each tile's budget then applied to the
    #: keypoints inside it (its ``tile_capacity`` strongest, of which those in its core are
    #: kept): the same shapes and budget, ~1.8× less CPU per search (no tile overlap, no
    #: per-tile pyramid), keypoints equal to the tiles' away from the tiles' inner edges
    #: but not bit for bit (a tile's pyramid sees its crop's edge; a large-scale keypoint's
    #: octave sampling need not align). Only the keypoints some tile keeps are described.
    #: Judged in docs/tracking.md ("Round 16"): real tracks 1–5 and the presets' seeds 1–2
    #: scored as with the tiles to the last digit, the same re-acquisition frames; one
    #: detection alone 1.31–1.35× cheaper (172–174 against 226–235 CPU-ms at load 13–16),
    #: but the tracker's whole runs on the lost real clip and track 5 were not cheaper at
    #: load 11–22 nor at 1–4 (in-process A B A B: 0.95×, 1.04×), so it stays **off** (an option for the
    #: idle rerun to decide). Ignored by the compiled detectors.
    whole_frame_single_call: bool = False

    # ---- the camera's motion (figure and ground)
    #: Camera motion is estimated on frames scaled to this width (speed; the homography
    #: is scaled back to full resolution).
    camera_width: int = 480
    #: Corners tracked for the camera motion (Shi–Tomasi + pyramidal Lucas–Kanade).
    camera_corners: int = 400
    #: RANSAC reprojection bound for the homography, pixels of the scaled frame.
    camera_ransac_px: float = 1.5
    #: Fewer inlier corners than this: the camera's motion is unknown (identity used).
    camera_min_inliers: int = 20
    #: Background margin around the fish's box excluded from the camera fit, as a fraction
    #: of the box side (the fish's own edge must not vote for the camera).
    camera_exclude_margin: float = 0.25
    #: A keypoint or tracked point whose frame-to-frame displacement lies within this many
    #: pixels of the camera's (the homography's) moves with the background: not the fish.
    #: Lucas–Kanade and the homography are good to a few tenths of a pixel; a fish drifting
    #: slowly past the rock moves ~1 px/frame relative to it, so the bound must lie below.
    ground_px: float = 0.75
    #: Figure and ground of the *model* (``model_ground_*`` below). Off by default: on the
    #: real clip (the judge this round) it kept tracks 1–3 and 5 (0.67 / 1.00 / 0.99 /
    #: 0.39 centre inside against 0.66 / 0.98 / 0.99 / 0.39; track 2 said lost in 0.96 of
    #: its out-of-view frames against 1.00) but lost track 4 from frame 185 (0.55 against
    #: 1.00), and on the presets' tuning seed 0 it did worse (aquarium_pan 0.23 vs 0.28,
    #: seagrass_approach 0.86 vs 1.00), so it is not taken (README, "Following a fish in
    #: real video"); True turns it on.
    prune_ground_model: bool = False
    #: Figure and ground of the *model*: once the fish has moved away from where a
    #: model's keypoints were taken (its predicted centre this far from the model box's
    #: centre carried by the camera's motion, fraction of the box side), model keypoints
    #: that match a frame keypoint where the camera's motion alone would carry them are
    #: background (the box a user draws is mostly rock) and leave the model for good. 0:
    #: at once, whatever the prediction. (On the synthetic presets, seed 0, the static rock of the first box
    #: recognised at its old place took the track in 66 of 119 frames of
    #: aquarium_crossing.) A quarter side: far above the box centre's own wander.
    model_ground_min_motion: float = 0.25
    #: ... "where the camera alone would carry them": within this many pixels (the camera
    #: homography chained over the frames since the model was taken errs more than one
    #: step's ``ground_px``).
    model_ground_px: float = 2.0
    #: Figure and ground of each *pose* (on by default): a verified pose (of the anchor,
    #: the refreshed model, or a re-acquisition) at least half of whose inliers lie within
    #: ``model_ground_px`` of where the camera's motion alone carries their model
    #: keypoints, while the fish's predicted centre lies at least
    #: ``model_ground_min_motion`` of the box side from the model box's camera-carried
    #: centre, is the rock the model's box held, not the fish: it is not taken. Unlike
    #: ``prune_ground_model`` no keypoint leaves a model (pruned models of 3–5 keypoints
    #: measured the scale from 3 inliers, and the box shrank from 34 to 6 px on real track
    #: 4, which then drifted off at frame 268). On the presets' tuning seed 0 the anchor's
    #: rock took ``aquarium_crossing`` at frame 16 and kept it to the end; with this on it
    #: is rejected there, but the refreshed model had already taken the rock where the
    #: box lagged the fish, so the score stays 0.13. Off by default: tried, it keeps real
    #: track 4 (1.00) but is worse on the tuning seed (``aquarium_pan`` 0.28 → 0.23 centre
    #: inside and lost said 0.44 → 0.00; ``seagrass_approach`` 1.00 → 0.87; the other two
    #: unchanged) (docs/tracking.md). Round 13 (``model_ground_min_motion=0``, bench label
    #: ``sift_cv_k3_ground0``: the rock is rejected whatever the prediction; on seed 0 the
    #: anchor's rock had snapped the box back to the start on keypoint frames, so the
    #: prediction never left it): judged, lost said 1.00 on every preset with out-of-view
    #: frames (seeds 1, 2; was 0.00–0.50), real track 1 0.66 → 0.88, but real track 4
    #: 1.00 → 0.84, and on fresh seeds 3, 4 ``seagrass_approach`` 1.00 → 0.64 / 0.86 (a slow
    #: fish keeps its keypoints where the camera carries them): not taken.
    reject_ground_poses: bool = False
    #: Appearance figure mask: a template pixel is "moving" (the fish) where the frame
    #: differs from the camera-warped previous frame by more than 3× the box corners'
    #: median difference (the background's noise and warp error) and at least this much
    #: (gray levels in [0, 1]: sensor noise of 8-bit video is ~0.01).
    figure_min_difference: float = 0.03
    #: EMA rate of the figure weight per frame (a few frames of motion make it figure).
    figure_rate: float = 0.2

    #: Corners followed inside the fish's box for the figure motion (Lucas–Kanade).
    figure_points: int = 200
    #: Figure points needed to measure the fish's motion from them.
    figure_min_points: int = 4
    #: Figure points agree with the fish's predicted own motion within this fraction of
    #: its box side (a crossing fish, moving otherwise, is left out).
    figure_agree_fraction: float = 0.1
    #: The fish's figure points by the modes of their own motion
    #: (:mod:`fishtrack.tracking.figure_modes`): mean shift with this kernel radius, pixels;
    #: the supported mode at least ``figure_mode_moving_px`` from zero (the rock corners
    #: dragged at the fish's outline and blur stay near zero) nearest the predicted own
    #: motion is the fish. 0: the points within ``figure_agree_fraction`` of the
    #: prediction (their median lagged the presets' fish by half its motion a frame).
    #: Judged at 1.5 (round 13, docs/tracking.md): real track 1 0.66 → 0.98, but track 5
    #: 0.39 → 0.14 (a slowing fish sits in the near-zero cloud) and ``seagrass_approach``
    #: seed 1 1.00 → 0.62: off.
    figure_mode_radius_px: float = 0.0
    #: ... "clearly unlike the background": a mode this far from zero, pixels a frame.
    figure_mode_moving_px: float = 3.0
    #: With ``figure_mode_radius_px``: among the modes within ``figure_mode_moving_px`` of
    #: the own motion chosen on the last figure frame, the most supported is the fish,
    #: moving or not; the moving-mode rule only where there is none (the start, after a loss)
    #: (:func:`fishtrack.tracking.figure_modes.choose_own_motion_mode`; round 15: the
    #: moving-mode rule took a fish crossing real track 5's slowing target); the continuing
    #: mode gives way where the rule's choice holds more points. Judged with
    #: ``reject_ground_poses``, ``model_ground_min_motion=0`` and ``size_rate_hold``
    #: (bench label ``sift_cv_k3_mcg2_hold``, docs/tracking.md "Round 15"): lost said 1.00 on
    #: the presets' pan and crossing, track 5 0.39 → 0.50, track 1 0.81 → 0.85, but real
    #: track 4 1.00 → 0.54 and ``handheld_shake`` seed 2 0.26 → 0.09: off.
    figure_mode_continuity: bool = False
    #: A figure measurement's centre refined by the masked template within this fraction
    #: of the box side around it (taken where the template correlates better there than at
    #: the figure motion's own box): the figure points' drift does not accumulate. 0: off.
    #: Tried at 0.25 on seed 0 only (round 13): ``aquarium_pan`` 0.28 → 0.50 but
    #: ``aquarium_crossing`` 0.13 → 0.06, ``handheld_shake`` 0.19 → 0.16: not judged, off.
    figure_template_refine: float = 0.0
    #: Each figure measurement pulls the box centre this far towards the figure points'
    #: centroid (re-centres a box that lags behind the moving fish).
    figure_centroid_pull: float = 0.3
    #: The background's own error sets the figure bound: corners in the ring around the
    #: box are followed too, and a point in the box counts as figure only where its motion
    #: relative to the camera exceeds this many times the ring's 75th-percentile residual
    #: (and ``ground_px``). Meant for strong shake and motion blur, where the background's
    #: residual against the homography could pass 0.75 px and make rock "figure" (on
    #: ``handheld_shake`` seed 0 the figure motion moved the box right and up from frame 1
    #: while the fish swam left and down); where the ring's residual is small the bound
    #: stays ``ground_px``. Off (0) by default: tried, on the presets' seed 0 it left
    #: ``handheld_shake`` as it was (0.19 centre inside: its ring residual stayed below
    #: the bound there) and on real track 4 it lost the fish (1.00 → 0.58, run with the
    #: innovation gate and ground poses on, which without it kept 1.00): where the box
    #: is smaller than the fish (34 px on a 45–100 px fish) the ring holds the fish itself,
    #: and the bound rose above its motion.
    figure_ground_factor: float = 0.0
    #: Corners followed in that ring (a fraction of ``figure_points``' cost).
    figure_ring_points: int = 60
    #: A figure measurement is taken only within this many standard deviations of the
    #: prediction (its innovation against the filter's position sd and the measurement's),
    #: a tighter gate than the keypoint poses' (their own verification stands behind
    #: them); inf (the default): only the poses' gate. Tried at 3 with
    #: ``appearance_measures_size=False`` and judged (2026-12-21, docs/tracking.md): real
    #: track 1 0.66 → 0.68, tracks 2–4 kept, but track 5 said lost in 0.10 of its
    #: out-of-view frames (0.14 before), ``seagrass_approach`` seed 1 0.93 (1.00) and
    #: ``aquarium_pan`` seed 2 0.13 / 0.03 (0.15 / 0.13): not taken.
    figure_gate_sigmas: float = float("inf")

    # ---- the fish's own motion (filter in the camera-compensated frame)
    #: Process noise of the fish's own velocity per frame, as a fraction of its box side
    #: (a fish turning round at 1 length/s over ~5 frames at 30 frames/s changes its
    #: velocity by ~1 % of its length per frame; twice that for the camera fit's error).
    velocity_noise_fraction: float = 0.02
    #: Initial sd of the fish's own velocity, fraction of its box side per frame (1.5
    #: lengths/s at 30 frames/s: a fast fish; the first frames' window covers it).
    initial_velocity_fraction: float = 0.05
    #: Measurement noise of the position, as a fraction of the box side (box centres of a
    #: swimming, bending fish wander by a few % of its length).
    position_noise_fraction: float = 0.05

    # ---- the appearance model (dense, for fish too small or smooth for SIFT alone)
    #: The template is kept at this many pixels on its larger side (matched resized to the
    #: current box).
    template_side: int = 48
    #: Template refresh rate on confident frames (a slow blend: a crossing fish or the
    #: background cannot take it over in a few frames).
    template_rate: float = 0.1
    #: Correlation (zero-mean NCC) that counts as "the fish's appearance is here".
    appearance_min_ncc: float = 0.55
    #: Correlation at which the appearance alone gives full confidence.
    appearance_full_ncc: float = 0.85
    #: Weight of the motion prior on the correlation map: score = NCC − this × (distance
    #: to the prediction / its standard deviation)² / 2 (a similar fish elsewhere in the
    #: window must correlate clearly better to win).
    prior_weight: float = 0.02
    #: A box with fewer keypoints than ``min_model_keypoints`` still makes a model when its
    #: gray standard deviation is at least this (the appearance model alone); below it
    #: :meth:`init` raises.
    min_template_sd: float = 0.02
    #: Fewer keypoints than this in the box: the keypoint model alone cannot recognise the
    #: fish (a similarity needs 3 matches).
    min_model_keypoints: int = 3

    # ---- confidence and lost
    #: Verified keypoint inliers giving confidence 1 − e^(−n / this) from keypoints.
    inlier_confidence_scale: float = 4.0
    #: Confidence below this: the fish is lost (``update`` says ``ok`` False).
    lost_confidence: float = 0.35
    #: A frame without a measurement is reported lost at once (never a guessed box), and
    #: the reported confidence decays by this factor per frame while it stays lost.
    coast_decay: float = 0.7
    #: After a loss, the window around the prediction (camera + own motion) is still
    #: searched for this many frames (a brief occlusion, a crossing fish, a missed frame)
    #: before only the whole-frame search is left.
    local_search_frames: int = 8
    #: Predicted box centre this far outside the frame (fraction of the box side): lost.
    outside_margin: float = 0.0
    #: While lost, the whole frame is searched every this many frames (speed).
    reacquire_every: int = 2
    #: Re-acquisition needs the last good keypoint model verified with this many inliers ...
    reacquire_min_inliers: int = 5
    #: ... and the appearance correlation at least this at the found box.
    reacquire_min_ncc: float = 0.5
    #: Without a verified keypoint pose, the template searched over the whole frame
    #: re-acquires the fish where it correlates at least this (> 1: never) ...
    reacquire_template_ncc: float = 0.8
    #: ... and by at least this more than the best correlation one box away from it
    #: (another similar fish must not take the track).
    reacquire_template_margin: float = 0.1
    #: "Still on the fish" (issue 11, round 15; ``fishtrack.tracking.identity``). A keypoint
    #: pose is taken as the fish only where the template correlates at least this at the
    #: pose's box (0: off, any verified pose is taken). On the tuning runs (real track 5,
    #: the presets' seed 0) poses on the rock the first box held (the camera carries their
    #: inliers) correlated 0.11–0.35 (10th–90th percentile), poses on the fish 0.42–0.90:
    #: 0.4 refused 178 of 188 off-fish poses and 1 of 25 on-fish ones — but against the
    #: template as it was at the last verified state, which on ``aquarium_pan`` seed 0 was
    #: the first box's, mostly rock, the rock's poses agreed (lost said 0.44 → 0.00) and
    #: ``seagrass_approach`` seed 0 fell 1.00 → 0.85: not judged (docs/tracking.md, "Round 15").
    pose_min_ncc: float = 0.0
    #: ... and the fish is lost once this many updates have passed without a keypoint pose
    #: that passed that test (or the init / a keypoint re-acquisition): figure motion and
    #: the template alone follow whatever moves, and a similar fish crossing takes them
    #: along (real track 5: from frame ~121 another fish, followed by figure motion for the
    #: 136 out-of-view frames at confidence 1). Then the template goes back to what it was
    #: at the last verified state for the re-acquisition. 45 (1.5 s at 30 Hz) by default
    #: since round 15, with ``pose_budget_moving`` and ``pose_budget_template_ncc`` 0.8:
    #: judged on real tracks 1–5 and the presets' seeds 1–2 (docs/tracking.md, "Round 15"),
    #: lost said 0.14 → 0.95 on track 5, 0.50 → 1.00, 0.24 → 1.00, 0.00 → 0.43 on three
    #: presets, no centre-inside figure lower by more than 0.016. 0: off (main's tracker).
    pose_budget_frames: int = 45
    #: ... and a pose verifies only where fewer than half of its inliers stayed within
    #: ``model_ground_px`` of where the camera alone carries their model keypoints (the
    #: rock the first box held takes the poses on the presets: 181 of 188 off-fish poses
    #: on the tuning runs were such; but so were 19 of 25 on-fish ones, mostly the slow
    #: ``seagrass_approach`` fish's). Such poses are still measurements.
    pose_budget_moving: bool = True
    #: ... and a frame also verifies where the template as it was at the last verified
    #: state correlates at least this at the measured box (> 1: never). Without it real
    #: track 2's 19-px fish, whose few keypoints rarely verify, was lost after 45 updates
    #: and its centre-inside fell 0.98 → 0.70 (the rule was added after that was seen, so
    #: track 2's 0.96 with it is a second look). 0.8 = ``reacquire_template_ncc``.
    pose_budget_template_ncc: float = 0.8
    #: Between keypoint frames (``keypoint_interval``), a figure-motion measurement whose
    #: figure points' own motion (90th percentile, against the camera) exceeds this
    #: fraction of the box side makes the frame a keypoint frame: the agreeing points'
    #: median lags a fast fish (a 30 px/frame fish of 80 px: the box left it on the 2nd
    #: frame). inf: off.
    figure_fast_fraction: float = float("inf")

    # ---- fixed shapes (speed only: no setting here changes a result)
    #: The recognition step's frame keypoints are padded (``valid`` False) up to the
    #: window capacity of the first of these sides that holds them (96…256 → 256's 544,
    #: 384 and 512 → 512's 2112): a compiled backend then meets two window shapes, not
    #: six, and the whole frame's tiles a third. Larger buckets cost matching time on the
    #: padding (a 96-px window's 96 keypoints matched as 544: ~2 ms more a frame here).
    keypoint_bucket_sides: tuple[int, ...] = (256, 512)
    #: :meth:`SiftTracker.init` compiles every shape the tracker can meet (the detector's
    #: window sides and tiles, the recognition step's model × frame capacities) once per
    #: process, so no later update compiles (each compile took 1–9 CPU-s on this CPU).
    #: False: each shape compiles on the first frame that needs it.
    precompile_shapes: bool = True
    #: With ``precompile_shapes``, also compile the JAX SIFT detector (``detector=None``) for
    #: all six window sides and the whole frame's tiles in ``init``. Off: each of those costs
    #: ~20 CPU-s to compile (158 CPU-s for the 19 programs at 640×360, against 17 for the pose
    #: programs alone) and a clip meets only a few of them, so a first run would pay minutes
    #: for shapes it never uses; they compile on first need (the command line's persistent
    #: cache keeps them for the next run). True for live use, where no frame may stall.
    precompile_detector: bool = False
    # ---- the lost state's search schedule (speed)
    #: Once the fish has been lost for more than this many frames (1 s at 30 Hz), the
    #: whole frame is searched only every ``reacquire_slow_every`` frames instead of every
    #: ``reacquire_every``: a fish out of view for seconds need not be looked for at full
    #: rate, and each whole-frame search is costly (SIFT over every tile, two recognitions,
    #: the template over the frame: 0.84 CPU-s for a 19-px fish, whose template search
    #: runs on the frame upscaled 2.5×). On real track 2 the lost frames were 82 % of the
    #: CPU time. Judged 2026-12-21 (chosen before, not tuned): the five real tracks and the
    #: presets' seeds 1 and 2 scored as without it to the last digit (docs/tracking.md,
    #: "Speed"); track 2 ran 6.6 → 10.7 steady updates per CPU-s (same sitting, load ~10),
    #: its per-frame outputs unchanged. 0: never slower.
    reacquire_slow_after: int = 30
    #: ... the whole-frame search's period then, frames (5 searches a second at 30 Hz).
    reacquire_slow_every: int = 6
    #: ... and once lost for more than this many frames (0: never), every
    #: ``reacquire_slower_every`` frames (a back-off for a fish gone for long; round 16,
    #: off by default: judged in docs/tracking.md, "Round 16").
    reacquire_slower_after: int = 0
    #: ... the whole-frame search's period then, frames.
    reacquire_slower_every: int = 12

    # ---- the moving-blob measurement (fishtrack.tracking.motion_blob; off by default)
    #: Measure the fish as the blob that moves unlike the background: the frame against a
    #: running background carried by the camera's homography, thresholded above the
    #: background's own residual, labelled; the chosen blob's box gives the position *and
    #: the shape* (a turning fish), its mask the keypoints the model is refreshed from.
    motion_blob: bool = False
    #: Per-frame blend of the current frame into the compensated background where the
    #: frame changed since the last one (something moved there): 0 keeps the background
    #: as it was, so a passing fish leaves no wake (0.25 tried on seed 0: a wake of ~10
    #: frames joined the fish's blob). Where the frame did not change the background takes
    #: it at once (rock, light, a fish's wake) ...
    blob_background_rate: float = 0.0
    #: ... except on the chosen blob's mask (the fish): not at all, until a pixel has been
    #: the fish's this many frames in a row (a fish that stays ~0.7 s at 30 frames/s is
    #: absorbed; a slow blend there instead left a wake as long as the fish).
    blob_fish_frames: int = 20
    #: Gaussian blur (px) of frame and background before differencing (rendering and
    #: interpolation noise; the homography's sub-pixel error).
    blob_blur_sigma: float = 1.0
    #: The residual is the frame's distance outside the background's min/max over a
    #: (2r+1)² neighbourhood: a homography off by up to r px leaves no residual on edges.
    blob_tolerance_px: int = 1
    #: Threshold = this × the residual's robust sd (1.4826 MAD) over the frame's
    #: background ...
    blob_noise_sigmas: float = 4.0
    #: ... and never below this (gray levels in [0, 1]: a clean still scene has no blob).
    blob_min_residual: float = 0.02
    #: Closing kernel side as a fraction of the box side (a smooth fish's body gives
    #: residual on its edges and texture: the pieces are joined into one blob). 0.3 joins
    #: a slow smooth fish's open outline (the turning ellipse of
    #: tests/test_tracking_motion_blob.py, seed 0 of the presets) and is part of the
    #: round-12 settings (docs/tracking.md), judged worse on real tracks 1, 2, 3, 5: 0.1 kept.
    blob_close_fraction: float = 0.1
    #: Blobs kept per frame in the search window (fixed capacity, largest first).
    blob_capacity: int = 16
    #: Blobs are labelled in a window of this × the predicted box side plus the gate.
    blob_window_factor: float = 2.0
    #: A blob's area must be within [1/this, this] × the expected area (the running area
    #: of the blobs taken; at first ``blob_initial_fill`` × the box's area) ...
    blob_area_ratio: float = 3.0
    #: ... at first: a fish fills about half of its axis-aligned box.
    blob_initial_fill: float = 0.5
    #: Rate the expected blob area follows the blobs taken.
    blob_area_rate: float = 0.2
    #: A blob whose box side exceeds this × the predicted box's larger side is two fish
    #: merged (or fish and wake): ambiguous, no blob measurement (keypoints take over).
    blob_max_side_factor: float = 1.6
    #: A blob's box may change its side by at most this factor from the current box per
    #: frame (a turning fish: 40×107 → 104×44 in 20 frames is ≤ 1.05 per frame; a wake
    #: or a half-absorbed body jumps more).
    blob_max_side_step: float = 1.25
    #: A blob's box must overlap the predicted box (the current size at the prediction)
    #: by at least this IoU: a turning fish's box overlaps its last one by ~0.8 frame to
    #: frame; a blob that is part fish, part another fish or its wake, by less.
    blob_min_iou: float = 0.5
    #: A blob's pixels are taken only inside the predicted box grown by this factor (its
    #: box may grow by this much per frame, a turning fish's needs ≤ 1.05; the part of a
    #: crossing fish or a wake joined to it outside that box is left out).
    blob_clip_factor: float = 1.3
    #: Confidence of a frame measured by a blob (the template's, when higher, stands).
    blob_confidence: float = 0.8
    #: Rate (in log) the box's width and aspect follow the blob's (1: at once; 0.5 tried on
    #: seed 0, no better).
    blob_shape_rate: float = 1.0
    #: Weight of the template correlation in the blob choice (score = squared distance to
    #: the prediction / gate² + squared log-area error / 2 − this × NCC).
    blob_appearance_weight: float = 0.5
    #: On a frame followed without a chosen blob (the start, a merge, a blob refused), the
    #: ellipse inscribed in the tracker's box stands for the fish's mask (kept out of the
    #: background as a chosen blob's is): the first background is the first frame, fish
    #: included, and a slow fish's unchanged interior was otherwise taken into it at once
    #: (it never showed as a blob of its size); after a refused blob, the same (seed 0 of
    #: ``aquarium_crossing``: the target's interior was gone from the residual a frame later).
    #: Off by default: the round-12 settings with it were judged worse on the real tracks.
    blob_protect_box: bool = False
    #: Where the background is not known (the box drawn at init: the fish is there; a pixel
    #: taken into the background while it differed from it: a still fish), a pixel
    #: unchanged over this many frames (and since the last) is taken even on the fish's
    #: mask: the rock a fish uncovered, a ghost that otherwise joined the blob and kept
    #: itself in it; a moving fish's textured interior changes over them and stays out.
    #: 0: no such test (the default, as before; 3 in the round-12 settings).
    blob_stable_lag: int = 0
    #: While the target's blob is merged with another moving thing (a similar fish crossing),
    #: coast on the camera-compensated motion filter for at most this many frames (1 s at
    #: 30 Hz: two fish of a body length crossing at a body length a second) instead of
    #: handing the box to the keypoints / figure motion / template, which drifted onto the
    #: other fish; 0: hand over at once (the default, as before; 30 in the round-12 settings).
    blob_merge_coast_frames: int = 0
    #: Fill what a blob's outline encloses (a fish is solid: a slow or smooth fish's
    #: interior changes little frame to frame and shows as a ring of residual). Off by
    #: default (as before; on in the round-12 settings).
    blob_fill_holes: bool = False
    #: A blob under the prediction with more than this × the area of the last blob taken
    #: is a merge too (a second fish joins at once: 1.4–2×; a turning fish or the start-up
    #: blob grows by less a frame; 1.6 let the crossing of the two-fish scene of
    #: tests/test_tracking_motion_blob.py through; 1.4 in the round-12 settings); math.inf:
    #: the side test alone (the default, as before).
    blob_merge_area_ratio: float = math.inf

    # ---- the whole-frame template search's budget (speed; appearance.distinct_match)
    #: "full": the template matched over the whole frame at the template's resolution
    #: (the frame scaled by template side / box side: 2.5× to 1600×900 for a 19-px box,
    #: 0.84 CPU-s a search); "coarse_to_fine": for a box smaller than the template, first
    #: at the frame's own resolution (the template scaled down to the box), then the best
    #: peaks refined at the template's resolution (0.07 against 1.6 CPU-s a search for a
    #: 10-px box on the real clip). Its outputs can differ from "full"'s by a pixel or
    #: 0.01 of correlation; judged 2026-12-21 (chosen before, not tuned): every score of
    #: the five real tracks and the presets' seeds 1, 2 equals "full"'s (docs/tracking.md,
    #: "Speed"), so it is the default.
    template_search: str = "coarse_to_fine"
    #: Coarse peaks refined (each at least a box plus twice the refinement's reach from the
    #: others): the best and the runner-up one box away come from them; the presets cross
    #: at most 5 similar fish, so 8 leaves room for the background's best blobs.
    template_coarse_peaks: int = 8
    #: Reach of a coarse peak's refinement, fraction of the box side: the coarse map's
    #: pixel is a frame pixel, and a coarse and a fine peak of the same fish lie within a
    #: pixel or two of each other (0.25 of a 19-px box: ±4.75 px).
    template_refine_fraction: float = 0.25
    #: The search window's margin around the fish (both sides together, before the
    #: prediction's uncertainty) is at most this many pixels for a box side of at least
    #: ``window_max_margin_from_side``: side = min(``window_factor`` × box side, box side +
    #: this) + the uncertainty's reach. A fish moves a smaller fraction of its length per
    #: frame the larger it looks, so a 200-px fish needs no 500-px window (SIFT's cost grows
    #: with the window's area: real track 1, boxes 131–222 px, spent 44 % of its time in
    #: SIFT on 384–512-px windows). inf: ``window_factor`` alone. Unlike downsampling the
    #: window, the fish keeps its pixels. Round 13 judged 96 for every box (real track 1
    #: 0.70 → 0.95 centre inside, but track 4 1.00 → 0.75: its 45–90-px fish lost); round 14
    #: (default since): 96 from a 128-px box on, judged on real tracks 1–5 and the presets'
    #: seeds 1–2 (``tracker_budget.json``, ``sift_cv_margin96_from128``): track 1 0.66 →
    #: 0.81 (IoU 0.20 → 0.22; its first loss at update 120, not 129), ``aquarium_pan`` seed
    #: 2's lost said 0.13 → 0.18, every other centre-inside, lost-said and IoU figure equal
    #: to the last digit; track 1 ≈ 1.6× fewer CPU-s (docs/tracking.md, "Speed").
    window_max_margin: float = 96.0
    #: ``window_max_margin`` applies only to a box side of at least this many pixels (0:
    #: every box): the big fish whose 384–512-px windows cost the most (track 1's
    #: 131–222 px) capped, a small one's window (track 4's 45–90 px fish, whose loss the
    #: cap for every box caused) left as ``window_factor`` makes it. Chosen before the
    #: judging run (round 13's proposal), not tuned.
    window_max_margin_from_side: float = 128.0
    #: The windowed template search (``AppearanceModel.match``) at every scale within its
    #: window. False (default): main's search, whose second and third scales (of three)
    #: reach from the window's left edge to the frame's right edge (the window's width was
    #: overwritten by the frame's in its loop): more work and a match possibly outside the
    #: window, but judged 2026-12-21 (docs/tracking.md, "Speed") the fix lowered real track
    #: 3 from 0.99 to 0.96 centre inside (tracks 1 0.66 → 0.70, 5's lost said 0.14 → 0.18),
    #: so it stays an option. The whole-frame search is the same either way.
    template_window_exact: bool = False

    # ---- the box's extent (``fishtrack.tracking.box_extent``): size and shape follow the fish
    #: The reported box's size and shape from the figure's extent around the tracker's
    #: centre (:class:`fishtrack.tracking.box_extent.BoxExtent`: the spread of what moves
    #: unlike the camera, filtered in log width and height with a bounded step); the
    #: tracker's own box (search windows, models, template, size filter) is left as it is,
    #: so where the fish is followed — ok, state, every box's centre — is unchanged, bit for
    #: bit. True (round 13): judged 2026-12-21 on real tracks 1, 2, 5 and the presets' seeds
    #: 1 and 2, mean IoU higher on 9 of the 11 (track 2 0.07 → 0.26, seagrass_approach 0.36
    #: → 0.44 and 0.34 → 0.43), the same on aquarium_pan seed 1, lower on real track 1
    #: (0.31 → 0.20: the trunk's parallax moves unlike the camera and widens the extent);
    #: docs/tracking.md, "The box's extent".
    #: False: the reported box is the tracker's own (the size filter's width, the ``init``
    #: box's aspect).
    box_extent: bool = True
    #: How the likelihood map gives the extent: "projection" (its column and row profiles
    #: around the centre, each less its ground level, cut at a fraction of the peak) or
    #: "component" (the thresholded, closed map's connected component under the centre).
    box_extent_method: str = "spread"
    #: ("spread") figure weight over this many frames (relative to each frame's centre) ...
    box_extent_frames: int = 3
    #: ... the window moved to the weight's mean this many times (0: at the tracker's centre;
    #: 2 and 4 tried on the tuning set: seagrass_approach seed 0 IoU 0.50 → 0.34 / 0.32, the
    #: window walking onto the waving grass; tracks 3, 4 0.53 → 0.52 / 0.51) ...
    box_extent_iterations: int = 0
    #: A frame without an extent measurement changes the extent by the tracker's own box's
    #: relative size change (the pose's scale: a fish swimming straight at the camera moves
    #: little sideways and leaves too little weight).
    box_extent_follow_tracker: bool = True
    #: ... and (> 0) a measurement refused when its quantiles lie within this fraction of the
    #: window's half-sides from its edge (what moves runs on past the fish; 0: off) ...
    box_extent_edge_fraction: float = 0.0
    #: ... pixels of weight above this ...
    box_extent_min_weight: float = 0.25
    #: ... and no measurement below this mean weight per pixel of the extent per frame.
    box_extent_min_mass: float = 0.003
    #: What marks the fish's pixels: "colour" (the figure/ground colour likelihood),
    #: "motion" (the camera-compensated difference to the last frame, ``region_motion``) or
    #: "both" (the colour likelihood where the motion, dilated, is).
    box_extent_cue: str = "motion"
    #: The motion map (``region_motion``): the previous frame's min/max over this radius ...
    box_extent_motion_tolerance_px: int = 1
    #: ... both frames blurred by this sigma, pixels ...
    box_extent_motion_sigma: float = 1.0
    #: ... and a noise floor of at least this (gray levels in [0, 1]).
    box_extent_motion_floor: float = 0.02
    #: ("projection") the run around the centre above this fraction of the profile's peak ...
    box_extent_profile_fraction: float = 0.35
    #: ... the ground's level the profile's quantile ...
    box_extent_ground_quantile: float = 0.1
    #: ... and no figure where the peak rises less than this above the ground.
    box_extent_min_contrast: float = 0.1
    #: Levels per colour channel of the figure/ground histograms (gray frames: 8 × this).
    box_extent_bins: int = 8
    #: The ``init`` background histogram is taken in a square of this × the box's larger
    #: side, outside the box.
    box_extent_ring: float = 2.5
    #: Each frame's region: a square of this × the larger of the extent's and the tracker's
    #: box sides around the tracker's centre.
    box_extent_region: float = 2.0
    #: The likelihood map is box-blurred over this fraction of the extent's larger side...
    box_extent_blur: float = 0.1
    #: ... thresholded at this p(fish | colour) ...
    box_extent_threshold: float = 0.5
    #: ... and closed with an ellipse of this fraction of the larger side.
    box_extent_close: float = 0.15
    #: A component whose width or height is more than this × (or less than 1 / this ×) the
    #: current extent's is refused.
    box_extent_max_ratio: float = 3.0
    #: ... and one covering less than this fraction of its own box, or more (a window full
    #: of "figure": the ground's colours taken for the fish's).
    box_extent_min_fill: float = 0.2
    box_extent_max_fill: float = 0.95
    #: The component is taken within a window of this × the extent's width and height around
    #: the centre (growth per measurement bounded by it) ...
    box_extent_window: float = 2.0
    #: ... its extent the quantiles q … 1 − q of its pixels' columns and rows (scaled back
    #: by 1 / (1 − 2q)): a thin leak along a trunk moves it little.
    box_extent_quantile: float = 0.05
    #: ("spread") the measured sides × this (1: a uniform spread of weight; a body whose
    #: weight thins towards its ends — an ellipse — needs more).
    box_extent_gain: float = 1.0
    #: The likelihood's prior for ground, in units of a uniform histogram's density: a
    #: colour neither histogram has seen is ground.
    box_extent_prior: float = 0.5
    #: Gain of the extent's log width and height per measured frame ...
    box_extent_rate: float = 0.15
    #: ... and the most they move in one frame (log; 0.05 ≈ ×1.05: an approach ×2 in 2 s
    #: at 30 Hz is 0.012 a frame, a jump ×3 takes 22 frames).
    box_extent_max_step: float = 0.05
    #: Refresh rate of the two colour histograms per measured frame (0: the ``init`` ones).
    box_extent_hist_rate: float = 0.05
    #: The background histogram's refresh leaves out the extent's box grown by this factor.
    box_extent_ground_margin: float = 1.3
    #: The reported box's centre moves from the tracker's towards the figure component's by
    #: this fraction (0: the tracker's centre, as without the extent).
    box_extent_centre_pull: float = 0.0

    # ---- point tracks (round 16, issue 11; :mod:`fishtrack.tracking.point_tracks`)
    #: Measure the fish, while it is followed, by short point tracks labelled by their
    #: motion history: corners that moved with the fish's own similarity (rotation, scale,
    #: shift in the camera-compensated frame) keep the fish's label, a point arriving with
    #: another motion (a similar fish crossing) does not take it; the box is carried (turned
    #: and scaled) by that similarity. Where the points have no fish, the measurements as
    #: without it. Off: see docs/tracking.md, "Round 16".
    point_tracks: bool = False
    #: A new point joins the fish after moving with it (and unlike the camera) on this many
    #: frames in a row ...
    point_tracks_confirm_frames: int = 3
    #: ... and a fish point leaves after this many frames in a row off the fish's motion.
    point_tracks_miss_frames: int = 2
    #: New corners are taken in the carried box's ellipse grown by this factor.
    point_tracks_grow: float = 1.3
    #: Corners followed at most (every corner of the region: most are rock, told apart by
    #: moving with the camera; LK costs ~1 µs a point).
    point_tracks_max_points: int = 800
    #: The carried box's log scale moves at most this much a frame (0.012: the issue's
    #: approach, ×2 in 2 s at 30 Hz; a similarity fitted to a few points scales noisily).
    point_tracks_max_log_scale: float = 0.012
    #: Point-track frames count as verifying the fish (``pose_budget_frames``): the points
    #: that moved with it for ``point_tracks_confirm_frames`` frames are its identity.
    point_tracks_verify: bool = True
    #: Started fish points whose shift this frame is below this many pixels hand the fish
    #: back to the other measurements (0: never; tried at ``ground_px``, docs/tracking.md).
    point_tracks_min_shift_px: float = 0.0

    def __post_init__(self) -> None:
        if self.window_factor <= 1.0 or self.window_sigmas < 0:
            raise ValueError("window_factor must be > 1 and window_sigmas >= 0")
        if self.model_ground_min_motion < 0 or self.model_ground_px <= 0:
            raise ValueError(f"model_ground_min_motion must be >= 0 and model_ground_px > 0, got "
                             f"{self.model_ground_min_motion}, {self.model_ground_px}")
        if not (self.figure_mode_radius_px >= 0 and self.figure_mode_moving_px >= 0 and self.figure_template_refine >= 0):
            raise ValueError(f"figure_mode_radius_px, figure_mode_moving_px and figure_template_refine must be >= 0, got "
                             f"{self.figure_mode_radius_px}, {self.figure_mode_moving_px}, {self.figure_template_refine}")
        if self.figure_ground_factor < 0 or self.figure_ring_points < 0 or not self.figure_gate_sigmas > 0:
            raise ValueError(f"figure_ground_factor and figure_ring_points must be >= 0 and figure_gate_sigmas > 0, "
                             f"got {self.figure_ground_factor}, {self.figure_ring_points}, {self.figure_gate_sigmas}")
        if not self.window_sides or any(s < 32 for s in self.window_sides) or list(self.window_sides) != sorted(self.window_sides):
            raise ValueError(f"window_sides must be increasing sides >= 32, got {self.window_sides}")
        if not 0.0 < self.template_rate <= 1.0:
            raise ValueError(f"template_rate must be in (0, 1], got {self.template_rate}")
        if not -1.0 < self.appearance_min_ncc < self.appearance_full_ncc <= 1.0:
            raise ValueError("need -1 < appearance_min_ncc < appearance_full_ncc <= 1")
        if not 0.0 < self.lost_confidence < 1.0 or not 0.0 <= self.coast_decay < 1.0:
            raise ValueError("lost_confidence must be in (0, 1) and coast_decay in [0, 1)")
        if (not 0.0 <= self.pose_min_ncc < 1.0 or self.pose_budget_frames < 0 or not self.figure_fast_fraction > 0
                or not self.pose_budget_template_ncc > 0):
            raise ValueError(f"need 0 <= pose_min_ncc < 1, pose_budget_frames >= 0, figure_fast_fraction > 0 and "
                             f"pose_budget_template_ncc > 0, got {self.pose_min_ncc}, {self.pose_budget_frames}, "
                             f"{self.figure_fast_fraction}, {self.pose_budget_template_ncc}")
        if (self.point_tracks_confirm_frames < 1 or self.point_tracks_miss_frames < 1
                or not self.point_tracks_grow >= 1.0
                or self.point_tracks_max_points < 8 or not self.point_tracks_max_log_scale >= 0
                or not self.point_tracks_min_shift_px >= 0):
            raise ValueError(f"point_tracks settings: need point_tracks_confirm_frames >= 1, point_tracks_miss_frames "
                             f">= 1, point_tracks_grow >= 1, point_tracks_max_points >= 8, "
                             f"point_tracks_max_log_scale >= 0 and point_tracks_min_shift_px >= 0, got "
                             f"{self.point_tracks_confirm_frames}, "
                             f"{self.point_tracks_miss_frames}, {self.point_tracks_grow}, "
                             f"{self.point_tracks_max_points}, {self.point_tracks_max_log_scale}, "
                             f"{self.point_tracks_min_shift_px}")
        if self.keypoint_interval < 1:
            raise ValueError(f"keypoint_interval must be >= 1, got {self.keypoint_interval}")
        if self.reacquire_every < 1 or self.min_model_keypoints < 3:
            raise ValueError("reacquire_every must be >= 1 and min_model_keypoints >= 3")
        if not (0.0 <= self.blob_background_rate <= 1.0 and self.blob_fish_frames >= 1
                and self.blob_capacity >= 1 and self.blob_area_ratio > 1.0 and self.blob_max_side_factor > 1.0
                and self.blob_max_side_step > 1.0 and self.blob_tolerance_px >= 0 and 0.0 < self.blob_shape_rate <= 1.0
                and self.blob_stable_lag >= 0 and self.blob_merge_coast_frames >= 0):
            raise ValueError("blob settings: need 0 <= blob_background_rate <= 1, blob_fish_frames >= 1, "
                             "blob_capacity >= 1, blob_area_ratio, blob_max_side_factor and blob_max_side_step > 1, "
                             "blob_tolerance_px >= 0, 0 < blob_shape_rate <= 1, blob_stable_lag >= 0 and "
                             "blob_merge_coast_frames >= 0")
        if any(s < 32 for s in self.keypoint_bucket_sides):
            raise ValueError(f"keypoint_bucket_sides must be sides >= 32, got {self.keypoint_bucket_sides}")
        if not self.window_max_margin > 0:
            raise ValueError(f"window_max_margin must be > 0 pixels (inf: none), got {self.window_max_margin}")
        if not self.window_max_margin_from_side >= 0:
            raise ValueError(f"window_max_margin_from_side must be >= 0 pixels, got {self.window_max_margin_from_side}")
        if self.template_search not in ("full", "coarse_to_fine") or self.template_coarse_peaks < 1 \
                or not self.template_refine_fraction > 0:
            raise ValueError(f"template_search must be 'full' or 'coarse_to_fine', template_coarse_peaks >= 1 and "
                             f"template_refine_fraction > 0, got {self.template_search!r}, "
                             f"{self.template_coarse_peaks}, {self.template_refine_fraction}")
        if self.box_extent_cue not in ("colour", "motion", "both"):
            raise ValueError(f"box_extent_cue must be 'colour', 'motion' or 'both', got {self.box_extent_cue!r}")
        if self.box_extent_method not in ("spread", "projection", "component"):
            raise ValueError(f"box_extent_method must be 'spread', 'projection' or 'component', got "
                             f"{self.box_extent_method!r}")
        if (self.box_extent_motion_tolerance_px < 0 or self.box_extent_motion_sigma < 0
                or not self.box_extent_motion_floor > 0):
            raise ValueError(f"box_extent settings: need box_extent_motion_tolerance_px >= 0, "
                             f"box_extent_motion_sigma >= 0 and box_extent_motion_floor > 0, got "
                             f"{self.box_extent_motion_tolerance_px}, {self.box_extent_motion_sigma}, "
                             f"{self.box_extent_motion_floor}")
        if self.box_extent_iterations < 0:
            raise ValueError(f"box_extent_iterations must be >= 0, got {self.box_extent_iterations}")
        if not 0.0 <= self.box_extent_edge_fraction < 1.0:
            raise ValueError(f"box_extent_edge_fraction must be in [0, 1), got {self.box_extent_edge_fraction}")
        if self.box_extent_frames < 1 or not 0.0 <= self.box_extent_min_weight < 1.0 or self.box_extent_min_mass < 0:
            raise ValueError(f"box_extent settings: need box_extent_frames >= 1, 0 <= box_extent_min_weight < 1 and "
                             f"box_extent_min_mass >= 0, got {self.box_extent_frames}, {self.box_extent_min_weight}, "
                             f"{self.box_extent_min_mass}")
        if not (0.0 < self.box_extent_profile_fraction < 1.0 and 0.0 <= self.box_extent_ground_quantile < 1.0
                and 0.0 <= self.box_extent_min_contrast < 1.0):
            raise ValueError(f"box_extent settings: need 0 < box_extent_profile_fraction < 1, 0 <= "
                             f"box_extent_ground_quantile < 1 and 0 <= box_extent_min_contrast < 1, got "
                             f"{self.box_extent_profile_fraction}, {self.box_extent_ground_quantile}, "
                             f"{self.box_extent_min_contrast}")
        if not (2 <= self.box_extent_bins <= 64 and self.box_extent_ring > 1.0 and self.box_extent_region > 1.0
                and self.box_extent_blur >= 0 and 0.0 < self.box_extent_threshold < 1.0 and self.box_extent_close >= 0
                and self.box_extent_max_ratio > 1.0 and 0.0 <= self.box_extent_min_fill < self.box_extent_max_fill <= 1.0
                and self.box_extent_window > 1.0 and 0.0 <= self.box_extent_quantile < 0.25 and self.box_extent_gain > 0 and self.box_extent_prior > 0
                and 0.0 < self.box_extent_rate <= 1.0 and self.box_extent_max_step > 0
                and 0.0 <= self.box_extent_hist_rate <= 1.0 and self.box_extent_ground_margin >= 1.0
                and 0.0 <= self.box_extent_centre_pull <= 1.0):
            raise ValueError(
                "box_extent settings: need 2 <= box_extent_bins <= 64, box_extent_ring and box_extent_region > 1, "
                "box_extent_blur >= 0, 0 < box_extent_threshold < 1, box_extent_close >= 0, "
                "box_extent_max_ratio > 1, 0 <= box_extent_min_fill < box_extent_max_fill <= 1, box_extent_window > 1, "
                "0 <= box_extent_quantile < 0.25, box_extent_gain > 0, box_extent_prior > 0, 0 < box_extent_rate <= 1, "
                "box_extent_max_step > 0, 0 <= box_extent_hist_rate <= 1, box_extent_ground_margin >= 1, "
                f"0 <= box_extent_centre_pull <= 1; got bins {self.box_extent_bins}, ring {self.box_extent_ring}, "
                f"region {self.box_extent_region}, blur {self.box_extent_blur}, threshold {self.box_extent_threshold}, "
                f"close {self.box_extent_close}, max_ratio {self.box_extent_max_ratio}, min_fill "
                f"{self.box_extent_min_fill}, max_fill {self.box_extent_max_fill}, window {self.box_extent_window}, "
                f"quantile {self.box_extent_quantile}, prior {self.box_extent_prior}, rate {self.box_extent_rate}, max_step {self.box_extent_max_step}, "
                f"hist_rate {self.box_extent_hist_rate}, ground_margin {self.box_extent_ground_margin}, "
                f"centre_pull {self.box_extent_centre_pull}")
        if self.reacquire_slower_after < 0 or self.reacquire_slower_every < 1:
            raise ValueError(f"reacquire_slower_after must be >= 0 and reacquire_slower_every >= 1, got "
                             f"{self.reacquire_slower_after}, {self.reacquire_slower_every}")
        if self.reacquire_slow_after < 0 or self.reacquire_slow_every < 1:
            raise ValueError(f"reacquire_slow_after must be >= 0 and reacquire_slow_every >= 1, got "
                             f"{self.reacquire_slow_after}, {self.reacquire_slow_every}")
