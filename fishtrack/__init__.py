"""fishtrack: find and follow a fish in underwater video, helped by a scanning sonar.

Backend-neutral core: configuration, recordings ("dives"), video I/O, the SeaNet sonar
protocol and driver, synthetic dives, the tracker that runs a recording, and the CLI.
The perception ops live in :mod:`fishtrack_jax` (core) and :mod:`fishtrack_torch`
(optional twin). This package never imports torch.

Public names (imported lazily, so ``import fishtrack`` stays light):

* :func:`open_dive` — open a dive folder; :func:`make_dive` — synthesise one.
* :func:`track` — track a whole recording (the engine of ``fishtrack run``);
  :class:`Track` — its result, with ``.to_csv``.
* :class:`SiftTracker` — OpenCV-tracker-shaped ``init(frame, box)`` / ``update(frame)``.
* :func:`find_contacts` — sonar target contacts of a capture.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "open_dive": ("fishtrack.dive", "open_dive"),
    "Dive": ("fishtrack.dive", "Dive"),
    "DiveError": ("fishtrack.dive", "DiveError"),
    "make_dive": ("fishtrack.synth", "make_dive"),
    "track": ("fishtrack.tracker", "track"),
    "evaluate": ("fishtrack.evaluation", "evaluate"),
    "Track": ("fishtrack.tracks", "Track"),
    "SiftTracker": ("fishtrack.sift_tracker", "SiftTracker"),
    "find_contacts": ("fishtrack.sonar.contacts", "find_contacts"),
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str) -> Any:
    try:
        module_name, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'fishtrack' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module_name), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
