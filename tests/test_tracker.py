"""The engine end to end on a tiny synthetic dive: columns, estimation, bad input, CLI."""

import dataclasses
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import fishtrack
from fishtrack.core.config.features import FeatureConfig
from fishtrack.dive import DiveError, open_dive
from fishtrack.tracks import BASE_COLUMNS, FUSED_COLUMNS, Track

SIZE = (160, 120)


@pytest.fixture(scope="module")
def tiny_dive(tmp_path_factory):
    return fishtrack.make_dive(tmp_path_factory.mktemp("dive") / "d", seconds=1.0, seed=3,
                               size=SIZE)


@pytest.fixture(scope="module")
def tiny_track(tiny_dive):
    return fishtrack.track(tiny_dive, batch_size=8, show_progress=False)


def test_track_columns_and_csv_round_trip(tiny_dive, tiny_track, tmp_path):
    dive = open_dive(tiny_dive)
    tr = tiny_track
    assert len(tr) == dive.n_frames
    names = tr.ordered_names()
    assert tuple(names[:5]) == BASE_COLUMNS
    assert tr.has_fused_state
    assert tuple(names[5:11]) == FUSED_COLUMNS
    for c in FUSED_COLUMNS:
        assert f"{c}_sd" in tr.columns
    np.testing.assert_array_equal(tr["frame"], np.arange(dive.n_frames))
    np.testing.assert_allclose(tr["time_s"], np.arange(dive.n_frames) / dive.metadata.fps)
    # Invalid rows carry no position (not garbage).
    assert np.all(np.isnan(tr["x_px"][~tr["valid"]]))
    path = tr.to_csv(tmp_path / "t.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header[:11] == list(BASE_COLUMNS + FUSED_COLUMNS)
    back = Track.read_csv(path)
    np.testing.assert_array_equal(back["valid"], tr["valid"])
    np.testing.assert_allclose(back["x_px"], tr["x_px"], rtol=1e-5, equal_nan=True)


def test_estimates_are_finite_and_sds_positive(tiny_track):
    ok = tiny_track["state_valid"]
    for c in FUSED_COLUMNS:
        assert np.all(np.isfinite(tiny_track[c][ok]))
        assert np.all(tiny_track[f"{c}_sd"][ok] > 0)


def test_unknown_options_raise_clear_errors(tiny_dive):
    with pytest.raises(ValueError, match="unknown backend"):
        fishtrack.track(tiny_dive, backend="tf")
    with pytest.raises(ValueError, match="unknown method"):
        fishtrack.track(tiny_dive, method="yolo")
    with pytest.raises(ValueError, match="unknown estimator"):
        fishtrack.track(tiny_dive, estimator="magic")


def test_missing_metadata_names_the_file(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DiveError, match="metadata.json"):
        fishtrack.track(tmp_path / "empty")


def test_truncated_video_keeps_earlier_frames(tiny_dive, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(tiny_dive, broken)
    meta = json.loads((broken / "metadata.json").read_text())
    video = broken / meta["video"]
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])
    tr = fishtrack.track(broken, batch_size=8, show_progress=False, estimator="none")
    # Either fewer frames or unreadable ones, always reported; never a crash.
    assert len(tr) >= 1
    assert tr.problems, "a truncated video must leave a problem line"


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "fishtrack.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


HELP_COMMANDS = [[], ["demo"], ["synth"], ["run"], ["sonar"], ["sonar", "record"],
                 ["sonar", "emulate"], ["sonar", "show"], ["tune-gabor"], ["fit-fusion"], ["bench"]]

# Runs ``python -m fishtrack.cli CMD --help`` for every command in one child Python (its
# ``__main__`` through runpy, as ``-m`` does), each with its own stdout and stderr: one
# interpreter start and import of the package instead of eleven (≈ 1 CPU-s each).
_HELP_CHILD = """
import contextlib, io, json, runpy, sys
results = []
for cmd in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    sys.argv = ["fishtrack", *cmd, "--help"]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            runpy.run_module("fishtrack.cli", run_name="__main__", alter_sys=True)
            code = "returned without exiting"
        except SystemExit as exc:
            code = exc.code
        except BaseException as exc:  # an import or parser error of this command
            code = repr(exc)
    results.append([code, out.getvalue(), err.getvalue()])
print(json.dumps(results))
"""


@pytest.fixture(scope="module")
def cli_help():
    r = subprocess.run([sys.executable, "-c", _HELP_CHILD, json.dumps(HELP_COMMANDS)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return dict(zip(map(tuple, HELP_COMMANDS), json.loads(r.stdout.splitlines()[-1])))


@pytest.mark.parametrize("cmd", HELP_COMMANDS)
def test_cli_help(cmd, cli_help):
    code, out, err = cli_help[tuple(cmd)]
    assert code == 0, err
    assert "usage:" in out
    assert out.startswith(f"usage: fishtrack {' '.join(cmd)}".rstrip() + " ")


def test_cli_failure_is_one_line_and_nonzero(tmp_path):
    r = _cli("run", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"), "--quiet")
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error" in lines[0], r.stderr


def test_cli_run_writes_outputs(tiny_dive, tmp_path):
    """``run`` writes its outputs and takes a ``tune-gabor`` JSON (``--gabor-config``), whose
    Gabor settings are the ones the run used (its summary's settings), the rest the preset's."""
    out = tmp_path / "run"
    # what 'fishtrack tune-gabor' writes: {"gabor": {...every GaborConfig field...}, ...}
    gabor = dataclasses.asdict(FeatureConfig.tuned().gabor)
    gabor.update(sigma_x=2.5, period=9.0, orientation=0.3, carrier_phase=0.4)
    gabor_json = tmp_path / "gabor.json"
    gabor_json.write_text(json.dumps({"gabor": gabor, "kept": "fit"}))
    r = _cli("run", str(tiny_dive), "--out", str(out), "--quiet", "--batch-size", "8",
             "--gabor-config", str(gabor_json))
    assert r.returncode == 0, r.stderr
    for name in ("track.csv", "summary.json", "track.png", "annotated.mp4"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert "evaluation" in summary and "detection_rate" in summary["evaluation"]
    used = summary["settings"]["feature_config"]["gabor"]
    for key in ("sigma_x", "period", "orientation", "carrier_phase"):
        assert used[key] == pytest.approx(gabor[key]), key
    assert used["n_orientations"] == FeatureConfig.tuned().gabor.n_orientations


def test_evaluate_rejects_truth_that_does_not_fit(tiny_dive, tiny_track, tmp_path):
    dive = open_dive(tiny_dive)
    short = shutil.copytree(tiny_dive, tmp_path / "short")
    lines = (short / "truth.csv").read_text().splitlines()
    (short / "truth.csv").write_text("\n".join(lines[:5]) + "\n")
    with pytest.raises(ValueError, match="truth.csv has 4 rows"):
        fishtrack.evaluate(tiny_track, open_dive(short))
    # a truth file without the synthetic-only flags still evaluates (all visible frames count)
    cols = lines[0].split(",")
    keep = [i for i, c in enumerate(cols) if c not in ("side_on", "fully_visible")]
    bare = shutil.copytree(tiny_dive, tmp_path / "bare")
    (bare / "truth.csv").write_text("\n".join(",".join(r.split(",")[i] for i in keep)
                                              for r in lines) + "\n")
    ev = fishtrack.evaluate(tiny_track, open_dive(bare))
    visible = dive.truth["visible"].astype(bool).sum()
    assert ev["eligible_frames"] == visible
