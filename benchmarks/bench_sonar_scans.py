"""Sonar scan processing throughput: scans per second, batched, JAX and torch, against the same
chain in OpenCV (threshold, medianBlur, morphologyEx open, connectedComponentsWithStats) on the
same input in the same run.

Input: synthetic Micron sweeps (``fishtrack.sonar.synth.SonarScene``, thesis settings: 90°,
0.9° steps, 200 bins of 2.5 cm) resampled onto the processing grid of
``SonarProcessingConfig`` (0.3° × 1 cm, 304 × 208 pixels per scan).

Run: ``python -m benchmarks.bench_sonar_scans`` → ``benchmarks/results/sonar_scans.json``.
"""

from __future__ import annotations

import os

import numpy as np

from benchmarks._common import time_call, write_result
from fishtrack.core.config import SonarProcessingConfig
from fishtrack.bench.inputs import opencv_sonar_chain, sonar_batch

BATCH = 16
#: Interleaved timing rounds of JAX, torch and OpenCV.
ROUNDS = 3


def make_batch(cfg: SonarProcessingConfig):
    """BATCH synthetic sweeps on cfg's processing grid (the installed suite's input)."""
    return sonar_batch(BATCH, cfg)


#: The same §4.3.2 chain per scan with OpenCV (one home: the installed benchmark suite).
opencv_chain = opencv_sonar_chain


