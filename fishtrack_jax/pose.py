"""One frame's recognition step as one jit-compiled call: match → Hough clusters → affine fits.

Thesis §3.3–3.4: the model's descriptors are matched to the frame's (ratio test), the matches
vote for poses in a Hough space, and an affine pose is fitted, cleaned and verified for each
of the ``n_clusters`` fullest clusters (``jax.vmap`` over the clusters). Only the shape- and
loop-determining settings are static; the float settings are traced, so changing them does not
recompile. The twin is :func:`fishtrack_torch.pose.pose_candidates`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fishtrack.core.types import PoseCandidates

from .affine import fit_affine
from .hough import hough_clusters
from .matching import match_descriptors

__all__ = ["pose_candidates"]


@functools.partial(jax.jit, static_argnames=("mutual", "orientation_bins", "min_votes",
                                             "max_iter", "min_inliers", "n_clusters"))
def pose_candidates(m_xy, m_scale, m_angle, m_desc, m_valid, f_xy, f_scale, f_angle, f_desc,
                    f_valid, model_centre, model_size, residual_tol, ratio, scale_bin_octaves,
                    location_bin_fraction, *, mutual: bool, orientation_bins: int,
                    min_votes: int, max_iter: int, min_inliers: int,
                    n_clusters: int) -> PoseCandidates:
    """Pose candidates of one frame (``m_*``: the model's (C, …) keypoints, ``f_*``: the
    frame's (K, …)); fields as :class:`~fishtrack.core.types.PoseCandidates` (matrix float32)."""
    matches = match_descriptors(m_desc, m_valid, f_desc, f_valid, ratio, mutual=mutual)
    idx = jnp.clip(matches.index, 0, None)
    g_xy, g_scale, g_angle = f_xy[idx], f_scale[idx], f_angle[idx]
    clusters = hough_clusters(
        m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, matches.valid, model_centre, model_size,
        n_clusters=n_clusters, orientation_bins=orientation_bins,
        scale_bin_octaves=scale_bin_octaves, location_bin_fraction=location_bin_fraction,
        min_votes=min_votes)
    fits = jax.vmap(lambda seed: fit_affine(m_xy, g_xy, seed, matches.valid, residual_tol,
                                            max_iter=max_iter, min_inliers=min_inliers)
                    )(clusters.members)
    return PoseCandidates(matches.index, matches.valid, clusters.votes, clusters.ok,
                          clusters.members, fits.matrix, fits.inliers, fits.n_inliers, fits.ok)
