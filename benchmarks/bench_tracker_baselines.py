"""OpenCV's trackers (and today's fishtrack.SiftTracker) on the checked real-footage tracks.

Each tracker starts from the same box on each track of ``tests/fixtures/aquarium_tracks.csv``
(the track's first visible frame, the true box rounded to whole pixels) and runs to the track's
last frame through :func:`fishtrack.tracking.evaluate.evaluate_tracker`; the scores and the
``update`` rate go to ``benchmarks/results/tracker_baselines.json``.

OpenCV's MIL comes with ``opencv-python-headless`` (the project's venv); KCF and CSRT need
``opencv-contrib-python-headless``, which replaces ``cv2`` and so lives in a separate venv.
Run it in both; each run updates only its own trackers' entries in the JSON::

    PYTHONPATH=$PWD /work/main/.venv/bin/python benchmarks/bench_tracker_baselines.py
    PYTHONPATH=$PWD /work/venv-contrib/bin/python benchmarks/bench_tracker_baselines.py

Default trackers: every one this environment has (MIL, KCF, CSRT where cv2 has them; ``sift``,
``fishtrack.SiftTracker`` with the JAX backend, and ``sift_cv``, the same with OpenCV's SIFT
as its detector, where fishtrack's dependencies import); the setting variants
``sift_cv_k1`` / ``sift_cv_k3`` (``keypoint_interval`` 1 / 3) and their ``_ungated`` twins
(``gate_pose_clusters=False``) run only when named. Runs are repeatable bit for bit (same
boxes on every run: ``tests/test_tracking_robust.py::test_runs_repeat_frame_by_frame``), so
two settings' figures differ by what the settings do. ``--sheets`` also writes each run's
per-frame state/source/confidence/reason next to its sheet. ``--presets`` also scores them on
the synthetic tracking presets (``PRESET_RUNS``), a check disjoint from the clip the
defaults were chosen on.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
from typing import Any, Callable

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks._common import RESULTS, machine_info  # noqa: E402
from fishtrack.tracking.evaluate import VideoFrames, evaluate_tracker, read_truth_csv  # noqa: E402

FIXTURE = REPO / "tests" / "fixtures" / "aquarium_tracks.csv"
VIDEO = REPO.parent / "shared" / "data" / "footage" / "aquarium" / "aquarium_640x360.mp4"
RESULT = RESULTS / "tracker_baselines.json"


def _opencv(name: str) -> Callable[[], Any] | None:
    import cv2

    cls = getattr(cv2, name, None)
    return None if cls is None else cls.create


def _sift(detector=None, **tracker_config) -> Callable[[], Any] | None:
    try:
        import jax  # noqa: F401 - SiftTracker imports it only when built

        from fishtrack import SiftTracker
        from fishtrack.core.config import TrackerConfig
    except Exception:  # noqa: BLE001 - fishtrack's deps (jax) absent in the contrib venv
        return None
    return lambda: SiftTracker(backend="jax", detector=detector, tracker_config=TrackerConfig(**tracker_config))


#: The moving blob's round-12 settings (the first background without the fish, hole filling
#: and a wider closing, merges by the area jump, coasting through a merge): judged
#: 2026-12-21, better on the crossing presets, worse on real tracks 1, 2, 3 and 5; an option.
BLOB_ROUND12 = dict(blob_protect_box=True, blob_stable_lag=3, blob_close_fraction=0.3, blob_fill_holes=True,
                    blob_merge_area_ratio=1.4, blob_merge_coast_frames=30)

# name -> (factory maker, colour order the tracker takes)
TRACKERS: dict[str, tuple[Callable[[], Callable[[], Any] | None], str]] = {
    "MIL": (lambda: _opencv("TrackerMIL"), "bgr"),
    "KCF": (lambda: _opencv("TrackerKCF"), "bgr"),
    "CSRT": (lambda: _opencv("TrackerCSRT"), "bgr"),
    "sift": (_sift, "rgb"),
    "sift_cv": (lambda: _sift("opencv"), "rgb"),  # OpenCV's SIFT as the detector
    # The same with SIFT on every 3rd frame while followed (the speed setting).
    "sift_cv_k1": (lambda: _sift("opencv", keypoint_interval=1), "rgb"),
    "sift_cv_k3": (lambda: _sift("opencv", keypoint_interval=3), "rgb"),
    # The models' figure and ground on (TrackerConfig.prune_ground_model; off by default:
    # it lost real track 4).
    "sift_cv_k3_ground": (lambda: _sift("opencv", keypoint_interval=3, prune_ground_model=True), "rgb"),
    # Figure motion gated by its innovation (3 sd) and template-only frames measuring no
    # size (tried and judged 2026-12-21, not taken: docs/tracking.md).
    "sift_cv_k3_gate_nosize": (lambda: _sift("opencv", keypoint_interval=3, appearance_measures_size=False,
                                             figure_gate_sigmas=3.0), "rgb"),
    # The poses' figure and ground on (TrackerConfig.reject_ground_poses; off by default).
    "sift_cv_k3_ground_poses": (lambda: _sift("opencv", keypoint_interval=3, reject_ground_poses=True), "rgb"),
    # The moving-blob measurement (TrackerConfig.motion_blob, fishtrack.tracking.motion_blob).
    "sift_cv_k3_blob": (lambda: _sift("opencv", keypoint_interval=3, motion_blob=True), "rgb"),
    # ... with round 12's start-up, merge and coasting settings (docs/tracking.md).
    "sift_cv_k3_blob_r12": (lambda: _sift("opencv", keypoint_interval=3, motion_blob=True, **BLOB_ROUND12), "rgb"),
    # The reported box's size and shape from the figure's extent (TrackerConfig.box_extent,
    # fishtrack.tracking.box_extent; round 13; the default since, so sift_cv_k3 run now gives
    # the same; the JSON's sift_cv_k3 entries are main's, before it) ...
    "sift_cv_k3_extent": (lambda: _sift("opencv", keypoint_interval=3, box_extent=True), "rgb"),
    # ... and with the windowed template search kept in its window (template_window_exact).
    "sift_cv_k3_extent_exact": (lambda: _sift("opencv", keypoint_interval=3, box_extent=True,
                                              template_window_exact=True), "rgb"),
    # ... without following the tracker's size where the extent measures nothing (the first
    # judging job of round 13) ...
    "sift_cv_k3_extent_nofollow": (lambda: _sift("opencv", keypoint_interval=3, box_extent=True,
                                                 box_extent_follow_tracker=False), "rgb"),
    # ... and main's box (the tracker's own: the size filter's width, the init box's aspect).
    "sift_cv_k3_noextent": (lambda: _sift("opencv", keypoint_interval=3, box_extent=False), "rgb"),
    # The fish's figure points by the modes of their own motion (TrackerConfig.figure_mode_radius_px,
    # fishtrack.tracking.figure_modes; round 13).
    "sift_cv_k3_modes": (lambda: _sift("opencv", keypoint_interval=3, figure_mode_radius_px=1.5), "rgb"),
    # ... with the poses' figure and ground at once (reject_ground_poses, model_ground_min_motion 0).
    "sift_cv_k3_modes_ground": (lambda: _sift("opencv", keypoint_interval=3, figure_mode_radius_px=1.5,
                                              reject_ground_poses=True, model_ground_min_motion=0.0), "rgb"),
    # The poses' figure and ground whatever the prediction (model_ground_min_motion 0; round 13).
    "sift_cv_k3_ground0": (lambda: _sift("opencv", keypoint_interval=3, reject_ground_poses=True,
                                         model_ground_min_motion=0.0), "rgb"),
    # Round 15 (docs/tracking.md): the figure modes chosen by continuity with the last
    # figure frame's own motion (TrackerConfig.figure_mode_continuity) ...
    "sift_cv_k3_modes_cont": (lambda: _sift("opencv", keypoint_interval=3, figure_mode_radius_px=1.5,
                                            figure_mode_continuity=True), "rgb"),
    # ... and with the poses' figure and ground whatever the prediction (ground0).
    "sift_cv_k3_modes_cont_ground": (lambda: _sift("opencv", keypoint_interval=3, figure_mode_radius_px=1.5,
                                                   figure_mode_continuity=True, reject_ground_poses=True,
                                                   model_ground_min_motion=0.0), "rgb"),
    # The size filter's rate held on frames that measure no size (TrackerConfig.size_rate_hold) ...
    "sift_cv_k3_hold": (lambda: _sift("opencv", keypoint_interval=3, size_rate_hold=True), "rgb"),
    # ... with the poses' ground test whatever the prediction (ground0; round 15: ground0's drop on
    # real track 4 was its box growing by the extrapolated rate) ...
    "sift_cv_k3_ground0_hold": (lambda: _sift("opencv", keypoint_interval=3, reject_ground_poses=True,
                                              model_ground_min_motion=0.0, size_rate_hold=True), "rgb"),
    # ... with the continuous figure modes and the poses' ground test (round 15; the JSON's
    # *_v0 / *_v1 entries are earlier continuity rules' runs of these settings, the code now
    # is v2: the continuing mode gives way to a better-supported rule's choice).
    "sift_cv_k3_mcg2_hold": (lambda: _sift("opencv", keypoint_interval=3, figure_mode_radius_px=1.5,
                                           figure_mode_continuity=True, reject_ground_poses=True,
                                           model_ground_min_motion=0.0, size_rate_hold=True), "rgb"),
    # "Still on the fish" (round 15, fishtrack.tracking.identity): main's tracker, without it
    # (pose_budget_frames 0; the sift_cv_k3 entries of the JSON are older, before round 13) ...
    "sift_cv_k3_main_abda4aa": (lambda: _sift("opencv", keypoint_interval=3, pose_budget_frames=0), "rgb"),
    # ... lost after 45 updates without a keypoint pose whose inliers move unlike the camera ...
    "sift_cv_k3_lost": (lambda: _sift("opencv", keypoint_interval=3, pose_budget_frames=45,
                                      pose_budget_moving=True, pose_budget_template_ncc=2.0), "rgb"),
    # ... and the verified template agreeing at >= 0.8 also resetting it (the default since
    # round 15: sift_cv_k3 gives the same) ...
    "sift_cv_k3_lost_tmpl": (lambda: _sift("opencv", keypoint_interval=3, pose_budget_frames=45,
                                           pose_budget_moving=True, pose_budget_template_ncc=0.8), "rgb"),
    # ... any verified pose resetting the count, the template never ...
    "sift_cv_k3_budget": (lambda: _sift("opencv", keypoint_interval=3, pose_budget_frames=45,
                                        pose_budget_moving=False, pose_budget_template_ncc=2.0), "rgb"),
    # A keypoint frame where the figure points move fast (figure_fast_fraction; round 15),
    # on main's tracker (no pose budget).
    "sift_cv_k3_fast": (lambda: _sift("opencv", keypoint_interval=3, figure_fast_fraction=0.2,
                                      pose_budget_frames=0), "rgb"),
    # Round 16: the default plus short point tracks labelled by motion continuity, the box
    # carried by the fish's own similarity (point_tracks; issue 11).
    "sift_cv_k3_points": (lambda: _sift("opencv", keypoint_interval=3, point_tracks=True), "rgb"),
    # ... handing the fish back where its points' shift falls below ground_px (a variant
    # tried after the judging of sift_cv_k3_points; docs/tracking.md, round 16).
    "sift_cv_k3_points_moving": (lambda: _sift("opencv", keypoint_interval=3, point_tracks=True,
                                              point_tracks_min_shift_px=0.75), "rgb"),
    # Pose clusters not gated by the prediction (the previous round's identity rule).
    "sift_cv_k1_ungated": (lambda: _sift("opencv", keypoint_interval=1, gate_pose_clusters=False), "rgb"),
    "sift_cv_k3_ungated": (lambda: _sift("opencv", keypoint_interval=3, gate_pose_clusters=False), "rgb"),
}


#: Setting variants of sift_cv, run only when named (``--trackers``).
VARIANTS = ("sift_cv_k1", "sift_cv_k3", "sift_cv_k1_ungated", "sift_cv_k3_ungated", "sift_cv_k3_ground",
            "sift_cv_k3_gate_nosize", "sift_cv_k3_ground_poses", "sift_cv_k3_blob", "sift_cv_k3_blob_r12",
            "sift_cv_k3_extent", "sift_cv_k3_extent_exact", "sift_cv_k3_noextent",
            "sift_cv_k3_extent_nofollow",
            "sift_cv_k3_modes", "sift_cv_k3_modes_ground", "sift_cv_k3_ground0",
            "sift_cv_k3_modes_cont", "sift_cv_k3_modes_cont_ground", "sift_cv_k3_hold", "sift_cv_k3_mcg2_hold",
            "sift_cv_k3_ground0_hold",
            "sift_cv_k3_main_abda4aa", "sift_cv_k3_lost", "sift_cv_k3_lost_tmpl", "sift_cv_k3_budget",
            "sift_cv_k3_fast", "sift_cv_k3_points", "sift_cv_k3_points_moving")


def environment() -> dict[str, Any]:
    import cv2

    info = {"python_executable": sys.executable, "cv2": cv2.__version__,
            "cv2_package": ("opencv-contrib-python-headless" if hasattr(cv2, "TrackerCSRT")
                            else "opencv-python-headless")}
    try:
        import jax

        info["jax"] = jax.__version__
    except Exception:  # noqa: BLE001
        pass
    return info


def markdown_table(doc: dict[str, Any]) -> str:
    """Rows: track; columns: each tracker's centre-inside / lost-reported / IoU / fps."""
    names = list(doc["results"])
    tracks = sorted({int(t) for r in doc["results"].values() for t in r["tracks"]})

    def cell(s):
        if s is None:
            return "–"
        lost = s["lost_reported_rate"]
        lost = "–" if lost is None else f"{100 * lost:.0f} %"
        return (f"{100 * s['centre_inside_rate']:.0f} % / {lost} / {s['mean_iou']:.2f} / "
                f"{s['fps']:.0f}")

    head = "| track (visible / out of view) | " + " | ".join(names) + " |"
    rows = [head, "|---" * (len(names) + 1) + "|"]
    for t in tracks:
        first = next(r["tracks"][str(t)] for r in doc["results"].values() if str(t) in r["tracks"])
        rows.append(f"| {t} ({first['visible_frames']} / {first['hidden_frames']}) | "
                    + " | ".join(cell(doc["results"][n]["tracks"].get(str(t))) for n in names)
                    + " |")
    return "\n".join(rows)


