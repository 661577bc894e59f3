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
    """Every non-CPU JAX device and every CUDA device torch sees, with name and memory."""
    found: list[dict[str, Any]] = []
    try:
        import jax

        for d in jax.devices():
            if d.platform == "cpu":
                continue
            stats = getattr(d, "memory_stats", lambda: None)() or {}
            found.append({"library": "jax", "platform": d.platform, "name": getattr(d, "device_kind", str(d)),
                          "memory_bytes": stats.get("bytes_limit")})
    except Exception:  # noqa: BLE001
        pass
    try:
        import torch

        if torch.cuda.is_available():
            for i in range(torch.cuda.device_count()):
                p = torch.cuda.get_device_properties(i)
                found.append({"library": "torch", "platform": "cuda", "name": p.name,
                              "memory_bytes": int(p.total_memory)})
    except Exception:  # noqa: BLE001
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
