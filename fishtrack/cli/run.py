"""``fishtrack run DIVE --out DIR``: track a recording and write the track, plot and video."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from ..tracks import Track


def add_tracking_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("jax", "torch"), default="jax",
                   help="perception backend (default: jax)")
    p.add_argument("--method", choices=("gabor", "sift"), default="gabor",
                   help="gabor: feature extraction (thesis ch. 2); sift: recognition (ch. 3)")
    p.add_argument("--batch-size", type=int, default=16, help="frames per perception call")
    p.add_argument("--estimator", choices=("ekf", "hold-last", "none"), default="ekf",
                   help="fusion: extended Kalman filter, the thesis's hold-last rule, or none")
    p.add_argument("--online", action="store_true",
                   help="report the forward (online) filter instead of the RTS smoother")
    p.add_argument("--no-sonar", action="store_true", help="ignore the dive's sonar capture")
    p.add_argument("--features", choices=("tuned", "thesis"), default="tuned",
                   help="Gabor-path preset: 'tuned' (zero-mean 4-orientation bank, default) or "
                        "'thesis' (the thesis's single filter, sigma_x=1, sigma_y=4, T=8, phi=pi/3)")
    p.add_argument("--gabor-config", type=pathlib.Path,
                   help="JSON written by 'fishtrack tune-gabor'; its Gabor settings replace "
                        "the preset's")
    p.add_argument("--fusion-params", type=pathlib.Path,
                   help="JSON written by 'fishtrack fit-fusion' (default: configured variances)")
    p.add_argument("--init-box", type=float, nargs=4, metavar=("X", "Y", "W", "H"),
                   help="initial fish box in frame 0, for --method sift only (default: truth "
                        "of a synthetic dive); to start elsewhere in your own video use "
                        "'fishtrack track VIDEO --box X Y W H --start FRAME'")
    p.add_argument("--no-video", action="store_true", help="skip the annotated video")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="track the fish in a dive folder",
                       description="Run the tracker (fishtrack.track) on a dive folder — a "
                                   "synthetic one or your own video with a metadata.json "
                                   "(see fishtrack.dive.create_dive_from_video) — and write "
                                   "track.csv, summary.json, track.png and annotated.mp4.")
    p.add_argument("dive", type=pathlib.Path, help="dive folder (with metadata.json)")
    p.add_argument("--out", type=pathlib.Path, required=True, help="output folder")
    add_tracking_options(p)
    p.set_defaults(func=run)


def tracking_kwargs(args: argparse.Namespace) -> dict:
    kw: dict = {"backend": args.backend, "method": args.method, "batch_size": args.batch_size,
                "estimator": args.estimator, "smooth": not args.online,
                "use_sonar": not args.no_sonar, "show_progress": not args.quiet}
    from ..core.config.features import FeatureConfig

    base = FeatureConfig.tuned() if args.features == "tuned" else FeatureConfig.thesis()
    kw["feature_config"] = base
    if args.gabor_config is not None:
        from ..tune_gabor import load_feature_config

        kw["feature_config"] = load_feature_config(args.gabor_config, base)
    if args.fusion_params is not None:
        from ..estimation_io import load_fusion_params

        kw["fusion_params"] = load_fusion_params(args.fusion_params)
    if args.init_box is not None:
        if args.method != "sift":
            raise ValueError(f"--init-box is used by --method sift only; --method {args.method} "
                             "finds the fish by itself and would ignore it (add --method sift, "
                             "or drop --init-box)")
        kw["init_box"] = tuple(args.init_box)
    return kw


def run_and_report(dive_path: pathlib.Path, out: pathlib.Path, kw: dict, *, video: bool,
                   quiet: bool) -> tuple[Track, dict]:
    from ..dive import open_dive
    from ..report import annotate_video, plot_track
    from ..tracker import evaluate, track, write_summary

    out.mkdir(parents=True, exist_ok=True)
    dive = open_dive(dive_path)
    tr = track(dive, **kw)
    tr.to_csv(out / "track.csv")
    summary: dict = {"dive": str(dive_path), **tr.info, "problems": tr.problems}
    if dive.truth is not None:
        summary["evaluation"] = evaluate(tr, dive)
    write_summary(out / "summary.json", summary)
    plot_track(tr, dive.truth, out / "track.png", title=f"{dive_path.name}: {tr.method}/{tr.backend}")
    if video:
        annotate_video(dive, tr, out / "annotated.mp4", show_progress=not quiet)
    return tr, summary


def print_summary(summary: dict, out: pathlib.Path) -> None:
    ev = summary.get("evaluation")
    print(f"frames: {summary['frames']}  perception: {summary['perception_fps']:.1f} frames/s  "
          f"sonar contacts: {summary['n_contacts']}")
    if ev:
        print(f"detection rate (side-on, fully visible): {ev['detection_rate']:.1%} "
              f"({int(ev['eligible_frames'])} frames); within 10% of length: "
              f"{ev['detection_within_10pct_rate']:.1%}")
        print(f"image-position error: median {ev['position_err_px_median']:.2f} px, "
              f"90th pct {ev['position_err_px_p90']:.2f} px "
              f"({ev['position_err_rel_median']:.1%} of fish length)")
        if "range_m_rmse" in ev:
            print(f"range RMSE {ev['range_m_rmse'] * 100:.1f} cm, bearing RMSE "
                  f"{ev['bearing_rad_rmse'] * 180 / 3.141592653589793:.2f} deg, depth RMSE "
                  f"{ev['depth_m_rmse'] * 100:.1f} cm; truth within 2σ: range "
                  f"{ev['range_m_within_2sd']:.0%}, bearing {ev['bearing_rad_within_2sd']:.0%}, "
                  f"depth {ev['depth_m_within_2sd']:.0%}")
    for p in summary.get("problems", [])[:10]:
        print(f"problem: {p}", file=sys.stderr)
    print(f"wrote {out}/track.csv, summary.json, track.png" +
          (", annotated.mp4" if (out / "annotated.mp4").exists() else ""))


def run(args: argparse.Namespace) -> int:
    hint = f"for a plain video use 'fishtrack track {args.dive} --box X Y W H --out DIR'"
    if args.dive.is_file() and args.dive.name != "metadata.json":
        raise ValueError(f"{args.dive} is a file, not a dive folder (a folder with "
                         f"metadata.json): {hint}")
    if not args.dive.exists() and args.dive.suffix:
        raise ValueError(f"{args.dive}: no such dive folder (a folder with metadata.json); {hint}")
    _, summary = run_and_report(args.dive, args.out, tracking_kwargs(args),
                                video=not args.no_video, quiet=args.quiet)
    print_summary(summary, args.out)
    return 0
