"""The SIFT tracker's speed, frame by frame: start-up apart from steady frames, XLA compiles counted.

Runs ``fishtrack.SiftTracker`` (and OpenCV's ``TrackerMIL`` in the same process; ``TrackerCSRT``
and ``TrackerKCF`` in a subprocess of ``/work/venv-contrib`` where it exists) on the same
decoded frames of

* the checked real tracks (``tests/fixtures/aquarium_tracks.csv`` on
  ``../shared/data/footage/aquarium/aquarium_640x360.mp4``): ``track1`` … ``track5``;
* a synthetic preset at 640×360 and 1920×1080 (``seagrass_approach@640x360``, …; seed 0,
  4 s at 30 Hz, cached under ``out/tracker_presets`` as the baselines benchmark does).

Each ``update`` is timed alone (wall clock and the process's CPU time, all threads), and JAX's
backend-compile events (``jax.monitoring``) are counted per update. A run reports its
``init``, its first ``STARTUP_UPDATES`` updates (where first-use compiles land) and the steady
rest apart: frames per wall second and per CPU-second, and how many compiles (and how many
seconds of them) fell in the steady part. Frame decoding is excluded. The per-frame outputs
(ok, box, state, confidence) go to ``--outputs DIR`` so that two code versions can be compared
bit for bit (``--compare DIR_A DIR_B``).

    PYTHONPATH=$PWD python benchmarks/bench_tracker_speed.py --label after \\
        --runs track1 track2 track3 track4 track5 seagrass_approach@640x360 \\
        --trackers sift_cv sift_jax MIL --contrib --outputs out/tracker_speed/after

Results go to ``benchmarks/results/tracker_speed.json`` under ``--label`` (other labels kept).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time
from typing import Any

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

RESULT = REPO / "benchmarks" / "results" / "tracker_speed.json"
FIXTURE = REPO / "tests" / "fixtures" / "aquarium_tracks.csv"
VIDEO = REPO.parent / "shared" / "data" / "footage" / "aquarium" / "aquarium_640x360.mp4"
FRAME_CACHE = REPO / "out" / "tracker_speed_frames"
CONTRIB_PYTHON = pathlib.Path("/work/venv-contrib/bin/python")
#: Updates after init counted as start-up (first-use compiles of the fixed shapes land here).
STARTUP_UPDATES = 3
#: JAX's event for one XLA compilation (backend compile), as tests/test_batch_padding.py uses.
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"

#: name -> (SiftTracker keyword arguments) or None for an OpenCV tracker.
TRACKERS: dict[str, dict[str, Any] | None] = {
    "sift_cv": dict(backend="jax", detector="opencv"),     # OpenCV SIFT, JAX matching/pose
    "sift_jax": dict(backend="jax", detector=None),        # JAX SIFT (the default detector)
    "sift_torch": dict(backend="torch", detector=None),    # torch SIFT and pose
    "sift_cv_torch": dict(backend="torch", detector="opencv"),
    "MIL": None,
    "KCF": None,
    "CSRT": None,
}


#: Budget settings (detection and the lost state's search schedule; they change outputs), judged
#: with ``--judge NAME`` by ``bench_tracker_baselines`` on the five real tracks and the presets'
#: judging seeds (centre inside / lost said / IoU) into ``tracker_budget.json``:
#: name -> TrackerConfig keywords on top of the default (``sift_cv``: OpenCV SIFT, k = 3).
BUDGETS: dict[str, dict[str, Any]] = {
    # Windows no larger than 384 px (a larger one downsampled to 384) and, once lost for
    # more than 30 frames (1 s), the whole frame searched every 6th frame, not every 2nd.
    "sift_cv_budget": dict(window_sides=(96, 128, 192, 256, 384), reacquire_slow_after=30,
                           reacquire_slow_every=6),
    "sift_cv_window384": dict(window_sides=(96, 128, 192, 256, 384)),
    "sift_cv_slow_lost": dict(reacquire_slow_after=30, reacquire_slow_every=6),
    "sift_cv_k4": dict(keypoint_interval=4),
    # The default itself (main's windowed template search, the whole-frame search coarse to
    # fine), judged in the same job as main's default (sift_cv_slow_lost in main's tree).
    "sift_cv_default": dict(),
    # Judged in one job on commit ad7c34f, where every scale of the windowed template search
    # kept to its window (template_window_exact=True; main's search reached the frame's
    # right edge): that search alone, with the whole-frame search coarse to fine (the best 8
    # peaks refined at the template's resolution), with the search window's margin around
    # the fish at most 96 px (48 a side: a 200-px fish searched in 384 px, not 512), and
    # with keypoint_interval 4.
    "sift_cv_exact_full": dict(template_window_exact=True, template_search="full"),
    "sift_cv_exact_c2f": dict(template_window_exact=True),
    "sift_cv_exact_margin96": dict(template_window_exact=True, template_search="full", window_max_margin=96.0,
                                   window_max_margin_from_side=0.0),
    "sift_cv_exact_k4": dict(template_window_exact=True, template_search="full", keypoint_interval=4),
    # Round 14: the margin cap of 96 px only for boxes of 128 px or more (track 1's big fish
    # capped, track 4's 45-90-px fish, which the cap for every box lost, left alone); the
    # default since, so ``sift_cv_nocap`` is round 13's default window.
    "sift_cv_margin96_from128": dict(window_max_margin=96.0, window_max_margin_from_side=128.0),
    "sift_cv_nocap": dict(window_max_margin=float("inf"), window_max_margin_from_side=0.0),
    # Round 16 (the lost search's cost): the whole frame's keypoints from one OpenCV call
    # with the tiles' budgets applied to it; a back-off to every 12th frame after 3 s lost;
    # both.
    "sift_cv_single": dict(whole_frame_single_call=True),  # judged equal; off (no gain in the tracker's runs)
    "sift_cv_tiles": dict(whole_frame_single_call=False),  # round 15's default (the tiles' calls)
    "sift_cv_slower": dict(reacquire_slower_after=90, reacquire_slower_every=12),
    "sift_cv_single_slower": dict(whole_frame_single_call=True, reacquire_slower_after=90,
                                  reacquire_slower_every=12),
    # Round 17 (the tracked step's cost): the camera fit on half the corners (400 -> 200: its
    # Lucas-Kanade and RANSAC cost per corner), and on a coarser copy (480 -> 320 px wide:
    # 640x360 frames; a 320x240 dive is fitted at its own size either way).
    "sift_cv_corners200": dict(camera_corners=200),
    "sift_cv_camera320": dict(camera_width=320),
}
BUDGET_RESULT = REPO / "benchmarks" / "results" / "tracker_budget.json"


def judge(names: list[str], seeds: list[int], out: pathlib.Path = BUDGET_RESULT) -> int:
    """Score budget settings as ``bench_tracker_baselines`` scores trackers (its protocol, its
    fixture and presets), into :data:`BUDGET_RESULT`."""
    from benchmarks import bench_tracker_baselines as baselines

    for name in names:
        kw = BUDGETS[name]
        baselines.TRACKERS[name] = (lambda kw=kw: baselines._sift("opencv", **kw), "rgb")
    argv = ["--trackers", *names, "--presets", "--preset-size", "640x360", "--seeds", *map(str, seeds),
            "--out", str(out)]
    return baselines.main(argv)


class CompileCounter:
    """Counts JAX backend compiles (and their seconds) while installed."""

    def __init__(self):
        self.count, self.seconds = 0, 0.0
        self._installed = False

    def _listen(self, event, duration, **_kw):
        if event == COMPILE_EVENT:
            self.count += 1
            self.seconds += float(duration)

    def install(self):
        try:
            import jax.monitoring
        except ImportError:
            return self
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        self._installed = True
        return self


# ----------------------------------------------------------------------------- frames

def run_frames(run: str) -> tuple[np.ndarray, tuple[int, int, int, int], dict[str, Any]]:
    """(RGB frames (N, H, W, 3) uint8 starting at the init frame, init box, run info)."""
    from fishtrack.tracking.evaluate import _init_box, read_truth_csv

    if run.startswith("track"):
        tid = int(run[5:])
        path = FRAME_CACHE / f"{run}.npy"
        truth = read_truth_csv(FIXTURE)[tid]
        start, stop = truth.first_visible_frame(), int(truth.frames[-1])
        if not path.exists():
            from fishtrack.tracking.evaluate import VideoFrames

            if not VIDEO.exists():
                raise FileNotFoundError(f"field data not present: {VIDEO}")
            frames = np.stack([f for _, f in VideoFrames(VIDEO).iter(start, stop, color="rgb")])
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, frames)
        frames = np.load(path, mmap_mode="r")
        box = _init_box(truth.boxes[truth.index_of(start)])
        return frames, box, {"source": "real", "track": tid, "frames": [start, stop]}
    preset, size = run.split("@")
    w, h = (int(v) for v in size.split("x"))
    from benchmarks.bench_tracker_baselines import PRESET_SECONDS, preset_frames

    frames, truth = preset_frames(preset, (w, h), PRESET_SECONDS, 0)
    start = truth.first_visible_frame()
    box = _init_box(truth.boxes[truth.index_of(start)])
    return frames[start:], box, {"source": "synthetic", "preset": preset, "seed": 0, "frames": [start, len(frames) - 1]}


def _make(name: str, budget: str | None = None):
    kw = TRACKERS[name]
    if kw is None:
        import cv2

        cls = getattr(cv2, f"Tracker{name}", None)
        if cls is None:
            raise RuntimeError(f"{name}: this cv2 has no Tracker{name}")
        return cls.create(), "bgr"
    from fishtrack import SiftTracker
    from fishtrack.core.config import TrackerConfig

    return SiftTracker(**kw, tracker_config=TrackerConfig(**BUDGETS[budget]) if budget else None), "rgb"


def time_run(name: str, frames: np.ndarray, box, counter: CompileCounter,
             budget: str | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One tracker over one run's frames: the timing summary and per-frame outputs."""
    import cv2

    tracker, color = _make(name, budget)
    conv = (lambda f: np.ascontiguousarray(f)) if color == "rgb" else (lambda f: cv2.cvtColor(np.asarray(f), cv2.COLOR_RGB2BGR))
    imgs = [conv(f) for f in frames]  # decoded and converted before timing
    c0 = counter.count, counter.seconds
    t0, p0 = time.perf_counter(), time.process_time()
    tracker.init(imgs[0], box)
    init = dict(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - p0,
                compiles=counter.count - c0[0], compile_s=counter.seconds - c0[1])
    n = len(imgs) - 1
    wall, cpu = np.zeros(n), np.zeros(n)
    comp, comp_s = np.zeros(n, np.int64), np.zeros(n)
    ok = np.zeros(n, bool)
    boxes = np.full((n, 4), np.nan)
    conf = np.full(n, np.nan)
    state = np.empty(n, object)
    for i in range(n):
        c, cs = counter.count, counter.seconds
        t0, p0 = time.perf_counter(), time.process_time()
        found, b = tracker.update(imgs[i + 1])
        wall[i], cpu[i] = time.perf_counter() - t0, time.process_time() - p0
        comp[i], comp_s[i] = counter.count - c, counter.seconds - cs
        ok[i] = bool(found)
        if found:
            boxes[i] = np.asarray(b, np.float64).reshape(4)
        conf[i] = float(getattr(tracker, "confidence", np.nan))
        state[i] = str(getattr(tracker, "state", "tracking" if found else "lost"))

    def part(sl):
        fw, fc = float(wall[sl].sum()), float(cpu[sl].sum())
        k = len(wall[sl])
        return dict(updates=k, wall_s=round(fw, 3), cpu_s=round(fc, 3),
                    fps=round(k / fw, 2) if fw > 0 else None, cpu_fps=round(k / fc, 2) if fc > 0 else None,
                    compiles=int(comp[sl].sum()), compile_s=round(float(comp_s[sl].sum()), 3),
                    slowest_update_s=round(float(wall[sl].max()), 3) if k else None)

    s = slice(0, STARTUP_UPDATES)
    rest = slice(STARTUP_UPDATES, n)
    summary = dict(init={k: round(v, 3) if isinstance(v, float) else v for k, v in init.items()},
                   startup=part(s), steady=part(rest), all=part(slice(0, n)),
                   frames_with_compiles_after_startup=[int(i + 1) for i in np.flatnonzero(comp[rest]) + STARTUP_UPDATES],
                   ok_rate=round(float(ok.mean()), 4))
    outputs = dict(ok=ok, boxes=boxes, confidence=conf, state=state.astype(str), wall_s=wall, cpu_s=cpu, compiles=comp)
    return summary, outputs


