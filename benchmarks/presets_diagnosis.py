"""Frame-by-frame diagnosis of a SiftTracker setting on a real track or a preset run (issue 11).

Per update: the tracker's own box and the true one, which measurement made it
(``SiftTracker.source``), state, confidence, whether the centre lies in the true box, the
figure motion's own displacement against the true box's, and every verified pose's inliers
and whether the poses' ground test (``is_ground_pose``) called it rock. Writes
``out/presets_diagnosis/<label>_<run>.json`` and a contact sheet (every ``--stride``-th
frame: truth green, the tracker's box red, the reported box blue) beside it.

    PYTHONPATH=$PWD python benchmarks/presets_diagnosis.py --setting modes --track 5
    PYTHONPATH=$PWD python benchmarks/presets_diagnosis.py --setting ground0 --preset aquarium_pan --seed 0
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks.bench_tracker_baselines import FIXTURE, VIDEO, preset_frames  # noqa: E402

OUT = REPO / "out" / "presets_diagnosis"

#: The settings' parts (TrackerConfig keyword arguments), combined below.
_MODES = dict(figure_mode_radius_px=1.5)
_CONT = dict(_MODES, figure_mode_continuity=True)
_GROUND0 = dict(reject_ground_poses=True, model_ground_min_motion=0.0)
_HOLD = dict(size_rate_hold=True)

#: Named settings (TrackerConfig keyword arguments on top of the bench's sift_cv_k3).
SETTINGS = {
    "default": {},
    "points": dict(point_tracks=True),
    "modes": _MODES,
    "ground0": _GROUND0,
    "modes_cont": _CONT,
    "mcg_hold": {**_CONT, **_GROUND0, **_HOLD},
    "hold": _HOLD,
    "ground0_hold": {**_GROUND0, **_HOLD},
    "modes_cont_ground": {**_CONT, **_GROUND0},
}


def _recording(fn, record):
    """``fn`` wrapped: after each call, ``record(result, *args, **kwargs)`` (which may keep
    nothing); the result goes back unchanged."""

    def wrapped(*a, **k):
        result = fn(*a, **k)
        record(result, *a, **k)
        return result

    return wrapped


def run(setting: dict, frames, truth, label: str, stride: int, extra_settings=None):
    import cv2

    import fishtrack.sift_tracker as st
    from fishtrack import SiftTracker
    from fishtrack.core.config import TrackerConfig

    tc = TrackerConfig(keypoint_interval=3, **setting)
    tracker = SiftTracker(backend="jax", detector="opencv", tracker_config=tc)
    poses: list[dict] = []

    def keep_pose(res, rec, model, homography, kps, *_):
        if rec.ok:
            which = "anchor" if model is tracker.initial_model else ("model" if model is tracker.model else "good")
            stay = None
            if homography is not None:
                inl = np.flatnonzero(np.asarray(rec.inliers, bool) & (np.asarray(rec.match_index) >= 0))
                at = np.asarray(kps.xy, np.float64)[np.asarray(rec.match_index)[inl]]
                d = np.linalg.norm(at - st.apply_homography(homography, model.xy[inl]), axis=1)
                stay = int((d < tc.model_ground_px).sum())
            poses.append(dict(model=which, n_inliers=int(rec.n_inliers), centre=[round(float(v), 1) for v in rec.centre],
                              stay=stay, ground=bool(res), model_age=getattr(model, "_age", None)))

    measured: list = []

    def keep_measurement(m, *_, **__):
        if isinstance(m, dict):
            measured.append((m["source"], float(m["log_w"])))

    fms: list = []
    tracker._ground_pose = _recording(tracker._ground_pose, keep_pose)
    tracker._measure = _recording(tracker._measure, keep_measurement)
    orig_fm = st.figure_motion
    st.figure_motion = _recording(orig_fm, lambda r, *_, **__: fms.append(r))
    rows = []
    tiles = []
    boxes_t = truth.boxes
    try:
        for i, frame in enumerate(frames):
            tb = boxes_t[i]
            if i == 0:
                x0, y0, x1, y1 = (int(round(float(v))) for v in tb)
                tracker.init(frame, (x0, y0, x1 - x0, y1 - y0))
                continue
            poses.clear()
            fms.clear()
            measured.clear()
            last_own = None if getattr(tracker, "_last_own", None) is None else tracker._last_own.copy()
            ok, box = tracker.update(frame)
            vis = bool(truth.visible[i])
            c = tracker._box[:2] + tracker._box[2:] / 2 - 0.5 if ok else None
            inside = bool(ok and vis and tb[0] <= c[0] + 0.5 <= tb[2] and tb[1] <= c[1] + 0.5 <= tb[3])
            tc_true = (tb[:2] + tb[2:]) / 2 if vis else None
            row = dict(i=i, frame=int(truth.frames[i]), ok=bool(ok), state=tracker.state, source=tracker.source,
                       conf=round(float(tracker.confidence), 3), reason=tracker.reason, visible=vis, inside=inside,
                       box=[round(float(v), 1) for v in tracker._box] if ok else None,
                       truth=[round(float(v), 1) for v in tb] if vis else None,
                       centre_err=(None if c is None or tc_true is None else
                                   [round(float(v), 1) for v in (c - tc_true)]),
                       poses=list(poses), log_w=round(float(tracker._filter.s[0]), 4),
                       log_rate=round(float(tracker._filter.s[1]), 5))
            if measured and measured[-1][0] == "keypoints":
                row["meas_log_w"] = round(measured[-1][1], 4)
            if fms and fms[-1].ok:
                row["fm_disp"] = [round(float(v), 2) for v in fms[-1].displacement]
                row["fm_n"] = int(fms[-1].n_figure)
                if fms[-1].own is not None:
                    row["fm_own"] = [round(float(v), 2) for v in fms[-1].own]
            row["last_own"] = None if last_own is None else [round(float(v), 2) for v in last_own]
            row["pred_own"] = [round(float(v), 2) for v in tracker._filter.velocity]
            if i > 0 and vis and truth.visible[i - 1]:
                pb = boxes_t[i - 1]
                row["truth_disp"] = [round(float(v), 2) for v in ((tb[:2] + tb[2:]) / 2 - (pb[:2] + pb[2:]) / 2)]
            rows.append(row)
            if i % stride == 0:
                img = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR)
                if vis:
                    cv2.rectangle(img, (int(tb[0]), int(tb[1])), (int(tb[2]), int(tb[3])), (0, 255, 0), 2)
                if ok:
                    b = tracker._box
                    cv2.rectangle(img, (int(b[0]), int(b[1])), (int(b[0] + b[2]), int(b[1] + b[3])), (0, 0, 255), 2)
                cv2.putText(img, f"{i} {tracker.source[:4]} {'ok' if ok else 'LOST'}", (5, 30),
                            cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
                tiles.append(cv2.resize(img, (320, 180)))
    finally:
        st.figure_motion = orig_fm
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{label}.json").write_text(json.dumps(rows, indent=0))
    if tiles:
        while len(tiles) % 4:
            tiles.append(np.zeros_like(tiles[0]))
        cv2.imwrite(str(OUT / f"{label}.png"), np.vstack([np.hstack(tiles[k:k + 4]) for k in range(0, len(tiles), 4)]))
    vis_rows = [r for r in rows if r["visible"]]
    hid = [r for r in rows if not r["visible"]]
    ci = sum(r["inside"] for r in vis_rows) / max(1, len(vis_rows))
    lost = sum(not r["ok"] for r in hid) / len(hid) if hid else None
    print(f"{label}: centre inside {ci:.3f} ({len(vis_rows)}), lost said {lost}", flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--setting", default="default")
    ap.add_argument("--set", nargs="*", default=[], help="extra key=value TrackerConfig settings")
    ap.add_argument("--track", type=int)
    ap.add_argument("--preset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--label")
    ap.add_argument("--stop", type=int, help="last update to run (default: all)")
    a = ap.parse_args(argv)
    setting = dict(SETTINGS[a.setting])
    for kv in a.set:
        k, v = kv.split("=")
        setting[k] = {"True": True, "False": False}.get(v, None) if v in ("True", "False") else float(v)
        if k.endswith(("_frames", "_points")) and isinstance(setting[k], float):
            setting[k] = int(setting[k])
    if a.track is not None:
        from fishtrack.tracking.evaluate import VideoFrames, read_truth_csv

        t = read_truth_csv(FIXTURE)[a.track]
        start = t.first_visible_frame()
        i0 = t.index_of(start)
        from fishtrack.tracking.evaluate import TruthTrack

        truth = TruthTrack(t.track_id, t.frames[i0:], t.visible[i0:], t.boxes[i0:], t.sources[i0:])
        frames = (f for _, f in VideoFrames(VIDEO).iter(start, int(t.frames[-1]), color="rgb"))
        name = f"track{a.track}"
    else:
        frames, truth = preset_frames(a.preset, (640, 360), 4.0, a.seed)
        name = f"{a.preset}_s{a.seed}"
    if a.stop is not None:
        import itertools

        frames = itertools.islice(frames, a.stop + 1)
    run(setting, frames, truth, a.label or f"{a.setting}_{name}", a.stride)


if __name__ == "__main__":
    main()
