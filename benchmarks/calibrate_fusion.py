"""Calibrate the Gabor video path's fusion preset on many synthetic dives; judge it on others.

``python -m benchmarks.calibrate_fusion [--full] [sizes]`` (issue 12):

1. **Sets.** A calibration set and a disjoint held-out set of synthetic dives
   (``fishtrack.synth.make_dive``): every scenario × seeds × resolutions, each dive's length
   drawn from [``--seconds-min``, ``--seconds-max``] by its seed. Calibration seeds are
   1000 + i, held-out seeds 2000 + i, so the two never share a dive. The sonar contacts are
   those the simulated Micron gives (counted per dive in the output; the issue asks 1–15).
2. **Stage 1 once per dive** (``fishtrack.track(..., estimator="none")``: image positions,
   tail and body-line sizes, sonar contacts), cached under ``--work`` so a rerun only refits.
3. **Pooled likelihood fit.** The white-noise measurement parameters of the video path
   (σ_u², σ_v², the monocular variance scale) maximise the innovation likelihood summed over
   every calibration dive (the EKF of ``fishtrack_jax.estimation``, gate off, the other
   values of ``FusionConfig.video_tracking()``; sonar rows keep each contact's own sds).
4. **Coverage scaling.** The video path's errors are correlated over seconds (a bias of
   the §5.2 position estimate, the tail beat) and include gross failures (seaweed, a second
   fish), so white-noise sds fitted to them are not the sds that cover the truth. One factor
   k multiplies the fitted pixel sds and √(monocular variance scale): the smallest k
   (bisection in log k on [0.1, 20]) at which the pooled 2σ coverage of each ``--targets``
   quantity (default range and bearing, which these sds set) on the calibration set
   (RTS-smoothed, with sonar, gate on, ``fishtrack.evaluate``) is ≥ 95 %. Depth is reported,
   not targeted: a first run that targeted it too ran k to the bound (20, pixel sd 416 px)
   with depth stuck at 94 %, its misses coming from dives where the path is fooled, which
   no white-noise sd covers.
5. **Held-out figures** with the resulting preset: pooled 2σ coverage of range / bearing /
   depth, its spread over dives (min, 10th percentile, median; share of dives inside
   80–100 %), range / bearing / depth RMSE, with and without sonar.

Everything goes to ``benchmarks/results/calibrate_fusion.json`` (``--out``); the preset's
values are what ``FusionConfig.video_tracking()`` holds (copied by hand, with the set sizes
in its docstring). ``--full`` is the issue's size (20 seeds × every scenario × 320×240 and
640×480, 10–60 s); on a shared 2-core machine that is days of rendering, so the defaults are
small and the README says which sizes were run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import time

import numpy as np

from ._common import RESULTS, machine_info

FULL = dict(seeds=20, held_seeds=20, sizes="320x240,640x480", seconds_min=10.0, seconds_max=60.0)


def _spec(scenario: str, seed: int, size: tuple[int, int], smin: float, smax: float) -> dict:
    seconds = float(np.round(np.random.default_rng(seed).uniform(smin, smax), 1))
    return {"scenario": scenario, "seed": int(seed), "size": list(size), "seconds": seconds,
            "name": f"{scenario}_s{seed}_{size[0]}x{size[1]}_{seconds:g}s"}


def _stage1(spec: dict, work: pathlib.Path) -> dict:
    """Render the dive (once) and run stage 1 (once); the cached arrays."""
    import fishtrack
    from fishtrack.synth import make_dive

    folder = work / spec["name"]
    cache = work / (spec["name"] + ".npz")
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        return {k: z[k] for k in z.files}
    if not (folder / "metadata.json").exists():
        make_dive(folder, spec["scenario"], seconds=spec["seconds"], seed=spec["seed"],
                  size=tuple(spec["size"]))
    tr = fishtrack.track(folder, method="gabor", estimator="none", show_progress=False)
    c = tr.contacts
    arrays = {k: np.asarray(v) for k, v in tr.columns.items()}
    arrays.update(c_t=np.array([k.time_s for k in c], float), c_r=np.array([k.range_m for k in c], float),
                  c_b=np.array([k.bearing_rad for k in c], float),
                  c_rsd=np.array([k.range_sd_m for k in c], float),
                  c_bsd=np.array([k.bearing_sd_rad for k in c], float))
    np.savez(cache, **arrays)
    return arrays


class _Contact:
    def __init__(self, t, r, b, rsd, bsd):
        self.time_s, self.range_m, self.bearing_rad, self.range_sd_m, self.bearing_sd_rad = t, r, b, rsd, bsd


def _contacts(a: dict) -> list:
    return [_Contact(*v) for v in zip(a["c_t"], a["c_r"], a["c_b"], a["c_rsd"], a["c_bsd"])]


def _mono(dive, a: dict, config):
    from fishtrack.monocular import monocular_ranges

    valid = a["valid"].astype(bool)
    return monocular_ranges(dive, a["tail_span_px"], a["body_width_px"], valid, config)


def _score(dive, a: dict, config, *, sonar: bool = True, smooth: bool = True) -> dict:
    """fishtrack.evaluate of the fused track (per-frame 2σ hits kept for pooling)."""
    from fishtrack.fusion import fuse
    from fishtrack.tracks import Track

    valid = a["valid"].astype(bool)
    xy = np.stack([a["x_px"], a["y_px"]], axis=1).astype(float)
    cols = {k: a[k] for k in ("frame", "time_s", "valid", "x_px", "y_px")}
    diag: dict = {}
    cols.update(fuse(dive, a["time_s"], xy, valid, _mono(dive, a, config), _contacts(a) if sonar else [],
                     "ekf", smooth, config, None, diagnostics=diag))
    tr = Track(columns=cols)
    ev = fishtrack_evaluate(tr, dive)
    truth = dive.truth[cols["frame"]]
    sv = cols["state_valid"] & truth["visible"].astype(bool)
    hits = {}
    for name in ("range_m", "bearing_rad", "depth_m"):
        e = cols[name] - truth[name]
        ok = sv & np.isfinite(e)
        hits[name] = (np.abs(e[ok]) <= 2 * cols[f"{name}_sd"][ok], e[ok])
    ev["consistent"] = diag["consistency"]["consistent"]
    ev["tracked_frames"] = diag["tracked_frames"]
    return {"eval": ev, "hits": hits}


def fishtrack_evaluate(tr, dive):
    from fishtrack.evaluation import evaluate

    return evaluate(tr, dive)


def _pooled(scores: list[dict]) -> dict:
    out = {}
    for name in ("range_m", "bearing_rad", "depth_m"):
        h = np.concatenate([s["hits"][name][0] for s in scores]) if scores else np.zeros(0, bool)
        e = np.concatenate([s["hits"][name][1] for s in scores]) if scores else np.zeros(0)
        per = np.array([s["eval"].get(f"{name}_within_2sd", np.nan) for s in scores], float)
        per = per[np.isfinite(per)]
        out[name] = {"frames": int(h.size), "coverage_2sd": float(h.mean()) if h.size else float("nan"),
                     "rmse": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
                     "per_dive_coverage": {"min": float(per.min()) if per.size else None,
                                           "p10": float(np.percentile(per, 10)) if per.size else None,
                                           "median": float(np.median(per)) if per.size else None,
                                           "share_in_80_100": float(np.mean(per >= 0.8)) if per.size else None},
                     "per_dive_rmse": [s["eval"].get(f"{name}_rmse") for s in scores]}
    return out


def _pooled_fit(dives: list, arrays: list, base, max_steps: int) -> tuple[dict, object]:
    """Fit σ_u², σ_v², mono_var_scale on the summed innovation likelihood of all dives."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx
    from fishtrack.fusion import dive_geometry
    from fishtrack_jax import estimation as est
    from fishtrack_jax.estimation.fitting import config_with_params

    streams, geoms = [], []
    for dive, a in zip(dives, arrays):
        valid = a["valid"].astype(bool)
        xy = np.where(valid[:, None], np.stack([a["x_px"], a["y_px"]], axis=1), np.nan)
        mono = _mono(dive, a, base)
        streams.append(est.build_stream(a["time_s"], xy, valid, a["c_t"], a["c_r"], a["c_b"], a["c_rsd"],
                                        a["c_bsd"], mono_range=mono[0], mono_range_var=mono[2], config=base))
        geoms.append(dive_geometry(dive))
    base_p = est.params_from_config(base)
    names = ("pixel_var_u", "pixel_var_v", "mono_var_scale")
    idx = [est.PARAM_NAMES.index(n) for n in names]

    def total(theta):
        vals = list(base_p)
        for i, v in zip(idx, jnp.exp(theta)):
            vals[i] = v
        params = est.FusionParams(*vals)
        nll, rows = 0.0, 0
        for s, g in zip(streams, geoms):
            # the sonar rows keep their own R; only the camera rows take the fitted pixel sds
            r = s.R
            cam = s.kind != est.KIND_SONAR
            r = r.at[:, 0, 0].set(jnp.where(cam, params.pixel_var_u, r[:, 0, 0]))
            r = r.at[:, 1, 1].set(jnp.where(cam, params.pixel_var_v, r[:, 1, 1]))
            x0, P0 = est.initial_state(g, base)
            out = est.ekf_filter(s._replace(R=r), g, params, x0, P0, use_gate=False, model=base.motion_model,
                                 velocity_tau_s=base.velocity_tau_s)
            nll = nll - jnp.sum(out.loglik)
            rows = rows + jnp.sum(out.accepted)
        return nll / rows

    f = jax.jit(total)
    y0 = jnp.log(jnp.asarray([base_p[i] for i in idx]))
    sol = optx.minimise(lambda y, _: f(y), optx.BFGS(rtol=1e-4, atol=1e-4), y0, max_steps=max_steps, throw=False)
    vals = np.exp(np.asarray(sol.value, float))
    fitted = {n: float(v) for n, v in zip(names, vals)}
    p = list(base_p)
    for i, v in zip(idx, vals):
        p[i] = v
    cfg = config_with_params(base, est.FusionParams(*[float(v) for v in p]))
    return {"values": fitted, "nll": float(f(sol.value)), "nll_init": float(f(y0)),
            "steps": int(sol.stats["num_steps"])}, cfg


