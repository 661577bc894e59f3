"""Where ``SiftTracker.update``'s time goes, per stage: CPU and wall seconds, exclusive.

The tracker's parts are wrapped by name from outside the library (as ``profile_run.py`` wraps
the runner's): each stage is charged its own CPU time (``time.process_time``: every thread
of the process, so OpenCV's and XLA's threads count) and wall time, *exclusive* (a wrapped
function inside another is charged to itself only); "python / other" is the rest of
``update`` (the tracker's own bookkeeping, the filters, the numpy glue). Stages:

- ``gray``: the colour frame to gray (``to_gray``);
- ``camera motion``: the 480-px copy, corners, Lucas–Kanade and RANSAC homography;
- ``sift (OpenCV)``: ``detectAndCompute`` in the search window (the whole frame's tiles
  while lost) and the keypoints' packing; ``window crop + stretch``: the crop it reads;
- ``ground match``: this frame's keypoints matched to the last keypoint frame's
  (``camera_carried_keypoints``, figure and ground); ``model pruning``: the models' own
  ground test (``ground_model_keypoints``);
- ``pose (JAX)``: the pose op on the backend (matching, Hough, affine fits: the host →
  device copies, the dispatch of two programs and the wait for them); ``pose (host)``: the
  rest of ``Recogniser.recognise`` (the frame view, the padding, the choice among poses);
- ``figure motion``: the box's points against the camera (Lucas–Kanade);
- ``template``: the masked template's matches and correlations;
- ``model refresh``: the new keypoint model and the template's refresh;
- ``box extent``: the reported box's size and shape (``box_extent``);
- ``lost search``: the lost state's whole-frame template search (coarse to fine);
- ``sift whole frame (OpenCV)``: the lost state's keypoint search over the whole frame's
  tiles (``whole-frame crop``: its crops and packing); ``lost search (other)``: the rest of
  ``SiftTracker._reacquire`` (its own bookkeeping; its poses are charged to the pose stages).

Runs: real tracks (``track1`` … ``track5`` of ``tests/fixtures/aquarium_tracks.csv``, as
``bench_tracker_speed.py`` reads them), ``clip`` (the whole real clip, 418 frames, from the
first detector box of ``detections.csv``, as ``bench_run.py`` gives ``fishtrack run --method
sift`` its ``--init-box``), ``dive10`` and ``dive60`` (the 60 s 320×240 "clear" dive of
``bench_run.py``'s dive cache, the tracker as ``fishtrack run --method sift`` builds it:
OpenCV's detector, the truth's first visible box). OpenCV SIFT as detector (``sift_cv``).

    PYTHONPATH=$PWD python benchmarks/profile_tracker.py --runs track1 track3 dive60 [--cprofile DIR]

Writes ``benchmarks/results/tracker_profile.json`` under ``--label``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

RESULT = REPO / "benchmarks" / "results" / "tracker_profile.json"
DIVE_CACHE = pathlib.Path(tempfile.gettempdir()) / "fishtrack_bench_dives"


class StageClock:
    """Exclusive CPU and wall seconds per stage name, with a stack."""

    def __init__(self):
        self.stages: dict[str, dict[str, float]] = {}
        self.stack = ["outside"]
        self.mark = (time.process_time(), time.perf_counter())

    def _charge(self):
        c, w = time.process_time(), time.perf_counter()
        s = self.stages.setdefault(self.stack[-1], {"cpu_s": 0.0, "wall_s": 0.0, "calls": 0})
        s["cpu_s"] += c - self.mark[0]
        s["wall_s"] += w - self.mark[1]
        self.mark = (c, w)

    def enter(self, name):
        if callable(name):
            name = name(self.stack)
        self._charge()
        self.stack.append(name)
        self.stages.setdefault(name, {"cpu_s": 0.0, "wall_s": 0.0, "calls": 0})["calls"] += 1

    def leave(self):
        self._charge()
        self.stack.pop()

    def wrap(self, owner, attr, name):
        fn = getattr(owner, attr)

        def wrapped(*a, **k):
            self.enter(name)
            try:
                return fn(*a, **k)
            finally:
                self.leave()

        setattr(owner, attr, wrapped)


def instrument(clock: StageClock) -> None:
    """Wrap the tracker's parts (module attributes, so every caller sees the wrapper)."""
    from fishtrack import sift_tracker as st
    from fishtrack.tracking import appearance, box_extent, camera_motion, recogniser, search_window
    from fishtrack_jax import backend as jb

    clock.wrap(st, "to_gray", "gray")
    clock.wrap(st, "camera_image", "camera motion")
    clock.wrap(st, "estimate_camera_motion", "camera motion")
    # OpenCV's SIFT in the search window apart from the whole frame's (the lost search).
    clock.wrap(st, "opencv_sift", lambda stack: ("sift whole frame (OpenCV)" if stack[-1] == "whole-frame crop"
                                                 else "sift (OpenCV)"))
    clock.wrap(st, "opencv_sift_all", "sift whole frame (OpenCV)")  # whole_frame_single_call
    clock.wrap(search_window.WindowDetector, "window", "window crop + stretch")
    clock.wrap(search_window.WindowDetector, "whole_frame", "whole-frame crop")
    clock.wrap(st.SiftTracker, "_reacquire", "lost search (other)")
    clock.wrap(st, "camera_carried_keypoints", "ground match")
    clock.wrap(st, "ground_model_keypoints", "model pruning")
    clock.wrap(jb.JaxBackend, "pose_candidates", "pose (JAX)")
    clock.wrap(recogniser.Recogniser, "recognise", "pose (host)")
    clock.wrap(st, "figure_motion", "figure motion")
    for m in ("match", "ncc_at"):
        clock.wrap(appearance.AppearanceModel, m, "template")
    clock.wrap(appearance.AppearanceModel, "distinct_match", "lost search")
    clock.wrap(st.SiftTracker, "_refresh", "model refresh")
    clock.wrap(st.SiftTracker, "_extent_box", "box extent")
    clock.wrap(st.SiftTracker, "update", "python / other")
    del box_extent, camera_motion


