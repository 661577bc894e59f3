"""The monocular range's frame errors against what the Gabor path sees (issue 12, round 14).

``python -m benchmarks.monocular_length_sources --work DIR [--set calibration|held_out]`` takes
the stage-1 cache of ``benchmarks.calibrate_fusion`` (only cached dives; the calibration set
is seeds 1000–1999, the held-out one 2000–) and, on every valid frame whose image position
lies within half a fish length of the true body centre (on the fish, as step 2b), compares
three monocular ranges with the true camera distance x_cam:

* ``tail``: eq. 5.10 on the tail length predicted from the span
  (``FusionConfig.video_tracking()``'s ``tail_length_offset_px`` / ``_per_span_px``), the
  shipped estimator;
* ``extent``: D_E = f · fraction · L / extent, the fish's extent along the body axis
  (``fishtrack.monocular.extent_px_from_lines``: the tail line's midpoint to the lateral
  band's far end), the fraction the calibration set's median of extent / true length;
* ``tail+extent``: ``fishtrack.monocular.combine_extent_range`` with the weight and guard
  of ``--weight`` / ``--guard`` (the ``FusionConfig`` defaults).

For each: the median |relative error|, the log-RMS, the log-RMS of the error's 1 s running
mean (the seconds-long part the fused range cannot average away), the 90th percentile, and
the log-RMS binned by tail span, extent / true length, |sin heading| (side-on = 1), true
range, scenario, resolution and detection confidence; ``--grid`` also the weight × guard
grid. Writes ``benchmarks/results/monocular_length_sources.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from ._common import RESULTS, machine_info

ON_FISH_LENGTHS = 0.5


def dive_rows(work: pathlib.Path, which: str) -> list[dict]:
    """Per cached dive of the set: the on-fish frames' measurements and truth."""
    from fishtrack.dive import open_dive
    from fishtrack.monocular import column_extent_px

    out = []
    for cache in sorted(work.glob("*.npz")):
        name = cache.stem
        if name.endswith(".tmp"):
            continue
        seed = int(name.split("_s")[1].split("_")[0])
        if (seed < 2000) != (which == "calibration"):
            continue
        z = np.load(cache, allow_pickle=False)
        a = {k: z[k] for k in z.files}
        dive = open_dive(work / name)
        t = dive.truth[np.asarray(a["frame"], int)]
        length = np.maximum(np.asarray(t["length_px"], float), 1.0)
        off = np.hypot(a["x_px"] - t["x_px"], a["y_px"] - t["y_px"]) / length
        span = np.asarray(a["tail_span_px"], float)
        ext = column_extent_px(a)
        ok = (a["valid"].astype(bool) & (off <= ON_FISH_LENGTHS) & np.isfinite(span) & (span > 0)
              & np.isfinite(ext) & (ext > 0))
        if not ok.any():
            continue
        out.append({"name": name, "scenario": name.split("_s")[0], "size": name.split("_")[-2],
                    "focal_px": float(dive.metadata.camera.focal_px), "fish": dive.metadata.fish,
                    "time_s": np.asarray(a["time_s"], float)[ok], "span": span[ok], "extent": ext[ok],
                    "true_length_px": length[ok], "x_cam": np.asarray(t["x_cam_m"], float)[ok],
                    "range": np.asarray(t["range_m"], float)[ok],
                    "abs_sin_heading": np.abs(np.sin(np.asarray(t["heading_rad"], float)[ok])),
                    "confidence": np.asarray(a["confidence"], float)[ok]})
    return out


def log_errors(rows: list[dict], fraction: float, weight: float, guard: float, cfg) -> dict:
    """(N,) log(D / x_cam) of the three estimators, pooled over the rows."""
    import dataclasses

    from fishtrack.monocular import combine_extent_range

    c = dataclasses.replace(cfg, extent_length_fraction=fraction, extent_weight=weight, extent_guard_log=guard,
                            mono_length_cue="tail+extent")
    out = {"tail": [], "extent": [], "tail+extent": []}
    for r in rows:
        l = cfg.tail_length_offset_px + cfg.tail_length_per_span_px * r["span"]
        d_t = r["focal_px"] * r["fish"].tail_length_m / l
        d_e = r["focal_px"] * fraction * r["fish"].length_m / r["extent"]
        d = combine_extent_range(d_t, np.zeros_like(d_t), np.zeros_like(d_t), r["extent"], r["focal_px"],
                                 r["fish"].length_m, c)[0]
        for k, v in (("tail", d_t), ("extent", d_e), ("tail+extent", d)):
            out[k].append(np.log(v / r["x_cam"]))
    return {k: v for k, v in out.items()}


