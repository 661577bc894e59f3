"""Hough pose clustering (thesis §3.4) and affine verification, JAX and torch twins.

Synthetic matches with an exactly known similarity / affine plus random outliers; a
plain-Python dictionary vote count as reference for the vectorised counting.
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np
import pytest

from fishtrack_jax import affine as aj
from fishtrack_jax import hough as hj
from _optional import torch_module

torch = torch_module("torch")
at = torch_module("fishtrack_torch.affine")
ht = torch_module("fishtrack_torch.hough")

M = 64  # fixed match capacity: one jit compilation for all cases


def _similarity(theta, s, t):
    c, si = math.cos(theta), math.sin(theta)
    return np.array([[s * c, -s * si, t[0]], [s * si, s * c, t[1]]])


def make_matches(rng, matrix, n_true=20, n_out=30, noise=0.0, angle_shift=None, scale_ratio=None):
    """Model keypoints in a 60 x 40 box at (100, 80), mapped by ``matrix``; outliers random."""
    model_xy = rng.uniform([100, 80], [160, 120], size=(M, 2))
    model_scale = rng.uniform(1.5, 4.0, size=M)
    model_angle = rng.uniform(-np.pi, np.pi, size=M)
    a = matrix[:, :2]
    if angle_shift is None:
        angle_shift = math.atan2(a[1, 0], a[0, 0])
    if scale_ratio is None:
        scale_ratio = math.sqrt(abs(np.linalg.det(a)))
    frame_xy = model_xy @ a.T + matrix[:, 2] + noise * rng.normal(size=(M, 2))
    frame_scale = model_scale * scale_ratio
    frame_angle = model_angle + angle_shift
    is_true = np.zeros(M, bool)
    is_true[:n_true] = True
    out = slice(n_true, n_true + n_out)
    frame_xy[out] = rng.uniform([0, 0], [320, 240], size=(n_out, 2))
    frame_scale[out] = rng.uniform(1.0, 8.0, size=n_out)
    frame_angle[out] = rng.uniform(-np.pi, np.pi, size=n_out)
    valid = np.zeros(M, bool)
    valid[: n_true + n_out] = True
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return dict(
        model_xy=f32(model_xy), model_scale=f32(model_scale), model_angle=f32(model_angle),
        frame_xy=f32(frame_xy), frame_scale=f32(frame_scale), frame_angle=f32(frame_angle),
        valid=valid, model_centre=f32([130.0, 100.0]), model_size=np.float32(60.0),
    ), is_true


def run_hough_jax(d):
    r = hj.hough_cluster(**{k: jnp.asarray(v) for k, v in d.items()})
    return [np.asarray(x) for x in r]


def run_hough_torch(d):
    r = ht.hough_cluster(**{k: torch.as_tensor(np.array(v)) for k, v in d.items()})
    return [x.numpy() for x in r]


def reference_votes(d):
    """Plain-Python 4-D Hough accumulator (float64): bin -> set of match indices."""
    acc: dict[tuple, set] = {}
    nbin = 12
    for i in np.flatnonzero(d["valid"]):
        dth = (float(d["frame_angle"][i]) - float(d["model_angle"][i])) % (2 * math.pi)
        s = float(d["frame_scale"][i]) / float(d["model_scale"][i])
        c, si = math.cos(dth), math.sin(dth)
        dx, dy = np.asarray(d["model_centre"], float) - d["model_xy"][i]
        cx = d["frame_xy"][i][0] + s * (c * dx - si * dy)
        cy = d["frame_xy"][i][1] + s * (si * dx + c * dy)
        uo, us = dth / (2 * math.pi / nbin), math.log2(s)
        for o in (math.floor(uo - 0.5), math.floor(uo - 0.5) + 1):
            for sb in (math.floor(us - 0.5), math.floor(us - 0.5) + 1):
                w = 0.25 * float(d["model_size"]) * 2.0 ** (sb + 0.5)
                for xb in (math.floor(cx / w - 0.5), math.floor(cx / w - 0.5) + 1):
                    for yb in (math.floor(cy / w - 0.5), math.floor(cy / w - 0.5) + 1):
                        acc.setdefault((o % nbin, sb, xb, yb), set()).add(int(i))
    return acc


CASES = [
    (0.0, 1.0, (5.0, -3.0)),
    (math.radians(40), 1.3, (30.0, 10.0)),
    (math.radians(-100), 0.6, (150.0, 40.0)),
    (math.radians(179), 2.2, (-150.0, -60.0)),
]


@pytest.mark.torch
@pytest.mark.parametrize("case", range(len(CASES)))
def test_hough_finds_true_cluster_and_matches_reference(case):
    rng = np.random.default_rng(case)
    d, is_true = make_matches(rng, _similarity(*CASES[case]), noise=0.5)
    acc = reference_votes(d)
    best_ref = max(len(v) for v in acc.values())
    for members, votes, bin_, ok in (run_hough_jax(d), run_hough_torch(d)):
        assert ok and votes == best_ref
        assert set(np.flatnonzero(members)) == acc[tuple(int(b) for b in bin_)]
        # Most true matches are in the cluster, (almost) no outliers.
        assert members[is_true].mean() >= 0.9
        assert members[~is_true].sum() <= 2


@pytest.mark.torch
def test_hough_rejects_clusters_below_three():
    rng = np.random.default_rng(7)
    d, _ = make_matches(rng, _similarity(0.3, 1.0, (10, 10)), n_true=2, n_out=0)
    for members, votes, _, ok in (run_hough_jax(d), run_hough_torch(d)):
        assert votes == 2 and not ok and not members.any()
    d["valid"][:] = False
    for members, votes, _, ok in (run_hough_jax(d), run_hough_torch(d)):
        assert votes == 0 and not ok and not members.any()


@pytest.mark.torch
def test_hough_orientation_wraps():
    # Rotation of ~0 with angles straddling ±π must still cluster (mod 2π binning).
    rng = np.random.default_rng(3)
    d, is_true = make_matches(rng, _similarity(0.0, 1.0, (0, 0)), n_out=0, angle_shift=0.0)
    d["model_angle"][:10] = np.float32(math.pi - 0.01)
    d["frame_angle"][:10] = np.float32(-math.pi + 0.01)  # Δθ = +0.02 after wrapping
    for members, _, _, ok in (run_hough_jax(d), run_hough_torch(d)):
        assert ok and members[is_true].all()


def _fit_both(src, dst, seed, cand, tol=2.0):
    rj = aj.fit_affine(jnp.asarray(src), jnp.asarray(dst), jnp.asarray(seed), jnp.asarray(cand), tol)
    t = lambda x: torch.as_tensor(np.array(x))  # noqa: E731
    rt = at.fit_affine(t(src), t(dst), t(seed), t(cand), tol)
    return [np.asarray(x) for x in rj], [x.numpy() for x in rt]


@pytest.mark.torch
@pytest.mark.parametrize(
    "matrix",
    [_similarity(math.radians(25), 1.2, (12.0, -7.0)),
     np.array([[1.1, 0.25, -20.0], [-0.15, 0.9, 35.0]])],  # general affine with shear
    ids=["similarity", "affine"],
)
def test_hough_then_affine_recovers_transform(matrix):
    rng = np.random.default_rng(11)
    d, is_true = make_matches(rng, matrix, n_true=20, n_out=30, noise=0.0)
    for run, fit in ((run_hough_jax, 0), (run_hough_torch, 1)):
        members = run(d)[0]
        res = _fit_both(d["model_xy"], d["frame_xy"], members, d["valid"])[fit]
        mat, inliers, n_in, rms, ok = res
        assert ok
        np.testing.assert_allclose(mat, matrix, atol=1e-3)
        # Every true match is recovered (also those not in the cluster), no outlier.
        np.testing.assert_array_equal(inliers, is_true)
        assert n_in == is_true.sum() and rms < 1e-2


@pytest.mark.torch
def test_affine_outlier_removal_from_a_contaminated_seed():
    rng = np.random.default_rng(2)
    matrix = _similarity(-0.7, 0.8, (40.0, 60.0))
    d, is_true = make_matches(rng, matrix, n_true=12, n_out=10, noise=0.3)
    seed = d["valid"].copy()  # all 22: ~45 % outliers
    for mat, inliers, _, rms, ok in _fit_both(d["model_xy"], d["frame_xy"], seed, seed, tol=2.0):
        assert ok
        # 0.3 px noise: the model box's corners land within 1 px of their true images
        # (the translation itself extrapolates to the origin, 130 px away).
        corners = np.array([[100, 80], [160, 80], [160, 120], [100, 120]], np.float64)
        err = np.linalg.norm(corners @ mat[:, :2].T + mat[:, 2] - (corners @ matrix[:, :2].T + matrix[:, 2]), axis=1)
        assert err.max() < 1.0
        np.testing.assert_array_equal(inliers, is_true)
        assert rms < 1.0


@pytest.mark.torch
def test_affine_rejects_degenerate():
    src = np.zeros((M, 2), np.float32)
    src[:, 0] = np.arange(M)
    src[:, 1] = 2 * np.arange(M)  # collinear
    dst = src + 5
    two = np.zeros(M, bool)
    two[:2] = True
    for seed in (np.ones(M, bool), two, np.zeros(M, bool)):
        for mat, inliers, n_in, _, ok in _fit_both(src, dst, seed, seed):
            assert not ok and not inliers.any() and n_in == 0 and np.all(mat == 0)
    # NaN rows are ignored, not propagated.
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 100, (M, 2)).astype(np.float32)
    dst = src @ np.array([[0.9, 0.1], [-0.1, 0.9]], np.float32).T + 3
    dst[5] = np.nan
    for mat, inliers, _, _, ok in _fit_both(src, dst, np.ones(M, bool), np.ones(M, bool)):
        assert ok and np.all(np.isfinite(mat)) and not inliers[5] and inliers.sum() == M - 1
    with pytest.raises(ValueError, match="min_inliers"):
        aj.fit_affine(src, dst, np.ones(M, bool), min_inliers=2)


@pytest.mark.torch
def test_apply_affine_matches_numpy():
    rng = np.random.default_rng(1)
    mat = rng.normal(size=(2, 3)).astype(np.float32)
    xy = rng.normal(size=(7, 2)).astype(np.float32)
    ref = xy @ mat[:, :2].T + mat[:, 2]
    np.testing.assert_allclose(np.asarray(aj.apply_affine(jnp.asarray(mat), jnp.asarray(xy))), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(at.apply_affine(torch.as_tensor(mat), torch.as_tensor(xy)).numpy(), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.torch
def test_jax_torch_parity_random():
    for seed in range(3):
        rng = np.random.default_rng(100 + seed)
        d, _ = make_matches(rng, _similarity(rng.uniform(-3, 3), rng.uniform(0.5, 2), (20, 20)), noise=1.0)
        hj_, ht_ = run_hough_jax(d), run_hough_torch(d)
        for x, y in zip(hj_, ht_):
            np.testing.assert_array_equal(x, y)
        fj, ft = _fit_both(d["model_xy"], d["frame_xy"], hj_[0], d["valid"], tol=3.0)
        np.testing.assert_array_equal(fj[1], ft[1])
        np.testing.assert_allclose(fj[0], ft[0], rtol=1e-3, atol=1e-3)


def test_vmap_over_frames_equals_one_by_one():
    import jax

    rng = np.random.default_rng(21)
    cases = [make_matches(rng, _similarity(*c), noise=0.3)[0] for c in CASES[:3]]
    stacked = {k: jnp.stack([jnp.asarray(c[k]) for c in cases]) for k in cases[0]}
    hv = jax.vmap(lambda d: hj.hough_cluster(**d))(stacked)
    fv = jax.vmap(lambda s, t, m, c: aj.fit_affine(s, t, m, c, 2.0))(
        stacked["model_xy"], stacked["frame_xy"], hv.members, stacked["valid"])
    for i, d in enumerate(cases):
        one = hj.hough_cluster(**{k: jnp.asarray(v) for k, v in d.items()})
        np.testing.assert_array_equal(np.asarray(hv.members[i]), np.asarray(one.members))
        f1 = aj.fit_affine(d["model_xy"], d["frame_xy"], one.members, d["valid"], 2.0)
        np.testing.assert_array_equal(np.asarray(fv.inliers[i]), np.asarray(f1.inliers))
        np.testing.assert_allclose(np.asarray(fv.matrix[i]), np.asarray(f1.matrix), atol=1e-4)


@pytest.mark.torch
def test_multiple_clusters_are_disjoint_and_find_the_second_object():
    # Two objects: 14 matches on one pose, 10 on another, plus clutter.
    rng = np.random.default_rng(4)
    d, first = make_matches(rng, _similarity(0.5, 1.2, (20.0, 10.0)), n_true=14, n_out=30)
    d2, _ = make_matches(rng, _similarity(-1.0, 0.8, (150.0, 60.0)), n_true=10, n_out=0)
    second = np.zeros(M, bool)
    second[14:24] = True
    for k in ("model_xy", "model_scale", "model_angle", "frame_xy", "frame_scale", "frame_angle"):
        d[k][14:24] = d2[k][:10]
    for out in (
        [np.asarray(x) for x in hj.hough_clusters(**{k: jnp.asarray(v) for k, v in d.items()}, n_clusters=3)],
        [x.numpy() for x in ht.hough_clusters(**{k: torch.as_tensor(np.array(v)) for k, v in d.items()},
                                              n_clusters=3)],
    ):
        members, votes, _, ok = out
        assert members.shape == (3, M) and ok[0] and ok[1]
        assert votes[0] >= votes[1] >= votes[2]
        assert (members.sum(axis=0) <= 1).all()  # disjoint
        assert members[0][first].mean() >= 0.9 and members[1][second].mean() >= 0.9
    single = run_hough_jax(d)
    np.testing.assert_array_equal(single[0], np.asarray(hj.hough_clusters(
        **{k: jnp.asarray(v) for k, v in d.items()}, n_clusters=1).members[0]))


@pytest.mark.torch
def test_bad_arguments_raise_in_both_twins():
    d, _ = make_matches(np.random.default_rng(0), _similarity(0.0, 1.0, (0.0, 0.0)))
    dj = {k: jnp.asarray(v) for k, v in d.items()}
    dt = {k: torch.as_tensor(np.array(v)) for k, v in d.items()}
    for fn, args in ((hj.hough_clusters, dj), (ht.hough_clusters, dt), (hj.hough_cluster, dj),
                     (ht.hough_cluster, dt)):
        with pytest.raises(ValueError, match="orientation_bins"):
            fn(**args, orientation_bins=64)
    for fn, args in ((hj.hough_clusters, dj), (ht.hough_clusters, dt)):
        with pytest.raises(ValueError, match="n_clusters"):
            fn(**args, n_clusters=0)
    for fn, args in ((hj.hough_clusters, dj), (ht.hough_clusters, dt)):
        with pytest.raises(ValueError, match="M >= 1"):
            fn(**{k: (v[:0] if v.ndim else v) for k, v in args.items() if k != "model_centre"},
               model_centre=args["model_centre"])


# ---- the pose op as two compiled programs; padded frames (fixed shapes for the tracker)

def _pose_scene(rng, n_model=64, n_frame=96, n_true=30):
    """A model of ``n_model`` keypoints and a frame whose first ``n_true`` keypoints are the
    model's first ones under a known similarity (descriptors slightly perturbed), the rest
    random: matches, clusters and affine fits are all non-trivial."""
    matrix = _similarity(0.4, 1.3, (40.0, -15.0))
    d = rng.normal(size=(n_model, 128))
    m_desc = d / np.linalg.norm(d, axis=1, keepdims=True)
    m_xy = rng.uniform([100, 80], [160, 120], size=(n_model, 2))
    m_scale = rng.uniform(1.5, 4.0, size=n_model)
    m_angle = rng.uniform(-np.pi, np.pi, size=n_model)
    f = rng.normal(size=(n_frame, 128))
    f[:n_true] = m_desc[:n_true] + 0.05 * rng.normal(size=(n_true, 128))
    f_desc = f / np.linalg.norm(f, axis=1, keepdims=True)
    f_xy = rng.uniform([0, 0], [320, 240], size=(n_frame, 2))
    f_xy[:n_true] = m_xy[:n_true] @ matrix[:, :2].T + matrix[:, 2] + 0.3 * rng.normal(size=(n_true, 2))
    f_scale = rng.uniform(1.0, 8.0, size=n_frame)
    f_scale[:n_true] = 1.3 * m_scale[:n_true]
    f_angle = rng.uniform(-np.pi, np.pi, size=n_frame)
    f_angle[:n_true] = m_angle[:n_true] + 0.4
    m_valid = np.ones(n_model, bool)
    m_valid[-5:] = False
    f_valid = np.ones(n_frame, bool)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    model = (f32(m_xy), f32(m_scale), f32(m_angle), f32(m_desc), m_valid)
    frame = [f32(f_xy), f32(f_scale), f32(f_angle), f32(f_desc), f_valid]
    return model, frame


_POSE_FLOATS = (np.float32([130.0, 100.0]), np.float32(60.0), np.float32(3.0), np.float32(0.8), np.float32(1.0),
                np.float32(0.25))
_POSE_STATIC = dict(mutual=False, orientation_bins=12, min_votes=3, max_iter=8, min_inliers=3, n_clusters=3)


def _pad_frame(frame, cap):
    k = len(frame[4])
    n = cap - k
    return [np.concatenate([frame[0], np.zeros((n, 2), np.float32)]),
            np.concatenate([frame[1], np.ones(n, np.float32)]),
            np.concatenate([frame[2], np.zeros(n, np.float32)]),
            np.concatenate([frame[3], np.zeros((n, 128), np.float32)]),
            np.concatenate([frame[4], np.zeros(n, bool)])]


def _assert_same(a, b):
    for name, x, y in zip(a._fields, a, b):
        assert np.array_equal(np.asarray(x), np.asarray(y)), f"{name} differs"


def test_two_program_pose_op_equals_the_fused_program():
    """The split (matching | Hough + affine) against the one program it replaced: the same
    matches, clusters, inliers and verdicts exactly; the affine matrix to float32 rounding
    (XLA fuses the gathered matches into the fits differently: ~1e-7 relative, the last
    bits). The tracker's outputs on the real clip came out bit-identical (report)."""
    import functools

    import jax

    from fishtrack.core.types import PoseCandidates
    from fishtrack_jax.affine import fit_affine
    from fishtrack_jax.matching import match_descriptors
    from fishtrack_jax.pose import pose_candidates

    @functools.partial(jax.jit, static_argnames=tuple(_POSE_STATIC))
    def fused(m_xy, m_scale, m_angle, m_desc, m_valid, f_xy, f_scale, f_angle, f_desc, f_valid, centre, size,
              tol, ratio, sbo, lbf, *, mutual, orientation_bins, min_votes, max_iter, min_inliers, n_clusters):
        # The single program pose_candidates was until the split (same operations).
        m = match_descriptors(m_desc, m_valid, f_desc, f_valid, ratio, mutual=mutual)
        idx = jnp.clip(m.index, 0, None)
        c = hj.hough_clusters(m_xy, m_scale, m_angle, f_xy[idx], f_scale[idx], f_angle[idx], m.valid, centre,
                              size, n_clusters=n_clusters, orientation_bins=orientation_bins,
                              scale_bin_octaves=sbo, location_bin_fraction=lbf, min_votes=min_votes)
        fits = jax.vmap(lambda seed: fit_affine(m_xy, f_xy[idx], seed, m.valid, tol, max_iter=max_iter,
                                                min_inliers=min_inliers))(c.members)
        return PoseCandidates(m.index, m.valid, c.votes, c.ok, c.members, fits.matrix, fits.inliers,
                              fits.n_inliers, fits.ok)

    for seed in range(2):
        model, frame = _pose_scene(np.random.default_rng(seed))
        split = pose_candidates(*model, *frame, *_POSE_FLOATS, **_POSE_STATIC)
        assert bool(np.asarray(split.fit_ok)[0]) and int(np.asarray(split.n_inliers)[0]) >= 20
        one = fused(*model, *frame, *_POSE_FLOATS, **_POSE_STATIC)
        _assert_same(split._replace(matrix=0), one._replace(matrix=0))
        np.testing.assert_allclose(np.asarray(split.matrix), np.asarray(one.matrix), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("cap", [97, 2112])
def test_padding_the_frame_with_invalid_keypoints_changes_no_output(cap):
    from fishtrack_jax.pose import pose_candidates

    model, frame = _pose_scene(np.random.default_rng(7))
    plain = pose_candidates(*model, *frame, *_POSE_FLOATS, **_POSE_STATIC)
    assert int(np.asarray(plain.n_inliers)[0]) >= 20
    _assert_same(plain, pose_candidates(*model, *_pad_frame(frame, cap), *_POSE_FLOATS, **_POSE_STATIC))


@pytest.mark.torch
def test_padding_the_frame_changes_no_output_in_torch_either():
    tp = torch_module("fishtrack_torch.pose")
    model, frame = _pose_scene(np.random.default_rng(7))
    t = lambda a: torch.from_numpy(np.asarray(a))  # noqa: E731
    floats = [t(_POSE_FLOATS[0])] + [float(v) for v in _POSE_FLOATS[1:]]
    plain = tp.pose_candidates(*map(t, model), *map(t, frame), *floats, **_POSE_STATIC)
    padded = tp.pose_candidates(*map(t, model), *map(t, _pad_frame(frame, 544)), *floats, **_POSE_STATIC)
    _assert_same(plain, padded)
