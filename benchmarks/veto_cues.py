"""What separates the off-fish video rows that reach the filter from the on-fish ones (issue 12, round 15).

``python -m benchmarks.veto_cues --work DIR`` takes the stage-1 cache of
``benchmarks.calibrate_fusion`` (the calibration dives by default, as
``benchmarks.fusion_error_sources``), fuses every dive with ``FusionConfig.video_tracking()``
and labels each video row that reaches the filter (valid, not vetoed) off the fish when it lies
more than half a fish length from the true body centre. For each cue the run has — all
computed from what a run sees, none from the truth —

* ``row_innov_L`` / ``col_innov_L``: |row| / |column| innovation of the online filter
  (z − h(x_pred)) in fish lengths at the predicted camera distance (the elevation the filter
  knows from before a slide, and the bearing);
* ``nis``: the row's normalised innovation squared (the preset's inflated S);
* ``scale_pred``: |log(monocular range / the filter's predicted camera distance)|;
* ``scale_tracklet``: |log(monocular range / the median of its tracklet's earlier rows)|;
* ``one_minus_conf``: 1 − the detection confidence;
* ``sonar_range``: |log(monocular range / the nearest contact's camera distance)| within 1 s;
* ``sonar_col_L``: |column − the nearest contact's projected column| in fish lengths, within 1 s;
* ``jump_L``: the step from the previous valid row, in fish lengths;
* ``motion_L``: |this row's innovation − the previous row's| (the image motion against the
  filter's predicted motion), in fish lengths;
* ``short_tracklet``: 1 / the tracklet's number of valid frames (all of it: offline);
* ``unchecked``: the row's tracklet is not checked by any contact (1) or checked (0);

it reports the ROC area (the probability that an off-fish row scores above an on-fish one) on
all rows, on the rows of checked (confirmed) tracklets and on the unchecked ones, and how much
of the bearing's (and range's) pooled squared error dropping the rows above the cue's
threshold at a 5 % and a 10 % on-fish false-alarm rate would explain (the smoothed fusion with
sonar rerun without them; ``fusion_error_sources --causes`` style: 1 − SSE left / SSE of the
base, on the frames both score), next to a perfect veto and the rules built (``RULES``). It
also lists every (contact, tracklet) check with its column offset and monocular range ratio,
and their ROC areas for the checks on the other object. Writes
``benchmarks/results/veto_cues.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from ._common import RESULTS, machine_info
from .calibrate_fusion import _spec, _stream, from_stage1, vetoed_frames
from .fusion_error_sources import OFF_FISH_LENGTHS, frame_errors

CUES = ("row_innov_L", "col_innov_L", "nis", "scale_pred", "scale_tracklet", "one_minus_conf",
        "sonar_range", "sonar_col_L", "jump_L", "motion_L", "short_tracklet", "unchecked")
#: The veto rules built in round 15, measured as the fusion runs them (``--causes`` style).
RULES = {"range_check": {"sonar_veto_range_log": 0.3},
         "range_check+cut_range_only": {"sonar_veto_range_log": 0.3, "sonar_veto_cut_range_only": True},
         "range_check+cut_range_only+rivals": {"sonar_veto_range_log": 0.3, "sonar_veto_cut_range_only": True,
                                               "sonar_veto_rivals": True},
         "rivals": {"sonar_veto_rivals": True}}
#: On-fish false-alarm rates at which each cue's "explained" share is measured.
FALSE_ALARM = (0.05, 0.10)


def auc(score: np.ndarray, label: np.ndarray) -> float | None:
    """ROC area of ``score`` for ``label`` (Mann–Whitney, ties half); NaN scores dropped."""
    ok = np.isfinite(score)
    s, y = score[ok], label[ok].astype(bool)
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return None
    from scipy.stats import rankdata

    r = rankdata(s)
    return float((r[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def dive_cues(d, a, dive, cfg) -> dict:
    """Per video row that reaches the filter: its cues, its off-fish label, its tracklet."""
    from fishtrack_jax import estimation as est
    from fishtrack_jax.estimation.identity import contact_columns, sonar_veto

    n = len(d.time_s)
    t = dive.truth[np.asarray(a["frame"], int)]
    true_xy = np.stack([np.asarray(t["x_px"], float), np.asarray(t["y_px"], float)], axis=1)
    length_true = np.maximum(np.asarray(t["length_px"], float), 1.0)
    veto = vetoed_frames(d, cfg, smooth=True)
    used = d.valid & ~veto
    off = used & (np.linalg.norm(d.xy - true_xy, axis=1) / length_true > OFF_FISH_LENGTHS)
    width = round(2.0 * float(d.geometry.cx) + 1.0)
    ident = sonar_veto(d.time_s, d.xy, d.valid, d.c_t, d.c_r, d.c_b, d.c_bsd, d.geometry, width, cfg, causal=False)
    lab = ident.tracklet
    # the online filter's prediction at each row
    s = _stream(d, cfg, smooth=False)
    _, out, _ = est.run_ekf(s, d.geometry, cfg, n_frames=n, smooth=False)
    fr = np.asarray(s.frame)
    kind = np.asarray(s.kind)
    inn = np.asarray(out.innovation, float)
    z = np.asarray(s.z, float)
    nis = np.asarray(out.nis, float)
    focal = float(d.geometry.focal_px)
    L = cfg.sonar_veto_fish_length_m
    cam = (fr >= 0) & (kind != est.KIND_SONAR)
    innov = np.full((n, 3), np.nan)
    innov[fr[cam]] = inn[cam]
    nis_f = np.full(n, np.nan)
    nis_f[fr[cam]] = nis[cam]
    # predicted camera distance: from the camera+range rows (D − innovation); elsewhere the
    # last one before (the filter's range changes slowly)
    d_pred = np.full(n, np.nan)
    cr = cam & (kind == est.KIND_CAMERA_RANGE)
    d_pred[fr[cr]] = z[cr, 2] - inn[cr, 2]
    idx = np.where(np.isfinite(d_pred), np.arange(n), 0)
    np.maximum.accumulate(idx, out=idx)
    d_pred_f = np.where(np.isfinite(d_pred[idx]), d_pred[idx], np.nan)
    lpx = focal * L / np.where(np.isfinite(d_pred_f), d_pred_f, np.nan)
    cues = {k: np.full(n, np.nan) for k in CUES}
    cues["row_innov_L"] = np.abs(innov[:, 1]) / lpx
    cues["col_innov_L"] = np.abs(innov[:, 0]) / lpx
    cues["nis"] = nis_f
    with np.errstate(divide="ignore", invalid="ignore"):
        cues["scale_pred"] = np.abs(np.log(d.mono_range / d_pred_f))
    # scale against the tracklet's earlier rows (causal median)
    for k in np.unique(lab[lab >= 0]):
        rows = np.flatnonzero(lab == k)
        m = d.mono_range[rows]
        for j, r in enumerate(rows):
            prev = m[:j][np.isfinite(m[:j])]
            if prev.size >= 2 and np.isfinite(m[j]):
                cues["scale_tracklet"][r] = abs(np.log(m[j] / np.median(prev)))
        cues["short_tracklet"][rows] = 1.0 / rows.size
    cues["one_minus_conf"] = 1.0 - d.confidence
    if d.c_t.size:
        u_c, x_c = contact_columns(d.c_r, d.c_b, d.geometry)
        j = np.argmin(np.abs(d.time_s[:, None] - d.c_t[None, :]), axis=1)
        near = np.abs(d.time_s - d.c_t[j]) <= 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            cues["sonar_range"] = np.where(near, np.abs(np.log(d.mono_range / x_c[j])), np.nan)
            cues["sonar_col_L"] = np.where(near, np.abs(d.xy[:, 0] - u_c[j]) / (focal * L / x_c[j]), np.nan)
    vrows = np.flatnonzero(d.valid)
    jump = np.full(n, np.nan)
    motion = np.full(n, np.nan)
    if vrows.size > 1:
        jump[vrows[1:]] = np.linalg.norm(d.xy[vrows[1:]] - d.xy[vrows[:-1]], axis=1)
        motion[vrows[1:]] = np.linalg.norm(innov[vrows[1:], :2] - innov[vrows[:-1], :2], axis=1)
    cues["jump_L"] = jump / lpx
    cues["motion_L"] = motion / lpx
    cues["unchecked"] = (~ident.checked).astype(float)
    # the (contact, tracklet) checks of whole-window contacts: the column offset and the
    # monocular range's log ratio to the contact's camera distance (medians over the window)
    checks = []
    if d.c_t.size:
        w_s = cfg.sonar_veto_window_s
        whole = (d.c_t - w_s >= d.time_s.min()) & (d.c_t + w_s <= d.time_s.max())
        for i in range(d.c_t.size):
            win = d.valid & (np.abs(d.time_s - d.c_t[i]) <= w_s)
            for k in np.unique(lab[win]):
                r = np.flatnonzero(win & (lab == k))
                m = d.mono_range[r]
                m = m[np.isfinite(m)]
                checks.append({"contact": i, "tracklet": int(k), "whole_window": bool(whole[i]), "rows": int(r.size),
                               "mono_rows": int(m.size),
                               "col_offset_L": float(np.median(np.abs(d.xy[r, 0] - u_c[i])) / (focal * L / x_c[i])),
                               "log_range_ratio": float(np.log(np.median(m) / x_c[i])) if m.size else None,
                               "off_share": float(np.mean(off[r] | (d.valid[r] & (np.linalg.norm(
                                   d.xy[r] - true_xy[r], axis=1) / length_true[r] > OFF_FISH_LENGTHS))))})
    return {"cues": {k: v[used] for k, v in cues.items()}, "off": off[used], "checked": ident.checked[used],
            "used_idx": np.flatnonzero(used), "off_full": off, "tracklet": lab[used], "checks": checks}


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive
    from fishtrack.synth import SCENARIOS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, required=True, help="calibrate_fusion's stage-1 cache")
    ap.add_argument("--set", choices=("calibration", "held_out"), default="calibration")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--more-seeds", type=int, default=2)
    ap.add_argument("--sizes", default="160x120,320x240")
    ap.add_argument("--more-seconds-max", type=float, default=30.0)
    ap.add_argument("--no-explain", action="store_true", help="only the ROC areas")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "veto_cues.json")
    args = ap.parse_args(argv)
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    base = 1000 if args.set == "calibration" else 2000
    specs = ([_spec(sc, base + i, sz, 10.0, 10.0) for sc in SCENARIOS for sz in sizes for i in range(args.seeds)]
             + [_spec(sc, base + i, sz, 10.0, args.more_seconds_max)
                for sc in SCENARIOS for sz in sizes for i in range(args.seeds, args.seeds + args.more_seeds)])
    cfg = FusionConfig.video_tracking()
    items = []
    for spec in specs:
        cache = args.work / (spec["name"] + ".npz")
        if not cache.exists():
            continue
        zz = np.load(cache, allow_pickle=False)
        a = {k: zz[k] for k in zz.files}
        dive = open_dive(args.work / spec["name"])
        d = from_stage1(spec["name"], dive, a, cfg)
        if not d.valid.any():
            continue
        items.append((spec["name"], d, dive_cues(d, a, dive, cfg)))
        print(spec["name"], int(items[-1][2]["off"].sum()), "off of", items[-1][2]["off"].size, flush=True)
    off = np.concatenate([c["off"] for _, _, c in items])
    chk = np.concatenate([c["checked"] for _, _, c in items])
    doc = {"set": args.set, "rows": int(off.size), "off_fish_rows": int(off.sum()),
           "off_fish_rows_checked": int((off & chk).sum()), "off_fish_rows_unchecked": int((off & ~chk).sum()),
           "cues": {}}
    for k in CUES:
        v = np.concatenate([c["cues"][k] for _, _, c in items])
        on_v = v[~off & np.isfinite(v)]
        rec = {"auc_all": auc(v, off), "auc_checked": auc(v[chk], off[chk]), "auc_unchecked": auc(v[~chk], off[~chk]),
               "finite_share": float(np.mean(np.isfinite(v))),
               "median_on": float(np.median(on_v)) if on_v.size else None,
               "median_off": float(np.nanmedian(v[off])) if np.isfinite(v[off]).any() else None}
        for fa in FALSE_ALARM:
            thr = float(np.quantile(on_v, 1.0 - fa)) if on_v.size else np.inf
            flag = np.isfinite(v) & (v > thr)
            rec[f"at_{fa:g}"] = {"threshold": thr, "off_caught": int((flag & off).sum()),
                                 "on_dropped": int((flag & ~off).sum())}
        doc["cues"][k] = rec
        print(k, {kk: (round(vv, 3) if isinstance(vv, float) else vv) for kk, vv in rec.items()
                  if kk.startswith("auc")}, rec["at_0.05"], flush=True)
    chks = [dict(c, dive=name) for name, _, cc in items for c in cc["checks"]]
    doc["checks"] = {"all": chks}
    for sel_name, sel in (("whole_window", lambda c: c["whole_window"]),
                          ("whole_window_min4_rows", lambda c: c["whole_window"] and c["mono_rows"] >= 4)):
        cs = [c for c in chks if sel(c) and c["log_range_ratio"] is not None]
        lab_ = np.array([c["off_share"] > 0.5 for c in cs])
        lr_ = np.abs(np.array([c["log_range_ratio"] for c in cs]))
        col_ = np.array([c["col_offset_L"] for c in cs])
        doc["checks"][sel_name] = {
            "n": len(cs), "off_target": int(lab_.sum()),
            "auc_abs_log_range": auc(lr_, lab_), "auc_col_offset": auc(col_, lab_),
            "auc_joint": auc(np.maximum(lr_ / 0.3, col_ / 0.5), lab_),
            "on_target_max_abs_log_range": float(lr_[~lab_].max()) if (~lab_).any() else None,
            "off_target_abs_log_range": sorted(float(x) for x in lr_[lab_])}
        print("checks", sel_name, {k: v for k, v in doc["checks"][sel_name].items()}, flush=True)
    if not args.no_explain:
        base_rows = [frame_errors(d, cfg) for _, d, _ in items]

        def explained(drop_fn) -> dict:
            sse_b = sse_r_b = sse = sse_r = 0.0
            for (name, d, c), (er0, eb0, ok0) in zip(items, base_rows):
                drop = drop_fn(d, c)
                dd = d._replace(valid=d.valid & ~drop, xy=np.where(drop[:, None], np.nan, d.xy))
                er, eb, ok = frame_errors(dd, cfg)
                m = ok0 & ok
                sse_b += float(np.sum(eb0[m] ** 2)); sse += float(np.sum(eb[m] ** 2))
                sse_r_b += float(np.sum(er0[m] ** 2)); sse_r += float(np.sum(er[m] ** 2))
            return {"bearing_explained": 1.0 - sse / sse_b, "range_explained": 1.0 - sse_r / sse_r_b}

        doc["explained"] = {"perfect_veto": explained(lambda d, c: c["off_full"])}
        # the rules built (round 15), each as the fusion runs it (its veto in place of the preset's)
        import dataclasses

        for rname, ov in RULES.items():
            rc = dataclasses.replace(cfg, **ov)
            sse_b = sse = sse_r_b = sse_r = 0.0
            off_left = on_lost = 0
            for (name, d, c), (er0, eb0, ok0) in zip(items, base_rows):
                er, eb, ok = frame_errors(d, rc)
                m = ok0 & ok
                sse_b += float(np.sum(eb0[m] ** 2)); sse += float(np.sum(eb[m] ** 2))
                sse_r_b += float(np.sum(er0[m] ** 2)); sse_r += float(np.sum(er[m] ** 2))
                v = vetoed_frames(d, rc)
                off_left += int((c["off_full"] & ~v).sum())
                on_lost += int((d.valid & v & ~c["off_full"] & ~vetoed_frames(d, cfg)).sum())
            doc["explained"][f"rule:{rname}"] = {"overrides": ov, "bearing_explained": 1.0 - sse / sse_b,
                                                 "range_explained": 1.0 - sse_r / sse_r_b,
                                                 "off_fish_rows_left": off_left, "on_fish_rows_newly_vetoed": on_lost}
            print("rule", rname, doc["explained"][f"rule:{rname}"], flush=True)
        print("perfect veto", doc["explained"]["perfect_veto"], flush=True)
        for k in CUES:
            for fa in FALSE_ALARM:
                thr = doc["cues"][k][f"at_{fa:g}"]["threshold"]

                def drop_fn(d, c, k=k, thr=thr):
                    out = np.zeros(len(d.time_s), bool)
                    v = c["cues"][k]
                    out[c["used_idx"]] = np.isfinite(v) & (v > thr)
                    return out

                doc["explained"][f"{k}@{fa:g}"] = explained(drop_fn)
                print(k, fa, doc["explained"][f"{k}@{fa:g}"], flush=True)
    doc["machine"] = machine_info()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
