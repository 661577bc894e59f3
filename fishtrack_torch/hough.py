"""4-D Hough pose clustering of keypoint matches (thesis §3.4, Lowe 2004 §7.3).

Torch twin of :mod:`fishtrack_jax.hough` (see there for the method): each match votes
into the 2 closest bins of orientation (30°), scale (factor 2) and location
(0.25 × model size at the bin's scale) — 16 votes — the votes' packed int32 keys are
sorted and counted by ``searchsorted``, and the fullest bin wins if it holds ≥ 3.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from fishtrack.core.plans import HOUGH_INVALID_KEY, HOUGH_LOCATION_HALF, HOUGH_SCALE_HALF
from fishtrack.core.types import HoughCluster  # one definition for both backends

__all__ = ["HoughCluster", "hough_cluster", "hough_clusters", "match_poses"]

ORIENTATION_BIN = math.pi / 6
SCALE_BIN_OCTAVES = 1.0
LOCATION_BIN_FRACTION = 0.25
MIN_VOTES = 3
# The packed-key layout is a static plan shared with the twin backend.
_SCALE_HALF = HOUGH_SCALE_HALF
_LOC_HALF = HOUGH_LOCATION_HALF
_INVALID_KEY = HOUGH_INVALID_KEY


def match_poses(model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, model_centre):
    """Similarity pose predicted by each match: (dtheta in [0, 2π), log2 s, centre (M, 2))."""
    dtheta = torch.remainder(frame_angle - model_angle, 2 * math.pi)
    ones = torch.ones_like(model_scale)
    safe_m = torch.where(model_scale > 0, model_scale, ones)
    ratio = frame_scale / safe_m
    log_s = torch.log2(torch.where(ratio > 0, ratio, ones))
    c, s = torch.cos(dtheta), torch.sin(dtheta)
    d = model_centre[None, :] - model_xy
    rot = torch.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], dim=-1)
    centre = frame_xy + (ratio * (model_scale > 0).float())[:, None] * rot
    return dtheta, log_s, centre


def hough_cluster(*args, **kwargs) -> HoughCluster:
    """Find the largest cluster of matches that agree on a model pose (thesis §3.4).

    :func:`hough_clusters` with ``n_clusters=1`` and the cluster axis dropped; same
    arguments and result as :func:`fishtrack_jax.hough.hough_cluster`.
    """
    return HoughCluster(*(f[0] for f in hough_clusters(*args, n_clusters=1, **kwargs)))


def _vote_keys(model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, valid,
               model_centre, model_size, orientation_bins, scale_bin_octaves, location_bin_fraction):
    """(M, 16) packed int64 keys of every match's 16 votes (invalid: ``_INVALID_KEY``)."""
    dev = model_xy.device if isinstance(model_xy, torch.Tensor) else None
    f = lambda t: torch.as_tensor(t, dtype=torch.float32, device=dev)  # noqa: E731
    model_xy, model_scale, model_angle = f(model_xy), f(model_scale), f(model_angle)
    frame_xy, frame_scale, frame_angle = f(frame_xy), f(frame_scale), f(frame_angle)
    model_centre, model_size = f(model_centre), f(model_size)
    valid = torch.as_tensor(valid, device=model_xy.device).bool()
    m = model_xy.shape[0]
    dtheta, log_s, centre = match_poses(
        model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, model_centre
    )
    ok_pose = valid & (model_scale > 0) & (frame_scale > 0) & torch.isfinite(centre).all(-1)

    uo = dtheta / (2 * math.pi / orientation_bins)
    us = log_s / scale_bin_octaves
    two = torch.arange(2, dtype=torch.int64, device=model_xy.device)
    o0 = torch.floor(uo - 0.5).long()
    s0 = torch.floor(us - 0.5).long()
    ob = torch.remainder(o0[:, None] + two[None, :], orientation_bins)
    sb = s0[:, None] + two[None, :]
    loc_w = location_bin_fraction * model_size * torch.exp2((sb.float() + 0.5) * scale_bin_octaves)
    ux = centre[:, 0:1] / loc_w
    uy = centre[:, 1:2] / loc_w
    xb = torch.floor(torch.nan_to_num(ux - 0.5)).long()[:, :, None] + two[None, None, :]
    yb = torch.floor(torch.nan_to_num(uy - 0.5)).long()[:, :, None] + two[None, None, :]

    shape = (m, 2, 2, 2, 2)
    o16 = ob[:, :, None, None, None].expand(shape)
    s16 = sb[:, None, :, None, None].expand(shape)
    x16 = xb[:, None, :, :, None].expand(shape)
    y16 = yb[:, None, :, None, :].expand(shape)
    in_range = (
        ((s16 * 2 + 1).abs() < 2 * _SCALE_HALF) & ((x16 * 2 + 1).abs() < 2 * _LOC_HALF) & ((y16 * 2 + 1).abs() < 2 * _LOC_HALF)
    )
    key = ((o16 * (2 * _SCALE_HALF) + (s16 + _SCALE_HALF)) * (2 * _LOC_HALF) + (x16 + _LOC_HALF)) * (
        2 * _LOC_HALF
    ) + (y16 + _LOC_HALF)
    vote_ok = in_range & ok_pose[:, None, None, None, None]
    key = torch.where(vote_ok, key, torch.full_like(key, _INVALID_KEY)).reshape(m, 16)

    return key


