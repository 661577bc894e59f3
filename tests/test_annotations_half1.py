"""The second half of :mod:`test_annotations`' child runs, in its own file so that
pytest-xdist's ``--dist loadfile`` gives it to the other worker."""

import pytest

pytest.importorskip("beartype", reason="the test extra's beartype checks the annotations")

from test_annotations import HALVES, run_annotated_reference_tests  # noqa: E402


def test_annotations_hold_on_the_reference_tests_half1():
    run_annotated_reference_tests(HALVES[1])
