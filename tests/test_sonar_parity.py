"""JAX ↔ torch parity for every sonar scan op (fishtrack_jax.sonar vs fishtrack_torch.sonar)."""

import dataclasses
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi

from _optional import torch_module
from fishtrack.core.config import SonarProcessingConfig
from fishtrack_jax import sonar as SJ

pytestmark = pytest.mark.torch
torch = torch_module("torch")
ST = torch_module("fishtrack_torch.sonar")

SHAPE = (3, 90, 100)


@pytest.fixture(scope="module")
def scans():
    rng = np.random.default_rng(7)
    x = 0.3 * rng.random(SHAPE).astype(np.float32)
    yy, xx = np.mgrid[0:SHAPE[1], 0:SHAPE[2]]
    for b in range(SHAPE[0]):
        for _ in range(3):
            cy, cx = rng.uniform(10, SHAPE[1] - 10), rng.uniform(10, SHAPE[2] - 10)
            x[b] += rng.uniform(0.5, 0.8) * np.exp(-((yy - cy) ** 2 / 40 + (xx - cx) ** 2 / 12))
    return np.clip(x, 0, 1).astype(np.float32)


def _t(x):
    return torch.from_numpy(np.ascontiguousarray(x))[:, None]


def _j(x):
    return np.asarray(x)


def test_public_names_match():
    assert SJ.__all__ == ST.__all__
    for name in ("Regions", "Target", "ProcessedScans"):
        assert getattr(SJ, name)._fields == getattr(ST, name)._fields


def test_special_threshold(scans):
    dr = np.array([0.01, 0.02, 0.03], np.float32)
    a = _j(SJ.special_threshold(jnp.asarray(scans), jnp.asarray(dr), far_cut_m=1.5, near_cut_m=0.1, intensity_floor=0.25))
    b = ST.special_threshold(_t(scans), torch.from_numpy(dr), far_cut_m=1.5, near_cut_m=0.1, intensity_floor=0.25)
    np.testing.assert_array_equal(a, b[:, 0].numpy())


@pytest.mark.parametrize("op", ["median3x3", "modified_median3x3"])
def test_medians(scans, op):
    a = _j(getattr(SJ, op)(jnp.asarray(scans)))
    b = getattr(ST, op)(_t(scans))[:, 0].numpy()
    np.testing.assert_array_equal(a, b)
    # and both against scipy (replicated border) for the plain median
    if op == "median3x3":
        np.testing.assert_array_equal(b, np.stack([ndi.median_filter(s, 3, mode="nearest") for s in scans]))


def test_torch_ops_equal_kornia(scans):
    """Our torch median and opening are kornia's, with the borders OpenCV uses."""
    import kornia

    x = _t(scans)
    np.testing.assert_array_equal(ST.median3x3(x).numpy(),
                                  kornia.filters.median_blur(x, (3, 3), border_type="replicate").numpy())
    disk = torch.from_numpy(ST.disk_footprint(3).astype(np.float32))
    np.testing.assert_array_equal(ST.open_disk(x, 3).numpy(),
                                  kornia.morphology.opening(x, disk, border_type="geodesic").numpy())


@pytest.mark.parametrize("binary", [False, True])
def test_open_disk(scans, binary):
    a = _j(SJ.open_disk(jnp.asarray(scans), 3, binary=binary))
    b = ST.open_disk(_t(scans), 3, binary=binary)[:, 0].numpy()
    np.testing.assert_array_equal(a, b)


def test_label_regions(scans):
    rng = np.random.default_rng(3)
    mask = rng.random(SHAPE) < 0.5
    la, na = SJ.label_regions(jnp.asarray(mask))
    lb, nb = ST.label_regions(_t(mask))
    np.testing.assert_array_equal(_j(la), lb[:, 0].numpy())
    np.testing.assert_array_equal(_j(na), nb.numpy())


def test_group_regions(scans):
    # The same call signature as test_sonar_image_ops (one compilation for both).
    weights = (scans * (scans > 0.55)).astype(np.float32)
    ra = SJ.group_regions(jnp.asarray(scans), fraction=0.8, max_regions=8, weights=jnp.asarray(weights))
    rb = ST.group_regions(_t(scans), fraction=0.8, max_regions=8, weights=_t(weights))
    np.testing.assert_array_equal(_j(ra.labels), rb.labels[:, 0].numpy())
    for f in ("label", "area", "bbox", "valid"):
        np.testing.assert_array_equal(_j(getattr(ra, f)), getattr(rb, f).numpy(), err_msg=f)
    for f in ("centroid", "weighted_centroid", "variance", "peak", "strength"):
        np.testing.assert_allclose(_j(getattr(ra, f)), getattr(rb, f).numpy(), rtol=1e-5, atol=1e-4, err_msg=f)


