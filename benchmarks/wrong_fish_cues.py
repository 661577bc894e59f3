"""A wrong-fish cue between sonar contacts, per tracklet (issue 12, round 17).

``python -m benchmarks.wrong_fish_cues --work DIR [--set calibration|held_out]`` takes the
stage-1 cache of ``benchmarks.calibrate_fusion`` (round 16's set design by default: the same
options, only cached dives), fuses every dive with round 16's preset
(``FusionConfig.video_tracking(sonar_veto_reach_speed_mps=0.0)``: without this round's check) and
works on the veto's own unit, the **tracklet** (``fishtrack_jax.estimation.identity``):

1. **Census**: every tracklet with a row reaching the filter (valid, not vetoed; smoothed,
   with sonar) is *off* when more than half of those rows lie more than
   ``OFF_FISH_LENGTHS`` fish lengths from the true body centre (another fish, weed, rock),
   *on* when none does, else *mixed*; and *checked* (a contact's window holds its rows) or
   not, with the time from its ends to the nearest contact before and after. Per class: its
   tracklets, rows, off rows, and the share of the pooled squared bearing / range error on the
   frames of its rows; and the tracklet oracles (the fusion rerun without the off tracklets'
   rows — all, or the unchecked ones only — on the frames both score).
2. **Cues** per tracklet, none from the truth (higher = more likely off), their ROC area on
   all tracklets, the unchecked ones and the unchecked ones with ≥ 5 rows:
   ``reach_s`` / ``reach_o`` (reachability from the contacts, smoothed: all whole-window
   contacts; online: those before its first row; the margin median(s_i) − tol of
   ``identity.unreachable_frames`` at ``--reach-speed``), ``reach3d_s`` (the same with the
   monocular range: the 2-D distance in the camera's horizontal plane), ``loo_col_s`` /
   ``loo_col_o`` (continuity: the median column offset, fish lengths, of its rows from the
   track fused without them, smoothed / online), ``loo_z_s`` (that offset over the left-out
   track's column sd), ``loo_scale_s`` (|log(monocular range / the left-out track's camera
   distance)|), ``scale_rest`` (|log| of its median monocular range over the other rows'),
   ``one_minus_conf`` (1 − its median detection confidence), ``inv_length`` (1 / rows).
3. **Fusion figures** of that preset with each ``--variants`` override
   (default: the reachability check at a few speeds): pooled RMSE and 2σ coverage of range /
   bearing / depth, smoothed and online, with sonar; the dives inside 80–100 %; the tracked
   share; the off-fish and on-fish rows it newly vetoes; and the RMSE on the frames both the
   base and the variant score (a gain from frames no longer scored is not a gain).

Writes ``benchmarks/results/wrong_fish_cues.json`` (``--out``; the held-out set's look goes
under its own key when the file exists).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import numpy as np

from ._common import RESULTS, machine_info
from .calibrate_fusion import QUANTITIES, _run, add_design_args, design_specs, from_stage1, pooled, score, vetoed_frames
from .fusion_error_sources import OFF_FISH_LENGTHS
from .veto_cues import auc

CUES = ("reach_s", "reach_o", "reach3d_s", "loo_col_s", "loo_col_o", "loo_z_s", "loo_scale_s", "scale_rest",
        "one_minus_conf", "inv_length")
#: The default variants of step 3 (FusionConfig overrides on video_tracking()).
VARIANTS = {"reach_0.05": {"sonar_veto_reach_speed_mps": 0.05}, "reach_0.1": {"sonar_veto_reach_speed_mps": 0.1},
            "reach_0.15": {"sonar_veto_reach_speed_mps": 0.15}, "reach_0.2": {"sonar_veto_reach_speed_mps": 0.2},
            "reach_0.3": {"sonar_veto_reach_speed_mps": 0.3},
            "reach_0.1_rows5": {"sonar_veto_reach_speed_mps": 0.1, "sonar_veto_reach_rows": 5},
            "reach_0.1_rows20": {"sonar_veto_reach_speed_mps": 0.1, "sonar_veto_reach_rows": 20}}


def _identity(d, cfg, smooth: bool = True):
    from fishtrack_jax.estimation.identity import sonar_veto, video_tracklets

    width = round(2.0 * float(d.geometry.cx) + 1.0)
    if cfg.video_sonar_veto and d.c_t.size:
        return sonar_veto(d.time_s, d.xy, d.valid, d.c_t, d.c_r, d.c_b, d.c_bsd, d.geometry, width, cfg,
                          causal=not smooth, mono_range=d.mono_range)
    lab = video_tracklets(d.time_s, d.xy, d.valid, width, cfg)
    return lab, np.zeros(lab.shape, bool), np.zeros(lab.shape, bool)


def _errors(d, cfg, smooth: bool = True):
    frames, age = _run(d, cfg, smooth=smooth)
    ok = np.asarray(frames.valid, bool) & (age <= cfg.lost_after_s) & d.truth["visible"]
    e = {q: np.asarray(getattr(frames, q), float) - d.truth[q] for q in QUANTITIES}
    for q in QUANTITIES:
        ok &= np.isfinite(e[q])
    return ok, e, frames, age


def reach_margins(d, rows_mask, cfg, speed: float, rows: int, *, causal: bool = False, use_mono: bool = False) -> float:
    """The tracklet's reachability margin (the largest over the whole-window contacts of
    median(s_i) − tol, ``identity.unreachable_frames``; > 0: unreachable). ``causal``: only
    contacts before its first row, on its first ``rows`` rows. ``use_mono``: s_i is the
    distance in the camera's horizontal plane with the row's monocular range."""
    from fishtrack_jax.estimation.identity import contact_columns

    if not d.c_t.size or not rows_mask.any():
        return float("nan")
    w = cfg.sonar_veto_window_s
    whole = (d.c_t - w >= d.time_s.min()) & (d.c_t + w <= d.time_s.max())
    if not whole.any():
        return float("nan")
    u_c, x_c = contact_columns(d.c_r[whole], d.c_b[whole], d.geometry)
    c_t, c_bsd = d.c_t[whole], d.c_bsd[whole]
    f, cx = float(d.geometry.focal_px), float(d.geometry.cx)
    tol = np.maximum(cfg.sonar_veto_lengths * cfg.sonar_veto_fish_length_m, 2.0 * x_c * c_bsd)
    idx = np.flatnonzero(rows_mask)
    t, u, mono = d.time_s[idx], d.xy[idx, 0], d.mono_range[idx]
    best = float("nan")
    for j in range(c_t.size):
        if causal and c_t[j] > t[0]:
            continue
        dt = np.abs(t - c_t[j])
        if use_mono:
            with np.errstate(invalid="ignore"):
                s = np.hypot(mono * (u - cx) / f - x_c[j] * (u_c[j] - cx) / f, mono - x_c[j])
        else:
            s = x_c[j] * np.abs(u - u_c[j]) / f
        s = s - speed * dt
        near = (np.arange(min(rows, t.size)) if causal else np.argsort(dt, kind="stable")[:rows])
        v = s[near]
        v = v[np.isfinite(v)]
        if v.size:
            m = float(np.median(v) - tol[j])
            best = m if not np.isfinite(best) else max(best, m)
    return best


def dive_tracklets(name: str, scenario: str, d, dist, cfg, *, speed: float, rows: int, loo: bool = True) -> tuple:
    """One dive: its tracklet records (census and cues) and its base errors."""
    lab, vet, chk = _identity(d, cfg)
    ok, e, _, _ = _errors(d, cfg)
    w = cfg.sonar_veto_window_s
    off = dist > OFF_FISH_LENGTHS
    used_all = d.valid & ~vet & (lab >= 0)
    f, cx, cy = float(d.geometry.focal_px), float(d.geometry.cx), float(d.geometry.cy)
    out = []
    for k in np.unique(lab[lab >= 0]):
        m = lab == k
        used = m & ~vet
        idx = np.flatnonzero(m)
        t1, t2 = d.time_s[idx[0]], d.time_s[idx[-1]]
        before, after = d.c_t[d.c_t < t1 - w], d.c_t[d.c_t > t2 + w]
        n_used, n_off = int(used.sum()), int((used & off).sum())
        rec = {"dive": name, "scenario": scenario, "label": int(k), "rows": int(m.sum()), "rows_used": n_used,
               "off_rows_used": n_off, "vetoed_rows": int((m & vet).sum()), "checked": bool(chk[m].any()),
               "t_first": float(t1), "t_last": float(t2),
               "gap_before_s": float(t1 - before.max()) if before.size else None,
               "gap_after_s": float(after.min() - t2) if after.size else None,
               "class": ("fully_vetoed" if n_used == 0 else "off" if n_off > 0.5 * n_used else
                         "mixed" if n_off else "on"),
               "sse": {q: float(np.sum(e[q][used & ok] ** 2)) for q in QUANTITIES}}
        cues = {c: float("nan") for c in CUES}
        if n_used:
            cues["reach_s"] = reach_margins(d, used, cfg, speed, rows)
            cues["reach_o"] = reach_margins(d, used, cfg, speed, rows, causal=True)
            cues["reach3d_s"] = reach_margins(d, used, cfg, speed, rows, use_mono=True)
            mo = d.mono_range[used]
            rest = d.mono_range[used_all & ~m]
            mo, rest = mo[np.isfinite(mo)], rest[np.isfinite(rest)]
            if mo.size and rest.size:
                cues["scale_rest"] = float(abs(np.log(np.median(mo) / np.median(rest))))
            cues["one_minus_conf"] = float(1.0 - np.median(d.confidence[used]))
            cues["inv_length"] = 1.0 / n_used
            if loo:
                # continuity: the track fused without this tracklet's rows, at its rows
                dd = d._replace(valid=d.valid & ~used, xy=np.where(used[:, None], np.nan, d.xy))
                for mode, sm in (("s", True), ("o", False)):
                    try:
                        fr, age = _run(dd, cfg, smooth=sm)
                    except ValueError:  # no estimate left at all
                        continue
                    b = np.asarray(fr.bearing_rad, float)[used]
                    xc = np.asarray(fr.range_m, float)[used] * np.cos(b)
                    lpx = f * cfg.sonar_veto_fish_length_m / xc
                    du = np.abs(d.xy[used, 0] - (cx + f * np.tan(b)))
                    cues[f"loo_col_{mode}"] = float(np.nanmedian(du / lpx))
                    if mode == "s":
                        cues["loo_z_s"] = float(np.nanmedian(du / (f * np.asarray(fr.bearing_sd_rad, float)[used])))
                        with np.errstate(divide="ignore", invalid="ignore"):
                            lr = np.abs(np.log(d.mono_range[used] / xc))
                        cues["loo_scale_s"] = float(np.nanmedian(lr)) if np.isfinite(lr).any() else float("nan")
        rec["cues"] = cues
        out.append(rec)
    return out, (ok, e)


def census(tracklets: list[dict], sse_total: dict) -> dict:
    def status(x):
        if x["checked"]:
            return "checked"
        near = [g for g in (x["gap_before_s"], x["gap_after_s"]) if g is not None]
        g = min(near) if near else None
        return ("unchecked, no contact" if g is None else "unchecked, nearest contact <= 1 s" if g <= 1 else
                "unchecked, nearest contact 1-2 s" if g <= 2 else "unchecked, nearest contact 2-4 s" if g <= 4
                else "unchecked, nearest contact > 4 s")

    out = {}
    for key_fn, name in ((lambda x: x["class"], "by_class"), (lambda x: f"{x['class']} | {status(x)}", "by_class_status"),
                         (lambda x: f"{x['scenario']} | {x['class']}", "by_scenario_class")):
        g = {}
        for x in tracklets:
            r = g.setdefault(key_fn(x), {"tracklets": 0, "rows_used": 0, "off_rows_used": 0,
                                         **{f"{q}_share": 0.0 for q in ("range_m", "bearing_rad", "depth_m")}})
            r["tracklets"] += 1
            r["rows_used"] += x["rows_used"]
            r["off_rows_used"] += x["off_rows_used"]
            for q in QUANTITIES:
                r[f"{q}_share"] += x["sse"][q] / sse_total[q] if sse_total[q] else 0.0
        out[name] = dict(sorted(g.items()))
    lens = {c: [x["rows_used"] for x in tracklets if x["class"] == c] for c in ("on", "off", "mixed")}
    out["length_histogram"] = {"edges": [1, 2, 3, 5, 10, 30, 100, 10 ** 9],
                               **{c: np.histogram(v, [1, 2, 3, 5, 10, 30, 100, 10 ** 9])[0].tolist() for c, v in lens.items()}}
    return out


def cue_rocs(tracklets: list[dict]) -> dict:
    t = [x for x in tracklets if x["rows_used"] > 0]
    off = np.array([x["class"] == "off" for x in t])
    unchk = np.array([not x["checked"] for x in t])
    big = np.array([x["rows_used"] >= 5 for x in t])
    n_used = np.array([x["rows_used"] for x in t])
    n_off = np.array([x["off_rows_used"] for x in t])
    out = {"tracklets": len(t), "off": int(off.sum()), "unchecked": int(unchk.sum()),
           "unchecked_off": int((off & unchk).sum()), "unchecked_5_rows": int((unchk & big).sum()),
           "unchecked_5_rows_off": int((unchk & big & off).sum())}
    for c in CUES:
        v = np.array([x["cues"][c] for x in t], float)
        rec = {"auc_all": auc(v, off), "auc_unchecked": auc(v[unchk], off[unchk]),
               "auc_unchecked_5_rows": auc(v[unchk & big], off[unchk & big]),
               "finite_share": float(np.mean(np.isfinite(v)))}
        if c.startswith("reach"):
            flag = unchk & np.isfinite(v) & (v > 0)  # the rule's own threshold: unreachable
            rec["unchecked_flagged"] = {"off_tracklets": int((flag & off).sum()), "other_tracklets": int((flag & ~off).sum()),
                                        "off_rows": int(n_off[flag].sum()), "on_rows": int((n_used - n_off)[flag].sum())}
        out[c] = rec
    return out


def variant_figures(items, base, ov: dict, base_err: dict) -> dict:
    cfg = dataclasses.replace(base, **ov)
    res = {"overrides": ov}
    for mode, sm in (("smoothed_with_sonar", True), ("online_with_sonar", False)):
        p = pooled([score(d, cfg, smooth=sm) for _, _, d, _ in items])
        r = {q: {"rmse": p[q]["rmse"], "coverage_2sd": p[q]["coverage_2sd"], "frames": p[q]["frames"],
                 "share_of_dives_in_80_100": p[q]["per_dive_coverage"]["share_in_80_100"]} for q in QUANTITIES}
        r["tracked_share"] = p["tracked_share"]
        on_new = off_new = off_used = 0
        sq = {q: [0.0, 0.0, 0] for q in QUANTITIES}
        for (name, _, d, dist), be in zip(items, base_err[mode]):
            v, v0 = vetoed_frames(d, cfg, smooth=sm), vetoed_frames(d, base, smooth=sm)
            off = d.valid & (dist > OFF_FISH_LENGTHS)
            on_new += int((d.valid & v & ~v0 & ~off).sum())
            off_new += int((off & v & ~v0).sum())
            off_used += int((off & ~v).sum())
            ok, e, _, _ = _errors(d, cfg, smooth=sm)
            both = ok & be[0]
            for q in QUANTITIES:
                sq[q][0] += float(np.sum(be[1][q][both] ** 2))
                sq[q][1] += float(np.sum(e[q][both] ** 2))
                sq[q][2] += int(both.sum())
        r.update(on_fish_rows_newly_vetoed=on_new, off_fish_rows_newly_vetoed=off_new, off_fish_rows_used=off_used,
                 both_scored={q: {"frames": sq[q][2], "base_rmse": float(np.sqrt(sq[q][0] / max(sq[q][2], 1))),
                                  "rmse": float(np.sqrt(sq[q][1] / max(sq[q][2], 1)))} for q in QUANTITIES})
        res[mode] = r
    return res


def _fmt(name, mode, r) -> str:
    def one(q, scale):
        return f"{r[q]['rmse'] * scale:.3f} ({r[q]['coverage_2sd']:.1%})"

    return (f"{name} {mode}: range {one('range_m', 100)} cm, bearing {one('bearing_rad', 180 / np.pi)} deg, depth "
            f"{one('depth_m', 100)} cm, tracked {r['tracked_share']:.3f}; off rows vetoed +{r['off_fish_rows_newly_vetoed']}, "
            f"on +{r['on_fish_rows_newly_vetoed']}; both scored bearing {np.degrees(r['both_scored']['bearing_rad']['base_rmse']):.3f}"
            f" -> {np.degrees(r['both_scored']['bearing_rad']['rmse']):.3f}, range "
            f"{100 * r['both_scored']['range_m']['base_rmse']:.2f} -> {100 * r['both_scored']['range_m']['rmse']:.2f}")


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, required=True, help="calibrate_fusion's stage-1 cache")
    ap.add_argument("--set", choices=("calibration", "held_out"), default="calibration")
    # round 16's set design by default (calibrate_fusion's options: the same specs)
    add_design_args(ap, seeds=2, held_seeds=2, sizes="160x120,320x240", seconds=(10.0, 10.0), more_seeds=10,
                    more_seconds=(20.0, 60.0))
    ap.set_defaults(held_more_seeds=4, more_long_share=0.08, more_sweep_s="4,8")
    ap.add_argument("--reach-speed", type=float, default=0.1, help="the reachability cue's speed, m/s (step 2)")
    ap.add_argument("--reach-rows", type=int, default=10)
    ap.add_argument("--variants", default=None, help="JSON {name: FusionConfig overrides} for step 3 (default VARIANTS)")
    ap.add_argument("--no-loo", action="store_true", help="skip the left-out-track cues (one fusion per tracklet)")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "wrong_fish_cues.json")
    args = ap.parse_args(argv)
    t0 = time.process_time()
    # the reference: round 16's preset, i.e. video_tracking() without this round's check (so
    # the census counts what reaches the filter without it, and the variants add it)
    cfg = FusionConfig.video_tracking(sonar_veto_reach_speed_mps=0.0)
    items = []
    for spec in design_specs(args, args.set):
        cache = args.work / (spec["name"] + ".npz")
        if not cache.exists():
            continue
        z = np.load(cache, allow_pickle=False)
        a = {k: z[k] for k in z.files}
        dive = open_dive(args.work / spec["name"])
        d = from_stage1(spec["name"], dive, a, cfg)
        t = dive.truth[np.asarray(a["frame"], int)]
        true_xy = np.stack([np.asarray(t["x_px"], float), np.asarray(t["y_px"], float)], axis=1)
        dist = np.linalg.norm(d.xy - true_xy, axis=1) / np.maximum(np.asarray(t["length_px"], float), 1.0)
        items.append((spec["name"], spec["scenario"], d, dist))
    print(f"{len(items)} dives ({args.set})", flush=True)
    tracklets, base_err = [], {"smoothed_with_sonar": [], "online_with_sonar": []}
    for name, scenario, d, dist in items:
        tr, be = dive_tracklets(name, scenario, d, dist, cfg, speed=args.reach_speed, rows=args.reach_rows,
                                loo=not args.no_loo)
        tracklets += tr
        base_err["smoothed_with_sonar"].append(be)
        base_err["online_with_sonar"].append(_errors(d, cfg, smooth=False)[:2])
    sse_total = {q: float(sum(np.sum(e[q][ok] ** 2) for ok, e in base_err["smoothed_with_sonar"])) for q in QUANTITIES}
    doc = {"set": args.set, "dives": len(items), "config": "FusionConfig.video_tracking(sonar_veto_reach_speed_mps=0.0)",
           "off_fish_lengths": OFF_FISH_LENGTHS, "reach_speed_mps": args.reach_speed, "reach_rows": args.reach_rows,
           "design": {k: v for k, v in vars(args).items() if k not in ("work", "out", "variants")},
           "census": census(tracklets, sse_total), "cues": cue_rocs(tracklets)}
    for k, v in doc["census"]["by_class_status"].items():
        print(k, v, flush=True)
    for k in CUES:
        print(k, doc["cues"][k], flush=True)
    # the tracklet oracles: the off tracklets' used rows dropped (all / the unchecked ones)
    doc["oracles"] = {}
    for oname, sel in (("off_tracklets_dropped", lambda x: x["class"] == "off"),
                       ("unchecked_off_tracklets_dropped", lambda x: x["class"] == "off" and not x["checked"]),
                       ("off_rows_dropped", None)):
        sq = {q: [0.0, 0.0] for q in QUANTITIES}
        for (name, _, d, dist), (ok0, e0) in zip(items, base_err["smoothed_with_sonar"]):
            lab, vet, _ = _identity(d, cfg)
            if sel is None:
                drop = d.valid & (dist > OFF_FISH_LENGTHS)
            else:
                ks = [x["label"] for x in tracklets if x["dive"] == name and sel(x)]
                drop = np.isin(lab, ks) & ~vet & (lab >= 0)
            if not drop.any():
                ok, e = ok0, e0
            else:
                ok, e, _, _ = _errors(d._replace(valid=d.valid & ~drop, xy=np.where(drop[:, None], np.nan, d.xy)), cfg)
            both = ok & ok0
            for q in QUANTITIES:
                sq[q][0] += float(np.sum(e0[q][both] ** 2))
                sq[q][1] += float(np.sum(e[q][both] ** 2))
        doc["oracles"][oname] = {q: {"explained_share": 1.0 - sq[q][1] / sq[q][0] if sq[q][0] else None}
                                 for q in QUANTITIES}
        print("oracle", oname, doc["oracles"][oname], flush=True)
    variants = {"base": {}, **(json.loads(args.variants) if args.variants else VARIANTS)}
    doc["variants"] = {}
    for vname, ov in variants.items():
        doc["variants"][vname] = variant_figures(items, cfg, ov, base_err)
        for mode in ("smoothed_with_sonar", "online_with_sonar"):
            print(_fmt(vname, mode, doc["variants"][vname][mode]), flush=True)
    doc["tracklets"] = tracklets
    doc["cpu_s"] = time.process_time() - t0
    doc["machine"] = machine_info()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    full = json.loads(args.out.read_text()) if args.out.exists() else {}
    full[args.set] = doc
    args.out.write_text(json.dumps(full, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
