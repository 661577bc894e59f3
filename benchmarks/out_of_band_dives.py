"""What the dives outside the per-dive 2σ band share (issue 12, round 18).

``python -m benchmarks.out_of_band_dives --work DIR [--set calibration]`` takes the stage-1
cache of ``benchmarks.calibrate_fusion`` (the same design options as that run; cached dives
only), fuses every dive with ``FusionConfig.video_tracking()`` (or ``--preset-from`` a
calibrate_fusion json's ``preset``), smoothed with sonar and online, and writes per scored dive:
its coverage of range / bearing / depth (smoothed and online), its design (scenario, size,
length, sweep, contacts), the rows the filter used and those of them off the fish (farther
than half a length from the true body centre: ``benchmarks.fusion_error_sources``), split by
whether a sonar check applies to their tracklet (``fishtrack_jax.estimation.identity.sonar_veto``'s
``checked``: confirmed, as they reached the filter), the number of tracklets, the misses'
row classes (``fusion_error_sources``' sources), the median time from a miss to the nearest
contact, and the factor on the reported sd that would put 80 % of the dive's frames inside
2σ. Then, per quantity, the out-of-band dives (coverage < 80 %) against the in-band ones.
Round 18 ran it on the calibration set only, before the held-out set was scored
(docs/uncertainty.md "Round 18"; ``benchmarks/results/out_of_band_dives.json``).
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib

import numpy as np

from ._common import RESULTS, machine_info
from .calibrate_fusion import QUANTITIES, _run, add_design_args, design_specs, from_stage1, vetoed_frames
from .fusion_error_sources import SOURCES, _labels

#: A dive is in band where its 2σ coverage of a quantity is at least this (the issue's 80–100 %).
IN_BAND = 0.80


def dive_row(spec: dict, d, a: dict, dive, cfg) -> dict | None:
    """One dive's figures (module docstring), or None where no frame is scored."""
    from fishtrack_jax.estimation.identity import sonar_veto

    frames, age = _run(d, cfg)
    ok = np.asarray(frames.valid, bool) & (age <= cfg.lost_after_s) & d.truth["visible"]
    if not ok.any():
        return None
    src, used, off, t = _labels(d, a, dive, cfg)
    width = round(2.0 * float(d.geometry.cx) + 1.0)
    ident = sonar_veto(d.time_s, np.where(d.valid[:, None], d.xy, np.nan), d.valid, d.c_t, d.c_r, d.c_b, d.c_bsd,
                       d.geometry, width, cfg, causal=False, mono_range=d.mono_range)
    labels, checked = np.asarray(ident.tracklet), np.asarray(ident.checked, bool)
    dt_c = (np.min(np.abs(d.time_s[:, None] - d.c_t[None, :]), axis=1) if d.c_t.size
            else np.full(len(d.time_s), np.inf))
    row = {"name": spec["name"], "scenario": spec["scenario"], "size": f"{spec['size'][0]}x{spec['size'][1]}",
           "seconds": spec["seconds"], "sweep_s": spec["sweep_s"], "contacts": int(d.c_t.size),
           "scored": int(ok.sum()), "valid_share": float(d.valid.mean()), "vetoed": int(vetoed_frames(d, cfg).sum()),
           "used_rows": int(used.sum()), "off_rows": int(off.sum()),
           "off_rows_confirmed": int((off & checked).sum()), "off_rows_unchecked": int((off & ~checked).sum()),
           "tracklets": int(len(set(labels[used & (labels >= 0)].tolist())))}
    sds = {"range_m": frames.range_sd_m, "bearing_rad": frames.bearing_sd_rad, "depth_m": frames.depth_sd_m}
    online, age_o = _run(d, cfg, smooth=False)
    ok_o = np.asarray(online.valid, bool) & (age_o <= cfg.lost_after_s) & d.truth["visible"]
    sds_o = {"range_m": online.range_sd_m, "bearing_rad": online.bearing_sd_rad, "depth_m": online.depth_sd_m}
    for q in QUANTITIES:
        e = np.asarray(getattr(frames, q), float) - d.truth[q]
        okq = ok & np.isfinite(e)
        z = np.abs(e) / np.asarray(sds[q], float)
        miss = okq & ~(z <= 2.0)
        row[q] = float(np.mean(z[okq] <= 2.0))
        row[f"{q}_miss_sources"] = {s: int(np.sum(miss & (src == s))) for s in SOURCES}
        row[f"{q}_miss_to_contact_s"] = float(np.median(dt_c[miss])) if miss.any() else None
        row[f"{q}_frame_to_contact_s"] = float(np.median(dt_c[okq]))
        row[f"{q}_sd_factor_for_80"] = float(np.percentile(z[okq], 80) / 2.0)
        e_o = np.asarray(getattr(online, q), float) - d.truth[q]
        oko = ok_o & np.isfinite(e_o)
        row[f"{q}_online"] = (float(np.mean(np.abs(e_o[oko]) <= 2.0 * np.asarray(sds_o[q], float)[oko]))
                              if oko.any() else None)
    return row


