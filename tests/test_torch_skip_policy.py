"""The torch-skip policy (tests/_optional.py) holds: with torch blocked, as on a JAX-only
install, the whole suite collects and the torch tests are skipped, not errors."""

import os
import subprocess
import sys

from conftest import REPO

TORCH_ONLY_FILES = ["test_sift_torch.py", "test_sonar_parity.py", "test_features_parity.py",
                    "test_sift_parity.py"]


def _pytest_without_torch(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, FISHTRACK_TEST_BLOCK_TORCH="1", PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider",
                           *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)


def test_block_really_blocks_torch():
    env = dict(os.environ, FISHTRACK_TEST_BLOCK_TORCH="1")
    code = ("import sys; sys.path.insert(0, 'tests'); import conftest, _optional\n"
            "try:\n    import torch\nexcept ImportError:\n    print('blocked', _optional.HAS_TORCH)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.stdout.strip() == "blocked False", r.stdout + r.stderr


def test_suite_collects_without_torch_and_skips_the_torch_tests():
    r = _pytest_without_torch("--collect-only", "-q", "tests")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    assert "error" not in r.stdout.lower().splitlines()[-1], r.stdout[-2000:]
    # The torch-only modules collect (their tests then skip), and the JAX tests are all there.
    for name in TORCH_ONLY_FILES:
        assert f"tests/{name}::" in r.stdout, name
    # Running a torch-only module and a mixed one: torch tests skip with the policy's reason,
    # JAX tests pass.
    r = _pytest_without_torch("-q", "-rs", "tests/test_sonar_parity.py", "tests/test_canny.py")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    assert "torch is not installed" in r.stdout and " passed" in r.stdout, r.stdout[-3000:]
