"""The jaxtyping annotations of both backends hold at test time (checked by beartype).

A child pytest runs a representative set of each backend's reference tests with jaxtyping's
pytest plugin (``--jaxtyping-packages=fishtrack_jax,fishtrack_torch,beartype.beartype``):
every annotated function and NamedTuple of ``fishtrack_jax`` and ``fishtrack_torch`` is then
checked on every call, shapes and dtypes included (under ``jit`` the check runs once, while
tracing). The set covers each op family of both backends: preprocessing, Gabor, Canny,
projection and lines, matching, Hough and affine, the sonar scan ops and their parity test,
the estimation equations.

Why a subset in a child process and not the plugin on the whole default run: the bad-input
tests assert our own ``ValueError`` messages, which a type check would pre-empt (they are
deselected here), and checking every call of the long SIFT, tracker and estimation tests
would make the default run slower for little gain. For a full check run
``pytest --jaxtyping-packages=fishtrack_jax,fishtrack_torch,beartype.beartype -k "not bad"``.
"""

import os
import subprocess
import sys

import pytest

from conftest import REPO

pytest.importorskip("beartype", reason="the test extra's beartype checks the annotations")

CHECKED_FILES = ["test_preprocess.py", "test_gabor.py", "test_canny.py", "test_projection_lines.py",
                 "test_matching.py", "test_hough_affine.py", "test_sonar_image_ops.py",
                 "test_sonar_parity.py", "test_estimation_equations.py"]
#: Tests of bad input check our messages; a failed type check would answer first.
DESELECT = "not bad and not raise and not gate_errors"


#: Two halves of about equal cost, each in its own file (``test_annotations.py`` and
#: ``test_annotations_half1.py``), because the README's command distributes whole files
#: (``--dist loadfile``): in one file both child runs went to the same worker, one after the other.
HALVES = [CHECKED_FILES[0::2], CHECKED_FILES[1::2]]


def run_annotated_reference_tests(files):
    """The child pytest over ``files`` with jaxtyping's runtime checks on both backends."""
    # The compiled-program cache off: a CLI test run in-process earlier in this worker leaves
    # its folder in os.environ, and a program loaded from disk skips jit's own cache, which
    # test_sonar_image_ops counts (it failed so, order-dependently, in round 15).
    env = dict(os.environ, PYTHONPATH=str(REPO), FISHTRACK_EXECUTABLE_CACHE="0")
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", "-q",
                        "--jaxtyping-packages=fishtrack_jax,fishtrack_torch,beartype.beartype",
                        "-m", "not slow", "-k", DESELECT, *(f"tests/{f}" for f in files)],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-3000:]
    assert " passed" in r.stdout and "TypeCheckError" not in r.stdout, r.stdout[-3000:]


def test_annotations_hold_on_the_reference_tests_half0():
    run_annotated_reference_tests(HALVES[0])
