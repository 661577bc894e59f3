"""``fishtrack run --workers/--scheduler``: a real Dask LocalCluster equals the serial run.

Four tiny dives run serially in this process (the reference), then on a LocalCluster of two
worker processes (30 frames in chunks of 8: one task per chunk for stage 1, then one per
recording for stage 2), then again on two workers while one worker process is killed
(SIGKILL to its pid, found with ``client.run(os.getpid)``) in a chunk task of a recording
that already has a finished part: Dask reschedules the dead worker's task, and the
recording's task adopts the parts in the shared folder. Every track.csv and track.parquet must be byte-identical to the serial run's.
Slow: each worker process imports JAX and loads the compiled programs.
"""

import json
import os
import signal
import threading
import time

import pytest

import fishtrack
from fishtrack.batch import expand_recordings, run_batch
from fishtrack.core.config.batch import BatchConfig

pytestmark = pytest.mark.slow
distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")

SIZE = (160, 120)
CHUNK = BatchConfig(chunk_frames=8)
KW = {"backend": "jax", "method": "gabor", "batch_size": 8, "estimator": "ekf",
      "smooth": True, "use_sonar": True, "show_progress": False}


@pytest.fixture(scope="module")
def season(tmp_path_factory):
    root = tmp_path_factory.mktemp("season")
    dives = [fishtrack.make_dive(root / f"dive{i}", seconds=1.0, seed=10 + i, size=SIZE)
             for i in range(4)]
    recs = expand_recordings(dives)
    serial = root / "serial"
    results = run_batch(recs, serial, KW, video=False, batch_config=CHUNK)
    assert all(r.ok for r in results), [r.message for r in results]
    return recs, serial


@pytest.fixture
def compile_cache(monkeypatch):
    # worker processes inherit the environment: share the test run's compile cache
    # (tests/conftest.py), else the command line's
    from fishtrack.cli import compile_cache_dir

    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(compile_cache_dir()))
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")


def _same_files(recs, a, b):
    for r in recs:
        for name in ("track.csv", "track.parquet"):
            assert (a / r.name / name).read_bytes() == (b / r.name / name).read_bytes(), \
                (r.name, name)


def test_local_cluster_of_two_workers_equals_serial(season, tmp_path, compile_cache):
    recs, serial = season
    results = run_batch(recs, tmp_path / "dask", KW, video=False, batch_config=CHUNK,
                        workers=2)
    assert sorted(r.name for r in results if r.ok) == sorted(r.name for r in recs)
    hosts = {r.summary["run"]["pid"] for r in results}
    assert len(hosts) == 2  # both workers took recordings
    # 30 frames in chunks of 8: stage 1 ran as one task per chunk, stage 2 once per recording
    assert all(r.summary["run"]["chunks_by_tasks"] == 4 for r in results), \
        [r.summary["run"] for r in results]
    assert not any((tmp_path / "dask" / r.name / "stage1-parts").exists() for r in recs)
    _same_files(recs, serial, tmp_path / "dask")


def test_a_killed_worker_is_survived_with_equal_results(season, tmp_path, compile_cache):
    from distributed import Client, LocalCluster

    recs, serial = season
    out = tmp_path / "dask_killed"
    killed: dict = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:

        pids = client.run(os.getpid)  # {worker address: pid}

        def killer():
            # kill a worker busy with a chunk task of a recording that already has a finished
            # part (one task per chunk: the dead task's chunk must be redone, the rest kept)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 600 and not killed:
                for worker, keys in client.processing().items():
                    for key in keys:
                        key = str(key)
                        if not key.startswith("fishtrack-chunk-"):
                            continue
                        name = key.removeprefix("fishtrack-chunk-").rsplit("-", 1)[0]
                        parts = out / name / "stage1-parts"
                        if parts.is_dir() and any(parts.glob("chunk-*.json")):
                            killed.update(worker=worker, name=name, key=key)
                            os.kill(pids[worker], signal.SIGKILL)
                            return
                time.sleep(0.05)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        results = run_batch(recs, out, KW, video=False, batch_config=CHUNK,
                            scheduler=cluster.scheduler_address)
        thread.join(timeout=10)
    assert killed, "no worker was caught mid-recording: nothing was tested"
    assert all(r.ok for r in results), [r.message for r in results]
    redone = next(r for r in results if r.name == killed["name"])
    run = redone.summary["run"]
    assert run["chunks_by_tasks"] >= 1  # the parts finished before the kill were kept
    assert run["chunks_by_tasks"] + run["chunks_computed"] == 4, run
    _same_files(recs, serial, out)
