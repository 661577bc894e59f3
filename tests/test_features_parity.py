"""JAX ↔ torch parity of the whole feature path and its stages on fish images with truth.

Both backends run the same algorithm with the same settings; on the same frames they give the
same masks and the same measurements up to float32 rounding.
"""

import math

import numpy as np
import pytest

from _optional import torch_module
from fishtrack.core.config.features import FeatureConfig
from fishtrack_jax import features as fj
from test_features import CASES, make_fish

pytestmark = pytest.mark.torch
torch = torch_module("torch")
ft = torch_module("fishtrack_torch.features")


@pytest.fixture(scope="module")
def batch():
    imgs = [make_fish(**c)[0] for c in CASES]
    imgs[5] = np.zeros_like(imgs[5])  # a black frame among them
    return np.stack(imgs)


@pytest.mark.parametrize("cfg", [FeatureConfig.tuned(), FeatureConfig.thesis()],
                         ids=["tuned", "thesis"])
def test_features_parity(batch, cfg):
    oj, mj = fj.feature_maps(batch, cfg)
    ot, mt = ft.feature_maps(torch.tensor(batch[:, None]), cfg)
    for name in ("enhanced", "response", "binary", "edges"):
        a = np.asarray(getattr(mj, name), np.float64)
        b = getattr(mt, name)[:, 0].numpy().astype(np.float64)
        tol = {"enhanced": 1.01 / 255, "response": 1e-4}.get(name, 0.0)
        diff = np.abs(a - b) > tol
        # 256-level quantisation at a float boundary (XLA fuses x·255 + 0.5 into one FMA,
        # torch rounds twice) may move a rare pixel by one level; the Gabor filter spreads
        # such a pixel over its 31×31 footprint, so the response differs (by < 1e-3) in a
        # few per mille of pixels; the thresholded maps almost never.
        bound = {"enhanced": 1e-3, "response": 2e-2}.get(name, 1e-3)
        assert diff.mean() <= bound, (name, diff.mean(axis=(1, 2)))
        if name == "response":
            assert np.abs(a - b).max() < 1e-2
    for name in mj.projection._fields:
        a = np.asarray(getattr(mj.projection, name))
        b = getattr(mt.projection, name).numpy()
        b = b[:, 0] if b.ndim == 4 else b
        if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_allclose(a, b, atol=1e-3, err_msg=name)
    np.testing.assert_array_equal(np.asarray(oj.valid), ot.valid.numpy())
    for name in ("tail_valid", "body_valid", "roi"):
        np.testing.assert_array_equal(np.asarray(getattr(oj, name)), getattr(ot, name).numpy())
    for name in ("position_xy", "tail_line", "body_line", "intersection_xy", "tail_length_px",
                 "tail_span_px", "body_width_px"):
        np.testing.assert_allclose(np.asarray(getattr(oj, name)), getattr(ot, name).numpy(),
                                   atol=1e-2, err_msg=name)
    d = np.asarray(oj.orientation_rad) - ot.orientation_rad.numpy()
    d = (d + math.pi) % (2 * math.pi) - math.pi  # ±π are the same direction
    assert np.abs(d).max() < 1e-3
    # the detection confidence's inputs: pixel counts exact, mean responses to float32
    ej, et = np.asarray(oj.evidence), ot.evidence.numpy()
    np.testing.assert_array_equal(ej[:, :2], et[:, :2], err_msg="evidence counts")
    np.testing.assert_allclose(ej[:, 2:], et[:, 2:], atol=1e-3, err_msg="evidence means")


def test_torch_bad_input():
    with pytest.raises(ValueError, match="expected gray"):
        ft.extract_features(torch.zeros(1, 32, 32))
    with pytest.raises(TypeError, match="dtype"):
        ft.extract_features(torch.zeros(1, 1, 32, 32, dtype=torch.int32))
    obs = ft.extract_features(torch.full((2, 1, 32, 32), float("nan")))
    assert not obs.valid.any()
