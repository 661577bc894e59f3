"""The test suite's one torch-skip policy (torch and kornia are the optional ``[torch]`` extra).

A JAX-only install must collect and run every JAX test. So no test module imports torch or a
``fishtrack_torch`` module directly; it takes them from :func:`torch_module`, which imports the
module when torch is installed and otherwise returns a placeholder that fails loudly when
used. Every test that touches torch carries ``@pytest.mark.torch`` (whole modules:
``pytestmark = pytest.mark.torch``; a backend parameter: :data:`BACKENDS`), and
``tests/conftest.py`` skips marked tests when torch is missing. A test that uses torch without
the mark fails on a JAX-only install with the placeholder's message, and
``tests/test_torch_skip_policy.py`` runs the collection with torch blocked.
"""

from __future__ import annotations

import importlib
import importlib.util
import types

import pytest

#: Set in a child process to make ``import torch`` fail (tests/conftest.py installs the block).
BLOCK_TORCH_ENV = "FISHTRACK_TEST_BLOCK_TORCH"
#: Top-level packages that are the torch extra.
TORCH_PACKAGES = ("torch", "kornia")
SKIP_REASON = "torch is not installed (the optional extra: pip install 'fishtrack[torch]')"


def _torch_importable() -> bool:
    # find_spec, not an import: a JAX-only run should not pay torch's import time.
    try:
        return importlib.util.find_spec("torch") is not None
    except ImportError:
        return False


HAS_TORCH = _torch_importable()


class _MissingModule(types.ModuleType):
    """Stands for a torch-side module on a JAX-only install; any use names the fix."""

    def __getattr__(self, attr: str):
        if attr.startswith("__"):
            raise AttributeError(attr)
        raise RuntimeError(f"{self.__name__}.{attr}: torch is not installed, and the test using it "
                           "lacks @pytest.mark.torch (see tests/_optional.py)")


def torch_module(name: str) -> types.ModuleType:
    """``importlib.import_module(name)`` with torch installed, else a placeholder module."""
    if HAS_TORCH:
        return importlib.import_module(name)
    return _MissingModule(name)


#: The ``backend`` parameter of tests that run both backends; the torch case is marked.
BACKENDS = ("jax", pytest.param("torch", marks=pytest.mark.torch))
