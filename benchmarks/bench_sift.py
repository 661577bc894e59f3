"""SIFT detect-and-describe time per frame: fishtrack JAX (batch 1 and 16) vs OpenCV and kornia.

Frames: scikit-image photographs (grey) resized to 640×480 and 320×240 with small shifts
so the 16 frames of a batch differ. Peers on the same frames in the same run:
``cv2.SIFT_create().detectAndCompute`` (one frame at a time, uint8, its defaults) and
``kornia.feature.SIFTFeature(num_features=2048)`` (batch 1, CPU). fishtrack's JAX SIFT runs
with ``SiftConfig.opencv_matched()`` (OpenCV's thresholds) and K = 2048. If the torch twin
``fishtrack_torch.sift.detect_and_compute`` is importable it is timed too.

On a CPU the process gets ``--cpu-devices`` JAX CPU devices (default: one per core), and the
batch of 16 is timed twice: on one device (``jax_b16``) and split over all of them with
``fishtrack_jax.sharding.shard_frames`` (``jax_b16_split``). OpenCV uses every core too.

Run: ``python -m benchmarks.bench_sift`` → ``benchmarks/results/sift.json``; with
``--label NAME`` the run is added under ``sittings_by_label[NAME]`` and the file's other
entries stay.
Target (issue 3): JAX per-frame time in batches of 16 ≤ 1.5 × OpenCV's one-frame time.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from benchmarks._common import machine_info, time_call, write_result

SIZES = {"640x480": (480, 640), "320x240": (240, 320)}
K = 2048


def _cpu(fn, n: int, repeats: int, block=None) -> float:
    """Process CPU seconds (all threads) per call, after one warm call: robust to the load
    of other users of a shared machine, unlike wall time."""
    out = fn()
    if block is not None:
        block(out)
    t0 = time.process_time()
    for _ in range(repeats):
        out = fn()
        if block is not None:
            block(out)
    return (time.process_time() - t0) / repeats / n


def make_frames(hw: tuple[int, int], n: int) -> np.ndarray:
    """n distinct uint8 grey frames of size hw from scikit-image photographs."""
    import skimage.data

    names = ["astronaut", "coffee", "chelsea", "camera", "brick", "rocket", "coins", "moon"]
    out = []
    h, w = hw
    for i in range(n):
        img = getattr(skimage.data, names[i % len(names)])()
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
        img = cv2.resize(img, (w + 16, h + 16), interpolation=cv2.INTER_AREA)
        dy, dx = (i // len(names)) * 3 % 16, (i // len(names)) * 5 % 16
        out.append(np.ascontiguousarray(img[dy:dy + h, dx:dx + w]))
    return np.stack(out)


def bench_opencv(frames: np.ndarray, repeats: int) -> dict:
    sift = cv2.SIFT_create()
    counts = [len(sift.detectAndCompute(f, None)[0]) for f in frames]
    run = lambda: [sift.detectAndCompute(f, None) for f in frames]  # noqa: E731
    t = time_call(run, repeats=repeats)
    return {"per_frame_s": t["median_s"] / len(frames), "keypoints_mean": float(np.mean(counts)),
            "cpu_per_frame_s": _cpu(run, len(frames), 1), **t}


def bench_jax(frames: np.ndarray, batch: int, repeats: int, split: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    from fishtrack.core.config import SiftConfig
    from fishtrack_jax.sharding import shard_frames
    from fishtrack_jax.sift import detect_and_compute

    cfg = SiftConfig.opencv_matched()
    x = jnp.asarray(frames[:batch].astype(np.float32) / 255.0)
    if split:
        x = shard_frames(x)
    t0 = time.perf_counter()
    kp = jax.block_until_ready(detect_and_compute(x, cfg, K))
    first = time.perf_counter() - t0
    t = time_call(lambda: detect_and_compute(x, cfg, K), repeats=repeats,
                  block=jax.block_until_ready)
    cpu = _cpu(lambda: detect_and_compute(x, cfg, K), batch, 1, jax.block_until_ready)
    return {"batch": batch, "devices": len(x.sharding.device_set),
            "per_frame_s": t["median_s"] / batch, "first_call_s": first,
            "cpu_per_frame_s": cpu,
            "keypoints_mean": float(np.asarray(kp.valid).sum(1).mean()), **t}


def bench_kornia(frames: np.ndarray, repeats: int) -> dict | None:
    try:
        import kornia.feature as KF
        import torch
    except ImportError:
        return None
    feat = KF.SIFTFeature(num_features=K)
    x = torch.from_numpy(frames[:1].astype(np.float32) / 255.0)[:, None]
    with torch.inference_mode():
        t = time_call(lambda: feat(x), repeats=repeats, warmup=1)
        cpu = _cpu(lambda: feat(x), 1, 1)
    return {"batch": 1, "per_frame_s": t["median_s"], "cpu_per_frame_s": cpu, **t}


def bench_torch_twin(frames: np.ndarray, batch: int, repeats: int) -> dict | None:
    try:
        import torch

        from fishtrack_torch.sift import detect_and_compute as tdc
    except Exception:  # noqa: BLE001 - the twin is optional
        return None
    x = torch.from_numpy(frames[:batch].astype(np.float32) / 255.0)[:, None]
    with torch.inference_mode():
        t = time_call(lambda: tdc(x, max_keypoints=K), repeats=repeats, warmup=1)
        cpu = _cpu(lambda: tdc(x, max_keypoints=K), batch, 1)
    return {"batch": batch, "per_frame_s": t["median_s"] / batch, "cpu_per_frame_s": cpu, **t}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", nargs="*", default=list(SIZES))
    ap.add_argument("--no-kornia", action="store_true")
    ap.add_argument("--no-torch", action="store_true", help="skip the torch twin")
    ap.add_argument("--label", default="",
                    help="keep the file's other entries: this run goes under "
                         "sittings_by_label[LABEL] of sift.json")
    ap.add_argument("--cpu-devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to split the batch of 16 over (jax_b16_split)")
    args = ap.parse_args(argv)
    import jax

    # Must precede JAX's first use in this process (the backend reads it once); when JAX
    # already runs here, the batch is split over the devices it has.
    try:
        jax.config.update("jax_num_cpu_devices", max(1, args.cpu_devices))
    except RuntimeError as err:
        print(f"--cpu-devices ignored ({err})", flush=True)
    split = len(jax.local_devices()) > 1 and 16 % len(jax.local_devices()) == 0
    results = {}
    for name in args.sizes:
        frames = make_frames(SIZES[name], 16)
        r: dict = {"opencv": bench_opencv(frames, args.repeats)}
        r["jax_b1"] = bench_jax(frames, 1, args.repeats)
        r["jax_b16"] = bench_jax(frames, 16, max(1, args.repeats - 1))
        if split:
            r["jax_b16_split"] = bench_jax(frames, 16, max(1, args.repeats - 1), split=True)
        if not args.no_kornia:
            r["kornia_b1"] = bench_kornia(frames, max(1, args.repeats - 1))
        for b in (() if args.no_torch else (1, 16)):
            tw = bench_torch_twin(frames, b, max(1, args.repeats - 1))
            if tw is not None:
                r[f"torch_b{b}"] = tw
        cv = r["opencv"]["per_frame_s"]
        r["ratios_vs_opencv_frame"] = {
            k: v["per_frame_s"] / cv for k, v in r.items()
            if isinstance(v, dict) and "per_frame_s" in v and k != "opencv"}
        cvc = r["opencv"]["cpu_per_frame_s"]
        r["cpu_ratios_vs_opencv_frame"] = {
            k: v["cpu_per_frame_s"] / cvc for k, v in r.items()
            if isinstance(v, dict) and "cpu_per_frame_s" in v and k != "opencv"}
        ratios = r["ratios_vs_opencv_frame"]
        r["target_jax_b16_within_1.5x_opencv"] = min(
            ratios["jax_b16"], ratios.get("jax_b16_split", np.inf)) <= 1.5
        results[name] = r
        print(name, {k: round(v, 2) for k, v in r["ratios_vs_opencv_frame"].items()},
              f"opencv {cv * 1e3:.1f} ms/frame", "cpu:",
              {k: round(v, 2) for k, v in r["cpu_ratios_vs_opencv_frame"].items()}, flush=True)
    payload = {"benchmark": "sift detect+describe", "max_keypoints": K, "results": results,
               "note": "per_frame_s = median wall time of one call / batch; cpu_per_frame_s = "
                       "process CPU time (all threads) per frame, less sensitive to other "
                       "users of the shared machine; ratios are against OpenCV in the same run; "
                       "jax_b16_split: the batch split over `devices` JAX CPU devices"}
    if args.label:
        import json

        from benchmarks._common import RESULTS

        path = RESULTS / "sift.json"
        doc = json.loads(path.read_text()) if path.exists() else {"benchmark": "sift"}
        doc.setdefault("sittings_by_label", {})[args.label] = {
            "machine": machine_info(), "load_average": os.getloadavg(), **payload}
        RESULTS.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {path} (sittings_by_label[{args.label!r}])")
        return payload
    write_result("sift", payload)
    return payload


if __name__ == "__main__":
    main()
