"""Replay :class:`fishtrack.tracking.box_extent.BoxExtent` over a recorded tracker run.

With ``TrackerConfig.box_extent`` the tracker's own box (and so where it follows the fish)
is unchanged: the extent reads the frame and the tracker's centre only. So a run recorded by
``benchmarks/box_extent_diagnosis.py`` (main's boxes) can be replayed with any extent settings
in seconds instead of re-running the tracker — the tuning loop. The real tracker with the
extent on (``bench_tracker_baselines.py``) gives the judged figures.

    PYTHONPATH=$PWD python benchmarks/box_extent_replay.py out/box_extent/sift_cv_k3_track4.json --set box_extent_rate=0.3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks.bench_tracker_baselines import FIXTURE, VIDEO, preset_frames  # noqa: E402
from fishtrack.core.config import TrackerConfig  # noqa: E402
from fishtrack.tracking.box_extent import BoxExtent  # noqa: E402
from fishtrack.tracking.evaluate import VideoFrames, read_truth_csv  # noqa: E402


def frames_and_truth(label: str):
    if "_track" in label:
        tid = int(label.rsplit("_track", 1)[1])
        t = read_truth_csv(FIXTURE)[tid]
        v = VideoFrames(VIDEO)
        return list(v.iter(int(t.frames[0]), int(t.frames[-1]), color="rgb")), t
    name, seed = label.split("_", 3)[-1].rsplit("_seed", 1)
    for p in ("aquarium_pan", "aquarium_crossing", "seagrass_approach", "handheld_shake"):
        if label.endswith(f"{p}_seed{seed}"):
            rgb, t = preset_frames(p, (640, 360), 4.0, int(seed))
            return list(enumerate(rgb)), t
    raise ValueError(label)


def replay(doc, frames, truth, tc: TrackerConfig):
    from fishtrack.tracking.evaluate import _init_box

    rows = {r["frame"]: r for r in doc["rows"]}
    start = int(doc["rows"][0]["frame"]) - 1
    ext = None
    from fishtrack.sift_tracker import to_gray
    from fishtrack.tracking.box_extent import region_motion
    from fishtrack.tracking.camera_motion import estimate_camera_motion
    prev = prev_box = None
    ious, inside, base_iou, base_in = [], [], [], []
    n_meas = n_ok = 0
    reasons = {}
    cpu = []
    for number, img in frames:
        number = int(number)
        gray = to_gray(img)
        if number == start:
            ext = BoxExtent(img, _init_box(truth.boxes[truth.index_of(start)]), tc)
            prev, prev_box = gray, np.array(_init_box(truth.boxes[truth.index_of(start)]), float)
            continue
        motion = None
        if tc.box_extent_cue != "colour" and prev is not None:
            cam = estimate_camera_motion(prev, gray, prev_box, tc)
            if cam.ok:
                def motion(o, sh, pg=prev, g=gray, hom=cam.homography):
                    return region_motion(pg, g, hom, o, sh, tc)
        prev = gray
        r = rows.get(number)
        if r is None or ext is None:
            continue
        i = truth.index_of(number)
        if not truth.visible[i]:
            continue
        if not r["ok"]:
            ious.append(0.0), inside.append(False), base_iou.append(0.0), base_in.append(False)
            continue
        b = np.array(r["box"])
        c = b[:2] + b[2:] / 2
        prev_box = b
        import time as _t
        c0 = _t.process_time()
        m = ext.measure(img, c, b[2:], motion)
        cpu.append(_t.process_time() - c0)
        n_meas += 1
        n_ok += m.ok
        why = m.reason.split(' ')[1] if m.reason else 'ok'  # a word of the refusal's reason
        reasons[why] = reasons.get(why, 0) + 1
        ext.update(m, b[2:])
        cc = c
        if m.ok and tc.box_extent_centre_pull > 0:
            cc = c + tc.box_extent_centre_pull * (m.box[:2] + m.box[2:] / 2 - c)
        out = ext.box_at(cc)
        t = truth.boxes[i]
        for bb, lio, lin in ((out, ious, inside), (b, base_iou, base_in)):
            x0, y0, x1, y1 = bb[0], bb[1], bb[0] + bb[2], bb[1] + bb[3]
            iw = max(0, min(x1, t[2]) - max(x0, t[0])); ih = max(0, min(y1, t[3]) - max(y0, t[1]))
            inter = iw * ih
            lio.append(inter / (bb[2] * bb[3] + (t[2] - t[0]) * (t[3] - t[1]) - inter))
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            lin.append(bool(t[0] <= cx <= t[2] and t[1] <= cy <= t[3]))
    return dict(iou=float(np.mean(ious)), inside=float(np.mean(inside)), base_iou=float(np.mean(base_iou)),
                base_inside=float(np.mean(base_in)), measured=n_ok / max(n_meas, 1), reasons=reasons,
                cpu_ms=1e3 * float(np.median(cpu)) if cpu else float("nan"))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=pathlib.Path)
    ap.add_argument("--set", nargs="*", default=[], help="TrackerConfig field=value")
    ap.add_argument("--grid", nargs="*", default=[], help="field=v1,v2,... (one field)")
    ap.add_argument("--configs", help="a JSON list of dicts of TrackerConfig fields, each one run")
    args = ap.parse_args(argv)
    base = dict(box_extent=True)
    for kv in args.set:
        k, v = kv.split("=")
        base[k] = type(getattr(TrackerConfig(), k))(eval(v))
    data = []
    for p in args.runs:
        doc = json.loads(p.read_text())
        fr, t = frames_and_truth(doc["label"])
        data.append((doc, fr, t))
    grid = [{}]
    if args.grid:
        k, vs = args.grid[0].split("=")
        grid = [{k: type(getattr(TrackerConfig(), k))(eval(v))} for v in vs.split(",")]
    if args.configs:
        grid = json.loads(args.configs)
    for g in grid:
        tc = TrackerConfig(**{**base, **g})
        line = []
        for doc, fr, t in data:
            s = replay(doc, fr, t, tc)
            line.append(f"{doc['label'].replace('sift_cv_k3_', '')}: IoU {s['base_iou']:.3f}->{s['iou']:.3f} "
                        f"in {s['base_inside']:.2f}->{s['inside']:.2f} meas {s['measured']:.2f} {s['reasons']} "
                        f"measure {s['cpu_ms']:.1f} CPU-ms (median)")
        print(g or base, "\n   " + "\n   ".join(line), flush=True)


if __name__ == "__main__":
    main()
