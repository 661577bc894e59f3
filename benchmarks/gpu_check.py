"""One prepared accelerator check: correctness against the CPU, then batched timings.

For a session that is lent a GPU (see the README): run it once, inside the device budget,

    python -m benchmarks.gpu_check --out benchmarks/results

It runs each batched path on the default JAX device (the accelerator) and on the CPU, checks
that both give the same answer, times both in the same run, and writes
``gpu_check_<device>.json``. On a machine with no accelerator the two devices are both the
CPU and the script still runs (useful to check the script itself).

Paths: the Gabor feature path (640×480, batch 64, tuned bank), SIFT detect + describe
(640×480, batch 16), the EKF + RTS smoother over one hour of measurements. On this project's
2-core CPU it takes about 1.5 minutes; on a GPU most of that is the CPU half.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import time

import numpy as np


def _timed(fn, repeats: int = 3):
    import jax

    out = fn()
    jax.block_until_ready(out)  # warm-up, compile
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        samples.append(time.perf_counter() - t0)
    return out, float(np.median(samples))


def _on(device, fn):
    import jax

    with jax.default_device(device):
        return _timed(fn)


def _frames(n: int, size=(640, 480)) -> np.ndarray:
    import tempfile

    from fishtrack.dive import open_dive
    from fishtrack.synth import make_dive

    with tempfile.TemporaryDirectory() as tmp:
        dive = open_dive(make_dive(pathlib.Path(tmp) / "d", seconds=n / 20.0 + 0.1, seed=0,
                                   size=size, sonar=False))
        batch = next(iter(dive.frames(n)))
        return batch.frames.copy()


def main() -> int:
    import jax
    import jax.numpy as jnp

    from benchmarks._common import machine_info

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/results"))
    args = ap.parse_args()
    accel = jax.devices()[0]
    cpu = jax.devices("cpu")[0]
    report: dict = {"device": str(accel), "device_kind": getattr(accel, "device_kind", ""),
                    "machine": machine_info(), "checks": {}, "timings_s": {}}

    from fishtrack.core.config.features import FeatureConfig
    from fishtrack_jax import features

    frames = _frames(64)
    cfg = FeatureConfig.tuned()
    fa, ta = _on(accel, lambda: features.extract_features(jax.device_put(frames, accel), cfg))
    fc, tc = _on(cpu, lambda: features.extract_features(jax.device_put(frames, cpu), cfg))
    agree = np.asarray(fa.valid) == np.asarray(fc.valid)
    pos = np.abs(np.asarray(fa.position_xy) - np.asarray(fc.position_xy))[np.asarray(fc.valid)]
    report["checks"]["features_valid_agree"] = float(agree.mean())
    report["checks"]["features_max_pos_diff_px"] = float(pos.max()) if pos.size else 0.0
    report["timings_s"]["features_640x480_b64"] = {"accel": ta, "cpu": tc,
                                                  "accel_fps": 64 / ta, "cpu_fps": 64 / tc}

    from fishtrack_jax import sift

    gray = (frames[:16].astype(np.float32) @ np.array([0.30, 0.59, 0.11], np.float32)) / 255.0
    ka, ta = _on(accel, lambda: sift.detect_and_compute(jax.device_put(gray, accel)))
    kc, tc = _on(cpu, lambda: sift.detect_and_compute(jax.device_put(gray, cpu)))
    report["checks"]["sift_count_accel"] = int(np.asarray(ka.valid).sum())
    report["checks"]["sift_count_cpu"] = int(np.asarray(kc.valid).sum())
    report["timings_s"]["sift_640x480_b16"] = {"accel": ta, "cpu": tc,
                                              "accel_fps": 16 / ta, "cpu_fps": 16 / tc}

    from fishtrack_jax.estimation import build_stream, make_geometry, run_ekf, simulate_dive

    d = simulate_dive(3600.0, seed=0)
    geometry = make_geometry(d.focal_px, d.cx, d.cy)
    stream = build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                          d.sonar_bearing, mono_range=d.mono_range,
                          mono_range_var=d.mono_range_var_pixel)

    def ekf():
        est, _, _ = run_ekf(stream, geometry, n_frames=int(d.video_times.size), smooth=True)
        return est.range_m

    ra, ta = _on(accel, ekf)
    rc, tc = _on(cpu, ekf)
    report["checks"]["ekf_max_range_diff_m"] = float(jnp.nanmax(jnp.abs(jnp.asarray(ra) - jnp.asarray(rc))))
    report["timings_s"]["ekf_rts_1h"] = {"accel": ta, "cpu": tc}

    name = re.sub(r"[^A-Za-z0-9]+", "_", report["device_kind"] or str(accel)).strip("_").lower()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"gpu_check_{name}.json"
    path.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(json.dumps({k: report[k] for k in ("device", "checks", "timings_s")}, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
