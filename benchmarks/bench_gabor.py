"""Gabor bank filtering throughput: JAX and torch (batched real FFT) vs ``cv2.filter2D``.

Run: ``python -m benchmarks.bench_gabor``. Writes ``benchmarks/results/gabor.json``.

Input: a batch of 640×480 float32 frames (scikit-image's camera() and coffee() resized, plus
noise frames) and the thesis's even Gabor filter at 8 orientations (σx = 1, σy = 4, T = 8,
φ = π/3 + kπ/8), 31×31 kernels. Figure: frames × filters per second. Peer: ``cv2.filter2D``
(correlation, BORDER_REFLECT_101, float32 out; OpenCV switches to its DFT path for kernels of
this size) looping over frames and kernels in the same process on the same frames and kernels.
fishtrack: ``fishtrack_jax.gabor.filter2d`` (jit, the whole (B, K) bank in one call) and
``fishtrack_torch.gabor.filter2d``. Outputs are checked against OpenCV before timing.
"""

from __future__ import annotations

import cv2
import jax
import numpy as np
import skimage.data
import torch

from benchmarks._common import time_call, write_result
from fishtrack.core.config.features import GaborConfig
from fishtrack_jax import gabor as gj
from fishtrack_torch import gabor as gt

W, H = 640, 480
BATCHES = (1, 8)
REPEATS = 3


def frames(b: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = [
        cv2.resize(skimage.data.camera(), (W, H)) / 255.0,
        cv2.cvtColor(cv2.resize(skimage.data.coffee(), (W, H)), cv2.COLOR_RGB2GRAY) / 255.0,
    ]
    out = [base[i % 2] if i < 2 else rng.random((H, W)) for i in range(b)]
    return np.stack(out).astype(np.float32)


def main() -> None:
    cfg = GaborConfig(n_orientations=8)
    kernels = np.array(gj.gabor_bank(cfg))  # a writable copy (torch.from_numpy)
    k = kernels.shape[0]
    fj = jax.jit(lambda x, kk: gj.filter2d(x, kk, "reflect", "fft"))
    results = []
    for b in BATCHES:
        x = frames(b)
        xj = jax.device_put(x)
        kj = jax.device_put(kernels)
        xt = torch.from_numpy(x[:, None])
        kt = torch.from_numpy(kernels)
        ref = np.stack([[cv2.filter2D(x[i], cv2.CV_32F, kernels[j]) for j in range(k)]
                        for i in range(b)])
        err_j = float(np.abs(np.asarray(fj(xj, kj)) - ref).max())
        with torch.no_grad():
            err_t = float(np.abs(gt.filter2d(xt, kt).numpy() - ref).max())

        def run_cv2():
            for i in range(b):
                for j in range(k):
                    cv2.filter2D(x[i], cv2.CV_32F, kernels[j])

        def run_torch():
            with torch.no_grad():
                return gt.filter2d(xt, kt)

        t_cv = time_call(run_cv2, repeats=REPEATS)
        t_j = time_call(lambda: fj(xj, kj), repeats=REPEATS, block=jax.block_until_ready)
        t_t = time_call(run_torch, repeats=REPEATS)
        n = b * k
        row = {
            "batch": b, "filters": k, "frame_size": [W, H], "ksize": 31,
            "max_abs_err_vs_cv2": {"jax": err_j, "torch": err_t},
            "frames_x_filters_per_s": {
                "jax": n / t_j["median_s"], "torch": n / t_t["median_s"], "cv2": n / t_cv["median_s"],
            },
            "seconds": {"jax": t_j, "torch": t_t, "cv2": t_cv},
        }
        row["ratio_vs_cv2"] = {
            "jax": row["frames_x_filters_per_s"]["jax"] / row["frames_x_filters_per_s"]["cv2"],
            "torch": row["frames_x_filters_per_s"]["torch"] / row["frames_x_filters_per_s"]["cv2"],
        }
        print(row["batch"], {kk: round(v, 1) for kk, v in row["frames_x_filters_per_s"].items()},
              {kk: round(v, 2) for kk, v in row["ratio_vs_cv2"].items()})
        results.append(row)
    write_result("gabor", {
        "what": "Gabor bank (8 orientations, 31x31) over 640x480 float32 frames",
        "cv2_threads": cv2.getNumThreads(),
        "torch_threads": torch.get_num_threads(),
        "target": "jax ratio_vs_cv2 >= 1.0",
        "results": results,
    })


if __name__ == "__main__":
    main()