@pytest.mark.parametrize("fraction", [0.8, 0.3])
def test_torch_host_and_propagated_regions_agree(scans, fraction):
    """Issue 16: the torch CPU path (the shared host region statistics) gives the regions of
    its fixed-shape propagation path, and of the JAX propagation path, on the same inputs."""
    weights = (scans * (scans > 0.45)).astype(np.float32)
    kw = dict(fraction=fraction, max_regions=8)
    rh = ST.group_regions(_t(scans), weights=_t(weights), labelling="host", **kw)
    rp = ST.group_regions(_t(scans), weights=_t(weights), labelling="propagate", **kw)
    rj = SJ.group_regions(jnp.asarray(scans), weights=jnp.asarray(weights), labelling="propagate", **kw)
    assert int(rh.valid.sum()) >= 3
    for name in rh._fields:
        a, b, c = getattr(rh, name).numpy(), getattr(rp, name).numpy(), _j(getattr(rj, name))
        if name == "labels":
            a, b = a[:, 0], b[:, 0]
        if a.dtype.kind in "ib":  # labels, numbers, areas, boxes, validity: identical
            np.testing.assert_array_equal(a, b, err_msg=name)
            np.testing.assert_array_equal(a, c, err_msg=name)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-4, err_msg=name)
            np.testing.assert_allclose(a, c, rtol=1e-5, atol=1e-4, err_msg=name)
    with pytest.raises(ValueError, match="method must be 'auto', 'host' or 'propagate'"):
        ST.group_regions(_t(scans), labelling="gpu")


def test_process_and_identify_with_gates(scans):
    B = SHAPE[0]
    cfg = dataclasses.replace(SonarProcessingConfig.thesis(), intensity_floor=0.35)
    dr = np.full(B, 0.02)
    b0 = np.full(B, -0.7)
    stp = np.full(B, 0.0157)
    valid = np.ones(SHAPE, bool)
    valid[1, 80:] = False
    gr = np.array([[1.0, 0.0], [0.5, 1.2], [0.0, 0.0]], np.float32)
    gb = np.array([[0.1, 0.0], [-0.2, 0.3], [0.0, 0.0]], np.float32)
    gv = np.array([[True, False], [True, True], [False, False]])
    pa = SJ.process_scans(scans, valid, dr, b0, stp, cfg, gate_range_m=gr, gate_bearing_rad=gb, gate_valid=gv)
    pb = ST.process_scans(_t(scans), _t(valid), dr, b0, stp, cfg, gate_range_m=torch.from_numpy(gr),
                          gate_bearing_rad=torch.from_numpy(gb), gate_valid=torch.from_numpy(gv))
    np.testing.assert_allclose(_j(pa.filtered), pb.filtered[:, 0].numpy(), atol=1e-6)
    np.testing.assert_allclose(_j(pa.opened), pb.opened[:, 0].numpy(), atol=1e-6)
    ta, tb = pa.target, pb.target
    np.testing.assert_array_equal(_j(ta.valid), tb.valid.numpy())
    np.testing.assert_array_equal(_j(ta.region), tb.region.numpy())
    for f in ("range_m", "bearing_rad", "range_var_m2", "bearing_var_rad2", "row", "strength"):
        np.testing.assert_allclose(_j(getattr(ta, f)), getattr(tb, f).numpy(), rtol=1e-5, atol=1e-6, err_msg=f)
    assert bool(_j(ta.valid).any())


def test_process_scans_gate_errors_match(scans):
    # Both twins reject a partial set of gates and gates of the wrong batch size alike.
    B = SHAPE[0]
    grid = (np.full(B, 0.02), np.full(B, -0.7), np.full(B, 0.0157))
    valid = np.ones(SHAPE, bool)
    g = np.zeros((B, 2), np.float32)
    for mod, x, v in ((SJ, scans, valid), (ST, _t(scans), _t(valid))):
        with pytest.raises(ValueError, match="given together"):
            mod.process_scans(x, v, *grid, gate_range_m=g, gate_bearing_rad=g)
        with pytest.raises(ValueError, match="shaped"):
            mod.process_scans(x, v, *grid, gate_range_m=g[:1], gate_bearing_rad=g[:1],
                              gate_valid=np.zeros((1, 2), bool))
