"""Fit the video paths' detection confidence and judge it on held-out dives (issue 12).

``python -m benchmarks.calibrate_confidence ROOT`` (ROOT as for
``benchmarks.confidence_dives``, whose dives it writes when missing):

1. runs the Gabor path (JAX backend, ``FeatureConfig.tuned()``) over every frame of the
   calibration and held-out dives and caches, per dive, the observations, the cues of
   :mod:`fishtrack.confidence` and the truth (``ROOT/cache/<set>/<dive>_gabor.npz``);
   with ``--sift``, the SIFT tracker too (dives with the fish only: it needs a first box);
2. labels each frame: the path's own valid observation lies within
   ``ConfidenceConfig.label_radius_fraction`` × length of the true body centre;
3. fits the logistic maps on the calibration set (``fishtrack.confidence.fit_logistic``),
   picks each path's threshold there by the rule (the smallest of 0.5, 0.55, … 0.95 whose
   kept frames are on the fish in ≥ 90 % of cases, ``rule_threshold``) and prints them as
   ``ConfidenceConfig`` fields;
4. on the held-out set: the reliability diagram (numbers and
   ``benchmarks/results/confidence_reliability_<method><tag>.png``), the share of no-fish
   frames left valid, and the image-position error table of the Gabor path (side-on, fully
   visible frames; median |error| / length and the mean error vector per heading bin), with
   the calibration set's reliability table and threshold grid beside them for comparison,
   written to ``benchmarks/results/confidence<_sift with --only-sift><tag>.json``.

``--weights current`` judges the weights already in ``ConfidenceConfig`` instead of the
freshly fitted ones (to re-check a committed calibration).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from benchmarks.confidence_dives import FISH_SCENARIOS, SEEDS, dive_specs, make_set

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
_OBS_KEYS = ("valid", "position_xy", "tail_line", "body_line", "intersection_xy",
             "tail_span_px", "body_width_px", "evidence", "orientation_rad")
_TRUTH_KEYS = ("visible", "x_px", "y_px", "length_px", "heading_rad", "side_on",
               "fully_visible", "body_x0", "body_y0", "body_x1", "body_y1")


def _truth(dive) -> dict[str, np.ndarray]:
    t = dive.truth
    return {k: np.asarray(t[k], np.float64) for k in _TRUTH_KEYS}


def gabor_cache(dive_dir: pathlib.Path, cache: pathlib.Path, feature_config=None) -> dict:
    """The Gabor path's observations and cues for every frame of one dive (cached)."""
    from fishtrack.backends import get
    from fishtrack.confidence import gabor_cues
    from fishtrack.core.config.features import FeatureConfig
    from fishtrack.dive import open_dive

    if cache.is_file():
        return dict(np.load(cache))
    cfg = feature_config or FeatureConfig.tuned()
    ops = get("jax")
    dive = open_dive(dive_dir)
    parts: dict[str, list] = {}
    for batch in dive.frames(16):
        frames = batch.frames
        m = len(frames)
        if m < 16:  # one jit shape for the whole set
            frames = np.concatenate([frames, np.zeros((16 - m,) + frames.shape[1:],
                                                      frames.dtype)])
        obs = ops.extract_features(frames, cfg)._asdict()
        for k in _OBS_KEYS:
            parts.setdefault(k, []).append(np.asarray(obs[k])[:m])
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out["cues"] = gabor_cues(out, dive.metadata.camera.width)
    out.update({f"truth_{k}": v for k, v in _truth(dive).items()})
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **out)
    return out


