"""SIFT stage 1 of ``fishtrack run`` resumes inside a recording (issue 14).

The SIFT tracker carries its state from frame to frame; the runner saves it with each
chunk (``fishtrack.batch.sift_chunks``). References: the in-memory engine
(``fishtrack.track(method="sift")``, one uninterrupted ``track_sift`` pass, no store) for
every number; a run interrupted between chunks (a chunk write that raises Ctrl-C) and
started again must give the same files as a clean run and compute only the chunks it lacked.
Slow: the tracker's start-up (OpenCV SIFT windows since round 12) and a 45-frame tracker pass, three times (about a
minute on two loaded cores).
"""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

import fishtrack
from fishtrack.batch import process_recording
from fishtrack.batch import sift_chunks
from fishtrack.batch import store as store_mod
from fishtrack.core.config.batch import BatchConfig

pytestmark = pytest.mark.slow

SIZE = (160, 120)
BATCH = 8
CHUNK = BatchConfig(chunk_frames=16)  # 45 frames -> chunks of 16, 16 and 13 frames
KW = {"backend": "jax", "method": "sift", "batch_size": BATCH, "estimator": "ekf",
      "smooth": True, "use_sonar": True, "show_progress": False}


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    return fishtrack.make_dive(tmp_path_factory.mktemp("sift") / "d", seconds=1.5, seed=4,
                               size=SIZE)


@pytest.fixture(scope="module")
def clean_run(dive, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "d"
    res = process_recording(dive, out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    return out, res


def _comparable(summary):
    s = dict(summary)
    for k in ("timings_s", "run", "source"):
        s.pop(k, None)
    return s


def test_chunked_sift_equals_the_uninterrupted_tracker(dive, clean_run):
    out, res = clean_run
    assert res.summary["run"]["chunks_computed"] == 3
    ref = fishtrack.track(dive, method="sift", batch_size=BATCH, show_progress=False)
    got = pq.read_table(out / "track.parquet")  # full precision (the CSV rounds)
    assert got.num_rows == len(ref.columns["frame"])
    for name in ("frame", "valid", "x_px", "y_px", "box_x", "box_w", "confidence", "range_m",
                 "range_m_sd", "state_valid"):
        np.testing.assert_array_equal(got.column(name).to_numpy(), ref.columns[name],
                                      err_msg=name)
    # only the last chunk's state is kept (each supersedes the one before), and the last
    # chunk of the recording needs none
    manifest = json.loads((out / store_mod.MANIFEST_NAME).read_text())
    assert [("state_file" in c) for c in manifest["chunks"]] == [False, False, False]
    assert not list((out / "stage1").glob("sift-state-*"))


def test_interrupted_between_chunks_resumes_from_the_saved_state(dive, clean_run, tmp_path,
                                                                  monkeypatch):
    out = tmp_path / "d"
    real_write = store_mod.ChunkStore.write_chunk

    def write_then_die(self, index, *a, **k):
        if index == 2:
            raise KeyboardInterrupt  # Ctrl-C after two chunks were finished
        return real_write(self, index, *a, **k)

    monkeypatch.setattr(store_mod.ChunkStore, "write_chunk", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        process_recording(dive, out, KW, video=False, batch_config=CHUNK)
    monkeypatch.setattr(store_mod.ChunkStore, "write_chunk", real_write)
    manifest = json.loads((out / store_mod.MANIFEST_NAME).read_text())
    assert [c["index"] for c in manifest["chunks"]] == [0, 1]
    assert "state_file" in manifest["chunks"][1]

    loaded = []
    real_load = sift_chunks.load_state

    def spy(path, sha):
        p = real_load(path, sha)
        loaded.append(None if p is None else p.index)  # rows done when it was saved
        return p

    monkeypatch.setattr(sift_chunks, "load_state", spy)
    res = process_recording(dive, out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    assert loaded == [32]
    assert res.summary["run"]["chunks_computed"] == 1  # the two finished chunks are kept
    clean_out, clean = clean_run
    for name in ("track.csv", "track.parquet"):
        assert (out / name).read_bytes() == (clean_out / name).read_bytes(), name
    assert _comparable(res.summary) == _comparable(clean.summary)


def test_altered_state_restarts_the_pass(dive, clean_run, tmp_path, monkeypatch):
    out = tmp_path / "d"
    real_write = store_mod.ChunkStore.write_chunk

    def write_then_die(self, index, *a, **k):
        if index == 2:
            raise KeyboardInterrupt
        return real_write(self, index, *a, **k)

    monkeypatch.setattr(store_mod.ChunkStore, "write_chunk", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        process_recording(dive, out, KW, video=False, batch_config=CHUNK)
    monkeypatch.setattr(store_mod.ChunkStore, "write_chunk", real_write)
    state = next((out / "stage1").glob("sift-state-*.pkl"))
    state.write_bytes(state.read_bytes()[:-10] + b"0123456789")  # damaged on disk
    res = process_recording(dive, out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    assert res.summary["run"]["chunks_computed"] == 3  # nothing trusted: all again
    clean_out, _ = clean_run
    assert (out / "track.csv").read_bytes() == (clean_out / "track.csv").read_bytes()
