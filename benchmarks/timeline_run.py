"""A thread timeline of ``fishtrack run``: which thread runs when, and where a core idles.

One child process runs the command line's ``main`` in-process (``fishtrack run DIVE --out
TMP --no-video``, as a user would) with two instruments, neither inside the library:

- **a sampler thread** reading ``/proc/self/task/*/schedstat`` every ``--interval-ms``: each
  thread's nanoseconds on a CPU and waiting on the run queue (the kernel's own account, not
  Python's), and its name (``comm``: XLA's pools, OpenCV's, Python's threads by their
  ``threading`` name mapped through ``native_id``). Per interval: how many cores the
  process used, and which threads used them;
- **spans** of the runner's stage-1 steps, wrapped by name: the decoder's per-batch work
  (``Dive.frames``' next batch, in the decode thread), the main thread's wait for a decoded
  batch (``queue.get`` inside ``prefetch``), the batch's padding, the dispatch
  (``submit_features``), the wait for its results and their transfer (the function it
  returns), the rows' collection, the chunk's write.

Reported for the steady state (from the ``--skip-batches``-th finished batch to the last):
the process's cores used on average and the share of intervals with < 1.5 cores busy; each
thread group's CPU seconds (and its share of the wall), its run-queue wait (the machine's
other jobs: the load), and the main thread's time split among the spans. The load average
before and after is kept beside the figures (at load ≥ 2 the second core is others' too).

    PYTHONPATH=$PWD python benchmarks/timeline_run.py --dive /tmp/fishtrack_bench_dives_hfyu/clear_60s_seed0_320x240 \
        [--checkout /work/main] [--label L] [--cpu-devices 2]

Appends to ``benchmarks/results/run_timeline.json`` (cases keyed by label).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]

CHILD = r'''
import json, os, sys, threading, time
out_json, interval = sys.argv[1], float(sys.argv[2]) / 1000.0
argv = sys.argv[3:]
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
T0 = time.perf_counter()
samples = []   # (t, {tid: (cpu_ns, wait_ns)})
names = {}     # tid -> comm
stop = threading.Event()

def read_tasks():
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                run, wait, _ = f.read().split()
            out[int(tid)] = (int(run), int(wait))
            if int(tid) not in names:
                with open(f"/proc/self/task/{tid}/comm") as f:
                    names[int(tid)] = f.read().strip()
        except (FileNotFoundError, ProcessLookupError, ValueError):
            pass
    return out

def sampler():
    while not stop.is_set():
        samples.append((time.perf_counter() - T0, read_tasks()))
        time.sleep(interval)

th = threading.Thread(target=sampler, name="timeline-sampler", daemon=True)
th.start()

spans = []   # (name, thread native id, t0, t1)
def span(name, fn):
    def wrapped(*a, **k):
        t0 = time.perf_counter() - T0
        try:
            return fn(*a, **k)
        finally:
            spans.append((name, threading.get_native_id(), t0, time.perf_counter() - T0))
    return wrapped

import queue
import fishtrack.tracker as tracker
import fishtrack.batch.runner as runner
import fishtrack.batch.reader as reader
import fishtrack.dive as dive_mod

batches_done = []  # perf time of each finished batch (the on_frames call)

# the decoder's per-batch work: wrap Dive.frames' generator
orig_frames = dive_mod.Dive.frames
def frames(self, *a, **k):
    it = orig_frames(self, *a, **k)
    while True:
        t0 = time.perf_counter() - T0
        try:
            fb = next(it)
        except StopIteration:
            return
        spans.append(("decode_batch", threading.get_native_id(), t0, time.perf_counter() - T0))
        yield fb
dive_mod.Dive.frames = frames

# the consumer's wait for a decoded batch
orig_get = queue.Queue.get
def get(self, *a, **k):
    if threading.current_thread() is threading.main_thread():
        t0 = time.perf_counter() - T0
        try:
            return orig_get(self, *a, **k)
        finally:
            spans.append(("wait_decoded", threading.get_native_id(), t0, time.perf_counter() - T0))
    return orig_get(self, *a, **k)
queue.Queue.get = get

tracker._pad_batch = span("pad", tracker._pad_batch)
orig_go = tracker.gabor_observations
def gabor_observations(ops, batches, batch_size, config, on_frames=None):
    class Ops:
        def __getattr__(self, n):
            return getattr(ops, n)
    o = Ops()
    if hasattr(ops, "submit_features"):
        def submit(frames, cfg, **kw):  # lane= where the backend has lanes
            res = span("dispatch", ops.submit_features)(frames, cfg, **kw)
            return span("wait_results", res)
        o.submit_features = submit
    o.extract_features = span("extract_sync", ops.extract_features)
    def on(m):
        batches_done.append(time.perf_counter() - T0)
        if on_frames is not None:
            on_frames(m)
    return span("gabor_observations", orig_go)(o, batches, batch_size, config, on)
tracker.gabor_observations = gabor_observations
runner.ChunkStore.write_chunk = span("write_chunk", runner.ChunkStore.write_chunk)
orig_stage1 = runner._stage1
t_stage1 = {}
def stage1(*a, **k):
    t_stage1["start"] = time.perf_counter() - T0
    try:
        return orig_stage1(*a, **k)
    finally:
        t_stage1["end"] = time.perf_counter() - T0
runner._stage1 = stage1

py_threads = {}
orig_start = threading.Thread.start
def tstart(self):
    orig_start(self)
    py_threads[self.native_id] = self.name
threading.Thread.start = tstart
py_threads[threading.main_thread().native_id] = "MainThread"
py_threads[th.native_id] = "timeline-sampler"

from fishtrack.cli import main
rc = main(argv)
stop.set(); th.join()
json.dump({"rc": rc, "samples": [[t, {str(k): v for k, v in d.items()}] for t, d in samples],
           "names": {str(k): v for k, v in names.items()},
           "py_threads": {str(k): v for k, v in py_threads.items()},
           "spans": spans, "batches_done": batches_done, "stage1": t_stage1,
           "wall_s": time.perf_counter() - T0}, open(out_json, "w"))
'''


def group_of(tid: str, names: dict, py: dict) -> str:
    if tid in py:
        n = py[tid]
        return "main" if n == "MainThread" else n
    return names.get(tid, "?")


def analyse(raw: dict, skip_batches: int) -> dict:
    samples, names, py = raw["samples"], raw["names"], raw["py_threads"]
    done = raw["batches_done"]
    t_a = done[min(skip_batches, len(done) - 1)]
    t_b = done[-1]
    groups: dict[str, dict[str, float]] = {}
    intervals, low = [], 0
    prev = None
    for t, d in samples:
        if prev is not None and t_a <= prev[0] and t <= t_b:
            dt = t - prev[0]
            busy = 0.0
            for tid, (run, wait) in d.items():
                p = prev[1].get(tid, (run, wait)) if tid in prev[1] else (0, 0)
                g = group_of(tid, names, py)
                acc = groups.setdefault(g, {"cpu_s": 0.0, "runqueue_wait_s": 0.0, "threads": set()})
                acc["cpu_s"] += (run - p[0]) / 1e9
                acc["runqueue_wait_s"] += (wait - p[1]) / 1e9
                acc["threads"].add(tid)
                busy += (run - p[0]) / 1e9
            cores = busy / dt if dt > 0 else 0.0
            intervals.append(cores)
            low += cores < 1.5
        prev = (t, d)
    wall = t_b - t_a
    frames = (len(done) - 1 - min(skip_batches, len(done) - 1))
    out_groups = {g: {"cpu_s": round(v["cpu_s"], 3), "share_of_wall": round(v["cpu_s"] / wall, 3),
                      "runqueue_wait_s": round(v["runqueue_wait_s"], 3),
                      "threads": len(v["threads"])}
                  for g, v in sorted(groups.items(), key=lambda kv: -kv[1]["cpu_s"])
                  if v["cpu_s"] > 0.005 or v["runqueue_wait_s"] > 0.005}
    spans: dict[str, dict[str, float]] = {}
    main_tid = next(int(k) for k, v in py.items() if v == "MainThread")
    for name, tid, s0, s1 in raw["spans"]:
        lo, hi = max(s0, t_a), min(s1, t_b)
        if hi <= lo or name == "gabor_observations":
            continue
        who = "main" if tid == main_tid else "other"
        acc = spans.setdefault(f"{who}:{name}", {"s": 0.0, "n": 0})
        acc["s"] += hi - lo
        acc["n"] += 1
    return {
        "steady_window_s": round(wall, 3), "batches_in_window": frames,
        "cores_used_mean": round(sum(g["cpu_s"] for g in groups.values()) / wall, 3),
        "intervals_below_1.5_cores": round(low / max(1, len(intervals)), 3),
        "runqueue_wait_s_total": round(sum(g["runqueue_wait_s"] for g in groups.values()), 3),
        "threads": out_groups,
        "spans_s": {k: {"s": round(v["s"], 3), "n": v["n"], "share_of_wall": round(v["s"] / wall, 3)}
                    for k, v in sorted(spans.items(), key=lambda kv: -kv[1]["s"])},
    }


def loadavg() -> float:
    return float(pathlib.Path("/proc/loadavg").read_text().split()[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dive", type=pathlib.Path, required=True)
    ap.add_argument("--checkout", type=pathlib.Path, default=REPO,
                    help="the tree whose fishtrack runs (PYTHONPATH)")
    ap.add_argument("--label", default="this")
    ap.add_argument("--interval-ms", type=float, default=20.0)
    ap.add_argument("--skip-batches", type=int, default=4)
    ap.add_argument("--extra", default="", help="extra arguments for fishtrack run")
    ap.add_argument("--env", action="append", default=[], help="NAME=VALUE for the child")
    ap.add_argument("--out", type=pathlib.Path,
                    default=REPO / "benchmarks" / "results" / "run_timeline.json")
    ap.add_argument("--keep-raw", type=pathlib.Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        raw_json = pathlib.Path(tmp) / "raw.json"
        cmd = [sys.executable, "-c", CHILD, str(raw_json), str(args.interval_ms), "run",
               str(args.dive), "--out", str(pathlib.Path(tmp) / "out"), "--no-video", "--quiet",
               *args.extra.split()]
        env = {**os.environ, "PYTHONPATH": str(args.checkout)}
        env.update(dict(e.split("=", 1) for e in args.env))
        l0 = loadavg()
        r = subprocess.run(cmd, env=env, cwd=args.checkout, capture_output=True, text=True)
        l1 = loadavg()
        if r.returncode != 0 or not raw_json.exists():
            print(r.stdout[-3000:], r.stderr[-3000:])
            return 1
        raw = json.loads(raw_json.read_text())
        if args.keep_raw:
            args.keep_raw.write_text(json.dumps(raw))
    res = analyse(raw, args.skip_batches)
    res.update({"label": args.label, "checkout": str(args.checkout), "dive": str(args.dive),
                "extra": args.extra, "env": args.env, "load_before": l0, "load_after": l1,
                "wall_s": round(raw["wall_s"], 2), "interval_ms": args.interval_ms})
    print(json.dumps(res, indent=1))
    data = json.loads(args.out.read_text()) if args.out.exists() else {"cases": []}
    data["cases"].append(res)
    args.out.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
