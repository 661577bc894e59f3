"""``fishtrack tune-gabor DIVE --out gabor.json``: the command line of :mod:`fishtrack.tune_gabor`."""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

import numpy as np

from ..backends import get as get_backend
from ..core.config.features import FeatureConfig
from ..tune_gabor import _sample_frames, fisher_score, heldout_detection, save_feature_config, tune_gabor


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune-gabor", help="fit the Gabor parameters to a dive's fish masks",
                       description="Fit σx, σy, period and orientation of the Gabor stage by "
                                   "gradient (optimistix BFGS) so that its normalised response "
                                   "best separates fish from background on a synthetic dive "
                                   "(truth_masks.npz); writes JSON for 'fishtrack run "
                                   "--gabor-config'.")
    p.add_argument("dive", type=pathlib.Path, help="a dive folder with truth_masks.npz")
    p.add_argument("--out", type=pathlib.Path, required=True, help="output JSON")
    p.add_argument("--frames", type=int, default=16, help="frames to fit on (default 16)")
    p.add_argument("--max-steps", type=int, default=60)
    p.add_argument("--features", choices=("tuned", "thesis"), default="tuned",
                   help="the preset to start from (default: tuned, the tracker's default)")
    p.set_defaults(func=run)



def run(args: argparse.Namespace) -> int:
    import dataclasses as dc

    from ..dive import open_dive
    from ..synth import load_truth_masks

    dive = open_dive(args.dive)
    try:
        masks = load_truth_masks(args.dive)
    except FileNotFoundError as exc:
        raise ValueError(f"{args.dive}: no truth_masks.npz (tune-gabor needs fish masks)") from exc
    train_f, train_m, _ = _sample_frames(dive, args.frames, masks, 0)
    test_f, test_m, test_idx = _sample_frames(dive, args.frames, masks, 1)
    cfg = FeatureConfig.tuned() if args.features == "tuned" else FeatureConfig.thesis()
    res = tune_gabor(train_f, train_m, cfg, max_steps=args.max_steps)
    enh, _ = get_backend("jax").preprocess(test_f.astype(np.float32) / 255.0, cfg.preprocess)
    held_initial = fisher_score(enh, test_m, cfg.gabor)
    held_fitted = fisher_score(enh, test_m, res["gabor"])
    # The Fisher criterion is a proxy; what matters is the whole path finding the fish. Keep
    # the fitted filter only if it does at least as well on held-out frames.
    extra: dict[str, Any] = {
        "start": args.features, "fisher_train_start": res["initial_score"],
        "fisher_train_fitted": res["fitted_score"], "fisher_heldout_start": held_initial,
        "fisher_heldout_fitted": held_fitted, "steps": res["steps"], "result": res["result"],
        "dive": str(args.dive)}
    g = res["gabor"]
    kept = g
    if dive.truth is not None:
        rows = dive.truth[test_idx]
        det0 = heldout_detection(test_f, rows, cfg)
        det1 = heldout_detection(test_f, rows, dc.replace(cfg, gabor=g))
        extra.update(heldout_detection_start=det0, heldout_detection_fitted=det1)
        if det1 < det0:
            kept = cfg.gabor
        print(f"held-out detection within 10% of length: {args.features} {det0:.1%} -> "
              f"fitted {det1:.1%}")
    extra["kept"] = "fitted" if kept is g else "start"
    save_feature_config(args.out, kept, extra)
    print(f"fitted: sigma_x={g.sigma_x:.3f} sigma_y={g.sigma_y:.3f} period={g.period:.3f} "
          f"orientation={g.orientation:.3f} rad ({res['steps']} steps)")
    print(f"Fisher separation, held-out frames: {args.features} {held_initial:.4f} -> fitted "
          f"{held_fitted:.4f}")
    if kept is not g:
        print(f"the fitted filter finds the fish less often than the '{args.features}' preset on "
              "held-out frames: kept the preset's Gabor settings")
    print(f"wrote {args.out}")
    return 0
