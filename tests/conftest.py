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


def _share_compiled_programs() -> bool:
    """One persistent JAX compilation cache for the whole test run: both xdist workers and
    the child pytests (tests/test_annotations.py, test_torch_skip_policy.py) compile many of
    the same programs (the Gabor path, the EKF, the sonar chain at the shared test shapes),
    and compiling dominates the default run on a 2-core machine. The folder lives for one run
    only (a fresh cache each run, so no test depends on an earlier run) and is removed at its
    end by the process that made it; ``FISHTRACK_TEST_COMPILE_CACHE=0`` turns it off.
    Returns whether this process made the folder."""
    if os.environ.get("FISHTRACK_TEST_COMPILE_CACHE", "1") == "0":
        return False
    import tempfile

    folder = os.environ.get("FISHTRACK_TEST_COMPILE_CACHE_DIR")
    made = not folder
    if made:
        # The xdist controller loads this file first; its workers and the child pytests
        # inherit the folder through the environment.
        folder = tempfile.mkdtemp(prefix="fishtrack-test-jax-cache-")
        os.environ["FISHTRACK_TEST_COMPILE_CACHE_DIR"] = folder
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    return made


_MADE_COMPILE_CACHE = _share_compiled_programs()


def pytest_unconfigure(config):
    if _MADE_COMPILE_CACHE:
        import shutil

        shutil.rmtree(os.environ["FISHTRACK_TEST_COMPILE_CACHE_DIR"], ignore_errors=True)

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
