"""Argument handling for ``fishtrack synth`` (wired into `fishtrack.cli` by the lead)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .scenarios import SCENARIOS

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
    p = subparsers.add_parser(
        "synth",
        help="write a synthetic dive (video, metadata, ground truth, sonar)",
        description="Render a synthetic dive folder: a largemouth-bass-like fish seen "
                    "through murky water, with exact per-frame ground truth.",
    )
    p.add_argument("out", type=Path, help="dive folder to write")
    p.add_argument("--scenario", default="clear", choices=sorted(SCENARIOS),
                   help="scenario preset (default: clear)")
    p.add_argument("--seconds", type=float, default=10.0, help="duration (default: 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--size", type=parse_size, default=(320, 240),
                   help="WxH, e.g. 320x240 (30 Hz preset) or 640x480 (20 Hz preset)")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (default: 20 for 640x480, else 30)")
    p.add_argument("--no-sonar", dest="sonar", action="store_false",
                   help="do not write the sonar capture")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``fishtrack synth`` with parsed *args*. Returns the exit code."""
    from ._make import make_dive

    try:
        path = make_dive(args.out, scenario=args.scenario, seconds=args.seconds,
                         seed=args.seed, size=tuple(args.size), fps=args.fps,
                         sonar=args.sonar, progress=not getattr(args, "quiet", False))
    except (ValueError, OSError) as exc:
        print(f"fishtrack synth: error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0
