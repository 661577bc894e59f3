"""What ``fishtrack run`` was given: dive folders and list files, expanded and named.

A list file (any file that is not a recording's ``metadata.json``, read as UTF-8 text) names
one recording per line; blank lines and ``#`` comments (whole-line or trailing) are ignored
and relative paths are taken from the list file's folder. Each recording gets an output
name, its folder's basename; recordings sharing a basename are told apart by a suffix from
their resolved path (``dive-3f2a9c1b``), so a name does not depend on the order given.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib
from collections import Counter

__all__ = ["Recording", "expand_recordings", "is_list_file"]

VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov", ".webm", ".m4v", ".mpg", ".mpeg")


@dataclasses.dataclass(frozen=True)
class Recording:
    """One recording to run: where it is, its output name, where it was listed (or None)."""

    path: pathlib.Path
    name: str
    listed_in: str | None = None


def is_list_file(path: pathlib.Path) -> bool:
    """A file that lists recordings (not a metadata.json, not a video)."""
    return (path.is_file() and path.name != "metadata.json"
            and path.suffix.lower() not in VIDEO_SUFFIXES)


def _read_list(path: pathlib.Path) -> list[tuple[pathlib.Path, str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read as a list of recordings: {exc}") from exc
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        entry = line.split("#", 1)[0].strip()
        if not entry:
            continue
        p = pathlib.Path(entry).expanduser()
        if not p.is_absolute():
            p = path.parent / p
        out.append((p, f"{path}:{lineno}"))
    return out


def expand_recordings(args: list[pathlib.Path]) -> list[Recording]:
    """Expand list files in place and give each recording a unique output name.

    Raises:
        ValueError: a list file that cannot be read, or that lists nothing.
    """
    entries: list[tuple[pathlib.Path, str | None]] = []
    for a in args:
        a = pathlib.Path(a)
        if is_list_file(a):
            listed = _read_list(a)
            if not listed:
                raise ValueError(f"{a}: lists no recordings (one path per line, '#' comments)")
            entries += listed
        else:
            entries.append((a, None))
    def base(p: pathlib.Path) -> str:
        p = p.parent if p.name == "metadata.json" else p
        if p.suffix.lower() in VIDEO_SUFFIXES:  # a plain video: its name without the suffix
            return p.resolve().stem or "recording"
        return p.resolve().name or "recording"
    counts = Counter(base(p) for p, _ in entries)
    recs, seen = [], set()
    for p, where in entries:
        name = base(p)
        if counts[name] > 1:
            tag = hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:8]
            name = f"{name}-{tag}"
        if name in seen:  # the same recording twice: run it once
            continue
        seen.add(name)
        recs.append(Recording(path=p, name=name, listed_in=where))
    return recs
