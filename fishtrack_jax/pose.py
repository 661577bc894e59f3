"""One frame's recognition step: match → Hough clusters → affine fits, as two compiled programs.

Thesis §3.3–3.4: the model's descriptors are matched to the frame's (ratio test), the matches
vote for poses in a Hough space, and an affine pose is fitted, cleaned and verified for each
of the ``n_clusters`` fullest clusters (``jax.vmap`` over the clusters). Only the shape- and
loop-determining settings are static; the float settings are traced, so changing them does not
recompile. The twin is :func:`fishtrack_torch.pose.pose_candidates`.

Two programs, not one, because of what each one's shape depends on: :func:`match_frame`
(the descriptor distances and the gather of each model keypoint's match) sees the model's
capacity C *and* the frame's K, while :func:`verify_matches` (Hough clustering and the
affine fits, ~90 % of the compile time: ~7 CPU-s of ~8 on this CPU) sees only C. A tracker
meets a few C (the model's capacity doubles with its keypoint count) and several K (window
sides, the whole frame's tiles); one fused program compiled ~8 s for every (C, K) pair
first met mid-run, the split compiles the costly part once per C. The values are the
fused program's bit for bit (``tests/test_hough_affine.py``): the gather is exact and
each program runs the same operations on the same arrays.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fishtrack.core.types import PoseCandidates

from . import executables
from .affine import fit_affine
from .hough import hough_clusters
from .matching import match_descriptors

__all__ = ["match_frame", "pose_candidates", "verify_matches"]


@functools.partial(jax.jit, static_argnames=("mutual",))
def match_frame(m_desc, m_valid, f_xy, f_scale, f_angle, f_desc, f_valid, ratio, *, mutual: bool):
    """The model's (C, D) descriptors matched to the frame's (K, D); each model keypoint's
    match gathered: (index (C,) int32, -1 none; valid (C,); its frame xy (C, 2), scale (C,),
    angle (C,))."""
    matches = match_descriptors(m_desc, m_valid, f_desc, f_valid, ratio, mutual=mutual)
    idx = jnp.clip(matches.index, 0, None)
    return matches.index, matches.valid, f_xy[idx], f_scale[idx], f_angle[idx]


@functools.partial(jax.jit, static_argnames=("orientation_bins", "min_votes", "max_iter", "min_inliers",
                                             "n_clusters"))
def verify_matches(m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, match_valid, model_centre, model_size,
                   residual_tol, scale_bin_octaves, location_bin_fraction, *, orientation_bins: int,
                   min_votes: int, max_iter: int, min_inliers: int, n_clusters: int):
    """Hough clusters of the C matches (model keypoint ↔ its gathered frame keypoint) and the
    verified affine of each: (votes, cluster ok, members, matrix, inliers, n_inliers, fit ok),
    fields of :class:`~fishtrack.core.types.PoseCandidates` with a leading (n_clusters,) axis."""
    clusters = hough_clusters(
        m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, match_valid, model_centre, model_size,
        n_clusters=n_clusters, orientation_bins=orientation_bins,
        scale_bin_octaves=scale_bin_octaves, location_bin_fraction=location_bin_fraction,
        min_votes=min_votes)
    fits = jax.vmap(lambda seed: fit_affine(m_xy, g_xy, seed, match_valid, residual_tol,
                                            max_iter=max_iter, min_inliers=min_inliers)
                    )(clusters.members)
    return (clusters.votes, clusters.ok, clusters.members, fits.matrix, fits.inliers, fits.n_inliers,
            fits.ok)


def pose_candidates(m_xy, m_scale, m_angle, m_desc, m_valid, f_xy, f_scale, f_angle, f_desc,
                    f_valid, model_centre, model_size, residual_tol, ratio, scale_bin_octaves,
                    location_bin_fraction, *, mutual: bool, orientation_bins: int,
                    min_votes: int, max_iter: int, min_inliers: int,
                    n_clusters: int) -> PoseCandidates:
    """Pose candidates of one frame (``m_*``: the model's (C, …) keypoints, ``f_*``: the
    frame's (K, …)); fields as :class:`~fishtrack.core.types.PoseCandidates` (matrix float32).

    :func:`match_frame` then :func:`verify_matches` (two compiled programs, the arrays stay on
    the device between them)."""
    index, valid, g_xy, g_scale, g_angle = _match_frame_persistent(
        m_desc, m_valid, f_xy, f_scale, f_angle, f_desc, f_valid, ratio, mutual=mutual)
    votes, ok, members, matrix, inliers, n_inliers, fit_ok = _verify_matches_persistent(
        m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, valid, model_centre, model_size, residual_tol,
        scale_bin_octaves, location_bin_fraction, orientation_bins=orientation_bins, min_votes=min_votes,
        max_iter=max_iter, min_inliers=min_inliers, n_clusters=n_clusters)
    return PoseCandidates(index, valid, votes, ok, members, matrix, inliers, n_inliers, fit_ok)


# The two programs kept in the compiled-program cache when it is on (the command line: a warm
# process loads them instead of tracing and lowering each shape again, ≈ 3 s a SIFT run;
# :mod:`fishtrack_jax.executables`: the same binaries, so the same values); with it off these
# are calls of the jitted functions above.
_match_frame_persistent = executables.persistent(match_frame, "pose_match_frame", ("mutual",))
_verify_matches_persistent = executables.persistent(
    verify_matches, "pose_verify_matches",
    ("orientation_bins", "min_votes", "max_iter", "min_inliers", "n_clusters"))
#: :func:`verify_matches` as :func:`pose_candidates` calls it (the backend's host match feeds it
#: the same arrays :func:`match_frame` gives: the same program, the same values).
verify_matches_persistent = _verify_matches_persistent

# The recompilation tests count compiled shapes of "the" pose op (``_cache_size``, as on a
# jitted function): the sum over its two programs.
pose_candidates._cache_size = lambda: match_frame._cache_size() + verify_matches._cache_size()  # type: ignore[attr-defined]
