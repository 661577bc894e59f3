"""Run benchmark cases, collect their measurements, and pair each of ours with its peers.

A *case* (see :mod:`fishtrack.bench.cases`) measures fishtrack's implementation on each
backend and device beside the peers a user would otherwise pick (OpenCV, kornia, filterpy),
in the same process on the same input, through a :class:`Recorder`. Every ratio in the result
is computed here from two measurements of the same run — never from stored figures.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import sys
import traceback
from typing import Any, Callable

from .cases import CASES, devices_for
from .machine import machine_info
from .recorder import Recorder, Settings

SCHEMA_PATH = pathlib.Path(__file__).with_name("schema.json")

#: What a --quick result is, written into it and under its table.
QUICK_NOTE = ("--quick is a smoke test, not a benchmark: tiny inputs, batch 1, one repeat, XLA's "
              "back end at optimisation level 0 and one OpenMP thread where the command line "
              "could set them (see xla_flags, omp_num_threads), compile-heavy backends left out of some benchmarks (see skipped); "
              "compare no figure from it — run without --quick for figures to compare")


def ratios(measurements: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Our throughput over each peer's, for every (benchmark, size, batch) both were measured at."""
    out = []
    peers = [m for m in measurements if m["role"] == "peer"]
    for m in measurements:
        if m["role"] != "ours":
            continue
        for p in peers:
            if (p["benchmark"], p["size"], p["batch"]) == (m["benchmark"], m["size"], m["batch"]):
                out.append({"benchmark": m["benchmark"], "ours": m["impl"], "peer": p["impl"],
                            "device": m["device"], "size": m["size"], "batch": m["batch"],
                            "ratio": m["throughput"] / p["throughput"]})
    return out


def run(settings: Settings, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run ``settings.names`` and return the result document (see ``schema.json``).

    A case that fails is recorded as skipped with its error (the others still run)."""
    unknown = [n for n in settings.names if n not in CASES]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; available: {sorted(CASES)}")
    rec = Recorder(settings, progress)
    devices = devices_for(settings.device)
    for name in settings.names:
        rec._progress(f"== {name}: {CASES[name].__doc__.strip().splitlines()[0]}")
        try:
            CASES[name](rec, devices)
        except Exception as exc:  # noqa: BLE001 - one broken case must not lose the others
            rec.skip(name, "*", f"{type(exc).__name__}: {exc}")
            if "--traceback" in sys.argv:
                traceback.print_exc()
    doc = {
        "schema_version": 1,
        "machine": machine_info(),
        "settings": {"names": list(settings.names), "device": settings.device,
                     "sizes": [list(s) for s in settings.sizes], "batches": list(settings.batches),
                     "quick": settings.quick, "repeats": settings.repeats,
                     "xla_flags": os.environ.get("XLA_FLAGS", ""),
                     "omp_num_threads": os.environ.get("OMP_NUM_THREADS", ""),
                     **({"quick_note": QUICK_NOTE} if settings.quick else {})},
        "measurements": rec.measurements,
        "ratios": ratios(rec.measurements),
        "skipped": rec.skipped,
    }
    return _finite(doc)


def _finite(obj: Any) -> Any:
    """JSON has no NaN/inf: replace them by None inside checks (never in timings)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def validate(doc: dict[str, Any]) -> None:
    """Check ``doc`` against ``schema.json`` (needs the ``jsonschema`` package)."""
    import jsonschema

    jsonschema.validate(doc, json.loads(SCHEMA_PATH.read_text()))
