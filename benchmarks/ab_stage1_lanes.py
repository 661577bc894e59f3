"""Stage 1's two schedules over two CPU devices, interleaved in one process (round 17).

The runner's stage-1 loop (``fishtrack.tracker.gabor_observations`` over ``prefetch``ed
``Dive.frames``, batch 16, the tuned feature config) on the first ``--frames`` frames of the
60 s "clear" dive, two JAX CPU devices, alternating:

- ``split``: each batch split over both devices in one ``shard_map`` program, one batch in
  flight (the schedule before round 17: the backend seen with one lane);
- ``lanes``: each batch whole on device k mod 2 (a one-device program), the next batch of
  each device queued (round 17's default).

Per run: frames per wall second, the process's CPU ms a frame (decode thread included,
``time.process_time``), the load average; the two schedules' rows compared field by field
(must be equal bit for bit). Both programs are compiled (or loaded) before the first timed run.

    PYTHONPATH=$PWD python benchmarks/ab_stage1_lanes.py [--frames 480] [--pairs 5]

Appends a sitting to ``benchmarks/results/stage1_lanes_ab.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

os.environ["JAX_NUM_CPU_DEVICES"] = "2"
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dive", type=pathlib.Path,
                    default=pathlib.Path("/tmp/fishtrack_bench_dives_hfyu/clear_60s_seed0_320x240"))
    ap.add_argument("--frames", type=int, default=480)
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--label", default="")
    args = ap.parse_args()

    import numpy as np

    import fishtrack.tracker as tracker
    from fishtrack.backends import get
    from fishtrack.batch.reader import prefetch
    from fishtrack.core.config.features import FeatureConfig
    from fishtrack.dive import open_dive

    ops = get("jax")
    cfg = FeatureConfig.tuned()
    dive = open_dive(args.dive)

    class OneLane:  # the backend as before round 17: every batch split, one in flight
        def __getattr__(self, name):
            return getattr(ops, name)

        def feature_lanes(self):
            return 1

    schedules = {"split": OneLane(), "lanes": ops}
    for o in schedules.values():  # compile or load both programs, untimed
        tracker.gabor_observations(o, dive.frames(16, 0, 32), 16, cfg)
    runs: dict[str, list[dict]] = {k: [] for k in schedules}
    rows: dict[str, dict] = {}
    for _ in range(args.pairs):
        for name, o in schedules.items():
            c0, t0 = time.process_time(), time.perf_counter()
            out = tracker.gabor_observations(o, prefetch(dive.frames(16, 0, args.frames), 2), 16, cfg)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            r = {"fps": round(args.frames / wall, 2), "cpu_ms_per_frame": round(1000 * cpu / args.frames, 3),
                 "load_average": os.getloadavg()[0]}
            runs[name].append(r)
            rows.setdefault(name, out)
            print(name, r, flush=True)
    a, b = rows["split"], rows["lanes"]
    differing = sorted(k for k in a if a[k].dtype != b[k].dtype
                       or not np.array_equal(a[k], b[k], equal_nan=True))
    pairs = list(zip(runs["split"], runs["lanes"]))
    summary = {
        "fps_median": {k: statistics.median(r["fps"] for r in v) for k, v in runs.items()},
        "cpu_ms_per_frame_median": {k: statistics.median(r["cpu_ms_per_frame"] for r in v)
                                    for k, v in runs.items()},
        "pairs_lanes_faster": sum(y["fps"] > x["fps"] for x, y in pairs),
        "pairs_lanes_less_cpu": sum(y["cpu_ms_per_frame"] < x["cpu_ms_per_frame"] for x, y in pairs),
        "pairs": len(pairs), "fields_differing": differing, "fields": len(a),
    }
    print(json.dumps(summary), flush=True)
    path = REPO / "benchmarks" / "results" / "stage1_lanes_ab.json"
    doc = json.loads(path.read_text()) if path.is_file() else {"sittings": {}}
    doc["sittings"][args.label or time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())] = {
        "dive": str(args.dive), "frames": args.frames, "batch": 16, "cpu_devices": 2,
        "runs": runs, "summary": summary,
        "note": "one process, the two schedules alternating; shared 2-core machine: the load "
                "average is in each row"}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return 0 if not differing else 1


if __name__ == "__main__":
    raise SystemExit(main())
