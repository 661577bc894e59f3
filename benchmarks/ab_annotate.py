"""Interleaved A/B of ``annotate_video`` between another checkout and this one, on one track.

Each call is a child process (base, this, base, this, …) that opens the dive, reads the track
from ``track.csv`` and times ``annotate_video`` alone: its CPU seconds (``time.process_time``:
the decode and encode threads included) and wall seconds, with the load average; then it
decodes the written video and hashes its frames and its bytes, so the two sides' outputs are
compared as well as timed.

    PYTHONPATH=$PWD python benchmarks/ab_annotate.py --base CHECKOUT --dive DIVE --track TRACK.csv

Writes ``benchmarks/results/annotate_ab.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

REPO = pathlib.Path(__file__).resolve().parents[1]

CHILD = r'''
import sys, time, json, hashlib, os
sys.path.insert(0, sys.argv[1])
import cv2
from fishtrack.dive import open_dive
from fishtrack.tracks import Track
from fishtrack.report import annotate_video
dive = open_dive(sys.argv[2]); tr = Track.read_csv(sys.argv[3])
c, w = time.process_time(), time.perf_counter()
annotate_video(dive, tr, sys.argv[4], show_progress=False)
cpu, wall = time.process_time() - c, time.perf_counter() - w
cap, h, n = cv2.VideoCapture(sys.argv[4]), hashlib.sha256(), 0
while True:
    ok, f = cap.read()
    if not ok:
        break
    h.update(f.tobytes()); n += 1
print(json.dumps({"cpu_s": round(cpu, 2), "wall_s": round(wall, 2), "frames": n,
                  "decoded_sha256": h.hexdigest(),
                  "file_sha256": hashlib.sha256(open(sys.argv[4], "rb").read()).hexdigest(),
                  "code": os.path.realpath(sys.modules["fishtrack.report"].__file__),
                  "load_average": round(os.getloadavg()[0], 1)}))
'''


def main() -> int:
    from benchmarks._common import write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=pathlib.Path, required=True)
    ap.add_argument("--dive", type=pathlib.Path, required=True)
    ap.add_argument("--track", type=pathlib.Path, required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--note", default="shared 2-core machine under load: CPU seconds decide")
    args = ap.parse_args()
    trees = {"base": args.base.resolve(), "this": REPO}
    rows: dict[str, list] = {k: [] for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for k, tree in trees.items():
                out = pathlib.Path(tmp) / f"{k}.mp4"
                r = subprocess.run([sys.executable, "-c", CHILD, str(tree), str(args.dive),
                                    str(args.track), str(out)], capture_output=True, text=True,
                                   cwd=tmp)
                row = (json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0
                       else {"rc": r.returncode, "error": r.stderr[-800:]})
                rows[k].append(row)
                print(k, rep, row, flush=True)
    ok = all("cpu_s" in r for v in rows.values() for r in v)
    summary = {}
    if ok:
        summary = {k: {"cpu_s_median": statistics.median(r["cpu_s"] for r in v),
                       "wall_s_median": statistics.median(r["wall_s"] for r in v)}
                   for k, v in rows.items()}
        summary["outputs_equal"] = {
            "file_bytes": len({r["file_sha256"] for v in rows.values() for r in v}) == 1,
            "decoded_frames": len({r["decoded_sha256"] for v in rows.values() for r in v}) == 1}
    write_result("annotate_ab", {"note": args.note, "base": str(args.base), "dive": str(args.dive),
                                 "runs": rows, "summary": summary})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
