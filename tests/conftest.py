"""Shared test settings: strict JAX, the shared field data, small shared fixtures, and the
torch-skip policy (tests/_optional.py)."""

import importlib.abc
import os
import pathlib
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One JAX CPU device for the test run, its workers and children (``fishtrack run`` and
# ``fishtrack.track`` would otherwise take one per core when they start JAX: the outputs are
# the same, tests/test_batch_cpu_devices.py checks that with the default count, but which
# test of a worker starts JAX first would decide its programs and compile counts). Tests of
# several devices set ``jax_num_cpu_devices`` or ``--cpu-devices`` in a child process.
os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")


_OWNED_CACHE: list[str] = []  # the folder this process made, and so removes


def _share_compiled_programs() -> None:
    """One persistent JAX compilation cache for this test run: its xdist workers and every
    child process they start (the CLI runs, the annotation and torch-blocked child pytests)
    compile a program once between them instead of once each. The pytest process that starts
    first makes the folder (its workers and children inherit it through the environment), so
    it is new for each run — no run is faster for what an earlier one left, as on CI's clean
    machine — and that process removes it at the end. ``FISHTRACK_TEST_COMPILE_CACHE=0`` turns
    it off; a ``JAX_COMPILATION_CACHE_DIR`` already set is left alone."""
    if os.environ.get("FISHTRACK_TEST_COMPILE_CACHE", "1") == "0" or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    import tempfile

    folder = tempfile.mkdtemp(prefix="fishtrack-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    _OWNED_CACHE.append(folder)
    # Every program, not only those over JAX's 1 s default: most of a test run's programs are
    # small, and it is their number that costs.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


_share_compiled_programs()


#: The XLA flag the test run compiles with (``_compile_for_tests``).
TEST_XLA_FLAG = "--xla_backend_optimization_level=0"


def _compile_for_tests() -> None:
    """XLA's LLVM back end at optimisation level 0 for this test run, its workers and children.

    Why: compiling is most of the suite's time (hundreds of small programs, each run a few
    times on tiny inputs): on the 2-core machine, idle, the same 956 tests ran in 10 min 18 s
    at level 0 and 13 min 42 s at the default level (2026-12-21). XLA's
    graph passes (fusion, layout) still run; what changes is LLVM's code generation, so
    results agree with the default level to float rounding, not always bit for bit — a test
    that compares two programs of ours at 1e-6 (the split Gabor bank) runs its child at the
    default level (``xla_default_level_env``). ``FISHTRACK_TEST_XLA_OPT=default`` runs the whole
    suite at the users' level; benchmarks never use this file."""
    if os.environ.get("FISHTRACK_TEST_XLA_OPT", "0") == "default":
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {TEST_XLA_FLAG}".strip()


_compile_for_tests()


def xla_default_level_env(env: dict) -> dict:
    """``env`` for a child process that compiles at XLA's default level (the flag removed)."""
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if f != TEST_XLA_FLAG)
    out = dict(env, FISHTRACK_TEST_XLA_OPT="default")
    if flags:
        out["XLA_FLAGS"] = flags
    else:
        out.pop("XLA_FLAGS", None)
    return out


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

# FISHTRACK_TEST_PROFILE=DIR: per-test CPU seconds and JAX compile counts into DIR
# (tests/_cpu_profile.py, docs/testing.md).
if os.environ.get("FISHTRACK_TEST_PROFILE"):
    from _cpu_profile import pytest_runtest_protocol  # noqa: E402, F401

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


# What `fishtrack.cli.main` sets for its own process (the compiled-program cache's folder and
# switch). A test (or a module-scoped fixture) that calls `main` in-process would otherwise
# hand them to every later test of its worker: test_sonar_image_ops' jit-cache count read 0
# after one, order-dependently. After every test they go back to what the session started
# with (not to what the test started with: a module fixture sets them before that).
_CLI_ENV = ("FISHTRACK_EXECUTABLE_CACHE_DIR", "FISHTRACK_EXECUTABLE_CACHE")
_CLI_ENV_AT_START = {k: os.environ.get(k) for k in _CLI_ENV}


@pytest.fixture(autouse=True)
def _restore_cli_environment():
    yield
    for k, v in _CLI_ENV_AT_START.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def pytest_collection_modifyitems(config, items):
    """Skip the tests marked ``torch`` when torch is not installed (tests/_optional.py)."""
    if HAS_TORCH:
        return
    skip = pytest.mark.skip(reason=SKIP_REASON)
    for item in items:
        if item.get_closest_marker("torch") is not None:
            item.add_marker(skip)


def pytest_unconfigure(config):
    """Remove this run's compilation cache (the process that made it: the controller, after
    its workers are done)."""
    import shutil

    for folder in _OWNED_CACHE:
        shutil.rmtree(folder, ignore_errors=True)
