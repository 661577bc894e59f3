"""The pose op's descriptor match on the host (``fishtrack.core.knn_product.match_on_host``):
where it answers, its answer is the compiled match's bit for bit; near ties it leaves to the
program; the JAX backend's pose candidates are the same either way."""

import numpy as np
import pytest

from fishtrack.core import knn_product as kp
from fishtrack.core.config import RecognitionConfig
from fishtrack_jax.matching import match_descriptors

RATIO = np.float32(0.8)


def _unit(rng, n, d=128, signed=False):
    x = rng.normal(size=(n, d))
    x = (x if signed else np.abs(x)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _compiled(m_desc, m_valid, f_desc, f_valid, ratio=RATIO):
    m = match_descriptors(m_desc, m_valid, f_desc, f_valid, ratio)
    return np.asarray(m.index), np.asarray(m.valid)


def _padded_scene(rng, c=64, k=96, n_model=40, n_frame=70, signed=False):
    """A model of ``n_model`` valid slots among ``c`` and a frame of ``n_frame`` among ``k``
    (invalid slots hold other descriptors: they must not count), the frame's first rows near
    the model's, some rows at the ratio test's threshold and some equally near two rows."""
    m = _unit(rng, c, signed=signed)
    f = _unit(rng, k, signed=signed)
    m_valid = np.zeros(c, bool)
    m_valid[rng.choice(c, n_model, replace=False)] = True
    f_valid = np.zeros(k, bool)
    f_valid[rng.choice(k, n_frame, replace=False)] = True
    im, jf = np.flatnonzero(m_valid), np.flatnonzero(f_valid)
    f[jf[:20]] = m[im[:20]] + np.float32(0.03) * rng.normal(size=(20, 128)).astype(np.float32)
    m[im[20:30]] = 0.5 * (f[jf[20:30]] + f[jf[30:40]])  # equidistant from two frame rows
    return m, m_valid, f, f_valid


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("signed", [False, True])
def test_where_it_answers_it_is_the_compiled_match(seed, signed):
    rng = np.random.default_rng(seed)
    m, mv, f, fv = _padded_scene(rng, signed=signed)
    im = np.flatnonzero(mv)
    ref_index, ref_valid = _compiled(m, mv, f, fv)
    # The scene's near ties leave it to the program ...
    assert kp.match_on_host(m, mv, f, fv, RATIO) is None
    # ... and without them the host answers, the program's answer exactly.
    clear = mv.copy()
    clear[im[20:30]] = False
    ref_index, ref_valid = _compiled(m, clear, f, fv)
    got = kp.match_on_host(m, clear, f, fv, RATIO)
    assert got is not None
    index, valid = got
    assert index.dtype == ref_index.dtype == np.int32 and valid.dtype == bool
    np.testing.assert_array_equal(index, ref_index)
    np.testing.assert_array_equal(valid, ref_valid)
    assert valid.sum() >= 15  # the near rows matched


def test_unsure_exactly_where_a_tie_lies_within_the_rounding_bound():
    rng = np.random.default_rng(11)
    a, b = _unit(rng, 300), _unit(rng, 400)
    a[:30] = b[:30]                              # distance 0: sure (no near second)
    b[40] = b[41]                                # an exact duplicate row ...
    a[30] = b[40]                                # ... a query on it: a tie at 0
    a[31:60] = 0.5 * (b[100:129] + b[200:229])  # the nearest two tied
    _, _, unsure = kp.knn2_by_product(a, b, 0.8, kp.POSE_MATCH_TOLERANCE)
    assert unsure[30:60].all() and not unsure[:30].any()
    assert unsure[60:].mean() < 0.05
    # The tighter pose tolerance is a subset of the figure/ground matcher's.
    _, _, wide = kp.knn2_by_product(a, b, 0.8)
    assert not (unsure & ~wide).any()


def test_fewer_than_two_frame_keypoints_or_no_model_keypoint():
    rng = np.random.default_rng(2)
    m, f = _unit(rng, 8), _unit(rng, 8)
    one = np.zeros(8, bool)
    one[3] = True
    assert kp.match_on_host(m, np.ones(8, bool), f, one, RATIO) is None  # the program says "no ratio"
    index, valid = kp.match_on_host(m, np.zeros(8, bool), f, np.ones(8, bool), RATIO)
    assert (index == -1).all() and not valid.any()
    bad = m.copy()
    bad[0, 0] = np.nan
    assert kp.match_on_host(bad, np.ones(8, bool), f, np.ones(8, bool), RATIO) is None


def test_real_sift_descriptors_of_two_frames():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (0, 0), 2.0)
    nxt = np.roll(base, (2, 3), axis=(0, 1)).astype(np.int16) + rng.integers(-3, 4, base.shape)
    nxt = np.clip(nxt, 0, 255).astype(np.uint8)
    sift = cv2.SIFT_create()
    _, da = sift.detectAndCompute(base, None)
    _, db = sift.detectAndCompute(nxt, None)
    da = (da / np.linalg.norm(da, axis=1, keepdims=True)).astype(np.float32)[:64]
    db = (db / np.linalg.norm(db, axis=1, keepdims=True)).astype(np.float32)[:96]
    assert len(da) == 64 and len(db) == 96
    mv, fv = np.ones(64, bool), np.ones(96, bool)
    mv[-8:] = False
    fv[-10:] = False
    got = kp.match_on_host(da, mv, db, fv, RATIO)
    ref_index, ref_valid = _compiled(da, mv, db, fv)
    if got is None:  # a near tie among these: then every sure row still agrees
        im, jf = np.flatnonzero(mv), np.flatnonzero(fv)
        j, good, unsure = kp.knn2_by_product(da[im], db[jf], float(RATIO), kp.POSE_MATCH_TOLERANCE)
        sure = ~unsure
        np.testing.assert_array_equal(good[sure], ref_valid[im][sure])
        np.testing.assert_array_equal(jf[j][sure & good], ref_index[im][sure & good])
    else:
        np.testing.assert_array_equal(got[0], ref_index)
        np.testing.assert_array_equal(got[1], ref_valid)
    assert ref_valid.sum() > 20