def clip_frames():
    """(RGB frames of the whole real clip, the first detector box, info): ``fishtrack run
    --method sift --init-box`` on it, as ``bench_run.py`` runs it."""
    import csv

    from benchmarks.bench_run import FOOTAGE
    from fishtrack.tracking.evaluate import VideoFrames

    video = FOOTAGE / "aquarium_640x360.mp4"
    if not video.exists():
        raise FileNotFoundError(f"field data not present: {video}")
    with open(FOOTAGE / "detections.csv", newline="") as fh:
        row = next(r for r in csv.DictReader(fh) if int(r["frame"]) == 0)
    x0, y0, x1, y1 = (float(row[k]) for k in ("x0", "y0", "x1", "y1"))
    frames = np.stack([f for _, f in VideoFrames(video).iter(0, None, color="rgb")])
    return frames, (x0, y0, x1 - x0, y1 - y0), {"source": "real clip", "frames": [0, len(frames) - 1]}


def dive_frames(seconds: float = 60.0):
    """(RGB frames from the first visible frame, the run's init box, info) of the bench dive."""
    from benchmarks.bench_run import cached_dive
    from fishtrack.dive import open_dive
    from fishtrack.tracker import sift_start

    dive = open_dive(cached_dive(DIVE_CACHE, seconds))
    box, _point, first = sift_start(dive, None)
    frames = np.concatenate([np.asarray(f) for _t, f in dive.frames(64, start=first)])
    return frames, box, {"source": "synthetic dive", "folder": dive.path.name, "first_frame": int(first)}


class _Variant:
    """A code variant for an interleaved A/B in one process: module attributes replaced
    while active (``--ab NAME``: the earlier code of one change, against the current)."""

    def __init__(self, name: str):
        self.name = name
        self._saved: list = []

    def __enter__(self):
        from fishtrack import sift_tracker as st
        from fishtrack.tracking import camera_motion as cm

        if self.name in ("knn_opencv", "round13"):  # the figure/ground matcher as it was: OpenCV's alone
            for mod in (cm, st):
                self._saved.append((mod, "knn_ratio_match", mod.knn_ratio_match))
                mod.knn_ratio_match = cm._knn_ratio_match_opencv
        if self.name == "blas_threads":  # the product matcher on OpenBLAS's own thread count
            self._saved.append((cm._one_blas_thread, "_find", cm._one_blas_thread._find))
            cm._one_blas_thread._find = staticmethod(lambda: None)
        if self.name in ("nocap", "round13"):  # round 13's search window: no margin cap
            _CONFIG.update(window_max_margin=float("inf"))
        if self.name in ("single_call", "single_slower"):  # round 16: the whole frame in one OpenCV call
            _CONFIG.update(whole_frame_single_call=True)
        if self.name in ("slower", "single_slower"):  # round 16: the lost search's back-off
            _CONFIG.update(reacquire_slower_after=90, reacquire_slower_every=12)
        if self.name == "round15_lost":  # round 15's lost search: the tiles' calls, no back-off
            _CONFIG.update(whole_frame_single_call=False, reacquire_slower_after=0)
        if self.name in ("device_match", "round16"):  # the pose op's match always compiled (before round 17)
            from fishtrack.core import knn_product as kp

            self._saved.append((kp, "match_on_host", kp.match_on_host))
            kp.match_on_host = lambda *a, **k: None
        if self.name not in VARIANTS and self.name != "current":
            raise ValueError(f"unknown variant {self.name!r}")
        return self

    def __exit__(self, *exc):
        for mod, attr, fn in reversed(self._saved):
            setattr(mod, attr, fn)
        self._saved.clear()
        _CONFIG.clear()
        return False


