"""The public surface: names and signatures pinned, and the two backends kept as twins.

``tests/api_surface.json`` pins every public name and signature of ``fishtrack``,
``fishtrack.core.config``, ``fishtrack_jax.*`` and ``fishtrack_torch.*``. After an intended
API change, regenerate it with one command from the repository root and commit the diff:

    PYTHONPATH=$PWD .venv/bin/python tests/_api_surface.py --write
"""

import difflib
import importlib
import inspect
import json

import pytest

import _api_surface
import fishtrack

PUBLIC = ["Dive", "DiveError", "SiftTracker", "Track", "evaluate", "find_contacts", "make_dive",
          "open_dive", "track"]

# Modules that exist in both backends with the same public functions and parameters.
# (fishtrack_jax.sharding is JAX-only: torch spreads its ops over its own threads.)
TWIN_MODULES = ["preprocess", "gabor", "canny", "projection", "lines", "features", "sonar",
                "matching", "hough", "affine", "sift"]


def test_fishtrack_public_names():
    for name in PUBLIC:
        assert name in fishtrack.__all__
        assert getattr(fishtrack, name) is not None
    # importing the submodules must not shadow the functions of the same stem
    importlib.import_module("fishtrack.tracker")
    importlib.import_module("fishtrack.tracks")

    assert callable(fishtrack.track) and not inspect.ismodule(fishtrack.track)


def test_import_fishtrack_does_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, fishtrack, fishtrack.dive, fishtrack.sonar, fishtrack.tracker, "
            "fishtrack.synth, fishtrack.cli; fishtrack.track; fishtrack.SiftTracker; "
            "print('torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False", "backend-neutral code imported torch"


def _public_functions(mod):
    names = getattr(mod, "__all__", None) or [n for n in dir(mod) if not n.startswith("_")]
    out = {}
    for n in names:
        obj = getattr(mod, n, None)
        if inspect.isfunction(obj) and obj.__module__.startswith(mod.__name__.split(".")[0]):
            out[n] = obj
        elif callable(obj) and hasattr(obj, "__wrapped__"):
            out[n] = obj
    return out


@pytest.mark.torch
@pytest.mark.parametrize("name", TWIN_MODULES)
def test_backends_are_twins(name):
    jmod = importlib.import_module(f"fishtrack_jax.{name}")
    tmod = importlib.import_module(f"fishtrack_torch.{name}")
    jf, tf = _public_functions(jmod), _public_functions(tmod)
    missing = sorted(set(jf) - set(tf))
    assert not missing, f"fishtrack_torch.{name} lacks {missing}"
    for fname, fn in jf.items():
        jp = list(inspect.signature(inspect.unwrap(fn)).parameters)
        tsig = inspect.signature(inspect.unwrap(tf[fname])).parameters
        tp = list(tsig)
        # Same parameters in the same order; torch may add trailing optional ones that tune
        # its own execution (e.g. a precomputed sampler), never required ones.
        assert tp[: len(jp)] == jp, f"{name}.{fname}: jax params {jp} != torch params {tp}"
        extra = [p for p in tp[len(jp):] if tsig[p].default is inspect.Parameter.empty]
        assert not extra, f"{name}.{fname}: torch-only required params {extra}"


@pytest.mark.parametrize("package", [pytest.param(p, marks=pytest.mark.torch) if p == "fishtrack_torch"
                                     else p for p in _api_surface.PACKAGES])
def test_api_surface_is_pinned(package):
    """The public names and signatures equal the pinned file (see the module docstring)."""
    pinned = json.loads(_api_surface.SURFACE_FILE.read_text())[package]
    now = _api_surface.surface(package)
    if now != pinned:
        dump = lambda d: json.dumps(d, indent=1, sort_keys=True, ensure_ascii=False).splitlines()  # noqa: E731
        diff = "\n".join(difflib.unified_diff(dump(pinned), dump(now), "api_surface.json", "now",
                                               lineterm="", n=1))
        pytest.fail(f"the public API of {package} changed; if intended, regenerate with "
                    f"`PYTHONPATH=$PWD .venv/bin/python tests/_api_surface.py --write`:\n{diff}")
