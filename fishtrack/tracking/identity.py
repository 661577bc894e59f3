"""Is the tracker still on the fish? (issue 11, round 15: lost is said when the fish is gone).

The tracker's measurements differ in what they prove. A keypoint pose verified against the
fish's model says *this* fish is here; figure motion says only that something in the box
moves unlike the camera, and the template (refreshed from what the box holds) follows what
it was last shown. Seen frame by frame on the tuning runs (real track 5, the presets' seed
0, docs/tracking.md "Round 15"), two ways the tracker stays "tracking" on no fish:

* **A similar fish takes the figure motion** (real track 5): from frame ~121 another fish
  crossed the box, the figure motion (and the template refreshed on it) followed that one,
  and no keypoint pose verified in the 155 frames after — 117 of the 136 frames where the
  target was out of view said "tracking" at confidence up to 1.
* **The rock takes the poses** (``aquarium_pan``, ``handheld_shake``, ``aquarium_crossing``):
  the refreshed keypoint model had become the rock the diagonal fish's box held, its poses
  verified on the rock (3–31 inliers, the camera carrying them), and the confidence, the
  larger of the inliers' and the template's, came from the inliers alone: the template at
  those poses correlated 0.11–0.35 (10th–90th percentile), against 0.42–0.90 on the fish.

So :class:`IdentityWatch` counts the updates since the fish was last *verified*
(``pose_budget_frames``, 45 by default): by a keypoint pose whose inliers move unlike the
camera (``pose_budget_moving``; the rock's poses stay measurements but verify nothing), by
the template as it was then agreeing at the measured box (``pose_budget_template_ncc``, 0.8:
a small fish's few keypoints rarely verify), or by a re-acquisition. Past the budget the
fish is lost and the template is put back to what it was at the last verified state
(:meth:`IdentityWatch.restore`) for the re-acquisition. Options, off: a pose taken only
where that template agrees (``pose_min_ncc``, :func:`pose_agrees`), and a frame between
keypoint frames made a keypoint frame where the figure points move fast
(``figure_fast_fraction``, :func:`figure_is_fast`: their median lags a fast fish).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

__all__ = ["IdentityWatch", "figure_is_fast", "pose_agrees"]


def pose_agrees(ncc: float, min_ncc: float) -> bool:
    """Whether a verified keypoint pose is taken as the fish: the template's correlation at
    the pose's box is at least ``min_ncc`` (``min_ncc`` 0: always; a NaN correlation never
    agrees where the test is on)."""
    if min_ncc <= 0:
        return True
    return bool(np.isfinite(ncc) and ncc >= min_ncc)


def figure_is_fast(own_p90: float, side: float, fraction: float) -> bool:
    """Whether a figure-motion measurement saw a fast fish: the 90th percentile of its figure
    points' own motion (:attr:`FigureMotion.own_p90`, pixels) above ``fraction`` of the box
    side. The agreeing cluster's median lags such a fish (rock corners dragged at its
    outline pull it towards zero, and the prediction it is chosen near lags too), so the
    frame is better measured by keypoints. ``fraction`` inf: never."""
    return bool(math.isfinite(fraction) and own_p90 > fraction * side)


class IdentityWatch:
    """Updates since the fish was last verified by a keypoint pose, and the template then.

    Args:
        budget: updates allowed without a verified pose before the fish is lost (0: never).
        appearance: the tracker's :class:`~fishtrack.tracking.appearance.AppearanceModel`
            at init (the first verified state).
    """

    def __init__(self, budget: int, appearance: Any):
        if budget < 0:
            raise ValueError(f"IdentityWatch: budget must be >= 0, got {budget}")
        self.budget = int(budget)
        self.since = 0
        self._snapshot = copy.copy(appearance)

    def verified(self, appearance: Any) -> None:
        """A pose verified the fish now: the count restarts, the template is remembered.
        (The appearance model replaces its arrays on refresh, never writes into them, so a
        shallow copy holds this state.)"""
        self.since = 0
        self._snapshot = copy.copy(appearance)

    def tick(self) -> None:
        """One more update."""
        self.since += 1

    @property
    def exhausted(self) -> bool:
        """More than ``budget`` updates without a verified pose (False when off)."""
        return self.budget > 0 and self.since > self.budget

    @property
    def reference(self) -> Any:
        """The template as it was at the last verified pose (not to be refreshed)."""
        return self._snapshot

    def restore(self) -> Any:
        """The template as it was at the last verified pose (a copy: refreshing it later
        does not change what is remembered)."""
        return copy.copy(self._snapshot)
