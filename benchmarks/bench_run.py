"""Real-time factor of ``fishtrack run``: recording seconds per wall second, end to end.

Each case is a subprocess of the command line (``python -m fishtrack.cli run … --json-progress
--no-video``), timed on the wall clock from process start to exit, so it counts everything a
user waits for: import, compile (or the persistent-cache load), decoding, perception, sonar,
EKF + RTS smoother, the exports and the plot. Reported per case:

- ``rtf_end_to_end``: recording seconds / wall seconds of the whole process;
- ``rtf_perception``: recording seconds / seconds of the perception stage alone (the
  steady-state rate a long recording approaches);
- ``first_frame_s``: wall seconds from start to the first finished batch (start-up cost).

Cases: the synthetic 320×240 30 Hz "clear" dive with sonar (gabor, sift), the real clip in
``../shared/data/footage/aquarium`` (a dive folder made for it in a temporary folder with
``create_dive_from_video``; no sonar, no truth: sift starts from the clip's first detector
box), 1 and 2 Dask workers over two copies of the synthetic dive, and start-up with an empty
compile cache against a warm one. ``--seconds`` sets the synthetic dive's length. Also: the annotated video on
(``synthetic_320x240_gabor_with_video``), the Gabor batch over two CPU devices
(``--cpu-devices 2``), and a second recording of another length (stage 2's padded shapes
compiled already). Each case carries ``stages_s``, summary.json's seconds per stage.

**Length series** (``--lengths 10,60,300``, ``--methods gabor,sift``): the same command on
synthetic "clear" dives of those lengths (320×240, 30 Hz, sonar and estimation on, warm
compile cache), each split into what a user of long recordings pays once and what grows
with the recording, all read from the live JSON progress lines against the wall clock of
the benchmark (time from process launch):

- ``startup_s``: launch to the first finished perception batch (import, opening and
  checksums, compile or cache load, the first batch);
- ``steady_fps``: frames per wall second between the first and the last progress line of
  perception (the rate a long recording approaches), and ``rtf_steady`` = that / 30 Hz.
  The SIFT path reports frames only when a stored chunk (``BatchConfig.chunk_frames``,
  1,920 frames) is finished, so for it ``startup_s`` includes the first chunk's perception
  and a dive of one chunk has no ``steady_fps`` (``frames_in_first_report`` says which);
- ``stage2_s``: the last frame finished to the process's exit (read back, sonar, EKF + RTS
  smoother, exports, plots), with summary.json's split in ``stages_s``;
- ``rtf_end_to_end``: recording seconds / wall seconds, nothing left out.

Before the series, one untimed run per method on a 10 s dive puts this checkout's
programs in the cache; stage 2's padded lengths (``StreamPaddingConfig``) of a longer dive
may still compile on its first run, as they would for a user's first recording that long.

The dives are rendered once into ``--dive-cache`` (default ``/tmp/fishtrack_bench_dives``,
outside the project; a 300 s dive is ~1.1 GB and takes minutes to render) and reused.

    PYTHONPATH=$PWD python benchmarks/bench_run.py [--seconds 20] [--skip-dask]
    PYTHONPATH=$PWD python benchmarks/bench_run.py --only-lengths --lengths 10,60,300

Writes ``benchmarks/results/run.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from benchmarks._common import QUICK, RESULTS, write_result  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
FOOTAGE = REPO.parent / "shared" / "data" / "footage" / "aquarium"


def run_cli(args: list[str], env: dict[str, str] | None = None, video: bool = False) -> dict:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "fishtrack.cli", "run", *args, "--json-progress",
                        *([] if video else ["--no-video"])], capture_output=True, text=True,
                       env={**os.environ, **(env or {})}, cwd=REPO)
    wall = time.perf_counter() - t0
    events = [json.loads(ln) for ln in r.stdout.splitlines() if ln.startswith("{")]
    first = next((e["t_s"] for e in events if e["event"] == "frames" and e["frames_done"] > 0),
                 None)
    return {"rc": r.returncode, "wall_s": wall, "first_frame_s": first, "events": events,
            "stderr_tail": r.stderr.strip().splitlines()[-3:]}


def run_cli_live(args: list[str], env: dict[str, str] | None = None,
                 checkout: pathlib.Path = REPO, video: bool = False) -> dict:
    """Like :func:`run_cli`, with each JSON progress line stamped on arrival (seconds from
    the launch of the process), so start-up, the steady rate and stage 2 split on one clock;
    ``cpu_s``: the process's CPU time (user + system, its threads included). ``checkout``:
    the source tree the command runs from (another commit's, for ``--ab-base``)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "fishtrack.cli", "run", *args,
                             "--json-progress", *([] if video else ["--no-video"])],
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(checkout), **(env or {})},
                            cwd=checkout)
    stamped = []
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("{"):
            stamped.append((time.perf_counter() - t0, json.loads(line)))
    err = proc.stderr.read() if proc.stderr is not None else ""
    rc = proc.wait()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"rc": rc, "wall_s": time.perf_counter() - t0, "cpu_s": cpu, "stamped": stamped,
            "stderr_tail": err.strip().splitlines()[-3:]}


