"""Fish sprites for the tracking presets: the ray-cast fish of `fishtrack.synth.fish`, seen
side-on, pre-rendered once per tail-beat phase with antialiased alpha, and a mip pyramid of
each so that a fish of any image size is warped from a level within a factor 2 of it.

A sequence places a sprite with a 3×3 transform per frame (similarity for the fish's own
position, heading and size, times the camera's shake and perspective), which is exact for a
planar fish and fast (one small `cv2.warpPerspective` per fish and frame).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import cv2
import numpy as np

from ..core.config.camera import FishPrior
from ..core.config.synthetic_dive import FishLook, FishProportions
from .fish import FishGeometry, FishPose, fish_bbox_points, render_fish

__all__ = ["FishSprite", "fish_sprite", "level_for_scale"]

#: Rays per sprite pixel along each axis (antialiased silhouette and bands).
_SPRITE_SUPERSAMPLE = 2
#: Distance of the virtual sprite camera, metres: far enough that the side view is nearly
#: orthographic (the fish is 5 cm thick, so perspective changes sizes by < 2 %).
_SPRITE_DISTANCE_M = 3.0
#: Empty border around the fish in the sprite, pixels (bilinear warps read one beyond).
_SPRITE_BORDER_PX = 2
#: Pyramid levels stop when the sprite's length falls below this many pixels.
_MIN_LEVEL_LENGTH_PX = 6.0


class FishSprite(NamedTuple):
    """Pre-rendered side views of one fish.

    Attributes:
        levels: per mip level ℓ, an array (phases, h, w, 4) float32: premultiplied linear RGB
            and alpha (coverage in [0, 1]); level ℓ is level 0 halved ℓ times (`cv2.pyrDown`).
        centre: the body centre's (x, y) in level-0 pixels (the fish's reference point).
        length_px: the fish's length (snout to tail tip) in level-0 pixels.
        snout_right: the snout points to +x (the sprite faces right), back up.
    """

    levels: tuple[np.ndarray, ...]
    centre: tuple[float, float]
    length_px: float
    snout_right: bool = True

    @property
    def phases(self) -> int:
        """Number of tail-beat phases."""
        return self.levels[0].shape[0]


def level_for_scale(scale: float, n_levels: int) -> int:
    """The mip level to warp from for a level-0 scale factor *scale* (image px per sprite
    px): the finest level whose own scale factor ``scale · 2^ℓ`` is at most 1 … unless that
    is finer than 0.5 (then a coarser level, so that bilinear sampling does not alias)."""
    if scale >= 1.0:
        return 0
    return int(min(n_levels - 1, math.floor(math.log2(1.0 / scale))))


@functools.lru_cache(maxsize=16)
def fish_sprite(look: FishLook, proportions: FishProportions, length_px: int, phases: int,
                beat_amplitude_rad: float, prior: FishPrior = FishPrior()) -> FishSprite:
    """Render (once, cached) the sprite of a fish *length_px* long at level 0, with *phases*
    tail-beat phases evenly spaced over a beat (yaw ±*beat_amplitude_rad*); *prior* sets
    the tail's height and the body line's width."""
    if length_px < 4 or phases < 1:
        raise ValueError(f"sprite length must be >= 4 px and phases >= 1, got "
                         f"{length_px}, {phases}")
    geom = FishGeometry.from_prior(prior, proportions)
    d = _SPRITE_DISTANCE_M
    f = float(length_px) * d / prior.length_m
    # Side-on: heading +90° puts the snout towards +Y (image right), the back up (−Z).
    corners = fish_bbox_points(geom)                  # fish-local (s, l, z)
    # Fish-local (s, l, z) → camera (X = d − l, Y = s, Z = z) for heading +90°, pitch 0.
    u = f * corners[:, 0] / (d - corners[:, 1])
    v = f * corners[:, 2] / (d - corners[:, 1])
    b = _SPRITE_BORDER_PX
    cx = -float(u.min()) + b
    cy = -float(v.min()) + b
    w = int(math.ceil(float(u.max()) + cx + b))
    h = int(math.ceil(float(v.max()) + cy + b))
    S = _SPRITE_SUPERSAMPLE
    us = (np.arange(w * S) + 0.5) / S - 0.5
    vs = (np.arange(h * S) + 0.5) / S - 0.5
    dirs = np.empty((h * S, w * S, 3))
    dirs[..., 0] = 1.0
    dirs[..., 1] = ((us - cx) / f)[None, :]
    dirs[..., 2] = ((vs - cy) / f)[:, None]
    stack = np.zeros((phases, h, w, 4), np.float32)
    for k in range(phases):   # a handful of phases, each one vectorised ray cast
        beat = beat_amplitude_rad * math.sin(2 * math.pi * k / phases)
        layer = render_fish(geom, FishPose(np.array([d, 0.0, 0.0]), math.pi / 2, 0.0, beat),
                            dirs, 1.0, look)
        hit = layer.hit.astype(np.float64)
        rgb = layer.rgb * hit[..., None]
        stack[k, ..., :3] = rgb.reshape(h, S, w, S, 3).mean(axis=(1, 3))
        stack[k, ..., 3] = hit.reshape(h, S, w, S).mean(axis=(1, 3))
    levels = [stack]
    length = float(length_px)
    while length / 2.0 >= _MIN_LEVEL_LENGTH_PX and min(levels[-1].shape[1:3]) >= 8:
        prev = levels[-1]
        levels.append(np.stack([cv2.pyrDown(prev[k]) for k in range(phases)]))
        length /= 2.0
    for level in levels:
        level.setflags(write=False)
    # The body centre projects to (cx, cy) (Y = 0, Z = 0).
    return FishSprite(tuple(levels), (cx, cy), float(length_px))
