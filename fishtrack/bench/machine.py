"""The machine a benchmark ran on: CPU model and cores, accelerators, library versions."""

from __future__ import annotations

import datetime as _dt
import importlib
import importlib.metadata
import os
import platform
from typing import Any

#: Libraries whose versions every result records (the import name, the distribution name).
_LIBRARIES = (("numpy", "numpy"), ("jax", "jax"), ("jaxlib", "jaxlib"), ("torch", "torch"),
              ("kornia", "kornia"), ("cv2", "opencv-python-headless"), ("skimage", "scikit-image"),
              ("filterpy", "filterpy"), ("fishtrack", "fishtrack"))


def _version(module: str, dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        pass
    try:
        return getattr(importlib.import_module(module), "__version__", "unknown")
    except Exception:  # noqa: BLE001 - an absent peer is recorded as absent, not fatal
        return None


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def accelerators() -> list[dict[str, Any]]:
    """Every accelerator a backend sees (``Backend.accelerators()``), with name and memory;
    a backend that cannot be loaded (torch not installed) contributes none."""
    from fishtrack import backends

    found: list[dict[str, Any]] = []
    for name in backends.BACKENDS:
        try:
            found.extend(backends.get(name).accelerators())
        except ImportError:
            pass
    return found


def machine_info() -> dict[str, Any]:
    """Machine and library versions, recorded in every result."""
    return {
        "platform": platform.platform(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "accelerators": accelerators(),
        "versions": {m: _version(m, d) for m, d in _LIBRARIES},
    }
