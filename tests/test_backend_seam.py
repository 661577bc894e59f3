"""The backend seam (fishtrack.backends): registry, protocol coverage, and JAX ↔ torch parity
of every protocol method on the same numpy input.

Each method is checked two ways: against the wrapped op called directly (the seam only moves
arrays and layouts, so the values are identical), and JAX against torch (the twins agree up
to float32 rounding, with the tolerances of the per-op parity tests).
"""

from __future__ import annotations

import dataclasses
import inspect
import math

import cv2
import numpy as np
import pytest
import skimage.data

from fishtrack.backends import BACKENDS, get
from fishtrack.backends.protocol import Backend
from fishtrack.core import types as T
from fishtrack.core.config.features import FeatureConfig
from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.config.sonar import SonarProcessingConfig
from test_features import CASES, make_fish

from _optional import HAS_TORCH as HAVE_TORCH  # the suite's one torch-skip policy

needs_torch = pytest.mark.torch

SIFT_CFG = SiftConfig.opencv_matched()
#: (B, G) = (2, 2) sonar gates: range, bearing, valid
GATES = (np.array([[1.0, 0.0], [0.5, 1.2]], np.float32),
         np.array([[0.1, 0.0], [-0.2, 0.3]], np.float32),
         np.array([[True, False], [True, True]]))

PROTOCOL_METHODS = sorted(n for n, v in vars(Backend).items()
                          if callable(v) and not n.startswith("_"))


def _assert_tuple_equal(a, b, *, atol=0.0, rtol=0.0, exact=()):
    """Field-wise comparison of two NamedTuples of numpy arrays of the same core type."""
    assert type(a) is type(b), (type(a), type(b))
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, tuple):
            _assert_tuple_equal(x, y, atol=atol, rtol=rtol, exact=exact)
            continue
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape, (name, x.shape, y.shape)
        if x.dtype == bool or np.issubdtype(x.dtype, np.integer) or name in exact:
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, atol=atol, rtol=rtol, err_msg=name)


def _numpy_only(tree):
    for v in tree:
        if isinstance(v, tuple):
            _numpy_only(v)
        else:
            assert isinstance(v, np.ndarray), type(v)


# --- registry and protocol -------------------------------------------------------------------

def test_registry_names_and_unknown_backend():
    assert BACKENDS == ("jax", "torch")
    with pytest.raises(ValueError, match=r"unknown backend 'numpy'.*'jax', 'torch'"):
        get("numpy")
    assert get("jax").name == "jax"
    assert get("jax") is get("jax")  # the shared default object


def test_protocol_lists_every_op_the_application_needs():
    assert PROTOCOL_METHODS == sorted([
        "accelerators", "compute_descriptors", "detect_and_compute", "extract_features", "feature_lanes", "feature_maps",
        "fit_affine", "fit_gabor", "gabor_bank", "gabor_response", "hough_clusters",
        "identify_target", "match_descriptors", "pose_candidates", "preprocess", "process_scans",
        "submit_features", "surrogate_loss"])


@pytest.mark.parametrize("name", [pytest.param("jax"),
                                  pytest.param("torch", marks=needs_torch)])
def test_backend_implements_the_protocol_with_its_signatures(name):
    b = get(name)
    assert isinstance(b, Backend)
    for method in PROTOCOL_METHODS:
        want = inspect.signature(getattr(Backend, method))
        have = inspect.signature(getattr(type(b), method))
        assert list(have.parameters) == list(want.parameters), method
        for p, q in zip(have.parameters.values(), want.parameters.values()):
            assert (p.kind, p.default) == (q.kind, q.default), (method, p.name)


@needs_torch
def test_torch_device_option():
    b = get("torch", device="cpu")
    assert b is not get("torch") and str(b.device) == "cpu"


# --- inputs ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fish_frames():
    return np.stack([make_fish(**c)[0] for c in CASES[:2]]).astype(np.float32)


@pytest.fixture(scope="module")
def sift_images():
    img = cv2.resize(skimage.data.camera(), (96, 96), interpolation=cv2.INTER_AREA)
    img = img.astype(np.float32) / 255.0
    return np.stack([img, img[:, ::-1].copy()])


