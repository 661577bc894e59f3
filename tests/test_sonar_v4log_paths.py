"""Issue 13: ``find_contacts``, ``fishtrack sonar show``, ``fishtrack sonar track`` and the
run's sonar stage take the real SeaNet ``.V4LOG`` fixture (the start of a real log: 12 of the
468 records its header announces): no exception, the truncation said, the outputs written."""

import csv
import types

import pytest

from conftest import SHARED, require_shared
from fishtrack import tracker
from fishtrack.sonar import open_pings
from fishtrack.sonar.contacts import find_contacts
from fishtrack.sonar.scans import pings_to_scans


@pytest.fixture(scope="module")
def v4log():
    return require_shared(SHARED / "data" / "seanet" / "micron_v4log_first12.V4LOG")


def test_v4log_through_find_contacts_show_track_and_the_run(v4log, tmp_path):
    from fishtrack.cli import main

    with pytest.warns(UserWarning, match="truncated"):
        pings = open_pings(v4log)
    n_scans = len(pings_to_scans(pings))
    assert len(pings) == 12 and n_scans >= 1
    with pytest.warns(UserWarning, match="truncated"):
        contacts = find_contacts(v4log)
    assert isinstance(contacts, list) and len(contacts) <= n_scans
    with pytest.warns(UserWarning, match="truncated"):
        assert main(["sonar", "track", str(v4log), "--out", str(tmp_path / "track"), "--quiet"]) == 0
    with open(tmp_path / "track" / "contacts.csv") as fh:
        assert len(list(csv.DictReader(fh))) == n_scans
    assert (tmp_path / "track" / "track.png").stat().st_size > 0
    with pytest.warns(UserWarning, match="truncated"):
        assert main(["sonar", "show", str(v4log), "--out", str(tmp_path / "show")]) == 0
    assert list((tmp_path / "show").glob("*.png"))
    # The run's sonar stage: the truncation is a problem line naming the file and offset.
    problems: list[str] = []
    dive = types.SimpleNamespace(sonar_capture_path=v4log, metadata=types.SimpleNamespace(sonar={}))
    got = tracker._sonar_stage(dive, "jax", problems)
    assert isinstance(got, list)
    assert any(str(v4log) in p and "ends early at byte offset" in p for p in problems), problems
