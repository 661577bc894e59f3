"""Where the Gabor path's heading-dependent position offset comes from (issue 12, §5.2).

``python -m benchmarks.position_bias_sources ROOT`` (ROOT as for
``benchmarks.calibrate_confidence``, whose per-dive caches ``ROOT/cache/<set>/*_gabor.npz``
and dives ``ROOT/<set>/<dive>`` it reads; nothing is rendered). Side-on, fully visible
frames where the path is valid and within 0.25 L of the truth, calibration seeds 100–103
and held-out seeds 200–202 apart. It measures, against the true body centre:

1. the path's error along the body (towards the head) and across it, by the sign and size
   of the yaw from side-on (yaw = heading ∓ 90°; the 45° heading bins of
   ``tests/test_position_bias.py`` split the side-on frames exactly by the yaw's sign);
2. the same for two estimators that see the whole fish, computed from the **true**
   silhouette (``truth_masks.npz``): its centroid and the midpoint of its extent — an upper
   bound on what a silhouette-based estimate could do;
3. the along error against the body line's length over the fish length (terciles): how much
   of the error is the lateral band's far end being found short or long;
4. linear position models fitted on the calibration seeds (least squares on the error over
   L, the shipped one first) and their held-out median and worst heading-bin offset.

Writes ``benchmarks/results/position_bias_sources.json``.
"""

from __future__ import annotations

import argparse
import glob
import json
import pathlib
import sys

import numpy as np

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
SETS = ("calibration", "heldout")
YAW_BINS_DEG = (-30.0, -10.0, 0.0, 10.0, 30.0)


def _load(root: pathlib.Path, which: str) -> dict[str, np.ndarray]:
    keys = ("pos", "T", "L", "hd", "inter", "far", "tail", "dive")
    out: dict[str, list] = {k: [] for k in keys}
    for f in sorted(glob.glob(str(root / "cache" / which / "*_gabor.npz"))):
        if "nofish" in f:
            continue
        d = dict(np.load(f))
        pos = d["position_xy"].astype(float)
        T = np.stack([d["truth_x_px"], d["truth_y_px"]], 1)
        L = d["truth_length_px"]
        k = (d["valid"].astype(bool) & (d["truth_side_on"] > 0) & (d["truth_fully_visible"] > 0)
             & (np.hypot(*(pos - T).T) <= 0.25 * L))
        for name, v in (("pos", pos), ("T", T), ("L", L), ("hd", d["truth_heading_rad"]),
                        ("inter", d["intersection_xy"]), ("far", d["body_line"][:, 1]),
                        ("tail", d["tail_line"])):
            out[name].append(np.asarray(v, float)[k])
        out["dive"].append(np.full(int(k.sum()), pathlib.Path(f).name[:-len("_gabor.npz")]))
    return {k: np.concatenate(v) for k, v in out.items()}


