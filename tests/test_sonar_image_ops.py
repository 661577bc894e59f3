"""Sonar scan image ops (fishtrack_jax.sonar) against OpenCV and scipy.ndimage (thesis §4.3.2)."""

import cv2
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi
from hypothesis import given, settings
from hypothesis import strategies as st

from _optional import BACKENDS, torch_module
from fishtrack_jax import sonar as S

SHAPE = (3, 90, 100)  # (scans, bearings, bins): small, shared so jit caches hit


@pytest.fixture(scope="module")
def scans():
    rng = np.random.default_rng(42)
    x = rng.random(SHAPE).astype(np.float32)
    # Add blobs so the ops see structure, not just noise.
    yy, xx = np.mgrid[0:SHAPE[1], 0:SHAPE[2]]
    for b in range(SHAPE[0]):
        for _ in range(4):
            cy, cx = rng.uniform(0, SHAPE[1]), rng.uniform(0, SHAPE[2])
            x[b] += 0.8 * np.exp(-((yy - cy) ** 2 / 30 + (xx - cx) ** 2 / 8))
    return np.clip(x, 0, 1).astype(np.float32)


def test_disk_footprint_is_skimage_disk():
    from skimage.morphology import disk

    for r in (1, 2, 3, 5):
        np.testing.assert_array_equal(S.disk_footprint(r), disk(r).astype(bool))


def test_median_matches_opencv_and_scipy(scans):
    out = np.asarray(S.median3x3(jnp.asarray(scans)))
    ref_cv = np.stack([cv2.medianBlur(s, 3) for s in scans])
    ref_nd = np.stack([ndi.median_filter(s, size=3, mode="nearest") for s in scans])
    np.testing.assert_array_equal(out, ref_cv)
    np.testing.assert_array_equal(out, ref_nd)


def test_modified_median_is_max_of_pixel_and_median(scans):
    out = np.asarray(S.modified_median3x3(jnp.asarray(scans)))
    ref = np.maximum(scans, np.stack([ndi.median_filter(s, size=3, mode="nearest") for s in scans]))
    np.testing.assert_array_equal(out, ref)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_modified_median_properties(seed):
    """Eq. 4.4's modified filter: never lowers a pixel (peaks kept), fills one-pixel valleys."""
    rng = np.random.default_rng(seed)
    x = rng.random((1, 12, 14)).astype(np.float32)
    r, c = rng.integers(1, 11), rng.integers(1, 13)
    x[0, r, c] = 0.0  # a dropout (valley) inside
    out = np.asarray(S.modified_median3x3(jnp.asarray(x)))
    assert np.all(out >= x)
    med = ndi.median_filter(x[0], size=3, mode="nearest")
    assert out[0, r, c] == med[r, c] > 0
    peaks = x[0] >= med
    np.testing.assert_array_equal(out[0][peaks], x[0][peaks])


def test_opening_matches_opencv_and_scipy(scans):
    out = np.asarray(S.open_disk(jnp.asarray(scans), 3))
    fp = S.disk_footprint(3)
    ref_cv = np.stack([cv2.morphologyEx(s, cv2.MORPH_OPEN, fp.astype(np.uint8)) for s in scans])
    ref_nd = np.stack([ndi.grey_opening(s, footprint=fp, mode="nearest") for s in scans])
    np.testing.assert_array_equal(out, ref_cv)
    np.testing.assert_array_equal(out, ref_nd)


@pytest.mark.parametrize("backend", BACKENDS)
def test_opening_matches_opencv_ellipse_kernel_for_its_footprint(scans, backend):
    """Our opening (each backend) equals OpenCV's ``morphologyEx`` given our r = 3 disk, and
    differs from OpenCV's MORPH_ELLIPSE 7×7, a different (wider) footprint: the footprint, not
    the border handling, is what separates the two."""
    if backend == "jax":
        out = np.asarray(S.open_disk(jnp.asarray(scans), 3))
    else:
        ST = torch_module("fishtrack_torch.sonar")
        torch = torch_module("torch")
        out = ST.open_disk(torch.from_numpy(scans)[:, None], 3)[:, 0].numpy()
    disk = S.disk_footprint(3).astype(np.uint8)
    ref_disk = np.stack([cv2.morphologyEx(s, cv2.MORPH_OPEN, disk) for s in scans])
    np.testing.assert_array_equal(out, ref_disk)
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    assert not np.array_equal(ell.astype(bool), S.disk_footprint(3))
    ref_ell = np.stack([cv2.morphologyEx(s, cv2.MORPH_OPEN, ell) for s in scans])
    assert not np.array_equal(out, ref_ell)


