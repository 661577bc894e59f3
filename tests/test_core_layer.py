"""fishtrack.core: one definition of each result type, and the static plans both backends use.

References: the backends' public names must be the core's objects (identity, not equal
copies); the plans are checked against independent computations (an exact quadratic for the
central differences, scikit-image's disk, numpy concatenation offsets)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import skimage.morphology

from fishtrack.core import plans, types

from _optional import HAS_TORCH as HAVE_TORCH  # the suite's one torch-skip policy

#: (module in each backend, name) for every shared result type
SHARED = [("sift", "Keypoints"), ("sift._extrema", "Candidates"), ("sift._refine", "Refined"),
          ("matching", "Matches"), ("hough", "HoughCluster"), ("affine", "AffineFit"),
          ("gabor", "GaborParams"), ("canny", "CannyResult"), ("lines", "Line"),
          ("projection", "ProjectionResult"), ("features", "FishObservation"),
          ("features", "FeatureMaps")]
BACKEND_PKGS = ["fishtrack_jax"] + (["fishtrack_torch"] if HAVE_TORCH else [])


@pytest.mark.parametrize("pkg", BACKEND_PKGS)
@pytest.mark.parametrize("module,name", SHARED)
def test_backend_types_are_the_core_types(pkg, module, name):
    assert getattr(importlib.import_module(f"{pkg}.{module}"), name) is getattr(types, name)


@pytest.mark.parametrize("pkg", BACKEND_PKGS)
def test_flat_layout_is_shared(pkg):
    assert importlib.import_module(f"{pkg}.sift._flat").FlatLayout is plans.FlatLayout


def test_numpy_keypoints_are_the_core_keypoints():
    from fishtrack.keypoints import SiftKeypoints

    assert SiftKeypoints is types.Keypoints


def test_cube_derivatives_are_exact_on_a_quadratic():
    rng = np.random.default_rng(3)
    h = rng.standard_normal((3, 3))
    h = h + h.T  # Hessian in (x, y, s)
    g = rng.standard_normal(3)
    c0 = 0.7
    cube = np.empty(27)
    for dl in (-1, 0, 1):
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                u = np.array([dc, dr, dl], float)  # x = column, y = row, s = layer
                cube[(dl + 1) * 9 + (dr + 1) * 3 + (dc + 1)] = c0 + g @ u + 0.5 * u @ h @ u
    c, grad, hess = plans.cube_derivatives(cube)
    assert c == pytest.approx(c0)
    np.testing.assert_allclose(grad, g, atol=1e-12)
    dxx, dyy, dss, dxy, dxs, dys = hess
    np.testing.assert_allclose([dxx, dyy, dss, dxy, dxs, dys],
                               [h[0, 0], h[1, 1], h[2, 2], h[0, 1], h[0, 2], h[1, 2]], atol=1e-12)


@pytest.mark.parametrize("radius", [0, 1, 3, 5])
def test_disk_footprint_is_skimage_disk(radius):
    np.testing.assert_array_equal(plans.disk_footprint(radius),
                                  skimage.morphology.disk(radius).astype(bool))


def test_flat_layout_offsets_match_concatenation():
    shapes = [(5, 12, 16), (5, 6, 8), (5, 3, 4)]
    stacks = [np.arange(np.prod(s)).reshape(s) + 1000 * o for o, s in enumerate(shapes)]
    flat = np.concatenate([s.ravel() for s in stacks])
    lay = plans.flat_layout(shapes)
    for o, (l, h, w) in enumerate(shapes):
        idx = lay.base[o] + (2 * lay.heights[o] + 1) * lay.widths[o] + 3
        assert flat[idx] == stacks[o][2, 1, 3]