class StepLog:
    """Wraps a fishtrack tracker: what it said on each update (state, source, confidence,
    reason), for the sheets' diagnosis; the tracker's outputs are passed on unchanged."""

    def __init__(self, tracker):
        self.tracker, self.steps = tracker, []

    def init(self, frame, box):
        return self.tracker.init(frame, box)

    def update(self, frame):
        ok, box = self.tracker.update(frame)
        t = self.tracker
        self.steps.append({"ok": bool(ok), "state": t.state, "source": getattr(t, "source", ""),
                           "confidence": round(float(t.confidence), 3), "reason": t.reason})
        return ok, box


def return_delays(run, truth) -> list:
    """Re-acquisition delay per return of the fish: for each scored visible frame that
    follows an out-of-view one, the frames from it to the first frame the tracker is on the
    fish (ok, centre inside the true box), 0 = at once; None where that never comes before
    the run ends. (Round 16: what a cheaper lost search costs.)"""
    import numpy as np

    from fishtrack.tracking.evaluate import centre_inside

    idx = np.asarray(run.frames, np.int64) - truth.frames[0]
    vis = truth.visible[idx]
    on = np.asarray(run.ok, bool) & centre_inside(np.asarray(run.boxes, np.float64), truth.boxes[idx]) & vis
    out = []
    for i in np.flatnonzero(vis[1:] & ~vis[:-1]) + 1:
        hit = np.flatnonzero(on[i:])
        out.append(int(hit[0]) if hit.size else None)
    return out


