"""SIGKILL a real ``fishtrack run`` at three random points, resume, compare with a clean run.

Each run is a subprocess of the command line (``python -m fishtrack.cli run``); the kill
points are drawn from a seeded generator among "after k stage-1 chunks are listed in the
manifest" (k from 1 to the chunk count - 1), "stage 1 finished, stage 2 running" and "after j
of stage 2's forward-pass chunks are listed" (j from 1 to 7 of the 8 chunks of 256 rows the
padded 2,048-row stream makes; ``fishtrack.batch.forward_store``). The
resumed folder's track.csv and track.parquet must be byte-identical to those of an
uninterrupted run into another folder, and summary.json equal once its run facts (timings,
chunks reused, host, pid) are dropped. Slow: five process starts, each importing JAX.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import fishtrack

pytestmark = pytest.mark.slow

SIZE = (160, 120)
ARGS = ["--batch-size", "8", "--chunk-frames", "8", "--stage2-chunk-rows", "256", "--no-video",
        "--quiet"]


def _cmd(dive, out):
    return [sys.executable, "-m", "fishtrack.cli", "run", str(dive), "--out", str(out), *ARGS]


def _chunks_listed(out):
    """(stage-1 chunks listed, stage 1 complete, stage-2 forward chunks listed)."""
    try:
        m = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return 0, False, 0
    return (len(m["chunks"]), bool(m["stage1"].get("complete")),
            len((m.get("stage2") or {}).get("chunks", {})))


def _run_and_kill(dive, out, when, timeout=600):
    """Start a run; SIGKILL it once ``when(n_chunks, stage1_done, n_stage2_chunks)`` is true."""
    proc = subprocess.Popen(_cmd(dive, out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    try:
        while proc.poll() is None:
            if when(*_chunks_listed(out)):
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return True
            if time.monotonic() - t0 > timeout:
                raise TimeoutError("run did not reach the kill point")
            time.sleep(0.02)
        return False  # finished before the kill point came
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _facts_dropped(path):
    s = json.loads(path.read_text())
    s.pop("timings_s")
    s.pop("run")
    return s


def test_sigkill_at_three_points_then_resume_equals_clean_run(tmp_path):
    dive = fishtrack.make_dive(tmp_path / "dive", seconds=2.0, seed=7, size=SIZE)
    n_chunks = 60 // 8 + 1  # 60 frames in chunks of 8: 7 full and one of 4
    clean = tmp_path / "clean"
    r = subprocess.run(_cmd(dive, clean), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr

    rng = np.random.default_rng(20261220)
    k1, k2 = sorted(rng.choice(np.arange(1, n_chunks - 1), size=2, replace=False).tolist())
    j = int(rng.integers(1, 8))
    out = tmp_path / "resumed"
    points = [lambda n, done, n2: n >= k1, lambda n, done, n2: n >= k2,
              lambda n, done, n2: done,  # the third while stage 2 runs
              lambda n, done, n2: n2 >= j]  # the fourth in stage 2's forward pass
    killed = [_run_and_kill(dive, out, when) for when in points]
    assert all(killed), f"a run finished before its kill point: {killed}"
    listed, _, listed2 = _chunks_listed(out)
    assert listed >= k2 and listed2 >= j
    r = subprocess.run(_cmd(dive, out), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["chunks_computed"] == 0  # every chunk came from the killed runs
    # stage 2 resumed after the last forward-pass chunk listed, and none is left afterwards
    assert summary["run"]["stage2_chunks_reused"] == listed2
    assert summary["run"]["stage2_chunks_computed"] == 8 - listed2
    assert not (out / "stage2").exists() and "stage2" not in json.loads(
        (out / "manifest.json").read_text())
    for name in ("track.csv", "track.parquet"):
        assert (out / name).read_bytes() == (clean / name).read_bytes(), name
    assert _facts_dropped(out / "summary.json") == _facts_dropped(clean / "summary.json")
    leftovers = [p.name for p in out.rglob("*") if ".partial" in p.name]
    assert not leftovers
