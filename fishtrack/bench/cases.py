"""The benchmark cases: each times fishtrack's backends beside the peers on the same input.

Every case reaches the backends only through :func:`fishtrack.backends.get` (numpy in, numpy
out: the figure a user of the library sees, host↔device copies included) and checks our
output against the peer's before it trusts a timing. Peers are imported lazily; an absent
one is recorded as skipped with the reason.
"""

from __future__ import annotations

import importlib.util
from typing import Any, Callable

import cv2
import numpy as np

from fishtrack import backends

from . import inputs
from .recorder import Recorder

#: A device to run our backends on: (name written in the result, per-backend get() options).
Device = tuple[str, dict[str, dict[str, Any]]]


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def devices_for(device: str) -> list[Device]:
    """The devices ``--device cpu|gpu|all`` means on this machine (``gpu`` without one: an error)."""
    cpu: Device = ("cpu", {"jax": {"device": "cpu"}, "torch": {"device": "cpu"}})
    if device == "cpu":
        return [cpu]
    from .machine import accelerators

    acc = accelerators()
    jax_gpu = any(a["library"] == "jax" for a in acc)
    torch_gpu = any(a["library"] == "torch" for a in acc)
    if not acc:
        if device == "gpu":
            raise RuntimeError("--device gpu: neither JAX nor torch sees an accelerator on this machine")
        return [cpu]
    gpu: Device = ("gpu", {**({"jax": {"device": "gpu"}} if jax_gpu else {}),
                           **({"torch": {"device": "cuda"}} if torch_gpu else {})})
    return [gpu] if device == "gpu" else [cpu, gpu]


def _backends(rec: Recorder, bench: str, device: Device):
    """(name, backend object) for every backend usable on ``device``; the rest are skipped."""
    dev_name, options = device
    out = []
    for name in backends.BACKENDS:
        if name not in options:
            rec.skip(bench, f"fishtrack-{name}", f"no {dev_name} device for the {name} backend")
            continue
        try:
            out.append((name, backends.get(name, **options[name])))
        except ImportError as exc:
            rec.skip(bench, f"fishtrack-{name}", str(exc))
    return out


#: Benchmarks whose JAX programs are the slowest to compile: under ``--quick`` (a smoke test)
#: ours runs on one backend only, the first of this order that loads — torch, which compiles
#: nothing — and the others are recorded as skipped. CPU seconds of XLA compile at 128×96,
#: batch 1, level 0 on the 2-core CPU: the SIFT detector ≈ 5 (as at 64×48: it hardly depends
#: on the size), the feature path ≈ 4.4 (the Gabor bank in it is timed by ``gabor``), the
#: tracker's matching and pose programs ≈ 3 (matching is timed by ``matching``); the JAX
#: backend is still smoke-tested by ``gabor``, ``matching`` and ``sonar``, and runs all six
#: where torch is not installed. docs/batch.md "fishtrack bench --quick".
QUICK_ONE_BACKEND: dict[str, tuple[str, ...]] = {"features": ("torch", "jax"), "sift": ("torch", "jax"),
                                                 "tracker": ("torch", "jax")}


def _backends_for(rec: Recorder, bench: str, device: Device):
    """``_backends``, cut to one backend for ``QUICK_ONE_BACKEND``'s benchmarks under --quick."""
    found = _backends(rec, bench, device)
    order = QUICK_ONE_BACKEND.get(bench)
    if not rec.settings.quick or order is None or len(found) < 2:
        return found
    keep = min(found, key=lambda nb: order.index(nb[0]) if nb[0] in order else len(order))
    for name, _ in found:
        if name != keep[0]:
            rec.skip(bench, f"fishtrack-{name}", f"--quick: its compile-heavy programs are left out "
                     f"of the smoke test (fishtrack-{keep[0]} runs); run without --quick to time it")
    return [keep]


def _sizes_batches(rec: Recorder):
    for size in rec.settings.sizes:
        for batch in rec.settings.batches:
            yield size, batch