@pytest.fixture(scope="module")
def scans():
    rng = np.random.default_rng(7)
    shape = (2, 60, 80)
    x = 0.3 * rng.random(shape).astype(np.float32)
    yy, xx = np.mgrid[0:shape[1], 0:shape[2]]
    for b in range(shape[0]):
        for _ in range(3):
            cy, cx = rng.uniform(10, shape[1] - 10), rng.uniform(10, shape[2] - 10)
            x[b] += rng.uniform(0.5, 0.8) * np.exp(-((yy - cy) ** 2 / 40 + (xx - cx) ** 2 / 12))
    valid = np.ones(shape, bool)
    valid[1, 50:] = False
    grid = (np.full(2, 0.02, np.float32), np.full(2, -0.7, np.float32),
            np.full(2, 0.0157, np.float32))
    return np.clip(x, 0, 1).astype(np.float32), valid, grid


def _pose_problem(seed=0, n=40, n_out=10):
    """Model keypoints and a frame holding them under a known similarity, plus clutter."""
    rng = np.random.default_rng(seed)
    m_xy = rng.uniform(10, 90, (n, 2)).astype(np.float32)
    m_scale = rng.uniform(1.5, 4.0, n).astype(np.float32)
    m_angle = rng.uniform(0, 2 * math.pi, n).astype(np.float32)
    desc = rng.standard_normal((n, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    s, th, t = 1.2, 0.3, np.array([20.0, -5.0])
    a = s * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    f_xy = (m_xy @ a.T + t).astype(np.float32)
    f_xy[:n_out] = rng.uniform(0, 120, (n_out, 2))  # outliers: right descriptor, wrong place
    frame_desc = desc + 0.02 * rng.standard_normal(desc.shape).astype(np.float32)
    frame_desc /= np.linalg.norm(frame_desc, axis=1, keepdims=True)
    perm = rng.permutation(n)
    model = T.Keypoints(m_xy, m_scale, m_angle, np.ones(n, np.float32), np.zeros(n, np.int32),
                        np.ones(n, np.int32), desc, np.ones(n, bool))
    frame = T.Keypoints(f_xy[perm], (m_scale * s)[perm].astype(np.float32),
                        np.mod(m_angle + th, 2 * math.pi)[perm].astype(np.float32),
                        np.ones(n, np.float32), np.zeros(n, np.int32), np.ones(n, np.int32),
                        frame_desc[perm], np.ones(n, bool))
    return model, frame, np.float32([50, 50]), 80.0


@dataclasses.dataclass(frozen=True)
class _Settings:  # the PoseSettings fields, at RecognitionConfig's thesis values
    ratio: float = 0.8
    mutual: bool = False
    orientation_bins: int = 12
    scale_bin_octaves: float = 1.0
    location_bin_fraction: float = 0.25
    min_votes: int = 3
    max_iter: int = 10
    min_inliers: int = 4
    max_clusters: int = 3


# --- JAX seam == the JAX ops called directly ------------------------------------------------

def test_jax_seam_equals_direct_ops(fish_frames, sift_images, scans):
    import jax.numpy as jnp

    from fishtrack_jax import features, matching, sonar
    from fishtrack_jax.sift import detect_and_compute

    b = get("jax")
    cfg = FeatureConfig.tuned()
    obs = b.extract_features(fish_frames, cfg)
    _numpy_only(obs)
    assert isinstance(obs, T.FishObservation)
    _assert_tuple_equal(obs, T.FishObservation(*(np.asarray(a) for a in
                                                 features.extract_features(fish_frames, cfg))))
    # the same settings as the parity test below (one compilation serves both)
    kp = b.detect_and_compute(sift_images, SIFT_CFG, max_keypoints=256)
    _numpy_only(kp)
    direct = detect_and_compute(jnp.asarray(sift_images), SIFT_CFG, max_keypoints=256)
    _assert_tuple_equal(kp, T.Keypoints(*(np.asarray(a) for a in direct)))
    m = b.match_descriptors(kp.descriptors[0], kp.valid[0], kp.descriptors[1], kp.valid[1], 0.8)
    md = matching.match_descriptors(kp.descriptors[0], kp.valid[0], kp.descriptors[1],
                                    kp.valid[1], 0.8)
    _assert_tuple_equal(m, T.Matches(*(np.asarray(a) for a in md)))
    polar, valid, grid = scans
    cfg_s = SonarProcessingConfig(intensity_floor=0.35)
    gates = dict(zip(("gate_range_m", "gate_bearing_rad", "gate_valid"), GATES))
    ps = b.process_scans(polar, valid, *grid, cfg_s, **gates)
    pd = sonar.process_scans(polar, valid, *grid, cfg_s, **gates)
    assert isinstance(ps.target, T.Target) and isinstance(ps.regions, T.Regions)
    _assert_tuple_equal(ps.regions, T.Regions(*(np.asarray(a) for a in pd.regions)))
    _assert_tuple_equal(ps.target, T.Target(*(np.asarray(a) for a in pd.target)))
    np.testing.assert_array_equal(ps.opened, np.asarray(pd.opened))


# --- JAX ↔ torch on the same numpy input -----------------------------------------------------

@pytest.fixture(scope="module")
def jt():
    if not HAVE_TORCH:
        pytest.skip("torch (the optional extra) is not installed")
    return get("jax"), get("torch")


@needs_torch
def test_extract_features_parity_gray_and_rgb(jt, fish_frames):
    j, t = jt
    cfg = FeatureConfig.tuned()
    rgb = np.repeat(np.round(fish_frames * 255).astype(np.uint8)[..., None], 3, axis=-1)
    for images in (fish_frames, rgb):
        a, b = j.extract_features(images, cfg), t.extract_features(images, cfg)
        _numpy_only(b)
        for name in ("valid", "tail_valid", "body_valid", "roi"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.valid.any()
        for name in ("position_xy", "tail_line", "body_line", "tail_length_px", "body_width_px"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-2, err_msg=name)


@needs_torch
def test_feature_maps_parity(jt, fish_frames):
    j, t = jt
    cfg = FeatureConfig.tuned()
    (oa, ma), (ob, mb) = j.feature_maps(fish_frames, cfg), t.feature_maps(fish_frames, cfg)
    assert ma.binary.shape == mb.binary.shape == fish_frames.shape
    assert mb.projection.tail_mask.shape == fish_frames.shape
    assert (ma.binary != mb.binary).mean() <= 1e-3
    np.testing.assert_array_equal(ma.projection.tail_rows, mb.projection.tail_rows)


@needs_torch
def test_preprocess_and_gabor_response_parity(jt, fish_frames):
    j, t = jt
    cfg = FeatureConfig.tuned()
    ea, sa = j.preprocess(fish_frames, cfg.preprocess)
    eb, sb = t.preprocess(fish_frames, cfg.preprocess)
    assert ea.shape == eb.shape == fish_frames.shape
    # one 256-level quantisation step at a float boundary (see test_features_parity)
    assert (np.abs(ea - eb) > 1.01 / 255).mean() <= 1e-3
    np.testing.assert_allclose(sa, sb, atol=1e-5)
    na, pa = j.gabor_response(ea, cfg.gabor)
    nb, pb = t.gabor_response(ea, cfg.gabor)  # the same enhanced input for both
    assert na.shape == nb.shape == fish_frames.shape
    np.testing.assert_allclose(na, nb, atol=1e-4)
    np.testing.assert_allclose(pa, pb, rtol=1e-4)
    # The bank the response correlates with: the same kernels from both backends, and the
    # response is cv2.filter2D's correlation with them (max over the bank, min-max normalised).
    ka, kb = j.gabor_bank(cfg.gabor), t.gabor_bank(cfg.gabor)
    assert ka.shape == (cfg.gabor.bank_size, cfg.gabor.ksize, cfg.gabor.ksize)
    np.testing.assert_allclose(ka, kb, atol=1e-6)
    import cv2

    x = 1.0 - ea if cfg.gabor.polarity < 0 else ea
    ref = np.stack([np.max([cv2.filter2D(f, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT_101) for k in ka], 0)
                    for f in x.astype(np.float32)])
    lo, hi = ref.min((1, 2), keepdims=True), ref.max((1, 2), keepdims=True)
    np.testing.assert_allclose(na, (ref - lo) / (hi - lo), atol=2e-4)


@needs_torch
def test_accelerators_lists_no_cpu(jt):
    for b in jt:
        for a in b.accelerators():
            assert a["platform"] != "cpu" and {"library", "platform", "name", "memory_bytes"} <= set(a)


@needs_torch
def test_detect_and_compute_and_descriptors_parity(jt, sift_images):
    j, t = jt
    cfg = SIFT_CFG
    ka = j.detect_and_compute(sift_images, cfg, max_keypoints=256)
    kb = t.detect_and_compute(sift_images, cfg, max_keypoints=256)
    assert ka.xy.shape == kb.xy.shape == (2, 256, 2)
    assert kb.octave.dtype == np.int32
    for i in range(2):
        na, nb = int(ka.valid[i].sum()), int(kb.valid[i].sum())
        assert na > 20 and abs(na - nb) <= max(2, na // 50)
        xa, xb = ka.xy[i][ka.valid[i]], kb.xy[i][kb.valid[i]]
        d = np.linalg.norm(xb[:, None] - xa[None], axis=-1).min(axis=1)
        assert (d <= 1e-3).mean() >= 0.97
    # descriptors of the same (JAX) keypoints
    da = j.compute_descriptors(sift_images, ka, cfg)
    db = t.compute_descriptors(sift_images, ka, cfg)
    v = ka.valid
    assert np.sum(da[v] * db[v], axis=-1).min() >= 0.999


@needs_torch
def test_matching_hough_affine_and_pose_parity(jt):
    j, t = jt
    model, frame, centre, size = _pose_problem()
    s = _Settings()
    ma = j.match_descriptors(model.descriptors, model.valid, frame.descriptors, frame.valid, s.ratio)
    mb = t.match_descriptors(model.descriptors, model.valid, frame.descriptors, frame.valid, s.ratio)
    _assert_tuple_equal(ma, mb, atol=1e-5)
    assert ma.valid.sum() >= 35
    idx = np.clip(ma.index, 0, None)
    args = (model.xy, model.scale, model.angle, frame.xy[idx], frame.scale[idx],
            frame.angle[idx], ma.valid, centre, size)
    kw = dict(n_clusters=3, orientation_bins=12, scale_bin_octaves=1.0,
              location_bin_fraction=0.25, min_votes=3)
    ha, hb = j.hough_clusters(*args, **kw), t.hough_clusters(*args, **kw)
    _assert_tuple_equal(ha, hb)
    assert ha.ok[0]
    fa = j.fit_affine(model.xy, frame.xy[idx], ha.members[0], ma.valid, 3.0)
    fb = t.fit_affine(model.xy, frame.xy[idx], ha.members[0], ma.valid, 3.0)
    _assert_tuple_equal(fa, fb, atol=1e-3, rtol=1e-4)
    assert fa.ok and fa.n_inliers >= 28
    pa = j.pose_candidates(model, frame, centre, size, 3.0, s)
    pb = t.pose_candidates(model, frame, centre, size, 3.0, s)
    assert isinstance(pa, T.PoseCandidates) and pa.matrix.dtype == np.float64
    _assert_tuple_equal(pa, pb, atol=1e-3, rtol=1e-4)
    # the pose step is the three ops in a row
    np.testing.assert_array_equal(pa.members, ha.members)
    np.testing.assert_allclose(pa.matrix[0], fa.matrix, atol=1e-4)


@needs_torch
def test_process_scans_and_identify_target_parity(jt, scans):
    j, t = jt
    polar, valid, grid = scans
    cfg = SonarProcessingConfig(intensity_floor=0.35)
    gr, gb, gv = GATES
    pa = j.process_scans(polar, valid, *grid, cfg, gate_range_m=gr, gate_bearing_rad=gb,
                         gate_valid=gv)
    pb = t.process_scans(polar, valid, *grid, cfg, gate_range_m=gr, gate_bearing_rad=gb,
                         gate_valid=gv)
    _numpy_only(pb)
    assert pa.filtered.shape == pb.filtered.shape == polar.shape
    assert pb.regions.labels.shape == polar.shape
    np.testing.assert_allclose(pa.filtered, pb.filtered, atol=1e-6)
    np.testing.assert_allclose(pa.opened, pb.opened, atol=1e-6)
    _assert_tuple_equal(pa.regions, pb.regions, rtol=1e-5, atol=1e-4)
    _assert_tuple_equal(pa.target, pb.target, rtol=1e-5, atol=1e-6)
    assert pa.target.valid.any()
    # stage 2 on stage 1's regions, with per-gate radii: the same in both
    radius = np.full((2, 2), 0.5, np.float32)
    ta = j.identify_target(pa.regions, *grid, gr, gb, gv, cfg, gate_radius_m=radius)
    tb = t.identify_target(pa.regions, *grid, gr, gb, gv, cfg, gate_radius_m=radius)
    _assert_tuple_equal(ta, tb, rtol=1e-5, atol=1e-6)
    # and without gates, the config's radius: the same target as the whole chain's
    ta0 = j.identify_target(pa.regions, *grid, config=cfg)
    pc = j.process_scans(polar, valid, *grid, cfg)
    _assert_tuple_equal(ta0, pc.target, rtol=1e-6, atol=1e-7)
