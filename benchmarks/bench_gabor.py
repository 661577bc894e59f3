"""Gabor bank filtering throughput: JAX and torch (batched real FFT) vs ``cv2.filter2D``.

Run: ``python -m benchmarks.bench_gabor [--cpu-devices N]``. Writes
``benchmarks/results/gabor.json``.

Input: a batch of 640×480 float32 frames (scikit-image's camera() and coffee() resized, plus
noise frames) and the thesis's even Gabor filter at 8 orientations (σx = 1, σy = 4, T = 8,
φ = π/3 + kπ/8), 31×31 kernels. Figure: frames × filters per second (median of repeats after
one warm-up call, which also compiles; JAX results ``block_until_ready``).

Two operations, each against its OpenCV peer in the same process on the same frames/kernels:

* ``filter2d``: all K responses of every frame, (B, K, H, W) float32 on the host. Peer:
  ``cv2.filter2D`` (correlation, BORDER_REFLECT_101, float32 out; OpenCV switches to its DFT
  path for kernels of this size) looping over frames and kernels, each response written into
  its slice of a new (B, K, H, W) array (``dst=``; until round 18 a list of B·K arrays).
* ``bank_max``: the bank's response as the feature path uses it, the maximum over the filters
  of the inverted frame (``gabor_filter``). Peer: the same ``cv2.filter2D`` calls combined with
  ``np.maximum``.

fishtrack: ``fishtrack_jax.gabor`` on one CPU device (``jax``, one ``jax.jit`` call) and with
the frames split over ``--cpu-devices`` CPU devices (``jax_split``: frames from
``fishtrack_jax.sharding.shard_frames`` passed to ``filter2d``/``gabor_filter`` unjitted, which
run one compiled ``shard_map`` program; XLA's FFT runs on one thread a device, OpenCV and torch
use every core); ``jax_lanes`` (``filter2d`` only, round 18): a stream of ``STREAM`` batches
through ``fishtrack_jax.gabor.filter2d_stream``, each batch whole on one CPU device, the devices
alternating, two batches in flight — its figures are per batch of the stream (both cores busy),
against the same per-batch peer; ``fishtrack_torch.gabor``. Every JAX row's timed call ends
with the result as a host numpy array (``np.asarray``: free for a one-device CPU array, a copy
for a split one). Each row records the wall time and the process's CPU time (median over the
repeats): on a loaded machine the CPU-time ratio is the figure that still means something.
``--hugetlb`` re-runs the benchmark in a child process with glibc's
``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` (transparent huge pages for malloc's large blocks,
OpenCV's and XLA's alike: XLA:CPU's 79 MB output and 43 MB of temporaries a batch otherwise
cost ≈ 30,000 page faults a call) and writes ``gabor_hugetlb.json``; ``--keep-freed-memory``
calls ``fishtrack.batch.malloc.keep_freed_memory()`` first (glibc keeps and reuses freed
blocks: no fresh mmaps at all) and writes ``gabor_keep.json``.
OpenCV and torch get the same number of threads (``cv2.getNumThreads()``,
``torch.get_num_threads()``, recorded). Outputs are checked against ``cv2.filter2D`` in float64
before timing (target: max abs error ≤ 1e-5).
"""

from __future__ import annotations

import argparse
import os

import jax

W, H = 640, 480
BATCHES = (1, 8)
REPEATS = 5
STREAM = 4  # batches a jax_lanes call
HUGETLB = "glibc.malloc.hugetlb=1"


def frames(b: int):
    import cv2
    import numpy as np
    import skimage.data

    rng = np.random.default_rng(0)
    base = [
        cv2.resize(skimage.data.camera(), (W, H)) / 255.0,
        cv2.cvtColor(cv2.resize(skimage.data.coffee(), (W, H)), cv2.COLOR_RGB2GRAY) / 255.0,
    ]
    out = [base[i % 2] if i < 2 else rng.random((H, W)) for i in range(b)]
    return np.stack(out).astype(np.float32)


