"""Argument handling for ``fishtrack synth`` (wired into `fishtrack.cli` by the lead)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..synth.presets import TRACKING_PRESETS
from ..synth.scenarios import SCENARIOS

__all__ = ["add_parser", "run", "parse_size"]


def parse_size(text: str) -> tuple[int, int]:
    """Parse "WxH" (e.g. "320x240") into (width, height).

    Raises:
        argparse.ArgumentTypeError: not two positive integers joined by "x".
    """
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 320x240, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size must be at least 16x16, got {text!r}")
    return w, h


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``synth`` sub-command to an ``argparse`` sub-parsers object."""
    tracking = ", ".join(f"{name} ({preset.description})"
                         for name, preset in sorted(TRACKING_PRESETS.items()))
    p = subparsers.add_parser(
        "synth",
        help="write a synthetic dive or tracking sequence (video and exact ground truth)",
        description="Render a synthetic dive folder (scenarios "
                    f"{', '.join(sorted(SCENARIOS))}: a largemouth-bass-like fish seen "
                    "through murky water, with metadata, per-frame truth and sonar), or a "
                    f"tracking sequence that looks like real footage (scenarios {tracking}: "
                    "video.mkv, truth.csv with every fish's box per frame, camera.csv with "
                    "the camera's homography per frame, sequence.json).",
    )
    p.add_argument("out", type=Path, help="folder to write")
    p.add_argument("--scenario", default="clear",
                   choices=sorted(SCENARIOS) + sorted(TRACKING_PRESETS),
                   help="dive scenario or tracking preset (default: clear)")
    p.add_argument("--seconds", type=float, default=None,
                   help="duration (default: 10 for dives, 4 for tracking presets)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--size", type=parse_size, default=None,
                   help="WxH: dives 320x240 (default, 30 Hz) or 640x480 (20 Hz); tracking "
                        "presets 640x360 (default) to 1920x1080")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (default: 20 for 640x480 dives, else 30)")
    p.add_argument("--no-sonar", dest="sonar", action="store_false",
                   help="do not write the sonar capture (dives only)")
    p.add_argument("--no-fish", dest="target_fish", action="store_false",
                   help="a dive without the target fish (dives only; no sonar capture): "
                        "to measure how often a detector reports a fish that is not there")
    p.add_argument("--workers", type=int, default=1,
                   help="processes rendering a dive's frames (default 1; the files are the "
                        "same for any number; pays off from a few hundred frames)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``fishtrack synth`` with parsed *args*. Returns the exit code."""
    from ..synth._make import make_dive

    progress = not getattr(args, "quiet", False)
    try:
        if args.scenario in TRACKING_PRESETS:
            from ..synth.sequence import write_tracking_sequence

            path = write_tracking_sequence(
                args.out, args.scenario, seed=args.seed,
                size=tuple(args.size) if args.size else (640, 360),
                seconds=4.0 if args.seconds is None else args.seconds, fps=args.fps,
                progress=progress)
        else:
            path = make_dive(args.out, scenario=args.scenario,
                             seconds=10.0 if args.seconds is None else args.seconds,
                             seed=args.seed,
                             size=tuple(args.size) if args.size else (320, 240),
                             fps=args.fps, sonar=args.sonar, progress=progress,
                             target_fish=getattr(args, "target_fish", True),
                             workers=getattr(args, "workers", 1))
    except (ValueError, OSError) as exc:
        print(f"fishtrack synth: error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0