WARMUP_FRAMES = 30  # untimed frames per tracker before the timed runs
SHEET_STRIDE = 10   # frames between tiles of a run's sheet (a track of 400 frames: 40 tiles)


def write_sheet(video: VideoFrames, truth, run, path: pathlib.Path) -> None:
    """Whole frames at half size, every SHEET_STRIDE-th scored frame: truth and tracker boxes."""
    import cv2
    import numpy as np

    wanted = {int(f): i for i, f in enumerate(run.frames) if i % SHEET_STRIDE == 0}
    tiles = []
    for number, bgr in video.iter(int(run.frames[0]), int(run.frames[-1]), color="bgr"):
        if number not in wanted:
            continue
        i = wanted[number]
        img = bgr.copy()
        tb = truth.boxes[truth.index_of(number)]
        if truth.visible[truth.index_of(number)]:
            cv2.rectangle(img, (int(tb[0]), int(tb[1])), (int(tb[2]), int(tb[3])), (0, 255, 0), 2)
        if run.ok[i]:
            b = run.boxes[i]
            cv2.rectangle(img, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), (0, 0, 255), 2)
        label = f"f{number} {'ok' if run.ok[i] else 'LOST'}"
        cv2.putText(img, label, (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
        tiles.append(cv2.resize(img, (320, 180)))
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack([np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)]))


