"""Ground truth of a synthetic dive frame: the row of ``truth.csv`` and the target's mask.

The columns are defined in `fishtrack.synth.make_dive`'s docstring; everything here is
computed from the exact pose the frame was rendered with and from the rendered masks.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..core.config.camera import CameraIntrinsics, FishPrior
from .fish import FishGeometry, FishPose, fish_axes, fish_points
from .trajectory import FishState

__all__ = ["FrameTruth", "truth_row", "mask_bbox", "blank_truth_row"]


class FrameTruth(NamedTuple):
    """Ground truth for one frame (see `fishtrack.synth.make_dive` for the definitions)."""

    row: dict
    mask: np.ndarray  # (H, W) bool, visible pixels of the target fish


def mask_bbox(mask: np.ndarray) -> tuple:
    """Tight (x, y, w, h) pixel box of a bool mask's True pixels; four NaNs when empty."""
    if not mask.any():
        return (math.nan,) * 4
    rows = np.nonzero(mask.any(axis=1))[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    return (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1),
            int(rows[-1] - rows[0] + 1))


def blank_truth_row(row: dict) -> dict:
    """The truth row of a frame without the target fish: ``frame`` and ``time_s`` kept,
    ``visible``, ``side_on`` and ``fully_visible`` 0, every other column NaN (blank in the
    CSV) — nothing describes a fish that was not rendered."""
    keep = {"frame", "time_s"}
    zero = {"visible", "side_on", "fully_visible"}
    return {k: (v if k in keep else 0 if k in zero else math.nan) for k, v in row.items()}


def truth_row(camera: CameraIntrinsics, geom: FishGeometry, fish: FishPrior, index: int,
              t: float, pose: FishPose, state: FishState, full_mask: np.ndarray,
              vis_mask: np.ndarray, side_on_min_abs_sin: float) -> dict:
    """One ``truth.csv`` row for the target fish rendered with *pose* (from *state*).

    Args:
        full_mask: (H, W) bool, the target's whole silhouette (occluded parts included).
        vis_mask: (H, W) bool, its visible pixels.
        side_on_min_abs_sin: ``side_on`` is 1 where |sin heading| exceeds this.
    """
    cam = camera
    C = pose.centre
    X, Y, Z = (float(v) for v in C)
    u, v = cam.project(C)
    # The body line lies on the flank that faces the camera.
    R = fish_axes(pose.heading, pose.pitch)
    side = 1.0 if float(np.dot(R[1], -C)) >= 0 else -1.0
    A = geom.body_semi_axes
    s_front = geom.body_band_front_s
    l_front = side * A[1] * math.sqrt(max(0.0, 1.0 - (s_front / A[0]) ** 2))
    s_tl = geom.tail_line_s
    beat = pose.tail_beat

    def on_tail(s_: float, z_: float) -> list[float]:
        """Fish-local point at (s_, z_) of the yawed tail plane."""
        ds = s_ - geom.peduncle_start_s
        return [geom.peduncle_start_s + ds * math.cos(beat), ds * math.sin(beat), z_]

    pts = np.array([
        on_tail(s_tl, -geom.tail_half_height),   # tail line top
        on_tail(s_tl, geom.tail_half_height),    # tail line bottom
        [s_front, l_front, 0.0],                 # body line front end
        on_tail(s_tl, 0.0),                      # body line rear end (meets tail line)
        [geom.snout_s, 0.0, 0.0],                # snout
        on_tail(geom.tail_tip_s, 0.0),           # tail tip
    ])
    cam_pts = fish_points(pose, pts)
    uv = cam.project(cam_pts)
    length_px = float(np.linalg.norm(uv[4] - uv[5]))
    tail_length_px = float(np.linalg.norm(uv[0] - uv[1]))
    x_mid = 0.5 * (cam_pts[2, 0] + cam_pts[3, 0])
    body_width_px = cam.focal_px * fish.body_line_width_m / x_mid
    visible = bool(vis_mask.any())
    touches_border = bool(full_mask[0].any() or full_mask[-1].any()
                          or full_mask[:, 0].any() or full_mask[:, -1].any())
    fully_visible = visible and not touches_border and bool(
        np.array_equal(full_mask, vis_mask))
    bbox = mask_bbox(full_mask)
    heading = float(state.heading_rad[0])
    return {
        "frame": index,
        "time_s": t,
        "visible": int(visible),
        "x_px": float(u),
        "y_px": float(v),
        "range_m": math.sqrt(X * X + Y * Y + Z * Z),
        "bearing_rad": math.atan2(Y, X),
        "depth_m": Z,
        "heading_rad": heading,
        "length_px": length_px,
        "side_on": int(abs(math.sin(heading)) > side_on_min_abs_sin),
        "fully_visible": int(fully_visible),
        "bbox_x": bbox[0], "bbox_y": bbox[1], "bbox_w": bbox[2], "bbox_h": bbox[3],
        "x_cam_m": X, "y_cam_m": Y, "z_cam_m": Z,
        "tail_x0": float(uv[0, 0]), "tail_y0": float(uv[0, 1]),
        "tail_x1": float(uv[1, 0]), "tail_y1": float(uv[1, 1]),
        "body_x0": float(uv[2, 0]), "body_y0": float(uv[2, 1]),
        "body_x1": float(uv[3, 0]), "body_y1": float(uv[3, 1]),
        "tail_length_px": tail_length_px,
        "body_width_px": body_width_px,
        "pitch_rad": float(state.pitch_rad[0]),
        "tail_beat_rad": beat,
    }
