"""Tests of the torch SIFT (fishtrack_torch.sift) against OpenCV, kornia and exact facts.

References: ``cv2.SIFT_create`` with matched parameters (``SiftConfig.opencv_matched``, see
thesis §3.2), ``cv2.resize`` / ``cv2.GaussianBlur`` for the scale-space pieces, known
homographies for repeatability and matching score (Mikolajczyk & Schmid; a correspondence
is a reprojection error ≤ 3 px; helpers shared with the JAX tests in ``_sift_eval``),
``torch.autograd.gradcheck`` in float64. Images are scikit-image photographs downscaled to
160-256 px.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import skimage.data

import fishtrack_jax.sift as js
from _optional import torch_module
from _sift_eval import matching_score, random_pair, repeatability
from fishtrack.core.config.sift import SiftConfig
from fishtrack.keypoints import from_cv2_keypoints, stack_keypoints

pytestmark = pytest.mark.torch
torch = torch_module("torch")
ts = torch_module("fishtrack_torch.sift")

CV_CFG = SiftConfig.opencv_matched()  # OpenCV's defaults: 0.04 / S, edge 10, σ 1.6
K = 1024


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """One intra-op thread: the test machine is shared, and oversubscribed OpenMP spins."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _gray_u8(name: str, size: tuple[int, int]) -> np.ndarray:
    img = getattr(skimage.data, name)()
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def _t(u8: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(u8.astype(np.float32) / 255.0)[None, None]


def _opencv_sift():
    return cv2.SIFT_create(nfeatures=0, nOctaveLayers=3, contrastThreshold=0.04,
                           edgeThreshold=10, sigma=1.6)


def _from_cv2(kps):
    """cv2.KeyPoint list → batch-of-one keypoints (numpy; OpenCV's pt = our xy + 0.25)."""
    return stack_keypoints([from_cv2_keypoints(kps)])


def _ours(u8: np.ndarray, config=CV_CFG):
    kp = ts.detect_and_compute(_t(u8), config, max_keypoints=K)
    v = kp.valid[0].numpy()
    return (kp.xy[0].detach().numpy()[v] + 0.25, kp.scale[0].detach().numpy()[v],
            kp.descriptors[0].detach().numpy()[v])


def _theirs(u8: np.ndarray):
    kps, desc = _opencv_sift().detectAndCompute(u8, None)
    xy = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
    desc = desc.astype(np.float64)
    return xy, np.array([k.size / 2 for k in kps]), desc / np.linalg.norm(desc, axis=1,
                                                                          keepdims=True)


def _scores(u8: np.ndarray, seed: int, detect, **kw) -> tuple[float, float]:
    """(repeatability, matching score) of ``detect`` on ``u8`` and a random known warp of it
    (tests/_sift_eval.py: Mikolajczyk & Schmid, correct = reprojection error ≤ 3 px)."""
    warped, h = random_pair(u8, np.random.default_rng(seed), **kw)
    xy1, _, d1 = detect(u8)
    xy2, _, d2 = detect(warped)
    return (repeatability(xy1, xy2, h, u8.shape, warped.shape),
            matching_score(xy1, d1, xy2, d2, h, u8.shape, warped.shape))


def _check_vs_opencv(u8: np.ndarray, seed: int, **kw):
    ours = _scores(u8, seed, _ours, **kw)
    theirs = _scores(u8, seed, _theirs, **kw)
    # within 5 % of OpenCV's on the same pair, or better
    assert ours[0] >= 0.95 * theirs[0], (seed, kw, ours, theirs)
    assert ours[1] >= 0.95 * theirs[1], (seed, kw, ours, theirs)
    assert theirs[0] > 0.2 and theirs[1] > 0.05, (ours, theirs)  # a meaningful pair
    return ours, theirs


# --------------------------------------------------------------------- scale space
def test_upsample_is_cv2_half_pixel_bilinear():
    x = torch.rand(2, 13, 21, generator=torch.Generator().manual_seed(0))
    up = ts.upsample2x(x).numpy()
    for b in range(2):
        ref = cv2.resize(x[b].numpy(), (42, 26), interpolation=cv2.INTER_LINEAR)
        np.testing.assert_allclose(up[b], ref, atol=2e-7)


@pytest.mark.parametrize("sigma,shape", [(1.249, (40, 70)), (3.09, (13, 29)), (2.45, (9, 9))])
def test_gaussian_blur_is_cv2(sigma, shape):
    # (13, 29) and (9, 9) have a kernel radius (13) beyond the side: reflect-101 must wrap.
    x = torch.rand(*shape, generator=torch.Generator().manual_seed(1))
    ref = cv2.GaussianBlur(x.numpy(), (0, 0), sigma, borderType=cv2.BORDER_REFLECT_101)
    np.testing.assert_allclose(ts.gaussian_blur(x[None], sigma)[0].numpy(), ref, atol=2e-6)


# ------------------------------------------------------------------ against OpenCV
@pytest.fixture(scope="module")
def camera256():
    return _gray_u8("camera", (256, 256))


def test_keypoints_agree_with_opencv(camera256):
    xy, sc, _ = _ours(camera256)
    cxy, csc, _ = _theirs(camera256)
    assert 0.9 * len(cxy) <= len(xy) <= 1.1 * len(cxy)
    d = np.linalg.norm(cxy[:, None] - xy[None], axis=-1)
    near = (d <= 1.0) & (np.abs(sc[None] / csc[:, None] - 1) <= 0.2)
    assert near.any(axis=1).mean() >= 0.9


def test_descriptors_at_opencv_keypoints(camera256):
    kps, desc = _opencv_sift().detectAndCompute(camera256, None)
    ours = ts.compute_descriptors(_t(camera256), _from_cv2(kps), CV_CFG)[0].numpy()
    ref = desc / np.linalg.norm(desc, axis=1, keepdims=True)
    cos = np.sum(ours * ref, axis=1)
    assert np.median(cos) >= 0.95
    assert np.percentile(cos, 10) >= 0.9


@pytest.mark.parametrize("seed", [0, 1])
def test_repeatability_and_matching_vs_opencv(camera256, seed):
    _check_vs_opencv(camera256, seed)


@pytest.mark.slow
@pytest.mark.parametrize("image", ["astronaut", "coffee", "chelsea", "brick", "camera"])
@pytest.mark.parametrize("seed", [2, 3, 4])
def test_repeatability_sweep_vs_opencv(image, seed):
    _check_vs_opencv(_gray_u8(image, (256, 192)), seed)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(blur=1.5), dict(gain=0.7, bias=20.0),
                                dict(scale=(0.5, 0.6)), dict(scale=(1.8, 2.0))],
                         ids=["blur", "brightness", "scale0.5", "scale2"])
