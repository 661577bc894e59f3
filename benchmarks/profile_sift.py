"""Where the JAX SIFT detector's time goes: XLA op time per pipeline module, per frame.

Runs ``fishtrack_jax.sift.detect_and_compute`` (``SiftConfig.opencv_matched()``, K = 2048)
on the frames of ``bench_sift`` under ``jax.profiler``, and attributes every executed XLA op
to the SIFT module whose source line produced it, from the compiled HLO's stack frames:

* ``_scale_space`` — upsampling and the Gaussian levels;
* ``_extrema`` — the 26-neighbour search and the slot compaction;
* ``_refine`` — Taylor refinement, rejection and duplicate removal;
* ``_orientation`` / ``_descriptor`` — the keypoint stages;
* ``_detect`` — the glue: DoG and level buffers, top-K selections, chunk loops.

Gather helpers (``_flat``) and ``_math`` are charged to their caller where the HLO records
one; gathers whose caller it dropped are listed as ``_flat (caller not recorded)``. A loop's
own event (it spans the ops it runs) is not counted. Op times are summed over XLA's threads,
so their total can exceed the wall time; the wall time per frame and
OpenCV's, on the same frames in the same run, are reported beside them. Use it to see which
stage a change moved: wall times on a shared 2-core machine drift by ±5 %.

Run: ``python -m benchmarks.profile_sift [--size 640x480] [--batch 16]`` →
``benchmarks/results/sift_profile.json``.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile
import time

import numpy as np

from benchmarks._common import write_result
from benchmarks.bench_sift import K, SIZES, make_frames

_CHARGE_TO_CALLER = ("_flat.py", "_math.py")
_CONTAINER = re.compile(r"^(while|conditional|call)(\.\d+)?$")


def _op_modules(hlo: str) -> dict[str, str]:
    """HLO instruction name → SIFT module (file stem) of the innermost frame that is not a
    helper, from the compiled module's ``FileNames``/``FileLocations``/``StackFrames``."""
    def table(title: str) -> dict[int, str]:
        m = re.search(rf"^{title}\n(.*?)(?:\n\n|\n(?=[A-Z]\w+\n))", hlo, re.S | re.M)
        rows = {}
        for line in (m.group(1).splitlines() if m else []):
            k, _, v = line.partition(" ")
            if k.isdigit():
                rows[int(k)] = v
        return rows

    files = {k: v.strip('"') for k, v in table("FileNames").items()}
    locs = {k: int(re.search(r"file_name_id=(\d+)", v).group(1))
            for k, v in table("FileLocations").items()}
    frames = {k: (int(re.search(r"file_location_id=(\d+)", v).group(1)),
                  int(re.search(r"parent_frame_id=(\d+)", v).group(1)))
              for k, v in table("StackFrames").items()}

    def module(frame: int) -> str:
        seen = set()
        helper = None
        while frame in frames and frame not in seen:
            seen.add(frame)
            loc, parent = frames[frame]
            path = files.get(locs.get(loc, -1), "")
            if "fishtrack_jax/sift/" in path:
                stem = path.rsplit("/", 1)[-1].removesuffix(".py")
                if not path.endswith(_CHARGE_TO_CALLER):
                    return stem
                helper = helper or stem
            frame = parent
        # XLA keeps no caller for some helper frames: their gathers get a bucket of their own.
        return f"{helper} (caller not recorded)" if helper else "other"

    out = {}
    for m in re.finditer(r"%([\w.\-]+) = .*?stack_frame_id=(\d+)", hlo):
        out[m.group(1)] = module(int(m.group(2)))
    return out


def _trace_op_times(fn, runs: int) -> dict[str, float]:
    """Summed duration (s) per op name over ``runs`` calls of ``fn`` under the profiler."""
    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(runs):
                jax.block_until_ready(fn())
        path = glob.glob(f"{d}/**/*.trace.json.gz", recursive=True)[0]
        events = json.load(gzip.open(path))["traceEvents"]
    total: collections.Counter = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            total[e["name"]] += e["dur"] * 1e-6
    return total


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=list(SIZES), default="640x480")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--runs", type=int, default=2)
    args = ap.parse_args(argv)

    import cv2
    import jax
    import jax.numpy as jnp

    from fishtrack.core.config import SiftConfig
    from fishtrack_jax.sift import detect_and_compute
    from fishtrack_jax.sift._detect import _detect_and_compute

    cfg = SiftConfig.opencv_matched()
    frames = make_frames(SIZES[args.size], args.batch)
    x = jnp.asarray(frames.astype(np.float32) / 255.0)
    call = lambda: detect_and_compute(x, cfg, K)  # noqa: E731
    jax.block_until_ready(call())
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        walls.append(time.perf_counter() - t0)
    sift = cv2.SIFT_create()
    cv_walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        for f in frames:
            sift.detectAndCompute(f, None)
        cv_walls.append(time.perf_counter() - t0)

    modules = _op_modules(_detect_and_compute.lower(x, cfg, K).compile().as_text())
    times = _trace_op_times(call, args.runs)
    per_frame = args.runs * args.batch
    by_module: collections.Counter = collections.Counter()
    ops = []
    for name, t in times.items():
        # A loop's or conditional's event spans the ops it runs, which have events of their
        # own: counting it too would count those ops twice.
        if name in modules and not _CONTAINER.match(name):
            by_module[modules[name]] += t / per_frame
            ops.append((t / per_frame, name, modules[name]))
    ops.sort(reverse=True)
    wall = min(walls) / args.batch
    cv = min(cv_walls) / args.batch
    result = {
        "size": args.size, "batch": args.batch, "max_keypoints": K,
        "wall_per_frame_s": wall, "opencv_per_frame_s": cv, "ratio_vs_opencv": wall / cv,
        "op_time_per_frame_s_by_module": dict(by_module.most_common()),
        "op_time_per_frame_s_total": sum(by_module.values()),
        "top_ops": [{"op": n, "module": m, "per_frame_s": t} for t, n, m in ops[:25]],
        "note": "op times are summed over XLA's threads (their total exceeds the wall time)",
    }
    print(f"{args.size} batch {args.batch}: {wall * 1e3:.1f} ms/frame, OpenCV {cv * 1e3:.1f} "
          f"({wall / cv:.2f}x); op time per frame by module:")
    for mod, t in by_module.most_common():
        print(f"  {mod:30s} {t * 1e3:7.1f} ms")
    write_result("sift_profile", result)
    return result


if __name__ == "__main__":
    main()
