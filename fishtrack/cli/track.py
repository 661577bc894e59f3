"""``fishtrack track VIDEO --box X Y W H --out DIR``: follow one fish through a user's own video.

The command line of :func:`fishtrack.video_tracking.track_video` (what it writes is
described there).
"""

from __future__ import annotations

import argparse
import pathlib

from ._camera_options import add_camera_prior_options
from ..video_tracking import track_video

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track", help="follow a fish through your own video (no metadata file needed)",
        description="Follow the fish inside --box through a video file (anything OpenCV "
                    "reads) or a folder of images, and write track.csv, an annotated video, "
                    "summary.png and summary.json to --out.")
    p.add_argument("video", type=pathlib.Path, help="video file or folder of images")
    p.add_argument("--box", type=float, nargs=4, required=True, metavar=("X", "Y", "W", "H"),
                   help="the fish in frame --start: top-left corner and size, pixels")
    p.add_argument("--start", type=int, default=0, help="first frame (default 0)")
    p.add_argument("--stop", type=int, default=None,
                   help="one past the last frame (default: to the end)")
    p.add_argument("--out", type=pathlib.Path, required=True, help="output folder")
    p.add_argument("--backend", choices=("jax", "torch"), default="jax",
                   help="perception backend (default: jax)")
    add_camera_prior_options(p, fps_help="frame rate for time_s (default: the container's; an image folder has none)")
    p.add_argument("--no-video", action="store_true", help="skip the annotated video")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    track_video(args.video, args.out, {
        "box": args.box, "start": args.start, "stop": args.stop, "backend": args.backend,
        "focal_px": args.focal_px, "hfov_deg": args.hfov_deg,
        "fish_length_m": args.fish_length_m, "fish_length_sd_m": args.fish_length_sd_m,
        "fps": args.fps, "video": not args.no_video}, show_progress=not args.quiet)
    return 0
