"""The SIFT path's detection confidence on real footage: is a frame it keeps on the fish?

``python -m benchmarks.confidence_real_sift`` runs the SIFT stage of ``fishtrack.track(method=
"sift")`` (``track_sift`` with ``fishtrack.tracker.RUN_SIFT_DETECTOR``) on each checked real
track of ``tests/fixtures/aquarium_tracks.csv`` (the real aquarium clip in ``../shared``),
started from the track's first box, and scores every frame the tracker reports valid against
the checked truth: "on the fish" = the tracker's box centre inside the fish's true box (issue
11's criterion). For the confidence map of ``ConfidenceConfig`` (fitted on synthetic dives by
``benchmarks.calibrate_confidence``: these real frames played no part in it) it writes the
reliability table, and the precision and recall of the frames kept at the path's threshold,
to ``benchmarks/results/confidence_sift_real.json``. A judge, not a fit: nothing here changes a
default.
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

RESULT = REPO / "benchmarks" / "results" / "confidence_sift_real.json"
TRACKS = ("track1", "track2", "track3", "track4", "track5")


def score_track(run: str) -> dict:
    """Per-frame columns of one real track: the tracker's cues, its confidence, the label."""
    from benchmarks.bench_tracker_speed import FIXTURE, run_frames
    from fishtrack.confidence import sift_confidence
    from fishtrack.sift_tracker import track_sift
    from fishtrack.tracker import RUN_SIFT_DETECTOR
    from fishtrack.tracking.evaluate import centre_inside, read_truth_csv

    frames, box, info = run_frames(run)
    truth = read_truth_csv(FIXTURE)[int(run[5:])]
    start, stop = info["frames"]
    cols = track_sift(np.asarray(frames), box, detector=RUN_SIFT_DETECTOR, fps=30.0).columns
    n = min(len(cols["valid"]), stop - start + 1)
    idx = np.arange(start, start + n) - int(truth.frames[0])
    tb = truth.boxes[idx]
    vis = truth.visible[idx]
    x, y = np.asarray(cols["bbox_x"][:n]), np.asarray(cols["bbox_y"][:n])
    corners = np.stack([x, y, x + np.asarray(cols["bbox_w"][:n]), y + np.asarray(cols["bbox_h"][:n])], 1)
    inside = vis & centre_inside(corners, tb)  # the scoring of tracker_baselines.json
    valid = np.asarray(cols["valid"][:n], bool)
    p = sift_confidence({k: np.asarray(v)[:n] for k, v in cols.items()})
    return {"valid": valid, "p": p, "on_fish": valid & inside, "visible": vis}


def summarise(per: dict[str, dict], threshold: float) -> dict:
    from fishtrack.confidence import reliability_table

    out = {"threshold": threshold, "tracks": {}}
    all_p, all_y = [], []
    for run, d in per.items():
        v, p, y = d["valid"], d["p"], d["on_fish"]
        kept = v & (p >= threshold)
        out["tracks"][run] = {
            "frames": int(len(v)), "visible": int(d["visible"].sum()), "valid": int(v.sum()),
            "valid_on_fish": int(y.sum()),
            "precision_valid": float(y[v].mean()) if v.any() else None,
            "kept": int(kept.sum()),
            "precision_kept": float(y[kept].mean()) if kept.any() else None,
            "recall_kept": float(kept[y].mean()) if y.any() else None,
            "not_visible_kept": int((kept & ~d["visible"]).sum()),
        }
        all_p.append(p[v])
        all_y.append(y[v].astype(np.float64))
    p, y = np.concatenate(all_p), np.concatenate(all_y)
    out["pooled"] = {"valid": int(len(y)), "on_fish": int(y.sum()),
                     "precision_valid": float(y.mean()),
                     "precision_kept": float(y[p >= threshold].mean()) if (p >= threshold).any() else None,
                     "recall_kept": float((p[y > 0] >= threshold).mean()) if (y > 0).any() else None,
                     "reliability": reliability_table(p, y)}
    return out


def main(argv=None) -> int:
    from benchmarks.bench_tracker_speed import VIDEO
    from fishtrack.core.config.features import ConfidenceConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", default=list(TRACKS))
    ap.add_argument("--out", type=pathlib.Path, default=RESULT)
    args = ap.parse_args(argv)
    if not VIDEO.exists():
        print(f"field data not present: {VIDEO}", file=sys.stderr)
        return 2
    cc = ConfidenceConfig()
    per = {}
    for run in args.runs:
        per[run] = score_track(run)
        print(f"{run}: {int(per[run]['valid'].sum())} valid frames", file=sys.stderr, flush=True)
    doc = summarise(per, cc.sift_threshold)
    doc["weights"], doc["bias"] = list(cc.sift_weights), cc.sift_bias
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for run, t in doc["tracks"].items():
        print(f"{run}: valid {t['valid']} ({t['precision_valid']:.2f} on the fish) -> kept "
              f"{t['kept']} ({t['precision_kept'] if t['precision_kept'] is None else round(t['precision_kept'], 2)}"
              f" on the fish, recall {t['recall_kept']})")
    pl = doc["pooled"]
    print(f"pooled: precision valid {pl['precision_valid']:.3f} -> kept {pl['precision_kept']}, "
          f"recall {pl['recall_kept']}, ECE {pl['reliability']['ece']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
