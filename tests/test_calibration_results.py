"""The held-out figures of ``python -m benchmarks.calibrate_fusion`` (issue 12), read from the
json it wrote (``benchmarks/results/calibrate_fusion.json``), against the issue's bands: 2σ
coverage of range, bearing and depth within 90–98 % pooled over the held-out frames and within
80–100 % on at least 90 % of the held-out dives. Where the run does not reach a band the test
is an xfail(strict=True) naming the measured figure, so that reaching it shows up."""

from __future__ import annotations

import json
import pathlib

import pytest

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "calibrate_fusion.json"


@pytest.fixture(scope="module")
def doc():
    if not RESULTS.exists():
        pytest.skip(f"{RESULTS} not written (run python -m benchmarks.calibrate_fusion)")
    return json.loads(RESULTS.read_text())


def test_calibration_and_held_out_sets_are_disjoint_and_cover_every_scenario(doc):
    from fishtrack.synth import SCENARIOS

    cal = {(s["scenario"], s["seed"], tuple(s["size"])) for s in doc["calibration_set"]}
    held = {(s["scenario"], s["seed"], tuple(s["size"])) for s in doc["held_out_set"]}
    assert cal and held and not cal & held
    assert not {s for _, s, _ in cal} & {s for _, s, _ in held}
    assert {s["scenario"] for s in doc["held_out_set"]} == set(SCENARIOS)
    assert doc["sizes"]["held_out_dives"] == len(doc["held_out_set"])


# (quantity, xfail reason or None): the figures of the committed run (6 + 6 dives, 320×240, 10 s)
POOLED = [("range_m", "pooled held-out range coverage 100 %: over-covered (the band is too wide)"),
          ("bearing_rad", None),
          ("depth_m", "pooled held-out depth coverage 81 %: under-covered (fooled dives)")]
PER_DIVE = [("range_m", None), ("bearing_rad", None),
            ("depth_m", "depth coverage inside 80-100 % on 4 of 6 held-out dives (67 %)")]


def _case(name, reason):
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", [_case(*c) for c in POOLED])
def test_held_out_pooled_coverage_in_the_issue_band(doc, name):
    cov = doc["held_out"]["smoothed_with_sonar"][name]["coverage_2sd"]
    assert 0.90 <= cov <= 0.98, cov


@pytest.mark.parametrize("name", [_case(*c) for c in PER_DIVE])
def test_held_out_per_dive_coverage_in_80_100_on_90_percent_of_dives(doc, name):
    share = doc["held_out"]["smoothed_with_sonar"][name]["per_dive_coverage"]["share_in_80_100"]
    assert share >= 0.90, share


@pytest.mark.xfail(strict=True, reason="held-out range RMSE with sonar 10.2 cm (the issue asks <= 5 cm)")
def test_held_out_range_rmse_with_sonar(doc):
    assert doc["held_out"]["smoothed_with_sonar"]["range_m"]["rmse"] <= 0.05


@pytest.mark.xfail(strict=True, reason="held-out bearing RMSE with sonar 1.6 deg (the issue asks <= 1 deg)")
def test_held_out_bearing_rmse_with_sonar(doc):
    assert doc["held_out"]["smoothed_with_sonar"]["bearing_rad"]["rmse"] <= 0.0175
