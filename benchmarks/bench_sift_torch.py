"""SIFT detect-and-describe per frame: fishtrack's torch twin vs kornia and OpenCV, same frames.

``benchmarks/bench_sift.py`` (the JAX benchmark) also times the torch twin, with the thesis
config; this one is the torch-side figure of issue 3: ``fishtrack_torch.sift`` with
``SiftConfig.opencv_matched()`` (OpenCV's thresholds, so all three find similar numbers of
keypoints) and K = 2048, at 640×480 and 320×240, batch 1 and 16, beside

* ``kornia.feature.SIFTFeature(num_features=2048)`` (one image per call: it raises on a
  batch; kornia's own single-scale-per-level DoG without contrast/edge rejection), and
* ``cv2.SIFT_create().detectAndCompute`` on the uint8 frames, one at a time,

in the same process, at each torch thread count of ``--threads`` (default: 1 and torch's
default, the core count): the peers and ours under the same setting. Each call is timed in
wall seconds and in process CPU seconds (all threads; less sensitive to other users of a
shared machine), kornia and ours in turns (so both see the same load);
``speedup_vs_kornia`` (wall) and ``speedup_vs_kornia_cpu`` are kornia's per-frame time over
ours.
Frames are the JAX benchmark's (``bench_sift.make_frames``: scikit-image photographs,
shifted per frame).

Run: ``python -m benchmarks.bench_sift_torch`` → ``benchmarks/results/sift_torch.json``.
Target (issue 3): the torch backend at least 3× faster per frame than kornia's SIFTFeature.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np

from benchmarks._common import write_result
from benchmarks.bench_sift import K, SIZES, make_frames


def _stats(wall: list[float], cpu: list[float]) -> dict:
    return {"median_s": statistics.median(wall), "min_s": min(wall),
            "cpu_median_s": statistics.median(cpu), "cpu_min_s": min(cpu),
            "repeats": len(wall)}


def _time_round_robin(fns: dict, repeats: int) -> dict:
    """Wall and process-CPU seconds of each ``fns[name]()``, after one warm-up call each,
    timed in turns (a, b, c, a, b, c, …) so that every contender sees the same load on a
    shared machine (timing them one after another let a change of load skew the ratio)."""
    for fn in fns.values():
        fn()
    wall: dict = {k: [] for k in fns}
    cpu: dict = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[k].append(time.perf_counter() - w0)
            cpu[k].append(time.process_time() - c0)
    return {k: _stats(wall[k], cpu[k]) for k in fns}


def _per_frame(t: dict, frames: int) -> dict:
    return {"per_frame_s": t["median_s"] / frames, "cpu_per_frame_s": t["cpu_median_s"] / frames}


def bench_size(name: str, repeats: int) -> dict:
    """OpenCV (16 frames, one at a time), kornia (batch 1) and ours (batch 1 and 16) on the
    same frames; kornia and ours timed in turns."""
    import kornia.feature as KF
    import torch

    from fishtrack.core.config.sift import SiftConfig
    from fishtrack_torch.sift import detect_and_compute

    frames = make_frames(SIZES[name], 16)
    sift = cv2.SIFT_create()
    counts = [len(sift.detectAndCompute(f, None)[0]) for f in frames]
    t_cv = _time_round_robin({"cv": lambda: [sift.detectAndCompute(f, None) for f in frames]},
                             repeats)["cv"]
    r: dict = {"opencv": {"frames": len(frames), **_per_frame(t_cv, len(frames)),
                          "keypoints_mean": float(np.mean(counts)), **t_cv}}
    cfg = SiftConfig.opencv_matched()
    feat = KF.SIFTFeature(num_features=K)
    x = torch.from_numpy(frames.astype(np.float32) / 255.0)[:, None]
    with torch.inference_mode():
        lafs, _, _ = feat(x[:1])
        filled = int(KF.laf_is_filled(lafs).sum()) if hasattr(KF, "laf_is_filled") else None
        kps = {b: detect_and_compute(x[:b], cfg, K) for b in (1, 16)}
        t = _time_round_robin({
            "kornia_SIFTFeature_b1": lambda: feat(x[:1]),
            "torch_b1": lambda: detect_and_compute(x[:1], cfg, K),
            "torch_b16": lambda: detect_and_compute(x, cfg, K)}, repeats)
    r["kornia_SIFTFeature_b1"] = {"batch": 1, **_per_frame(t["kornia_SIFTFeature_b1"], 1),
                                  "keypoints": filled, **t["kornia_SIFTFeature_b1"]}
    for b in (1, 16):
        k = f"torch_b{b}"
        r[k] = {"batch": b, **_per_frame(t[k], b),
                "keypoints_mean": float(kps[b].valid.sum(1).float().mean()), **t[k]}
    kor = r["kornia_SIFTFeature_b1"]
    cv = r["opencv"]
    ours = ("torch_b1", "torch_b16")
    r["speedup_vs_kornia"] = {k: kor["per_frame_s"] / r[k]["per_frame_s"] for k in ours}
    r["speedup_vs_kornia_cpu"] = {k: kor["cpu_per_frame_s"] / r[k]["cpu_per_frame_s"]
                                  for k in ours}
    r["ratio_vs_opencv_frame"] = {k: r[k]["per_frame_s"] / cv["per_frame_s"]
                                  for k in ours + ("kornia_SIFTFeature_b1",)}
    r["target_3x_faster_than_kornia"] = min(r["speedup_vs_kornia"].values()) >= 3.0
    return r


def main(argv=None) -> dict:
    import torch

    default_threads = torch.get_num_threads()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, nargs="*", default=sorted({1, default_threads}))
    ap.add_argument("--sizes", nargs="*", default=list(SIZES))
    args = ap.parse_args(argv)
    results: dict = {}
    for th in args.threads:
        torch.set_num_threads(th)
        cv2.setNumThreads(th)
        per_size = {}
        for name in args.sizes:
            r = bench_size(name, args.repeats)
            per_size[name] = r
            print(f"threads {th} {name} speedup vs kornia wall",
                  {k: round(v, 2) for k, v in r["speedup_vs_kornia"].items()}, "cpu",
                  {k: round(v, 2) for k, v in r["speedup_vs_kornia_cpu"].items()},
                  "vs opencv", {k: round(v, 2) for k, v in r["ratio_vs_opencv_frame"].items()},
                  flush=True)
        results[f"threads_{th}"] = per_size
    torch.set_num_threads(default_threads)
    payload = {"benchmark": "sift detect+describe, torch twin", "max_keypoints": K,
               "torch_default_threads": default_threads, "config": "SiftConfig.opencv_matched()",
               "results": results,
               "note": "per_frame_s = median wall time of one call / batch, cpu_per_frame_s = "
                       "median process CPU time (all threads) / batch, on a shared 2-core CPU "
                       "loaded by other users; quote the ratios (same run, same frames, same "
                       "thread count)"}
    write_result("sift_torch", payload)
    return payload


if __name__ == "__main__":
    main()