def test_photometric_and_scale_vs_opencv(camera256, kw):
    _check_vs_opencv(camera256, 5, **kw)


# --------------------------------------------------------------- batch and bad input
@pytest.mark.parametrize("chunked", [False, True])
def test_batch_equals_one_by_one(chunked, monkeypatch):
    from fishtrack_torch.sift import _detect

    if chunked:  # CPU batches are processed in chunks of frames: here 2 + 1
        monkeypatch.setattr(_detect, "_CPU_CHUNK_PIXELS", 2 * 160 * 120)
    imgs = [_gray_u8("camera", (160, 120)), _gray_u8("coffee", (160, 120)),
            _gray_u8("brick", (160, 120))]
    batch = ts.detect_and_compute(torch.cat([_t(u) for u in imgs]), max_keypoints=256)
    for b, u in enumerate(imgs):
        one = ts.detect_and_compute(_t(u), max_keypoints=256)
        assert torch.equal(one.valid[0], batch.valid[b])
        for f in ("xy", "scale", "angle", "response", "descriptors"):
            torch.testing.assert_close(getattr(one, f)[0], getattr(batch, f)[b],
                                       atol=1e-5, rtol=1e-5)
        assert torch.equal(one.octave[0], batch.octave[b])
        assert torch.equal(one.layer[0], batch.layer[b])


def test_fields_shapes_and_dtypes():
    kp = ts.detect_and_compute(_t(_gray_u8("camera", (160, 120))), max_keypoints=64)
    assert kp._fields == ("xy", "scale", "angle", "response", "octave", "layer",
                          "descriptors", "valid")
    assert kp.xy.shape == (1, 64, 2) and kp.descriptors.shape == (1, 64, 128)
    assert kp.xy.dtype == torch.float32 and kp.valid.dtype == torch.bool
    assert kp.octave.dtype == torch.int32 and kp.layer.dtype == torch.int32
    v = kp.valid[0]
    assert int(v.sum()) == 64  # a photograph fills a small capacity
    norms = kp.descriptors[0].norm(dim=-1)
    torch.testing.assert_close(norms[v], torch.ones(int(v.sum())), atol=1e-5, rtol=0)
    r = kp.response[0][v]
    assert torch.all(r[:-1] >= r[1:])  # top-K by response, in order
    a = kp.angle[0][v]
    assert torch.all((a >= 0) & (a < 2 * math.pi))