#: Variants --ab knows: name -> what it replaces.
VARIANTS = {"knn_opencv": "the figure/ground matcher as OpenCV's BFMatcher alone (before round 14)",
            "nocap": "the search window without round 14's margin cap (window_max_margin=inf)",
            "round13": "both: main's tracker before round 14 (knn_opencv and nocap)",
            "blas_threads": "the product matcher with OpenBLAS on its own threads (not held to one)",
            "single_call": "round 16's option: the whole frame's keypoints from one OpenCV call (whole_frame_single_call)",
            "slower": "round 16's option: the lost search every 12th frame after 90 lost (reacquire_slower_after)",
            "single_slower": "both round 16 options",
            "round15_lost": "round 15's lost search (whole_frame_single_call off, no back-off)",
            "device_match": "the pose op's descriptor match always by its compiled program (before round 17's "
                            "host match)",
            "round16": "main's tracked step before round 17 (device_match)"}
#: TrackerConfig keywords of the active variant.
_CONFIG: dict = {}


_FRAMES: dict[str, tuple] = {}


def _frames(run: str):
    from benchmarks.bench_tracker_speed import run_frames

    if run not in _FRAMES:
        _FRAMES.clear()  # one run's frames held at a time
        if run == "clip":
            frames, box, info = clip_frames()
        elif run.startswith("dive"):
            frames, box, info = dive_frames(float(run[4:]))
        else:
            frames, box, info = run_frames(run)
        _FRAMES[run] = ([np.ascontiguousarray(f) for f in frames], box, info, frames.shape)
    return _FRAMES[run]


def run_one(run: str, clock_out: dict, cprofile_dir: pathlib.Path | None, label: str,
            outputs: dict | None = None) -> dict:
    from benchmarks.bench_tracker_speed import STARTUP_UPDATES
    from fishtrack import SiftTracker

    imgs, box, info, shape = _frames(run)
    from fishtrack.core.config import TrackerConfig

    tracker = SiftTracker(backend="jax", detector="opencv", tracker_config=TrackerConfig(**_CONFIG))
    tracker.init(imgs[0], box)
    for i in range(1, STARTUP_UPDATES + 1):  # first-use costs out of the profile
        tracker.update(imgs[i])
    clock = StageClock()
    prof = None
    if cprofile_dir is not None:
        import cProfile

        prof = cProfile.Profile()
    states: dict[str, int] = {}
    keypoint_frames = 0
    c0, w0 = time.process_time(), time.perf_counter()
    clock.mark = (c0, w0)
    _active.append(clock)
    if prof:
        prof.enable()
    for img in imgs[STARTUP_UPDATES + 1:]:
        ok, b = tracker.update(img)
        if outputs is not None:
            outputs.setdefault("ok", []).append(bool(ok))
            outputs.setdefault("box", []).append(tuple(b) if ok else (np.nan,) * 4)
            outputs.setdefault("state", []).append(tracker.state)
            outputs.setdefault("confidence", []).append(float(tracker.confidence))
        states[tracker.state] = states.get(tracker.state, 0) + 1
        keypoint_frames += int(tracker._since_keypoints == 0)
    if prof:
        prof.disable()
        cprofile_dir.mkdir(parents=True, exist_ok=True)
        prof.dump_stats(str(cprofile_dir / f"{label}_{run}.prof"))
    _active.pop()
    clock._charge()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    n = len(imgs) - STARTUP_UPDATES - 1
    st = {k: v for k, v in clock.stages.items() if k != "outside"}
    order = sorted(st, key=lambda k: -st[k]["cpu_s"])
    return dict(info=info, size=[int(shape[2]), int(shape[1])], updates=n,
                keypoint_frames=keypoint_frames, states=states,
                cpu_s=round(cpu, 3), wall_s=round(wall, 3), cpu_ms_per_update=round(cpu / n * 1e3, 2),
                updates_per_cpu_s=round(n / cpu, 2), loadavg=[round(v, 2) for v in os.getloadavg()],
                stages={k: dict(cpu_s=round(st[k]["cpu_s"], 3), wall_s=round(st[k]["wall_s"], 3),
                                calls=int(st[k]["calls"]), cpu_share=round(st[k]["cpu_s"] / cpu, 3),
                                cpu_ms_per_update=round(st[k]["cpu_s"] / n * 1e3, 2)) for k in order})


