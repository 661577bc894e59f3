"""The heading anchor (``FusionConfig.video_heading_anchor``) on the held-out side-on
scenarios of the committed calibration run (issue 12, step 6 of ``calibrate_fusion`` on a
subset): ``python -m benchmarks.heading_anchor_subset [--work DIR]``.

Reads ``benchmarks/results/calibrate_fusion.json`` (its held-out set and preset) and the
stage-1 cache under ``--work``; scores the clear, murky and occluded held-out dives with the
calibrated preset and the shipped one, each with and without the anchor; writes
``benchmarks/results/calibrate_fusion_heading_anchor.json``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

import numpy as np

from ._common import RESULTS
from .calibrate_fusion import _stage1, from_stage1, heading_figures, pooled, score

SCENARIOS = ("clear", "murky", "occluded")


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=pathlib.Path, default=pathlib.Path("/tmp/fishtrack_calibrate_fusion"))
    args = ap.parse_args(argv)
    doc = json.loads((RESULTS / "calibrate_fusion.json").read_text())
    base = FusionConfig.video_tracking()
    preset = dataclasses.replace(base, **doc["preset"])
    recs = [from_stage1(s["name"], open_dive(args.work / s["name"]), _stage1(s, args.work), base)
            for s in doc["held_out_set"] if s["scenario"] in SCENARIOS]
    out = {"dives": [d.name for d in recs]}
    # video_tracking() before the mixture preset
    white = dataclasses.replace(base, pixel_sd_u_px=10.0, pixel_sd_v_px=6.6, mono_range_var_scale=100.0,
                                video_outlier_model=False)
    for label, cfg in (("preset", preset), ("preset_anchor", dataclasses.replace(preset, video_heading_anchor=True)),
                       ("white_before", white),
                       ("white_before_anchor", dataclasses.replace(white, video_heading_anchor=True))):
        p = pooled([score(d, cfg) for d in recs])
        out[label] = {"heading": heading_figures(recs, cfg), "bearing_coverage_2sd": p["bearing_rad"]["coverage_2sd"],
                      "bearing_rmse_deg": float(np.degrees(p["bearing_rad"]["rmse"]))}
        print(label, out[label]["bearing_rmse_deg"], out[label]["heading"]["yaw_bin_range_deg"], flush=True)
    (RESULTS / "calibrate_fusion_heading_anchor.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
