"""Where the fused track's range and bearing error comes from, frame by frame (issue 12).

``python -m benchmarks.fusion_error_sources --work DIR [--set calibration|held_out]`` takes
the stage-1 cache of ``benchmarks.calibrate_fusion`` (the same specs and options as that
run: ``--seeds``, ``--more-seeds`` …, only cached dives), fuses every dive with
``FusionConfig.video_tracking()`` (smoothed, with sonar, as the held-out headline) and gives
each scored frame (state valid, fish visible) one source, the first that applies:

* ``video_off_fish``: the frame's video row reached the filter (valid, not vetoed) and lies
  more than ``OFF_FISH_LENGTHS`` fish lengths from the true body centre (a wrong fish, rock,
  weed);
* ``near_off_fish``: no such row at the frame, but one within ``NEAR_S`` of it (the smoother
  spreads a wrong row's pull both ways);
* ``vetoed_on_fish``: the veto removed a row that was on the fish;
* ``end``: within ``END_S`` of the recording's start or end with no video row there (the
  smoother has one side only);
* ``sonar_only``: no video row within ``NEAR_S`` (the state is the sonar's and the motion model's);
* ``video_on_fish``: an on-fish video row (the path's position bias, the monocular range).

It reports each source's share of the pooled squared range and bearing error, per scenario
too, and for the on-fish frames the monocular range's relative error split by how side-on
the fish is (the foreshortening question) and the range band's sd against the error (why the
range band over-covers). Writes ``benchmarks/results/fusion_error_sources.json``.

``--causes`` (round 13) also runs **oracle substitutions**: the same fusion with one input
replaced by the truth (``ORACLES``: the sonar contacts at the true range and bearing, the
monocular range at the true camera distance or only its per-dive bias removed, the on-fish
image positions at the true body centre, the off-fish rows dropped, the contacts whose
window the recording's end cuts dropped, the motion model's process noise ×¼ / ×4), and
reports for each the pooled squared range and bearing error left, overall and per source:
1 − that over the base's is the share the input explains (not additive: causes overlap).
It also gives the monocular range's bias (median log ratio to the true camera distance) on
on-fish frames per scenario, size, heading and range bin, and the contacts' own errors
against ``sonar_truth.csv``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re

import numpy as np

from ._common import RESULTS, machine_info
from .calibrate_fusion import QUANTITIES, _run, add_design_args, design_specs, from_stage1, vetoed_frames

#: A video row farther than this many fish lengths from the true body centre is off the fish
#: (the veto's own tolerance is half a length).
OFF_FISH_LENGTHS = 0.5
#: A frame this close to an off-fish row is attributed to it (the smoother's reach).
NEAR_S = 0.5
#: The recording's ends, where the smoother is one-sided.
END_S = 1.0
SOURCES = ("video_off_fish", "near_off_fish", "vetoed_on_fish", "end", "sonar_only", "video_on_fish")
#: The oracle substitutions of ``--causes`` (module docstring).
ORACLES = ("sonar_truth", "mono_truth", "mono_debiased", "xy_truth_on_fish", "off_fish_dropped",
           "cut_contacts_dropped", "accel_psd_x0.25", "accel_psd_x4")


def frame_sources(d, a, dive, cfg) -> dict:
    """One dive: per scored frame its source, range and bearing error, sds and monocular data."""
    frames, age = _run(d, cfg)  # the stream padded to a few lengths: one compiled filter
    ok = np.asarray(frames.valid, bool) & (age <= cfg.lost_after_s) & d.truth["visible"]
    src, used, off, t = _labels(d, a, dive, cfg)
    on = used & ~off
    e_r = np.asarray(frames.range_m, float) - d.truth["range_m"]
    e_b = np.asarray(frames.bearing_rad, float) - d.truth["bearing_rad"]
    ok &= np.isfinite(e_r) & np.isfinite(e_b)
    heading = np.asarray(t["heading_rad"], float)
    return {"source": src[ok], "e_range": e_r[ok], "e_bearing": e_b[ok],
            "sd_range": np.asarray(frames.range_sd_m, float)[ok],
            "sd_bearing": np.asarray(frames.bearing_sd_rad, float)[ok],
            "true_range": d.truth["range_m"][ok],
            "mono_rel": (d.mono_range / d.truth["range_m"] - 1.0)[ok & on],
            "mono_sd_rel": (np.sqrt(d.mono_var * cfg.mono_range_var_scale) / d.truth["range_m"])[ok & on],
            "abs_sin_heading": np.abs(np.sin(heading))[ok & on],
            "side_on": d.truth["side_on"][ok & on]}


def _sonar_truth(dive, c_t):
    """(C,) true slant range and bearing of the fish at the contacts' times (the dive's
    ``sonar_truth``), or None without it."""
    st = dive.sonar_truth
    if st is None or not len(c_t):
        return None
    t = np.asarray(st["time_s"], float)
    return (np.interp(c_t, t, np.asarray(st["range_m"], float)),
            np.interp(c_t, t, np.asarray(st["fish_bearing_rad"], float)))


def oracle(name: str, d, a, dive, cfg):
    """(record, config) with one input replaced by the truth (``ORACLES``)."""
    import dataclasses

    t = dive.truth[np.asarray(a["frame"], int)]
    length = np.maximum(np.asarray(t["length_px"], float), 1.0)
    true_xy = np.stack([np.asarray(t["x_px"], float), np.asarray(t["y_px"], float)], axis=1)
    off = d.valid & (np.linalg.norm(d.xy - true_xy, axis=1) / length > OFF_FISH_LENGTHS)
    if name == "sonar_truth":
        st = _sonar_truth(dive, d.c_t)
        return (d if st is None else d._replace(c_r=st[0], c_b=st[1])), cfg
    if name in ("mono_truth", "mono_debiased"):
        x_cam = np.asarray(t["x_cam_m"], float)
        ok = np.isfinite(d.mono_range) & d.valid & ~off
        if name == "mono_truth":
            return d._replace(mono_range=np.where(np.isfinite(d.mono_range), x_cam, np.nan)), cfg
        bias = float(np.median(np.log(d.mono_range[ok] / x_cam[ok]))) if ok.any() else 0.0
        return d._replace(mono_range=d.mono_range * np.exp(-bias)), cfg
    if name == "xy_truth_on_fish":
        return d._replace(xy=np.where((d.valid & ~off)[:, None], true_xy, d.xy)), cfg
    if name == "off_fish_dropped":
        return d._replace(valid=d.valid & ~off, xy=np.where(off[:, None], np.nan, d.xy)), cfg
    if name == "cut_contacts_dropped":
        w = cfg.sonar_veto_window_s
        keep = (d.c_t - w >= d.time_s.min()) & (d.c_t + w <= d.time_s.max())
        return d._replace(**{k: getattr(d, k)[keep] for k in ("c_t", "c_r", "c_b", "c_rsd", "c_bsd")}), cfg
    if name.startswith("accel_psd_x"):
        return d, dataclasses.replace(cfg, accel_psd_m2ps3=cfg.accel_psd_m2ps3 * float(name[len("accel_psd_x"):]))
    raise ValueError(f"oracle: unknown substitution {name!r}; one of {ORACLES}")


def frame_errors(d, cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F,) range and bearing error of the smoothed fused track with sonar, and its scored mask."""
    frames, age = _run(d, cfg)  # the stream padded to a few lengths: one compiled filter
    ok = np.asarray(frames.valid, bool) & (age <= cfg.lost_after_s) & d.truth["visible"]
    e_r = np.asarray(frames.range_m, float) - d.truth["range_m"]
    e_b = np.asarray(frames.bearing_rad, float) - d.truth["bearing_rad"]
    return e_r, e_b, ok & np.isfinite(e_r) & np.isfinite(e_b)


