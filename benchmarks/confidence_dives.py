"""The synthetic dive sets behind the detection-confidence calibration (issue 12).

Two disjoint sets of dives, with and without the target fish, over every scenario:

* **calibration**: seeds 100–103 — the logistic maps of
  ``fishtrack.core.config.features.ConfidenceConfig`` are fitted on these;
* **held-out**: seeds 200–202 — the reliability diagram and the position-error table are
  measured on these only.

Every dive is 6 s at 10 Hz (60 frames: a low frame rate spreads the few frames we can
afford to render over more of the trajectory), 320×240, no sonar. ``python -m
benchmarks.confidence_dives ROOT [--set calibration|heldout]`` writes them under ROOT
(``ROOT/<set>/<scenario>[_nofish]_s<seed>``), skipping dives already written.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

#: Scenarios rendered with the target fish.
FISH_SCENARIOS = ("clear", "murky", "seaweed", "two_fish", "occluded", "head_on")
#: Scenarios rendered without it (the second fish of "two_fish" is not the target: left out).
NOFISH_SCENARIOS = ("clear", "murky", "seaweed", "occluded")
SEEDS = {"calibration": (100, 101, 102, 103), "heldout": (200, 201, 202)}
SECONDS = 6.0
FPS = 10.0
SIZE = (320, 240)


def dive_specs(which: str) -> list[tuple[str, str, int, bool]]:
    """(name, scenario, seed, target_fish) of every dive of a set."""
    out = []
    for seed in SEEDS[which]:
        for sc in FISH_SCENARIOS:
            out.append((f"{sc}_s{seed}", sc, seed, True))
        for sc in NOFISH_SCENARIOS:
            out.append((f"{sc}_nofish_s{seed}", sc, seed, False))
    return out


def make_set(root: pathlib.Path, which: str) -> list[pathlib.Path]:
    """Write (or reuse) the dives of one set under ``root/which``; returns their folders."""
    from fishtrack.synth import make_dive

    paths = []
    for name, sc, seed, fish in dive_specs(which):
        path = root / which / name
        if not (path / "metadata.json").is_file():
            make_dive(path, sc, seconds=SECONDS, seed=seed, size=SIZE, fps=FPS, sonar=False,
                      target_fish=fish)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=pathlib.Path)
    p.add_argument("--set", choices=sorted(SEEDS), action="append")
    args = p.parse_args(argv)
    for which in args.set or sorted(SEEDS):
        for path in make_set(args.root, which):
            print(path, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
