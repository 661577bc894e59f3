"""No file of the repository keeps a merge's conflict markers.

Round 16's merges left ``<<<<<<< HEAD`` / ``>>>>>>> lostsearch`` blocks in two docs; nothing
failed, because nothing reads the docs.  This scans every tracked text file.
"""

import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
MARKERS = ("<<<<<<< ", ">>>>>>> ")


def _tracked_files():
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return [ROOT / p for p in out.splitlines() if p.endswith((".md", ".py", ".toml", ".cfg", ".txt", ".yml", ".yaml"))]


def test_no_conflict_markers():
    found = []
    for path in _tracked_files():
        if not path.is_file():
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if line.startswith(MARKERS) or line == "=======" and _between_markers(path):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line[:40]}")
    assert not found, "merge conflict markers left in:\n" + "\n".join(found)


def _between_markers(path):
    text = path.read_text(encoding="utf-8", errors="replace")
    return "\n<<<<<<< " in "\n" + text
