"""Build the checked real-footage tracks (``tests/fixtures/aquarium_tracks.csv``).

The aquarium clip's ``detections.csv`` holds a fish detector's boxes, unlinked and sometimes
missing. This script follows chosen fish through them, one fish at a time: from a seed box, each
frame takes the detection that best continues the track (overlap with the constant-velocity
prediction, centre distance relative to the fish's size, size continuity), short runs of missing
boxes are filled by linear interpolation, and the choices made by eye (a detection to prefer at a
crossing, a box drawn by hand where the detector split the fish, the frames where the fish is out
of view) are explicit overrides in ``FISH`` below. Every frame of every track was looked at on
the contact sheets this script writes to ``out/footage_tracks/`` (crops of the boxed fish with
frame numbers, coloured by source, and whole frames where another fish's box touches the track).

Run from the repository root::

    PYTHONPATH=$PWD python benchmarks/make_footage_tracks.py [--no-sheets]

The clip lies in ``../shared/data/footage/aquarium/`` (read-only; never copied into the project).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
CLIP_DIR = REPO.parent / "shared" / "data" / "footage" / "aquarium"
VIDEO = CLIP_DIR / "aquarium_640x360.mp4"
DETECTIONS = CLIP_DIR / "detections.csv"
FIXTURE = REPO / "tests" / "fixtures" / "aquarium_tracks.csv"
SHEETS = REPO / "out" / "footage_tracks"
FRAME_W, FRAME_H = 640, 360

# Linking gates (why: chosen so that a fish swimming at up to ~12 px/frame, the fastest seen in
# this clip, stays linked, while a neighbouring fish one body length away is not taken).
MIN_IOU_WITH_PREDICTION = 0.15
MAX_CENTRE_JUMP_REL = 0.6     # centre distance / diagonal of the last box
MAX_SIZE_RATIO = 1.8          # area ratio between consecutive boxes
MAX_INTERPOLATED_GAP = 10     # longer runs without a box must be decided by hand
VELOCITY_FRAMES = 3           # frames averaged for the constant-velocity prediction

Box = tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class FishSpec:
    """One fish to follow, with the decisions made by eye on the contact sheets."""

    track_id: int
    note: str
    seed_frame: int
    seed_point: tuple[float, float]      # a point inside the seed detection
    last_frame: int
    # frame -> point: take the detection containing this point (crossings, split boxes)
    pick: dict[int, tuple[float, float]] = dataclasses.field(default_factory=dict)
    # frames whose detections are all wrong for this fish (merged with a neighbour, etc.)
    reject: tuple[int, ...] = ()
    # frame -> box drawn by hand (detector split the fish or missed it for too long)
    hand: dict[int, Box] = dataclasses.field(default_factory=dict)
    # inclusive frame ranges where the fish is out of view (left the frame or fully hidden)
    out_of_view: tuple[tuple[int, int], ...] = ()
    # (a, b): the detector misses the fish in a+1..b-1 for longer than MAX_INTERPOLATED_GAP,
    # but the sheets show it moving smoothly there: interpolate; frame b needs a pick
    bridges: tuple[tuple[int, int], ...] = ()


FISH: tuple[FishSpec, ...] = (
    FishSpec(
        track_id=1,
        note=("long track, frames 0-417: enters at the bottom edge, swims left, turns and dives to "
              "the bottom-left corner (partly out of frame 110-125), comes back up and swims right "
              "in front of the large dark fish (track 2) at 170-205, turns towards the camera at "
              "265-300 and at 333-345, then swims left diagonally across the trunk"),
        seed_frame=0, seed_point=(440, 342), last_frame=417,
        # 118-119: the detector splits the fish into head and tail boxes; the fish is their union
        hand={118: (57.0, 266.0, 106.0, 345.0), 119: (61.0, 265.0, 110.0, 342.0)},
    ),
    FishSpec(
        track_id=2,
        note=("large dark fish, enters from the bottom edge at frame 38, swims left along the "
              "bottom, crosses behind track 1 at 170-205 and leaves the frame at the bottom-left "
              "corner; out of view from then to the end"),
        seed_frame=38, seed_point=(288, 345), last_frame=367,
        # 283-287: a sliver of the fish at the bottom-left edge, no detection; gone from 288
        hand={283: (0.0, 340.0, 82.0, 360.0), 284: (0.0, 344.0, 62.0, 360.0),
              285: (0.0, 347.0, 60.0, 360.0), 286: (0.0, 350.0, 58.0, 360.0),
              287: (10.0, 351.0, 50.0, 360.0)},
        out_of_view=((288, 367),),
        # 87-88 and 97: one box holds both this fish and the slim fish emerging from behind it
        reject=(87, 88, 97),
        # 89-111: the slim fish's box lies beside this one; this fish is the right-hand box
        pick={**{f: (464.0, 218.0) for f in range(89, 97)},
              **{f: (460.0, 225.0) for f in range(98, 112)}},
    ),
    FishSpec(
        track_id=3,
        note=("light fish in mid-water, frames 0-80: swims right, turns and swims away from the "
              "camera diagonally, shrinking to a few pixels over the rock (box mostly rock); "
              "the track ends where it fades into the distance"),
        seed_frame=0, seed_point=(395, 199), last_frame=80,
    ),
    FishSpec(
        track_id=4,
        note=("fish entering at the left edge at frame 83, swimming right, turning towards the "
              "camera (139-175), up to the trunk, then head-down along the trunk's upper side "
              "(265-275, missed by the detector) and on to the right above it"),
        seed_frame=83, seed_point=(25, 220), last_frame=417,
        bridges=((264, 276),),
        pick={276: (245.0, 160.0)},
    ),
    FishSpec(
        track_id=5,
        note=("slim fish that emerges from behind track 2 at 87, swims up, then right, and "
              "leaves the frame at the right edge (a sliver until 169); out of view from 170"),
        seed_frame=89, seed_point=(375, 195), last_frame=305,
        hand={168: (618.0, 145.0, 640.0, 165.0), 169: (630.0, 148.0, 640.0, 162.0)},
        # to 305: at 309 a fish enters at the right edge, maybe this one (not decidable by eye)
        out_of_view=((170, 305),),
    ),
)


# ----------------------------------------------------------------------------- detections
def read_detections(path: pathlib.Path) -> dict[int, np.ndarray]:
    """``frame -> (N, 4)`` float boxes ``x0, y0, x1, y1`` from the detector's CSV."""
    rows: dict[int, list[list[float]]] = {}
    with open(path, newline="") as fh:
        for line_no, rec in enumerate(csv.DictReader(fh), start=2):
            try:
                frame = int(rec["frame"])
                box = [float(rec[k]) for k in ("x0", "y0", "x1", "y1")]
            except (KeyError, ValueError) as exc:
                raise ValueError(f"{path}: line {line_no}: bad detection row {rec!r}") from exc
            rows.setdefault(frame, []).append(box)
    return {f: np.asarray(b, dtype=np.float64) for f, b in rows.items()}


