"""Where ``fishtrack run``'s time goes: CPU and wall seconds per stage, imports, XLA compiles.

Each case is one child process that runs the command line's ``main`` in-process (the same code
path as ``fishtrack run``), instrumented from outside the library:

- **interpreter**: process launch to the first line of the child (Python's own start-up);
- **imports**: the heavy modules the run uses (JAX, fishtrack and its JAX backend, OpenCV,
  pyarrow, matplotlib, scipy), imported up front so their cost is counted once, here;
- **stages**: the runner's functions wrapped by name (``prepare_recording``: open and checksum;
  ``_stage1``: perception, with its decode thread; in stage 2: read back, monocular ranges,
  sonar, fusion (EKF + RTS), export, evaluation, plots, annotated video, summary), each's CPU
  time (``time.process_time``: every thread of the process) and wall time, *exclusive* (a
  wrapped function inside another is charged to itself only), and "other" for the rest;
- **first batch**: CPU and wall from the start of stage 1 to the first finished batch;
- **XLA**: ``jax.monitoring`` events per stage: programs compiled or loaded
  (``backend_compile``, with its seconds), persistent-cache hits and misses, tracing and
  lowering seconds.

Cases: ``--lengths`` (default 10,60) × ``--methods`` (gabor, sift) on the synthetic 320×240
30 Hz "clear" dives of ``bench_run.py``'s dive cache, sonar and estimation on, ``--no-video``
unless ``--video``; those of ``--cold-lengths`` (default 10) first with an empty compile cache
("cold"), every one with the cache that run filled ("warm"; a length not run cold finds the
programs a shorter dive compiled, as a user's second recording does). Under load, wall seconds are not idle figures: the load average is kept beside them.

    PYTHONPATH=$PWD python benchmarks/profile_run.py [--lengths 10,60] [--methods gabor,sift]

Writes ``benchmarks/results/run_profile.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

REPO = pathlib.Path(__file__).resolve().parents[1]

#: The child: instruments the run and writes its profile as JSON to argv[1].
CHILD = r'''
import json, os, sys, time, threading
T_LAUNCH = float(os.environ["PROFILE_T_LAUNCH"])
t_first_line, c_first_line = time.time(), time.process_time()
out_json = sys.argv[1]
argv = sys.argv[2:]
if "--no-compile-cache" not in argv:  # as the command line's main does, before JAX's import
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

prof = {"interpreter_wall_s": t_first_line - T_LAUNCH, "interpreter_cpu_s": c_first_line}
stages = {}
stack = ["imports"]
mark = [time.process_time(), time.perf_counter()]
lock = threading.Lock()

def charge():
    c, w = time.process_time(), time.perf_counter()
    s = stages.setdefault(stack[-1], {"cpu_s": 0.0, "wall_s": 0.0, "calls": 0})
    s["cpu_s"] += c - mark[0]
    s["wall_s"] += w - mark[1]
    mark[0], mark[1] = c, w

def enter(name):
    with lock:
        charge(); stack.append(name)
        stages.setdefault(name, {"cpu_s": 0.0, "wall_s": 0.0, "calls": 0})["calls"] += 1

def leave():
    with lock:
        charge(); stack.pop()

def wrap(owner, attr, name):
    fn = getattr(owner, attr)
    def wrapped(*a, **k):
        enter(name)
        try:
            return fn(*a, **k)
        finally:
            leave()
    setattr(owner, attr, wrapped)

import jax
from jax import monitoring
xla = {}
def _x(stage):
    return xla.setdefault(stage, {"programs": 0, "compile_s": 0.0, "cache_hits": 0,
                                  "cache_misses": 0, "trace_s": 0.0, "lower_s": 0.0})
def on_duration(event, secs, **kw):
    x = _x(stack[-1])
    if event == "/jax/core/compile/backend_compile_duration":
        x["programs"] += 1; x["compile_s"] += secs
    elif event == "/jax/core/compile/jaxpr_trace_duration":
        x["trace_s"] += secs
    elif event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
        x["lower_s"] += secs
def on_event(event, **kw):
    if event == "/jax/compilation_cache/cache_hits":
        _x(stack[-1])["cache_hits"] += 1
    elif event == "/jax/compilation_cache/cache_misses":
        _x(stack[-1])["cache_misses"] += 1
monitoring.register_event_duration_secs_listener(on_duration)
monitoring.register_event_listener(on_event)

import jax.numpy, cv2, scipy.ndimage, pyarrow.parquet, matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot
import fishtrack, fishtrack.cli, fishtrack.cli.run, fishtrack.batch.runner as runner
import fishtrack.tracker as tracker, fishtrack.report as report, fishtrack.figures as figures
import fishtrack.fusion, fishtrack.backends, fishtrack.batch.store as store_mod
import fishtrack.tracks as tracks
fishtrack.backends.get("jax")
charge()
stack[-1] = "other"

wrap(runner, "prepare_recording", "open_and_checksum")
wrap(runner, "_stage1", "perception")
wrap(store_mod.ChunkStore, "read_columns", "read_back")
wrap(tracker, "gabor_monocular_ranges", "mono_ranges")
wrap(tracker, "box_monocular_ranges", "mono_ranges")
wrap(tracker, "_sonar_stage", "sonar")
wrap(tracker, "fuse", "fusion_ekf_rts")
wrap(runner, "_write_track_parquet", "export")
wrap(tracks.Track, "to_csv", "export")
wrap(tracker, "evaluate", "evaluation")
wrap(report, "plot_track", "plot")
wrap(figures, "plot_innovations", "plot")
wrap(report, "annotate_video", "annotate_video")

first_batch = {}
_orig_pr = runner.process_recording
def process_recording(*a, on_event=None, **k):
    def ev(kind, **f):
        if kind == "stage" and f.get("stage") == "perception":
            first_batch["t0"] = (time.process_time(), time.perf_counter())
        if kind == "frames" and f.get("done", 0) > 0 and "cpu_s" not in first_batch and "t0" in first_batch:
            c0, w0 = first_batch["t0"]
            first_batch.update(cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - w0,
                               frames=f["done"])
        if on_event is not None:
            on_event(kind, **f)
    return _orig_pr(*a, on_event=ev, **k)
import fishtrack.batch
fishtrack.batch.process_recording = process_recording  # what run_batch calls (serial runs)

rc = fishtrack.cli.main(argv)
charge()
first_batch.pop("t0", None)
prof.update(rc=rc, stages=stages, xla=xla, first_batch=first_batch,
            total_cpu_s=time.process_time(), total_wall_s=time.time() - T_LAUNCH)
with open(out_json, "w") as fh:
    json.dump(prof, fh)
'''


def profile_case(dive: pathlib.Path, out: pathlib.Path, method: str, cache: pathlib.Path,
                 video: bool, checkout: pathlib.Path = REPO) -> dict:
    prof_json = out.parent / (out.name + ".profile.json")
    args = ["run", str(dive), "--out", str(out), "--method", method, "--quiet",
            *([] if video else ["--no-video"])]
    env = {**os.environ, "PYTHONPATH": str(checkout), "JAX_COMPILATION_CACHE_DIR": str(cache),
           "PROFILE_T_LAUNCH": repr(time.time())}
    load0 = os.getloadavg()[0]
    r = subprocess.run([sys.executable, "-c", CHILD, str(prof_json), *args], env=env,
                       cwd=checkout, capture_output=True, text=True)
    if r.returncode != 0 or not prof_json.is_file():
        return {"rc": r.returncode, "error": r.stderr.strip().splitlines()[-5:]}
    p = json.loads(prof_json.read_text())
    p["load_average"] = [round(load0, 1), round(os.getloadavg()[0], 1)]
    s = json.loads((out / "summary.json").read_text())
    p["frames"] = s["frames"]
    p["summary_timings_s"] = s["timings_s"]
    p["rtf_end_to_end"] = round(s["frames"] / 30.0 / p["total_wall_s"], 3)
    p["frames_per_cpu_s"] = round(s["frames"] / p["total_cpu_s"], 2)
    for st in p["stages"].values():
        st["cpu_s"], st["wall_s"] = round(st["cpu_s"], 3), round(st["wall_s"], 3)
    for x in p["xla"].values():
        for k in ("compile_s", "trace_s", "lower_s"):
            x[k] = round(x[k], 3)
    return p


def main() -> int:
    from benchmarks._common import write_result
    from benchmarks.bench_run import cached_dive

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", default="10,60")
    ap.add_argument("--methods", default="gabor,sift")
    ap.add_argument("--cold-lengths", default="10",
                    help="lengths also run with an empty compile cache first (the compile cost "
                         "does not grow with the recording)")
    ap.add_argument("--video", action="store_true", help="annotated video on (the CLI default)")
    ap.add_argument("--dive-cache", type=pathlib.Path,
                    default=pathlib.Path(tempfile.gettempdir()) / "fishtrack_bench_dives")
    ap.add_argument("--name", default="run_profile", help="results file name")
    ap.add_argument("--note", default="shared 2-core machine under load; CPU seconds decide")
    ap.add_argument("--checkout", type=pathlib.Path, default=REPO,
                    help="the source tree the runs use (another commit's, for an A/B)")
    ap.add_argument("--label", default="", help="prefix of this sitting's case names")
    args = ap.parse_args()
    work = pathlib.Path(tempfile.mkdtemp(prefix="profile_run_"))
    cases: dict[str, dict] = {}
    previous = pathlib.Path(__file__).resolve().parent / "results" / f"{args.name}.json"
    if previous.is_file():  # several sittings (one per method) add to one file
        cases = json.loads(previous.read_text()).get("cases", {})
    try:
        for method in [m for m in args.methods.split(",") if m]:
            cache = work / f"cache_{method}"  # one per method: cold, then warm
            for seconds in [float(x) for x in args.lengths.split(",") if x]:
                dive = cached_dive(args.dive_cache, seconds)
                cold = seconds in [float(x) for x in args.cold_lengths.split(",") if x]
                if not cold and not cache.is_dir():  # untimed: fill the cache as a cold run would
                    warm_up = work / f"warmup_{method}"
                    profile_case(cached_dive(args.dive_cache, 10.0), warm_up, method, cache,
                                 args.video, args.checkout)
                    shutil.rmtree(warm_up, ignore_errors=True)
                for temp in ("cold", "warm") if cold else ("warm",):
                    if temp == "cold":
                        shutil.rmtree(cache, ignore_errors=True)
                    out = work / f"out_{method}_{seconds:g}_{temp}"
                    key = f"{args.label}{method}_{seconds:g}s_{temp}_cache"
                    cases[key] = profile_case(dive, out, method, cache, args.video, args.checkout)
                    print(key, json.dumps({k: cases[key].get(k) for k in
                                           ("total_cpu_s", "total_wall_s", "load_average")}),
                          flush=True)
                    shutil.rmtree(out, ignore_errors=True)
                    write_result(args.name, {"note": args.note, "video": args.video,
                                             "cases": cases})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
