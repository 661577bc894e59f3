"""Shared benchmark plumbing: machine description, timing, JSON output.

Every benchmark measures fishtrack beside a peer (OpenCV, kornia, scikit-image, filterpy)
in the same process on the same input, and writes ``benchmarks/results/<name>.json``.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import pathlib
import platform
import statistics
import time
from typing import Any, Callable

#: ``FISHTRACK_BENCH_QUICK=1`` (``fishtrack bench --quick``, ``make bench QUICK=1``): one
#: timed repeat per case, results under ``results/quick/`` so the committed figures stay.
QUICK = os.environ.get("FISHTRACK_BENCH_QUICK") == "1"
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / ("quick" if QUICK else "")


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except Exception:  # noqa: BLE001 - an absent peer is recorded, not fatal
        return None
    return getattr(mod, "__version__", "unknown")


def machine_info() -> dict[str, Any]:
    """Machine and library versions, recorded in every result file."""
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    for name in ("numpy", "jax", "jaxlib", "torch", "kornia", "cv2", "skimage", "filterpy"):
        info[name] = _version(name)
    try:
        import jax

        info["jax_devices"] = [str(d) for d in jax.devices()]
    except Exception:  # noqa: BLE001
        pass
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


def time_call(fn: Callable[[], Any], *, repeats: int = 5, warmup: int = 1,
              block: Callable[[Any], Any] | None = None) -> dict[str, float]:
    """Time ``fn()`` ``repeats`` times after ``warmup`` calls; returns seconds (median, min).

    ``block`` is applied to the result before the clock stops (e.g. ``jax.block_until_ready``
    or ``torch.cuda.synchronize``) so asynchronous dispatch is not mistaken for speed.
    In a quick run (``QUICK``) one warm-up and one timed call.
    """
    if QUICK:
        repeats, warmup = 1, min(warmup, 1)
    for _ in range(warmup):
        out = fn()
        if block is not None:
            block(out)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        if block is not None:
            block(out)
        samples.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(samples), "min_s": min(samples), "repeats": repeats}


def write_result(name: str, payload: dict[str, Any]) -> pathlib.Path:
    """Write ``payload`` plus machine info to ``benchmarks/results/<name>.json``."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    doc = {"benchmark": name, "machine": machine_info(), **payload}
    path.write_text(json.dumps(doc, indent=2, sort_keys=False) + "\n")
    print(f"wrote {path}")
    return path