def iou_one_to_many(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    ix = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = ix * iy
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / (area + areas - inter)


def _contains(boxes: np.ndarray, point: tuple[float, float]) -> np.ndarray:
    x, y = point
    return (boxes[:, 0] <= x) & (x <= boxes[:, 2]) & (boxes[:, 1] <= y) & (y <= boxes[:, 3])


def _pick_containing(dets: dict[int, np.ndarray], frame: int, point, what: str) -> np.ndarray:
    boxes = dets.get(frame, np.zeros((0, 4)))
    hits = np.flatnonzero(_contains(boxes, point))
    if len(hits) != 1:
        raise ValueError(f"{what}: frame {frame}: {len(hits)} detections contain {point}")
    return boxes[hits[0]]


def _best_continuation(last: np.ndarray, pred: np.ndarray, boxes: np.ndarray) -> int | None:
    if len(boxes) == 0:
        return None
    ious = iou_one_to_many(pred, boxes)
    diag = np.hypot(last[2] - last[0], last[3] - last[1])
    cp = (pred[:2] + pred[2:]) / 2
    cb = (boxes[:, :2] + boxes[:, 2:]) / 2
    jump = np.hypot(*(cb - cp).T) / diag
    area = (last[2] - last[0]) * (last[3] - last[1])
    ratio = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) / area
    ok = ((ious >= MIN_IOU_WITH_PREDICTION) | (jump <= MAX_CENTRE_JUMP_REL / 2)) \
        & (jump <= MAX_CENTRE_JUMP_REL) & (ratio <= MAX_SIZE_RATIO) & (ratio >= 1 / MAX_SIZE_RATIO)
    if not ok.any():
        return None
    score = np.where(ok, ious - jump, -np.inf)
    return int(np.argmax(score))


