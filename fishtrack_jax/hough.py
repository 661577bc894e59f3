"""4-D Hough pose clustering of keypoint matches (thesis §3.4, Lowe 2004 §7.3).

Every match between a model keypoint (x_m, y_m, σ_m, θ_m) and a frame keypoint
(x_f, y_f, σ_f, θ_f) predicts a similarity pose of the model in the frame: rotation
Δθ = θ_f − θ_m, scale s = σ_f / σ_m, and the position of the model's reference point
c_f = x_f + s R(Δθ) (c_m − x_m). The pose space is binned broadly — 30° in orientation,
a factor 2 in scale, 0.25 × the maximum model dimension (at the predicted scale) in
location — and each match votes into the two closest bins of every dimension, 2⁴ = 16
votes. The fullest bin is the cluster; one with fewer than 3 entries is rejected.

Vectorised without a hash table: each vote's 4 integer bin coordinates are packed into
one int32 key, the keys are sorted, and each key's count is the width of its run
(``searchsorted`` left/right). Exact (no collisions), fixed-size, jit- and vmap-able.
The twin is :func:`fishtrack_torch.hough.hough_clusters`.

Angles must be measured in pixel coordinates (x right, y down: ``atan2(dy, dx)`` of the
image gradient, which is OpenCV's ``KeyPoint.angle`` in radians) so that a rotation of
the image content by +φ adds +φ to every keypoint angle.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from fishtrack.core.plans import HOUGH_INVALID_KEY, HOUGH_LOCATION_HALF, HOUGH_SCALE_HALF
from fishtrack.core.types import HoughCluster  # one definition for both backends

from fishtrack.core.equations import (HOUGH_LOCATION_BIN_FRACTION, HOUGH_MIN_VOTES, HOUGH_ORIENTATION_BIN_RAD,
                                     HOUGH_ORIENTATION_BINS, HOUGH_SCALE_BIN_OCTAVES)

__all__ = ["HoughCluster", "hough_cluster", "hough_clusters", "match_poses"]

#: Thesis §3.4's bins and vote floor; their one home is fishtrack.core.equations.
ORIENTATION_BIN = HOUGH_ORIENTATION_BIN_RAD
SCALE_BIN_OCTAVES = HOUGH_SCALE_BIN_OCTAVES
LOCATION_BIN_FRACTION = HOUGH_LOCATION_BIN_FRACTION
MIN_VOTES = HOUGH_MIN_VOTES
# The packed-key layout is a static plan shared with the twin backend.
_SCALE_HALF = HOUGH_SCALE_HALF
_LOC_HALF = HOUGH_LOCATION_HALF
_INVALID_KEY = HOUGH_INVALID_KEY


def match_poses(model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, model_centre):
    """Similarity pose predicted by each match (thesis eq. 3.16, Lowe 2004 §7.3).

    Args:
        model_xy, frame_xy: (M, 2) keypoint positions (x = column, y = row) in pixels.
        model_scale, frame_scale: (M,) keypoint σ in pixels, > 0.
        model_angle, frame_angle: (M,) keypoint orientations, radians.
        model_centre: (2,) reference point of the model (e.g. its box centre), pixels.

    Returns:
        (dtheta (M,) in [0, 2π), log2 scale (M,), predicted centre (M, 2)).
    """
    dtheta = jnp.mod(frame_angle - model_angle, 2 * jnp.pi)
    safe_m = jnp.where(model_scale > 0, model_scale, 1.0)
    ratio = frame_scale / safe_m
    log_s = jnp.log2(jnp.where(ratio > 0, ratio, 1.0))
    c, s = jnp.cos(dtheta), jnp.sin(dtheta)
    d = model_centre[None, :] - model_xy
    rot = jnp.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=-1)
    centre = frame_xy + (ratio * jnp.where(model_scale > 0, 1.0, 0.0))[:, None] * rot
    return dtheta, log_s, centre


def _vote_keys(model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, valid,
               model_centre, model_size, orientation_bins, scale_bin_octaves, location_bin_fraction):
    """(M, 16) packed int32 keys of every match's 16 votes (invalid: ``_INVALID_KEY``)."""
    dtheta, log_s, centre = match_poses(
        model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, model_centre
    )
    ok_pose = valid & (model_scale > 0) & (frame_scale > 0) & jnp.all(jnp.isfinite(centre), axis=-1)

    # Continuous bin coordinates; the two closest bins of u are floor(u - 1/2) and +1.
    uo = dtheta / (2 * jnp.pi / orientation_bins)
    us = log_s / scale_bin_octaves
    o0 = jnp.floor(uo - 0.5).astype(jnp.int32)
    s0 = jnp.floor(us - 0.5).astype(jnp.int32)
    two = jnp.arange(2, dtype=jnp.int32)
    ob = jnp.mod(o0[:, None] + two[None, :], orientation_bins)  # (M, 2)
    sb = s0[:, None] + two[None, :]  # (M, 2)
    # Location bins at each candidate scale bin's own (geometric centre) scale, so all
    # votes in one scale bin share one location grid.
    loc_w = location_bin_fraction * model_size * jnp.exp2((sb.astype(jnp.float32) + 0.5) * scale_bin_octaves)
    ux = centre[:, 0:1] / loc_w  # (M, 2)
    uy = centre[:, 1:2] / loc_w
    xb = jnp.floor(ux - 0.5).astype(jnp.int32)[:, :, None] + two[None, None, :]  # (M, S, 2)
    yb = jnp.floor(uy - 0.5).astype(jnp.int32)[:, :, None] + two[None, None, :]

    # All 16 combinations (o, s, x, y), x and y indexed by their scale bin.
    o16 = jnp.broadcast_to(ob[:, :, None, None, None], (ob.shape[0], 2, 2, 2, 2))
    s16 = jnp.broadcast_to(sb[:, None, :, None, None], o16.shape)
    x16 = jnp.broadcast_to(xb[:, None, :, :, None], o16.shape)
    y16 = jnp.broadcast_to(yb[:, None, :, None, :], o16.shape)
    in_range = (
        (jnp.abs(s16 + 0.5) < _SCALE_HALF) & (jnp.abs(x16 + 0.5) < _LOC_HALF) & (jnp.abs(y16 + 0.5) < _LOC_HALF)
    )
    key = ((o16 * (2 * _SCALE_HALF) + (s16 + _SCALE_HALF)) * (2 * _LOC_HALF) + (x16 + _LOC_HALF)) * (
        2 * _LOC_HALF
    ) + (y16 + _LOC_HALF)
    vote_ok = in_range & ok_pose[:, None, None, None, None]
    key = jnp.where(vote_ok, key, _INVALID_KEY).reshape(ob.shape[0], 16)

    return key


