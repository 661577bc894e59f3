"""``fishtrack label VIDEO --frames 0,30,60 --out labels.json``: frame PNGs and a COCO
template to draw the fish on (:func:`fishtrack.tune_gabor.write_label_template`)."""

from __future__ import annotations

import argparse
import pathlib


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="write frame PNGs and a COCO template to label",
                       description="Write the chosen frames of a video (or dive) as PNGs and a "
                                   "COCO JSON listing them, to fill in with boxes or polygons "
                                   "of the fish in any COCO tool; a frame left without an "
                                   "annotation means 'no fish'. Then: fishtrack tune-gabor "
                                   "VIDEO --labels labels.json --out gabor.json.")
    p.add_argument("source", type=pathlib.Path, metavar="VIDEO", help="a video file or dive folder")
    p.add_argument("--frames", required=True, help="comma-separated frame indices, e.g. 0,30,60")
    p.add_argument("--out", type=pathlib.Path, required=True, help="the COCO JSON to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..tune_gabor import write_label_template

    try:
        idx = [int(v) for v in args.frames.split(",") if v.strip()]
    except ValueError as exc:
        raise ValueError(f"--frames {args.frames!r}: comma-separated ints expected") from exc
    out, pngs = write_label_template(args.source, idx, args.out)
    print(f"wrote {len(pngs)} frames to {pngs[0].parent} and the template {out}")
    return 0