def link_fish(spec: FishSpec, dets: dict[int, np.ndarray]) -> list[dict]:
    """One row per frame ``seed_frame..last_frame`` for *spec* (see the module docstring)."""
    what = f"track {spec.track_id}"
    hidden = set()
    for a, b in spec.out_of_view:
        hidden.update(range(a, b + 1))
    bridged = set()
    for a, b in spec.bridges:
        if b not in spec.pick:
            raise ValueError(f"{what}: bridge {a}-{b} needs a pick at frame {b}")
        bridged.update(range(a + 1, b))
    boxes: dict[int, tuple[np.ndarray, str]] = {}
    boxes[spec.seed_frame] = (_pick_containing(dets, spec.seed_frame, spec.seed_point, what),
                              "detector")
    history = [boxes[spec.seed_frame][0]]
    history_frames = [spec.seed_frame]
    lost_since = None
    for frame in range(spec.seed_frame + 1, spec.last_frame + 1):
        if frame in hidden or frame in bridged:
            continue
        if frame in spec.hand:
            box, src = np.asarray(spec.hand[frame], dtype=np.float64), "hand"
        elif frame in spec.pick:
            box, src = _pick_containing(dets, frame, spec.pick[frame], what), "detector"
        elif frame in spec.reject:
            box = None
        else:
            last, last_f = history[-1], history_frames[-1]
            k = min(VELOCITY_FRAMES, len(history) - 1)
            vel = (history[-1] - history[-1 - k]) / max(history_frames[-1] - history_frames[-1 - k], 1) \
                if k else np.zeros(4)
            pred = last + vel * (frame - last_f)
            cand = dets.get(frame, np.zeros((0, 4)))
            j = _best_continuation(last, pred, cand)
            box, src = (cand[j], "detector") if j is not None else (None, "")
        if box is None:
            if lost_since is None:
                lost_since = frame
            if frame - lost_since + 1 > MAX_INTERPOLATED_GAP:
                print(f"{what}: no box from frame {lost_since} on; "
                      f"ending the linked part at {history_frames[-1]}")
                break
            continue
        lost_since = None
        boxes[frame] = (box, src)
        history.append(box)
        history_frames.append(frame)

    rows = []
    known = sorted(boxes)
    for frame in range(spec.seed_frame, spec.last_frame + 1):
        if frame in boxes:
            b, src = boxes[frame]
            rows.append(_row(spec.track_id, frame, True, b, src))
        elif frame in hidden:
            rows.append(_row(spec.track_id, frame, False, None, "hand"))
        else:
            before = [f for f in known if f < frame]
            after = [f for f in known if f > frame]
            if not before or not after:
                raise ValueError(f"{what}: frame {frame} has no box and is not marked out of view")
            f0, f1 = before[-1], after[0]
            if f1 - f0 - 1 > MAX_INTERPOLATED_GAP and (f0, f1) not in spec.bridges:
                raise ValueError(f"{what}: {f1 - f0 - 1} frames without a box between {f0} and "
                                 f"{f1}: decide them by hand (hand= or out_of_view=)")
            t = (frame - f0) / (f1 - f0)
            b = (1 - t) * boxes[f0][0] + t * boxes[f1][0]
            rows.append(_row(spec.track_id, frame, True, b, "interpolated"))
    return rows


def _row(track_id: int, frame: int, visible: bool, box, source: str) -> dict:
    if box is None:
        coords = {"x0": "", "y0": "", "x1": "", "y1": ""}
    else:
        x0, y0, x1, y1 = (float(v) for v in box)
        x0, x1 = max(0.0, x0), min(float(FRAME_W), x1)
        y0, y1 = max(0.0, y0), min(float(FRAME_H), y1)
        coords = {"x0": f"{x0:.1f}", "y0": f"{y0:.1f}", "x1": f"{x1:.1f}", "y1": f"{y1:.1f}"}
    return {"track_id": track_id, "frame": frame, "visible": int(visible), **coords,
            "source": source}


# ----------------------------------------------------------------------------- contact sheets
THUMB = 80
PER_ROW = 15
PER_SHEET = 120
SOURCE_BGR = {"detector": (0, 255, 0), "interpolated": (0, 255, 255), "hand": (255, 0, 255)}


def read_frames(path: pathlib.Path) -> np.ndarray:
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    if not frames:
        raise ValueError(f"{path}: no frame could be read")
    return np.stack(frames)


