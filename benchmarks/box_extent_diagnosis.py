"""Where the tracker's box goes wrong: per frame, the reported box against the truth's.

For each run (real tracks of ``tests/fixtures/aquarium_tracks.csv`` and/or synthetic presets)
records per update: ok, the box, the true box, the tracker's state and ``source`` (which
measurement made the box: keypoints, figure, appearance, blob, coast, ...), and writes
``out/box_extent/<label>.json`` plus a plot of width / height / area ratio (reported / truth)
over time coloured by source. Summary lines: per source, the median ratios and IoU.

    PYTHONPATH=$PWD python benchmarks/box_extent_diagnosis.py --tracks 3 4 --presets seagrass_approach --seeds 0
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks.bench_tracker_baselines import FIXTURE, TRACKERS, VIDEO, preset_frames  # noqa: E402
from fishtrack.tracking.evaluate import VideoFrames, box_iou, read_truth_csv  # noqa: E402

OUT = REPO / "out" / "box_extent"


class Recorder:
    def __init__(self, tracker):
        self.tracker, self.rows = tracker, []

    def init(self, frame, box):
        return self.tracker.init(frame, box)

    def update(self, frame):
        ok, box = self.tracker.update(frame)
        t = self.tracker
        self.rows.append({"ok": bool(ok), "box": None if not ok else [float(v) for v in box],
                          "state": t.state, "source": getattr(t, "source", "")})
        return ok, box


def run_one(factory, frames, truth, label):
    from fishtrack.tracking.evaluate import evaluate_tracker

    rec = Recorder(factory())
    c0 = time.process_time()
    run = evaluate_tracker(rec, frames, truth)
    cpu = time.process_time() - c0
    rows = []
    for f, r in zip(run.frames, rec.rows):
        i = truth.index_of(int(f))
        tb = truth.boxes[i]
        row = {"frame": int(f), **r, "visible": bool(truth.visible[i]),
               "truth": None if not truth.visible[i] else [float(tb[0]), float(tb[1]), float(tb[2] - tb[0]),
                                                           float(tb[3] - tb[1])]}
        if r["ok"] and row["truth"] is not None:
            b, t = np.array(r["box"]), np.array(row["truth"])
            row["w_ratio"], row["h_ratio"] = float(b[2] / t[2]), float(b[3] / t[3])
            row["area_ratio"] = row["w_ratio"] * row["h_ratio"]
            row["iou"] = float(box_iou(np.r_[b[:2], b[:2] + b[2:]][None], np.r_[t[:2], t[:2] + t[2:]][None])[0])
            c = b[:2] + b[2:] / 2
            row["inside"] = bool(t[0] <= c[0] <= t[0] + t[2] and t[1] <= c[1] <= t[1] + t[3])
        rows.append(row)
    s = run.score.as_dict()
    doc = {"label": label, "score": s, "cpu_s": cpu, "rows": rows}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{label}.json").write_text(json.dumps(doc))
    summarise(doc)
    plot(doc)
    return doc


def summarise(doc):
    rows = doc["rows"]
    s = doc["score"]
    print(f"{doc['label']}: centre inside {s['centre_inside_rate']:.3f} IoU {s['mean_iou']:.3f} "
          f"lost said {s['lost_reported_rate']} cpu {doc['cpu_s']:.1f}s", flush=True)
    by = {}
    for r in rows:
        if "iou" in r:
            by.setdefault(r["source"], []).append(r)
    for src, rs in sorted(by.items()):
        a = np.array([[r["w_ratio"], r["h_ratio"], r["area_ratio"], r["iou"], r["inside"]] for r in rs])
        print(f"   {src:11s} n={len(rs):4d} w/h/area ratio median {np.median(a[:,0]):.2f} {np.median(a[:,1]):.2f} "
              f"{np.median(a[:,2]):.2f}  IoU {a[:,3].mean():.2f} inside {a[:,4].mean():.2f}")
    tr = np.array([r["truth"] for r in rows if r["truth"] is not None])
    if len(tr):
        asp = tr[:, 3] / tr[:, 2]
        print(f"   truth w {tr[:,2].min():.0f}-{tr[:,2].max():.0f} h {tr[:,3].min():.0f}-{tr[:,3].max():.0f} "
              f"aspect h/w {asp.min():.2f}-{asp.max():.2f}")


def plot(doc):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in doc["rows"] if "iou" in r]
    if not rows:
        return
    srcs = sorted({r["source"] for r in rows})
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for k, (key, ax) in enumerate(zip(("w_ratio", "h_ratio", "area_ratio", "iou"), axes)):
        for j, src in enumerate(srcs):
            rs = [r for r in rows if r["source"] == src]
            ax.scatter([r["frame"] for r in rs], [r[key] for r in rs], s=5, label=src, color=f"C{j}")
        if key != "iou":
            ax.set_yscale("log")
            ax.axhline(1.0, color="k", lw=0.5)
        ax.set_ylabel(key)
    axes[0].legend(markerscale=3, fontsize=7, ncol=len(srcs))
    axes[0].set_title(f"{doc['label']}: reported box / true box")
    axes[-1].set_xlabel("frame")
    fig.tight_layout()
    fig.savefig(OUT / f"{doc['label']}.png", dpi=70)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--tracker", default="sift_cv_k3", choices=sorted(TRACKERS))
    ap.add_argument("--tracks", nargs="*", type=int, default=[])
    ap.add_argument("--presets", nargs="*", default=[])
    ap.add_argument("--seeds", nargs="*", type=int, default=[0])
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    make, color = TRACKERS[args.tracker]
    factory = make()
    truth = read_truth_csv(FIXTURE)
    video = VideoFrames(VIDEO)
    for tid in args.tracks:
        t = truth[tid]
        run_one(factory, video.iter(int(t.frames[0]), int(t.frames[-1]), color=color), t,
                f"{args.tracker}{args.tag}_track{tid}")
    for seed in args.seeds:
        for p in args.presets:
            rgb, t = preset_frames(p, (640, 360), 4.0, seed)
            run_one(factory, enumerate(rgb), t, f"{args.tracker}{args.tag}_{p}_seed{seed}")


if __name__ == "__main__":
    main()
