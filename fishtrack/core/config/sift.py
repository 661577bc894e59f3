"""SIFT configuration (thesis ch. 3.2; Lowe 2004; OpenCV's ``SIFT_*`` constants).

All fields are Python scalars, so a :class:`SiftConfig` is hashable and is passed to
``jax.jit`` as a static argument: changing any field recompiles (every field here either
sets a shape or is cheap to bake in as a constant).

Mapping to OpenCV's ``cv2.SIFT_create(nfeatures, nOctaveLayers, contrastThreshold,
edgeThreshold, sigma)``:

* ``nOctaveLayers`` = :attr:`SiftConfig.n_scales_per_octave` (S);
* OpenCV rejects ``|D(x̂)| * S < contrastThreshold`` on images scaled to [0, 1], i.e. its
  threshold is divided by S: ``contrastThreshold = contrast_threshold * S`` (OpenCV's
  default 0.04 is our 0.0133; the thesis's 0.02 is OpenCV's 0.06 at S = 3);
* OpenCV's pre-threshold is ``floor(0.5 * contrastThreshold / S * 255) / 255``; ours is
  :attr:`SiftConfig.pre_threshold` (``None`` = ``0.5 * contrast_threshold``);
* ``edgeThreshold`` = :attr:`SiftConfig.edge_ratio` (t, eq. 3.13);
* ``sigma`` = :attr:`SiftConfig.sigma0`; OpenCV always doubles the image.

:meth:`SiftConfig.opencv_matched` builds the config that mirrors a given OpenCV setting.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["SiftConfig"]


@dataclasses.dataclass(frozen=True)
class SiftConfig:
    """Parameters of Lowe's SIFT as used in the thesis (ch. 3.2).

    Scale space (§3.2.1, eq. 3.1-3.6)
        sigma0: base blur σ0 of each octave, σ(o, s) = σ0·2^(o + s/S) (eq. 3.1). Lowe,
            OpenCV, VLFeat: 1.6.
        n_scales_per_octave: S, the number of scales per octave in which extrema are
            sought; each octave holds S + 3 Gaussian and S + 2 DoG images (eq. 3.6).
        double_image: expand the input ×2 by bilinear interpolation with the exact
            half-pixel mapping (output pixel u samples input (u + 0.5)/2 − 0.5, as
            ``cv2.resize(INTER_LINEAR)``) before the first octave (§3.2.1).
        assumed_blur: blur already present in the input image (Lowe: 0.5); it becomes
            2 × 0.5 in the doubled image.
        n_octaves: number of octaves; ``None`` = OpenCV's rule
            round(log2(min side of the base image)) − 2, further limited to octaves large
            enough to hold an extremum away from the border. Static (sets shapes).

    Extrema and refinement (§3.2.2, eq. 3.7-3.13)
        contrast_threshold: reject |D(x̂)| < this, image in [0, 1] (eq. 3.9). NOT divided
            by S (OpenCV's ``contrastThreshold`` is: ours = OpenCV's / S).
        edge_ratio: t in eq. 3.13, reject Tr(H)²/Det(H) ≥ (t + 1)²/t or Det(H) ≤ 0
            (eq. 3.12). Thesis: 8; Lowe and OpenCV: 10.
        pre_threshold: 26-neighbour extrema with |D| ≤ this are not refined (Lowe's
            0.5 × contrast threshold); ``None`` = 0.5 × ``contrast_threshold``.
        max_interp_steps: iterations of the quadratic fit (eq. 3.7-3.8) with moves to the
            neighbouring sample when an offset exceeds 0.5 (OpenCV
            ``SIFT_MAX_INTERP_STEPS``); not converged → rejected.
        border: samples closer than this to an octave image's edge are neither extrema
            nor accepted after a move (OpenCV ``SIFT_IMG_BORDER``).
        extrema_capacity: fixed number of candidate slots per frame over all octaves
            (static); ``None`` = one per 256 samples of each octave's S DoG layers (at least
            64 per octave; natural photographs fill about a fifth). On overflow,
            candidates are kept in raster order (octave, layer, row, column).

        After refinement the ``max_keypoints`` strongest accepted locations (|D(x̂)|, ties by
        slot index) get orientations, and the ``max_keypoints`` strongest (location,
        orientation) pairs are described: the same top-K as describing everything first.

    Orientation (§3.2.3, eq. 3.14)
        ori_bins: bins of the orientation histogram (36, 10° each).
        ori_sigma_factor: the histogram's Gaussian window has σ = this × keypoint σ (1.5).
        ori_radius_factor: window radius = round(this × σ_octave) samples (OpenCV: 3 × 1.5).
        ori_smooth_passes: the histogram is smoothed with OpenCV's [1 4 6 4 1]/16 kernel
            (circular) this many times (OpenCV: 1; Lowe/VLFeat: box filter 6 times).
        ori_peak_ratio: every local peak ≥ this × the highest becomes its own keypoint (0.8).
        max_orientations: at most this many peaks per location are kept (static capacity;
            the highest ones, ties by bin index).

    Descriptor (§3.2.4)
        desc_width: d, the d × d spatial grid (4).
        desc_bins: orientation bins per cell (8); the descriptor has d·d·bins = 128 entries.
        desc_scale_factor: a cell is this × σ_octave samples wide (Lowe, OpenCV: 3).
        desc_samples_per_cell: gradient samples per cell side on the rotated grid that the
            descriptor integrates over (static; 4 ⇒ (d + 1)·4 = 20 × 20 samples; cosine
            similarity with OpenCV at its keypoints is the same at 4, 6 and 8).
        desc_clamp: after L2 normalisation entries are clamped at this and the vector is
            renormalised (Lowe: 0.2; the thesis's "no larger than" read as Lowe's clamp).
        root_sift: apply RootSIFT (Arandjelović & Zisserman 2012: L1-normalise, square
            root) after the clamp; the result is still L2 unit norm.

    Output
        max_keypoints: default capacity K per frame of :func:`detect_and_compute` (top-K by
            response |D(x̂)|, ties by index).
    """

    sigma0: float = 1.6
    n_scales_per_octave: int = 3
    double_image: bool = True
    assumed_blur: float = 0.5
    n_octaves: int | None = None

    contrast_threshold: float = 0.02
    edge_ratio: float = 8.0
    pre_threshold: float | None = None
    max_interp_steps: int = 5
    border: int = 5
    extrema_capacity: int | None = None

    ori_bins: int = 36
    ori_sigma_factor: float = 1.5
    ori_radius_factor: float = 4.5
    ori_smooth_passes: int = 1
    ori_peak_ratio: float = 0.8
    max_orientations: int = 3

    desc_width: int = 4
    desc_bins: int = 8
    desc_scale_factor: float = 3.0
    desc_samples_per_cell: int = 4
    desc_clamp: float = 0.2
    root_sift: bool = False

    max_keypoints: int = 2048

    def __post_init__(self) -> None:
        if self.n_scales_per_octave < 1:
            raise ValueError(f"n_scales_per_octave must be >= 1, got {self.n_scales_per_octave}")
        if not self.sigma0 > 0:
            raise ValueError(f"sigma0 must be > 0, got {self.sigma0}")
        if self.assumed_blur < 0:
            raise ValueError(f"assumed_blur must be >= 0, got {self.assumed_blur}")
        if self.n_octaves is not None and self.n_octaves < 1:
            raise ValueError(f"n_octaves must be None or >= 1, got {self.n_octaves}")
        if not self.edge_ratio > 0:
            raise ValueError(f"edge_ratio must be > 0, got {self.edge_ratio}")
        if self.contrast_threshold < 0:
            raise ValueError(f"contrast_threshold must be >= 0, got {self.contrast_threshold}")
        if self.border < 1:
            raise ValueError(f"border must be >= 1, got {self.border}")
        for name in ("ori_bins", "desc_width", "desc_bins", "desc_samples_per_cell",
                     "max_orientations", "max_keypoints", "max_interp_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.ori_bins < 3:
            raise ValueError(f"ori_bins must be >= 3, got {self.ori_bins}")
        for name in ("ori_sigma_factor", "ori_radius_factor", "desc_scale_factor", "desc_clamp"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.ori_peak_ratio <= 1:
            raise ValueError(f"ori_peak_ratio must be in (0, 1], got {self.ori_peak_ratio}")
        if self.ori_smooth_passes < 0:
            raise ValueError(f"ori_smooth_passes must be >= 0, got {self.ori_smooth_passes}")
        if self.extrema_capacity is not None and self.extrema_capacity < 1:
            raise ValueError(f"extrema_capacity must be None or >= 1, got {self.extrema_capacity}")

    # -- derived values ------------------------------------------------------------------
    @property
    def effective_pre_threshold(self) -> float:
        """The 26-neighbour pre-threshold on |D| (image in [0, 1])."""
        if self.pre_threshold is None:
            return 0.5 * self.contrast_threshold
        return self.pre_threshold

    @property
    def descriptor_size(self) -> int:
        """d · d · bins (128 for Lowe's setting)."""
        return self.desc_width * self.desc_width * self.desc_bins

    @classmethod
    def opencv_matched(cls, contrastThreshold: float = 0.04, edgeThreshold: float = 10.0,  # noqa: N803
                       sigma: float = 1.6, nOctaveLayers: int = 3, **overrides) -> "SiftConfig":  # noqa: N803
        """The config whose detections mirror ``cv2.SIFT_create`` with these arguments.

        Applies OpenCV's division of the contrast threshold by S and its integer-valued
        pre-threshold (computed on 0-255 images), and OpenCV's single orientation-smoothing
        pass.
        """
        s = nOctaveLayers
        kw = dict(
            sigma0=sigma, n_scales_per_octave=s, double_image=True,
            contrast_threshold=contrastThreshold / s, edge_ratio=edgeThreshold,
            pre_threshold=math.floor(0.5 * contrastThreshold / s * 255.0) / 255.0,
        )
        kw.update(overrides)
        return cls(**kw)
