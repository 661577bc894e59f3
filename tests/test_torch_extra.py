"""Without torch installed, the torch backend says which extra to install (in a child process
whose import system refuses ``torch``, so that this test runs where torch is installed too)."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]

_BLOCK_TORCH = textwrap.dedent("""
    import importlib.abc, sys

    class _NoTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, _NoTorch())
    for m in [m for m in sys.modules if m == "torch" or m.startswith("torch.")]:
        del sys.modules[m]
""")


def _run(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-c", _BLOCK_TORCH + textwrap.dedent(code)],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=300)


@pytest.mark.parametrize("module", ["fishtrack_torch", "fishtrack_torch.sift",
                                    "fishtrack_torch.backend", "fishtrack_torch.sonar"])
def test_importing_the_torch_package_without_torch_names_the_extra(module):
    r = _run(f"""
        try:
            import {module}
        except ImportError as e:
            print("ERROR:", e)
        else:
            print("imported")
    """)
    assert r.returncode == 0, r.stderr
    assert "ERROR: fishtrack_torch needs PyTorch and kornia" in r.stdout, r.stdout
    assert "pip install 'fishtrack[torch]'" in r.stdout


def test_backend_registry_without_torch_names_the_extra_and_jax_still_works():
    r = _run("""
        from fishtrack.backends import get
        try:
            get("torch")
        except ImportError as e:
            print("ERROR:", e)
        b = get("jax")
        print("jax ok", b.name)
        import fishtrack, fishtrack.tracker, fishtrack.tune_gabor, fishtrack.cli.fit_fusion
        print("app ok")
    """)
    assert r.returncode == 0, r.stderr
    assert "ERROR: backend 'torch' is not available" in r.stdout, r.stdout
    assert "pip install 'fishtrack[torch]'" in r.stdout
    assert "jax ok jax" in r.stdout and "app ok" in r.stdout


def test_tracker_with_torch_backend_without_torch_says_what_to_install(tmp_path):
    r = _run("""
        import numpy as np
        from fishtrack.tracker import _gabor_stage
        try:
            _gabor_stage(None, "torch", 4, None, False, [])
        except ImportError as e:
            print("ERROR:", e)
    """)
    assert r.returncode == 0, r.stderr
    assert "pip install 'fishtrack[torch]'" in r.stdout, r.stdout
