"""SIFT in JAX against OpenCV's ``cv2.SIFT_create`` (issue 3; thesis §3.2).

References: OpenCV's resize/GaussianBlur/SIFT with matched parameters
(``SiftConfig.opencv_matched()`` = ``cv2.SIFT_create()`` defaults) on scikit-image
photographs, finite differences for gradients. Every default test uses 160 × 160 frames
(B = 1 or 2) so that jit caches are shared; the quality sweep is ``@pytest.mark.slow``.
"""

from __future__ import annotations

import dataclasses

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishtrack.core.config import SiftConfig
from fishtrack.keypoints import (from_cv2_descriptors, from_cv2_keypoints, stack_keypoints,
                                 to_cv2_descriptors, to_cv2_keypoints)
from fishtrack_jax.sift import (Keypoints, compute_descriptors, detect_and_compute,
                                gaussian_blur, normalize_descriptors, upsample2x)
from fishtrack_jax.sift._detect import _detect_and_compute

from _sift_eval import centre_square_photo, matching_score, random_pair, repeatability

SIZE = 160
K = 512
CFG = SiftConfig.opencv_matched()


def _gray(name: str) -> np.ndarray:
    return centre_square_photo(name, SIZE)


@pytest.fixture(scope="module")
def photos() -> dict[str, np.ndarray]:
    return {n: _gray(n) for n in ("camera", "astronaut", "coffee", "chelsea", "brick")}


def _f(img_u8: np.ndarray) -> jnp.ndarray:
    return jnp.asarray(img_u8.astype(np.float32) / 255.0)


def _ours(kp: Keypoints, b: int):
    v = np.asarray(kp.valid[b])
    return (np.asarray(kp.xy[b])[v], np.asarray(kp.scale[b])[v], np.asarray(kp.angle[b])[v],
            np.asarray(kp.descriptors[b])[v])


def _cv(img_u8: np.ndarray):
    kps, des = cv2.SIFT_create().detectAndCompute(img_u8, None)
    return kps, des


@pytest.fixture(scope="module")
def pair_result(photos):
    """camera and astronaut detected together (B = 2), with OpenCV's results."""
    imgs = np.stack([photos["camera"], photos["astronaut"]])
    kp = detect_and_compute(_f(imgs), CFG, K)
    return imgs, kp, [_cv(i) for i in imgs]