def contrib_peers(runs: list[str], names: list[str]) -> dict[str, dict[str, Any]]:
    """CSRT / KCF in /work/venv-contrib (its cv2 replaces ours), on the same cached frames."""
    if not CONTRIB_PYTHON.exists():
        return {n: {"skipped": f"{CONTRIB_PYTHON} absent"} for n in names}
    out: dict[str, dict[str, Any]] = {}
    for run in runs:
        frames, box, _ = run_frames(run)
        path = FRAME_CACHE / f"_peer_{run.replace('@', '_')}.npy"
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, np.asarray(frames))
        for name in names:
            cmd = [str(CONTRIB_PYTHON), __file__, "--peer-worker", name, str(path), json.dumps(list(box))]
            res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": ""})
            if res.returncode != 0:
                out.setdefault(name, {})[run] = {"error": res.stderr.strip()[-500:]}
            else:
                out.setdefault(name, {})[run] = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"  {name:13s} {run:28s} {_line(out[name][run])}", flush=True)
    return out


def peer_worker(name: str, path: str, box: str) -> int:
    """In the contrib venv: time one OpenCV tracker on cached frames, print its summary JSON."""
    import cv2

    frames = np.load(path, mmap_mode="r")
    imgs = [cv2.cvtColor(np.asarray(f), cv2.COLOR_RGB2BGR) for f in frames]
    tracker = getattr(cv2, f"Tracker{name}").create()
    b = tuple(int(v) for v in json.loads(box))
    t0, p0 = time.perf_counter(), time.process_time()
    tracker.init(imgs[0], b)
    init = dict(wall_s=round(time.perf_counter() - t0, 3), cpu_s=round(time.process_time() - p0, 3))
    wall = cpu = 0.0
    for img in imgs[1:]:
        t0, p0 = time.perf_counter(), time.process_time()
        tracker.update(img)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - p0
    n = len(imgs) - 1
    print(json.dumps(dict(init=init, all=dict(updates=n, wall_s=round(wall, 3), cpu_s=round(cpu, 3),
                                              fps=round(n / wall, 2), cpu_fps=round(n / cpu, 2)),
                          cv2=cv2.__version__)))
    return 0