#: Synthetic check disjoint from the real clip (the defaults were chosen on the clip): each
#: tracking preset at 640×360 and one at 1920×1080, seed 0, 4 s at 30 Hz.
PRESET_RUNS = (("aquarium_pan", (640, 360)), ("aquarium_crossing", (640, 360)),
               ("seagrass_approach", (640, 360)), ("handheld_shake", (640, 360)),
               ("seagrass_approach", (1920, 1080)))
PRESET_SECONDS = 4.0


def preset_truth(truth) -> Any:
    """A synthetic sequence's target as a :class:`TruthTrack` (corner boxes, exact)."""
    import numpy as np

    from fishtrack.tracking.evaluate import TruthTrack

    b = truth.target_boxes
    vis = truth.target_visible & np.all(np.isfinite(b), axis=1)
    corners = np.where(vis[:, None], np.c_[b[:, :2], b[:, :2] + b[:, 2:]], np.nan)
    return TruthTrack(track_id=0, frames=np.arange(truth.n_frames), visible=vis, boxes=corners,
                      sources=np.full(truth.n_frames, "hand"))


#: Rendered preset frames and their truth, kept for the run in the contrib venv (which has
#: no scikit-image to render them): raw uint8 .npy, the same pixels for every tracker.
PRESET_CACHE = REPO / "out" / "tracker_presets"