def cpu_seconds(fn, repeats: int, block=None) -> float:
    """Median process CPU time of one ``fn()`` call (every thread of the process)."""
    import statistics
    import time

    samples = []
    for _ in range(repeats):
        c0 = time.process_time()
        out = fn()
        if block is not None:
            block(out)
        samples.append(time.process_time() - c0)
    return statistics.median(samples)


def main(hugetlb: bool = False, keep: bool = False) -> None:
    import json
    import cv2
    import numpy as np
    import torch

    from benchmarks._common import time_call, write_result
    from fishtrack.core.config.features import GaborConfig
    from fishtrack_jax import gabor as gj
    from fishtrack_jax.sharding import shard_frames
    from fishtrack_torch import gabor as gt

    cfg = GaborConfig(n_orientations=8)
    kernels = np.array(gj.gabor_bank(cfg))  # a writable copy (torch.from_numpy)
    k = kernels.shape[0]
    n_dev = len(jax.devices())
    f2d = jax.jit(lambda x, kk: gj.filter2d(x, kk, "reflect", "fft"))
    bank_max = jax.jit(lambda x: gj.gabor_filter(x, cfg))
    results = []
    load0 = os.getloadavg()
    for b in BATCHES:
        x = frames(b)
        xj = jax.numpy.asarray(x)  # uncommitted: the default device
        kj = jax.numpy.asarray(kernels)  # uncommitted: follows the frames' devices
        xs = shard_frames(x) if n_dev > 1 and b % n_dev == 0 else None
        xt = torch.from_numpy(x[:, None])
        kt = torch.from_numpy(kernels)
        x64 = x.astype(np.float64)
        ref = np.stack([[cv2.filter2D(x64[i], cv2.CV_64F, kernels[j].astype(np.float64))
                         for j in range(k)] for i in range(b)])
        ref_max = np.stack([np.max([cv2.filter2D(1.0 - x64[i], cv2.CV_64F,
                                                 kernels[j].astype(np.float64))
                                    for j in range(k)], axis=0) for i in range(b)])

        def cv2_filter2d():
            out = np.empty((b, k, H, W), np.float32)
            for i in range(b):
                for j in range(k):
                    cv2.filter2D(x[i], cv2.CV_32F, kernels[j], dst=out[i, j])
            return out

        def jax_lanes():  # STREAM batches, two in flight, each whole on one device
            return list(gj.filter2d_stream((x for _ in range(STREAM)), kernels))

        def cv2_bank_max():
            out = []
            for i in range(b):
                inv = 1.0 - x[i]
                m = cv2.filter2D(inv, cv2.CV_32F, kernels[0])
                for j in range(1, k):
                    np.maximum(m, cv2.filter2D(inv, cv2.CV_32F, kernels[j]), out=m)
                out.append(m)
            return out

        def torch_filter2d():
            with torch.no_grad():
                return gt.filter2d(xt, kt)

        def torch_bank_max():
            with torch.no_grad():
                return gt.gabor_filter(xt, cfg)

        ops = {
            "filter2d": {
                "ref": ref,
                "cv2": cv2_filter2d,
                "jax": lambda: f2d(xj, kj),
                # unjitted: an outer jit hides the split from filter2d (XLA's partitioner
                # then has each device filter the whole batch)
                "jax_split": (lambda: gj.filter2d(xs, kj)) if xs is not None else None,
                "jax_lanes": jax_lanes if n_dev > 1 else None,
                "torch": torch_filter2d,
            },
            "bank_max": {
                "ref": ref_max,
                "cv2": cv2_bank_max,
                "jax": lambda: bank_max(xj),
                "jax_split": (lambda: gj.gabor_filter(xs, cfg)) if xs is not None else None,
                "torch": torch_bank_max,
            },
        }
        for op, fns in ops.items():
            errs, secs, cpu = {}, {}, {}
            for name in ("cv2", "jax", "jax_split", "jax_lanes", "torch"):
                fn = fns.get(name)
                if fn is None:
                    continue
                out = fn()
                outs = out if name == "jax_lanes" else [out]
                errs[name] = max(float(np.abs(
                    (np.asarray(o) if not hasattr(o, "numpy") else o.numpy()).reshape(
                        fns["ref"].shape) - fns["ref"]).max()) for o in outs)
                block = _to_host if name.startswith("jax") else None
                secs[name] = time_call(fn, repeats=REPEATS, block=block)
                cpu[name] = cpu_seconds(fn, REPEATS, block)
                if name == "jax_lanes":  # per batch of the stream
                    secs[name] = {**{kk: v / STREAM for kk, v in secs[name].items()
                                     if kk != "repeats"},
                                  "repeats": REPEATS, "stream_batches": STREAM}
                    cpu[name] /= STREAM
            n = b * k
            fps = {name: n / t["median_s"] for name, t in secs.items()}
            row = {
                "op": op, "batch": b, "filters": k, "frame_size": [W, H], "ksize": 31,
                "max_abs_err_vs_cv2_float64": errs,
                "frames_x_filters_per_s": fps,
                "seconds": secs,
                "cpu_seconds_median": cpu,
                "cpu_ratio_vs_cv2": {name: cpu["cv2"] / v for name, v in cpu.items()
                                     if name != "cv2"},
                "ratio_vs_cv2": {name: v / fps["cv2"] for name, v in fps.items() if name != "cv2"},
            }
            print(op, b, {kk: round(v, 1) for kk, v in fps.items()},
                  "wall ratio", {kk: round(v, 2) for kk, v in row["ratio_vs_cv2"].items()},
                  "cpu ratio", {kk: round(v, 2) for kk, v in row["cpu_ratio_vs_cv2"].items()},
                  {kk: f"{v:.1e}" for kk, v in errs.items()}, flush=True)
            results.append(row)
    load = os.getloadavg()
    name = "gabor_keep" if keep else "gabor_hugetlb" if hugetlb else "gabor"
    from benchmarks._common import RESULTS
    old = RESULTS / f"{name}.json"  # keep the rounds' own entries (round18_gaborall, ...)
    kept = ({kk: v for kk, v in json.loads(old.read_text()).items() if kk.startswith("round")}
            if old.exists() else {})
    write_result(name, {
        "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        "keep_freed_memory": keep,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "what": "Gabor bank (8 orientations, 31x31) over 640x480 float32 frames",
        "cv2_threads": cv2.getNumThreads(),
        "torch_threads": torch.get_num_threads(),
        "jax_cpu_devices": n_dev,
        "load_average_at_start": list(load0),
        "load_average_at_end": list(load),
        "target": "ratio_vs_cv2 >= 2.0 at batch 8, max abs error <= 1e-5 (issue 16)",
        "results": results,
        **kept,
    })