def _line(s: dict[str, Any]) -> str:
    if "all" not in s:
        return str(s)
    st = s.get("steady", s["all"])
    extra = ""
    if "init" in s and "compiles" in s["init"]:
        extra = (f"  init {s['init']['wall_s']:.1f} s ({s['init']['compiles']} compiles), start-up "
                 f"{s['startup']['wall_s']:.1f} s ({s['startup']['compiles']}), steady compiles {st['compiles']}"
                 f" ({st['compile_s']:.1f} s)")
    return f"steady {st['fps']} fps wall, {st['cpu_fps']} per CPU-s ({st['updates']} updates){extra}"


def compare(a: pathlib.Path, b: pathlib.Path) -> int:
    """Per-frame outputs of two runs' --outputs folders: bit-identical or not, per file."""
    bad = 0
    for fa in sorted(a.glob("*.npz")):
        fb = b / fa.name
        if not fb.exists():
            print(f"{fa.name}: missing in {b}")
            continue
        x, y = np.load(fa, allow_pickle=False), np.load(fb, allow_pickle=False)
        same = all(np.array_equal(x[k], y[k], equal_nan=(x[k].dtype.kind == "f")) for k in ("ok", "boxes", "confidence", "state"))
        first = None
        if not same:
            bad += 1
            diff = ~(np.isclose(x["boxes"], y["boxes"], rtol=0, atol=0, equal_nan=True).all(axis=1)) | (x["ok"] != y["ok"]) \
                | (x["state"] != y["state"]) | ~np.isclose(x["confidence"], y["confidence"], rtol=0, atol=0, equal_nan=True)
            first = int(np.flatnonzero(diff)[0]) + 1 if diff.any() else None
        print(f"{fa.name}: {'bit-identical' if same else f'DIFFERENT from update {first}'} ({len(x['ok'])} updates)")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="*", default=["track1", "track2", "track3", "track4", "track5",
                                                   "seagrass_approach@640x360"])
    ap.add_argument("--trackers", nargs="*", default=["sift_cv", "MIL"], choices=[n for n in TRACKERS if n not in ("KCF", "CSRT")])
    ap.add_argument("--contrib", action="store_true", help="also CSRT and KCF in /work/venv-contrib")
    ap.add_argument("--label", default="current", help="key the results go under in the JSON")
    ap.add_argument("--note", default="", help="a line stored with the results (load, what changed)")
    ap.add_argument("--outputs", type=pathlib.Path, help="folder for per-frame outputs (.npz per tracker and run)")
    ap.add_argument("--out", type=pathlib.Path, default=RESULT)
    ap.add_argument("--compare", nargs=2, type=pathlib.Path, metavar=("DIR_A", "DIR_B"))
    ap.add_argument("--judge", nargs="*", choices=sorted(BUDGETS), metavar="BUDGET",
                    help="score these budget settings (BUDGETS) on the real tracks and presets instead")
    ap.add_argument("--seeds", nargs="*", type=int, default=[1, 2], help="preset seeds for --judge")
    ap.add_argument("--judge-out", type=pathlib.Path, default=BUDGET_RESULT, help="--judge's results file")
    ap.add_argument("--budget", choices=sorted(BUDGETS), help="run the sift trackers with this budget setting")
    ap.add_argument("--peer-worker", nargs=3, metavar=("NAME", "FRAMES", "BOX"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.peer_worker:
        return peer_worker(*args.peer_worker)
    if args.compare:
        return compare(*args.compare)
    if args.judge:
        return judge(args.judge, args.seeds, args.judge_out)
    counter = CompileCounter().install()
    from benchmarks._common import machine_info

    doc = json.loads(args.out.read_text()) if args.out.exists() else {}
    doc["benchmark"] = "tracker_speed"
    doc["protocol"] = (f"each tracker from the true box on the run's first visible frame; every update timed alone "
                       f"(decoding excluded); start-up = init + the first {STARTUP_UPDATES} updates, steady = the "
                       "rest; compiles = JAX backend-compile events; cpu_fps = updates per CPU-second of the "
                       "process (all threads); runs in the order listed in one process per label, so a shape "
                       "compiled in an earlier run is warm in later ones")
    entry = doc.setdefault("labels", {}).setdefault(args.label, {})
    entry["machine"] = machine_info()
    entry["loadavg_start"] = [round(v, 2) for v in os.getloadavg()]
    entry["note"] = args.note
    entry["budget"] = {args.budget: {k: list(v) if isinstance(v, tuple) else v
                                     for k, v in BUDGETS[args.budget].items()}} if args.budget else None
    entry["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results = entry.setdefault("results", {})
    for name in args.trackers:
        for run in args.runs:
            frames, box, info = run_frames(run)
            summary, outputs = time_run(name, frames, box, counter, args.budget if name != "MIL" else None)
            summary.update(info=info, size=[int(frames.shape[2]), int(frames.shape[1])],
                           loadavg=[round(v, 2) for v in os.getloadavg()])
            results.setdefault(name, {})[run] = summary
            print(f"  {name:13s} {run:28s} {_line(summary)}", flush=True)
            if args.outputs is not None:
                args.outputs.mkdir(parents=True, exist_ok=True)
                np.savez(args.outputs / f"{name}_{run.replace('@', '_')}.npz", **outputs)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(doc, indent=1) + "\n")
    if args.contrib:
        for name, runs in contrib_peers(args.runs, ["CSRT", "KCF"]).items():
            results.setdefault(name, {}).update(runs)
    entry["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out} [{args.label}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