def _max_err(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b))) if a.size else 0.0


# --------------------------------------------------------------------------------------------


def gabor(rec: Recorder, devices: list[Device]) -> None:
    """Gabor bank (8 orientations, 31x31, max-combined, normalised) vs cv2.filter2D per kernel."""
    from fishtrack.core.config.features import GaborConfig

    cfg = GaborConfig(n_orientations=8)
    for size, batch in _sizes_batches(rec):
        x = inputs.gray_frames(size, batch)
        ref: np.ndarray | None = None
        for dev in devices:
            for name, be in _backends(rec, "gabor", dev):
                kernels = be.gabor_bank(cfg)
                if ref is None:
                    ref = _opencv_gabor(x, kernels, cfg.polarity)
                    rec.measure("gabor", "opencv", "peer", "cpu", size, batch,
                                lambda: _opencv_gabor(x, kernels, cfg.polarity), items=batch * len(kernels),
                                unit="frames×filters/s", note="cv2.filter2D per frame and kernel, max, min-max")
                rec.measure("gabor", f"fishtrack-{name}", "ours", dev[0], size, batch,
                            lambda be=be: be.gabor_response(x, cfg), items=batch * len(kernels),
                            unit="frames×filters/s",
                            check=lambda out, ref=ref: {"max_abs_err_vs_opencv": _max_err(out[0], ref)})


def _opencv_gabor(x: np.ndarray, kernels: np.ndarray, polarity: int) -> np.ndarray:
    """The bank's max response per pixel, min–max normalised (what ``gabor_response`` returns)."""
    out = np.empty_like(x)
    for i, f in enumerate(1.0 - x if polarity < 0 else x):
        r = np.max([cv2.filter2D(f, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT_101) for k in kernels], axis=0)
        lo, hi = float(r.min()), float(r.max())
        out[i] = (r - lo) / max(hi - lo, 1e-12)
    return out


def sift(rec: Recorder, devices: list[Device]) -> None:
    """SIFT detect + describe (OpenCV-matched settings, K=2048) vs cv2.SIFT and kornia SIFTFeature."""
    from fishtrack.core.config.sift import SiftConfig

    cfg = SiftConfig.opencv_matched()
    cap = 2048
    for size, batch in _sizes_batches(rec):
        x = inputs.gray_frames(size, batch)
        x8 = (x * 255.0 + 0.5).astype(np.uint8)
        detector = cv2.SIFT_create(nfeatures=cap)
        n_cv = [len(detector.detect(f, None)) for f in x8]  # the peer's count, for our check
        rec.measure("sift", "opencv", "peer", "cpu", size, batch,
                    lambda: [detector.detectAndCompute(f, None) for f in x8], items=batch, unit="frames/s",
                    check=lambda out: {"keypoints_per_frame": float(np.mean([len(k) for k, _ in out]))})
        if not rec.settings.quick and batch == 1 and _has("kornia") and _has("torch"):
            from .kornia_peer import sift_feature

            rec.measure("sift", "kornia", "peer", "cpu", size, batch, sift_feature(x[:1], cap), items=1,
                        unit="frames/s", repeats=1, note="kornia.feature.SIFTFeature, batch 1")
        for dev in devices:
            for name, be in _backends_for(rec, "sift", dev):
                def kp_check(kp):
                    n_ours = float(np.asarray(kp.valid).sum(1).mean())
                    return {"keypoints_per_frame": n_ours,
                            "keypoints_ratio_vs_opencv": n_ours / max(float(np.mean(n_cv)), 1.0)}

                rec.measure("sift", f"fishtrack-{name}", "ours", dev[0], size, batch,
                            lambda be=be: be.detect_and_compute(x, cfg, cap), items=batch, unit="frames/s",
                            check=kp_check)


