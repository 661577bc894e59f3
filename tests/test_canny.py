"""Canny edge detector (thesis §2.5.1): against ``cv2.Canny`` on photographs, the bounded
hysteresis on constructed chains, and the torch twin."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data

from fishtrack.core.config.features import CannyConfig
from fishtrack_jax import canny as cj
from _optional import torch_module

torch = torch_module("torch")
ct = torch_module("fishtrack_torch.canny")

#: Edge-map agreement with OpenCV on the same smoothed 8-bit image (measured ≈ 0.997).
F_MIN_SAME_INPUT = 0.98
#: With our own float smoothing instead of OpenCV's 8-bit GaussianBlur (measured ≈ 0.94–0.98).
F_MIN_OWN_BLUR = 0.90


# One compile per (shape, config) instead of many eager op compiles.
canny_jit = jax.jit(cj.canny, static_argnums=1)


def f_measure(a: np.ndarray, b: np.ndarray) -> float:
    tp = np.logical_and(a, b).sum()
    p, r = tp / max(a.sum(), 1), tp / max(b.sum(), 1)
    return 2 * p * r / max(p + r, 1e-12)


@pytest.fixture(scope="module")
def photos() -> list[np.ndarray]:
    cam = cv2.resize(skimage.data.camera(), (160, 160), interpolation=cv2.INTER_AREA)
    coffee = cv2.cvtColor(
        cv2.resize(skimage.data.coffee(), (160, 120), interpolation=cv2.INTER_AREA),
        cv2.COLOR_RGB2GRAY,
    )
    return [cam, coffee]


@pytest.mark.parametrize("lo,hi", [(0.1, 0.3), (0.2, 0.5)])
def test_matches_cv2_canny_on_photographs(photos, lo, hi):
    for g in photos:
        blur = cv2.GaussianBlur(g, (5, 5), 1.0)
        ref = cv2.Canny(blur, lo * 255, hi * 255, apertureSize=3, L2gradient=True) > 0
        same = CannyConfig(sigma=0.0, ksize=1, low_threshold=lo, high_threshold=hi,
                           max_hysteresis_iters=1000)
        e = np.asarray(canny_jit(jnp.asarray(blur[None] / 255.0, jnp.float32), same).edges[0])
        assert f_measure(e, ref) >= F_MIN_SAME_INPUT
        own = CannyConfig(sigma=1.0, ksize=5, low_threshold=lo, high_threshold=hi,
                          max_hysteresis_iters=1000)
        e2 = np.asarray(canny_jit(jnp.asarray(g[None] / 255.0, jnp.float32), own).edges[0])
        assert f_measure(e2, ref) >= F_MIN_OWN_BLUR


def test_gaussian_blur_matches_cv2(photos):
    g = photos[0] / 255.0
    out = np.asarray(cj.gaussian_blur(jnp.asarray(g[None], jnp.float32), 1.3, 7))[0]
    ref = cv2.GaussianBlur(g.astype(np.float32), (7, 7), 1.3, borderType=cv2.BORDER_REFLECT_101)
    np.testing.assert_allclose(out, ref, atol=1e-5)


def test_sobel_matches_cv2(photos):
    g = (photos[1] / 255.0).astype(np.float32)
    gx, gy = cj.sobel(jnp.asarray(g[None]))
    np.testing.assert_allclose(np.asarray(gx)[0], cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3,
                               borderType=cv2.BORDER_REPLICATE), atol=1e-5)
    np.testing.assert_allclose(np.asarray(gy)[0], cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3,
                               borderType=cv2.BORDER_REPLICATE), atol=1e-5)


def _chain_image() -> np.ndarray:
    """A vertical step edge whose height fades from 1.0 (top) to 0.2 (bottom): the gradient
    |g| = 4·height is strong (> 2) only in the top part, weak below."""
    img = np.zeros((48, 40), np.float32)
    img[:, 20:] = np.linspace(1.0, 0.2, 48, dtype=np.float32)[:, None]
    return img


@pytest.mark.torch
def test_hysteresis_is_bounded_and_8_connected():
    strong = np.zeros((1, 12, 12), bool)
    weak = np.zeros((1, 12, 12), bool)
    idx = np.arange(10)
    weak[0, idx + 1, idx + 1] = True  # a purely diagonal chain: 8- but not 4-connected
    strong[0, 1, 1] = True
    weak[0, 5, 9] = True  # isolated weak pixel: never an edge
    full, it = cj.hysteresis(jnp.asarray(strong), jnp.asarray(weak), 100)
    full = np.asarray(full)
    assert full[0, idx + 1, idx + 1].all() and not full[0, 5, 9]
    assert int(it) == 10  # 9 growth steps + 1 step that finds nothing new
    cut, it = cj.hysteresis(jnp.asarray(strong), jnp.asarray(weak), 3)
    assert int(it) == 3 and np.asarray(cut).sum() == 4
    tt, _ = ct.hysteresis(torch.tensor(strong[:, None]), torch.tensor(weak[:, None]), 3)
    np.testing.assert_array_equal(tt[:, 0].numpy(), np.asarray(cut))


def test_weak_chain_linked_only_through_strong_end():
    img = _chain_image()
    cfg = CannyConfig(sigma=0.0, ksize=1, low_threshold=0.5, high_threshold=2.0)
    e = np.asarray(canny_jit(jnp.asarray(img[None]), cfg).edges[0])
    # The whole step is one edge: its weak lower part is linked through the strong top.
    col = e[2:-2, 18:22].any(axis=1)
    assert col.all()
    h = np.linspace(1.0, 0.2, 48)
    assert (4 * h[30:-2] < 2.0).all()  # the lower rows are weak on their own
    no_strong = CannyConfig(sigma=0.0, ksize=1, low_threshold=0.5, high_threshold=5.0)
    assert not np.asarray(canny_jit(jnp.asarray(img[None]), no_strong).edges).any()


@pytest.mark.torch
def test_torch_parity(photos):
    cfg = CannyConfig()
    x = np.stack([p[:120, :160] / 255.0 for p in photos]).astype(np.float32)
    rj = canny_jit(jnp.asarray(x), cfg)
    rt = ct.canny(torch.tensor(x[:, None]), cfg)
    np.testing.assert_allclose(rt.magnitude[:, 0].numpy(), np.asarray(rj.magnitude), atol=2.5e-4)  # one GRADIENT_QUANTUM
    agree = (rt.edges[:, 0].numpy() == np.asarray(rj.edges)).mean()
    assert agree >= 0.9999


@pytest.mark.torch
def test_bad_input():
    with pytest.raises(ValueError):
        canny_jit(jnp.zeros((8, 8)))
    with pytest.raises(ValueError):
        ct.canny(torch.zeros(1, 8, 8))
    with pytest.raises(ValueError):
        CannyConfig(low_threshold=0.5, high_threshold=0.2)


@pytest.mark.torch
@pytest.mark.parametrize("sigma,ksize", [(0.8, 3), (1.4, 5), (2.0, 7)])
def test_gaussian_kernel1d_matches_opencv_both_backends(sigma, ksize):
    ref = cv2.getGaussianKernel(ksize, sigma, cv2.CV_64F).ravel()
    np.testing.assert_allclose(np.asarray(cj.gaussian_kernel1d(sigma, ksize)), ref, atol=1e-6)
    np.testing.assert_allclose(ct.gaussian_kernel1d(sigma, ksize).numpy(), ref, atol=1e-6)
