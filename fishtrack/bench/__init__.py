"""``fishtrack bench``: benchmarks that ship with the package.

Each benchmark times fishtrack's backends (through :func:`fishtrack.backends.get`) beside the
peers a user would pick instead — OpenCV, kornia, filterpy — on the same input in the same
run, and every ratio is computed from those two measurements. Use it before a long
reprocessing job to see what this machine (CPU or GPU) does::

    fishtrack bench --quick                       # a smoke test in seconds: is everything working?
    fishtrack bench sift gabor --device all --batch 1,16,64 --json out/bench.json --plot out/bench.png

or from Python: ``fishtrack.bench.run(fishtrack.bench.Settings(names=("sift",)))``. The result
document is described by ``schema.json`` beside this module (:func:`validate`).
"""

from .recorder import Recorder, Settings
from .runner import SCHEMA_PATH, ratios, run, validate

__all__ = ["SCHEMA_PATH", "Recorder", "Settings", "available", "ratios", "run", "validate"]


def available() -> list[str]:
    """The benchmark names, in the order they run."""
    from .cases import CASES

    return list(CASES)
