"""Descriptor matching and the SIFT recognition step: fishtrack vs OpenCV, same inputs.

Measures, on SIFT descriptors of real photographs (OpenCV SIFT on scikit-image
``astronaut``, rotated 20° and scaled 0.9):

* exhaustive NN + ratio test: ``fishtrack_jax.matching.match_descriptors`` (one frame and a
  batch of 16 frames against one model), ``fishtrack_torch`` twin, vs
  ``cv2.BFMatcher.knnMatch(k=2)`` per frame;
* k-d trees, the thesis's search (§3.3): scipy's ``cKDTree`` (exact, k = 2) vs
  ``cv2.FlannBasedMatcher`` (randomised k-d trees, 200 checks: Best-Bin-First-like);
* one full recognition step (match → Hough → affine) of ``fishtrack.recognition``.

Run: ``python -m benchmarks.bench_matching``; writes ``benchmarks/results/matching.json``.
"""

from __future__ import annotations

import cv2
import jax
import numpy as np
import skimage.data

from benchmarks._common import time_call, write_result


def _descriptors():
    img = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)
    rot = cv2.getRotationMatrix2D((255.5, 255.5), 20.0, 0.9)
    img2 = cv2.warpAffine(img, rot, (512, 512))
    sift = cv2.SIFT_create(nfeatures=1024)
    ka, da = sift.detectAndCompute(img, None)
    kb, db = sift.detectAndCompute(img2, None)
    da = (da / np.linalg.norm(da, axis=1, keepdims=True)).astype(np.float32)
    db = (db / np.linalg.norm(db, axis=1, keepdims=True)).astype(np.float32)
    return img, img2, da[:256], db


def main() -> None:
    import torch

    from scipy.spatial import cKDTree

    from fishtrack.recognition import Recogniser
    from fishtrack.sift_tracker import _slice, opencv_sift
    from fishtrack_jax.matching import match_descriptors as match_jax
    from fishtrack_torch.matching import match_descriptors as match_torch

    img, img2, model, frame = _descriptors()
    ka, kb = len(model), len(frame)
    va, vb = np.ones(ka, bool), np.ones(kb, bool)
    batch = np.broadcast_to(frame, (16, kb, 128)).copy()
    vbatch = np.ones((16, kb), bool)
    results: dict[str, dict] = {}

    bf = cv2.BFMatcher(cv2.NORM_L2)
    results["opencv_bf_knn_1"] = time_call(lambda: bf.knnMatch(model, frame, k=2), repeats=10)
    results["jax_exhaustive_1"] = time_call(lambda: match_jax(model, va, frame, vb), repeats=10,
                                            block=jax.block_until_ready)
    results["jax_exhaustive_16"] = time_call(lambda: match_jax(model, va, batch, vbatch), repeats=5,
                                             block=jax.block_until_ready)
    tm, tva, tf, tvb = map(torch.from_numpy, (model, va, frame, vb))
    tb, tvbb = torch.from_numpy(batch), torch.from_numpy(vbatch)
    results["torch_exhaustive_1"] = time_call(lambda: match_torch(tm, tva, tf, tvb), repeats=10)
    results["torch_exhaustive_16"] = time_call(lambda: match_torch(tm, tva, tb, tvbb), repeats=5)
    flann = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=200))
    results["opencv_flann_200"] = time_call(lambda: flann.knnMatch(model, frame, k=2), repeats=5)
    results["scipy_ckdtree_exact"] = time_call(lambda: cKDTree(frame).query(model, k=2), repeats=5)

    # One recognition step (match -> Hough -> affine) on the same pair, JAX and torch.
    kps = opencv_sift(np.stack([img, img2]).astype(np.float32) / 255.0, 1024)
    steps = {}
    for backend in ("jax", "torch"):
        r = Recogniser(backend)
        r.init(_slice(kps, 0), (0, 0, 512, 512))
        f1 = _slice(kps, 1)
        steps[backend] = time_call(lambda: r.recognise(r.model, f1), repeats=5)
    results["recognise_step_jax"] = steps["jax"]
    results["recognise_step_torch"] = steps["torch"]

    bf1 = results["opencv_bf_knn_1"]["median_s"]
    ratios = {
        "jax_1_vs_opencv_bf": results["jax_exhaustive_1"]["median_s"] / bf1,
        "jax_16_per_frame_vs_opencv_bf": results["jax_exhaustive_16"]["median_s"] / 16 / bf1,
        "torch_1_vs_opencv_bf": results["torch_exhaustive_1"]["median_s"] / bf1,
        "torch_16_per_frame_vs_opencv_bf": results["torch_exhaustive_16"]["median_s"] / 16 / bf1,
        "ckdtree_vs_opencv_flann": results["scipy_ckdtree_exact"]["median_s"] / results["opencv_flann_200"]["median_s"],
    }
    payload = {
        "input": {"model_descriptors": ka, "frame_descriptors": kb, "dim": 128,
                  "source": "OpenCV SIFT on skimage astronaut 512x512, rotated 20 deg, scale 0.9"},
        "torch_num_threads": torch.get_num_threads(),
        "note": ("shared 2-core CPU under load from other jobs; torch's intra-op threads "
                 "suffer most from oversubscription (1 thread was ~10x faster than 2 here)"),
        "timings": results,
        "ratios_time_vs_peer": ratios,
    }
    write_result("matching", payload)
    for k, v in results.items():
        print(f"{k:28s} {v['median_s'] * 1e3:9.2f} ms")
    for k, v in ratios.items():
        print(f"{k:34s} {v:7.2f}x")


if __name__ == "__main__":
    main()