def test_binary_opening_matches_scipy(scans):
    x = (scans > 0.6).astype(np.float32)
    out = np.asarray(S.open_disk(jnp.asarray(scans * (scans > 0.6)), 3, binary=True))
    fp = S.disk_footprint(3)
    # scipy's binary_opening treats outside pixels as background for the erosion
    # (border_value=0); ours ignores them (eq. 4.6 over D_f), like OpenCV's default.
    ref = np.stack([cv2.morphologyEx(s, cv2.MORPH_OPEN, fp.astype(np.uint8)) for s in x])
    np.testing.assert_array_equal(out, ref)


def test_special_threshold_eq_4_3(scans):
    dr = np.array([0.02, 0.025, 0.05], np.float32)
    out = np.asarray(S.special_threshold(jnp.asarray(scans), jnp.asarray(dr), far_cut_m=2.0,
                                         near_cut_m=0.1, intensity_floor=0.3))
    rng = (np.arange(SHAPE[2]) + 0.5)[None, :] * dr[:, None]
    keep = ((rng <= 2.0) & (rng >= 0.1))[:, None, :] & (scans >= 0.3)
    np.testing.assert_array_equal(out, np.where(keep, scans, 0))


@pytest.mark.parametrize("density", [0.3, 0.55, 0.7])
def test_labels_match_scipy_8_connectivity(density):
    rng = np.random.default_rng(int(density * 100))
    mask = rng.random(SHAPE) < density
    labels, n = S.label_regions(jnp.asarray(mask))
    for b in range(SHAPE[0]):
        ref, nref = ndi.label(mask[b], structure=np.ones((3, 3)))
        assert int(n[b]) == nref
        np.testing.assert_array_equal(np.asarray(labels[b]), ref)


