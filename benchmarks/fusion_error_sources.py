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
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from ._common import RESULTS, machine_info
from .calibrate_fusion import QUANTITIES, _spec, _stream, from_stage1, vetoed_frames

#: A video row farther than this many fish lengths from the true body centre is off the fish
#: (the veto's own tolerance is half a length).
OFF_FISH_LENGTHS = 0.5
#: A frame this close to an off-fish row is attributed to it (the smoother's reach).
NEAR_S = 0.5
#: The recording's ends, where the smoother is one-sided.
END_S = 1.0
SOURCES = ("video_off_fish", "near_off_fish", "vetoed_on_fish", "end", "sonar_only", "video_on_fish")


def frame_sources(d, a, dive, cfg) -> dict:
    """One dive: per scored frame its source, range and bearing error, sds and monocular data."""
    from fishtrack_jax import estimation as est

    n = len(d.time_s)
    s = _stream(d, cfg)
    frames, filtered, _ = est.run_ekf(s, d.geometry, cfg, n_frames=n, smooth=True)
    age = np.asarray(est.confirmation_age(s, filtered, n_frames=n, two_sided=True))
    ok = np.asarray(frames.valid, bool) & (age <= cfg.lost_after_s) & d.truth["visible"]
    t = dive.truth[np.asarray(a["frame"], int)]
    true_xy = np.stack([np.asarray(t["x_px"], float), np.asarray(t["y_px"], float)], axis=1)
    length = np.maximum(np.asarray(t["length_px"], float), 1.0)
    vetoed = vetoed_frames(d, cfg)
    used = d.valid & ~vetoed
    dist = np.linalg.norm(d.xy - true_xy, axis=1) / length
    off = used & (dist > OFF_FISH_LENGTHS)
    on = used & ~off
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
    ap.add_argument("--seconds-min", type=float, default=10.0)
    ap.add_argument("--seconds-max", type=float, default=10.0)
    ap.add_argument("--more-seconds-min", type=float, default=10.0)
    ap.add_argument("--more-seconds-max", type=float, default=30.0)
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "fusion_error_sources.json")
    args = ap.parse_args(argv)
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    base = 1000 if args.set == "calibration" else 2000
    specs = ([_spec(sc, base + i, sz, args.seconds_min, args.seconds_max)
              for sc in SCENARIOS for sz in sizes for i in range(args.seeds)]
             + [_spec(sc, base + i, sz, args.more_seconds_min, args.more_seconds_max)
                for sc in SCENARIOS for sz in sizes for i in range(args.seeds, args.seeds + args.more_seeds)])
    cfg = FusionConfig.video_tracking()
    rows, per_dive = [], []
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
        r["scenario"] = spec["scenario"]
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
           "per_dive": per_dive, "machine": machine_info()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    p = doc["pooled"]
    for q in ("range_m", "bearing_rad"):
        print(q, {k: round(v["share_of_squared_error"] or 0, 3) for k, v in p[q]["by_source"].items()})
    print("mono", doc["monocular_on_fish"], "\nrange band", doc["range_band"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