def hough_cluster(*args, **kwargs) -> HoughCluster:
    """Find the largest cluster of matches that agree on a model pose (thesis §3.4).

    :func:`hough_clusters` with ``n_clusters=1`` and the cluster axis dropped: same
    arguments (the 9 arrays, then ``orientation_bins``, ``scale_bin_octaves``,
    ``location_bin_fraction``, ``min_votes``), jit- and vmap-able.

    Returns:
        :class:`HoughCluster`; with no valid match, ``members`` all False, ``ok`` False.
    """
    return HoughCluster(*(f[0] for f in hough_clusters(*args, n_clusters=1, **kwargs)))


def _best_bin(key, taken, min_votes):
    """The fullest bin among the votes of matches not yet ``taken``."""
    key = jnp.where(taken[:, None], _INVALID_KEY, key)
    flat = key.reshape(-1)
    srt = jnp.sort(flat)
    count = jnp.searchsorted(srt, flat, side="right") - jnp.searchsorted(srt, flat, side="left")
    count = jnp.where(flat == _INVALID_KEY, 0, count).astype(jnp.int32)
    best = jnp.argmax(count)
    best_key = flat[best]
    votes = count[best]
    members = jnp.any(key == best_key, axis=1) & (votes > 0)
    per_o = (2 * _SCALE_HALF) * (2 * _LOC_HALF) ** 2
    o_best = best_key // per_o
    rest = best_key % per_o
    s_best = rest // (2 * _LOC_HALF) ** 2 - _SCALE_HALF
    rest = rest % (2 * _LOC_HALF) ** 2
    x_best = rest // (2 * _LOC_HALF) - _LOC_HALF
    y_best = rest % (2 * _LOC_HALF) - _LOC_HALF
    bin_ = jnp.stack([o_best, s_best, x_best, y_best]).astype(jnp.int32)
    ok = votes >= min_votes
    return HoughCluster(members=members & ok, votes=votes, bin=bin_, ok=ok)