def split_live(run: dict, fps: float) -> dict:
    """Start-up, steady rate and stage 2 of one :func:`run_cli_live` run (see the docstring)."""
    frames = [(t, e["frames_done"]) for t, e in run["stamped"]
              if e["event"] == "frames" and e["frames_done"] > 0]
    if not frames:
        return {}
    (t_first, n_first), (t_last, n_last) = frames[0], frames[-1]
    steady = (n_last - n_first) / (t_last - t_first) if t_last > t_first else None
    return {"startup_s": round(t_first, 2), "frames_in_first_report": n_first,
            "steady_fps": None if steady is None else round(steady, 2),
            "rtf_steady": None if steady is None else round(steady / fps, 3),
            "stage2_s": round(run["wall_s"] - t_last, 2)}


def cached_dive(cache: pathlib.Path, seconds: float) -> pathlib.Path:
    """The synthetic 320×240 "clear" dive of *seconds*, rendered once into *cache*."""
    import fishtrack

    folder = cache / f"clear_{seconds:g}s_seed0_320x240"
    done = folder / ".bench_complete"  # written only after make_dive returned
    if not done.is_file():
        shutil.rmtree(folder, ignore_errors=True)
        fishtrack.make_dive(folder, seconds=seconds, seed=0, size=(320, 240))
        done.write_text("ok\n")
    return folder


def _evaluation(out: pathlib.Path) -> dict:
    """The run's evaluation against the dive's truth (``summary.json``), its key figures."""
    try:
        ev = json.loads((out / "summary.json").read_text()).get("evaluation") or {}
    except (OSError, ValueError):
        return {}
    keep = ("eligible_frames", "detection_rate", "false_positive_rate", "position_err_px_median",
            "position_err_px_p90", "bearing_rad_rmse", "range_m_rmse")
    return {"evaluation": {k: ev[k] for k in keep if k in ev}}


def compare_outputs(a: pathlib.Path, b: pathlib.Path) -> dict:
    """Whether two runs' outputs are the same: every file byte for byte (summary.json less
    its ``timings_s`` and ``run``, which say how the run went), and the annotated video's
    decoded frames (its container may stamp a time)."""
    import hashlib

    import numpy as np

    out: dict[str, bool] = {}
    names = sorted({p.name for p in a.iterdir() if p.is_file()}
                   | {p.name for p in b.iterdir() if p.is_file()})
    for name in names:
        if name in ("manifest.json",):  # holds the runs' own checksums of the above
            continue
        pa, pb = a / name, b / name
        if not (pa.is_file() and pb.is_file()):
            out[name] = False
        elif name == "summary.json":
            da, db = (json.loads(p.read_text()) for p in (pa, pb))
            for d in (da, db):
                d.pop("timings_s", None), d.pop("run", None), d.pop("source", None)
            out[name] = da == db
        else:
            out[name] = pa.read_bytes() == pb.read_bytes()
        if name.endswith(".mp4"):
            import cv2

            def frames_hash(p):
                cap, h, n = cv2.VideoCapture(str(p)), hashlib.sha256(), 0
                while True:
                    ok, f = cap.read()
                    if not ok:
                        break
                    h.update(np.ascontiguousarray(f).tobytes())
                    n += 1
                cap.release()
                return n, h.hexdigest()

            out[name + ":decoded_frames"] = frames_hash(pa) == frames_hash(pb)
    return out