#: The clock the wrappers charge (the innermost run's).
_active: list[StageClock] = []


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="*", default=["track1", "track3", "dive60"])
    ap.add_argument("--label", default="current")
    ap.add_argument("--note", default="")
    ap.add_argument("--cprofile", type=pathlib.Path, help="also write a cProfile per run into this folder")
    ap.add_argument("--out", type=pathlib.Path, default=RESULT)
    ap.add_argument("--ab", choices=sorted(VARIANTS), help="interleaved A/B: this variant (A) against the "
                    "current code (B), A B A B per run, outputs compared")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    from benchmarks._common import machine_info

    proxy = _Proxy()
    instrument(proxy)
    doc = json.loads(args.out.read_text()) if args.out.exists() else {}
    doc["benchmark"] = "tracker_profile"
    doc["protocol"] = ("SiftTracker(detector='opencv') from the true box; init and the first 3 updates not "
                       "profiled; each stage's exclusive CPU seconds (time.process_time, all threads) and wall "
                       "seconds; 'python / other' is update's own remainder")
    entry = doc.setdefault("labels", {}).setdefault(args.label, {})
    entry.update(machine=machine_info(), note=args.note, date_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    results = entry.setdefault("results", {})
    if args.ab:
        return ab(args, doc, entry)
    for run in args.runs:
        r = run_one(run, {}, args.cprofile, args.label)
        results[run] = r
        print(f"{run}: {r['updates']} updates, {r['cpu_ms_per_update']} CPU-ms/update, load {r['loadavg'][0]}")
        for k, v in r["stages"].items():
            print(f"   {k:24s} {v['cpu_ms_per_update']:7.2f} CPU-ms/update  {100 * v['cpu_share']:5.1f} %  ({v['calls']} calls)")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out} [{args.label}]")
    return 0


def ab(args, doc, entry) -> int:
    """A B A B … per run in this process; CPU per update of each, outputs compared."""
    entry["ab"] = {"A": args.ab, "A_is": VARIANTS[args.ab], "B": "current"}
    res = entry.setdefault("results", {})
    for run in args.runs:
        rows, outs = {"A": [], "B": []}, {}
        for rep in range(args.repeats):
            for side in ("A", "B"):
                out: dict = {}
                with _Variant(args.ab if side == "A" else "current"):
                    r = run_one(run, {}, None, args.label, outputs=out)
                rows[side].append(r)
                outs.setdefault(side, out)
                print(f"{run} {side}{rep + 1}: {r['cpu_ms_per_update']} CPU-ms/update, wall "
                      f"{1e3 * r['wall_s'] / r['updates']:.1f} ms, load {r['loadavg'][0]}", flush=True)
        same = all(np.array_equal(np.asarray(outs["A"][k]), np.asarray(outs["B"][k]))
                   if k != "box" else np.array_equal(np.asarray(outs["A"][k]), np.asarray(outs["B"][k]), equal_nan=True)
                   for k in ("ok", "box", "state", "confidence"))
        med = {s: float(np.median([r["cpu_ms_per_update"] for r in rows[s]])) for s in rows}
        res[run] = {"A_cpu_ms_per_update": [r["cpu_ms_per_update"] for r in rows["A"]],
                    "B_cpu_ms_per_update": [r["cpu_ms_per_update"] for r in rows["B"]],
                    "A_over_B_median": round(med["A"] / med["B"], 3), "outputs_identical": bool(same),
                    "loadavg": [r["loadavg"][0] for s in rows for r in rows[s]],
                    "stages_A": rows["A"][0]["stages"], "stages_B": rows["B"][0]["stages"]}
        print(f"{run}: A/B CPU {res[run]['A_over_B_median']}, outputs identical {same}", flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out} [{args.label}]")
    return 0


class _Proxy:
    """The wrappers' clock: forwards to the active run's :class:`StageClock` (none: no-op)."""

    def wrap(self, owner, attr, name):
        fn = getattr(owner, attr)

        def wrapped(*a, **k):
            if not _active:
                return fn(*a, **k)
            clock = _active[-1]
            clock.enter(name)
            try:
                return fn(*a, **k)
            finally:
                clock.leave()

        setattr(owner, attr, wrapped)


if __name__ == "__main__":
    raise SystemExit(main())