def frame_labels(d, a, dive, cfg) -> np.ndarray:
    """(F,) each frame's source (as ``frame_sources``, all frames)."""
    return _labels(d, a, dive, cfg)[0]


def _labels(d, a, dive, cfg):
    """Each frame's source, the frames the filter used, those off the fish, the truth rows."""
    n = len(d.time_s)
    t = dive.truth[np.asarray(a["frame"], int)]
    true_xy = np.stack([np.asarray(t["x_px"], float), np.asarray(t["y_px"], float)], axis=1)
    length = np.maximum(np.asarray(t["length_px"], float), 1.0)
    vetoed = vetoed_frames(d, cfg)
    used = d.valid & ~vetoed
    dist = np.linalg.norm(d.xy - true_xy, axis=1) / length
    off = used & (dist > OFF_FISH_LENGTHS)
    tt = d.time_s

    def near(mask):
        if not mask.any():
            return np.zeros(n, bool)
        tm = tt[mask]
        j = np.clip(np.searchsorted(tm, tt), 1, tm.size - 1) if tm.size > 1 else np.zeros(n, int)
        gap = np.minimum(np.abs(tt - tm[j]), np.abs(tt - tm[np.maximum(j - 1, 0)]))
        return gap <= NEAR_S

    src = np.full(n, "video_on_fish", dtype=object)
    no_video_near = ~near(used)
    src[no_video_near] = "sonar_only"
    src[no_video_near & ((tt - tt[0] <= END_S) | (tt[-1] - tt <= END_S))] = "end"
    src[~used & vetoed & (dist <= OFF_FISH_LENGTHS)] = "vetoed_on_fish"
    src[~off & near(off)] = "near_off_fish"
    src[off] = "video_off_fish"
    return src, used, off, t


