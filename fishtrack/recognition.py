"""SIFT fish recognition (thesis §3.3–§3.5): the public names, re-exported.

The concepts live in their own modules: the settings in
:mod:`fishtrack.core.config.recognition`, the fish model in
:mod:`fishtrack.tracking.fish_model`, the recogniser with its scale filter in
:mod:`fishtrack.tracking.recogniser`, similarity fitting in
:mod:`fishtrack.tracking.similarity`. This module keeps the old import path working.
"""

from __future__ import annotations

from fishtrack.core.config.recognition import RecognitionConfig
from fishtrack.tracking.fish_model import FishModel, keypoints_in_box, keypoints_in_ellipse, to_numpy
from fishtrack.tracking.recogniser import Recognition, Recogniser
from fishtrack.tracking.similarity import fit_similarity, verify_similarity

__all__ = [
    "FishModel",
    "Recognition",
    "RecognitionConfig",
    "Recogniser",
    "fit_similarity",
    "keypoints_in_box",
    "keypoints_in_ellipse",
    "to_numpy",
    "verify_similarity",
]
