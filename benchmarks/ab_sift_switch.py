"""In-process A/B of one module-level switch of the JAX SIFT detector (round 18).

``--switch module:NAME`` (e.g. ``_detect:_DOG_IN_PLACE``) is set False, then True, and the
batch-16 detector (``SiftConfig.opencv_matched()``, K = 2048, one CPU device, the frames of
``bench_sift.make_frames``) is compiled for each value; the two programs then run
alternately ``--pairs`` times (ABBA order). Per program: the process CPU ms and wall ms a frame of each
call (its median), the load average; and whether the two programs' outputs are equal bit
for bit (or their largest difference per field).

    PYTHONPATH=$PWD python -m benchmarks.ab_sift_switch --switch _detect:_DOG_IN_PLACE \
        [--size 640x480] [--pairs 5]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--switch", required=True)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--pairs", type=int, default=5)
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.bench_sift import K, SIZES, make_frames
    from fishtrack.core.config import SiftConfig
    from fishtrack_jax.sift import _detect

    mod_name, attr = args.switch.split(":")
    mod = importlib.import_module(f"fishtrack_jax.sift.{mod_name}")
    cfg = SiftConfig.opencv_matched()
    x = jnp.asarray(make_frames(SIZES[args.size], args.batch).astype(np.float32) / 255.0)
    progs, outs = {}, {}
    for value in (False, True):
        setattr(mod, attr, value)
        # A new function object per value: JAX caches traces by the function, so jitting
        # the same function again would reuse the first value's program.
        fn = jax.jit(lambda im: _detect._detect_and_compute.__wrapped__(im, cfg, K))
        t0 = time.perf_counter()
        outs[value] = jax.block_until_ready(fn(x))
        print(f"{attr}={value}: first call {time.perf_counter() - t0:.1f} s", flush=True)
        progs[value] = fn
    diff = {}
    for f in outs[False]._fields:
        a, b = np.asarray(getattr(outs[False], f)), np.asarray(getattr(outs[True], f))
        diff[f] = 0.0 if np.array_equal(a, b) else float(np.max(np.abs(a.astype(np.float64) - b)))
    runs: dict[str, list] = {"False": [], "True": []}
    for i in range(args.pairs):
        # ABBA order: an A/A run (a switch nothing reads) showed the program run second
        # ~8 % slower under a load of 13.
        for value, fn in (list(progs.items()) if i % 2 == 0 else list(progs.items())[::-1]):
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(fn(x))
            runs[str(value)].append((1e3 * (time.process_time() - c0) / args.batch,
                                     1e3 * (time.perf_counter() - t0) / args.batch,
                                     os.getloadavg()[0]))
    res = {"switch": args.switch, "size": args.size, "batch": args.batch,
           "outputs_max_abs_diff": diff,
           **{f"{attr}={v}": {"cpu_ms_per_frame_median": round(statistics.median(r[0] for r in rs), 2),
                              "wall_ms_per_frame_median": round(statistics.median(r[1] for r in rs), 2),
                              "cpu_ms_per_frame_runs": [round(r[0], 2) for r in rs],
                              "load_average": [round(r[2], 2) for r in rs]}
              for v, rs in runs.items()}}
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
