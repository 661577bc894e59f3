"""Parity of the two SIFT twins: fishtrack_jax.sift ↔ fishtrack_torch.sift.

Two batches of two frames (scikit-image photographs and a synthetic dive frame, 160 × 160)
go through both backends with ``SiftConfig.opencv_matched()`` and K = 512: the shape, config
and capacity of ``test_sift_jax.py``, so in one pytest process the JAX jit cache is shared
(one compile for both files). The twins run the
same algorithm with the same capacities and tie-breaking, but their float32 sums are ordered
differently (XLA's shifted-slice blur vs torch's banded matmul, segment-sum vs index_add),
so values agree to a few ulps and a keypoint whose test sits within ulps of a threshold
could flip. Hence the tolerances: positions within 1e-3 of the keypoint's octave sample step
(1e-3 px × 2^(octave + 1) in input pixels, octave −1 being the doubled image), σ within 1e-3
relative, angles within 1e-3 rad, descriptors cosine ≥ 0.999, and at most 1 % (at least 1)
keypoints per frame without a twin.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import jax.numpy as jnp

import fishtrack_jax.sift as js
from _optional import torch_module
from _sift_eval import centre_square_photo
from fishtrack.core.config.sift import SiftConfig

pytestmark = pytest.mark.torch
torch = torch_module("torch")
ts = torch_module("fishtrack_torch.sift")

SIZE = 160
K = 512
CFG = SiftConfig.opencv_matched()


def _photo(name: str) -> np.ndarray:
    """Centre square, resized (as test_sift_jax.py), in [0, 1]."""
    return centre_square_photo(name, SIZE).astype(np.float32) / 255


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> np.ndarray:
    from fishtrack.dive import open_dive
    from fishtrack.synth import make_dive

    path = make_dive(tmp_path_factory.mktemp("sift_parity") / "clear", scenario="clear",
                     seconds=0.2, seed=0, size=(320, 240), sonar=False)
    rgb = next(iter(open_dive(path).frames(1))).frames[0]
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[:, 40:280]  # 240 × 240 centre
    dive = cv2.resize(gray, (SIZE, SIZE), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    # The thesis's percentile contrast stretch (eq. 2.3): the raw underwater frame is too
    # flat (std 0.02) to hold many extrema above the contrast threshold.
    lo, hi = np.percentile(dive, [5, 95])
    dive = np.clip((dive - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    return np.stack([_photo("camera"), _photo("astronaut"), dive, _photo("chelsea")])


@pytest.fixture(scope="module")
def both(frames):
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        kt = ts.detect_and_compute(torch.from_numpy(frames)[:, None], CFG, max_keypoints=K)
    finally:
        torch.set_num_threads(old)
    # two calls of B = 2 (the JAX tests' batch shape: one compile)
    kj = [js.detect_and_compute(jnp.asarray(frames[i:i + 2]), CFG, max_keypoints=K)
          for i in (0, 2)]
    j = {f: np.concatenate([np.asarray(getattr(x, f)) for x in kj]) for f in kj[0]._fields}
    t = {f: getattr(kt, f).detach().numpy() for f in kt._fields}
    return j, t


def _match(j, t, b):
    """For each JAX keypoint of frame b, the torch twin (same octave and layer, nearest in
    position and angle) or −1, and the position error in octave samples."""
    vj = np.flatnonzero(j["valid"][b])
    vt = np.flatnonzero(t["valid"][b])
    if len(vj) == 0 or len(vt) == 0:
        return vj, np.full(len(vj), -1), np.full(len(vj), np.inf)
    step = 2.0 ** (j["octave"][b][vj] + 1.0)
    dxy = np.linalg.norm(j["xy"][b][vj][:, None] - t["xy"][b][vt][None], axis=-1) / step[:, None]
    da = np.abs(np.angle(np.exp(1j * (j["angle"][b][vj][:, None] - t["angle"][b][vt][None]))))
    same = ((j["octave"][b][vj][:, None] == t["octave"][b][vt][None])
            & (j["layer"][b][vj][:, None] == t["layer"][b][vt][None]))
    cost = np.where(same & (dxy <= 1e-3) & (da <= 1e-3), dxy + da, np.inf)
    best = np.argmin(cost, axis=1)
    ok = np.isfinite(cost[np.arange(len(vj)), best])
    return vj, np.where(ok, vt[best], -1), dxy[np.arange(len(vj)), best]


@pytest.mark.parametrize("b", [0, 1, 2, 3], ids=["camera", "astronaut", "dive", "chelsea"])
def test_keypoints_and_descriptors_match(both, b):
    j, t = both
    nj, nt = int(j["valid"][b].sum()), int(t["valid"][b].sum())
    assert nj > 20, "the frame must have keypoints to compare"
    tol = max(1, int(0.01 * nj))
    assert abs(nj - nt) <= tol
    ij, it, err = _match(j, t, b)
    found = it >= 0
    assert (~found).sum() <= tol
    ij, it = ij[found], it[found]
    assert np.all(err[found] <= 1e-3)
    # σ = σ0·2^((layer + x̂_σ)/S): a 1e-3-layer offset difference is 2.3e-4 relative.
    np.testing.assert_allclose(t["scale"][b][it], j["scale"][b][ij], rtol=1e-3)
    np.testing.assert_allclose(t["response"][b][it], j["response"][b][ij], rtol=1e-3, atol=1e-6)
    cos = np.sum(t["descriptors"][b][it] * j["descriptors"][b][ij], axis=-1)
    assert cos.min() >= 0.999
    # one-to-one: no torch keypoint is the twin of two JAX keypoints
    assert len(np.unique(it)) == len(it)


def test_padding_is_zero_in_both(both):
    j, t = both
    for d in (j, t):
        inv = ~d["valid"]
        assert not d["xy"][inv].any() and not d["descriptors"][inv].any()
        assert not d["scale"][inv].any() and not d["response"][inv].any()


def test_scale_space_matches(frames):
    import jax

    x = np.ascontiguousarray(frames[:1, :96, :96])  # small: this compiles its own graph

    @jax.jit
    def pyramid(img):
        g = js.build_gaussian_pyramid(img, CFG)
        return g, [js.extrema_mask(d, CFG) for d in js.build_dog_pyramid(g)]

    gj, mj = pyramid(jnp.asarray(x))
    gt = ts.build_gaussian_pyramid(torch.from_numpy(x), CFG)
    assert [tuple(g.shape) for g in gj] == [tuple(g.shape) for g in gt]
    for a, b in zip(gj, gt):
        np.testing.assert_allclose(b.numpy(), np.asarray(a), atol=2e-6)
    mj = [np.asarray(m) for m in mj]
    mt = [ts.extrema_mask(d, CFG).numpy() for d in ts.build_dog_pyramid(gt)]
    total = sum(int(m.sum()) for m in mj)
    differ = sum(int((a != b).sum()) for a, b in zip(mj, mt))
    assert total > 50 and differ <= max(1, total // 100)
