"""The detector's level-reading orientation and descriptor stages against the gradient-buffer
stages they replace (JAX SIFT, issue 3).

``orientation_histograms_from_levels`` and ``descriptor_histograms_from_levels`` read the
Gaussian levels through contiguous windows (``gather_windows``) and difference them in place;
the public ``orientation_histograms`` / ``descriptor_histograms`` read a precomputed gradient
buffer (``gradient_levels``) and are the torch twin's reference. References here: those
stages on the same levels (exact for orientation, float rounding for descriptors) and numpy
slicing for the windows. Keypoints are random, including samples on and next to every edge,
so the margin and the masks are exercised; a real photograph supplies the levels.
"""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data
from hypothesis import given, settings
from hypothesis import strategies as st

from fishtrack.core.config import SiftConfig
from fishtrack_jax.sift import descriptor_histograms, gradient_levels, orientation_histograms
from fishtrack_jax.sift._descriptor import descriptor_histograms_from_levels
from fishtrack_jax.sift._detect import _flatten_levels
from fishtrack_jax.sift._flat import flatten_octaves, gather_windows
from fishtrack_jax.sift._orientation import orientation_histograms_from_levels
from fishtrack_jax.sift._scale_space import build_gaussian_pyramid, gaussian_levels

# ~90 s, most of it compiling both stage variants; an internal equivalence (the public
# stages are checked against OpenCV in test_sift_jax.py): behind the slow marker.
pytestmark = pytest.mark.slow

CFG = SiftConfig.opencv_matched()
K = 96


@pytest.fixture(scope="module")
def buffers():
    img = cv2.resize(skimage.data.camera(), (96, 80), interpolation=cv2.INTER_AREA)
    x = jnp.asarray(img.astype(np.float32) / 255.0)[None]
    grads = gradient_levels(build_gaussian_pyramid(x, CFG), CFG)
    flat, layout = flatten_octaves([g.reshape(g.shape[:3] + (g.shape[3] * 2,)) for g in grads])
    grad_flat = flat.reshape(1, -1, 2)
    grad_layout = layout._replace(base=layout.base // 2, widths=layout.widths // 2)
    level_flat, level_layout = _flatten_levels(gaussian_levels(x, CFG), CFG)
    return grad_flat, grad_layout, level_flat, level_layout


def _slots(layout, seed: int):
    """Random keypoint slots over every octave, a third of them on or next to an edge."""
    rng = np.random.default_rng(seed)
    s = CFG.n_scales_per_octave
    o = rng.integers(0, len(layout.heights), K)
    h, w = layout.heights[o], layout.widths[o]
    row = rng.integers(0, h)
    col = rng.integers(0, w)
    edge = rng.random(K) < 1 / 3
    row = np.where(edge & (rng.random(K) < 0.5), rng.choice([0, 1], K) * (h - 1), row)
    col = np.where(edge & (rng.random(K) < 0.5), rng.choice([0, 1], K) * (w - 1), col)
    sigma = rng.uniform(1.8, 3.6, K)
    return dict(octave=o, layer=rng.integers(1, s + 1, K), row=row, col=col, sigma=sigma,
                pos=np.stack([col + rng.uniform(-0.5, 0.5, K),
                              row + rng.uniform(-0.5, 0.5, K)], -1),
                angle=rng.uniform(0, 2 * np.pi, K), valid=rng.random(K) < 0.9)


def _j(a, dtype):
    return jnp.asarray(np.asarray(a)[None], dtype)


def _both(ref_fn, new_fn, buffers, args):
    """(reference on the gradient buffer, level-reading stage on the levels), jit-compiled."""
    grad_flat, grad_layout, level_flat, level_layout = buffers
    ref = jax.jit(lambda g, *a: ref_fn(g, grad_layout, *a, CFG))(grad_flat, *args)
    new = jax.jit(lambda g, *a: new_fn(g, level_layout, *a, CFG))(level_flat, *args)
    return np.asarray(ref), np.asarray(new)


@pytest.mark.parametrize("seed", [0, 1])
def test_orientation_from_levels_equals_gradient_buffer(buffers, seed):
    k = _slots(buffers[1], seed)
    args = (_j(k["octave"], jnp.int32), _j(k["layer"], jnp.int32), _j(k["row"], jnp.int32),
            _j(k["col"], jnp.int32), _j(k["sigma"], jnp.float32), _j(k["valid"], bool))
    ref, got = _both(orientation_histograms, orientation_histograms_from_levels, buffers, args)
    np.testing.assert_array_equal(got, ref)
    assert np.abs(ref).max() > 0  # the slots do see gradients
    assert not got[0, ~k["valid"]].any()


@pytest.mark.parametrize("seed", [0, 1])
def test_descriptor_from_levels_matches_gradient_buffer(buffers, seed):
    k = _slots(buffers[1], seed)
    args = (_j(k["octave"], jnp.int32), _j(k["layer"], jnp.int32), _j(k["pos"], jnp.float32),
            _j(k["sigma"], jnp.float32), _j(k["angle"], jnp.float32), _j(k["valid"], bool))
    ref, got = _both(descriptor_histograms, descriptor_histograms_from_levels, buffers, args)
    scale = np.abs(ref).max()
    assert scale > 0
    # Interpolating differences and differencing interpolations agree to float rounding.
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * scale)
    assert not got[0, ~k["valid"]].any()


@settings(max_examples=40, deadline=None)
@given(n=st.integers(8, 200), length=st.integers(1, 8),
       starts=st.lists(st.integers(0, 1000), min_size=1, max_size=12))
def test_gather_windows_equals_slices(n, length, starts):
    flat = np.arange(2 * n, dtype=np.float32).reshape(2, n) * 0.5 + 1.0
    s = np.array([v % (n - length + 1) for v in starts] if n >= length else [0] * len(starts))
    if n < length:
        return
    idx = np.stack([s, s[::-1]]).astype(np.int32)  # (2, len)
    got = np.asarray(gather_windows(jnp.asarray(flat), jnp.asarray(idx), length))
    want = np.stack([np.stack([flat[b, i:i + length] for i in idx[b]]) for b in range(2)])
    np.testing.assert_array_equal(got, want)
