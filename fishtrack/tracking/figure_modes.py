"""Which figure points are the fish: the modes of their own motion (issue 11, round 13).

The figure points of :func:`fishtrack.tracking.figure_flow.figure_motion` are the corners in
the fish's box that move unlike the camera by more than ``ground_px``. On the synthetic
presets (seed 0, looked at point by point) about half of them are not the fish: corners on
the rock at the fish's outline and in its blur streak, dragged part of the way (own motions
of 0.6–2 px, a diffuse cloud near zero), while the fish's own corners sit in a tight
cluster at its true own motion (e.g. ``aquarium_pan`` frame 8: fish (6.3, −3.8) px, its
points (6.4 ± 1, −3.8 ± 1), the rest 0.6–2 px). The median of all of them lags the fish by
half its motion every frame, and the lag feeds itself (the box covers less fish, the
filter's velocity falls towards zero, so the "nearest the predicted motion" choice keeps
the drag). Here the own motions' modes are found by mean shift and the fish is the
supported mode that moves clearly unlike the background, the one nearest the predicted own
motion among several (a crossing fish); only where no such mode has the support does the
choice fall back to all modes.
"""

from __future__ import annotations

import numpy as np

__all__ = ["own_motion_modes", "choose_own_motion_mode"]


def own_motion_modes(own: np.ndarray, radius: float, iterations: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Mean-shift modes of 2-D own-motion vectors with a flat kernel of ``radius``.

    Args:
        own: (N, 2) own motions (pixels per frame).
        radius: kernel radius, pixels.

    Returns:
        (modes (M, 2), support (M,)): distinct modes (merged within ``radius / 2``), most
        supported first, and how many vectors lie within ``radius`` of each.
    """
    own = np.asarray(own, np.float64).reshape(-1, 2)
    if len(own) == 0:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    m = own.copy()
    for _ in range(iterations):
        near = np.linalg.norm(m[:, None, :] - own[None, :, :], axis=2) <= radius
        new = (near[:, :, None] * own[None]).sum(1) / near.sum(1, keepdims=True)
        done = np.allclose(new, m, atol=1e-3)
        m = new
        if done:
            break
    support = (np.linalg.norm(m[:, None, :] - own[None, :, :], axis=2) <= radius).sum(1)
    order = np.lexsort((np.arange(len(m)), -support))  # most supported first, stable
    modes, sup = [], []
    for i in order:
        if all(np.linalg.norm(m[i] - q) > radius / 2 for q in modes):
            modes.append(m[i])
            sup.append(int(support[i]))
    return np.array(modes), np.array(sup, np.int64)


def choose_own_motion_mode(own: np.ndarray, predicted_own, radius: float, min_points: int,
                           moving_px: float, agree_px: float, min_share: float = 0.2,
                           last_own=None) -> np.ndarray:
    """(N,) bool: the figure points that are the fish, by the modes of their own motion.

    Modes supported by at least ``min_points`` points compete. Those that move clearly
    unlike the background (mode at least ``moving_px`` from zero) and hold at least
    ``min_share`` of the points are preferred: the diffuse cloud of dragged rock corners
    near zero is then left out. Among the competitors within ``agree_px`` of the predicted
    own motion (motion continuity: a crossing fish moves otherwise; all of them where none
    is) the most supported wins (a blur streak's few dragged corners form a weaker mode
    than the fish's own, and a lagging prediction lies nearer them), and its points are
    those within ``radius`` of it. All False: no mode has the support.

    ``last_own`` (continuity, ``TrackerConfig.figure_mode_continuity``): the own motion of
    the mode chosen on the last figure frame. Where supported modes lie within
    ``moving_px`` of it (a fish's own motion changes by less than "clearly moving" from
    one frame to the next), the most supported of them is the fish, moving or not (the
    nearest one instead followed 4–10-point modes off real track 4's fish, whose own
    mode held 20–70 points, frames 150–195), while the rule above, which prefers
    a moving mode, took a similar fish crossing a slowing target's box (real track 5,
    frames 97–103: the target ~1 px a frame in the near-zero cloud, the crossing fish's
    4–9 corners at 3–5 px a frame). The filter's velocity is no such reference: a lagging
    measurement drags it towards zero, while the last mode is the fish's own measured
    motion. The continuing mode gives way to the rule's choice where that holds more
    points (a continued mode of 4–12 corners led the box off real track 2's fish, 100 px
    long, frames 70–95, and off ``seagrass_approach`` seed 0's accelerating fish): it
    breaks the rule's ties, it does not outvote the fish. None (the first figure frame,
    after a loss): the rule above.
    """
    own = np.asarray(own, np.float64).reshape(-1, 2)
    out = np.zeros(len(own), bool)
    modes, support = own_motion_modes(own, radius)
    ok = support >= min_points
    if not ok.any():
        return out
    moving = ok & (np.linalg.norm(modes, axis=1) >= moving_px) & (support >= min_share * len(own))
    cand = np.flatnonzero(moving if moving.any() else ok)
    dist = np.linalg.norm(modes[cand] - np.asarray(predicted_own, np.float64), axis=1)
    pool = cand[dist < agree_px] if (dist < agree_px).any() else cand
    pd = np.linalg.norm(modes[pool] - np.asarray(predicted_own, np.float64), axis=1)
    best = pool[np.lexsort((pd, -support[pool]))[0]]
    if last_own is not None:
        d = np.linalg.norm(modes - np.asarray(last_own, np.float64), axis=1)
        cont = np.flatnonzero(ok & (d < moving_px))
        if len(cont):
            kept = cont[np.lexsort((d[cont], -support[cont]))[0]]
            if support[kept] >= support[best]:
                best = kept
    return np.linalg.norm(own - modes[best], axis=1) <= radius