def preset_frames(preset: str, size, seconds: float, seed: int = 0):
    """(RGB frames (N, H, W, 3) uint8, TruthTrack) of a preset run, rendered or cached."""
    import numpy as np

    from fishtrack.tracking.evaluate import TruthTrack

    key = f"{preset}@{size[0]}x{size[1]}_{seconds:g}s_seed{seed}"
    path = PRESET_CACHE / key
    if (path / "frames.npy").exists():
        t = np.load(path / "truth.npz")
        return (np.load(path / "frames.npy", mmap_mode="r"),
                TruthTrack(0, t["frames"], t["visible"], t["boxes"], np.full(len(t["frames"]), "hand")))
    from fishtrack.synth import tracking_sequence

    frames, st = tracking_sequence(preset, seed=seed, size=size, seconds=seconds)
    rgb = np.stack(list(frames))
    truth = preset_truth(st)
    path.mkdir(parents=True, exist_ok=True)
    np.save(path / "frames.npy", rgb)
    np.savez(path / "truth.npz", frames=truth.frames, visible=truth.visible, boxes=truth.boxes)
    return rgb, truth


def save(doc, path: pathlib.Path) -> None:
    """The results so far (after every track: a long run stopped early keeps them)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")


def preset_key(preset: str, size, seed: int = 0) -> str:
    """The JSON key of a preset run: ``name@WxH`` for seed 0 (as before), ``…#seedN`` else."""
    return f"{preset}@{size[0]}x{size[1]}" + ("" if seed == 0 else f"#seed{seed}")