def test_config_opencv_mapping():
    c = SiftConfig.opencv_matched(contrastThreshold=0.06, edgeThreshold=8.0)
    assert c.contrast_threshold == pytest.approx(0.02)  # the thesis's 0.02 = OpenCV's 0.06 / S
    assert c.edge_ratio == 8.0 and c.effective_pre_threshold == 2 / 255  # floor(0.5·0.02·255)
    d = SiftConfig()
    assert (d.contrast_threshold, d.edge_ratio, d.sigma0, d.n_scales_per_octave) == (0.02, 8.0,
                                                                                      1.6, 3)
    assert d.effective_pre_threshold == 0.01 and d.descriptor_size == 128
    hash(d)  # static jit argument
    with pytest.raises(ValueError):
        SiftConfig(n_scales_per_octave=0)
    for bad in (dict(ori_peak_ratio=0.0), dict(ori_peak_ratio=1.5), dict(desc_clamp=0.0),
                dict(ori_radius_factor=-1.0), dict(ori_smooth_passes=-1), dict(extrema_capacity=0),
                dict(desc_scale_factor=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SiftConfig(**bad)


# --- building blocks against OpenCV ----------------------------------------------------------

def test_upsample_matches_cv2_resize(photos):
    img = photos["camera"][:37, :23].astype(np.float32) / 255
    ref = cv2.resize(img, (46, 74), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(np.asarray(upsample2x(jnp.asarray(img)[None]))[0], ref, atol=1e-6)


@pytest.mark.parametrize("sigma", [1.249, 3.09])
def test_gaussian_blur_matches_cv2(photos, sigma):
    img = photos["coffee"][:50, :70].astype(np.float32) / 255
    ref = cv2.GaussianBlur(img, (0, 0), sigma)  # reflect-101, ksize round(8σ+1)|1
    np.testing.assert_allclose(np.asarray(gaussian_blur(jnp.asarray(img)[None], sigma))[0], ref,
                               atol=2e-6)


# --- agreement with OpenCV's detector ------------------------------------------------------

def test_keypoint_agreement_with_opencv(pair_result):
    imgs, kp, cvres = pair_result
    for b, (kps, _) in enumerate(cvres):
        xy, scale, angle, _ = _ours(kp, b)
        pts = np.array([k.pt for k in kps]) - 0.25  # OpenCV's pt convention → ours
        size = np.array([k.size for k in kps]) / 2
        d = np.linalg.norm(pts[:, None] - xy[None], axis=-1)
        near = (d <= 1.0) & (np.abs(scale[None] / size[:, None] - 1) <= 0.2)
        assert near.any(1).mean() >= 0.9, f"frame {b}: {near.any(1).mean():.2f}"
        assert abs(len(xy) - len(kps)) <= 0.1 * len(kps) + 2
        # orientations of the nearest same-scale keypoint agree (OpenCV degrees ≡ ours)
        cv_ang = np.deg2rad([k.angle for k in kps])
        dang = np.abs(np.angle(np.exp(1j * (cv_ang[:, None] - angle[None]))))
        best = np.where(near, dang, np.inf).min(1)
        assert np.mean(best[near.any(1)] < np.deg2rad(2.0)) >= 0.9


def test_descriptors_at_opencv_keypoints(pair_result):
    imgs, _, cvres = pair_result
    frames = [from_cv2_keypoints(kps, des, capacity=K) for kps, des in cvres]
    kp_cv = stack_keypoints(frames)
    ours = np.asarray(compute_descriptors(_f(imgs), kp_cv, CFG))
    for b, f in enumerate(frames):
        n = int(f.valid.sum())
        cos = np.sum(ours[b, :n] * f.descriptors[:n], axis=1)
        assert np.median(cos) >= 0.95, np.median(cos)
        assert np.percentile(cos, 10) >= 0.9


def test_descriptors_unit_norm_and_padding(pair_result):
    _, kp, _ = pair_result
    v = np.asarray(kp.valid)
    n = np.linalg.norm(np.asarray(kp.descriptors), axis=-1)
    np.testing.assert_allclose(n[v], 1.0, atol=1e-5)
    assert np.all(n[~v] == 0)
    resp = np.asarray(kp.response)
    assert np.all(np.diff(resp, axis=1)[v[:, 1:]] <= 0), "sorted by response"


def _quality(img_a, img_b, h, ours_kp, b0, b1):
    shape = img_a.shape
    xa, _, _, da = _ours(ours_kp, b0)
    xb, _, _, db = _ours(ours_kp, b1)
    ka, dca = _cv(img_a)
    kb, dcb = _cv(img_b)
    pa = np.array([k.pt for k in ka]) - 0.25
    pb = np.array([k.pt for k in kb]) - 0.25
    ours = (repeatability(xa, xb, h, shape, shape),
            matching_score(xa, da, xb, db, h, shape, shape))
    cv = (repeatability(pa, pb, h, shape, shape),
          matching_score(pa, from_cv2_descriptors(dca), pb, from_cv2_descriptors(dcb), h,
                         shape, shape))
    return ours, cv


def test_repeatability_and_matching_vs_opencv(photos):
    rng = np.random.default_rng(3)
    img = photos["chelsea"]
    warped, h = random_pair(img, rng, scale=(0.7, 1.4), blur=0.5, gain=0.9, bias=10)
    kp = detect_and_compute(_f(np.stack([img, warped])), CFG, K)
    (rep, ms), (rep_cv, ms_cv) = _quality(img, warped, h, kp, 0, 1)
    assert rep_cv > 0.2 and ms_cv > 0.1, "the test pair is too hard to say anything"
    assert rep >= 0.95 * rep_cv, (rep, rep_cv)
    assert ms >= 0.95 * ms_cv, (ms, ms_cv)


@pytest.mark.slow
def test_quality_sweep_vs_opencv(photos, request):
    # The default run does not deselect slow tests; this one runs with `-m slow`.
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow: run with -m slow")
    rng = np.random.default_rng(0)
    ours, cv = [], []
    for name, img in photos.items():
        for kw in (dict(scale=(0.5, 0.7)), dict(scale=(1.4, 2.0)), dict(scale=(0.9, 1.1)),
                   dict(scale=(0.8, 1.25), blur=1.0), dict(scale=(0.8, 1.25), gain=0.6, bias=30)):
            warped, h = random_pair(img, rng, **kw)
            kp = detect_and_compute(_f(np.stack([img, warped])), CFG, K)
            o, c = _quality(img, warped, h, kp, 0, 1)
            ours.append(o)
            cv.append(c)
    ours, cv = np.array(ours), np.array(cv)
    assert ours[:, 0].mean() >= 0.95 * cv[:, 0].mean(), (ours.mean(0), cv.mean(0))
    assert ours[:, 1].mean() >= 0.95 * cv[:, 1].mean(), (ours.mean(0), cv.mean(0))


# --- batching, jit ---------------------------------------------------------------------------

def test_batch_equals_one_by_one(pair_result):
    imgs, kp2, _ = pair_result
    kp1 = detect_and_compute(_f(imgs[1:2]), CFG, K)
    for f in Keypoints._fields:
        a, b = np.asarray(getattr(kp2, f))[1], np.asarray(getattr(kp1, f))[0]
        if a.dtype.kind == "f":
            # the B = 1 and B = 2 programs are compiled separately: float rounding differs
            # (GEMM blocking, fusion), at the 1e-4 px level; the keypoints are the same
            np.testing.assert_allclose(a, b, atol=1e-3, rtol=1e-4, err_msg=f)
        else:
            np.testing.assert_array_equal(a, b, err_msg=f)


def test_one_compile_per_shape(pair_result):
    imgs, _, _ = pair_result
    before = _detect_and_compute._cache_size()
    detect_and_compute(_f(imgs[::-1].copy()), CFG, K)  # same shape and config: cache hit
    assert _detect_and_compute._cache_size() == before


# --- conversions -----------------------------------------------------------------------------

def test_cv2_keypoint_roundtrip(pair_result):
    _, _, cvres = pair_result
    kps, des = cvres[0]
    f = from_cv2_keypoints(kps, des, capacity=len(kps) + 3)
    back = to_cv2_keypoints(f, config=CFG)
    assert len(back) == len(kps)
    for a, b in zip(kps, back):
        assert a.pt == pytest.approx(b.pt, abs=1e-4)
        assert a.size == pytest.approx(b.size, rel=1e-5)
        assert a.angle == pytest.approx(b.angle, abs=1e-3) or abs(abs(a.angle - b.angle) - 360) < 1e-3
        assert (a.octave & 0xFFFF) == (b.octave & 0xFFFF)
        assert abs((a.octave >> 16) - (b.octave >> 16)) <= 1
    np.testing.assert_allclose(to_cv2_descriptors(f.descriptors[:len(kps)]), des, atol=1.0)


def test_our_keypoints_through_opencv_compute(pair_result):
    """OpenCV's own descriptor at our converted keypoints matches ours (conversion is exact)."""
    imgs, kp, _ = pair_result
    cvk = to_cv2_keypoints(kp, 0, config=CFG)
    cvk2, des = cv2.SIFT_create().compute(imgs[0], cvk)
    assert len(cvk2) == len(cvk)
    ours = np.asarray(kp.descriptors[0])[np.asarray(kp.valid[0])]
    cos = np.sum(ours * from_cv2_descriptors(des), axis=1)
    assert np.median(cos) >= 0.95


def test_root_sift_and_clamp():
    rng = np.random.default_rng(1)
    h = jnp.asarray(rng.random((1, 3, 128), np.float32) ** 4)
    d = np.asarray(normalize_descriptors(h, SiftConfig()))
    ref = np.asarray(h) / np.linalg.norm(np.asarray(h), axis=-1, keepdims=True)
    ref = np.minimum(ref, 0.2)
    ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
    np.testing.assert_allclose(d, ref, atol=1e-6)
    r = np.asarray(normalize_descriptors(h, SiftConfig(root_sift=True)))
    np.testing.assert_allclose(r, np.sqrt(ref / ref.sum(-1, keepdims=True)), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), 1.0, atol=1e-6)


# --- gradients -------------------------------------------------------------------------------

def _gradient_case(photos):
    """A descriptor loss at OpenCV's keypoints of a 64 × 64 crop, and a smooth direction."""
    img = photos["astronaut"][40:104, 50:114]
    kps, des = _cv(img)
    assert len(kps) >= 3
    sel = stack_keypoints([from_cv2_keypoints(kps[:32], des[:32], capacity=32)])
    x = _f(img[None])
    rng = np.random.default_rng(0)
    w = jnp.asarray(rng.standard_normal((1, 32, 128)).astype(np.float32) * sel.valid[..., None])

    def loss(im):
        return jnp.sum(compute_descriptors(im, sel, CFG) * w)

    v = jnp.asarray(cv2.GaussianBlur(rng.standard_normal((64, 64)).astype(np.float32),
                                     (0, 0), 2.0))[None]
    return loss, x, v / jnp.linalg.norm(v)


def test_descriptor_gradient_matches_finite_differences(photos):
    """Directional derivative (forward mode) of a descriptor loss vs central differences."""
    loss, x, v = _gradient_case(photos)
    _, an = jax.jvp(loss, (x,), (v,))
    # The loss is piecewise smooth (tent weights, clamp): a small step stays on one piece.
    eps = 1e-3
    fd = (loss(x + eps * v) - loss(x - eps * v)) / (2 * eps)
    assert abs(float(an) - float(fd)) <= 0.03 * abs(float(fd)) + 1e-3, (float(an), float(fd))


def _smooth_case():
    """A descriptor loss on a smooth 32 × 32 image at 8 given keypoints, and 3 directions.

    The keypoints sit on the doubled octave (−1) and only that octave is built, so the
    reverse-mode program compiles in seconds.
    """
    cfg = dataclasses.replace(CFG, n_octaves=1)
    rng = np.random.default_rng(5)
    s, k = 32, 8
    img = cv2.GaussianBlur(rng.random((s, s)).astype(np.float32), (0, 0), 2.0)
    img = 0.1 + 0.8 * (img - img.min()) / (img.max() - img.min())
    kp = Keypoints(xy=jnp.asarray(rng.uniform(12, 20, (1, k, 2)).astype(np.float32)),
                   scale=jnp.asarray(rng.uniform(1.0, 2.0, (1, k)).astype(np.float32)),
                   angle=jnp.asarray(rng.uniform(0, 2 * np.pi, (1, k)).astype(np.float32)),
                   response=jnp.zeros((1, k)), octave=jnp.full((1, k), -1, jnp.int32),
                   layer=jnp.asarray(rng.integers(1, 4, (1, k)).astype(np.int32)),
                   descriptors=jnp.zeros((1, k, 128)), valid=jnp.ones((1, k), bool))
    w = jnp.asarray(rng.standard_normal((1, k, 128)).astype(np.float32))

    def loss(im):
        return jnp.sum(compute_descriptors(im, kp, cfg) * w)

    dirs = []
    for _ in range(3):
        v = cv2.GaussianBlur(rng.standard_normal((s, s)).astype(np.float32), (0, 0), 2.0)
        dirs.append(jnp.asarray(v / np.linalg.norm(v))[None])
    return loss, jnp.asarray(img[None]), dirs


def test_descriptor_reverse_mode_gradient():
    """``jax.grad`` (the jit-compiled reverse program) vs forward mode and central differences.

    Both modes differentiate the same piecewise-smooth function at the same point, so
    <∇L, v> must equal the JVP along v to float rounding for every direction — including
    v = ∇L itself, which catches a gradient missing components. (XLA CPU used to drop the
    tangent of ``jnp.minimum``/``maximum`` in reverse mode: tens of percent off.) Central
    differences in float32 agree to a few 1e-3 absolute: float32 rounding and the curvature of
    the orientation tent / clamp kinks inside the step (measured ≤ 5e-3 at eps = 3e-4).
    """
    loss, x, dirs = _smooth_case()
    g = jax.grad(loss)(x)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).max()) > 0
    eps = 3e-4
    for v in dirs + [g / jnp.linalg.norm(g)]:
        fwd = float(jax.jvp(loss, (x,), (v,))[1])
        rev = float(jnp.sum(g * v))
        assert rev == pytest.approx(fwd, rel=1e-4, abs=1e-5), (rev, fwd)
        fd = float((loss(x + eps * v) - loss(x - eps * v)) / (2 * eps))
        assert abs(rev - fd) <= 0.05 * abs(fd) + 5e-3, (rev, fd)


# --- bad input -------------------------------------------------------------------------------

def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        detect_and_compute(jnp.zeros((1, 0, 0)))
    with pytest.raises(ValueError):
        detect_and_compute(jnp.zeros((0, 16, 16)))
    with pytest.raises(ValueError):
        detect_and_compute(jnp.zeros((16, 16)))
    with pytest.raises(TypeError):
        detect_and_compute(jnp.zeros((1, 16, 16), jnp.int32))


def test_tiny_image_has_no_keypoints():
    kp = detect_and_compute(jnp.full((2, 3, 4), 0.5), CFG, 8)
    assert kp.xy.shape == (2, 8, 2) and not bool(kp.valid.any())


def test_constant_and_nan_frames_have_no_keypoints(photos):
    x = np.stack([photos["brick"], photos["brick"]]).astype(np.float32) / 255
    x[0] = 0.5
    x[1, 10, 10] = np.nan
    kp = detect_and_compute(jnp.asarray(x), CFG, K)
    assert not bool(kp.valid.any())
    assert np.all(np.isfinite(np.asarray(kp.descriptors)))