@functools.partial(jax.jit, static_argnames=("n_clusters", "orientation_bins", "min_votes"))
def hough_clusters(
    model_xy: Float[Array, "M 2"],
    model_scale: Float[Array, " M"],
    model_angle: Float[Array, " M"],
    frame_xy: Float[Array, "M 2"],
    frame_scale: Float[Array, " M"],
    frame_angle: Float[Array, " M"],
    valid: Bool[Array, " M"],
    model_centre: Float[Array, "2"],
    model_size: Float[Array, ""],
    *,
    n_clusters: int = 3,
    orientation_bins: int = HOUGH_ORIENTATION_BINS,
    # traced (a 0-d array) inside the pose op's verification program, a float elsewhere
    scale_bin_octaves: float | Float[Array, ""] = SCALE_BIN_OCTAVES,
    location_bin_fraction: float | Float[Array, ""] = LOCATION_BIN_FRACTION,
    min_votes: int = MIN_VOTES,
) -> HoughCluster:
    """The ``n_clusters`` fullest pose clusters, largest first, with disjoint members.

    Lowe (2004 §7.3–7.4) verifies every cluster of ≥ 3 in turn, so a background cluster
    that outvotes the object does not hide it. Each round takes the fullest bin among
    the votes of matches not in an earlier cluster (so the clusters are disjoint, not
    the same matches seen through a neighbouring bin). Arguments as
    :func:`hough_cluster`; ``n_clusters`` (≥ 1) is static.

    Args:
        model_xy: (M, 2) model keypoint of each match, pixels.
        model_scale: (M,) its σ, pixels.
        model_angle: (M,) its orientation, radians.
        frame_xy: (M, 2) frame keypoint of each match, pixels.
        frame_scale: (M,) its σ, pixels.
        frame_angle: (M,) its orientation, radians.
        valid: (M,) bool, which rows are real matches.
        model_centre: (2,) model reference point (box centre), pixels.
        model_size: () maximum model dimension (box width or height), pixels, > 0.
        n_clusters: number of rounds (clusters returned), static.
        orientation_bins: number of orientation bins over 2π (12 ↔ 30°), static.
        scale_bin_octaves: scale bin width in octaves (1 ↔ factor 2).
        location_bin_fraction: location bin width / (model_size × predicted scale).
        min_votes: clusters with fewer votes are rejected, static.

    Returns:
        :class:`HoughCluster` with a leading (n_clusters,) axis on every field; a round
        with no valid match left has ``members`` all False, ``ok`` False.

    Raises:
        ValueError: ``n_clusters`` < 1, ``orientation_bins`` outside [2, 63] (the packed
            key is int32), or a capacity M < 1.
    """
    if n_clusters < 1:
        raise ValueError(f"n_clusters must be >= 1, got {n_clusters}")
    if orientation_bins < 2 or orientation_bins * (2 * _SCALE_HALF) * (2 * _LOC_HALF) ** 2 >= 2**31:
        raise ValueError(f"orientation_bins must be in [2, 63], got {orientation_bins}")
    if model_xy.ndim != 2 or model_xy.shape[0] < 1:
        raise ValueError(f"model_xy must be (M, 2) with M >= 1 (a fixed match capacity), got {model_xy.shape}")
    key = _vote_keys(model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, valid,
                     model_centre, model_size, orientation_bins, scale_bin_octaves, location_bin_fraction)
    taken = jnp.zeros(key.shape[0], bool)
    out = []
    for _ in range(n_clusters):  # static, small
        c = _best_bin(key, taken, min_votes)
        taken = taken | c.members
        out.append(c)
    return HoughCluster(*(jnp.stack(f) for f in zip(*out)))
