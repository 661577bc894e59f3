"""The camera and fish-prior options shared by ``fishtrack track`` and ``fishtrack run``.

Both commands take a plain video with no metadata file; the monocular range (eq. 5.8) then
needs a focal length (or field of view) and a fish length prior, which the user gives here or
the printed defaults supply. One declaration, so that the two commands cannot drift apart.
"""

from __future__ import annotations

import math

from ..core.config.camera import DEFAULT_HFOV_RAD, FishPrior


def add_camera_prior_options(group, *, fps_help: str) -> None:
    """Add ``--focal-px | --hfov-deg``, ``--fish-length-m``, ``--fish-length-sd-m`` and
    ``--fps`` to ``group`` (a parser or an argument group)."""
    cam = group.add_mutually_exclusive_group()
    cam.add_argument("--focal-px", type=float, help="camera focal length in pixels (eq. 5.8)")
    cam.add_argument("--hfov-deg", type=float,
                     help="camera horizontal field of view in water, degrees "
                          f"(default {math.degrees(DEFAULT_HFOV_RAD):g}, printed as such)")
    group.add_argument("--fish-length-m", type=float,
                       help=f"fish body length prior L, metres (default {FishPrior().length_m:g}, "
                            "printed as such)")
    group.add_argument("--fish-length-sd-m", type=float,
                       help="sd of L, metres (default 7.9%% of L, the thesis's §5.4 size spread)")
    group.add_argument("--fps", type=float, help=fps_help)


__all__ = ["add_camera_prior_options"]
