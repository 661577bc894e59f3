"""The shared result types of fishtrack: one definition each, array-library neutral.

Every backend (:mod:`fishtrack_jax`, :mod:`fishtrack_torch`) returns these NamedTuples holding
its own arrays (``jax.Array`` or ``torch.Tensor``); at the backend seam
(:mod:`fishtrack.backends`) they hold numpy arrays. The fields, shapes and meaning are the same
everywhere; where the two array libraries differ the docstring says so:

* image-shaped fields are (B, H, W) in JAX and numpy, (B, 1, H, W) in torch (kornia's
  convention);
* integer index fields are int32 in JAX and numpy, int64 in torch's SIFT internals
  (:class:`Candidates`, :class:`Refined`).

Being NamedTuples they are JAX pytrees, so the JAX ops return them from ``jax.jit`` as they
are. The shape annotations use jaxtyping with ``Any`` as the array type (any array library
passes the ``isinstance`` check; dtype and shape are still checked).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from jaxtyping import Bool, Float, Int

__all__ = [
    "AnyArray",
    "Keypoints",
    "Candidates",
    "Refined",
    "Matches",
    "HoughCluster",
    "AffineFit",
    "PoseCandidates",
    "GaborParams",
    "CannyResult",
    "Line",
    "ProjectionResult",
    "FishObservation",
    "FeatureMaps",
    "Regions",
    "Target",
    "ProcessedScans",
]

#: The array type of a field: a ``jax.Array``, a ``torch.Tensor`` or a ``numpy.ndarray``.
AnyArray = Any


class Keypoints(NamedTuple):
    """Fixed-capacity SIFT keypoints of a batch, padded, with a ``valid`` mask.

    Attributes:
        xy: ``(B, K, 2)`` float32 (x = column, y = row) in input pixels, pixel centres at
            integers.
        scale: ``(B, K)`` float32 σ in input pixels (OpenCV ``KeyPoint.size`` = 2σ).
        angle: ``(B, K)`` float32 radians in [0, 2π): direction of the dominant gradient,
            atan2(gy, gx) with y down (clockwise on screen) — equal to OpenCV's
            ``KeyPoint.angle`` in degrees.
        response: ``(B, K)`` float32 |D(x̂)| (eq. 3.9), image in [0, 1].
        octave: ``(B, K)`` int32 octave relative to the input (−1 = the doubled image), as
            the low byte of OpenCV's packed ``KeyPoint.octave``.
        layer: ``(B, K)`` int32 DoG layer 1 … S.
        descriptors: ``(B, K, 128)`` float32, unit L2 norm (zeros where invalid).
        valid: ``(B, K)`` bool.
    """

    xy: Float[AnyArray, "B K 2"]
    scale: Float[AnyArray, "B K"]
    angle: Float[AnyArray, "B K"]
    response: Float[AnyArray, "B K"]
    octave: Int[AnyArray, "B K"]
    layer: Int[AnyArray, "B K"]
    descriptors: Float[AnyArray, "B K D"]
    valid: Bool[AnyArray, "B K"]


class Candidates(NamedTuple):
    """Fixed-capacity candidate slots, ordered by (octave, layer, row, col) raster.

    Attributes:
        octave: ``(B, C)`` int32 octave index (0 = the base image).
        layer: ``(B, C)`` int32, DoG layer 1 … S.
        row: ``(B, C)`` int32.
        col: ``(B, C)`` int32.
        valid: ``(B, C)`` bool; padding slots are False (and hold layer 1, row/col = border).
        count: ``(B,)`` int32, number of extrema found (may exceed C: overflow).
    """

    octave: Int[AnyArray, "B C"]
    layer: Int[AnyArray, "B C"]
    row: Int[AnyArray, "B C"]
    col: Int[AnyArray, "B C"]
    valid: Bool[AnyArray, "B C"]
    count: Int[AnyArray, " B"]


class Refined(NamedTuple):
    """Refined candidate slots (same slots as the input candidates).

    Attributes:
        octave: ``(B, C)`` int32 octave index (0 = the base image).
        layer, row, col: ``(B, C)`` int32 final sample (after moves).
        offset: ``(B, C, 3)`` float32 x̂ = (dx, dy, dσ-layer) in octave samples / layers.
        contrast: ``(B, C)`` float32 D(x̂) (eq. 3.9), image units in [0, 1].
        valid: ``(B, C)`` bool, accepted by every test.
    """

    octave: Int[AnyArray, "B C"]
    layer: Int[AnyArray, "B C"]
    row: Int[AnyArray, "B C"]
    col: Int[AnyArray, "B C"]
    offset: Float[AnyArray, "B C 3"]
    contrast: Float[AnyArray, "B C"]
    valid: Bool[AnyArray, "B C"]


class Matches(NamedTuple):
    """Best match in ``b`` of every descriptor of ``a``; fixed size, masked.

    Attributes:
        index: (..., Ka) int32 index into ``b`` of the nearest neighbour, -1 where
            ``valid`` is False.
        distance: (..., Ka) float32 Euclidean distance to the nearest neighbour
            (+inf where there is none).
        ratio: (..., Ka) float32 nearest / second-nearest distance (Lowe's ratio;
            +inf where there is no second neighbour, 1 where both distances are 0).
        valid: (..., Ka) bool: ``a`` valid, two valid neighbours in ``b``, ratio test
            passed (and, with ``mutual=True``, ``a`` is also the nearest of its match).
    """

    index: Int[AnyArray, "*B Ka"]
    distance: Float[AnyArray, "*B Ka"]
    ratio: Float[AnyArray, "*B Ka"]
    valid: Bool[AnyArray, "*B Ka"]


class HoughCluster(NamedTuple):
    """The fullest pose bin and the matches that voted into it.

    Attributes:
        members: (M,) bool, matches with one of their 16 votes in the winning bin.
        votes: () int32, number of votes in that bin (≤ number of members).
        bin: (4,) int32 bin coordinates (orientation, scale, x, y) of the winner.
        ok: () bool, ``votes >= min_votes``.
    """

    members: Bool[AnyArray, " M"]
    votes: Int[AnyArray, ""]
    bin: Int[AnyArray, "4"]
    ok: Bool[AnyArray, ""]


class AffineFit(NamedTuple):
    """A verified (or rejected) affine pose.

    Attributes:
        matrix: (2, 3) float32 affine ``[A | t]`` mapping model (x, y) to frame (x, y).
        inliers: (M,) bool, matches that agree with it within the residual bound.
        n_inliers: () int32.
        rms: () float32 root-mean-square residual of the inliers, pixels.
        ok: () bool, pose accepted (≥ min_inliers agree, well conditioned, finite).
    """

    matrix: Float[AnyArray, "2 3"]
    inliers: Bool[AnyArray, " M"]
    n_inliers: Int[AnyArray, ""]
    rms: Float[AnyArray, ""]
    ok: Bool[AnyArray, ""]


class GaborParams(NamedTuple):
    """Traced float parameters of a Gabor bank; each field has shape (K,) (one per filter).

    Attributes:
        sigma_x: σx (px), band-pass axis. sigma_y: σy (px), low-pass axis.
        period: T (px). orientation: φ (rad).
        phase: ψ (rad), the carrier's phase offset, cos(2π x_φ / T + ψ); a scalar or (K,)
            (broadcast over the bank). The default 0 is the thesis's even filter.
    """

    sigma_x: AnyArray
    sigma_y: AnyArray
    period: AnyArray
    orientation: AnyArray
    phase: AnyArray = 0.0


class CannyResult(NamedTuple):
    """Canny outputs.

    Attributes:
        edges: (B, H, W) bool edge map.
        magnitude: (B, H, W) float32 gradient magnitude (eq. 2.18).
        gx, gy: (B, H, W) float32 Sobel derivatives along x (columns) and y (rows).
        iterations: () int32, hysteresis steps taken.
    """

    edges: AnyArray
    magnitude: AnyArray
    gx: AnyArray
    gy: AnyArray
    iterations: AnyArray


class Line(NamedTuple):
    """A fitted line s = a + b·t per frame.

    Attributes:
        a, b: (B,) intercept and slope. n: (B,) number of points used.
        valid: (B,) bool, at least the minimum number of points and a non-degenerate spread.
    """

    a: AnyArray
    b: AnyArray
    n: AnyArray
    valid: AnyArray


class ProjectionResult(NamedTuple):
    """Outputs of the projection search; intervals are inclusive [start, stop] indices.

    Attributes:
        row_hist: (B, H) H_v(y). col_hist: (B, W) H_h(x) restricted to the tail rows.
        peak_row: (B,) y_max, eq. 2.14.
        tail_rows: (B, 2) int32 [y_tailstart, y_tailstop], eq. 2.13.
        tail_cols: (B, 2) int32 columns of the tail spike.
        body_cols: (B, 2) int32 body interval (columns).
        body_side: (B,) int32, +1 when the body lies right of the tail (the fish faces +x),
            −1 when left.
        slope_ok: (B,) bool, the §2.4 slope test.
        tail_found: (B,) bool: the tail interval is long enough and the slope test passed.
        body_found: (B,) bool: the body interval is long enough.
        tail_mask, body_mask: (B, H, W) bool regions (tail rows × tail / body columns).
    """

    row_hist: AnyArray
    col_hist: AnyArray
    peak_row: AnyArray
    tail_rows: AnyArray
    tail_cols: AnyArray
    body_cols: AnyArray
    body_side: AnyArray
    slope_ok: AnyArray
    tail_found: AnyArray
    body_found: AnyArray
    tail_mask: AnyArray
    body_mask: AnyArray


class FishObservation(NamedTuple):
    """Per-frame fish measurements in pixels (a batch: leading axis B).

    Attributes:
        valid: (B,) bool, every stage succeeded.
        position_xy: (B, 2) float32 fish position (x, y) px, §5.2.
        orientation_rad: (B,) body-line direction, atan2(dy, dx), pixel coordinates.
        tail_line: (B, 2, 2) endpoints [[x, y] top, [x, y] bottom] of the tail line over the
            tail interval.
        body_line: (B, 2, 2) endpoints [[x, y] tail side, [x, y] head side] over the body
            interval.
        intersection_xy: (B, 2) tail/body line intersection (§5.2, before the offset).
        tail_length_px: (B,) l of eq. 5.10 as §5.3.2 defines it: the topmost tail-line point
            to the intersection (about half the tail's height for a side-on fish).
        tail_span_px: (B,) the whole fitted tail line, top to bottom end (the tail's
            height; what a synthetic dive's truth calls ``tail_length_px``).
        body_width_px: (B,) s of eq. 5.10, the body band's mean width in the central section
            (pixel area / section length along the body line).
        roi: (B, 4) int32 x0, y0, x1, y1 (inclusive) of the tail and body regions.
        tail_valid: (B,) bool, tail interval found and tail line fitted.
        body_valid: (B,) bool, body interval found and body line fitted.
        evidence: (B, 4) float32, what the detection confidence
            (:mod:`fishtrack.confidence`) reads from the maps: the thresholded pixels inside
            the roi, the thresholded pixels in the whole frame, the mean normalised Gabor
            response inside the roi and in a ring of ``FeatureConfig.evidence_ring_px``
            around it; zeros where neither line was found.
    """

    valid: AnyArray
    position_xy: AnyArray
    orientation_rad: AnyArray
    tail_line: AnyArray
    body_line: AnyArray
    intersection_xy: AnyArray
    tail_length_px: AnyArray
    tail_span_px: AnyArray
    body_width_px: AnyArray
    roi: AnyArray
    tail_valid: AnyArray
    body_valid: AnyArray
    evidence: AnyArray


class FeatureMaps(NamedTuple):
    """Intermediate images of the path (for plots, debugging and tests); (B, H, W) each
    ((B, 1, H, W) in torch), and the projection search's result."""

    enhanced: AnyArray
    response: AnyArray
    binary: AnyArray
    edges: AnyArray
    projection: ProjectionResult


class Regions(NamedTuple):
    """Connected regions per scan, padded to a capacity K (the K largest by area).

    Rows are bearings, columns are bins (pixel units of the polar image).

    Attributes:
        labels: (B, H, W) int32 ((B, 1, H, W) int64 in torch); 0 background, 1… component number in raster order
            (scipy.ndimage.label's numbering), covering every component, kept or not.
        label: (B, K) int32; the component number of each kept region (0 where invalid).
        area: (B, K) int32 pixel count.
        centroid: (B, K, 2) float32 (row, col) mean of the region's pixels (its "centroid of
            object area", §5.2).
        weighted_centroid: (B, K, 2) float32 (row, col) mean weighted by the weight image
            (the filtered scan before opening) over the region's support: the connected
            pixels of the weight image (> 0) that contain the region (the whole echo).
            Sub-bin accurate; the target's range and bearing come from it.
        variance: (B, K, 2) float32 (row, col) second central moment of the pixels (extent).
        peak: (B, K) float32 maximum of the grouped image inside the region.
        strength: (B, K) float32 sum of the weight image inside the region.
        bbox: (B, K, 4) int32 (row_min, col_min, row_max, col_max), inclusive.
        echo_ratio: (B, K) float32; the strongest weight-image return at 1/2 or 1/3 of the
            region's range on its bearing (a 7×7 window), relative to the return at the region
            itself: near 1 when the region is a multiple echo of something nearer.
        valid: (B, K) bool.
    """

    labels: Int[AnyArray, "B H W"]
    label: Int[AnyArray, "B K"]
    area: Int[AnyArray, "B K"]
    centroid: Float[AnyArray, "B K 2"]
    weighted_centroid: Float[AnyArray, "B K 2"]
    variance: Float[AnyArray, "B K 2"]
    peak: Float[AnyArray, "B K"]
    strength: Float[AnyArray, "B K"]
    bbox: Int[AnyArray, "B K 4"]
    echo_ratio: Float[AnyArray, "B K"]
    valid: Bool[AnyArray, "B K"]


class Target(NamedTuple):
    """The identified target per scan (eq. 5.6–5.7), in the sonar's frame.

    Attributes:
        range_m: (B,) range of the region's weighted centroid (bin centre convention).
        bearing_rad: (B,) bearing of the weighted centroid (0 ahead, + starboard).
        range_var_m2: (B,) variance: region extent along range plus bin quantisation Δ²/12.
        bearing_var_rad2: (B,) variance: region extent across bearings plus step²/12.
        row: (B,) fractional row (bearing index) of the weighted centroid, for timing.
        strength: (B,) peak intensity in [0, 1] of the region.
        area: (B,) region size in pixels.
        region: (B,) index into the Regions capacity axis (-1 when invalid).
        valid: (B,) bool; False when no region passed identification.
    """

    range_m: Float[AnyArray, " B"]
    bearing_rad: Float[AnyArray, " B"]
    range_var_m2: Float[AnyArray, " B"]
    bearing_var_rad2: Float[AnyArray, " B"]
    row: Float[AnyArray, " B"]
    strength: Float[AnyArray, " B"]
    area: Int[AnyArray, " B"]
    region: Int[AnyArray, " B"]
    valid: Bool[AnyArray, " B"]


class ProcessedScans(NamedTuple):
    """Everything :func:`process_scans` produced: the target, the regions, the images."""

    target: Target
    regions: Regions
    filtered: Float[AnyArray, "B H W"]
    opened: Float[AnyArray, "B H W"]


class PoseCandidates(NamedTuple):
    """One frame's recognition candidates (matching → Hough clusters → affine fit, §3.3–3.5).

    Every pose cluster is kept (n = ``max_clusters``) so that the host chooses among them; C
    is the model's keypoint capacity. What :meth:`fishtrack.backends.protocol.Backend.pose_candidates`
    returns (numpy).

    Attributes:
        index: (C,) int32, frame keypoint matched to each model slot, -1 where none.
        match_valid: (C,) bool, the match passed the ratio test (and the mutual check).
        votes: (n,) int32 votes of each cluster.
        cluster_ok: (n,) bool, the cluster has ``>= min_votes`` votes.
        members: (n, C) bool, model slots that voted into each cluster.
        matrix: (n, 2, 3) float64 affine ``[A | t]`` (model → frame) fitted to each cluster.
        inliers: (n, C) bool, matches that agree with each fit.
        n_inliers: (n,) int32.
        fit_ok: (n,) bool, the fit was accepted.
    """

    index: Int[AnyArray, " C"]
    match_valid: Bool[AnyArray, " C"]
    votes: Int[AnyArray, " n"]
    cluster_ok: Bool[AnyArray, " n"]
    members: Bool[AnyArray, "n C"]
    matrix: Float[AnyArray, "n 2 3"]
    inliers: Bool[AnyArray, "n C"]
    n_inliers: Int[AnyArray, " n"]
    fit_ok: Bool[AnyArray, " n"]