def stage_times(batch, cfg: SonarProcessingConfig, labelling: str, repeats: int = 5) -> dict:
    """Median seconds per stage of the JAX chain on the batch (each stage jitted alone, its
    input computed beforehand), so the next bottleneck is visible."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from fishtrack_jax import sonar as SJ

    blk = jax.block_until_ready
    x0 = jnp.asarray(np.where(batch.valid, batch.polar, 0), jnp.float32)
    valid = jnp.asarray(batch.valid)
    dr = jnp.asarray(batch.bin_spacing_m, jnp.float32)
    thr = jax.jit(lambda x: SJ.modified_median3x3(SJ.special_threshold(
        x, dr, far_cut_m=cfg.effective_far_cut_m(), near_cut_m=cfg.near_cut_m, intensity_floor=cfg.intensity_floor)))
    filt = blk(thr(x0))
    opened = blk(SJ.open_disk(filt, cfg.opening_radius_px))
    grp = lambda: SJ.group_regions(opened, valid, fraction=cfg.region_fraction, max_regions=cfg.max_regions,
                                   weights=filt, labelling=labelling)
    regions = blk(grp())
    ident = lambda: SJ.identify_target(regions, batch.bin_spacing_m, batch.bearing0_rad, batch.bearing_step_rad,
                                       min_region_px=cfg.min_region_px)
    lab = lambda: SJ.label_regions(opened >= cfg.region_fraction * jnp.max(opened, axis=(1, 2))[:, None, None],
                                   method=labelling)
    full_cfg = dataclasses.replace(cfg, labelling=labelling)
    out = {}
    for name, fn in (("threshold+median", lambda: thr(x0)), ("opening", lambda: SJ.open_disk(filt, cfg.opening_radius_px)),
                     ("labelling (inside grouping)", lab), ("grouping (labels + statistics)", grp),
                     ("identification", ident),
                     ("whole chain", lambda: SJ.process_scans(batch.polar, batch.valid, batch.bin_spacing_m,
                                                              batch.bearing0_rad, batch.bearing_step_rad, full_cfg))):
        out[name] = time_call(fn, repeats=repeats, warmup=1, block=blk)["median_s"]
    return out


def torch_stage_times(batch, cfg: SonarProcessingConfig, repeats: int = 5) -> dict:
    """Median seconds per stage of the torch chain (CPU: host labelling), as for JAX."""
    import torch

    from fishtrack_torch import sonar as ST

    tp, tv = torch.from_numpy(batch.polar)[:, None], torch.from_numpy(batch.valid)[:, None]
    thr = lambda: ST.modified_median3x3(ST.special_threshold(  # noqa: E731
        torch.where(tv, tp, 0.0), batch.bin_spacing_m, far_cut_m=cfg.effective_far_cut_m(),
        near_cut_m=cfg.near_cut_m, intensity_floor=cfg.intensity_floor))
    filt = thr()
    opened = ST.open_disk(filt, cfg.opening_radius_px)
    out = {}
    for name, fn in (("threshold+median", thr), ("opening", lambda: ST.open_disk(filt, cfg.opening_radius_px)),
                     ("grouping (labels + statistics)",
                      lambda: ST.group_regions(opened, tv, fraction=cfg.region_fraction, max_regions=cfg.max_regions,
                                               weights=filt, labelling=cfg.labelling))):
        out[name] = time_call(fn, repeats=repeats, warmup=1)["median_s"]
    return out


def main() -> None:
    import jax
    import torch

    from fishtrack_jax import sonar as SJ
    from fishtrack_torch import sonar as ST

    import dataclasses

    # The thesis chain: the same threshold, median, disk and grouping as the OpenCV chain.
    cfg = SonarProcessingConfig.thesis()
    batch = make_batch(cfg)
    B, H, W = batch.polar.shape
    args = (batch.polar, batch.valid, batch.bin_spacing_m, batch.bearing0_rad, batch.bearing_step_rad, cfg)
    prop_cfg = dataclasses.replace(cfg, labelling="propagate")
    args_prop = args[:-1] + (prop_cfg,)

    # On this CPU "auto" labelling is scipy's scan-line labelling on the host. JAX, torch and
    # OpenCV are timed in interleaved rounds (a shared machine's load drifts between them);
    # each figure is the median over all rounds' repeats.
    tp, tv = torch.from_numpy(batch.polar)[:, None], torch.from_numpy(batch.valid)[:, None]
    runs = {"jax": (lambda: SJ.process_scans(*args), jax.block_until_ready),
            "torch": (lambda: ST.process_scans(tp, tv, *args[2:]), None),
            "opencv": (lambda: opencv_chain(batch, cfg), None)}
    samples: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(ROUNDS):
        for k, (fn, blk) in runs.items():
            t = time_call(fn, repeats=5, warmup=1, block=blk)
            samples[k].append(t["median_s"])
    jx, th, cv = ({"median_s": float(np.median(samples[k])), "min_s": float(np.min(samples[k])),
                   "round_medians_s": samples[k], "rounds": ROUNDS, "repeats_per_round": 5}
                  for k in ("jax", "torch", "opencv"))
    jp = time_call(lambda: SJ.process_scans(*args_prop), repeats=3, warmup=1, block=jax.block_until_ready)
    stages = {m: stage_times(batch, cfg, m, repeats=3) for m in ("host", "propagate")}
    torch_stages = torch_stage_times(batch, cfg, repeats=3)

    # The three chains agree on the target where they find one (sanity, not timing).
    tj = SJ.process_scans(*args).target
    tprop = SJ.process_scans(*args_prop)
    # Integer fields (labels, areas, boxes, validity) identical; float statistics to 1e-5 (the
    # host sums in float64, the propagation in float32: the tests' rule).
    same_regions = all(np.array_equal(np.asarray(a), np.asarray(b)) if np.asarray(a).dtype.kind in "ib"
                       else np.allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
                       for a, b in zip(SJ.process_scans(*args).regions, tprop.regions))
    ref = opencv_chain(batch, cfg)
    agree = [abs(float(tj.range_m[k]) - r) < 0.02 for k, (r, _) in enumerate(ref) if np.isfinite(r) and bool(tj.valid[k])]

    def rate(t):
        return B / t["median_s"]

    payload = {
        "input": {"scans": B, "bearings": H, "bins": W, "pixel": "0.3 deg x 1 cm", "source": "SonarScene synthetic sweeps"},
        "jax": {**jx, "scans_per_s": rate(jx), "labelling": "host (scipy.ndimage.label)"},
        "jax_propagate": {**jp, "scans_per_s": rate(jp), "labelling": "fixed-shape propagation"},
        "jax_stage_s": stages,
        "torch_stage_s": torch_stages,
        "load_average_1_5_15": list(os.getloadavg()),
        "measured_under_load": (f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (a shared machine): "
                                "compare the ratios within this run only"
                                if os.getloadavg()[0] > (os.cpu_count() or 1) else "no"),
        "host_and_propagated_regions_equal": same_regions,
        "torch": {**th, "scans_per_s": rate(th), "threads": torch.get_num_threads()},
        "opencv": {**cv, "scans_per_s": rate(cv)},
        "ratio_jax_over_opencv": rate(jx) / rate(cv),
        "ratio_jax_propagate_over_opencv": rate(jp) / rate(cv),
        "ratio_torch_over_opencv": rate(th) / rate(cv),
        "targets_agree_with_opencv": f"{sum(agree)}/{len(agree)}",
        "note": "OpenCV chain: same threshold, modified median (max(x, medianBlur)), disk opening, "
                "80 % grouping, 8-connected connectedComponentsWithStats, largest region; ours adds the "
                "echo rules and region statistics for the top-16 regions.",
    }
    write_result("sonar_scans", payload)
    for k in ("jax", "jax_propagate", "torch", "opencv"):
        print(f"{k:14s} {payload[k]['scans_per_s']:8.1f} scans/s")
    for m, st in stages.items():
        print(f"JAX stages, {m} labelling: " + ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in st.items()))
    print("torch stages: " + ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in torch_stages.items()))
    print(f"JAX / OpenCV {payload['ratio_jax_over_opencv']:.2f}x, torch / OpenCV {payload['ratio_torch_over_opencv']:.3f}x, "
          f"load average {payload['load_average_1_5_15']}")


if __name__ == "__main__":
    main()
