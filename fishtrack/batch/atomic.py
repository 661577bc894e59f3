"""Write-then-rename for the run folder: :mod:`fishtrack.atomic`, plus sweeping up.

Every output of the batch runner is written through :func:`fishtrack.atomic.atomic_path`
(a temporary ``.<stem>.<random>.partial<suffix>`` beside the target, fsynced, renamed over
it): a run killed at any point leaves the old file, the new file, or a stray temporary —
never a half-written file under a finished name. :func:`remove_partials` removes the
temporaries a killed run left, at the start of the next.
"""

from __future__ import annotations

import contextlib
import os
import pathlib

from ..atomic import TEMP_SUFFIX, atomic_path, atomic_write_bytes, atomic_write_text, sha256_file

__all__ = ["atomic_path", "write_bytes", "write_text", "sha256_file", "remove_partials",
           "is_partial"]

write_bytes = atomic_write_bytes
write_text = atomic_write_text


def is_partial(path: str | os.PathLike) -> bool:
    """Whether *path* is a temporary of :func:`fishtrack.atomic.atomic_path`."""
    name = pathlib.Path(path).name
    return name.startswith(".") and TEMP_SUFFIX in name


def remove_partials(folder: str | os.PathLike) -> list[pathlib.Path]:
    """Remove temporaries a killed run left in *folder* (and its subfolders); returns them."""
    folder = pathlib.Path(folder)
    gone = []
    if folder.is_dir():
        for p in folder.rglob(f".*{TEMP_SUFFIX}*"):
            if p.is_file() and is_partial(p):
                with contextlib.suppress(OSError):
                    p.unlink()
                    gone.append(p)
    return gone
