"""Pre-processing (thesis §2.2): grayscale eq. 2.1, percentile stretch eq. 2.3, equalisation 2.5.

References: float64 numpy, OpenCV (``cvtColor``, ``equalizeHist``), numpy ``percentile``;
photographs from scikit-image; the torch twin.
"""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data

from fishtrack.core.config.features import PreprocessConfig
from fishtrack_jax import preprocess as pj
from _optional import torch_module

torch = torch_module("torch")
pt = torch_module("fishtrack_torch.preprocess")

CV2_WEIGHTS = (0.299, 0.587, 0.114)


@pytest.fixture(scope="module")
def coffee_small() -> np.ndarray:
    """scikit-image's coffee() (RGB uint8) downscaled to 200×150."""
    return cv2.resize(skimage.data.coffee(), (200, 150), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def gray_photos(coffee_small) -> list[np.ndarray]:
    cam = cv2.resize(skimage.data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    return [cam, cv2.cvtColor(coffee_small, cv2.COLOR_RGB2GRAY), skimage.data.moon()[::2, ::2]]


@pytest.mark.torch
def test_grayscale_matches_float64_thesis_weights():
    rng = np.random.default_rng(0)
    rgb = rng.random((3, 40, 50, 3))
    ref = rgb @ np.array([0.30, 0.59, 0.11])
    out = np.asarray(pj.grayscale(jnp.asarray(rgb, jnp.float32)))
    np.testing.assert_allclose(out, ref, atol=2e-7 * 4)
    out_t = pt.grayscale(torch.tensor(rgb, dtype=torch.float32).permute(0, 3, 1, 2))
    np.testing.assert_allclose(out_t[:, 0].numpy(), ref, atol=1e-6)


def test_grayscale_matches_cv2_with_its_weights(coffee_small):
    ref = cv2.cvtColor(coffee_small, cv2.COLOR_RGB2GRAY).astype(np.float64)
    x = jnp.asarray(coffee_small[None] / 255.0, jnp.float32)
    out = np.asarray(pj.grayscale(x, CV2_WEIGHTS))[0] * 255.0
    # OpenCV rounds to 8 bits (fixed-point weights): at most half a level plus its rounding.
    assert np.max(np.abs(out - ref)) <= 0.51 + 1e-3
    # The thesis weights differ from OpenCV's, visibly on a colour photograph.
    thesis = np.asarray(pj.grayscale(x))[0] * 255.0
    assert np.max(np.abs(thesis - ref)) > 0.6


def test_histogram_counts_bytes():
    rng = np.random.default_rng(1)
    u8 = rng.integers(0, 256, (2, 30, 40), dtype=np.uint8)
    h = np.asarray(pj.histogram(jnp.asarray(u8 / 255.0, jnp.float32), 256))
    for i in range(2):
        np.testing.assert_array_equal(h[i], np.bincount(u8[i].ravel(), minlength=256))
    # A one-frame batch (the feature path's loop) counts through 1-D indices, not vmap's.
    h1 = np.asarray(pj.histogram(jnp.asarray(u8[1:] / 255.0, jnp.float32), 256))
    np.testing.assert_array_equal(h1[0], np.bincount(u8[1].ravel(), minlength=256))


@pytest.mark.parametrize("qs", [(5.0, 95.0), (0.0, 50.0, 100.0), (1.0, 99.0)])
def test_percentiles_match_numpy(gray_photos, qs):
    rng = np.random.default_rng(2)
    frames = [g / 255.0 for g in gray_photos[:2]] + [rng.random(gray_photos[0].shape)]
    for f in frames:
        out = np.asarray(pj.percentiles(jnp.asarray(f[None], jnp.float32), qs, 4096))[0]
        ref = np.percentile(f, qs)
        # one level of the 4096-bin histogram, plus the quantisation of the values
        np.testing.assert_allclose(out, ref, atol=1.5 / 4095)


def test_contrast_stretch_eq_2_3(gray_photos):
    f = gray_photos[0] / 255.0
    a, b = np.percentile(f, [5, 95])
    ref = np.clip((f - a) / (b - a), 0, 1)  # eq. 2.3 with c = 0, d = 1
    out, spread = pj.contrast_stretch(jnp.asarray(f[None], jnp.float32))
    np.testing.assert_allclose(np.asarray(out)[0], ref, atol=3e-3)
    assert abs(float(spread[0]) - (b - a)) < 1e-3


@pytest.mark.torch
def test_equalize_matches_cv2_on_photographs(gray_photos):
    for g in gray_photos:
        ref = cv2.equalizeHist(g)
        x = jnp.asarray(g[None] / 255.0, jnp.float32)
        out = np.asarray(pj.equalize_hist(x))[0] * 255.0
        np.testing.assert_array_equal(np.round(out).astype(np.uint8), ref)
        out_t = pt.equalize_hist(torch.tensor(g[None, None] / 255.0, dtype=torch.float32))
        np.testing.assert_array_equal(np.round(out_t[0, 0].numpy() * 255).astype(np.uint8), ref)


def test_equalize_literal_eq_2_5():
    rng = np.random.default_rng(3)
    u8 = (rng.beta(2, 6, (50, 60)) * 255).astype(np.uint8)
    cdf = np.cumsum(np.bincount(u8.ravel(), minlength=256)) / u8.size
    ref = np.round(cdf[u8] * 255) / 255
    out = np.asarray(pj.equalize_hist(jnp.asarray(u8[None] / 255.0, jnp.float32),
                                      subtract_min=False))[0]
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_equalize_single_level_frame_keeps_its_level():
    x = jnp.full((2, 8, 8), 100 / 255.0, jnp.float32)
    out = np.asarray(pj.equalize_hist(x))
    np.testing.assert_allclose(out, 100 / 255.0, atol=1e-6)
    assert cv2.equalizeHist(np.full((8, 8), 100, np.uint8))[0, 0] == 100


def test_preprocess_flat_frame_reports_zero_spread_and_batch_is_independent(gray_photos):
    g = gray_photos[0] / 255.0
    batch = np.stack([g, np.zeros_like(g), g])
    out, spread = pj.preprocess(jnp.asarray(batch, jnp.float32))
    alone, _ = pj.preprocess(jnp.asarray(g[None], jnp.float32))
    assert float(spread[1]) < PreprocessConfig().flat_tolerance
    np.testing.assert_array_equal(np.asarray(out)[0], np.asarray(alone)[0])
    np.testing.assert_array_equal(np.asarray(out)[2], np.asarray(alone)[0])
    assert np.all(np.isfinite(np.asarray(out)))


@pytest.mark.torch
def test_preprocess_jit_and_torch_parity(coffee_small):
    rgb = coffee_small[None] / 255.0
    cfg = PreprocessConfig()
    eager, s1 = pj.preprocess(jnp.asarray(rgb, jnp.float32), cfg)
    jitted, s2 = jax.jit(pj.preprocess, static_argnums=1)(jnp.asarray(rgb, jnp.float32), cfg)
    np.testing.assert_allclose(np.asarray(eager), np.asarray(jitted), atol=1.01 / 255)
    tt, st = pt.preprocess(torch.tensor(rgb, dtype=torch.float32).permute(0, 3, 1, 2), cfg)
    d = np.abs(tt[:, 0].numpy() - np.asarray(eager))
    # Both quantise to 256 levels; float rounding differences at a level boundary move a pixel
    # by one level at most, and rarely.
    assert d.max() <= 1.01 / 255 and (d > 1e-6).mean() < 1e-3
    np.testing.assert_allclose(st.numpy(), np.asarray(s1), atol=1e-6)


@pytest.mark.torch
def test_bad_input_raises():
    with pytest.raises(ValueError, match="RGB"):
        pj.grayscale(jnp.zeros((2, 8, 8)))
    with pytest.raises(TypeError):
        pj.grayscale(jnp.zeros((1, 8, 8, 3), jnp.int32))
    with pytest.raises(ValueError, match=r"\(B, H, W\)"):
        pj.equalize_hist(jnp.zeros((8, 8)))
    with pytest.raises(ValueError):
        pt.equalize_hist(torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError):
        PreprocessConfig(low_percentile=96.0)