def _to_host(out) -> list:
    """The JAX rows' result as host numpy arrays (what the OpenCV peer returns)."""
    import numpy as np

    return [np.asarray(o) for o in (out if isinstance(out, list) else [out])]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu-devices", type=int, default=os.cpu_count() or 1,
                        help="CPU devices for the jax_split rows (default: the cores)")
    parser.add_argument("--hugetlb", action="store_true",
                        help=f"run in a child with GLIBC_TUNABLES={HUGETLB} (gabor_hugetlb.json)")
    parser.add_argument("--keep-freed-memory", action="store_true",
                        help="glibc keeps freed blocks (fishtrack.batch.malloc; gabor_keep.json)")
    args = parser.parse_args()
    if args.keep_freed_memory:
        from fishtrack.batch.malloc import keep_freed_memory

        keep_freed_memory()  # before JAX starts its threads
    tunables = os.environ.get("GLIBC_TUNABLES", "")
    if args.hugetlb and HUGETLB not in tunables:  # glibc reads its tunables at start only
        import subprocess
        import sys

        env = dict(os.environ, GLIBC_TUNABLES=":".join(t for t in (tunables, HUGETLB) if t))
        raise SystemExit(subprocess.call([sys.executable, "-m", "benchmarks.bench_gabor",
                                          *sys.argv[1:]], env=env))
    jax.config.update("jax_num_cpu_devices", max(1, args.cpu_devices))  # before JAX runs
    main(hugetlb=HUGETLB in tunables, keep=args.keep_freed_memory)
