"""Throughput of the whole Gabor feature path (thesis ch. 2): frames per second.

Run: ``python -m benchmarks.bench_features [--sizes 320x240,640x480]``. Writes
``benchmarks/results/features.json`` (``features_<sizes>.json`` for other sizes).

Input: frames of a synthetic clear dive (``fishtrack.synth.make_dive``, seed 0), RGB uint8,
at 320×240 and 640×480, batch sizes 1, 16 and 64 (the banks stop at 16 to keep the run
short). Configurations: the thesis's single filter
(``FeatureConfig.thesis()``), an 8-orientation bank of it, and the tuned preset
(``FeatureConfig.tuned()``: 4-orientation zero-mean bank). fishtrack: ``extract_features`` in
JAX (one jit call a batch; compile time reported apart) and in torch (batch 16). Peer, same
process and frames: an OpenCV per-frame pipeline of the same front half — ``cvtColor``,
percentile stretch with ``numpy.percentile``, ``equalizeHist``, ``filter2D`` with the same
kernel(s), threshold, ``Canny`` — without the projection search and line fits (OpenCV has
none), so the ratio flatters OpenCV slightly.
Target (issue 2): ≥ 150 frames/s at 320×240 with the single filter on this CPU.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import tempfile
import time

import cv2
import jax
import numpy as np
import torch

from benchmarks._common import QUICK, time_call, write_result
from fishtrack.core.config.features import FeatureConfig, GaborConfig
from fishtrack.bench.inputs import opencv_features_front_half
from fishtrack.dive import open_dive
from fishtrack.synth import make_dive
from fishtrack_jax import features as fj
from fishtrack_jax import gabor as gj
from fishtrack_torch import features as ft

SIZES = ((320, 240), (640, 480))
BATCHES = (1, 16, 64)
REPEATS = 2
if QUICK:  # a smoke run: the small size at the batch the peers are timed at
    SIZES, BATCHES = SIZES[:1], (16,)


def dive_frames(size, n=64) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        path = make_dive(pathlib.Path(tmp) / "d", "clear", seconds=n / 30.0 + 0.1, seed=0,
                         size=size, fps=30.0, sonar=False)
        out = []
        for b in open_dive(path).frames(32):
            out.append(np.asarray(b.frames))
    return np.concatenate(out)[:n]


def main(sizes=SIZES) -> None:
    configs = {
        "thesis_single": FeatureConfig.thesis(),
        "thesis_bank8": FeatureConfig(gabor=GaborConfig(n_orientations=8)),
        "tuned_bank4": FeatureConfig.tuned(),
    }
    results = []
    for size in sizes:
        frames_all = dive_frames(size)
        for name, cfg in configs.items():
            kernels = np.asarray(gj.gabor_bank(cfg.gabor))
            for b in BATCHES:
                # Keep the run modest (< 3 min on the 2-core CPU): banks stop at batch 16.
                if cfg.gabor.bank_size > 1 and b > 16:
                    continue
                x = np.ascontiguousarray(frames_all[:b])
                t0 = time.perf_counter()
                obs = fj.extract_features(x, cfg)
                jax.block_until_ready(obs)
                compile_s = time.perf_counter() - t0
                tj = time_call(lambda: fj.extract_features(x, cfg), repeats=REPEATS,
                               block=jax.block_until_ready)
                row = {"size": list(size), "config": name, "batch": b,
                       "filters": cfg.gabor.bank_size, "jax_compile_s": compile_s,
                       "jax_fps": b / tj["median_s"], "jax_seconds": tj,
                       "valid_fraction": float(np.asarray(obs.valid).mean())}
                if b == 16:
                    xt = torch.from_numpy(x).permute(0, 3, 1, 2).contiguous()
                    tt = time_call(lambda: ft.extract_features(xt, cfg), repeats=REPEATS)
                    tc = time_call(lambda: opencv_features_front_half(x, kernels, cfg.projection.threshold),
                                   repeats=REPEATS)
                    row.update({"torch_fps": b / tt["median_s"], "cv2_front_half_fps": b / tc["median_s"],
                                "jax_ratio_vs_cv2": tc["median_s"] / tj["median_s"],
                                "torch_ratio_vs_cv2": tc["median_s"] / tt["median_s"]})
                print({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()
                       if k != "jax_seconds"}, flush=True)
                results.append(row)
    # A run over other sizes than the default writes beside the full run's file, not over it.
    name = "features" if tuple(sizes) == SIZES else "features_" + "_".join(f"{w}x{h}" for w, h in sizes)
    write_result(name, {
        "what": "extract_features frames/s (RGB uint8 synthetic clear dive frames)",
        "target": ">= 150 frames/s at 320x240, thesis single filter",
        "cv2_threads": cv2.getNumThreads(),
        "torch_threads": torch.get_num_threads(),
        "load_average_at_end": list(os.getloadavg()),
        "results": results,
    })


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES),
                        help="frame sizes WxH, comma-separated")
    args = parser.parse_args()
    main(tuple(tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")))
