"""Write-then-rename: a file is either absent, its older version, or complete — never half.

A writer puts the bytes into a temporary file in the same folder (so the rename stays on one
file system), flushes and fsyncs it, renames it over the target (``os.replace``, atomic on
POSIX and Windows), then fsyncs the folder so the rename itself survives a power loss. A
failure (an exception, Ctrl-C) before the rename removes the temporary file and leaves any
older target untouched. A SIGKILL or power loss can leave a temporary file behind: its name
starts with ``.`` and ends with `TEMP_SUFFIX`, so it is never mistaken for the target.

`sha256_file` gives the checksums that manifests and track trailers record.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["TEMP_SUFFIX", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "fsync_dir", "sha256_file"]

#: Ending of the temporary names `atomic_path` makes (``.<name>.<random>.partial``).
TEMP_SUFFIX = ".partial"

#: Bytes read at a time by `sha256_file` (1 MiB: large enough for disk throughput, small
#: enough to keep memory flat on multi-gigabyte videos).
_HASH_CHUNK_BYTES = 1 << 20


def fsync_dir(path: str | Path) -> None:
    """fsync a folder so that a rename or create inside it is durable (no-op where the OS
    cannot open folders, e.g. Windows)."""
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the rename is still atomic
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside *path*; on a clean exit it is fsynced and renamed to
    *path*, on an exception it is removed (and *path*, if it existed, is left as it was).

    The caller (or a library such as OpenCV's writer) creates the file at the yielded path;
    the temporary name keeps the target's suffix so that suffix-driven writers pick the same
    format. Leaving the block without having created the file is an error.

    Raises:
        FileNotFoundError: the block exited cleanly but wrote nothing at the temporary path.

    Example:
        >>> with atomic_path("out/annotated.mp4") as tmp:     # doctest: +SKIP
        ...     write_video(tmp)
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f"{TEMP_SUFFIX}{path.suffix}",
                                dir=folder)
    os.close(fd)
    tmp = Path(name)
    # Writers such as cv2.VideoWriter refuse or misbehave on an existing empty file.
    tmp.unlink()
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"{path}: nothing was written to the temporary file {tmp}")
        _fsync_file(tmp)
        os.replace(tmp, path)
        fsync_dir(folder)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write *data* to *path* atomically (write-then-rename, fsynced). Returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "xb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return path


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write *text* to *path* atomically (see `atomic_write_bytes`). Newlines are written
    as given (no platform translation). Returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def sha256_file(path: str | Path) -> str:
    """The SHA-256 of a file's bytes as 64 lowercase hex digits, read in 1 MiB pieces.

    Raises:
        OSError: the file cannot be read (the message names it).
    """
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_HASH_CHUNK_BYTES):
            digest.update(chunk)
    return digest.hexdigest()