def matching(rec: Recorder, devices: list[Device]) -> None:
    """Exhaustive descriptor matching with the ratio test vs cv2.BFMatcher.knnMatch(k=2)."""
    rng = np.random.default_rng(0)
    n_model, n_frame = (64, 256) if rec.settings.quick else (256, 1024)
    for batch in rec.settings.batches:
        size = (n_model, n_frame)  # "size" here: model × frame descriptors
        model = rng.standard_normal((n_model, 128)).astype(np.float32)
        model /= np.linalg.norm(model, axis=1, keepdims=True)
        frames = rng.standard_normal((batch, n_frame, 128)).astype(np.float32)
        frames[:, :n_model] = model + 0.05 * rng.standard_normal((batch, n_model, 128)).astype(np.float32)
        frames /= np.linalg.norm(frames, axis=2, keepdims=True)
        bf = cv2.BFMatcher(cv2.NORM_L2)

        def run_cv():
            out = []
            for f in frames:
                out.append([m[0].trainIdx if m[0].distance < 0.8 * m[1].distance else -1
                            for m in bf.knnMatch(model, f, k=2)])
            return np.array(out)

        ref = run_cv()
        rec.measure("matching", "opencv", "peer", "cpu", size, batch, run_cv, items=batch, unit="frames/s",
                    note=f"{n_model} model x {n_frame} frame descriptors per frame")
        va = np.ones((batch, n_model), bool)
        vb = np.ones((batch, n_frame), bool)
        ma = np.broadcast_to(model, (batch, n_model, 128)).copy()
        for dev in devices:
            for name, be in _backends(rec, "matching", dev):
                def agreement(m, ref=ref):
                    idx = np.where(np.asarray(m.valid), np.asarray(m.index), -1)
                    return {"agreement_with_opencv": float(np.mean(idx == ref))}

                rec.measure("matching", f"fishtrack-{name}", "ours", dev[0], size, batch,
                            lambda be=be: be.match_descriptors(ma, va, frames, vb, 0.8), items=batch,
                            unit="frames/s", check=agreement)


def sonar(rec: Recorder, devices: list[Device]) -> None:
    """Sonar scan chain (threshold, median, opening, regions, target) vs the same chain in OpenCV."""
    from fishtrack.core.config import SonarProcessingConfig

    # The thesis's chain: the one OpenCV's functions compose into with the same targets (the
    # default adds per-scan relative thresholds and a background model over sweeps).
    cfg = SonarProcessingConfig.thesis()
    for batch in rec.settings.batches:
        b = min(batch, 4) if rec.settings.quick else batch
        sb = inputs.sonar_batch(b, cfg)
        size = (int(sb.polar.shape[2]), int(sb.polar.shape[1]))
        ref = inputs.opencv_sonar_chain(sb, cfg)
        rec.measure("sonar", "opencv", "peer", "cpu", size, b, lambda: inputs.opencv_sonar_chain(sb, cfg),
                    items=b, unit="scans/s", note="threshold, max(x, medianBlur), morphologyEx open, "
                                                  "connectedComponentsWithStats")
        args = (sb.polar, sb.valid, sb.bin_spacing_m, sb.bearing0_rad, sb.bearing_step_rad, cfg)
        for dev in devices:
            for name, be in _backends(rec, "sonar", dev):
                def agreement(out, ref=ref):
                    t = out.target
                    agree = [abs(float(t.range_m[k]) - r) < 0.02 for k, (r, _) in enumerate(ref)
                             if np.isfinite(r) and bool(t.valid[k])]
                    return {"targets_agree_with_opencv": float(np.mean(agree)) if agree else float("nan"),
                            "targets_compared": len(agree)}

                rec.measure("sonar", f"fishtrack-{name}", "ours", dev[0], size, b,
                            lambda be=be: be.process_scans(*args), items=b, unit="scans/s", check=agreement)


