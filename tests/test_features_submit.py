"""Stage 1 of the Gabor path keeps batches in flight (``fishtrack.tracker.gabor_observations``
hands batch k + 1 to the backend's ``submit_features`` before it reads batch k back; with L
lanes — JAX's CPU devices — batch k goes whole to lane k mod L and is read back once batch
k + L is queued behind it): the rows must be those of one batch at a time (``extract_features`` per batch, waited for), bit for bit,
in order, with the progress callback called once a batch with its real frame count, and a
short last batch's padding dropped. Both backends have ``submit_features``; a backend without
it runs one batch at a time. A batch that fails is raised when it is read back, in order, with
its frames named. The test run has one CPU device: lanes are checked through a wrapper that
calls the one device as several (the two-device run's files are checked byte for byte against
one device's in ``tests/test_batch_cpu_devices.py``).

Frames: a 1.3 s synthetic "clear" dive at 320×240 (40 frames: two batches of 16 and a short
one of 8), so the fish is found in most frames; batch 16 at 320×240 is the shape the tracker
tests compile already.
"""

import numpy as np
import pytest

import fishtrack
from fishtrack.backends import get as get_backend
from fishtrack.core.config.features import FeatureConfig
from fishtrack.tracker import _pad_batch, gabor_observations

BATCH = 16
SIZE = (320, 240)


class _NoSubmit:
    """The JAX backend with ``extract_features`` only (as a backend without the method)."""

    def __init__(self, ops):
        self._ops = ops
        self.calls = 0

    def extract_features(self, images, config=None):
        self.calls += 1
        return self._ops.extract_features(images, config)


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    path = fishtrack.make_dive(tmp_path_factory.mktemp("submit") / "d", "clear", seconds=40 / 30,
                               seed=4, size=SIZE, sonar=False)
    return fishtrack.open_dive(path)


def test_pipelined_rows_equal_one_batch_at_a_time(dive):
    ops = get_backend("jax")
    cfg = FeatureConfig.tuned()
    batches = list(dive.frames(BATCH))
    assert [len(b) for b in batches] == [16, 16, 8]

    # Reference: extract_features per batch, each waited for before the next.
    ref: dict[str, list[np.ndarray]] = {}
    for fb in batches:
        obs = ops.extract_features(_pad_batch(fb.frames, BATCH), cfg)
        for k, v in obs._asdict().items():
            ref.setdefault(k, []).append(np.asarray(v)[: len(fb)])
    ref_cols = {k: np.concatenate(v) for k, v in ref.items()}
    assert ref_cols["valid"].sum() >= 10, "the fish should be found in the test dive"

    seen: list[int] = []
    got = gabor_observations(ops, iter(batches), BATCH, cfg, seen.append)
    assert seen == [16, 16, 8]
    np.testing.assert_array_equal(got["frame"], np.arange(40))
    np.testing.assert_array_equal(got["frame_ok"], np.ones(40, bool))
    for k, v in ref_cols.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape, k
        np.testing.assert_array_equal(got[k], v, err_msg=k)

    plain = _NoSubmit(ops)
    slow = gabor_observations(plain, iter(batches), BATCH, cfg)
    assert plain.calls == 3
    for k in got:
        np.testing.assert_array_equal(slow[k], got[k], err_msg=k)


def test_submit_features_returns_the_extract_features_result(dive):
    ops = get_backend("jax")
    cfg = FeatureConfig.tuned()
    frames = next(iter(dive.frames(BATCH))).frames
    pending = [ops.submit_features(frames, cfg) for _ in range(2)]  # two in flight at once
    want = ops.extract_features(frames, cfg)
    for result in pending:
        got = result()
        assert type(got) is type(want)
        for a, b in zip(got, want):
            assert isinstance(a, np.ndarray)
            np.testing.assert_array_equal(a, b)


def test_no_batches_gives_no_rows():
    assert gabor_observations(get_backend("jax"), iter(()), BATCH, FeatureConfig.tuned()) == {}


def test_torch_twin_submit_features_equals_its_extract_features():
    pytest.importorskip("torch")
    ops = get_backend("torch")
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, 48, 64, 3), dtype=np.uint8)
    cfg = FeatureConfig.tuned()
    got, want = ops.submit_features(frames, cfg)(), ops.extract_features(frames, cfg)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    assert ops.feature_lanes() == 1
    for a, b in zip(ops.submit_features(frames, cfg, lane=0)(), want):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="lane 1: the torch backend has one feature lane"):
        ops.submit_features(frames, cfg, lane=1)


class _Lanes:
    """The JAX backend (one device in the test run) seen as *n* lanes: records which lane each
    batch went to and how many were in flight, and can fail one batch when it is read back."""

    def __init__(self, ops, n, fail_batch=None):
        self._ops, self.n, self.fail_batch = ops, n, fail_batch
        self.lanes: list[int] = []
        self.in_flight = self.most_in_flight = 0

    def feature_lanes(self):
        return self.n

    def submit_features(self, images, config=None, *, lane=None):
        assert lane is not None and 0 <= lane < self.n
        k = len(self.lanes)
        self.lanes.append(lane)
        self.in_flight += 1
        self.most_in_flight = max(self.most_in_flight, self.in_flight)
        result = self._ops.submit_features(images, config, lane=0)

        def wait():
            self.in_flight -= 1
            if k == self.fail_batch:
                raise FloatingPointError("device fault")
            return result()
        return wait


def test_lanes_keep_the_rows_the_order_and_the_progress(dive):
    ops = get_backend("jax")
    cfg = FeatureConfig.tuned()
    batches = list(dive.frames(BATCH))
    want = gabor_observations(ops, iter(batches), BATCH, cfg)  # one lane in the test run
    for n in (2, 3):
        lanes = _Lanes(ops, n)
        seen: list[int] = []
        got = gabor_observations(lanes, iter(batches), BATCH, cfg, seen.append)
        assert lanes.lanes == [k % n for k in range(3)]  # batch k on lane k mod n
        assert lanes.most_in_flight == min(3, n + 1)  # each lane's next batch queued behind
        assert seen == [16, 16, 8]
        for k, v in want.items():
            assert got[k].dtype == v.dtype, k
            np.testing.assert_array_equal(got[k], v, err_msg=k)


def test_a_failing_batch_names_its_frames_and_stops_the_chunk(dive):
    ops = get_backend("jax")
    batches = list(dive.frames(BATCH))
    seen: list[int] = []
    with pytest.raises(FloatingPointError, match="device fault") as err:
        gabor_observations(_Lanes(ops, 2, fail_batch=1), iter(batches), BATCH,
                           FeatureConfig.tuned(), seen.append)
    assert "while computing the Gabor features of frames 16-31" in "".join(err.value.__notes__)
    assert seen == [16]  # the batch before it was read back, in order; none after it


def test_jax_lane_runs_the_whole_batch_and_refuses_an_unknown_lane(dive):
    ops = get_backend("jax")
    cfg = FeatureConfig.tuned()
    frames = next(iter(dive.frames(BATCH))).frames
    assert ops.feature_lanes() == 1  # conftest pins one CPU device
    got, want = ops.submit_features(frames, cfg, lane=0)(), ops.extract_features(frames, cfg)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match=r"lane 1: this backend has 1 feature lane\(s\) \(0-0\)"):
        ops.submit_features(frames, cfg, lane=1)