def test_labels_of_a_long_snake_converge():
    """A one-pixel-wide serpentine: the longest possible geodesic, one component."""
    m = np.zeros((1, 21, 30), bool)
    m[0, ::2, :] = True
    for r in range(1, 21, 2):
        m[0, r, 29 if (r // 2) % 2 == 0 else 0] = True
    labels, n = S.label_regions(jnp.asarray(m))
    assert int(n[0]) == 1
    np.testing.assert_array_equal(np.asarray(labels[0]), m[0].astype(np.int32))


def test_group_regions_stats_match_scipy(scans):
    weights = (scans * (scans > 0.55)).astype(np.float32)
    regs = S.group_regions(jnp.asarray(scans), fraction=0.8, max_regions=8, weights=jnp.asarray(weights))
    for b in range(SHAPE[0]):
        img = scans[b]
        mask = img >= 0.8 * img.max()
        ref, n = ndi.label(mask, structure=np.ones((3, 3)))
        np.testing.assert_array_equal(np.asarray(regs.labels[b]), ref)
        idx = np.arange(1, n + 1)
        areas = ndi.sum_labels(np.ones_like(img), ref, idx)
        order = np.argsort(-areas, kind="stable")[:8]
        k = min(8, n)
        np.testing.assert_array_equal(np.asarray(regs.area[b][:k]), areas[order][:k])
        np.testing.assert_array_equal(np.asarray(regs.label[b][:k]), idx[order][:k])
        cents = np.array(ndi.center_of_mass(np.ones_like(img), ref, idx[order][:k]))
        np.testing.assert_allclose(np.asarray(regs.centroid[b][:k]), cents, atol=1e-3)
        # Weighted centroid: of the weights over the region's support (the 8-connected
        # weights > 0 component holding the region).
        sup, _ = ndi.label(weights[b] > 0, structure=np.ones((3, 3)))
        for j, lab in enumerate(idx[order][:k]):
            s_lab = sup[ref == lab][0]
            assert np.all(sup[ref == lab] == s_lab)
            wc = ndi.center_of_mass(weights[b], sup, s_lab)
            np.testing.assert_allclose(np.asarray(regs.weighted_centroid[b, j]), wc, atol=1e-3)
            np.testing.assert_allclose(float(regs.strength[b, j]), weights[b][ref == lab].sum(), rtol=1e-5)
        peaks = ndi.maximum(img, ref, idx[order][:k])
        np.testing.assert_allclose(np.asarray(regs.peak[b][:k]), peaks, rtol=1e-6)
        for j, lab in enumerate(idx[order][:k]):
            rr, cc = np.nonzero(ref == lab)
            np.testing.assert_array_equal(np.asarray(regs.bbox[b, j]), [rr.min(), cc.min(), rr.max(), cc.max()])
            np.testing.assert_allclose(np.asarray(regs.variance[b, j]), [rr.var(), cc.var()], atol=1e-2)
        assert bool(np.all(np.asarray(regs.valid[b]) == (np.arange(8) < k)))


def test_group_regions_empty_scan_has_no_regions():
    z = jnp.zeros(SHAPE, jnp.float32)
    regs = S.group_regions(z, fraction=0.8, max_regions=8, weights=z)
    assert not bool(np.any(np.asarray(regs.valid)))


def test_bad_rank_raises():
    with pytest.raises(ValueError, match="N_bearing"):
        S.median3x3(jnp.zeros((20, 30)))
    with pytest.raises(ValueError, match="valid"):
        S.process_scans(np.zeros((1, 8, 9)), np.zeros((1, 8, 8), bool), [0.01], [0.0], [0.01])


def test_changing_thresholds_does_not_recompile():
    """Thresholds are traced (STYLE §10/§11): a new T3 or gate tolerance reuses the compilation."""
    from fishtrack.core.config import SonarProcessingConfig

    rng = np.random.default_rng(1)
    x = rng.random(SHAPE).astype(np.float32)
    valid = np.ones(SHAPE, bool)
    grid = (np.full(3, 0.02), np.full(3, -0.7), np.full(3, 0.0157))
    # Two gates per scan, as in test_sonar_parity (the same shapes: one compilation for both).
    gates = dict(gate_range_m=np.ones((3, 2), np.float32), gate_bearing_rad=np.zeros((3, 2), np.float32),
                 gate_valid=np.array([[True, False]] * 3))
    S.process_scans(x, valid, *grid, SonarProcessingConfig(intensity_floor=0.3), **gates)
    # on a CPU the chain is the two programs around the host labelling, else the one program
    programs = (S._process_jit, S._before_labels_jit, S._after_labels_jit)
    n = [p._cache_size() for p in programs]
    assert sum(n) > 0
    for cfg in (SonarProcessingConfig(intensity_floor=0.5, far_cut_m=1.5),
                SonarProcessingConfig(echo_range_tol_m=0.02, gate_radius_m=1.0, gate_max_age_s=1.0)):
        S.process_scans(x, valid, *grid, cfg, **gates)
    assert [p._cache_size() for p in programs] == n
    # ... while a shape setting is part of the key.
    assert S._static_config(SonarProcessingConfig(opening_radius_px=4)) != S._static_config(SonarProcessingConfig())


def test_host_labelling_in_two_programs_equals_the_one_program_chain(scans):
    """On a CPU ``process_scans`` runs two jit programs around the host labelling (so that
    JAX's persistent cache can store them; a program with a ``pure_callback`` is never
    stored): every output equals the one-program chain's, whose labelling is the same host
    function called back from inside the program."""
    import jax

    from fishtrack.core.config import SonarProcessingConfig

    cfg = SonarProcessingConfig(intensity_floor=0.3)
    static = S._static_config(cfg)
    assert S._use_host(static.labelling)  # the path under test is the one a CPU takes
    valid = np.ones(SHAPE, bool)
    valid[1, :, 80:] = False
    grid = [jnp.asarray(v, jnp.float32) for v in (np.full(3, 0.02), np.full(3, -0.7), np.full(3, 0.0157))]
    gates = [jnp.ones((3, 2), jnp.float32), jnp.zeros((3, 2), jnp.float32),
             jnp.asarray(np.array([[True, False]] * 3))]
    floats = {f: jnp.float32(getattr(cfg, f)) for f in S._TRACED_FIELDS if f != "far_cut_m"}
    floats["far_cut_m"] = jnp.float32(cfg.effective_far_cut_m())
    one = S._process_jit(jnp.asarray(scans), jnp.asarray(valid), *grid, *gates, floats, config=static)
    two = S.process_scans(scans, valid, *grid, cfg, gate_range_m=gates[0], gate_bearing_rad=gates[1],
                          gate_valid=gates[2])
    leaves_one, tree_one = jax.tree_util.tree_flatten(one)
    leaves_two, tree_two = jax.tree_util.tree_flatten(two)
    assert tree_one == tree_two
    assert np.asarray(two.regions.valid).any()  # regions were found, so the comparison bites
    for a, b in zip(leaves_one, leaves_two):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