def causes(items: list, cfg) -> dict:
    """``--causes``: the oracle substitutions' squared error left, pooled and per source, the
    monocular range's bias by scenario / size / heading / range, and the contacts' errors."""
    base_rows, oracle_rows = [], {k: [] for k in ORACLES}
    mono, contacts = [], []
    for name, scenario, d, a, dive in items:
        src = frame_labels(d, a, dive, cfg)
        e_r, e_b, ok = frame_errors(d, cfg)
        base_rows.append((src, e_r, e_b, ok))
        for k in ORACLES:
            dk, ck = oracle(k, d, a, dive, cfg)
            oracle_rows[k].append((src, *frame_errors(dk, ck)))
        t = dive.truth[np.asarray(a["frame"], int)]
        x_cam = np.asarray(t["x_cam_m"], float)
        length = np.maximum(np.asarray(t["length_px"], float), 1.0)
        dist = np.hypot(d.xy[:, 0] - np.asarray(t["x_px"], float), d.xy[:, 1] - np.asarray(t["y_px"], float)) / length
        m = d.valid & (dist <= OFF_FISH_LENGTHS) & np.isfinite(d.mono_range) & (x_cam > 0)
        mono.append({"scenario": scenario, "size": re.search(r"_(\d+x\d+)_", name).group(1), "log_ratio": np.log(d.mono_range[m] / x_cam[m]),
                     "abs_sin_heading": np.abs(np.sin(np.asarray(t["heading_rad"], float)[m])), "x_cam": x_cam[m],
                     "tail_px": np.asarray(t["tail_length_px"], float)[m]})
        st = _sonar_truth(dive, d.c_t)
        if st is not None and d.c_t.size:
            w = cfg.sonar_veto_window_s
            cut = ~((d.c_t - w >= d.time_s.min()) & (d.c_t + w <= d.time_s.max()))
            for i in range(d.c_t.size):
                contacts.append({"dive": name, "scenario": scenario, "time_s": float(d.c_t[i]),
                                 "range_error_m": float(d.c_r[i] - st[0][i]),
                                 "bearing_error_deg": float(np.degrees(d.c_b[i] - st[1][i])),
                                 "range_sd_m": float(d.c_rsd[i]), "bearing_sd_deg": float(np.degrees(d.c_bsd[i])),
                                 "window_cut": bool(cut[i])})

    def pool(rows, mask_rows=None):
        out = {}
        for q, j in (("range_m", 1), ("bearing_rad", 2)):
            src = np.concatenate([r[0][m] for r, m in zip(rows, mask_rows)])
            e = np.concatenate([np.nan_to_num(r[j][m], nan=0.0) for r, m in zip(rows, mask_rows)])
            out[q] = {"sse": float(np.sum(e ** 2)), "rmse": float(np.sqrt(np.mean(e ** 2))) if e.size else None,
                      "sse_by_source": {k: float(np.sum(e[src == k] ** 2)) for k in SOURCES}}
        return out

    # scored: the base's scored frames where the substitute is finite too (the same frames for all)
    masks = [r[3] for r in base_rows]
    for k in ORACLES:
        masks = [m & o[3] for m, o in zip(masks, oracle_rows[k])]
    base = pool(base_rows, masks)
    out = {"frames": int(sum(m.sum() for m in masks)), "base": base, "oracles": {}}
    for k in ORACLES:
        p = pool(oracle_rows[k], masks)
        for q in ("range_m", "bearing_rad"):
            b = base[q]
            p[q]["explained_share"] = 1.0 - p[q]["sse"] / b["sse"] if b["sse"] else None
            p[q]["explained_share_by_source"] = {
                s_: (1.0 - p[q]["sse_by_source"][s_] / b["sse_by_source"][s_]) if b["sse_by_source"][s_] else None
                for s_ in SOURCES}
        out["oracles"][k] = p
    lr = np.concatenate([m["log_ratio"] for m in mono])

    def mono_bins(key, edges):
        v = np.concatenate([m[key] for m in mono])
        rows_ = []
        for b0, b1 in zip(edges[:-1], edges[1:]):
            sel = (v >= b0) & (v < b1)
            if sel.sum() >= 10:
                rows_.append({key: [b0, b1], "frames": int(sel.sum()), "median_log_ratio": float(np.median(lr[sel])),
                              "median_abs_log_ratio": float(np.median(np.abs(lr[sel])))})
        return rows_

    out["monocular_on_fish"] = {
        "frames": int(lr.size), "median_log_ratio": float(np.median(lr)),
        "median_abs_log_ratio": float(np.median(np.abs(lr))),
        "by_scenario": {sc: {"frames": int(sum(m["log_ratio"].size for m in mono if m["scenario"] == sc)),
                             "median_log_ratio": float(np.median(np.concatenate(
                                 [m["log_ratio"] for m in mono if m["scenario"] == sc])))}
                        for sc in sorted({m["scenario"] for m in mono}) if any(
                            m["log_ratio"].size for m in mono if m["scenario"] == sc)},
        "by_size": {sz: float(np.median(np.concatenate([m["log_ratio"] for m in mono if m["size"] == sz])))
                    for sz in sorted({m["size"] for m in mono})},
        "by_abs_sin_heading": mono_bins("abs_sin_heading", [0.0, 0.5, 0.8, 0.95, 1.01]),
        "by_true_range_m": mono_bins("x_cam", [0.0, 0.8, 1.0, 1.2, 1.5, 3.0]),
        "by_true_tail_px": mono_bins("tail_px", [0.0, 8.0, 12.0, 20.0, 40.0, 200.0]),
        "per_dive_median_log_ratio": [float(np.median(m["log_ratio"])) if m["log_ratio"].size else None for m in mono]}
    if contacts:
        er = np.array([c["range_error_m"] for c in contacts])
        eb = np.array([c["bearing_error_deg"] for c in contacts])
        zr = er / np.array([c["range_sd_m"] for c in contacts])
        zb = eb / np.array([c["bearing_sd_deg"] for c in contacts])
        cut = np.array([c["window_cut"] for c in contacts])
        out["contacts"] = {"n": len(contacts), "range_rmse_m": float(np.sqrt(np.mean(er ** 2))),
                           "range_median_error_m": float(np.median(er)),
                           "bearing_rmse_deg": float(np.sqrt(np.mean(eb ** 2))),
                           "share_range_within_2sd": float(np.mean(np.abs(zr) <= 2)),
                           "share_bearing_within_2sd": float(np.mean(np.abs(zb) <= 2)),
                           "cut": {"n": int(cut.sum()),
                                   "bearing_rmse_deg": float(np.sqrt(np.mean(eb[cut] ** 2))) if cut.any() else None,
                                   "share_bearing_within_2sd": float(np.mean(np.abs(zb[cut]) <= 2)) if cut.any() else None},
                           "whole": {"n": int((~cut).sum()),
                                     "bearing_rmse_deg": float(np.sqrt(np.mean(eb[~cut] ** 2))) if (~cut).any() else None,
                                     "share_bearing_within_2sd": float(np.mean(np.abs(zb[~cut]) <= 2)) if (~cut).any() else None},
                           "all": contacts}
    return out


