"""How fast the fish turn and how the crossings look: the real clip's checked tracks against
the synthetic presets' truth (issue 11, round 16's premise check).

Per sequence: the box's shape change (the largest |Δ log(w/h)| over any 8 consecutive frames,
and over one frame), the heading change of the box centre's motion (its direction from a
3-frame central difference, only where the speed is ≥ 1 px a frame; the largest change over
any 8 frames), the median speed, and for the presets the camera-compensated motion (the
true homography); crossings: frames where another fish's box overlaps the target's by IoU ≥
0.1, with the two fishes' relative velocity there. Real tracks are in the camera's frame (the
clip's slow pan, ≤ 1–2 px a frame, is not removed).

    PYTHONPATH=$PWD python benchmarks/turn_rates.py [--seeds 0 1 2] [--json out.json]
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

FIXTURE = REPO / "tests" / "fixtures" / "aquarium_tracks.csv"
WINDOW = 8


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (N, 4) x, y, w, h boxes row by row (NaN rows give 0)."""
    x0 = np.maximum(a[:, 0], b[:, 0])
    y0 = np.maximum(a[:, 1], b[:, 1])
    x1 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2])
    y1 = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return np.nan_to_num(inter / union)


def shape_and_heading(boxes: np.ndarray, motion: np.ndarray | None = None) -> dict:
    """boxes (N, 4) x, y, w, h (NaN where unseen); motion (N, 2) the centre's own motion per
    frame (None: the centre's differences)."""
    la = np.log(boxes[:, 2] / boxes[:, 3])
    d1 = np.abs(np.diff(la))
    dw = np.array([np.nanmax(np.abs(la[i:i + WINDOW + 1] - la[i])) for i in range(max(1, len(la) - WINDOW))])
    c = boxes[:, :2] + boxes[:, 2:] / 2
    v = (c[2:] - c[:-2]) / 2 if motion is None else (motion[1:-1] + motion[2:]) / 2
    speed = np.linalg.norm(v, axis=1)
    ang = np.where(speed >= 1.0, np.arctan2(v[:, 1], v[:, 0]), np.nan)
    dh = []
    for i in range(max(1, len(ang) - WINDOW)):
        a = ang[i:i + WINDOW + 1]
        a0 = a[0]
        if not np.isfinite(a0):
            continue
        d = np.abs((a - a0 + np.pi) % (2 * np.pi) - np.pi)
        if np.any(np.isfinite(d)):
            dh.append(np.nanmax(d))
    return dict(max_dlog_aspect_1=float(np.nanmax(d1)) if np.any(np.isfinite(d1)) else None,
                max_dlog_aspect_8=float(np.nanmax(dw)) if np.any(np.isfinite(dw)) else None,
                p90_dlog_aspect_8=float(np.nanpercentile(dw, 90)) if np.any(np.isfinite(dw)) else None,
                max_dheading_8_deg=float(np.degrees(np.max(dh))) if dh else None,
                p90_dheading_8_deg=float(np.degrees(np.percentile(dh, 90))) if dh else None,
                median_speed=float(np.nanmedian(speed)))


def preset_stats(name: str, seed: int) -> dict:
    from fishtrack.synth import tracking_sequence

    _, truth = tracking_sequence(name, seed=seed, size=(640, 360), seconds=4.0)
    tid = truth.target_id
    b = np.where(truth.visible[:, tid, None], truth.boxes[:, tid], np.nan)
    c = b[:, :2] + b[:, 2:] / 2
    own = np.full_like(c, np.nan)
    for k in range(1, len(c)):
        H = truth.frame_to_frame(k - 1, k)
        p = H @ np.array([c[k - 1, 0], c[k - 1, 1], 1.0])
        own[k] = c[k] - p[:2] / p[2]
    res = shape_and_heading(b, own)
    res["camera_speed_median"] = float(np.nanmedian(np.linalg.norm((c[1:] - c[:-1]) - own[1:], axis=1)))
    crossings = []
    for j in range(truth.n_fish):
        if j == tid:
            continue
        bj = np.where(truth.visible[:, j, None], truth.boxes[:, j], np.nan)
        iou = _iou(b, bj)
        hit = np.flatnonzero(iou >= 0.1)
        if not len(hit):
            continue
        cj = bj[:, :2] + bj[:, 2:] / 2
        rel = np.diff(cj - c, axis=0)
        k = hit[np.argmax(iou[hit])]
        crossings.append(dict(fish=int(j), frames=[int(hit[0]), int(hit[-1])], max_iou=round(float(iou[k]), 2),
                              at_frame=int(k),
                              rel_speed_px=round(float(np.linalg.norm(rel[min(k, len(rel) - 1)])), 2),
                              box=[round(float(v), 1) for v in b[k]], other_box=[round(float(v), 1) for v in bj[k]]))
    res["crossings_iou_0.1"] = sorted(crossings, key=lambda d: d["frames"][0])
    res["first_box"] = [round(float(v), 1) for v in b[0]]
    res["box_at_8"] = [round(float(v), 1) for v in b[8]]
    return res


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    from fishtrack.tracking.evaluate import read_truth_csv

    out: dict = {}
    for tid, t in sorted(read_truth_csv(FIXTURE).items()):
        b = np.asarray(t.boxes, np.float64).copy()
        b[:, 2:] -= b[:, :2]  # x0, y0, x1, y1 -> x, y, w, h
        b = np.where(np.asarray(t.visible, bool)[:, None], b, np.nan)
        out[f"real track {tid}"] = shape_and_heading(b)
    for name in ("aquarium_crossing", "aquarium_pan", "handheld_shake", "seagrass_approach"):
        for s in a.seeds:
            out[f"{name} seed {s}"] = preset_stats(name, s)
    for k, v in out.items():
        print(k, {kk: (round(vv, 3) if isinstance(vv, float) else vv) for kk, vv in v.items()
                  if kk != "crossings_iou_0.1"})
        for cr in v.get("crossings_iou_0.1", []):
            print("    crossing", cr)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
