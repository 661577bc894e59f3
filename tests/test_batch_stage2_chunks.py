"""Stage 2 on disk (issue 14): the EKF's forward pass in chunks, the smoother over them.

References: the one-scan ``ekf_filter`` / ``rts_smooth`` / ``frame_estimates`` and
``fishtrack.fusion.fuse`` without chunks. The filter and the smoother are compared bit for
bit (the same scan body on the same rows; a chunk boundary only restarts the scan from the
carry). The per-frame read-out is compared to 4 ulp of float32 (rtol 5e-7): it is compiled
for the chunk's length instead of the recording's, and XLA's CPU code may round a norm
(range = |P_c|, and its sd) differently at another array length (seen: 1 ulp); every other
column is equal bit for bit.
"""

import numpy as np
import pytest

import fishtrack
from fishtrack.batch.forward_store import ForwardPassStore
from fishtrack.batch.store import ChunkStore
from fishtrack.core.config.batch import StreamPaddingConfig
from fishtrack.core.config.fusion import FusionConfig
from fishtrack.fusion import dive_geometry, fuse
from fishtrack.sonar.contacts import SonarContact
from fishtrack_jax import estimation as est
from fishtrack_jax.estimation import chunked

SIZE = (160, 120)
CHUNK = 19  # divides neither the stream nor a batch: the last chunk is padded
CONFIG = FusionConfig.video_tracking()


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    return fishtrack.open_dive(fishtrack.make_dive(tmp_path_factory.mktemp("s2") / "d",
                                                   seconds=2.0, seed=3, size=SIZE))


def _measurements(dive):
    """Noisy truth positions and ranges (a fifth of the frames invalid, a few pixel outliers)
    and sonar contacts every 0.2 s, one in three 3 m off (the gate rejects those)."""
    rng = np.random.default_rng(11)
    t = dive.truth
    n = len(t["time_s"])
    times = t["time_s"].astype(np.float64)
    xy = np.stack([t["x_px"], t["y_px"]], 1) + rng.normal(0, 1.5, (n, 2))
    xy[rng.random(n) < 0.05] += 60.0  # outliers: gated rows cross chunk boundaries too
    valid = t["visible"].astype(bool) & (rng.random(n) > 0.2)
    rng_m = t["range_m"] * (1 + rng.normal(0, 0.05, n))
    mono = (rng_m, np.full(n, 0.02), np.full(n, 0.01))
    conf = rng.uniform(0.3, 1.0, n)
    contacts = [SonarContact(float(times[i] + 0.01), float(t["range_m"][i]) + 3.0 * (j % 3 == 2),
                             float(t["bearing_rad"][i]), 0.05, 0.03, 0.9, int(j))
                for j, i in enumerate(range(0, n, 6))]
    return times, xy, valid, mono, contacts, conf


@pytest.fixture(scope="module")
def stream(dive):
    times, xy, valid, mono, contacts, conf = _measurements(dive)
    c = np.array([[k.time_s, k.range_m, k.bearing_rad] for k in contacts])
    return est.build_stream(times, np.where(valid[:, None], xy, np.nan), valid, c[:, 0], c[:, 1],
                            c[:, 2], video_confidence=conf, mono_range=mono[0], mono_range_var=mono[2],
                            config=CONFIG)


def _one_scan(dive, stream):
    g = dive_geometry(dive)
    params = est.params_from_config(CONFIG, g.focal_px.dtype)
    x0, P0 = est.initial_state(g, CONFIG)
    out = est.ekf_filter(stream, g, params, x0, P0, **chunked.filter_options(CONFIG))
    return g, params, x0, P0, out, est.rts_smooth(out)


