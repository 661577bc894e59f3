"""Progress reporting for long work: frames done, frames per second, ETA (on stderr)."""

from __future__ import annotations

import sys
from typing import Any

from tqdm.auto import tqdm


def progress(total: int | None, desc: str, *, unit: str = "frame", enabled: bool = True) -> Any:
    """A tqdm bar on stderr showing count, rate (``unit``/s) and ETA; disabled when quiet.

    Disabled bars still accept ``update``/``set_postfix``/``close``, so callers never branch.
    """
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, smoothing=0.1)
