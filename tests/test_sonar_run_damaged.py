"""Issue 13: a damaged ``.ftsonar`` capture in a dive — one flipped bit inside a record and
1,000 bytes appended — costs the run (``fishtrack run``'s sonar stage) only the damaged
record: the other records' contacts are kept and each dropped stretch is a problem line
naming the file and its byte offset (before: the whole capture was dropped behind a broad
``except`` with exit status 0)."""

import types

import numpy as np

from fishtrack import tracker
from fishtrack.sonar import open_pings
from fishtrack.sonar.synth import SonarScene, TurningFish, write_dive_sonar


def _dive(path):
    return types.SimpleNamespace(sonar_capture_path=path, metadata=types.SimpleNamespace(sonar={}))


def test_damaged_capture_keeps_the_good_records_and_names_the_bad_ones(tmp_path):
    # A fish inside the camera's reach (the contacts feed the video tracker: cut at 2 m).
    traj = TurningFish(centre_x_m=1.2, radius_m=0.4, speed_m_s=0.5)
    info = write_dive_sonar(tmp_path, traj, None, 40.0, 5, scene=SonarScene(trajectory=traj, seed=5))
    clean = tmp_path / info["capture"]
    problems: list[str] = []
    ref = tracker._sonar_stage(_dive(clean), "jax", problems)
    assert problems == [] and len(ref) >= 5

    # The damage: a flipped bit in the middle of the file and 1,000 bytes of garbage after it.
    data = bytearray(clean.read_bytes())
    n_pings = len(open_pings(clean))
    data[len(data) // 2] ^= 0x10
    data += np.random.default_rng(0).integers(0, 256, 1000, dtype=np.uint8).tobytes()
    bad = tmp_path / "damaged.ftsonar"
    bad.write_bytes(bytes(data))

    problems = []
    got = tracker._sonar_stage(_dive(bad), "jax", problems)
    # The bad stretches are named by byte offset, the file named; the rest is kept.
    assert problems and all(str(bad) in p and "byte offset" in p for p in problems), problems
    assert any(f"byte offset {len(data) - 1000}" in p or "ends early" in p for p in problems), problems
    assert not any("not used" in p for p in problems), problems
    assert len(_quiet(bad)) == n_pings - 1  # one record lost
    # One ping lost shifts each sweep's own statistics a little (the per-range level, the
    # background): the contacts stay where they were (1 cm, one ping's time), one sweep aside.
    same = sum(any(abs(c.time_s - r.time_s) < 0.05 and abs(c.range_m - r.range_m) < 0.01 for c in got) for r in ref)
    assert same >= len(ref) - 1, (same, len(ref))


def _quiet(path):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return open_pings(path)


def test_sonar_stage_in_a_thread_gives_the_inline_stage_and_raises_its_errors(tmp_path, monkeypatch):
    """``fishtrack run`` runs the sonar stage in a thread during perception
    (``tracker.SonarStage``): the same contacts and problem lines as the stage run inline on a
    damaged capture, and an exception inside the thread reaches the caller."""
    traj = TurningFish(centre_x_m=1.2, radius_m=0.4, speed_m_s=0.5)
    info = write_dive_sonar(tmp_path, traj, None, 20.0, 5, scene=SonarScene(trajectory=traj, seed=5))
    data = bytearray((tmp_path / info["capture"]).read_bytes())
    data[len(data) // 2] ^= 0x10
    bad = tmp_path / "damaged.ftsonar"
    bad.write_bytes(bytes(data))
    problems: list[str] = []
    ref = tracker._sonar_stage(_dive(bad), "jax", problems)
    got, got_problems, seconds = tracker.SonarStage(_dive(bad), "jax")()
    assert problems and got_problems == problems
    assert len(got) == len(ref) > 0 and got == ref
    assert seconds > 0

    def boom(*a, **k):
        raise MemoryError("sonar thread ran out of memory")

    monkeypatch.setattr(tracker, "_sonar_stage", boom)
    stage = tracker.SonarStage(_dive(bad), "jax")
    import pytest

    with pytest.raises(MemoryError, match="sonar thread ran out of memory"):
        stage()