def test_chunked_filter_and_smoother_equal_the_one_scan_bit_for_bit(dive, stream):
    g, params, x0, P0, ref, ref_sm = _one_scan(dive, stream)
    n = int(stream.times.shape[0])
    assert n > 3 * CHUNK and n % CHUNK
    assert np.asarray(ref.flags & est.FLAG_GATED).any()  # the gate's counters are carried
    storage = chunked.MemoryChunkStorage()
    rows, n_chunks, rows_per_chunk = chunked.chunked_filter(stream, g, params, x0, P0, chunk_rows=CHUNK,
                                                            storage=storage, **chunked.filter_options(CONFIG))
    assert (n_chunks, rows_per_chunk) == (-(-n // CHUNK), CHUNK)
    for k in chunked.ROW_FIELDS:
        np.testing.assert_array_equal(getattr(rows, k)[:n], np.asarray(getattr(ref, k)), err_msg=k)
    for k in chunked.FORWARD_FIELDS:
        got = np.concatenate([storage.load(i)[k] for i in range(n_chunks)])[:n]
        np.testing.assert_array_equal(got, np.asarray(getattr(ref, k)), err_msg=k)
    smoothed = sorted(chunked.chunked_smooth(storage, n_chunks, n), key=lambda t: t[0])
    xs = np.concatenate([s.x for _, _, s in smoothed])[:n]
    Ps = np.concatenate([s.P for _, _, s in smoothed])[:n]
    np.testing.assert_array_equal(xs, np.asarray(ref_sm.x))
    np.testing.assert_array_equal(Ps, np.asarray(ref_sm.P))


def test_chunked_read_out_equals_frame_estimates(dive, stream):
    g, params, x0, P0, ref, ref_sm = _one_scan(dive, stream)
    n_frames = dive.n_frames
    want = est.frame_estimates(stream, ref, g, ref_sm, n_frames=n_frames,
                               max_valid_sd=CONFIG.max_valid_position_sd_m, model=CONFIG.motion_model)
    got, _ = chunked.run_ekf_chunked(stream, g, CONFIG, n_frames=n_frames, smooth=True,
                                     storage=chunked.MemoryChunkStorage(), chunk_rows=CHUNK)
    assert (np.asarray(want.sensors) & est.SENSOR_SONAR).any()
    for k, w in want._asdict().items():
        w = np.asarray(w)
        v = np.asarray(getattr(got, k))
        if k == "time":
            w = w + stream.time_origin_s
        if w.dtype.kind == "f":
            np.testing.assert_allclose(v, w, rtol=5e-7, atol=0, err_msg=k)
        else:
            np.testing.assert_array_equal(v, w, err_msg=k)


@pytest.mark.parametrize("smooth", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_fuse_with_stored_chunks_equals_fuse_in_memory(dive, tmp_path, smooth):
    times, xy, valid, mono, contacts, conf = _measurements(dive)
    pad = StreamPaddingConfig(min_rows=256)
    d_ref, d_got = {}, {}
    ref = fuse(dive, times, xy, valid, mono, contacts, "ekf", smooth, CONFIG, None, confidence=conf,
               diagnostics=d_ref, padding=pad)
    store = ForwardPassStore(ChunkStore(tmp_path / "run", {"t": 1}))
    got = fuse(dive, times, xy, valid, mono, contacts, "ekf", smooth, CONFIG, None, confidence=conf,
               diagnostics=d_got, padding=pad, chunked={"storage": store, "chunk_rows": 64})
    assert store.computed == 256 // 64 + 0 and store.reused == 0
    assert sorted(p.name for p in (tmp_path / "run" / "stage2").iterdir()) == [
        f"forward-{i:05d}.npz" for i in range(4)]
    assert ref.keys() == got.keys()
    for k in ref:
        if ref[k].dtype.kind == "f":
            np.testing.assert_allclose(got[k], ref[k], rtol=5e-7, atol=0, err_msg=k)
        else:
            np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    assert d_ref == d_got
    assert np.isfinite(ref["range_m"]).any()


class _Killed(Exception):
    pass


class _DiesAfter(chunked.MemoryChunkStorage):
    """Stops the pass (as a kill would) once ``k`` chunks are saved."""

    def __init__(self, k):
        super().__init__()
        self.k = k

    def save(self, index, arrays):
        if len(self.chunks) >= self.k:
            raise _Killed(index)
        super().save(index, arrays)


def test_stopped_forward_pass_resumes_from_the_last_stored_chunk(dive, stream):
    g = dive_geometry(dive)
    full, _ = chunked.run_ekf_chunked(stream, g, CONFIG, n_frames=dive.n_frames, smooth=True,
                                      storage=chunked.MemoryChunkStorage(), chunk_rows=CHUNK)
    storage = _DiesAfter(2)
    with pytest.raises(_Killed):
        chunked.run_ekf_chunked(stream, g, CONFIG, n_frames=dive.n_frames, smooth=True, storage=storage,
                                chunk_rows=CHUNK)
    storage.k = 10 ** 6
    seen = []
    again, _ = chunked.run_ekf_chunked(stream, g, CONFIG, n_frames=dive.n_frames, smooth=True,
                                       storage=storage, chunk_rows=CHUNK,
                                       on_chunk=lambda i, n, reused: seen.append(reused))
    assert seen[:2] == [True, True] and not any(seen[2:])
    for k, v in full._asdict().items():
        np.testing.assert_array_equal(np.asarray(getattr(again, k)), np.asarray(v), err_msg=k)


def test_disk_store_discards_damaged_and_foreign_chunks(dive, stream, tmp_path):
    g = dive_geometry(dive)
    store = ChunkStore(tmp_path / "run", {"t": 1})
    fwd = ForwardPassStore(store)
    kw = dict(n_frames=dive.n_frames, smooth=True, chunk_rows=CHUNK)
    ref, _ = chunked.run_ekf_chunked(stream, g, CONFIG, storage=fwd, **kw)
    n_chunks = fwd.computed
    # a second process over the same folder reuses every chunk
    fwd = ForwardPassStore(ChunkStore(tmp_path / "run", {"t": 1}))
    chunked.run_ekf_chunked(stream, g, CONFIG, storage=fwd, **kw)
    assert (fwd.reused, fwd.computed) == (n_chunks, 0)
    # a damaged chunk is computed again, with a problem line naming the file
    victim = tmp_path / "run" / "stage2" / "forward-00001.npz"
    victim.write_bytes(victim.read_bytes()[:-7] + b"garbage")
    store = ChunkStore(tmp_path / "run", {"t": 1})
    fwd = ForwardPassStore(store)
    got, _ = chunked.run_ekf_chunked(stream, g, CONFIG, storage=fwd, **kw)
    assert fwd.computed == 1
    assert any("forward-00001.npz: checksum mismatch" in d for d in store.discarded)
    np.testing.assert_array_equal(got.position_b, ref.position_b)
    # another stream (other stage-1 results): every stored chunk is dropped
    fwd = ForwardPassStore(ChunkStore(tmp_path / "run", {"t": 1}))
    other = stream._replace(z=np.asarray(stream.z) + 0.5)
    chunked.run_ekf_chunked(other, g, CONFIG, storage=fwd, **kw)
    assert (fwd.reused, fwd.computed) == (0, n_chunks)
    fwd.clear()
    assert not (tmp_path / "run" / "stage2").exists()
    assert "stage2" not in ChunkStore(tmp_path / "run", {"t": 1}).manifest


def test_bad_chunk_length_is_refused(dive, stream):
    g = dive_geometry(dive)
    with pytest.raises(ValueError, match="chunk_rows must be ≥ 1, got 0"):
        chunked.run_ekf_chunked(stream, g, CONFIG, n_frames=dive.n_frames, smooth=False,
                                storage=chunked.MemoryChunkStorage(), chunk_rows=0)


def test_bad_stage2_chunk_rows_setting_is_refused():
    from fishtrack.core.config.batch import BatchConfig

    with pytest.raises(ValueError, match="stage2_chunk_rows must be >= 1, got 0"):
        BatchConfig(stage2_chunk_rows=0)