def summarise(out_dirs: list[pathlib.Path], run: dict, fps: float) -> dict:
    frames, perception = 0, 0.0
    stages: dict[str, float] = {}
    for d in out_dirs:
        s = json.loads((d / "summary.json").read_text())
        frames += s["frames"]
        perception += s["timings_s"]["perception"]
        for k, v in s["timings_s"].items():  # where the time went, per stage (summed)
            stages[k] = round(stages.get(k, 0.0) + v, 2)
    seconds = frames / fps
    return {"frames": frames, "recording_s": seconds, "wall_s": round(run["wall_s"], 2),
            "rtf_end_to_end": round(seconds / run["wall_s"], 3),
            "rtf_perception": round(seconds / perception, 3) if perception else None,
            "first_frame_s": run.get("first_frame_s"), "rc": run["rc"], "stages_s": stages}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0 if QUICK else 20.0)
    ap.add_argument("--skip-dask", action="store_true")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-real-sift", action="store_true",
                    help="skip the real clip's SIFT case (the longest: minutes under load)")
    ap.add_argument("--lengths", default="10,60,300",
                    help="dive lengths (s) of the length series; '' for none")
    ap.add_argument("--methods", default="gabor,sift", help="methods of the length series")
    ap.add_argument("--only-lengths", action="store_true",
                    help="run the length series only (keeps the other cases of run.json)")
    ap.add_argument("--dive-cache", type=pathlib.Path,
                    default=pathlib.Path(tempfile.gettempdir()) / "fishtrack_bench_dives")
    ap.add_argument("--warmup-seconds", type=float, default=10.0,
                    help="length of the untimed warm-up dive of the length series")
    ap.add_argument("--ab-base", type=pathlib.Path, metavar="CHECKOUT",
                    help="instead of the cases: an interleaved A/B of the length series "
                         "(--lengths, --methods) between CHECKOUT (another commit's source tree) "
                         "and this one, --ab-repeats times each, A, B, A, B …; writes run_ab.json "
                         "(run_ab_sift.json when --methods sift), the truth's evaluation with each run")
    ap.add_argument("--ab-repeats", type=int, default=2)
    ap.add_argument("--ab-real", action="store_true",
                    help="--ab-base also on the real clip (640×360, no sonar; each --methods "
                         "method, sift from the clip's first detector box; its shapes warmed by "
                         "an untimed run of each side first), as the keys 'real_<method>'")
    ap.add_argument("--ab-video", action="store_true",
                    help="--ab-base with the annotated video on (the CLI's default); the "
                         "outputs of the first repeat of each side are compared (track.csv, "
                         "track.parquet, the annotated video's decoded frames)")
    ap.add_argument("--only-dask-real", action="store_true",
                    help="only the Dask cases (1 and 2 local workers, and the serial run, over "
                         "--dask-dives short dives of --dask-seconds, seeds 0, 1, …) and the "
                         "real clip (gabor and sift), with CPU time and the load beside each; "
                         "keeps the other cases of run.json")
    ap.add_argument("--dask-dives", type=int, default=4)
    ap.add_argument("--dask-seconds", type=float, default=5.0)
    ap.add_argument("--label", default="",
                    help="this sitting's name: the A/B goes into run_ab.json under "
                         "sittings[LABEL] (the file's other contents kept), the length series' "
                         "and --only-dask-real's cases into run.json as LABEL/<case>")
    ap.add_argument("--note", default="wall-clock of whole CLI processes on a shared 2-core "
                    "machine: under load")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO))
    import fishtrack
    from fishtrack.cli import compile_cache_dir

    work = pathlib.Path(tempfile.mkdtemp(prefix="bench_run_"))
    cases: dict[str, dict] = {}
    skipped: dict[str, str] = {}
    series: dict[str, dict] = {}
    previous = RESULTS / "run.json"
    if (args.only_lengths or args.only_dask_real) and previous.is_file():  # keep the others
        old = json.loads(previous.read_text())
        cases, skipped = old.get("cases", {}), old.get("skipped", {})
        args.seconds = old.get("synthetic_seconds", args.seconds)
        kept_note = old.get("note", "")
        series = old.get("length_series", {}).get("cases", {})  # runs in several sittings
    else:
        kept_note = None

    def save() -> None:  # after every case: an interrupted benchmark keeps what it measured
        write_result("run", {
            "note": kept_note if kept_note is not None else args.note,
            "synthetic_seconds": args.seconds, "cases": cases, "skipped": skipped,
            "length_series": {"note": args.note, "cases": series},
            "targets": {"gabor_rtf": 5.0, "sift_rtf": 1.0}})

    def length_series() -> None:
        warm = {"JAX_COMPILATION_CACHE_DIR": str(compile_cache_dir())}
        lengths = [float(x) for x in args.lengths.split(",") if x.strip()]
        methods = [m for m in args.methods.split(",") if m.strip()]
        if lengths:  # untimed: this checkout's programs into the cache (it is "warm")
            for method in methods:
                out = work / f"series_warmup_{method}"
                run_cli_live([str(cached_dive(args.dive_cache, args.warmup_seconds)), "--out",
                              str(out), "--method", method], warm)
                shutil.rmtree(out, ignore_errors=True)
        for seconds in lengths:
            dive = cached_dive(args.dive_cache, seconds)
            for method in methods:
                out = work / f"series_{method}_{seconds:g}"
                r = run_cli_live([str(dive), "--out", str(out), "--method", method], warm)
                key = f"{args.label}/{method}_{seconds:g}s" if args.label else f"{method}_{seconds:g}s"
                if r["rc"] != 0:
                    series[key] = {"rc": r["rc"], "error": r["stderr_tail"]}
                else:
                    series[key] = {**summarise([out], r, 30.0), **split_live(r, 30.0)}
                    series[key].pop("first_frame_s", None)  # startup_s: on the launch clock
                print(key, series[key], flush=True)
                save()
                shutil.rmtree(out, ignore_errors=True)

    def record(key: str, r: dict, dirs: list[pathlib.Path], fps: float) -> None:
        cases[key] = (summarise(dirs, r, fps) if r["rc"] == 0
                      else {"rc": r["rc"], "error": r["stderr_tail"]})
        print(key, cases[key], flush=True)
        save()

    def seconds_fps(dive: pathlib.Path) -> float:
        from fishtrack.dive import open_dive

        return float(open_dive(dive).metadata.fps)

    def ab_series() -> None:
        """Interleaved A/B of whole ``fishtrack run`` processes (``--methods``): the base
        checkout and this one alternate on each dive, each with its own warm compile cache;
        per run the wall time, the process's CPU time, the steady perception rate and the
        evaluation against the dive's truth (frames tracked, image-position error)."""
        import statistics

        trees = {"base": args.ab_base.resolve(), "this": REPO}
        caches = {k: work / f"cache_{k}" for k in trees}
        lengths = [float(x) for x in args.lengths.split(",") if x.strip()]
        methods = [m for m in args.methods.split(",") if m.strip()]
        runs: dict[str, dict[str, list]] = {}
        equal: dict[str, dict] = {}
        for k, tree in trees.items():  # untimed: each checkout's programs into its cache
            for method in methods:
                out = work / f"ab_warm_{k}"
                run_cli_live([str(cached_dive(args.dive_cache, args.warmup_seconds)), "--out",
                              str(out), "--method", method], {"JAX_COMPILATION_CACHE_DIR": str(caches[k])}, tree)
                shutil.rmtree(out, ignore_errors=True)
        # (seconds of recording, dive folder, method, label, extra CLI arguments) per case;
        # the real clip last.
        plan = [(seconds, cached_dive(args.dive_cache, seconds), method, f"{seconds:g}s", [])
                for seconds in lengths for method in methods]
        if args.ab_real and (FOOTAGE / "aquarium_640x360.mp4").is_file():
            from fishtrack.dive import create_dive_from_video, open_dive

            real = create_dive_from_video(FOOTAGE / "aquarium_640x360.mp4", work / "aquarium")
            real_dive = open_dive(real)
            # sift from the clip's first detector box, as dask_and_real runs it
            with open(FOOTAGE / "detections.csv", newline="") as fh:
                row0 = next(r for r in csv.DictReader(fh) if int(r["frame"]) == 0)
            x0, y0, x1, y1 = (float(row0[c]) for c in ("x0", "y0", "x1", "y1"))
            box = ["--init-box", *map(str, (x0, y0, x1 - x0, y1 - y0))]
            for method in methods:
                extra = box if method == "sift" else []
                for k, tree in trees.items():  # untimed: the clip's 640×360 shapes into each cache
                    out = work / f"ab_warm_real_{k}"
                    run_cli_live([str(real), "--out", str(out), "--method", method, *extra],
                                 {"JAX_COMPILATION_CACHE_DIR": str(caches[k])}, tree)
                    shutil.rmtree(out, ignore_errors=True)
                plan.append((real_dive.n_frames / real_dive.metadata.fps, real, method, f"real_{method}", extra))
        elif args.ab_real:
            print(f"--ab-real: {FOOTAGE} not found, the real clip skipped", flush=True)
        for seconds, dive, method, label, extra in plan:
            if True:
                for rep in range(args.ab_repeats):
                    for k, tree in trees.items():
                        out = work / f"ab_{k}_{label}"
                        r = run_cli_live([str(dive), "--out", str(out), "--method", method, *extra],
                                         {"JAX_COMPILATION_CACHE_DIR": str(caches[k])}, tree,
                                         video=args.ab_video)
                        row = ({"rc": r["rc"], "error": r["stderr_tail"]} if r["rc"] else
                               {"wall_s": round(r["wall_s"], 2), "cpu_s": round(r["cpu_s"], 2),
                                "rtf_end_to_end": round(seconds / r["wall_s"], 3),
                                "load_average": round(os.getloadavg()[0], 1),
                                **split_live(r, seconds_fps(dive)), **_evaluation(out)})
                        key = label if methods == ["gabor"] or label.startswith("real_") \
                            else f"{method}_{label}"
                        runs.setdefault(key, {}).setdefault(k, []).append(row)
                        print(key, k, rep, row, flush=True)
                        if rep == 0 and not r["rc"]:  # kept to compare the two sides' outputs
                            kept = work / f"ab_keep_{k}_{key}"
                            shutil.rmtree(kept, ignore_errors=True)
                            out.rename(kept)
                        shutil.rmtree(out, ignore_errors=True)
                if all((work / f"ab_keep_{k}_{key}").is_dir() for k in trees):
                    equal[key] = compare_outputs(work / f"ab_keep_base_{key}",
                                                 work / f"ab_keep_this_{key}")
                    print(key, "outputs", equal[key], flush=True)
        summary = {}
        for length, by in runs.items():
            med = {k: {f: statistics.median(r[f] for r in rows if r.get(f) is not None)
                       for f in ("wall_s", "cpu_s", "rtf_end_to_end", "steady_fps")
                       if any(r.get(f) is not None for r in rows)}
                   for k, rows in by.items()}
            summary[length] = {"median": med,
                               "cpu_ratio_base_over_this": round(med["base"]["cpu_s"] / med["this"]["cpu_s"], 3)}
        name = "run_ab" if methods == ["gabor"] else "run_ab_" + "_".join(methods)
        payload = {"note": args.note, "base": str(args.ab_base), "video": args.ab_video,
                   "runs": runs, "summary": summary, "outputs_compared": equal}
        if args.label:  # one sitting among others in run_ab.json
            name = "run_ab" + ("_video" if args.ab_video else "")
            old = RESULTS / f"{name}.json"
            doc = json.loads(old.read_text()) if old.is_file() else {}
            doc.pop("benchmark", None)
            doc.pop("machine", None)
            doc.setdefault("sittings", {})[args.label] = {
                "methods": methods, "lengths_s": lengths, "repeats": args.ab_repeats,
                "machine_load_note": "load average after each run in its row", **payload}
            write_result(name, doc)
        else:
            write_result(name + ("_video" if args.ab_video else ""), payload)

    def timed(r: dict, row: dict, load0: float) -> dict:
        """``row`` with the process's CPU seconds and the load average before and after."""
        if r.get("cpu_s") is not None:
            row["cpu_s"] = round(r["cpu_s"], 2)
        row["load_average"] = [round(load0, 1), round(os.getloadavg()[0], 1)]
        return row

    def dask_and_real() -> None:
        """1 and 2 local Dask workers (and the serial run) over short dives of their own
        seeds, and the real clip, gabor and sift; whole CLI processes with the CPU time of
        the process and its children (the Dask workers: ``RUSAGE_CHILDREN``)."""
        import resource

        def run_timed(cli_args: list[str], env: dict[str, str]) -> tuple[dict, float]:
            load0 = os.getloadavg()[0]
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            r = run_cli(cli_args, env)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            r["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            return r, load0

        warm = {"JAX_COMPILATION_CACHE_DIR": str(compile_cache_dir())}
        try:
            import distributed  # noqa: F401
        except ImportError:
            skipped["dask"] = "dask.distributed not installed (the dask extra)"
        else:
            dives = [fishtrack.make_dive(work / f"short{i}", seconds=args.dask_seconds, seed=i,
                                         size=(320, 240)) for i in range(args.dask_dives)]
            # untimed: this checkout's programs into the cache, as the other cases assume
            run_cli([str(dives[0]), "--out", str(work / "dask_warm")], warm)
            for n in (0, 1, 2):
                out = work / f"out_dask{n}"
                key = (f"serial_{len(dives)}x_{args.dask_seconds:g}s_synthetic_gabor" if n == 0
                       else f"dask_{n}_workers_{len(dives)}x_{args.dask_seconds:g}s_synthetic_gabor")
                key = f"{args.label}/" * bool(args.label) + key
                r, load0 = run_timed([*map(str, dives), "--out", str(out),
                                      *(["--workers", str(n)] if n else [])], warm)
                cases[key] = timed(r, summarise([out / d.name for d in dives], r, 30.0)
                                   if r["rc"] == 0 else {"rc": r["rc"], "error": r["stderr_tail"]},
                                   load0)
                print(key, cases[key], flush=True)
                save()
                shutil.rmtree(out, ignore_errors=True)
        if not (FOOTAGE / "aquarium_640x360.mp4").is_file():
            skipped["real_clip"] = f"{FOOTAGE} not found (no shared data beside the checkout)"
            return
        from fishtrack.dive import create_dive_from_video

        real = create_dive_from_video(FOOTAGE / "aquarium_640x360.mp4", work / "aquarium")
        with open(FOOTAGE / "detections.csv", newline="") as fh:
            row = next(r for r in csv.DictReader(fh) if int(r["frame"]) == 0)
        x0, y0, x1, y1 = (float(row[k]) for k in ("x0", "y0", "x1", "y1"))
        box = [str(x0), str(y0), str(x1 - x0), str(y1 - y0)]
        for method, extra in (("gabor", []), ("sift", ["--init-box", *box])):
            out = work / f"out_real_{method}"
            # untimed: the clip's own shapes (640×360 frames, its windows) into the cache, so
            # the timed run is a warm one like the others
            run_cli([str(real), "--out", str(work / f"warm_real_{method}"), "--method", method,
                     *extra], warm)
            r, load0 = run_timed([str(real), "--out", str(out), "--method", method, *extra], warm)
            key = f"{args.label}/" * bool(args.label) + f"real_aquarium_640x360_{method}"
            cases[key] = timed(r, summarise([out], r, 29.92) if r["rc"] == 0
                               else {"rc": r["rc"], "error": r["stderr_tail"]}, load0)
            skipped.pop(key, None)
            print(key, cases[key], flush=True)
            save()

    try:
        if args.ab_base is not None:
            ab_series()
            return 0
        if args.only_dask_real:
            dask_and_real()
            return 0
        if args.only_lengths:
            length_series()
            return 0
        dive = fishtrack.make_dive(work / "clear", seconds=args.seconds, seed=0,
                                   size=(320, 240))
        fps = 30.0
        warm = {"JAX_COMPILATION_CACHE_DIR": str(compile_cache_dir())}
        out = work / "out_gabor"
        record("synthetic_320x240_gabor", run_cli([str(dive), "--out", str(out)], warm),
               [out], fps)
        # the annotated video on (the benchmark's other cases leave it off)
        out = work / "out_gabor_video"
        record("synthetic_320x240_gabor_with_video",
               run_cli([str(dive), "--out", str(out)], warm, video=True), [out], fps)
        # the Gabor batch split over two CPU devices (fishtrack run --cpu-devices 2)
        out = work / "out_gabor_2dev"
        record("synthetic_320x240_gabor_2_cpu_devices",
               run_cli([str(dive), "--out", str(out), "--cpu-devices", "2"], warm), [out], fps)
        # a second recording of another length: stage 2's padded shapes are already compiled
        other = fishtrack.make_dive(work / "other", seconds=args.seconds * 0.7, seed=1,
                                    size=(320, 240))
        out = work / "out_other_length"
        record("second_recording_other_length_gabor",
               run_cli([str(other), "--out", str(out)], warm), [out], fps)
        # start-up: an empty compile cache, then the same cache again
        cache = work / "fresh_cache"
        for label in ("startup_first_run_empty_cache", "startup_second_run_cached"):
            out = work / f"out_{label}"
            record(label, run_cli([str(dive), "--out", str(out)],
                                  {"JAX_COMPILATION_CACHE_DIR": str(cache)}), [out], fps)
        if not args.skip_dask:
            try:
                import distributed  # noqa: F401
            except ImportError:
                skipped["dask"] = "dask.distributed not installed (the dask extra)"
            else:
                copies = []
                for i in range(2):
                    d = work / f"copy{i}"
                    shutil.copytree(dive, d)
                    copies.append(d)
                for n in (1, 2):
                    out = work / f"out_dask{n}"
                    record(f"dask_{n}_workers_2x_synthetic_gabor",
                           run_cli([*map(str, copies), "--out", str(out), "--workers", str(n)],
                                   warm), [out / c.name for c in copies], fps)
        else:
            skipped["dask"] = "--skip-dask"
        real = None
        if args.skip_real:
            skipped["real_clip"] = "--skip-real"
        elif not (FOOTAGE / "aquarium_640x360.mp4").is_file():
            skipped["real_clip"] = f"{FOOTAGE} not found (no shared data beside the checkout)"
        else:
            from fishtrack.dive import create_dive_from_video

            real = create_dive_from_video(FOOTAGE / "aquarium_640x360.mp4", work / "aquarium")
            with open(FOOTAGE / "detections.csv", newline="") as fh:
                row = next(r for r in csv.DictReader(fh) if int(r["frame"]) == 0)
            x0, y0, x1, y1 = (float(row[k]) for k in ("x0", "y0", "x1", "y1"))
            real_box = [str(x0), str(y0), str(x1 - x0), str(y1 - y0)]
            out = work / "out_real_gabor"
            record("real_aquarium_640x360_gabor",
                   run_cli([str(real), "--out", str(out)], warm), [out], 29.92)
        out = work / "out_sift"
        record("synthetic_320x240_sift",
               run_cli([str(dive), "--out", str(out), "--method", "sift"], warm), [out], fps)
        if args.skip_real_sift:
            skipped["real_aquarium_640x360_sift"] = "--skip-real-sift"
        elif real is not None:
            out = work / "out_real_sift"
            record("real_aquarium_640x360_sift",
                   run_cli([str(real), "--out", str(out), "--method", "sift", "--init-box",
                            *real_box], warm), [out], 29.92)
        length_series()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
