"""Round 18's faster forms of JAX SIFT steps give the same bits as the forms they replace.

* ``_reflect_pad_minor``: the x pass's reflect-101 padding as slices instead of a ``take``;
* the detector with the switch off (the former form) against the default, on real
  photographs: every field bit for bit but the descriptors, which are equal to float32
  rounding (the programs may fuse differently; see the test).

The extrema search's chunking is checked against numpy in ``test_sift_extrema.py``; the
split over devices as one program per device ("lanes") against one device and against the
``shard_map`` program in ``test_sharding.py``.
"""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data

from fishtrack.core.config import SiftConfig
from fishtrack_jax.sift import _detect, _scale_space


@pytest.mark.parametrize("n", [1, 2, 3, 5, 17, 40])
@pytest.mark.parametrize("r", [0, 1, 4, 12])
def test_reflect_pad_by_slices_equals_take(n, r):
    x = np.random.default_rng(n * 31 + r).random((2, 3, n)).astype(np.float32)
    out = np.asarray(_scale_space._reflect_pad_minor(jnp.asarray(x), r, 5))
    ref = np.concatenate([np.take(x, _scale_space._reflect101_index(n, r), axis=-1),
                          np.zeros((2, 3, 5), np.float32)], axis=-1)
    np.testing.assert_array_equal(out, ref)


# slow: a detector compile at its own shape (≈ 15 s); the padding's own equality above is
# exact for every (n, r), which is what makes the detector's outputs the same
@pytest.mark.slow
def test_detector_with_the_former_padding_gives_the_same_outputs(monkeypatch):
    cfg = SiftConfig.opencv_matched()
    frames = np.stack([cv2.resize(img, (120, 96), interpolation=cv2.INTER_AREA)
                       for img in (skimage.data.camera(), skimage.data.coins())])
    x = jnp.asarray(frames.astype(np.float32) / 255.0)

    def run():
        # A new function object: JAX caches traces by function, and the switches are read
        # while tracing.
        return jax.jit(lambda im: _detect._detect_and_compute.__wrapped__(im, cfg, 256))(x)

    new = run()
    monkeypatch.setattr(_scale_space, "_PAD_BY_SLICES", False)
    old = run()
    assert int(np.asarray(new.valid).sum()) > 40
    for name in new._fields:
        a, b = np.asarray(getattr(new, name)), np.asarray(getattr(old, name))
        if name == "descriptors":
            # Same operations, but the two programs fuse the descriptor's loops differently
            # and XLA CPU contracts multiply-adds per fusion: float32 rounding (at the
            # default optimisation level the 640×480 benchmark frames came out bit-identical;
            # tests run at level 0).
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-6, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)
