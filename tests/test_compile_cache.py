"""The command line keeps compiled JAX programs on disk (issue 14: compile once), and can be told not to."""

from __future__ import annotations

import os
import subprocess
import sys


def _run(tmp_path, *extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env.update(XDG_CACHE_HOME=str(tmp_path / "cache"), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    env.pop("FISHTRACK_COMPILE_CACHE", None)
    proc = subprocess.run([sys.executable, "-m", "fishtrack", *extra, "bench", "matching", "--quick"],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return tmp_path / "cache" / "fishtrack" / "jax"


def test_cli_fills_the_persistent_compile_cache(tmp_path):
    cache = _run(tmp_path)
    assert cache.is_dir() and any(cache.iterdir()), "no compiled program was cached"


def test_no_compile_cache_leaves_no_cache(tmp_path):
    cache = _run(tmp_path, "--no-compile-cache")
    assert not cache.exists()