def summary(rows: list[dict]) -> dict:
    """Per quantity: the out-of-band dives against the in-band ones."""
    def med(rs, k):
        v = np.array([r[k] for r in rs if r[k] is not None], float)
        v = v[np.isfinite(v)]
        return float(np.median(v)) if v.size else None

    out = {}
    for q in QUANTITIES:
        bad = [r for r in rows if r[q] < IN_BAND]
        good = [r for r in rows if r[q] >= IN_BAND]
        srcs = collections.Counter()
        for r in bad:
            srcs.update(r[f"{q}_miss_sources"])
        total = max(sum(srcs.values()), 1)
        out[q] = {
            "out_of_band": len(bad), "dives": len(rows),
            "by": {key: {str(v): [sum(str(r[key]) == str(v) for r in bad), sum(str(r[key]) == str(v) for r in rows)]
                         for v in sorted({r[key] for r in rows}, key=str)}
                   for key in ("scenario", "size", "contacts")},
            "median_out_in": {k: [med(bad, k), med(good, k)]
                              for k in ("sweep_s", "contacts", "valid_share", "tracklets", "off_rows",
                                        "off_rows_confirmed", "off_rows_unchecked", f"{q}_sd_factor_for_80",
                                        f"{q}_online", f"{q}_miss_to_contact_s", f"{q}_frame_to_contact_s")},
            "off_row_share_median_out_in": [
                float(np.median([r["off_rows"] / max(r["used_rows"], 1) for r in bad])) if bad else None,
                float(np.median([r["off_rows"] / max(r["used_rows"], 1) for r in good])) if good else None],
            "out_with_confirmed_off_rows": sum(r["off_rows_confirmed"] > 0 for r in bad),
            "out_with_off_rows": sum(r["off_rows"] > 0 for r in bad),
            "miss_sources_out": {s: srcs[s] / total for s in SOURCES},
            "also_out_online": sum((r[f"{q}_online"] is not None and r[f"{q}_online"] < IN_BAND) for r in bad),
            "out_online": sum((r[f"{q}_online"] is not None and r[f"{q}_online"] < IN_BAND) for r in rows),
        }
    return out


def main(argv=None) -> int:
    import dataclasses

    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, required=True, help="calibrate_fusion's stage-1 cache")
    ap.add_argument("--set", choices=("calibration", "held_out"), default="calibration")
    add_design_args(ap, seeds=2, held_seeds=2, sizes="160x120,320x240", seconds=(10.0, 10.0), more_seeds=2,
                    more_seconds=(10.0, 30.0))
    ap.add_argument("--preset-from", type=pathlib.Path, default=None,
                    help="a calibrate_fusion json whose 'preset' replaces video_tracking()'s values")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "out_of_band_dives.json")
    args = ap.parse_args(argv)
    cfg = FusionConfig.video_tracking()
    if args.preset_from:
        cfg = dataclasses.replace(cfg, **json.loads(args.preset_from.read_text())["preset"])
    rows = []
    for spec in design_specs(args, args.set):
        cache = args.work / (spec["name"] + ".npz")
        if not cache.exists():
            continue
        z = np.load(cache, allow_pickle=False)
        a = {k: z[k] for k in z.files}
        dive = open_dive(args.work / spec["name"])
        row = dive_row(spec, from_stage1(spec["name"], dive, a, cfg), a, dive, cfg)
        if row is not None:
            rows.append(row)
    doc = {"set": args.set, "preset_from": str(args.preset_from) if args.preset_from else "video_tracking()",
           "in_band_from": IN_BAND, "summary": summary(rows), "dives": rows, "machine": machine_info()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    for q, s in doc["summary"].items():
        print(f"{q}: {s['out_of_band']} of {s['dives']} dives out of band; misses "
              + ", ".join(f"{k} {v:.0%}" for k, v in s["miss_sources_out"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