def features(rec: Recorder, devices: list[Device]) -> None:
    """The whole Gabor feature path (tuned 4-filter bank) vs OpenCV's front half of it."""
    from fishtrack.core.config.features import FeatureConfig

    cfg = FeatureConfig.tuned()
    for size, batch in _sizes_batches(rec):
        x = inputs.rgb_frames(size, batch)
        kernels = None
        for dev in devices:
            for name, be in _backends_for(rec, "features", dev):
                if kernels is None:
                    kernels = be.gabor_bank(cfg.gabor)
                    rec.measure("features", "opencv", "peer", "cpu", size, batch,
                                lambda: inputs.opencv_features_front_half(x, kernels, cfg.projection.threshold), items=batch,
                                unit="frames/s", note="OpenCV front half only: gray, stretch, equalise, "
                                                      "filter bank, threshold, Canny (no projection or lines)")
                rec.measure("features", f"fishtrack-{name}", "ours", dev[0], size, batch,
                            lambda be=be: be.extract_features(x, cfg), items=batch, unit="frames/s")


def tracker(rec: Recorder, devices: list[Device]) -> None:
    """SIFT tracker (init + every update) on a synthetic clip vs cv2.TrackerMIL on the same frames."""
    from fishtrack import SiftTracker
    from fishtrack.core.config import TrackerConfig
    from fishtrack.synth import tracking_sequence

    quick = rec.settings.quick
    # --quick: 6 frames and each shape compiled when first met (seconds); else 2 s at 30 Hz
    # with every shape compiled in init (the first call's time holds the compiles).
    seconds = 0.2 if quick else 2.0
    config = TrackerConfig(precompile_shapes=not quick)
    for size in rec.settings.sizes:
        size = (max(size[0], 160), max(size[1], 90))  # the presets' smallest frame
        frames, truth = tracking_sequence("seagrass_approach", seed=0, size=size, seconds=seconds)
        rgb = np.stack(list(frames))
        start = int(np.flatnonzero(truth.target_visible)[0])
        rgb, boxes = rgb[start:], truth.target_boxes[start:]
        box = tuple(int(round(v)) for v in boxes[0])
        bgr = [cv2.cvtColor(f, cv2.COLOR_RGB2BGR) for f in rgb]
        n = len(rgb) - 1

        def follow(make, images):
            t = make()
            t.init(images[0], box)
            return [t.update(f) for f in images[1:]]

        def on_target(out):
            hits = [ok and abs(b[0] + b[2] / 2 - (c[0] + c[2] / 2)) <= c[2] / 2
                    and abs(b[1] + b[3] / 2 - (c[1] + c[3] / 2)) <= c[3] / 2
                    for (ok, b), c in zip(out, boxes[1:]) if np.all(np.isfinite(c))]
            return {"centre_inside_rate": float(np.mean(hits)) if hits else float("nan")}

        if hasattr(cv2, "TrackerMIL"):
            rec.measure("tracker", "opencv-MIL", "peer", "cpu", size, 1,
                        lambda: follow(cv2.TrackerMIL.create, bgr), items=n, unit="frames/s",
                        check=on_target, note=f"init + {n} updates, seagrass_approach seed 0")
        for dev in devices:
            if dev[0] != "cpu":
                rec.skip("tracker", "fishtrack-*", f"the tracker runs on the CPU only here, not {dev[0]}")
                continue
            for name, _be in _backends_for(rec, "tracker", dev):
                make = lambda name=name: SiftTracker(backend=name, detector="opencv", tracker_config=config)  # noqa: E731
                rec.measure("tracker", f"fishtrack-{name}", "ours", dev[0], size, 1, lambda make=make: follow(make, rgb),
                            items=n, unit="frames/s", check=on_target,
                            note=f"SiftTracker(detector='opencv'), init + {n} updates; first call: compiles")


#: Benchmark name → case, in the order ``fishtrack bench`` runs them.
CASES: dict[str, Callable[[Recorder, list[Device]], None]] = {
    "gabor": gabor,
    "features": features,
    "sift": sift,
    "matching": matching,
    "sonar": sonar,
    "tracker": tracker,
}