def _thumb(frame_bgr: np.ndarray, frame: int, row: dict, last_box) -> np.ndarray:
    import cv2

    box = last_box if not row["visible"] else [float(row[k]) for k in ("x0", "y0", "x1", "y1")]
    x0, y0, x1, y1 = box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    side = max(x1 - x0, y1 - y0) * 1.5 + 10
    s = THUMB / side
    m = np.float32([[s, 0, THUMB / 2 - cx * s], [0, s, THUMB / 2 - cy * s]])
    im = cv2.warpAffine(frame_bgr, m, (THUMB, THUMB), borderValue=(0, 0, 0))
    p0 = (int(round(x0 * s + m[0, 2])), int(round(y0 * s + m[1, 2])))
    p1 = (int(round(x1 * s + m[0, 2])), int(round(y1 * s + m[1, 2])))
    if row["visible"]:
        cv2.rectangle(im, p0, p1, SOURCE_BGR[row["source"]], 1)
    else:
        cv2.line(im, (0, 0), (THUMB - 1, THUMB - 1), (0, 0, 255), 1)
        cv2.putText(im, "out", (2, THUMB - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 255), 1)
    cv2.putText(im, str(frame), (2, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1)
    return im


def write_sheets(frames: np.ndarray, rows: list[dict], dets: dict[int, np.ndarray],
                 out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Crop sheets per track, plus whole-frame sheets where another detection touches the box."""
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    by_track: dict[int, list[dict]] = {}
    for r in rows:
        by_track.setdefault(r["track_id"], []).append(r)
    for tid, trows in by_track.items():
        thumbs, last_box = [], None
        for r in trows:
            if r["visible"]:
                last_box = [float(r[k]) for k in ("x0", "y0", "x1", "y1")]
            thumbs.append(_thumb(frames[r["frame"]], r["frame"], r, last_box))
        for start in range(0, len(thumbs), PER_SHEET):
            chunk = thumbs[start:start + PER_SHEET]
            while len(chunk) % PER_ROW:
                chunk.append(np.zeros_like(chunk[0]))
            sheet = np.vstack([np.hstack(chunk[i:i + PER_ROW]) for i in range(0, len(chunk), PER_ROW)])
            path = out_dir / f"track{tid}_crops_{trows[start]['frame']:03d}.png"
            cv2.imwrite(str(path), sheet)
            written.append(path)
        # whole frames where another detection overlaps this fish's box: crossings
        touching = []
        for r in trows:
            if not r["visible"]:
                continue
            b = np.array([float(r[k]) for k in ("x0", "y0", "x1", "y1")])
            cand = dets.get(r["frame"], np.zeros((0, 4)))
            ious = iou_one_to_many(b, cand) if len(cand) else np.zeros(0)
            if ((ious > 0) & (ious < 0.9)).any():
                touching.append(r)
        picked = touching[::2]
        for start in range(0, len(picked), 24):
            tiles = []
            for r in picked[start:start + 24]:
                im = frames[r["frame"]].copy()
                for d in dets.get(r["frame"], []):
                    cv2.rectangle(im, (int(d[0]), int(d[1])), (int(d[2]), int(d[3])), (200, 200, 200), 1)
                b = [int(round(float(r[k]))) for k in ("x0", "y0", "x1", "y1")]
                cv2.rectangle(im, (b[0], b[1]), (b[2], b[3]), SOURCE_BGR[r["source"]], 3)
                cv2.putText(im, f"t{tid} f{r['frame']}", (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0,
                            (255, 255, 255), 2)
                tiles.append(cv2.resize(im, (320, 180)))
            while len(tiles) % 4:
                tiles.append(np.zeros_like(tiles[0]))
            sheet = np.vstack([np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)])
            path = out_dir / f"track{tid}_crossings_{picked[start]['frame']:03d}.png"
            cv2.imwrite(str(path), sheet)
            written.append(path)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-sheets", action="store_true", help="write the CSV only")
    ap.add_argument("--tracks", type=int, nargs="*", help="only these track ids")
    ap.add_argument("--out", type=pathlib.Path, default=FIXTURE)
    args = ap.parse_args(argv)
    if not DETECTIONS.exists():
        print(f"field data not present: {DETECTIONS}", file=sys.stderr)
        return 2
    dets = read_detections(DETECTIONS)
    rows = []
    for spec in FISH:
        if args.tracks and spec.track_id not in args.tracks:
            continue
        trows = link_fish(spec, dets)
        n = {s: sum(r["source"] == s and r["visible"] for r in trows)
             for s in ("detector", "interpolated", "hand")}
        print(f"track {spec.track_id}: frames {trows[0]['frame']}-{trows[-1]['frame']}, "
              f"visible {sum(r['visible'] for r in trows)}, out of view "
              f"{sum(not r['visible'] for r in trows)}, {n}")
        rows.extend(trows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["track_id", "frame", "visible", "x0", "y0", "x1", "y1",
                                           "source"])
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {args.out} ({len(rows)} rows)")
    if not args.no_sheets:
        frames = read_frames(VIDEO)
        for p in write_sheets(frames, rows, dets, SHEETS):
            print(f"sheet {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