def _best_bin(key, taken, min_votes):
    """The fullest bin among the votes of matches not yet ``taken``."""
    key = torch.where(taken[:, None], torch.full_like(key, _INVALID_KEY), key)
    flat = key.reshape(-1)
    srt, _ = torch.sort(flat)
    count = torch.searchsorted(srt, flat, right=True) - torch.searchsorted(srt, flat, right=False)
    count = torch.where(flat == _INVALID_KEY, torch.zeros_like(count), count)
    best = torch.argmax(count)  # first maximum, as jnp.argmax
    best_key = flat[best]
    votes = count[best]
    members = (key == best_key).any(dim=1) & (votes > 0)
    per_o = (2 * _SCALE_HALF) * (2 * _LOC_HALF) ** 2
    o_best = best_key // per_o
    rest = best_key % per_o
    s_best = rest // (2 * _LOC_HALF) ** 2 - _SCALE_HALF
    rest = rest % (2 * _LOC_HALF) ** 2
    x_best = rest // (2 * _LOC_HALF) - _LOC_HALF
    y_best = rest % (2 * _LOC_HALF) - _LOC_HALF
    bin_ = torch.stack([o_best, s_best, x_best, y_best]).to(torch.int32)
    ok = votes >= min_votes
    return HoughCluster(members=members & ok, votes=votes.to(torch.int32), bin=bin_, ok=ok)


def hough_clusters(
    model_xy: Float[Tensor, "M 2"],
    model_scale: Float[Tensor, " M"],
    model_angle: Float[Tensor, " M"],
    frame_xy: Float[Tensor, "M 2"],
    frame_scale: Float[Tensor, " M"],
    frame_angle: Float[Tensor, " M"],
    valid: Bool[Tensor, " M"],
    model_centre: Float[Tensor, "2"],
    model_size: float | Float[Tensor, ""],
    *,
    n_clusters: int = 3,
    orientation_bins: int = round(2 * math.pi / ORIENTATION_BIN),
    scale_bin_octaves: float = SCALE_BIN_OCTAVES,
    location_bin_fraction: float = LOCATION_BIN_FRACTION,
    min_votes: int = MIN_VOTES,
) -> HoughCluster:
    """The ``n_clusters`` fullest disjoint pose clusters, largest first.

    Same arguments and result as :func:`fishtrack_jax.hough.hough_clusters`.
    """
    if n_clusters < 1:
        raise ValueError(f"n_clusters must be >= 1, got {n_clusters}")
    if orientation_bins < 2 or orientation_bins * (2 * _SCALE_HALF) * (2 * _LOC_HALF) ** 2 >= 2**31:
        raise ValueError(f"orientation_bins must be in [2, 63], got {orientation_bins}")
    shape = tuple(torch.as_tensor(model_xy).shape)
    if len(shape) != 2 or shape[0] < 1:
        raise ValueError(f"model_xy must be (M, 2) with M >= 1 (a fixed match capacity), got {shape}")
    key = _vote_keys(model_xy, model_scale, model_angle, frame_xy, frame_scale, frame_angle, valid,
                     model_centre, model_size, orientation_bins, scale_bin_octaves, location_bin_fraction)
    taken = torch.zeros(key.shape[0], dtype=torch.bool, device=key.device)
    out = []
    for _ in range(n_clusters):
        c = _best_bin(key, taken, min_votes)
        taken = taken | c.members
        out.append(c)
    return HoughCluster(*(torch.stack(list(f)) for f in zip(*out)))
