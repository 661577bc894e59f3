"""The backend seam: what every perception backend offers, numpy in and numpy out.

The application layer (:mod:`fishtrack` above :mod:`fishtrack.core`) reaches the perception
ops only through an object satisfying :class:`Backend`, obtained with
:func:`fishtrack.backends.get`. At this edge:

* inputs are numpy arrays (or anything ``numpy.asarray`` takes) and configuration objects
  from :mod:`fishtrack.core.config`;
* outputs are the NamedTuples of :mod:`fishtrack.core.types` holding **numpy** arrays (JAX
  dtypes: float32, int32, bool), already copied to the host;
* images are (B, H, W) gray float32 in [0, 1], or (B, H, W, 3) uint8 / float RGB where a
  method says so: the JAX layout. A backend that works in another layout (torch: (B, 1, H, W))
  converts inside, both ways;
* device placement is the backend's business (``get("torch", device="cuda")``); the
  application never sees a device array.

Stage 1 of the design (batched per-frame perception: features, SIFT, matching, pose
clusters, sonar scan processing) lives behind this protocol; stage 2 (association and
estimation) runs on the host on the numpy results (see the README's architecture section).

Method names and signatures are stable: add methods, do not rename them. Every method is
implemented by both :mod:`fishtrack_jax.backend` and :mod:`fishtrack_torch.backend` and
checked against each other by ``tests/test_backend_seam.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fishtrack.core.config.features import FeatureConfig, GaborConfig, PreprocessConfig
from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.config.sonar import SonarProcessingConfig
from fishtrack.core.config.tuning import TuneConfig
from fishtrack.core.types import (
    AffineFit,
    FeatureMaps,
    FishObservation,
    HoughCluster,
    Keypoints,
    Matches,
    PoseCandidates,
    ProcessedScans,
    Regions,
    Target,
)

__all__ = ["Backend", "FrameKeypoints", "PoseSettings"]


@runtime_checkable
class FrameKeypoints(Protocol):
    """One frame's keypoints, (K, …) fields: anything with these attributes (e.g. a
    :class:`~fishtrack.core.types.Keypoints` of one frame, numpy)."""

    xy: Any  # (K, 2) float32 (x, y) px
    scale: Any  # (K,) float32 σ px
    angle: Any  # (K,) float32 rad
    descriptors: Any  # (K, D) float32, unit norm
    valid: Any  # (K,) bool


@runtime_checkable
class PoseSettings(Protocol):
    """The recognition settings :meth:`Backend.pose_candidates` reads (duck-typed: the
    recogniser's ``RecognitionConfig`` has them all; thesis §3.3–3.4)."""

    ratio: float  # Lowe's ratio test bound
    mutual: bool  # also require the frame keypoint's nearest model keypoint to be the same
    orientation_bins: int  # Hough orientation bins over 2π
    scale_bin_octaves: float  # Hough scale bin width, octaves
    location_bin_fraction: float  # Hough location bin, fraction of the model's size
    min_votes: int  # a cluster needs this many votes
    max_iter: int  # affine fit: clean-and-refit rounds
    min_inliers: int  # affine fit: accepted with at least this many inliers
    max_clusters: int  # pose clusters kept (n of PoseCandidates)


@runtime_checkable
class Backend(Protocol):
    """A perception backend at the numpy seam (see the module docstring for conventions)."""

    #: "jax" or "torch".
    name: str

    def accelerators(self) -> list[dict[str, Any]]:
        """The accelerators this backend's library sees (not the CPU): one dict each with
        ``library``, ``platform``, ``name`` and ``memory_bytes`` (None where unknown)."""
        ...

    # --- Gabor feature path (thesis ch. 2) -----------------------------------------------

    def extract_features(self, images: np.ndarray,
                         config: FeatureConfig | None = None) -> FishObservation:
        """The whole feature path per frame: pre-processing → Gabor → projection → lines.

        Args:
            images: (B, H, W, 3) uint8 or float RGB, or (B, H, W) float gray in [0, 1];
                H, W ≥ 16.
            config: ``FeatureConfig``; None takes the thesis defaults.

        Returns:
            :class:`~fishtrack.core.types.FishObservation`, (B, …) numpy fields.
        """
        ...

    def submit_features(self, images: np.ndarray, config: FeatureConfig | None = None,
                        *, lane: int | None = None) -> Callable[[], FishObservation]:
        """:meth:`extract_features` handed to the device without waiting: the function
        returned waits and gives the same result. A backend that computes eagerly computes
        here and returns it. ``lane`` (``0 <= lane < feature_lanes()``): the whole batch on
        that lane alone (one device), so batches on different lanes compute at once; None:
        as :meth:`extract_features` (the batch split over the devices)."""
        ...

    def feature_lanes(self) -> int:
        """How many batches :meth:`submit_features` can compute at once, one a lane (the
        local devices the batches can be put on whole; 1 for an eager backend)."""
        ...

    def feature_maps(self, images: np.ndarray, config: FeatureConfig | None = None
                     ) -> tuple[FishObservation, FeatureMaps]:
        """:meth:`extract_features` plus its intermediate images, each (B, H, W) numpy."""
        ...

    def preprocess(self, images: np.ndarray, config: PreprocessConfig | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The §2.2 chain (grayscale → contrast stretch → histogram equalisation).

        Args:
            images: (B, H, W, 3) RGB or (B, H, W) gray, float in [0, 1].
            config: ``PreprocessConfig``.

        Returns:
            (enhanced (B, H, W) float32, spread (B,) float32: the percentile spread a flat
            frame is recognised by).
        """
        ...

    def gabor_bank(self, config: GaborConfig | None = None) -> np.ndarray:
        """The config's even Gabor kernels (eq. 2.10–2.12), (K, ksize, ksize) float32, as
        :meth:`gabor_response` correlates them with the frames (``cv2.filter2D`` order)."""
        ...

    def gabor_response(self, enhanced: np.ndarray, config: GaborConfig | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The Gabor filter (or bank, max-combined) response, min–max normalised per frame.

        Args:
            enhanced: (B, H, W) float32 pre-processed frames.
            config: ``GaborConfig``.

        Returns:
            (normalised response (B, H, W) float32 in [0, 1], span (B,) float32 of the raw
            response before normalising).
        """
        ...

    def fit_gabor(self, enhanced: np.ndarray, label_mask: np.ndarray, centre: np.ndarray,
                  scale: np.ndarray, positive: np.ndarray, feature_config: FeatureConfig,
                  tune_config: TuneConfig | None = None, *,
                  bands: np.ndarray | None = None) -> dict[str, Any]:
        """Fit σx, σy, T, φ, ψ of ``feature_config.gabor`` to labelled frames by gradient through
        the soft mirror of the feature path (``fishtrack_jax.gabor_fit``: optimistix BFGS;
        ``fishtrack_torch.gabor_fit``: LBFGS).

        Args:
            enhanced: (B, H, W) float32 pre-processed frames. label_mask: (B, H, W) 0/1.
            centre: (B, 2) label centres (x, y) px. scale: (B,) label long sides px.
            positive: (B,) 1 where the frame shows the fish, 0 on labelled negatives.
            feature_config: the preset to start from. tune_config: ``TuneConfig``.
            bands: optional (B, 2, H, W) 0/1 tail and body band masks (empty: not labelled).

        Returns:
            dict: ``gabor`` (fitted ``GaborConfig``), ``initial_loss``, ``fitted_loss``,
            ``steps``, ``theta`` (5,) and ``starts``.
        """
        ...

    def surrogate_loss(self, theta: np.ndarray, enhanced: np.ndarray, label_mask: np.ndarray,
                       centre: np.ndarray, scale: np.ndarray, positive: np.ndarray,
                       feature_config: FeatureConfig, tune_config: TuneConfig,
                       temperature: float, *, bands: np.ndarray | None = None
                       ) -> tuple[float, np.ndarray]:
        """The fit's loss and its gradient at θ = (z_σx, z_σy, z_T, φ, ψ) (5,) float32; the
        arguments as :meth:`fit_gabor`, ``temperature`` that of the soft threshold."""
        ...

    # --- SIFT recognition (thesis ch. 3) ---------------------------------------------------

    def detect_and_compute(self, images: np.ndarray, config: SiftConfig | None = None,
                           max_keypoints: int | None = None) -> Keypoints:
        """SIFT keypoints and descriptors of a batch (§3.2), fixed capacity with ``valid``.

        Args:
            images: (B, H, W) float32 gray in [0, 1].
            config: ``SiftConfig``; None takes OpenCV's defaults.
            max_keypoints: capacity K; None takes the config's.

        Returns:
            :class:`~fishtrack.core.types.Keypoints`, (B, K, …) numpy fields.
        """
        ...

    def compute_descriptors(self, images: np.ndarray, keypoints: Keypoints,
                            config: SiftConfig | None = None) -> np.ndarray:
        """Descriptors (B, K, 128) float32 of given keypoints (e.g. OpenCV's), (B, H, W) images."""
        ...

    def match_descriptors(self, desc_a: np.ndarray, valid_a: np.ndarray, desc_b: np.ndarray,
                          valid_b: np.ndarray, ratio: float, *, mutual: bool = False) -> Matches:
        """Nearest neighbour in ``b`` of every descriptor of ``a`` with Lowe's ratio test (§3.3).

        Args:
            desc_a, valid_a: (..., Ka, D) float32, (..., Ka) bool.
            desc_b, valid_b: (..., Kb, D), (..., Kb).
            ratio: nearest / second-nearest bound.
            mutual: also require ``a`` to be its match's nearest neighbour.
        """
        ...

    def hough_clusters(self, model_xy: np.ndarray, model_scale: np.ndarray,
                       model_angle: np.ndarray, frame_xy: np.ndarray, frame_scale: np.ndarray,
                       frame_angle: np.ndarray, valid: np.ndarray, model_centre: np.ndarray,
                       model_size: float, *, n_clusters: int, orientation_bins: int,
                       scale_bin_octaves: float, location_bin_fraction: float,
                       min_votes: int) -> HoughCluster:
        """The ``n_clusters`` fullest disjoint pose clusters of matched pairs (§3.4).

        Args: (M, …) model and matched frame keypoints, ``valid`` (M,) the matches that count,
        the model's centre (2,) and size (px). Returns a HoughCluster with a leading
        ``n_clusters`` axis.
        """
        ...

    def fit_affine(self, src: np.ndarray, dst: np.ndarray, seed: np.ndarray,
                   candidates: np.ndarray | None = None, residual_tol: float = 3.0, *,
                   max_iter: int | None = None, min_inliers: int | None = None) -> AffineFit:
        """Fit, clean and verify an affine pose from matches (§3.4); None settings take the
        op's own defaults (thesis values)."""
        ...

    def pose_candidates(self, model: FrameKeypoints, frame: FrameKeypoints,
                        model_centre: np.ndarray, model_size: float, residual_tol: float,
                        settings: PoseSettings) -> PoseCandidates:
        """One frame's recognition step: match model → frame, Hough-cluster the matches, fit
        an affine pose to every cluster (§3.3–3.4), in one device call and one read-back.

        Args:
            model, frame: one frame's keypoints each ((K, …) fields, numpy).
            model_centre: (2,) model centre px; model_size: its size px (Hough location bins).
            residual_tol: affine inlier bound, px.
            settings: the recognition settings (:class:`PoseSettings`).

        Returns:
            :class:`~fishtrack.core.types.PoseCandidates` (matrix float64).
        """
        ...

    # --- sonar, stage 1 (thesis §4.3.2) ----------------------------------------------------

    def process_scans(self, polar: np.ndarray, valid: np.ndarray, bin_spacing_m: np.ndarray,
                      bearing0_rad: np.ndarray, bearing_step_rad: np.ndarray,
                      config: SonarProcessingConfig | None = None, *,
                      gate_range_m: np.ndarray | None = None,
                      gate_bearing_rad: np.ndarray | None = None,
                      gate_valid: np.ndarray | None = None) -> ProcessedScans:
        """The whole scan chain on a batch: threshold → median → opening → regions → target.

        Args:
            polar: (B, N_bearing, N_bin) float32 in [0, 1]; valid: same shape, bool.
            bin_spacing_m, bearing0_rad, bearing_step_rad: (B,) each scan's grid.
            config: ``SonarProcessingConfig``.
            gate_range_m, gate_bearing_rad, gate_valid: optional (B, G) gates, all or none.

        Returns:
            :class:`~fishtrack.core.types.ProcessedScans`; ``filtered``, ``opened`` and
            ``regions.labels`` are (B, N_bearing, N_bin).
        """
        ...

    # --- sonar, target identification (thesis §4.3.2, eq. 5.6–5.7) -------------------------

    def identify_target(self, regions: Regions, bin_spacing_m: np.ndarray,
                        bearing0_rad: np.ndarray, bearing_step_rad: np.ndarray,
                        gate_range_m: np.ndarray | None = None,
                        gate_bearing_rad: np.ndarray | None = None,
                        gate_valid: np.ndarray | None = None,
                        config: SonarProcessingConfig | None = None, *,
                        gate_radius_m: np.ndarray | float | None = None) -> Target:
        """The target of each scan among stage 1's regions: size, multiple-echo and gate tests.

        Args:
            regions: :class:`~fishtrack.core.types.Regions` of B scans (numpy, as
                :meth:`process_scans` returns them).
            bin_spacing_m, bearing0_rad, bearing_step_rad: (B,) the scans' grids.
            gate_range_m, gate_bearing_rad, gate_valid: optional (B, G) gates.
            config: ``SonarProcessingConfig`` (echo tolerances, minimum size, gate radius).
            gate_radius_m: per-gate radius (B, G) or scalar; None takes
                ``config.gate_radius_m``.

        Returns:
            :class:`~fishtrack.core.types.Target`, (B,) numpy fields.
        """
        ...
