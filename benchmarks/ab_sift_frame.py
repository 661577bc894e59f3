"""SIFT detect + describe per frame, two source trees interleaved in one job (round 18).

Each tree (``--trees NAME=PATH …``, default this tree and ``/work/main``) runs in a child
process of its own (``PYTHONPATH=PATH``, the same venv), one after the other, ``--pairs``
times: every child times ``detect_and_compute`` (``SiftConfig.opencv_matched()``, K = 2048)
on the 16 frames of ``bench_sift.make_frames`` at each size — batch 16 on one device, batch
16 split over the CPU devices (``shard_frames``, the ``shard_map`` program), and batch 16 as
two batches of 8 in flight at once, one whole on each device (the stage-1 "lanes" way) —
and OpenCV's ``detectAndCompute`` on the same frames. Figures per frame: median wall ms
over ``--repeats`` calls and process CPU ms (all threads) over the same calls; the load
average beside each. Each child also writes a SHA-256 of every output field at each size:
the trees' outputs are compared bit for bit.

    PYTHONPATH=$PWD python -m benchmarks.ab_sift_frame [--sizes 640x480 320x240] \
        [--pairs 2] [--repeats 3] [--label round18_siftframe]

Appends a sitting to ``benchmarks/results/sift_ab.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
RESULT = REPO / "benchmarks" / "results" / "sift_ab.json"
K = 2048


def _child(sizes: list[str], repeats: int) -> dict:
    sys.path.insert(0, os.environ["PYTHONPATH"])  # the tree's benchmarks and packages
    import jax

    jax.config.update("jax_num_cpu_devices", 2)
    import cv2
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.bench_sift import SIZES, make_frames
    from fishtrack.core.config import SiftConfig
    from fishtrack_jax.sharding import shard_frames
    from fishtrack_jax.sift import detect_and_compute

    cfg = SiftConfig.opencv_matched()
    devs = jax.local_devices()
    out: dict = {}
    for name in sizes:
        frames = make_frames(SIZES[name], 16)
        x = jnp.asarray(frames.astype(np.float32) / 255.0)
        halves = [jax.device_put(x[i * 8:(i + 1) * 8], devs[i % len(devs)]) for i in range(2)]
        xs = shard_frames(x)
        sift = cv2.SIFT_create()

        def one():
            return detect_and_compute(x, cfg, K)

        def split():
            return detect_and_compute(xs, cfg, K)

        def lanes():
            return [detect_and_compute(h, cfg, K) for h in halves]  # both dispatched, then waited

        from fishtrack_jax.sift import _detect

        def other_split():  # the split's other schedule (trees with the switch)
            default = _detect.SPLIT_AS_LANES
            _detect.SPLIT_AS_LANES = not default
            try:
                return detect_and_compute(xs, cfg, K)
            finally:
                _detect.SPLIT_AS_LANES = default

        def opencv():
            return [sift.detectAndCompute(f, None) for f in frames]

        kp = jax.block_until_ready(one())
        digest = {f: hashlib.sha256(np.asarray(getattr(kp, f)).tobytes()).hexdigest()[:16]
                  for f in kp._fields}
        ks = jax.block_until_ready(split())
        kl = jax.block_until_ready(lanes())
        same = all(np.array_equal(np.asarray(getattr(kp, f)), np.asarray(getattr(ks, f)))
                   and np.array_equal(np.asarray(getattr(kp, f)),
                                      np.concatenate([np.asarray(getattr(k, f)) for k in kl]))
                   for f in kp._fields)
        r = {"digest": digest, "split_and_lanes_equal_one_device": bool(same),
             "keypoints_mean": float(np.asarray(kp.valid).sum(1).mean()),
             "opencv_keypoints_mean": float(np.mean([len(sift.detect(f, None)) for f in frames]))}
        cases = [("opencv", opencv, None), ("jax_b16", one, jax.block_until_ready),
                 ("jax_b16_split", split, jax.block_until_ready),
                 ("jax_b16_lanes", lanes, jax.block_until_ready)]
        if hasattr(_detect, "SPLIT_AS_LANES"):
            cases.append(("jax_b16_shard_map" if _detect.SPLIT_AS_LANES else
                          "jax_b16_split_as_lanes", other_split, jax.block_until_ready))
        for label, fn, block in cases:
            res = fn()
            if block:
                block(res)
            walls = []
            c0 = time.process_time()
            for _ in range(repeats):
                t0 = time.perf_counter()
                res = fn()
                if block:
                    block(res)
                walls.append(time.perf_counter() - t0)
            cpu = (time.process_time() - c0) / repeats
            walls.sort()
            r[label] = {"wall_ms_per_frame": round(1e3 * walls[len(walls) // 2] / 16, 2),
                        "cpu_ms_per_frame": round(1e3 * cpu / 16, 2),
                        "load_average": round(os.getloadavg()[0], 2)}
        out[name] = r
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", nargs="*", default=[f"this={REPO}", "main=/work/main"])
    ap.add_argument("--sizes", nargs="*", default=["640x480", "320x240"])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--label", default="")
    ap.add_argument("--cache", default="/tmp/fishtrack_ab_sift_cache")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print("RESULT " + json.dumps(_child(args.sizes, args.repeats)), flush=True)
        return 0
    trees = dict(t.split("=", 1) for t in args.trees)
    runs: dict[str, list] = {k: [] for k in trees}
    for _ in range(args.pairs):
        for name, path in trees.items():
            # A compilation cache shared by the children: each program compiles once per tree
            # (the cache key is the program), later pairs load it.
            env = dict(os.environ, PYTHONPATH=path, JAX_PLATFORMS="cpu",
                       JAX_COMPILATION_CACHE_DIR=args.cache,
                       JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
            env.pop("JAX_NUM_CPU_DEVICES", None)
            # This file runs in every child; PYTHONPATH picks the tree it imports.
            p = subprocess.run([sys.executable, str(pathlib.Path(__file__).resolve()), "--child",
                                "--sizes", *args.sizes, "--repeats", str(args.repeats)],
                               cwd=path, env=env, capture_output=True, text=True, check=False)
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
            if p.returncode or not line:
                raise SystemExit(f"{name} ({path}) failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
            r = json.loads(line[0][7:])
            runs[name].append(r)
            print(name, {s: {k: v for k, v in d.items() if k != "digest"} for s, d in r.items()},
                  flush=True)
    names = list(trees)
    identical = {s: all(runs[n][0][s]["digest"] == runs[names[0]][0][s]["digest"] for n in names)
                 for s in args.sizes}
    print("outputs identical across trees:", identical)
    sitting = {"label": args.label, "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "trees": trees, "pairs": args.pairs, "repeats": args.repeats,
               "outputs_identical_across_trees": identical, "runs": runs}
    doc = json.loads(RESULT.read_text()) if RESULT.exists() else {
        "benchmark": "sift_ab", "note": "interleaved A/B of source trees; see the module docstring",
        "sittings": []}
    doc["sittings"].append(sitting)
    RESULT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {RESULT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
