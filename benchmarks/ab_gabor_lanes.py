"""Round 18 (issue 16): the Gabor bank's all-K responses, the ways of using two CPU cores,
interleaved in one job, with and without huge pages for malloc's large blocks.

Run: ``python -m benchmarks.ab_gabor_lanes [--sittings 2] [--rounds 5]``. Writes the
``round18_gaborall`` entry of ``benchmarks/results/gabor.json`` (the file's other entries kept).

Each sitting starts three child processes in turn, one with the environment as it is, one
with ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` (glibc reads its tunables at start only) and one
that calls ``fishtrack.batch.malloc.keep_freed_memory()`` first, each with two CPU devices. A child times, in ``--rounds`` rounds of one call each, interleaved:

* ``cv2``: ``cv2.filter2D`` (its threads: ``cv2.getNumThreads()``) over the B·K (frame, filter)
  pairs of each batch, written into a new (B, K, H, W) float32 array (``dst=``);
* ``jax_1dev``: ``filter2d`` jitted, the batch on one CPU device, the result as numpy;
* ``jax_1dev_main``: the same with main's ``fishtrack_jax/gabor.py`` (``--main``, default
  /work/main; loaded beside this tree's as ``fishtrack_jax._gabor_main``);
* ``jax_split``: ``filter2d(shard_frames(batch))``, one ``shard_map`` program over both CPU
  devices, the result as one numpy array (a copy: the split result is two buffers);
* ``jax_lanes``: ``filter2d_stream``, the batches alternating between the two devices, each
  whole on one, two in flight;

each over a stream of ``--stream`` batches (640×480, batch 8, the benchmark's frames; 8
kernels 31×31). Figures: frames × filters per wall second and per CPU second (the process's
user + system time, every thread), system CPU and minor page faults a batch; medians over the
rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HUGETLB = "glibc.malloc.hugetlb=1"


def child(rounds: int, stream: int, main_tree: str, keep: bool) -> dict:
    if keep:
        from fishtrack.batch.malloc import keep_freed_memory

        assert keep_freed_memory()
    import jax

    jax.config.update("jax_num_cpu_devices", 2)
    import resource
    import statistics
    import time

    import cv2
    import numpy as np

    from benchmarks.bench_gabor import frames
    from fishtrack.core.config.features import GaborConfig
    from fishtrack_jax import gabor as gj
    from fishtrack_jax.sharding import shard_frames

    import importlib.util
    import pathlib

    spec = importlib.util.spec_from_file_location(
        "fishtrack_jax._gabor_main", pathlib.Path(main_tree) / "fishtrack_jax" / "gabor.py")
    gm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gm)
    kernels = np.array(gj.gabor_bank(GaborConfig(n_orientations=8)))
    b, k, (h, w) = 8, len(kernels), (480, 640)
    x = frames(b)
    dev = jax.devices()
    f2d = jax.jit(lambda a, kk: gj.filter2d(a, kk))
    f2d_main = jax.jit(lambda a, kk: gm.filter2d(a, kk))
    k0 = jax.device_put(kernels, dev[0])

    def cv():
        outs = []
        for _ in range(stream):
            out = np.empty((b, k, h, w), np.float32)
            for i in range(b):
                for j in range(k):
                    cv2.filter2D(x[i], cv2.CV_32F, kernels[j], dst=out[i, j])
            outs.append(out)
        return outs

    variants = {
        "cv2": cv,
        "jax_1dev": lambda: [np.asarray(f2d(jax.device_put(x, dev[0]), k0))
                             for _ in range(stream)],
        "jax_1dev_main": lambda: [np.asarray(f2d_main(jax.device_put(x, dev[0]), k0))
                                  for _ in range(stream)],
        "jax_split": lambda: [np.asarray(gj.filter2d(shard_frames(x), kernels))
                              for _ in range(stream)],
        "jax_lanes": lambda: list(gj.filter2d_stream((x for _ in range(stream)), kernels)),
    }
    x64 = x.astype(np.float64)
    ref = np.stack([[cv2.filter2D(x64[i], cv2.CV_64F, kernels[j].astype(np.float64))
                     for j in range(k)] for i in range(b)])
    errs = {}
    for name, fn in variants.items():  # warm-up (compiles) and the check against float64
        errs[name] = max(float(np.abs(o - ref).max()) for o in fn())

    def usage():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime, r.ru_stime, r.ru_minflt

    samples = {name: [] for name in variants}
    load0 = os.getloadavg()
    for _ in range(rounds):
        for name, fn in variants.items():
            c0, s0, f0 = usage()
            t0 = time.perf_counter()
            out = fn()
            t1 = time.perf_counter()
            c1, s1, f1 = usage()
            del out
            samples[name].append((t1 - t0, c1 - c0, s1 - s0, f1 - f0))
    n = stream * b * k
    rows = {}
    for name, v in samples.items():
        wall, cpu, sys_, flt = (statistics.median(col) for col in zip(*v))
        rows[name] = {
            "frames_x_filters_per_wall_s": n / wall,
            "frames_x_filters_per_cpu_s": n / cpu,
            "wall_ms_a_batch": 1e3 * wall / stream,
            "cpu_ms_a_batch": 1e3 * cpu / stream,
            "sys_cpu_ms_a_batch": 1e3 * sys_ / stream,
            "minor_faults_a_batch": flt / stream,
            "max_abs_err_vs_cv2_float64": errs[name],
        }
    for name in variants:
        if name != "cv2":
            rows[name]["wall_ratio_vs_cv2"] = (rows[name]["frames_x_filters_per_wall_s"]
                                               / rows["cv2"]["frames_x_filters_per_wall_s"])
            rows[name]["cpu_ratio_vs_cv2"] = (rows["cv2"]["cpu_ms_a_batch"]
                                              / rows[name]["cpu_ms_a_batch"])
    return {"glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""), "keep_freed_memory": keep,
            "max_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "load_average_at_start": list(load0), "load_average_at_end": list(os.getloadavg()),
            "cv2_threads": cv2.getNumThreads(), "rounds": rounds, "stream_batches": stream,
            "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sittings", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--stream", type=int, default=4)
    ap.add_argument("--main", default="/work/main", help="main's checkout (jax_1dev_main)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--keep", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        res = child(args.rounds, args.stream, args.main, args.keep)
        print("RESULT " + json.dumps(res), flush=True)
        return
    from benchmarks._common import RESULTS, machine_info

    sittings = []
    for s in range(args.sittings):
        for tun in ("", HUGETLB, "keep"):
            env = dict(os.environ, JAX_PLATFORMS="cpu")
            env.pop("GLIBC_TUNABLES", None)
            if tun == HUGETLB:
                env["GLIBC_TUNABLES"] = tun
            run = subprocess.run([sys.executable, "-m", "benchmarks.ab_gabor_lanes", "--child",
                                  "--rounds", str(args.rounds), "--stream", str(args.stream),
                                  "--main", args.main] + (["--keep"] if tun == "keep" else []),
                                 env=env, capture_output=True, text=True, check=True)
            res = json.loads(run.stdout.split("RESULT ", 1)[1])
            res["sitting"] = s
            sittings.append(res)
            print(f"sitting {s} malloc={tun or 'default'} max RSS {res['max_rss_mib']:.0f} "
                  f"MiB load {res['load_average_at_start'][0]:.1f}"
                  f"-{res['load_average_at_end'][0]:.1f}", flush=True)
            for name, r in res["rows"].items():
                print(f"  {name:10s} {r['frames_x_filters_per_wall_s']:7.1f} /wall-s "
                      f"{r['frames_x_filters_per_cpu_s']:7.1f} /CPU-s  cpu {r['cpu_ms_a_batch']:6.1f}"
                      f" sys {r['sys_cpu_ms_a_batch']:5.1f} ms  faults {r['minor_faults_a_batch']:7.0f}"
                      f"  err {r['max_abs_err_vs_cv2_float64']:.1e}", flush=True)
    path = RESULTS / "gabor.json"
    doc = json.loads(path.read_text()) if path.exists() else {"benchmark": "gabor"}
    kept = {k: v for k, v in doc.get("round18_gaborall", {}).items()  # the profile's figures
            if k not in ("what", "command", "machine", "sittings")}
    doc["round18_gaborall"] = {
        "what": __doc__.split("\n\n")[0].replace("\n", " "),
        "command": "python -m benchmarks.ab_gabor_lanes " + " ".join(sys.argv[1:]),
        "machine": machine_info(),
        "sittings": sittings,
        **kept,
    }
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
