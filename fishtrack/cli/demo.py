"""``fishtrack demo``: synthesise a dive and track the fish in it, end to end.

Needs nothing but the installed package: the dive (video, sonar capture, truth) is made
on the spot by :func:`fishtrack.synth.make_dive`.
"""

from __future__ import annotations

import argparse
import pathlib

from .run import add_tracking_options, print_summary, run_and_report, tracking_kwargs


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="synthesise a dive and track the fish end to end",
                       description="Make a synthetic dive (video + sonar + truth), run the "
                                   "tracker on it and write track.csv, summary.json, "
                                   "track.png (track against truth) and annotated.mp4; print "
                                   "the detection rate and errors against truth.")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/demo"),
                   help="output folder (default: out/demo)")
    p.add_argument("--scenario", default="clear", help="synthetic scenario (default: clear)")
    p.add_argument("--seconds", type=float, default=10.0, help="dive length (default: 10 s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="320x240", help="WxH (default 320x240)")
    add_tracking_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..synth import make_dive
    from .synth import parse_size

    out: pathlib.Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    dive_path = make_dive(out / "dive", scenario=args.scenario, seconds=args.seconds,
                          seed=args.seed, size=parse_size(args.size), progress=not args.quiet)
    print(f"synthesised {dive_path} ({args.scenario}, {args.seconds:g} s)")
    _, summary = run_and_report(dive_path, out, tracking_kwargs(args), video=not args.no_video,
                                quiet=args.quiet)
    print_summary(summary, out)
    return 0
