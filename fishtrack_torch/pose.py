"""One frame's recognition step in torch: match → Hough clusters → affine fits (§3.3–3.4).

Twin of :func:`fishtrack_jax.pose.pose_candidates` (same arguments and outputs). The
clusters' fits are stacked on the device, so the caller reads everything back once per frame
(no per-cluster host syncs).
"""

from __future__ import annotations

import torch

from fishtrack.core.types import PoseCandidates

from .affine import fit_affine
from .hough import hough_clusters
from .matching import match_descriptors

__all__ = ["match_frame", "pose_candidates", "verify_matches"]


@torch.no_grad()
def match_frame(m_desc, m_valid, f_xy, f_scale, f_angle, f_desc, f_valid, ratio, *, mutual: bool):
    """The model's descriptors matched to the frame's, each match gathered (twin of
    :func:`fishtrack_jax.pose.match_frame`): (index, valid, xy, scale, angle), all (C, …)."""
    matches = match_descriptors(m_desc, m_valid, f_desc, f_valid, float(ratio), mutual=mutual)
    idx = matches.index.clamp_min(0).long()
    return matches.index, matches.valid, f_xy[idx], f_scale[idx], f_angle[idx]


@torch.no_grad()
def verify_matches(m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, match_valid, model_centre, model_size,
                   residual_tol, scale_bin_octaves, location_bin_fraction, *, orientation_bins: int,
                   min_votes: int, max_iter: int, min_inliers: int, n_clusters: int):
    """Hough clusters of the matches and each cluster's verified affine (twin of
    :func:`fishtrack_jax.pose.verify_matches`): (votes, cluster ok, members, matrix, inliers,
    n_inliers, fit ok), each with a leading (n_clusters,) axis."""
    clusters = hough_clusters(
        m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, match_valid, model_centre,
        float(model_size), n_clusters=n_clusters, orientation_bins=orientation_bins,
        scale_bin_octaves=float(scale_bin_octaves),
        location_bin_fraction=float(location_bin_fraction), min_votes=min_votes)
    fits = [fit_affine(m_xy, g_xy, seed, match_valid, float(residual_tol), max_iter=max_iter,
                       min_inliers=min_inliers) for seed in clusters.members]
    return (clusters.votes, clusters.ok, clusters.members, torch.stack([f.matrix for f in fits]),
            torch.stack([f.inliers for f in fits]), torch.stack([f.n_inliers for f in fits]),
            torch.stack([f.ok for f in fits]))


@torch.no_grad()
def pose_candidates(m_xy, m_scale, m_angle, m_desc, m_valid, f_xy, f_scale, f_angle, f_desc,
                    f_valid, model_centre, model_size, residual_tol, ratio, scale_bin_octaves,
                    location_bin_fraction, *, mutual: bool, orientation_bins: int,
                    min_votes: int, max_iter: int, min_inliers: int,
                    n_clusters: int) -> PoseCandidates:
    """Pose candidates of one frame; tensors in, tensors out (see the JAX twin).

    ``model_size``, ``residual_tol``, ``ratio`` and the bin settings are Python floats (host
    values: no device sync)."""
    index, valid, g_xy, g_scale, g_angle = match_frame(m_desc, m_valid, f_xy, f_scale, f_angle, f_desc,
                                                       f_valid, ratio, mutual=mutual)
    votes, ok, members, matrix, inliers, n_inliers, fit_ok = verify_matches(
        m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, valid, model_centre, model_size, residual_tol,
        scale_bin_octaves, location_bin_fraction, orientation_bins=orientation_bins, min_votes=min_votes,
        max_iter=max_iter, min_inliers=min_inliers, n_clusters=n_clusters)
    return PoseCandidates(index, valid, votes, ok, members, matrix, inliers, n_inliers, fit_ok)
