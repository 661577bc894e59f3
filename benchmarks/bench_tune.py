"""Time to tune the Gabor stage on 8 labelled 320×240 frames: JAX (optimistix BFGS) and torch
(LBFGS) on the same loss.

Run: ``python -m benchmarks.bench_tune``. Writes ``benchmarks/results/tune.json``.

Input: a synthetic clear dive at 320×240 (``fishtrack.synth.make_dive``, seed 0); 8 frames
that show the fish with their exact labels (truth masks → boxes/polygons, the body centre),
pre-processed once. The fit starts from ``FeatureConfig.tuned()`` with the default
``TuneConfig`` (the texture stage first: the 12 starts and the preset screened, the best 2
refined; then the detection stage from its best, φ and T held, through the anneal, ψ freed
at the coldest temperature; the frames' FFTs taken once). JAX is timed cold
(the first call, compiling) and warm (a second call, the same shapes); torch has no compile.
No peer library tunes a Gabor bank from labels, so there is no peer row; the figure is
seconds per tuning. The fitted loss of both backends is recorded beside the times (they
run the same loss from the same starts, not the same optimiser).
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from benchmarks._common import QUICK, write_result
from fishtrack.backends import get
from fishtrack.core.config.features import FeatureConfig
from fishtrack.core.config.tuning import TuneConfig
from fishtrack.tune_gabor import _dive_labels, label_arrays, read_frames

N_FRAMES = 8
SIZE = (320, 240)


def main() -> None:
    from fishtrack.synth import make_dive

    with tempfile.TemporaryDirectory() as tmp:
        dive = make_dive(f"{tmp}/clear", "clear", seconds=3.0, seed=0, size=SIZE, sonar=False)
        labels = _dive_labels(dive, N_FRAMES // 2)
        idx = labels.positives[:N_FRAMES]
        frames = read_frames(dive, idx)
    mask, centre, side, pos, _ = label_arrays(labels, idx, SIZE[1], SIZE[0])
    cfg = FeatureConfig.tuned()
    tune = TuneConfig(max_steps=10) if QUICK else TuneConfig()
    rows = []
    load_before = os.getloadavg()
    for name in ("jax", "torch"):
        be = get(name)
        enh, _ = be.preprocess(frames.astype(np.float32) / 255.0, cfg.preprocess)
        calls = []
        for _ in range(1 if name == "torch" else 2):
            t0 = time.perf_counter()
            res = be.fit_gabor(enh, mask, centre, side, pos, cfg, tune)
            calls.append(time.perf_counter() - t0)
        g = res["gabor"]
        rows.append({"backend": name, "load_average_1m": os.getloadavg()[0],
                     "seconds_first_call": calls[0],
                     "seconds_warm": calls[-1] if len(calls) > 1 else calls[0],
                     "initial_loss": res["initial_loss"], "fitted_loss": res["fitted_loss"],
                     "steps": res["steps"], "fitted": {"sigma_x": g.sigma_x, "sigma_y": g.sigma_y,
                                                       "period": g.period,
                                                       "orientation": g.orientation,
                                                       "phase": g.carrier_phase}})
        print(f"{name}: first {calls[0]:.1f} s, warm {rows[-1]['seconds_warm']:.1f} s, loss "
              f"{res['initial_loss']:.4f} -> {res['fitted_loss']:.4f}")
    write_result("tune", {"frames": len(idx), "size": list(SIZE), "quick": QUICK,
                          "tune_config": {"max_steps": tune.max_steps,
                                          "refine_starts": tune.refine_starts,
                                          "temperatures": list(tune.temperatures),
                                          "fit_phase": tune.fit_phase,
                                          "texture_stage": tune.texture_stage},
                          "load_average_1m_before_after": [load_before[0], os.getloadavg()[0]],
                          "note": "measured under load (2 cores shared by 4 sessions and the "
                                  "lead; the 1-minute load average is recorded)",
                          "results": rows})


if __name__ == "__main__":
    main()
