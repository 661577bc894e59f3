"""``fishtrack run DIVE_OR_LIST… --out DIR``: track recordings, write tracks, plots and videos.

One recording given as a folder is written into ``DIR`` itself (as before); several, or a
list file, each into ``DIR/<name>/``. The work is done by :mod:`fishtrack.batch`: chunked,
resumable, atomic output, decoding ahead, optionally on a Dask cluster (README, "Batch
reprocessing"). The exit status is the number of recordings that failed (at most 125).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from ..core.config.batch import BatchConfig
from ._camera_options import add_camera_prior_options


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
    p.add_argument("--sonar-offset", type=float, metavar="S",
                   help="seconds added to the sonar's clock to bring it onto the video's "
                        "(replaces the metadata's sonar.time_offset_s; a recording whose clocks "
                        "do not overlap gets a problem line suggesting a value)")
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
    p = sub.add_parser("run", help="track the fish in dive folders (one or a season of them)",
                       description="Run the tracker (fishtrack.track) on dive folders — "
                                   "synthetic ones or your own videos with a metadata.json "
                                   "(see fishtrack.dive.create_dive_from_video) — and write "
                                   "track.parquet, track.csv, summary.json, track.png and "
                                   "annotated.mp4 per recording. Output is chunked and "
                                   "resumable: the same command again continues where a "
                                   "killed run stopped. Exit status: the number of "
                                   "recordings that failed (0: all ran).")
    p.add_argument("recordings", type=pathlib.Path, nargs="+", metavar="DIVE_OR_LIST",
                   help="dive folder (with metadata.json), a plain video (camera and fish "
                        "prior from the options below), or a text file listing them one per "
                        "line ('#' comments)")
    p.add_argument("--out", type=pathlib.Path, required=True,
                   help="output folder: the recording's own for one dive folder, else "
                        "one subfolder per recording")
    add_tracking_options(p)
    pv = p.add_argument_group("plain videos (no metadata.json; ignored for dive folders)")
    add_camera_prior_options(pv, fps_help="frame rate (default: the container's)")
    p.add_argument("--chunk-frames", type=int, default=None, metavar="N",
                   help="frames of perception output per saved chunk (default "
                        f"{BatchConfig().chunk_frames}; rounded up to whole batches)")
    p.add_argument("--stage2-chunk-rows", type=int, default=None, metavar="N",
                   help="measurement rows of the EKF's forward pass per chunk stored on disk "
                        f"during estimation (default {BatchConfig().stage2_chunk_rows}; the "
                        "result does not depend on it)")
    p.add_argument("--cpu-devices", type=int, metavar="N",
                   help="split each perception batch over N JAX CPU devices (the outputs do "
                        "not change; default for --method gabor: one per core, shared among "
                        "--workers, or $JAX_NUM_CPU_DEVICES when set; for sift: JAX's one); "
                        "GPUs are always all used")
    p.add_argument("--force", action="store_true",
                   help="replace a run with other settings in an output folder "
                        "(default: refuse)")
    p.add_argument("--json-progress", action="store_true",
                   help="progress as one JSON object per line on stdout (fields: README, "
                        "'Batch reprocessing'); the human summary is not printed")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N",
                   help="run the recordings on a Dask LocalCluster of N worker processes")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the recordings on the Dask cluster of this scheduler (its "
                        "workers must see --out)")
    p.set_defaults(func=run)


def tracking_kwargs(args: argparse.Namespace) -> dict:
    kw: dict = {"backend": args.backend, "method": args.method, "batch_size": args.batch_size,
                "estimator": args.estimator, "smooth": not args.online,
                "use_sonar": not args.no_sonar, "show_progress": not args.quiet}
    if getattr(args, "sonar_offset", None) is not None:  # read where the recording is opened
        kw["sonar_offset_s"] = float(args.sonar_offset)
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


def print_summary(summary: dict, out: pathlib.Path) -> None:
    assumed = summary.get("assumed")
    if assumed:  # a plain video: say what the ranges rest on, as 'fishtrack track' does
        cam, fish = assumed["camera"], assumed["fish"]
        print(f"camera: focal length {cam['focal_px']:.1f} px = {cam['hfov_deg']:.1f} deg "
              f"horizontal field of view, from {cam['source']}")
        print(f"fish length prior: {fish['length_m']:.3f} m, sd {fish['length_sd_m']:.3f} m, "
              f"from {fish['source']}")
        print(f"fps: {assumed['fps']:g} from {assumed['fps_source']}")
    ev = summary.get("evaluation")
    fps = summary.get("perception_fps", (summary.get("run") or {}).get("perception_fps"))
    fps_text = f"{fps:.1f} frames/s" if fps else "reused (no frame computed in this run)"
    print(f"frames: {summary['frames']}  perception: {fps_text}  "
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
    if "tracked_frames" in summary:
        lost = summary.get("lost_from_frame")
        print(f"tracked {summary['tracked_frames']} of {summary['frames']} frames"
              + (f", lost from frame {lost}" if lost is not None else ""))
    warning = (summary.get("consistency") or {}).get("warning")
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    for p in summary.get("problems", [])[:10]:
        print(f"problem: {p}", file=sys.stderr)
    if "outputs" in summary:
        print(f"wrote {out}/: {', '.join(summary['outputs'])}")
    else:
        print(f"wrote {out}/track.csv, summary.json, track.png" +
              (", innovations.png" if (out / "innovations.png").exists() else "") +
              (", annotated.mp4" if (out / "annotated.mp4").exists() else ""))


def checksums_ahead(paths) -> int:
    """Start the SHA-256 of the recordings' input files (the resume fingerprint needs them
    before the first frame) in a background thread, before JAX is imported and started: the
    60 s 320×240 dive's 267 MB video takes ≈ 0.5 s, which then overlaps the start-up instead
    of following it (:func:`fishtrack.atomic.prefetch_sha256`; the runner takes each result
    when the file has not changed since). Dive folders (their metadata.json and the video,
    sonar capture and truth files it names) and plain videos; anything that cannot be read
    here is left to the runner, which reads and reports it as before. Returns the files
    queued."""
    import json

    from ..atomic import prefetch_sha256
    from ..batch.recordings import VIDEO_SUFFIXES

    files: list[pathlib.Path] = []
    for p in map(pathlib.Path, paths):
        try:
            if p.is_dir() or p.name == "metadata.json":
                folder = p if p.is_dir() else p.parent
                meta = json.loads((folder / "metadata.json").read_text())
                files.append(folder / "metadata.json")
                sonar = meta.get("sonar") if isinstance(meta.get("sonar"), dict) else {}
                for rel in (meta.get("video"), sonar.get("capture"), meta.get("truth"),
                            meta.get("sonar_truth")):
                    if isinstance(rel, str) and rel:
                        files.append(folder / rel)
            elif p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
                files.append(p)
        except (OSError, ValueError, AttributeError):
            continue
    return prefetch_sha256(files)


def run(args: argparse.Namespace) -> int:
    from ..batch import expand_recordings, run_batch
    from ..batch.recordings import is_list_file
    from ..progress import RunProgress

    if args.scheduler is None:  # this process opens the recordings (not a cluster's workers)
        checksums_ahead(args.recordings)

    if getattr(args, "traceback", False):  # a failed recording prints its whole trace
        import os

        os.environ["FISHTRACK_TRACEBACK"] = "1"
    if args.cpu_devices is not None and args.cpu_devices < 1:
        raise ValueError(f"--cpu-devices must be >= 1, got {args.cpu_devices}")
    bcfg = BatchConfig(**{k: v for k, v in (("chunk_frames", args.chunk_frames),
                                            ("stage2_chunk_rows", args.stage2_chunk_rows),
                                            ("cpu_devices", args.cpu_devices))
                          if v is not None})
    if args.scheduler is None and (bcfg.cpu_devices is not None or args.method == "gabor"):
        # JAX's CPU device count, before anything runs JAX (run_batch would set it too, but
        # the recordings are opened below first); sift keeps JAX's one unless asked
        from ..batch.devices import use_cpu_devices

        use_cpu_devices(bcfg.cpu_devices, workers=args.workers)
    kw = tracking_kwargs(args)
    kw["show_progress"] = False
    kw["plain_video"] = {"focal_px": args.focal_px, "hfov_deg": args.hfov_deg,
                         "fish_length_m": args.fish_length_m,
                         "fish_length_sd_m": args.fish_length_sd_m, "fps": args.fps,
                         "backend": args.backend}
    recs = expand_recordings(args.recordings)
    single = len(args.recordings) == 1 and not is_list_file(args.recordings[0]) and len(recs) == 1
    mode = "quiet" if args.quiet else ("json" if args.json_progress else "bars")
    total = 0
    if mode != "quiet":  # the overall total (bar, ETA); a recording that cannot open counts 0
        from ..dive import open_dive

        from ..batch.recordings import VIDEO_SUFFIXES
        from ..video import VideoReader

        for r in recs:
            try:
                if r.path.is_file() and r.path.suffix.lower() in VIDEO_SUFFIXES:
                    total += int(VideoReader(r.path).n_frames or 0)
                else:
                    total += int(open_dive(r.path).n_frames or 0)
            except Exception:  # noqa: BLE001 - the runner reports it, with the reason
                pass
    reporter = RunProgress(mode, total, overall=not single, interval_s=bcfg.progress_interval_s)
    failed: list = []

    def on_result(res) -> None:
        if not res.ok:
            failed.append(res)
            where = "" if single else f"{res.name}: "
            msg = res.message if res.message.startswith(res.name) else where + res.message
            print(f"fishtrack run: error: {msg}", file=sys.stderr)
        elif mode != "json" and res.summary is not None:
            if not single:
                print(f"== {res.name} -> {res.out}")
            print_summary(res.summary, pathlib.Path(res.out))

    results = run_batch(recs, args.out, kw, video=not args.no_video, force=args.force,
                        batch_config=bcfg, single=single, workers=args.workers,
                        scheduler=args.scheduler, on_event=reporter, on_result=on_result)
    reporter.close(len(results), len(failed))
    if failed and not single:
        print(f"fishtrack run: {len(failed)} of {len(results)} recordings failed: "
              + ", ".join(r.name for r in failed), file=sys.stderr)
    return min(len(failed), bcfg.max_exit_status)
