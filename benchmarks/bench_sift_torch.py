"""SIFT detect-and-describe per frame: fishtrack's torch twin vs kornia and OpenCV, same frames.

``benchmarks/bench_sift.py`` (the JAX benchmark) also times the torch twin, with the thesis
config; this one is the torch-side figure of issue 3: ``fishtrack_torch.sift`` with
``SiftConfig.opencv_matched()`` (OpenCV's thresholds, so all three find similar numbers of
keypoints) and K = 2048, at 640×480 and 320×240, batch 1 and 16, beside

* ``kornia.feature.SIFTFeature(num_features=2048)`` (one image per call: it raises on a
  batch; kornia's own single-scale-per-level DoG without contrast/edge rejection), and
* ``cv2.SIFT_create().detectAndCompute`` on the uint8 frames, one at a time,

in the same process, with ``torch.set_num_threads(2)`` (``--threads``). Frames are the JAX
benchmark's (``bench_sift.make_frames``: scikit-image photographs, shifted per frame).

Run: ``python -m benchmarks.bench_sift_torch`` → ``benchmarks/results/sift_torch.json``.
Target (issue 3): the torch backend at least 3× faster per frame than kornia's SIFTFeature.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from benchmarks._common import time_call, write_result
from benchmarks.bench_sift import K, SIZES, make_frames


def bench_opencv(frames: np.ndarray, repeats: int) -> dict:
    sift = cv2.SIFT_create()
    counts = [len(sift.detectAndCompute(f, None)[0]) for f in frames]
    t = time_call(lambda: [sift.detectAndCompute(f, None) for f in frames], repeats=repeats,
                  warmup=0)
    return {"frames": len(frames), "per_frame_s": t["median_s"] / len(frames),
            "keypoints_mean": float(np.mean(counts)), **t}


def bench_ours(frames: np.ndarray, batch: int, repeats: int, warmup: int) -> dict:
    import torch

    from fishtrack.config.sift import SiftConfig
    from fishtrack_torch.sift import detect_and_compute

    cfg = SiftConfig.opencv_matched()
    x = torch.from_numpy(frames[:batch].astype(np.float32) / 255.0)[:, None]
    with torch.inference_mode():
        kp = detect_and_compute(x, cfg, K)
        t = time_call(lambda: detect_and_compute(x, cfg, K), repeats=repeats, warmup=warmup)
    return {"batch": batch, "per_frame_s": t["median_s"] / batch,
            "keypoints_mean": float(kp.valid.sum(1).float().mean()), **t}


def bench_kornia(frames: np.ndarray, repeats: int) -> dict:
    import kornia.feature as KF
    import torch

    feat = KF.SIFTFeature(num_features=K)
    x = torch.from_numpy(frames[:1].astype(np.float32) / 255.0)[:, None]
    with torch.inference_mode():
        lafs, _, _ = feat(x)
        t = time_call(lambda: feat(x), repeats=repeats, warmup=0)
        filled = int(KF.laf_is_filled(lafs).sum()) if hasattr(KF, "laf_is_filled") else None
    return {"batch": 1, "per_frame_s": t["median_s"], "keypoints": filled, **t}


def main(argv=None) -> dict:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sizes", nargs="*", default=list(SIZES))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = {}
    for name in args.sizes:
        frames = make_frames(SIZES[name], 16)
        r: dict = {"opencv": bench_opencv(frames, args.repeats)}
        r["kornia_SIFTFeature_b1"] = bench_kornia(frames, args.repeats)
        r["torch_b1"] = bench_ours(frames, 1, args.repeats, warmup=1)
        # batch 16: one warm-up-free repeat at 640×480 keeps the run within minutes
        big = name == "640x480"
        r["torch_b16"] = bench_ours(frames, 16, 1 if big else 2, warmup=0 if big else 1)
        kor = r["kornia_SIFTFeature_b1"]["per_frame_s"]
        cv = r["opencv"]["per_frame_s"]
        r["speedup_vs_kornia"] = {k: kor / r[k]["per_frame_s"] for k in ("torch_b1", "torch_b16")}
        r["ratio_vs_opencv_frame"] = {k: r[k]["per_frame_s"] / cv
                                      for k in ("torch_b1", "torch_b16", "kornia_SIFTFeature_b1")}
        r["target_3x_faster_than_kornia"] = min(r["speedup_vs_kornia"].values()) >= 3.0
        results[name] = r
        print(name, "speedup vs kornia",
              {k: round(v, 2) for k, v in r["speedup_vs_kornia"].items()}, "vs opencv", {k: round(v, 2) for k, v in r["ratio_vs_opencv_frame"].items()},
              f"opencv {cv * 1e3:.1f} ms/frame", flush=True)
    payload = {"benchmark": "sift detect+describe, torch twin", "max_keypoints": K,
               "torch_threads": args.threads, "config": "SiftConfig.opencv_matched()",
               "results": results,
               "note": "per_frame_s = median wall time of one call / batch on a shared, loaded "
                       "2-core CPU; quote the ratios (same run, same frames)"}
    write_result("sift_torch", payload)
    return payload


if __name__ == "__main__":
    main()