def _running_mean(t: np.ndarray, e: np.ndarray, half: float = 0.5) -> np.ndarray:
    return np.array([e[np.abs(t - x) <= half].mean() for x in t])


def figures(e: np.ndarray, slow: np.ndarray) -> dict:
    return {"frames": int(e.size), "median_abs_rel_error": float(np.median(np.abs(np.expm1(e)))),
            "median_log_error": float(np.median(e)), "log_rms": float(np.sqrt(np.mean(e ** 2))),
            "log_rms_1s_mean": float(np.sqrt(np.mean(slow ** 2))), "p90_abs_log": float(np.percentile(np.abs(e), 90))}


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, required=True, help="calibrate_fusion's stage-1 cache")
    ap.add_argument("--set", choices=("calibration", "held_out"), default="calibration")
    ap.add_argument("--fraction", type=float, default=None,
                    help="extent / length (default: the calibration set's median of extent / true length)")
    ap.add_argument("--weight", type=float, default=FusionConfig().extent_weight)
    ap.add_argument("--guard", type=float, default=FusionConfig().extent_guard_log)
    ap.add_argument("--grid", action="store_true", help="also the weight x guard grid")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "monocular_length_sources.json")
    args = ap.parse_args(argv)
    cfg = FusionConfig.video_tracking()
    fraction = args.fraction
    if fraction is None:
        cal = dive_rows(args.work, "calibration")
        fraction = float(np.exp(np.median(np.log(np.concatenate([r["extent"] / r["true_length_px"] for r in cal])))))
    rows = dive_rows(args.work, args.set)
    errs = log_errors(rows, fraction, args.weight, args.guard, cfg)
    doc = {"set": args.set, "dives": [r["name"] for r in rows], "extent_length_fraction": fraction,
           "weight": args.weight, "guard": args.guard, "estimators": {}, "bins": {}}
    keys = {"span_px": (np.concatenate([r["span"] for r in rows]), [0, 12, 16, 20, 30, 80]),
            "extent_over_length": (np.concatenate([r["extent"] / r["true_length_px"] for r in rows]),
                                   [0, 0.6, 0.75, 0.85, 1.0, 5]),
            "abs_sin_heading": (np.concatenate([r["abs_sin_heading"] for r in rows]), [0, 0.8, 0.95, 0.99, 1.01]),
            "true_range_m": (np.concatenate([r["range"] for r in rows]), [0, 0.7, 1.0, 1.4, 5]),
            "confidence": (np.concatenate([r["confidence"] for r in rows]), [0, 0.8, 0.9, 0.95, 1.01])}
    labels = {"scenario": np.concatenate([[r["scenario"]] * r["span"].size for r in rows]),
              "size": np.concatenate([[r["size"]] * r["span"].size for r in rows])}
    for k, parts in errs.items():
        e = np.concatenate(parts)
        slow = np.concatenate([_running_mean(r["time_s"], p) for r, p in zip(rows, parts)])
        doc["estimators"][k] = figures(e, slow)
        b = {}
        for name, (x, edges) in keys.items():
            b[name] = [{"bin": [edges[i], edges[i + 1]], "frames": int(m.sum()), "log_rms": float(np.sqrt(np.mean(e[m] ** 2))),
                        "median_log_error": float(np.median(e[m]))}
                       for i in range(len(edges) - 1) for m in [(x >= edges[i]) & (x < edges[i + 1])] if m.any()]
        for name, lab in labels.items():
            b[name] = [{"bin": v, "frames": int((lab == v).sum()), "log_rms": float(np.sqrt(np.mean(e[lab == v] ** 2))),
                        "median_log_error": float(np.median(e[lab == v]))} for v in np.unique(lab)]
        doc["bins"][k] = b
        f = doc["estimators"][k]
        print(f"{args.set} {k:12s}: median |rel| {f['median_abs_rel_error']:.1%}, log-RMS {f['log_rms']:.3f}, "
              f"1 s mean {f['log_rms_1s_mean']:.3f}, p90 {f['p90_abs_log']:.3f} ({f['frames']} frames)")
    if args.grid:
        doc["grid"] = []
        for w in (0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
            for g in (0.2, 0.3, 0.4, 0.5, 0.6, 1e9):
                e = np.concatenate(log_errors(rows, fraction, w, g, cfg)["tail+extent"])
                doc["grid"].append({"weight": w, "guard": g if g < 1e8 else None,
                                    "log_rms": float(np.sqrt(np.mean(e ** 2))),
                                    "median_abs_rel_error": float(np.median(np.abs(np.expm1(e))))})
    doc["machine"] = machine_info()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