def sift_cache(dive_dir: pathlib.Path, cache: pathlib.Path) -> dict | None:
    """The SIFT tracker's columns and cues for one dive with the fish (cached); None
    for a dive without it."""
    from fishtrack.confidence import sift_cues
    from fishtrack.dive import open_dive
    from fishtrack.sift_tracker import track_sift
    from fishtrack.tracker import RUN_SIFT_DETECTOR

    if cache.is_file():
        return dict(np.load(cache))
    dive = open_dive(dive_dir)
    truth = dive.truth
    vis = np.flatnonzero(truth["visible"].astype(bool))
    if vis.size == 0:
        return None
    res = None
    # the tracker starts on the first visible frame whose true box it can initialise on (a
    # murky frame's box may hold too few keypoints and too little texture): up to
    # SIFT_INIT_TRIES visible frames, SIFT_INIT_STEP apart
    for first in vis[:SIFT_INIT_TRIES * SIFT_INIT_STEP:SIFT_INIT_STEP]:
        first = int(first)
        r = truth[first]
        box = (float(r["bbox_x"]), float(r["bbox_y"]), float(r["bbox_w"]), float(r["bbox_h"]))
        try:
            # the detector fishtrack.track(method="sift") runs, whose cues the map is fed
            res = track_sift(dive.frames(16, start=first), box, fps=dive.metadata.fps,
                             init_point=(float(r["x_px"]), float(r["y_px"])),
                             detector=RUN_SIFT_DETECTOR)
            break
        except ValueError as e:
            if "SiftTracker.init" not in str(e):
                raise
            print(f"{dive_dir}: frame {first}: {e}; trying a later frame", file=sys.stderr, flush=True)
    if res is None:
        return None
    cols = res.columns
    n = dive.n_frames

    def pre(a, fill):
        a = np.asarray(a, np.float64)
        return np.concatenate([np.full(first, fill), a])[:n]

    out = {k: pre(cols[k], 0.0 if k in ("valid", "lost", "n_inliers", "n_matches",
                                         "confidence") else np.nan)
           for k in ("valid", "x_px", "y_px", "n_inliers", "n_matches", "confidence", "lost")}
    out["valid"] = out["valid"].astype(bool)
    out["cues"] = sift_cues(out)
    out.update({f"truth_{k}": v for k, v in _truth(dive).items()})
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **out)
    return out


#: How many visible frames the SIFT calibration tries to start the tracker on, and their step.
SIFT_INIT_TRIES = 5
SIFT_INIT_STEP = 5


def labels_of(pos: np.ndarray, valid: np.ndarray, d: dict, radius_fraction: float) -> np.ndarray:
    """1 where the valid observation lies within radius × length of the true body centre."""
    tx, ty = d["truth_x_px"], d["truth_y_px"]
    err = np.hypot(pos[:, 0] - tx, pos[:, 1] - ty)
    on = (d["truth_visible"] > 0) & np.isfinite(err) & (err <= radius_fraction * d["truth_length_px"])
    return (valid & on).astype(np.float64)


def position_table(sets: list[dict], n_bins: int = 8) -> dict:
    """Image-position error of the Gabor path on side-on, fully visible frames where it is
    valid and on the fish: median |error| / length, and the mean error vector per heading
    bin (pixels and fraction of length; along the body towards the head and across it)."""
    rows = []
    for d in sets:
        sel = (d["valid"].astype(bool) & (d["truth_side_on"] > 0) & (d["truth_fully_visible"] > 0))
        pos = d["position_xy"].astype(np.float64)
        ex = pos[:, 0] - d["truth_x_px"]
        ey = pos[:, 1] - d["truth_y_px"]
        L = d["truth_length_px"]
        on = np.hypot(ex, ey) <= 0.25 * L  # a detection elsewhere is a miss, not a bias
        hx = d["truth_body_x0"] - d["truth_body_x1"]
        hy = d["truth_body_y0"] - d["truth_body_y1"]
        hn = np.maximum(np.hypot(hx, hy), 1e-9)
        along = (ex * hx + ey * hy) / hn
        across = (-ex * hy + ey * hx) / hn
        k = sel & on
        rows.append(np.stack([ex[k], ey[k], L[k], d["truth_heading_rad"][k], along[k],
                              across[k]], axis=1))
    a = np.concatenate(rows) if rows else np.zeros((0, 6))
    if len(a) == 0:
        return {"n": 0}
    ex, ey, L, hd, along, across = a.T
    rel = np.hypot(ex, ey) / L
    edges = np.linspace(-np.pi, np.pi, n_bins + 1)
    idx = np.clip(np.digitize(hd, edges[1:-1]), 0, n_bins - 1)
    bins = []
    for b in range(n_bins):
        m = idx == b
        if m.sum() < 5:
            continue
        mx, my = float(np.mean(ex[m] / L[m])), float(np.mean(ey[m] / L[m]))
        bins.append({"heading_deg": [float(np.degrees(edges[b])), float(np.degrees(edges[b + 1]))],
                     "n": int(m.sum()), "mean_err_px": [float(ex[m].mean()), float(ey[m].mean())],
                     "mean_offset_frac_L": float(np.hypot(mx, my)),
                     "mean_along_frac_L": float(np.mean(along[m] / L[m])),
                     "mean_across_frac_L": float(np.mean(across[m] / L[m])),
                     "median_abs_frac_L": float(np.median(rel[m]))})
    return {"n": int(len(a)), "median_abs_frac_L": float(np.median(rel)),
            "median_abs_px": float(np.median(np.hypot(ex, ey))),
            "mean_length_px": float(np.mean(L)),
            "max_bin_mean_offset_frac_L": max(b["mean_offset_frac_L"] for b in bins),
            "bins": bins}


