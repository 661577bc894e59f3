"""``fishtrack tune-gabor DIVE_OR_VIDEO --labels FILE --out gabor.json``: the command line of
:mod:`fishtrack.tune_gabor` (the fit of the Gabor stage to a user's labels)."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

from ..core.config.tuning import TuneConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune-gabor", help="fit the Gabor parameters to labelled frames",
                       description="Fit σx, σy, period, orientation and phase of the Gabor stage by "
                                   "gradient through a soft mirror of the feature path, to "
                                   "boxes/polygons of the fish (COCO JSON, CVAT XML or CSV "
                                   "frame,x,y,w,h[,label]; a synthetic dive's truth masks "
                                   "when --labels is left out). Prints the held-out "
                                   "detection rate before/after; writes JSON for "
                                   "'fishtrack run --gabor-config' (the preset when the fit "
                                   "does not detect more often).")
    p.add_argument("source", type=pathlib.Path, metavar="DIVE_OR_VIDEO",
                   help="a dive folder or a video file")
    p.add_argument("--labels", type=pathlib.Path, default=None,
                   help="label file (.json COCO, .xml CVAT, .csv); default: the dive's truth")
    p.add_argument("--out", type=pathlib.Path, required=True, help="output JSON")
    p.add_argument("--frames", type=int, default=8,
                   help="without --labels: visible frames to fit on and as many held out "
                        "(default 8)")
    p.add_argument("--max-steps", type=int, default=TuneConfig.max_steps,
                   help=f"optimiser steps per temperature (default {TuneConfig.max_steps})")
    p.add_argument("--features", choices=("tuned", "thesis"), default="tuned",
                   help="the preset to start from (default: tuned, the tracker's default)")
    p.add_argument("--backend", choices=("jax", "torch"), default="jax",
                   help="jax (optimistix BFGS, default) or torch (LBFGS)")
    p.add_argument("--figures", type=pathlib.Path, default=None,
                   help="prefix of the kernel/response PNGs (default: --out without .json)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..tune_gabor import tune_from_labels

    tune = dataclasses.replace(TuneConfig(), max_steps=int(args.max_steps))
    tune_from_labels(args.source, args.out, args.labels, preset=args.features,
                     dive_frames=int(args.frames), tune=tune, backend=args.backend,
                     figures=args.figures)
    return 0
