"""The feature path as ``extract_features`` runs it (three loops: gray, enhanced, the rest; uint8
frames skip the finite/clip pass) gives the outputs of the path as one loop body with that
pass, kept as ``features._extract_jit(..., reference=True)``. (The histograms without vmap's
index pairs are now ``preprocess``'s own, checked against numpy and OpenCV in
``tests/test_preprocess.py``.)

Tolerance: every field bit for bit except ``evidence``'s two mean responses, whose sums XLA
reduces in another order once the maps are made in another fusion (seen: ≤ 1.2e-7); they are
compared to 1e-6, and the detection confidence computed from them to 1e-5. Inputs: frames of
the real aquarium clip in ``shared/data/footage/`` (resized to the synthetic dives' 320×240, so
the two cases share one compiled shape; skipped without the clip) and of a synthetic
"clear" dive, whose fish every frame holds.
"""

import numpy as np
import pytest

from conftest import SHARED, require_shared
from fishtrack.core.config.features import FeatureConfig

CLIP = SHARED / "data" / "footage" / "aquarium" / "aquarium_640x360.mp4"
SIZE = (320, 240)
# fishtrack run's and fishtrack.track's batch at the synthetic dives' size: the fast program
# is the one the tracker tests compile already, so only the reference compiles here (≈ 11
# CPU-s under load).
BATCH = 16
N_REAL = 8  # frames of the clip in the batch; the synthetic dive's fill the rest
EVIDENCE_MEANS_ATOL = 1e-6
CONFIDENCE_ATOL = 1e-5


def _both(frames):
    import jax

    from fishtrack_jax import features

    cfg = FeatureConfig.tuned()
    fast = jax.device_get(features.extract_features(frames, cfg))
    ref = jax.device_get(features._extract_jit(frames, cfg, reference=True))
    return fast, ref


def _rows(obs, sl):
    return type(obs)(*(np.asarray(v)[sl] for v in obs))


def _assert_same(fast, ref, what):
    from fishtrack.confidence import gabor_confidence

    for name in fast._fields:
        a, b = np.asarray(getattr(fast, name)), np.asarray(getattr(ref, name))
        if name == "evidence":  # pixel counts exact, mean responses to the stated tolerance
            np.testing.assert_array_equal(a[:, :2], b[:, :2], err_msg=f"{what}: evidence counts")
            np.testing.assert_allclose(a[:, 2:], b[:, 2:], rtol=0, atol=EVIDENCE_MEANS_ATOL,
                                       err_msg=f"{what}: evidence means")
        else:
            np.testing.assert_array_equal(a, b, err_msg=f"{what}: {name}")
    cols = lambda o: {k: np.asarray(v) for k, v in o._asdict().items()}  # noqa: E731
    np.testing.assert_allclose(gabor_confidence(cols(fast), SIZE[0]),
                               gabor_confidence(cols(ref), SIZE[0]), rtol=0, atol=CONFIDENCE_ATOL)


def _clip_frames():
    import cv2

    if not CLIP.exists():
        return None
    cap = cv2.VideoCapture(str(CLIP))
    frames = []
    # Every 40th frame: the camera pans, so these differ (rock, trunk, several fish).
    for i in range(N_REAL * 40):
        ok, bgr = cap.read()
        if not ok:
            break
        if i % 40 == 0:
            frames.append(cv2.cvtColor(cv2.resize(bgr, SIZE, interpolation=cv2.INTER_AREA),
                                       cv2.COLOR_BGR2RGB))
    cap.release()
    assert len(frames) == N_REAL, f"{CLIP}: decoded {len(frames)} of {N_REAL} sampled frames"
    return np.stack(frames)


@pytest.fixture(scope="module")
def dive_frames(tmp_path_factory):
    from fishtrack.dive import open_dive
    from fishtrack.synth import make_dive

    path = make_dive(tmp_path_factory.mktemp("fast") / "d", "clear", seconds=BATCH / 30.0,
                     seed=3, size=SIZE, fps=30.0, sonar=False)
    frames = np.concatenate([np.asarray(b.frames) for b in open_dive(path).frames(BATCH)])
    return frames[:BATCH]


