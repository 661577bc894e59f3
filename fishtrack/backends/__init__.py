"""The backend registry: ``get(name)`` returns the perception backend called ``name``.

Each backend is a plug-in: a module exposing ``backend`` (its default object, satisfying
:class:`fishtrack.backends.protocol.Backend`) and ``make(**options)`` (one with options, e.g.
``device=``). The registry loads it with :func:`importlib.import_module` on first use, so
``import fishtrack`` imports neither JAX's ops nor torch, and the application layer has no
static import of any backend (the dependency points from the backends to
:mod:`fishtrack.core`, never back).

Example::

    from fishtrack.backends import get
    obs = get("jax").extract_features(frames)            # numpy in, numpy out
    kps = get("torch", device="cuda").detect_and_compute(gray)
"""

from __future__ import annotations

import importlib
from typing import Any

from .protocol import Backend

__all__ = ["Backend", "BACKENDS", "TORCH_EXTRA_HINT", "get"]

#: Backend name → the module that implements it.
_REGISTRY = {
    "jax": "fishtrack_jax.backend",
    "torch": "fishtrack_torch.backend",
}
#: The backends' names, in the order the CLI lists them.
BACKENDS = tuple(_REGISTRY)
#: How to install the optional torch backend.
TORCH_EXTRA_HINT = "pip install 'fishtrack[torch]'"


def _load(name: str):
    try:
        module_name = _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown backend {name!r}; choose one of {BACKENDS}") from None
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        if name == "torch" and (exc.name in ("torch", "kornia") or TORCH_EXTRA_HINT in str(exc)):
            if TORCH_EXTRA_HINT in str(exc):  # fishtrack_torch's own message names the extra
                raise ImportError(f"backend 'torch' is not available: {exc}") from exc
            raise ImportError(f"backend 'torch' is not available ({exc.name} is not installed): "
                              f"install the optional extra: {TORCH_EXTRA_HINT}") from exc
        raise


def get(name: str, **options: Any) -> Backend:
    """The perception backend ``name`` ("jax" or "torch").

    Args:
        name: the backend's name (:data:`BACKENDS`).
        **options: backend options, e.g. ``device="cuda"`` (torch) or ``device="gpu"`` (JAX);
            without options the backend's shared default object is returned.

    Raises:
        ValueError: an unknown name (the known ones listed).
        ImportError: the torch backend without torch installed (names the extra to install).
    """
    module = _load(name)
    return module.make(**options) if options else module.backend
