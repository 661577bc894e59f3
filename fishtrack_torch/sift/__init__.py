"""Lowe's SIFT as batched PyTorch ops (thesis ch. 3.2): twin of :mod:`fishtrack_jax.sift`.

Public entry points: :func:`detect_and_compute` and :func:`compute_descriptors` returning /
taking :class:`Keypoints` (tensors; images ``(B, 1, H, W)`` float32 in [0, 1]); the stage
functions are exported under the same names as the JAX package.
"""

from ._descriptor import descriptor_histograms as descriptor_histograms
from ._descriptor import normalize_descriptors as normalize_descriptors
from ._descriptor import spatial_weights as spatial_weights
from ._detect import Keypoints as Keypoints
from ._detect import compute_descriptors as compute_descriptors
from ._detect import detect_and_compute as detect_and_compute
from ._detect import input_offset as input_offset
from ._extrema import Candidates as Candidates
from ._extrema import extrema_mask as extrema_mask
from ._extrema import find_extrema as find_extrema
from ._orientation import gradient_levels as gradient_levels
from ._orientation import orientation_histograms as orientation_histograms
from ._orientation import orientation_peaks as orientation_peaks
from ._refine import Refined as Refined
from ._refine import refine_extrema as refine_extrema
from ._scale_space import build_dog_pyramid as build_dog_pyramid
from ._scale_space import build_gaussian_pyramid as build_gaussian_pyramid
from ._scale_space import gaussian_blur as gaussian_blur
from ._scale_space import octave_shapes as octave_shapes
from ._scale_space import upsample2x as upsample2x

__all__ = [
    "Keypoints", "detect_and_compute", "compute_descriptors", "input_offset",
    "build_gaussian_pyramid", "build_dog_pyramid", "gaussian_blur", "upsample2x",
    "octave_shapes", "Candidates", "extrema_mask", "find_extrema", "Refined",
    "refine_extrema", "gradient_levels", "orientation_histograms", "orientation_peaks",
    "descriptor_histograms", "normalize_descriptors", "spatial_weights",
]
