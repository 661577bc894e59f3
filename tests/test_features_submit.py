"""Stage 1 of the Gabor path keeps one batch in flight (``fishtrack.tracker.gabor_observations``
hands batch k + 1 to the backend's ``submit_features`` before it reads batch k back): the rows
must be those of one batch at a time (``extract_features`` per batch, waited for), bit for bit,
in order, with the progress callback called once a batch with its real frame count, and a
short last batch's padding dropped. Both backends have ``submit_features``; a backend without
it runs one batch at a time.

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