def test_the_backends_pose_candidates_are_the_same_with_the_host_match(monkeypatch):
    """The JAX backend's pose op with the host match against the compiled match alone, on a
    scene whose pose verifies (the tracker's frame padding included): every field equal,
    dtypes too. The shapes are ``test_hough_affine``'s padded pose op's (64 model slots, a
    2,112-slot frame), so in one process their programs are compiled once for both."""
    from fishtrack.tracking.fish_model import FishModel
    from fishtrack.tracking.recogniser import _FrameView
    from fishtrack_jax import backend as jb

    from test_hough_affine import _pad_frame, _pose_scene

    cfg = RecognitionConfig()
    calls = []
    real = kp.match_on_host
    monkeypatch.setattr(kp, "match_on_host", lambda *a, **k: calls.append(real(*a, **k)) or calls[-1])
    for seed in (0, 1):
        model, frame = _pose_scene(np.random.default_rng(seed))
        fm = FishModel(*model, np.array([100.0, 80.0, 60.0, 40.0]), np.array([130.0, 100.0]))
        fr = _FrameView(*_pad_frame(frame, 2112))
        got = jb.backend.pose_candidates(fm, fr, np.float32([130.0, 100.0]), 60.0, 3.0, cfg)
        with monkeypatch.context() as m:
            m.setattr(kp, "match_on_host", lambda *a, **k: None)
            ref = jb.backend.pose_candidates(fm, fr, np.float32([130.0, 100.0]), 60.0, 3.0, cfg)
        assert int(ref.n_inliers[0]) >= 20
        for name, x, y in zip(ref._fields, got, ref):
            assert np.asarray(x).dtype == np.asarray(y).dtype, name
            assert np.array_equal(np.asarray(x), np.asarray(y)), f"{name} differs"
    assert len(calls) == 2 and all(c is not None for c in calls)  # the host answered both
