"""Shared test settings: strict JAX, the shared field data, small shared fixtures, and the
torch-skip policy (tests/_optional.py)."""

import importlib.abc
import os
import pathlib
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")


class _BlockTorch(importlib.abc.MetaPathFinder):
    """Makes ``import torch`` / ``import kornia`` fail as on a JAX-only install."""

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "kornia"):
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test run)", name=name)
        return None


# Set by tests/test_torch_skip_policy.py in a child pytest; installed before anything imports torch.
if os.environ.get("FISHTRACK_TEST_BLOCK_TORCH") == "1":
    sys.meta_path.insert(0, _BlockTorch())

import jax  # noqa: E402
import pytest  # noqa: E402

from _optional import HAS_TORCH, SKIP_REASON  # noqa: E402

# Strict settings (STYLE.md §10): implicit rank promotion is a bug in a vectorised op.
jax.config.update("jax_numpy_rank_promotion", "raise")

REPO = pathlib.Path(__file__).resolve().parents[1]
# CI puts shared/ beside the clone; a user's fresh clone has none, and tests that read it
# skip with this reason.
SHARED = REPO.parent / "shared"
SEANET_CAPTURE = SHARED / "data" / "seanet" / "udphub_micron_dst_2017-11-02.csv"


def require_shared(path: pathlib.Path) -> pathlib.Path:
    """Return *path*, or skip the calling test with a clear reason when it is absent."""
    if not path.exists():
        pytest.skip(f"field data not present: {path} (shared/ lies beside the clone in CI only)")
    return path


@pytest.fixture(scope="session")
def seanet_capture_path() -> pathlib.Path:
    return require_shared(SEANET_CAPTURE)


def pytest_collection_modifyitems(config, items):
    """Skip the tests marked ``torch`` when torch is not installed (tests/_optional.py)."""
    if HAS_TORCH:
        return
    skip = pytest.mark.skip(reason=SKIP_REASON)
    for item in items:
        if item.get_closest_marker("torch") is not None:
            item.add_marker(skip)