def shares(rows: list[dict]) -> dict:
    src = np.concatenate([r["source"] for r in rows])
    out = {"frames": int(src.size)}
    for q, key in (("range_m", "e_range"), ("bearing_rad", "e_bearing")):
        e = np.concatenate([r[key] for r in rows])
        tot = float(np.sum(e ** 2))
        out[q] = {"rmse": float(np.sqrt(np.mean(e ** 2))) if e.size else None,
                  "by_source": {k: {"frames": int(np.sum(src == k)),
                                    "share_of_squared_error": float(np.sum(e[src == k] ** 2) / tot) if tot else None,
                                    "rmse": float(np.sqrt(np.mean(e[src == k] ** 2))) if np.any(src == k) else None}
                                for k in SOURCES}}
    return out


def carriers(rows: list[dict]) -> dict:
    """Which groups carry the pooled squared error (round 16): for each scenario, size, and
    scenario × size, its frames and its share of the **pooled** squared range and bearing
    error (the shares add to 1 over a grouping), and the dives carrying the most."""
    tot = {q: float(sum(np.sum(r[k] ** 2) for r in rows)) for q, k in (("range_m", "e_range"), ("bearing_rad", "e_bearing"))}

    def group(key):
        out = {}
        for r in rows:
            g = out.setdefault(key(r), {"frames": 0, "dives": 0, "range_m": 0.0, "bearing_rad": 0.0})
            g["frames"] += int(r["e_range"].size)
            g["dives"] += 1
            g["range_m"] += float(np.sum(r["e_range"] ** 2))
            g["bearing_rad"] += float(np.sum(r["e_bearing"] ** 2))
        for g in out.values():
            for q in ("range_m", "bearing_rad"):
                sq = g[q]
                g[q] = {"share_of_squared_error": sq / tot[q] if tot[q] else None,
                        "rmse": float(np.sqrt(sq / g["frames"])) if g["frames"] else None}
        return out

    dives = sorted(({"name": r["name"], "frames": int(r["e_range"].size),
                     **{q: float(np.sum(r[k] ** 2)) / tot[q] if tot[q] else None
                        for q, k in (("range_m", "e_range"), ("bearing_rad", "e_bearing"))}} for r in rows),
                   key=lambda x: -(x["bearing_rad"] or 0))
    return {"by_scenario": group(lambda r: r["scenario"]), "by_size": group(lambda r: r["size"]),
            "by_scenario_size": group(lambda r: f"{r['scenario']} {r['size']}"),
            "top_dives_by_bearing": dives[:10],
            "top_dives_by_range": sorted(dives, key=lambda x: -(x["range_m"] or 0))[:10]}


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive
    from fishtrack.synth import SCENARIOS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, required=True, help="calibrate_fusion's stage-1 cache")
    ap.add_argument("--set", choices=("calibration", "held_out"), default="calibration")
    # round 12's set design by default (calibrate_fusion's options: the same specs)
    add_design_args(ap, seeds=2, held_seeds=2, sizes="160x120,320x240", seconds=(10.0, 10.0), more_seeds=2,
                    more_seconds=(10.0, 30.0))
    ap.add_argument("--causes", action="store_true", help="also the oracle substitutions (module docstring)")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "fusion_error_sources.json")
    args = ap.parse_args(argv)
    specs = design_specs(args, args.set)
    cfg = FusionConfig.video_tracking()
    rows, per_dive, items = [], [], []
    for spec in specs:
        cache = args.work / (spec["name"] + ".npz")
        if not cache.exists():
            continue
        z = np.load(cache, allow_pickle=False)
        a = {k: z[k] for k in z.files}
        dive = open_dive(args.work / spec["name"])
        d = from_stage1(spec["name"], dive, a, cfg)
        r = frame_sources(d, a, dive, cfg)
        if r["source"].size == 0:
            continue
        items.append((spec["name"], spec["scenario"], d, a, dive))
        r["scenario"] = spec["scenario"]
        r["size"] = f"{spec['size'][0]}x{spec['size'][1]}"
        r["name"] = spec["name"]
        rows.append(r)
        sh = shares([r])
        per_dive.append({"name": spec["name"], **sh})
        print(spec["name"], f"range {sh['range_m']['rmse'] * 100:.1f} cm, bearing "
              f"{np.degrees(sh['bearing_rad']['rmse']):.2f} deg", flush=True)
    mono = np.concatenate([r["mono_rel"] for r in rows])
    msd = np.concatenate([r["mono_sd_rel"] for r in rows])
    sin_h = np.concatenate([r["abs_sin_heading"] for r in rows])
    fin = np.isfinite(mono)
    bins = [(0.0, 0.5), (0.5, 0.8), (0.8, 0.95), (0.95, 1.01)]
    mono_rows = []
    for b0, b1 in bins:
        m = fin & (sin_h >= b0) & (sin_h < b1)
        if m.sum():
            mono_rows.append({"abs_sin_heading": [b0, b1], "frames": int(m.sum()),
                              "median_rel_error": float(np.median(mono[m])),
                              "median_abs_rel_error": float(np.median(np.abs(mono[m]))),
                              "median_rel_sd": float(np.median(msd[m]))})
    e_r = np.concatenate([r["e_range"] for r in rows])
    sd_r = np.concatenate([r["sd_range"] for r in rows])
    z = np.abs(e_r) / sd_r
    doc = {"set": args.set, "config": "FusionConfig.video_tracking(), smoothed, with sonar",
           "off_fish_lengths": OFF_FISH_LENGTHS, "near_s": NEAR_S, "end_s": END_S,
           "pooled": shares(rows),
           "by_scenario": {sc: shares([r for r in rows if r["scenario"] == sc])
                           for sc in SCENARIOS if any(r["scenario"] == sc for r in rows)},
           "monocular_on_fish": {"frames": int(fin.sum()), "median_abs_rel_error": float(np.median(np.abs(mono[fin]))),
                                 "by_abs_sin_heading": mono_rows},
           "range_band": {"median_sd_m": float(np.median(sd_r)), "median_abs_error_m": float(np.median(np.abs(e_r))),
                          "median_abs_error_over_sd": float(np.median(z)),
                          "share_within_1sd": float(np.mean(z <= 1)), "share_within_2sd": float(np.mean(z <= 2))},
           "carriers": carriers(rows), "dives": len(rows), "design": {k: v for k, v in vars(args).items()
                                                                     if k not in ("work", "out")},
           "per_dive": per_dive, "machine": machine_info()}
    if args.causes:
        doc["causes"] = causes(items, cfg)
        for k, v in doc["causes"]["oracles"].items():
            print(f"oracle {k}: range explained {v['range_m']['explained_share']:.3f} (RMSE "
                  f"{v['range_m']['rmse'] * 100:.1f} cm), bearing {v['bearing_rad']['explained_share']:.3f} "
                  f"({np.degrees(v['bearing_rad']['rmse']):.2f} deg)", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    p = doc["pooled"]
    for q in ("range_m", "bearing_rad"):
        print(q, {k: round(v["share_of_squared_error"] or 0, 3) for k, v in p[q]["by_source"].items()})
    print("mono", doc["monocular_on_fish"], "\nrange band", doc["range_band"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
