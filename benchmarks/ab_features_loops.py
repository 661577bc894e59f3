"""A/B of the feature path's equalisation in loops of its own (``features.SPLIT_EQUALIZE``).

Both variants of ``extract_features``' program (the equalisation in one loop body, as before
round 16, and in three loops: stretch, map, look-up) are compiled in one process and called
alternately on the same batches of a dive (batch 16, ``FeatureConfig.tuned()``, one CPU
device), so a shared machine's load falls on both alike. Reported:

- ``equal``: every output field of both, bit for bit, on every batch measured;
- CPU ms a frame per call (``time.process_time``), medians and lower quartiles of the
  alternating calls;
- XLA's per-thunk self times from ``jax.profiler`` traces taken alternately (A, B, A, B …):
  each thunk's fastest occurrence × its count, summed by stage (as
  ``benchmarks.profile_features``), the least load-sensitive of these figures.

    PYTHONPATH=$PWD python -m benchmarks.ab_features_loops [--dive DIR] [--frames 320] [--rounds 12]

Writes ``benchmarks/results/features_loops_ab.json``.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import statistics
import tempfile
import time

os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks._common import write_result  # noqa: E402
from benchmarks.profile_features import _self_times, _source_map  # noqa: E402
from fishtrack.core.config.features import FeatureConfig  # noqa: E402
from fishtrack.dive import open_dive  # noqa: E402
from fishtrack_jax import features  # noqa: E402

BATCH = 16


def _program(split: bool, cfg: FeatureConfig):
    def run(x):
        old = features.SPLIT_EQUALIZE
        features.SPLIT_EQUALIZE = split  # read when the program is traced
        try:
            return features._per_frame(x, cfg, False)
        finally:
            features.SPLIT_EQUALIZE = old

    return jax.jit(run)


def _stage_fastest(prog, x, src: dict, calls: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tdir:
        jax.profiler.start_trace(tdir)
        for _ in range(calls):
            jax.block_until_ready(prog(x))
        jax.profiler.stop_trace()
        path = sorted(glob.glob(f"{tdir}/**/*.trace.json.gz", recursive=True))[-1]
        with gzip.open(path) as fh:
            data = json.load(fh)
    events = data["traceEvents"] if isinstance(data, dict) else data
    return {name: times for name, times in _self_times(events).items() if name in src}


def main(dive: str, n_frames: int, rounds: int) -> dict:
    cfg = FeatureConfig.tuned()
    frames = np.concatenate([b.frames for b in open_dive(dive).frames(BATCH, stop=n_frames)])
    batches = [jax.device_put(frames[i:i + BATCH]) for i in range(0, len(frames) - BATCH + 1, BATCH)]
    progs = {"one_loop": _program(False, cfg), "split_loops": _program(True, cfg)}
    equal = True
    for x in batches:
        a, b = (jax.device_get(p(x)) for p in progs.values())
        equal &= all(np.array_equal(u, v) for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    cpu: dict[str, list[float]] = {k: [] for k in progs}
    loads = [os.getloadavg()[0]]
    for r in range(rounds):
        for k in (progs if r % 2 == 0 else reversed(list(progs))):
            for x in batches:
                c0 = time.process_time()
                jax.block_until_ready(progs[k](x))
                cpu[k].append(1e3 * (time.process_time() - c0) / BATCH)
    loads.append(os.getloadavg()[0])
    srcs = {k: _source_map(p.lower(batches[0]).compile().as_text()) for k, p in progs.items()}
    times: dict[str, dict[str, list[float]]] = {k: collections.defaultdict(list) for k in progs}
    n_traced = {k: 0 for k in progs}
    for r in range(max(2, rounds // 3)):
        for k in progs:
            for name, t in _stage_fastest(progs[k], batches[r % len(batches)], srcs[k], 2).items():
                times[k][name].extend(t)
            n_traced[k] += 2
    stages = {}
    for k in progs:
        per = 1.0 / (n_traced[k] * BATCH)
        by: collections.Counter = collections.Counter()
        for name, t in times[k].items():
            by[srcs[k][name][0]] += min(t) * len(t) * per
        stages[k] = {"total_us_per_frame": round(sum(by.values()), 1),
                     "thunks_per_frame": round(sum(len(t) for t in times[k].values()) * per, 1),
                     "by_stage_us_per_frame": {s: round(v, 1) for s, v in by.most_common()}}
    loads.append(os.getloadavg()[0])
    result = {
        "what": "extract_features' equalisation in one loop body vs in loops of its own",
        "dive": str(dive), "frames": len(batches) * BATCH, "batch": BATCH, "rounds": rounds,
        "config": "FeatureConfig.tuned()", "equal_bit_for_bit": bool(equal),
        "cpu_ms_per_frame": {k: {"median": round(statistics.median(v), 3),
                                 "lower_quartile": round(float(np.percentile(v, 25)), 3),
                                 "calls": len(v)} for k, v in cpu.items()},
        "thunks_fastest": stages,
        "load_average": [round(v, 1) for v in loads],
    }
    print(json.dumps(result, indent=1))
    write_result("features_loops_ab", result)
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dive", default="/tmp/fishtrack_bench_dives/clear_60s_seed0_320x240")
    ap.add_argument("--frames", type=int, default=320)
    ap.add_argument("--rounds", type=int, default=12)
    args = ap.parse_args()
    main(args.dive, args.frames, args.rounds)