def _inflated(cfg, k: float):
    return dataclasses.replace(cfg, pixel_sd_u_px=cfg.pixel_sd_u_px * k, pixel_sd_v_px=cfg.pixel_sd_v_px * k,
                               mono_range_var_scale=cfg.mono_range_var_scale * k * k)


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive
    from fishtrack.synth import SCENARIOS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true",
                    help="the issue's size: 20 calibration and 20 held-out seeds × every scenario × "
                         "320x240 and 640x480, 10-60 s (overrides the size options)")
    ap.add_argument("--seeds", type=int, default=1, help="calibration seeds per scenario and size")
    ap.add_argument("--held-seeds", type=int, default=1, help="held-out seeds per scenario and size")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated scenarios")
    ap.add_argument("--sizes", default="320x240", help="comma-separated WxH")
    ap.add_argument("--seconds-min", type=float, default=8.0)
    ap.add_argument("--seconds-max", type=float, default=12.0)
    ap.add_argument("--work", type=pathlib.Path, default=pathlib.Path("/tmp/fishtrack_calibrate_fusion"),
                    help="dive folders and stage-1 cache")
    ap.add_argument("--max-steps", type=int, default=60, help="BFGS iterations of the pooled fit")
    ap.add_argument("--targets", default="range_m,bearing_rad",
                    help="quantities whose pooled calibration 2-sigma coverage must reach 95 %%")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "calibrate_fusion.json")
    args = ap.parse_args(argv)
    if args.full:
        for k, v in FULL.items():
            setattr(args, k, v)
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    args.work.mkdir(parents=True, exist_ok=True)

    def specs(base, n):
        return [_spec(sc, base + i, size, args.seconds_min, args.seconds_max)
                for sc in scenarios for size in sizes for i in range(n)]

    cal, held = specs(1000, args.seeds), specs(2000, args.held_seeds)
    t0 = time.perf_counter()
    sets = {}
    for label, ss in (("calibration", cal), ("held_out", held)):
        dives, arrays = [], []
        for spec in ss:
            a = _stage1(spec, args.work)
            spec["contacts"] = int(a["c_t"].size)
            spec["frames"] = int(a["frame"].size)
            dives.append(open_dive(args.work / spec["name"]))
            arrays.append(a)
            print(f"{label}: {spec['name']}: {spec['frames']} frames, {spec['contacts']} contacts "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
        sets[label] = (ss, dives, arrays)
    stage1_s = time.perf_counter() - t0

    base = FusionConfig.video_tracking()
    _, cal_dives, cal_arrays = sets["calibration"]
    fit, fitted = _pooled_fit(cal_dives, cal_arrays, base, args.max_steps)
    print(f"pooled fit: {fit}", flush=True)

    targets = [t.strip() for t in args.targets.split(",") if t.strip()]

    def cal_min_coverage(k):
        cfg = _inflated(fitted, k)
        pooled = _pooled([_score(d, a, cfg) for d, a in zip(cal_dives, cal_arrays)])
        return min(pooled[n]["coverage_2sd"] for n in targets), pooled

    lo, hi = 0.1, 20.0
    steps = []
    c_lo, _ = cal_min_coverage(lo)
    steps.append((lo, c_lo))
    if c_lo >= 0.95:
        k = lo
    else:
        for _ in range(8):
            mid = math.sqrt(lo * hi)
            c, _ = cal_min_coverage(mid)
            steps.append((mid, c))
            print(f"inflation k={mid:.3f}: calibration min coverage {c:.3f}", flush=True)
            if c >= 0.95:
                hi = mid
            else:
                lo = mid
        k = hi
    preset = _inflated(fitted, k)
    _, cal_pooled = cal_min_coverage(k)
    _, held_dives, held_arrays = sets["held_out"]
    held_sonar = _pooled([_score(d, a, preset) for d, a in zip(held_dives, held_arrays)])
    held_mono = _pooled([_score(d, a, preset, sonar=False) for d, a in zip(held_dives, held_arrays)])
    held_online = _pooled([_score(d, a, preset, smooth=False) for d, a in zip(held_dives, held_arrays)])
    old = FusionConfig.video_tracking()
    held_old = _pooled([_score(d, a, old) for d, a in zip(held_dives, held_arrays)])
    doc = {
        "procedure": "benchmarks/calibrate_fusion.py docstring: pooled innovation-likelihood fit of "
                     "pixel_sd_u/v and mono_range_var_scale on the calibration set, then the smallest common "
                     "scale k with pooled calibration 2-sigma coverage >= 95 % in each target quantity",
        "method": "gabor",
        "sizes": {"full": bool(args.full), "seeds": args.seeds, "held_seeds": args.held_seeds,
                  "scenarios": scenarios, "resolutions": [f"{w}x{h}" for w, h in sizes],
                  "seconds": [args.seconds_min, args.seconds_max],
                  "calibration_dives": len(cal), "held_out_dives": len(held)},
        "calibration_set": cal, "held_out_set": held,
        "pooled_fit": fit, "inflation": {"k": k, "targets": targets, "bisection": steps,
                                          "reached": bool(max(c for _, c in steps) >= 0.95)},
        "preset": {n: getattr(preset, n) for n in ("pixel_sd_u_px", "pixel_sd_v_px", "mono_range_var_scale")},
        "calibration": cal_pooled,
        "held_out": {"smoothed_with_sonar": held_sonar, "smoothed_without_sonar": held_mono,
                     "online_with_sonar": held_online, "previous_preset_smoothed_with_sonar": held_old},
        "stage1_s": stage1_s, "total_s": time.perf_counter() - t0, "machine": machine_info(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    print(f"preset {doc['preset']}; held-out pooled 2σ coverage "
          + ", ".join(f"{n} {held_sonar[n]['coverage_2sd']:.1%}" for n in held_sonar) + f"; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
