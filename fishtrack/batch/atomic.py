"""Write-then-rename: a file under its final name is always a whole one.

Every output of the batch runner is first written under a temporary name in the same folder
(``.<name>.partial-<pid>``), flushed to disk, then renamed over the final name in one
``os.replace`` (atomic on POSIX and Windows within one file system). A run killed at any
point leaves either the old file, the new file, or a stray temporary that the next run
removes (:func:`remove_partials`) — never a half-written file under a finished name.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pathlib
from typing import Iterator

__all__ = ["atomic_path", "write_bytes", "write_text", "sha256_file", "remove_partials",
           "PARTIAL_MARK"]

#: What a temporary file's name contains; no finished output's name does.
PARTIAL_MARK = ".partial-"


def _fsync_dir(folder: pathlib.Path) -> None:
    # The rename itself must reach the disk too (power loss), which needs the folder synced.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows cannot open folders
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[pathlib.Path]:
    """Yield a temporary path beside *path*; on success rename it to *path*.

    The temporary keeps *path*'s suffix (``.x.partial-123.mp4``) so writers that choose a
    format from the suffix (matplotlib, OpenCV) still do. On an exception the temporary is
    removed and *path* is left as it was.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}{PARTIAL_MARK}{os.getpid()}{path.suffix}")
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{tmp}: the writer produced no file for {path}")
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> pathlib.Path:
    """Write *data* to *path* atomically; returns the path."""
    path = pathlib.Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def write_text(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Write *text* (UTF-8) to *path* atomically; returns the path."""
    return write_bytes(path, text.encode("utf-8"))


def sha256_file(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks (constant memory)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(block):
            h.update(chunk)
    return h.hexdigest()


def remove_partials(folder: str | os.PathLike) -> list[pathlib.Path]:
    """Remove temporaries a killed run left in *folder* (and its subfolders); returns them."""
    folder = pathlib.Path(folder)
    gone = []
    if folder.is_dir():
        for p in folder.rglob(f"*{PARTIAL_MARK}*"):
            if p.is_file():
                with contextlib.suppress(OSError):
                    p.unlink()
                    gone.append(p)
    return gone
