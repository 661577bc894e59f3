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
import stat
import tempfile
import threading
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path

__all__ = ["TEMP_SUFFIX", "atomic_path", "atomic_write_bytes", "atomic_write_text", "prefetch_sha256",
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


#: Checksums being computed ahead (:func:`prefetch_sha256`): real path → (size, mtime_ns, future).
_AHEAD: dict[str, tuple[int, int, Future]] = {}
_AHEAD_LOCK = threading.Lock()


def prefetch_sha256(paths) -> int:
    """Start computing the SHA-256 of *paths* in a background thread (hashlib releases the GIL
    on large reads, so it overlaps the importing and start-up that follow); the next
    :func:`sha256_file` of the same file, unchanged (same size and modification time), takes
    the result instead of reading it again. A path that is missing or not a regular file is
    skipped; a read error is not raised here (``sha256_file`` then reads the file itself and
    raises it, naming the file). Returns how many files were queued."""
    todo = []
    for p in paths:
        try:
            real = os.path.realpath(p)
            st = os.stat(real)
        except (OSError, TypeError, ValueError):
            continue
        if not stat.S_ISREG(st.st_mode):
            continue
        with _AHEAD_LOCK:
            if real in _AHEAD:
                continue
            fut: Future = Future()
            _AHEAD[real] = (st.st_size, st.st_mtime_ns, fut)
        todo.append((real, fut))
    if todo:
        threading.Thread(target=_hash_ahead, args=(todo,), daemon=True,
                         name="fishtrack-sha256-ahead").start()
    return len(todo)


def _hash_ahead(todo) -> None:
    for real, fut in todo:
        try:
            fut.set_result(_sha256_read(real))
        except BaseException as exc:  # noqa: BLE001 - sha256_file reads it again and raises
            fut.set_exception(exc)


def _ahead(path: str | Path) -> str | None:
    """A checksum :func:`prefetch_sha256` computed for *path* as it is now, or None."""
    try:
        real = os.path.realpath(path)
        with _AHEAD_LOCK:
            entry = _AHEAD.pop(real, None)
        if entry is None:
            return None
        st = os.stat(real)
    except (OSError, TypeError, ValueError):
        return None
    size, mtime_ns, fut = entry
    if (st.st_size, st.st_mtime_ns) != (size, mtime_ns):
        return None  # changed since: read afresh
    try:
        digest = fut.result()
    except BaseException:  # noqa: BLE001 - read it here, raising what the reader says
        return None
    st2 = os.stat(real)
    return digest if (st2.st_size, st2.st_mtime_ns) == (size, mtime_ns) else None


def sha256_file(path: str | Path) -> str:
    """The SHA-256 of a file's bytes as 64 lowercase hex digits, read in 1 MiB pieces.

    A checksum :func:`prefetch_sha256` computed ahead is taken when the file has not changed
    since (size and modification time).

    Raises:
        OSError: the file cannot be read (the message names it).
    """
    if _AHEAD:
        digest = _ahead(path)
        if digest is not None:
            return digest
    return _sha256_read(path)


def _sha256_read(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_HASH_CHUNK_BYTES):
            digest.update(chunk)
    return digest.hexdigest()