def run_presets(factories, doc, seconds: float = PRESET_SECONDS, runs=PRESET_RUNS,
                out_path: pathlib.Path | None = None, seeds=(0,)) -> None:
    """Every tracker on every preset run, scored as the real tracks; into doc["presets"]."""
    import cv2

    out = doc.setdefault("presets", {})
    doc["presets_protocol"] = (f"{seconds:g} s at the preset's 30 Hz, the target fish started "
                               "from its exact box on its first visible frame; scored as the real "
                               "tracks; seed 0 unless the key says #seedN (seed 0 tunes, 1 and 2 judge)")
    for (preset, size), seed in ((r, s) for s in seeds for r in runs):
        key = preset_key(preset, size, seed)
        rgb, truth = preset_frames(preset, size, seconds, seed)
        for name, (factory, color) in factories.items():
            imgs = (f if color == "rgb" else cv2.cvtColor(f, cv2.COLOR_RGB2BGR) for f in rgb)
            t0 = time.perf_counter()
            run = evaluate_tracker(factory(), enumerate(imgs), truth)
            s = run.score.as_dict()
            s["wall_s"] = round(time.perf_counter() - t0, 2)
            s["return_delays"] = return_delays(run, truth)
            out.setdefault(name, {})[key] = s
            if out_path is not None:
                save(doc, out_path)
            lost = s["lost_reported_rate"]
            print(f"{name:5s} {key}: centre inside {s['centre_inside_rate']:.3f} "
                  f"({s['visible_frames']} visible), lost reported "
                  f"{'-' if lost is None else f'{lost:.3f}'} ({s['hidden_frames']} hidden), "
                  f"returns {s['return_delays']}, "
                  f"{s['fps']:.1f} fps ({s['cpu_fps']:.1f} per CPU-s)", flush=True)
        del rgb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trackers", nargs="*", choices=sorted(TRACKERS),
                    help="default: all this environment has")
    ap.add_argument("--tracks", nargs="*", type=int, help="default: all in the fixture")
    ap.add_argument("--out", type=pathlib.Path, default=RESULT)
    ap.add_argument("--sheets", action="store_true",
                    help="also write out/tracker_baselines/<tracker>_track<id>.png: every "
                         "SHEET_STRIDE-th frame, truth green, the tracker's box red")
    ap.add_argument("--presets", action="store_true",
                    help="also score the trackers on the synthetic tracking presets (PRESET_RUNS)")
    ap.add_argument("--no-real", action="store_true", help="skip the real clip's tracks")
    ap.add_argument("--preset-size", help="only the preset runs of this size, e.g. 640x360")
    ap.add_argument("--seeds", nargs="*", type=int, default=[0],
                    help="preset seeds (default 0, the tuning seed; 1 2 judge)")
    ap.add_argument("--presets-only", nargs="*", help="only these preset names")
    ap.add_argument("--table", action="store_true",
                    help="print the results file as a Markdown table and stop")
    args = ap.parse_args(argv)
    if args.table:
        print(markdown_table(json.loads(args.out.read_text())))
        return 0
    if not VIDEO.exists():
        print(f"field data not present: {VIDEO} (shared/ lies beside the clone)", file=sys.stderr)
        return 2
    truth = read_truth_csv(FIXTURE)
    track_ids = args.tracks or sorted(truth)
    names = args.trackers or [n for n in TRACKERS if n not in VARIANTS]
    factories = {}
    for name in names:
        make, color = TRACKERS[name]
        factory = make()
        if factory is None:
            if args.trackers:
                print(f"{name}: not available in this environment ({sys.executable})",
                      file=sys.stderr)
                return 2
            continue
        factories[name] = (factory, color)
    video = VideoFrames(VIDEO)
    doc: dict[str, Any] = {}
    if args.out.exists():
        doc = json.loads(args.out.read_text())
    doc.setdefault("benchmark", "tracker_baselines")
    doc["fixture"] = str(FIXTURE.relative_to(REPO))
    doc["video"] = "../shared/data/footage/aquarium/aquarium_640x360.mp4"
    doc["protocol"] = ("each tracker starts on each track's first visible frame from the true "
                       "box rounded to whole pixels, and updates on every frame to the track's "
                       "last; fps = update calls per second (decoding excluded) after an untimed "
                       "warm-up of 30 frames per tracker (JAX compiles; a shape first met later "
                       "is timed), measured on a shared, loaded 2-core machine")
    doc.setdefault("machines", {})
    doc.setdefault("results", {})
    env = environment()
    doc["machines"][env["cv2_package"]] = {**machine_info(), **env}
    for name, (factory, color) in factories.items():
        # Warm-up, untimed, every tracker alike: the first WARMUP_FRAMES of the first track
        # (JAX compiles its fixed shapes on first use; a shape first met later is timed).
        t = truth[track_ids[0]]
        evaluate_tracker(factory(), video.iter(int(t.frames[0]), int(t.frames[0]) + WARMUP_FRAMES,
                                               color=color), t,
                         stop_frame=int(t.frames[0]) + WARMUP_FRAMES)
    for name, (factory, color) in ({} if args.no_real else factories).items():
        entry = {"environment": env["cv2_package"], "color": color, "tracks": {}}
        for tid in track_ids:
            t = truth[tid]
            t0 = time.perf_counter()
            tracker = factory()
            if args.sheets and hasattr(tracker, "state"):
                tracker = StepLog(tracker)
            run = evaluate_tracker(tracker, video.iter(int(t.frames[0]), int(t.frames[-1]),
                                                       color=color), t)
            s = run.score.as_dict()
            s["wall_s"] = round(time.perf_counter() - t0, 2)
            s["return_delays"] = return_delays(run, t)
            entry["tracks"][str(tid)] = s
            doc["results"][name] = entry
            save(doc, args.out)
            if args.sheets:
                write_sheet(video, t, run, REPO / "out" / "tracker_baselines" /
                            f"{name}_track{tid}.png")
                if isinstance(tracker, StepLog):
                    steps = [{"frame": int(f), **st} for f, st in zip(run.frames, tracker.steps)]
                    (REPO / "out" / "tracker_baselines" / f"{name}_track{tid}_steps.json").write_text(
                        json.dumps(steps, indent=0))
            lost = s["lost_reported_rate"]
            print(f"{name:5s} track {tid}: centre inside {s['centre_inside_rate']:.3f} "
                  f"({s['visible_frames']} visible), lost reported "
                  f"{'-' if lost is None else f'{lost:.3f}'} ({s['hidden_frames']} hidden), "
                  f"IoU {s['mean_iou']:.3f}, first loss {s['frames_to_first_loss']}, "
                  f"returns {s['return_delays']}, "
                  f"{s['fps']:.1f} fps ({s['cpu_fps']:.1f} per CPU-s)", flush=True)
        doc["results"][name] = entry
    if args.presets:
        runs = [r for r in PRESET_RUNS if args.preset_size in (None, f"{r[1][0]}x{r[1][1]}")
                and (not args.presets_only or r[0] in args.presets_only)]
        if args.presets_only:  # in the order given
            runs.sort(key=lambda r: args.presets_only.index(r[0]))
        run_presets(factories, doc, runs=runs, out_path=args.out, seeds=args.seeds)
    save(doc, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