def test_bad_input():
    with pytest.raises(ValueError):
        ts.detect_and_compute(torch.zeros(0, 1, 64, 64))
    with pytest.raises(ValueError):
        ts.detect_and_compute(torch.zeros(1, 1, 0, 64))
    with pytest.raises(ValueError):
        ts.detect_and_compute(torch.zeros(64, 64))
    with pytest.raises(ValueError):
        ts.detect_and_compute(torch.zeros(1, 3, 64, 64))
    with pytest.raises(TypeError):
        ts.detect_and_compute(torch.zeros(1, 1, 64, 64, dtype=torch.uint8))
    with pytest.raises(ValueError):
        ts.detect_and_compute(torch.zeros(1, 1, 64, 64), max_keypoints=0)
    # tiny (no octave fits), constant: zero valid keypoints
    tiny = ts.detect_and_compute(torch.rand(1, 1, 5, 5), max_keypoints=8)
    assert tiny.xy.shape == (1, 8, 2) and not tiny.valid.any()
    const = ts.detect_and_compute(torch.full((2, 1, 64, 48), 0.5), max_keypoints=8)
    assert not const.valid.any()
    # a NaN frame gives none; the other frame of the batch is unaffected
    good = _t(_gray_u8("camera", (96, 96)))
    bad = good.clone()
    bad[0, 0, 10, 10] = float("nan")
    both = ts.detect_and_compute(torch.cat([bad, good]), max_keypoints=64)
    alone = ts.detect_and_compute(good, max_keypoints=64)
    assert not both.valid[0].any()
    assert torch.equal(both.valid[1], alone.valid[0]) and alone.valid.any()
    torch.testing.assert_close(both.xy[1], alone.xy[0])
    for f in both:
        if f.is_floating_point():
            assert torch.isfinite(f).all()


def test_compute_descriptors_reproduces_detection():
    x = _t(_gray_u8("camera", (160, 120)))
    kp = ts.detect_and_compute(x, max_keypoints=128)
    again = ts.compute_descriptors(x, kp)
    v = kp.valid[0]
    cos = (again[0][v] * kp.descriptors[0][v]).sum(-1)
    assert cos.min() >= 0.9999
    assert not again[0][~v].any()


# --------------------------------------------------------------------------- gradients
def test_descriptor_gradcheck_float64():
    g = torch.Generator().manual_seed(3)
    img = torch.rand(1, 1, 14, 14, generator=g, dtype=torch.float64)
    img = torch.from_numpy(cv2.GaussianBlur(img[0, 0].numpy(), (0, 0), 1.0))[None, None]
    img.requires_grad_(True)
    kp = ts.Keypoints(
        xy=torch.tensor([[[6.3, 6.8], [7.1, 5.6]]], dtype=torch.float64),
        scale=torch.tensor([[1.1, 1.4]], dtype=torch.float64),
        angle=torch.tensor([[0.4, 2.5]], dtype=torch.float64),
        response=torch.zeros(1, 2, dtype=torch.float64),
        octave=torch.tensor([[-1, -1]]), layer=torch.tensor([[1, 2]]),
        descriptors=torch.zeros(1, 2, 128, dtype=torch.float64),
        valid=torch.ones(1, 2, dtype=torch.bool))
    cfg = SiftConfig(desc_samples_per_cell=2)  # a 10 × 10 sample grid keeps it small

    def fn(x):
        return ts.compute_descriptors(x, kp, cfg)

    out = fn(img)
    assert out.dtype == torch.float64 and torch.all(out.norm(dim=-1) > 0.99)
    assert torch.autograd.gradcheck(fn, (img,), eps=1e-6, atol=1e-5, rtol=1e-3)


def test_gradients_flow_from_detection():
    x = _t(_gray_u8("camera", (96, 96))).requires_grad_(True)
    kp = ts.detect_and_compute(x, max_keypoints=32)
    w = torch.randn(kp.descriptors.shape, generator=torch.Generator().manual_seed(0))
    (kp.descriptors * w).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


# -------------------------------------------------------------------------- API surface
def test_public_names_match_jax_twin():
    assert sorted(ts.__all__) == sorted(js.__all__)
    assert ts.Keypoints._fields == js.Keypoints._fields
    import inspect
    for name in ("detect_and_compute", "compute_descriptors"):
        assert (list(inspect.signature(getattr(ts, name)).parameters)
                == list(inspect.signature(getattr(js, name)).parameters))