@pytest.fixture(scope="module")
def both(dive_frames):
    """(fast, reference, number of real frames first in the batch) for one batch: the clip's
    frames (when present) then the dive's."""
    real = _clip_frames()
    n_real = 0 if real is None else len(real)
    batch = dive_frames if real is None else np.concatenate([real, dive_frames[: BATCH - n_real]])
    fast, ref = _both(batch)
    return fast, ref, n_real


def test_real_clip_frames_equal_the_reference_path(both):
    fast, ref, n_real = both
    if n_real == 0:
        require_shared(CLIP)  # skips, naming the missing clip
    sl = slice(0, n_real)
    assert _rows(ref, sl).tail_valid.any(), "the sample should exercise the line fits"
    _assert_same(_rows(fast, sl), _rows(ref, sl), "real clip")


def test_synthetic_dive_equals_the_reference_path(both):
    fast, ref, n_real = both
    sl = slice(n_real, BATCH)
    assert _rows(ref, sl).valid.sum() >= (BATCH - n_real) // 2, "the clear dive's fish should be found"
    _assert_same(_rows(fast, sl), _rows(ref, sl), "synthetic dive")


def test_paired_inverse_ffts_leave_the_feature_outputs_as_they_were(both, dive_frames, monkeypatch):
    # GaborFftConfig.pair_filters (two filters a complex inverse FFT; an option, off by
    # default) against the default path (a real inverse per filter), traced afresh with it on:
    # the same batch of real clip and synthetic frames gives every field bit for bit but the
    # evidence means (to 1e-6) and the confidence (to 1e-5), as above. (Checked offline on
    # all 418 frames of the clip and the 1,800 of the 60 s benchmark dive: the same.)
    import jax

    from fishtrack_jax import features
    from fishtrack_jax import gabor as gj

    fast, _, n_real = both
    real = _clip_frames()
    batch = dive_frames if real is None else np.concatenate([real, dive_frames[: BATCH - n_real]])
    monkeypatch.setattr(gj, "_PAIR_FILTERS", True)
    cfg = FeatureConfig.tuned()
    paired = jax.device_get(jax.jit(lambda x: features._per_frame(x, cfg, False))(batch))
    _assert_same(paired, fast, "pair_filters on vs off")


@pytest.mark.slow
def test_float_and_nonfinite_frames_equal_the_reference_path(dive_frames):
    # The float path keeps the finite check and the clip that the uint8 path skips.
    x = dive_frames[:8].astype(np.float32) / 255.0
    x[1] = np.nan
    x[2] *= 1.7  # out of [0, 1]: clipped
    fast, ref = _both(x)
    assert not fast.valid[1]
    _assert_same(fast, ref, "float frames")


def test_equalisation_in_its_own_loops_gives_the_one_loop_bits(both, dive_frames, monkeypatch):
    # features.SPLIT_EQUALIZE (the default since round 16): the stretch, the equalisation map
    # and its look-up each in a per-frame loop of its own, against the same path with the three
    # in one loop body (as before): every field of the same batch bit for bit, the evidence
    # means included. (Checked offline on all 418 frames of the clip at 640×360 and the 1,792
    # of the 60 s benchmark dive: the same bits, benchmarks/ab_features_loops.py.)
    import jax

    from fishtrack_jax import features

    fast, _, n_real = both
    real = _clip_frames()
    batch = dive_frames if real is None else np.concatenate([real, dive_frames[: BATCH - n_real]])
    assert features.SPLIT_EQUALIZE, "the split loops are the default"
    monkeypatch.setattr(features, "SPLIT_EQUALIZE", False)
    cfg = FeatureConfig.tuned()
    one_loop = jax.device_get(jax.jit(lambda x: features._per_frame(x, cfg, False))(batch))
    for name in fast._fields:
        np.testing.assert_array_equal(np.asarray(getattr(fast, name)),
                                      np.asarray(getattr(one_loop, name)), err_msg=name)