def _plot(table: dict, path: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    c = np.asarray(table["count"])
    m = c > 0
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect")
    ax.plot(np.asarray(table["mean_predicted"])[m], np.asarray(table["observed"])[m], "o-",
            label=f"held-out (ECE {table['ece']:.3f})")
    for x, y, n in zip(np.asarray(table["mean_predicted"])[m], np.asarray(table["observed"])[m], c[m]):
        ax.annotate(str(int(n)), (x, y), fontsize=7, xytext=(3, -8), textcoords="offset points")
    ax.set_xlabel("predicted confidence")
    ax.set_ylabel("observed frequency on the fish")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: The SIFT tracker needs a first box, so its calibration uses the dives with the fish: every
#: scenario and every seed of each set (the tracker runs at 30-90 frames/s now; round 12's
#: first run, at 1-2 frames/s, used 4 scenarios and the first seeds only).
SIFT_SCENARIOS = FISH_SCENARIOS
SIFT_SEEDS = {"calibration": len(SEEDS["calibration"]), "heldout": len(SEEDS["heldout"])}

#: The thresholds the calibration rule picks from (ConfidenceConfig's docstring).
THRESHOLD_GRID = tuple(round(0.5 + 0.05 * k, 2) for k in range(10))
#: The rule: the smallest threshold whose valid frames are on the fish in at least this
#: share of cases on the calibration set.
THRESHOLD_PRECISION = 0.9


def rule_threshold(p: np.ndarray, labels: np.ndarray, grid=THRESHOLD_GRID,
                   precision: float = THRESHOLD_PRECISION) -> dict:
    """The smallest threshold of ``grid`` whose kept frames (``p >= t``) are on the fish in
    at least ``precision`` of cases, with the precision and the share of on-fish frames kept
    at every threshold of the grid (``threshold`` None when none reaches it)."""
    p, labels = np.asarray(p, np.float64), np.asarray(labels, np.float64)
    rows, chosen = [], None
    n_on = max(float(labels.sum()), 1.0)
    for t in grid:
        kept = p >= t
        prec = float(labels[kept].mean()) if kept.any() else float("nan")
        rows.append({"threshold": t, "kept": int(kept.sum()), "precision": prec,
                     "recall": float(labels[kept].sum() / n_on)})
        if chosen is None and kept.any() and prec >= precision:
            chosen = t
    return {"threshold": chosen, "precision_target": precision, "grid": rows}


def _collect(root: pathlib.Path, which: str, method: str) -> list[tuple[str, dict]]:
    paths = make_set(root, which)
    out = []
    for (name, sc, seed, fish), path in zip(dive_specs(which), paths):
        if method == "sift" and (not fish or sc not in SIFT_SCENARIOS
                                 or seed not in SEEDS[which][:SIFT_SEEDS[which]]):
            continue
        cache = root / "cache" / which / f"{name}_{method}.npz"
        d = gabor_cache(path, cache) if method == "gabor" else sift_cache(path, cache)
        if d is not None:
            out.append((name, d))
        print(f"{which} {method} {name}", file=sys.stderr, flush=True)
    return out


def _pos(d: dict, method: str) -> np.ndarray:
    if method == "gabor":
        return d["position_xy"].astype(np.float64)
    return np.stack([d["x_px"], d["y_px"]], axis=1)


def calibrate(root: pathlib.Path, method: str, use_current: bool) -> dict:
    from fishtrack.confidence import fit_logistic, logistic, reliability_table
    from fishtrack.core.config.features import ConfidenceConfig

    cc = ConfidenceConfig()
    r = cc.label_radius_fraction
    cal = _collect(root, "calibration", method)
    held = _collect(root, "heldout", method)

    def stack(dives):
        X, y, v, nofish = [], [], [], []
        for name, d in dives:
            valid = d["valid"].astype(bool)
            X.append(d["cues"][valid])
            y.append(labels_of(_pos(d, method), valid, d, r)[valid])
            v.append(valid)
            nofish.append(np.full(len(valid), "nofish" in name))
        return np.concatenate(X), np.concatenate(y), np.concatenate(v), np.concatenate(nofish)

    Xc, yc, _, _ = stack(cal)
    if use_current:
        w = np.asarray(cc.gabor_weights if method == "gabor" else cc.sift_weights)
        b = cc.gabor_bias if method == "gabor" else cc.sift_bias
    else:
        w, b = fit_logistic(Xc, yc, l2=1e-3)
    current_thr = cc.gabor_threshold if method == "gabor" else cc.sift_threshold
    rule = rule_threshold(logistic(Xc, w, b), yc)
    # --weights current re-checks the shipped numbers, threshold included; a fit is judged
    # at the threshold the rule picks for it on the calibration set (never on the held-out)
    thr = current_thr if use_current or rule["threshold"] is None else rule["threshold"]
    Xh, yh, vh, nf = stack(held)
    ph = logistic(Xh, w, b)
    table = reliability_table(ph, yh)
    n_all = len(vh)
    out = {
        "method": method, "weights": [float(x) for x in w], "bias": float(b),
        "threshold": thr,
        "calibration": {"seeds": list(SEEDS["calibration"]), "valid_frames": int(len(yc)),
                        "on_fish": int(yc.sum()), "threshold_rule": rule},
        "heldout": {"seeds": list(SEEDS["heldout"]), "frames": int(n_all),
                    "valid_frames": int(len(yh)), "on_fish": int(yh.sum()),
                    "reliability": table},
    }
    # Per-frame validity before/after the threshold on the held-out dives.
    per = {}
    for name, d in held:
        valid = d["valid"].astype(bool)
        p = np.where(valid, logistic(d["cues"], w, b), 0.0)
        lab = labels_of(_pos(d, method), valid, d, r)
        kept = valid & (p >= thr)
        per[name] = {"frames": int(len(valid)), "valid_before": float(valid.mean()),
                     "valid_after": float(kept.mean()),
                     "precision_before": float(lab[valid].mean()) if valid.any() else None,
                     "precision_after": float(lab[kept].mean()) if kept.any() else None,
                     "recall_after": float(kept[lab > 0].mean()) if (lab > 0).any() else None}
    out["heldout"]["per_dive"] = per
    out["calibration"]["reliability"] = reliability_table(logistic(Xc, w, b), yc)
    nof = [v for k, v in per.items() if "nofish" in k]
    if nof:
        out["heldout"]["nofish_valid_before"] = float(np.mean([v["valid_before"] for v in nof]))
        out["heldout"]["nofish_valid_after"] = float(np.mean([v["valid_after"] for v in nof]))
    if method == "gabor":
        out["heldout"]["position_error"] = position_table([d for _, d in held])
        out["calibration"]["position_error"] = position_table([d for _, d in cal])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=pathlib.Path)
    p.add_argument("--sift", action="store_true", help="also calibrate the SIFT path (slow)")
    p.add_argument("--only-sift", action="store_true", help="calibrate the SIFT path only")
    p.add_argument("--weights", choices=("fit", "current"), default="fit")
    p.add_argument("--tag", default="", help="suffix of the result file names")
    args = p.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    results = {}
    methods = ("sift",) if args.only_sift else ("gabor", "sift") if args.sift else ("gabor",)
    for method in methods:
        res = calibrate(args.root, method, args.weights == "current")
        results[method] = res
        _plot(res["heldout"]["reliability"],
              RESULTS / f"confidence_reliability_{method}{args.tag}.png",
              f"{method} path, held-out seeds {SEEDS['heldout']}")
        print(f"# ConfidenceConfig fields ({method}):")
        print(f"{method}_weights = {tuple(round(x, 4) for x in res['weights'])}")
        print(f"{method}_bias = {res['bias']:.4f}")
        print(f"{method}_threshold = {res['threshold']} (rule on the calibration set: "
              f"{res['calibration']['threshold_rule']['threshold']})")
        t = res["heldout"]["reliability"]
        print(f"held-out ECE {t['ece']:.3f}, Brier {t['brier']:.3f}, n {t['n']}")
        if "nofish_valid_after" in res["heldout"]:
            print(f"no-fish dives: valid {res['heldout']['nofish_valid_before']:.3f} -> "
                  f"{res['heldout']['nofish_valid_after']:.3f}")
        if "position_error" in res["heldout"]:
            pe = res["heldout"]["position_error"]
            print(f"position error: median {pe.get('median_abs_frac_L', float('nan')):.4f} L, "
                  f"max heading-bin offset {pe.get('max_bin_mean_offset_frac_L', float('nan')):.4f} L")
    (RESULTS / f"confidence{'_sift' if args.only_sift else ''}{args.tag}.json").write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