def _yaw(hd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(swim direction in the image ±1, yaw from side-on in rad, signed so + = snout nearer
    the camera)."""
    s = np.sign(np.sin(hd))
    yaw = (hd - s * np.pi / 2 + np.pi) % (2 * np.pi) - np.pi
    return s, yaw * s


def _by_yaw(s, yaw, along, across) -> list[dict]:
    rows = []
    for si in (-1.0, 1.0):
        for b0, b1 in zip(YAW_BINS_DEG[:-1], YAW_BINS_DEG[1:]):
            m = (s == si) & (np.degrees(yaw) >= b0) & (np.degrees(yaw) < b1)
            if m.sum() >= 5:
                rows.append({"direction": int(si), "yaw_deg": [b0, b1], "n": int(m.sum()),
                             "along_frac_L": float(along[m].mean()), "across_frac_L": float(across[m].mean())})
    return rows


def _heading_bins(err: np.ndarray, L: np.ndarray, hd: np.ndarray) -> tuple[float, float]:
    rel = np.hypot(*err.T) / L
    edges = np.linspace(-np.pi, np.pi, 9)
    idx = np.clip(np.digitize(hd, edges[1:-1]), 0, 7)
    worst = max(float(np.hypot(np.mean(err[idx == b, 0] / L[idx == b]), np.mean(err[idx == b, 1] / L[idx == b])))
                for b in range(8) if (idx == b).sum() >= 5)
    return float(np.median(rel)), worst


def _basis(D: dict) -> dict[str, np.ndarray]:
    v = D["far"] - D["inter"]
    blen = np.hypot(*v.T)
    u = v / np.maximum(blen, 1e-9)[:, None]
    ac = np.stack([-u[:, 1], u[:, 0]], 1)
    ac = np.where(ac[:, 1:2] < 0, -ac, ac)
    span = np.hypot(*(D["tail"][:, 1] - D["tail"][:, 0]).T)
    return {"body_u": blen[:, None] * u, "body_across": blen[:, None] * ac, "px_u": u, "px_across": ac,
            "tail_u": span[:, None] * u, "tail_across": span[:, None] * ac}


MODELS = (("body_u", "body_across"), ("body_u", "body_across", "px_u", "px_across"),
          ("body_u", "body_across", "tail_u", "tail_across"))


def _silhouette(root: pathlib.Path, which: str) -> list[dict]:
    from fishtrack.dive import open_dive
    from fishtrack.synth import load_truth_masks

    rows = []
    for d in sorted(glob.glob(str(root / which / "*_s*"))):
        if "nofish" in d or "seaweed" in d or "head_on" in d:
            continue
        masks, t = load_truth_masks(d), open_dive(d).truth
        ys, xs = np.mgrid[:masks.shape[1], :masks.shape[2]]
        for i in range(len(masks)):
            m = masks[i]
            if not (t["side_on"][i] and t["fully_visible"][i]) or m.sum() < 10:
                continue
            a = m.sum()
            rows.append(((xs * m).sum() / a - t["x_px"][i], (ys * m).sum() / a - t["y_px"][i],
                         0.5 * (xs[m].min() + xs[m].max()) - t["x_px"][i], t["length_px"][i], t["heading_rad"][i]))
    a = np.asarray(rows, float)
    s, yaw = _yaw(a[:, 4])
    L = a[:, 3]
    return {"centroid": _by_yaw(s, yaw, a[:, 0] * s / L, a[:, 1] / L),
            "extent_midpoint": _by_yaw(s, yaw, a[:, 2] * s / L, np.zeros(len(L)))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=pathlib.Path)
    p.add_argument("--out", type=pathlib.Path, default=RESULTS / "position_bias_sources.json")
    args = p.parse_args(argv)
    data = {w: _load(args.root, w) for w in SETS}
    if any(len(d["L"]) == 0 for d in data.values()):
        print(f"{args.root}: no Gabor caches under cache/<set>/ (run benchmarks.calibrate_confidence)",
              file=sys.stderr)
        return 1
    doc: dict = {"root": str(args.root)}
    for w, D in data.items():
        err = D["pos"] - D["T"]
        L = D["L"]
        s, yaw = _yaw(D["hd"])
        v = D["far"] - D["inter"]
        u = v / np.maximum(np.hypot(*v.T), 1e-9)[:, None]
        along = (err * u).sum(1) / L
        across = err[:, 1] / L
        ratio = np.hypot(*v.T) / L
        q = np.percentile(ratio, [0, 100 / 3, 200 / 3, 100])
        med, worst = _heading_bins(err, L, D["hd"])
        doc[w] = {"frames": int(len(L)), "median_abs_frac_L": med, "worst_heading_bin_frac_L": worst,
                  "mean_length_px": float(L.mean()),
                  "path_by_yaw": _by_yaw(s, yaw, along, across),
                  "along_by_body_line_over_L": [
                      {"body_line_over_L": [float(a), float(b)], "along_frac_L": float(along[(ratio >= a) & (ratio <= b)].mean())}
                      for a, b in zip(q[:-1], q[1:])],
                  "truth_silhouette_by_yaw": _silhouette(args.root, w)}
    C, H = data["calibration"], data["heldout"]
    models = []
    for names in MODELS:
        Fc = np.stack([_basis(C)[n] for n in names], -1)
        w = 1.0 / C["L"]
        coef, *_ = np.linalg.lstsq((Fc * w[:, None, None]).reshape(-1, len(names)),
                                   ((C["T"] - C["inter"]) * w[:, None]).reshape(-1), rcond=None)
        Fh = np.stack([_basis(H)[n] for n in names], -1)
        cal = _heading_bins(C["inter"] + Fc @ coef - C["T"], C["L"], C["hd"])
        held = _heading_bins(H["inter"] + Fh @ coef - H["T"], H["L"], H["hd"])
        models.append({"terms": list(names), "coef": [float(c) for c in coef],
                       "calibration": {"median_abs_frac_L": cal[0], "worst_heading_bin_frac_L": cal[1]},
                       "heldout": {"median_abs_frac_L": held[0], "worst_heading_bin_frac_L": held[1]}})
    doc["models"] = models
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for w in SETS:
        print(f"{w}: median {doc[w]['median_abs_frac_L']:.4f} L, worst heading bin {doc[w]['worst_heading_bin_frac_L']:.4f} L")
    for m in models:
        print(m["terms"], np.round(m["coef"], 4), "held-out", m["heldout"])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
