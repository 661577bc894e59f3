"""Projection-curve search (eq. 2.13–2.14, §2.4), centre points and line fits (eq. 2.20–2.21).

References: constructed binary images with exact intervals, ``numpy.polyfit``, scipy's 1-D
binary closing, and the torch twin.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi
from hypothesis import given, settings
from hypothesis import strategies as st

from fishtrack.core.config.features import ProjectionConfig
from fishtrack_jax import lines as lj
from fishtrack_jax import projection as pj
from _optional import torch_module

torch = torch_module("torch")
lt = torch_module("fishtrack_torch.lines")
pt = torch_module("fishtrack_torch.projection")

segment_jit = jax.jit(pj.segment, static_argnums=1)


def fish_mask(h=80, w=80, tail=(10, 40, 20, 23), body=(26, 28, 24, 70), facing=1):
    """A vertical tail band rows y0..y1, cols x0..x1 and a horizontal body band (inclusive)."""
    m = np.zeros((h, w), np.float32)
    y0, y1, x0, x1 = tail
    m[y0 : y1 + 1, x0 : x1 + 1] = 1
    by0, by1, bx0, bx1 = body
    m[by0 : by1 + 1, bx0 : bx1 + 1] = 1
    if facing < 0:
        m = m[:, ::-1].copy()
    return m


def test_segment_finds_exact_intervals():
    m = np.stack([fish_mask(), fish_mask(facing=-1), np.zeros((80, 80), np.float32)])
    r = segment_jit(jnp.asarray(m), ProjectionConfig())
    np.testing.assert_array_equal(np.asarray(r.tail_rows[0]), [10, 40])
    np.testing.assert_array_equal(np.asarray(r.tail_cols[0]), [20, 23])
    np.testing.assert_array_equal(np.asarray(r.body_cols[0]), [24, 70])
    assert int(r.body_side[0]) == 1 and int(r.peak_row[0]) == 26
    # mirrored: columns c -> 79 - c
    np.testing.assert_array_equal(np.asarray(r.tail_cols[1]), [56, 59])
    np.testing.assert_array_equal(np.asarray(r.body_cols[1]), [9, 55])
    assert int(r.body_side[1]) == -1
    assert list(np.asarray(r.tail_found)) == [True, True, False]
    assert list(np.asarray(r.body_found)) == [True, True, False]
    tm = np.asarray(r.tail_mask[0])
    assert tm[10:41, 20:24].all() and tm.sum() == 31 * 4
    assert not np.asarray(r.body_mask[2]).any()


def test_segment_bridges_gap_and_ignores_speck_above():
    m = fish_mask(body=(26, 28, 30, 70))  # a 6-column gap between tail and body
    m[2, 60:64] = 1  # a speck of marine snow above the fish, wider than A
    r = segment_jit(jnp.asarray(m[None]), ProjectionConfig(body_gap=4))
    np.testing.assert_array_equal(np.asarray(r.tail_rows[0]), [10, 40])
    np.testing.assert_array_equal(np.asarray(r.body_cols[0]), [30, 70])
    r = segment_jit(jnp.asarray(m[None]), ProjectionConfig(body_gap=2))
    assert not bool(r.body_found[0])  # 6 columns cannot be bridged with gap 2


def test_texture_spanning_the_frame_is_not_a_tail():
    m = fish_mask(tail=(2, 70, 20, 23))  # 69 of 80 rows: more than max_tail_fraction
    r = segment_jit(jnp.asarray(m[None]), ProjectionConfig())
    assert not bool(r.tail_found[0]) and not bool(r.body_found[0])
    r = segment_jit(jnp.asarray(m[None]), ProjectionConfig(max_tail_fraction=0.9))
    assert bool(r.tail_found[0])


@pytest.mark.torch
def test_slope_test():
    hv = np.zeros((2, 30), np.float32)
    hv[0, 10:20] = 5.0  # a plateau: flat around the peak
    hv[0, 15] = 6.0
    hv[1, 15] = 6.0  # a lone spike: relative slope 1/δ on both sides
    ok = pj.slope_test(jnp.asarray(hv), jnp.asarray([15, 15]), 3, 0.2)
    assert list(np.asarray(ok)) == [True, False]
    okt = pt.slope_test(torch.tensor(hv), torch.tensor([15, 15]), 3, 0.2)
    assert list(okt.numpy()) == [True, False]


@pytest.mark.torch
@settings(max_examples=30, deadline=None)
@given(st.lists(st.booleans(), min_size=20, max_size=20), st.integers(0, 3))
def test_close_1d_matches_scipy(bits, gap):
    x = np.array(bits)[None]
    out = np.asarray(pj.close_1d(jnp.asarray(x), gap))
    # Dilation with the outside empty, then erosion with the outside set: gaps inside are
    # bridged, runs never grow past their outer ends.
    fp = np.ones(2 * gap + 1, bool)
    dil = ndi.binary_dilation(x[0], structure=fp, border_value=0)
    ref = ndi.binary_erosion(dil, structure=fp, border_value=1) | x[0]
    if gap == 0:
        ref = x[0]
    np.testing.assert_array_equal(out[0], ref)
    np.testing.assert_array_equal(pt.close_1d(torch.tensor(x), gap).numpy()[0], ref)


def test_run_around():
    ind = np.array([[0, 1, 1, 1, 0, 1], [1, 1, 0, 0, 0, 0]], bool)
    s, e, ok = pj.run_around(jnp.asarray(ind), jnp.asarray([2, 4]))
    assert list(np.asarray(s)) == [1, 4] and list(np.asarray(e)) == [3, 4]
    assert list(np.asarray(ok)) == [True, False]


@pytest.mark.torch
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_fit_line_matches_polyfit(seed):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-50, 50, (3, 30))
    s = 2.0 - 0.7 * t + rng.normal(0, 3, t.shape)
    w = rng.random(t.shape) < 0.6
    w[2] = False
    w[2, :1] = True  # one point: invalid
    line = lj.fit_line(jnp.asarray(t, jnp.float32), jnp.asarray(s, jnp.float32),
                       jnp.asarray(w, jnp.float32))
    for i in range(2):
        if w[i].sum() < 2:
            continue
        b, a = np.polyfit(t[i][w[i]], s[i][w[i]], 1)
        assert abs(float(line.a[i]) - a) < 1e-3 * max(1, abs(a))
        assert abs(float(line.b[i]) - b) < 1e-4
    assert not bool(line.valid[2]) and float(line.a[2]) == 0.0
    lt_ = lt.fit_line(torch.tensor(t, dtype=torch.float32), torch.tensor(s, dtype=torch.float32),
                      torch.tensor(w, dtype=torch.float32))
    np.testing.assert_allclose(lt_.b.numpy(), np.asarray(line.b), atol=1e-5)
    np.testing.assert_allclose(lt_.a.numpy(), np.asarray(line.a), atol=1e-3)


@pytest.mark.torch
def test_centres_and_intersection():
    e = np.zeros((1, 20, 30), bool)
    e[0, 5, [3, 9]] = True  # row 5: left 3, right 9 -> centre 6
    e[0, 6, 4] = True  # row 6: a single point -> rejected (eq. 2.20: lacks a side)
    e[0, [2, 12], 15] = True  # column 15: top 2, bottom 12 -> centre 7
    rows = jnp.ones((1, 20), bool)
    cols = jnp.ones((1, 30), bool)
    xc, ok = lj.row_centres(jnp.asarray(e), rows, cols)
    assert bool(ok[0, 5]) and float(xc[0, 5]) == 6.0 and not bool(ok[0, 6])
    yc, ok2 = lj.col_centres(jnp.asarray(e), rows, cols)
    assert bool(ok2[0, 15]) and float(yc[0, 15]) == 7.0
    xct, okt = lt.row_centres(torch.tensor(e[:, None]), torch.tensor(np.asarray(rows)),
                              torch.tensor(np.asarray(cols)))
    np.testing.assert_array_equal(okt.numpy(), np.asarray(ok))
    # tail x = 10 + 0.2 y, body y = 30 - 0.1 x: intersection solved by hand
    tail = lj.Line(jnp.asarray([10.0]), jnp.asarray([0.2]), jnp.asarray([5.0]), jnp.asarray([True]))
    body = lj.Line(jnp.asarray([30.0]), jnp.asarray([-0.1]), jnp.asarray([5.0]), jnp.asarray([True]))
    p, ok = lj.intersect_tail_body(tail, body)
    x = (10 + 0.2 * 30) / (1 + 0.02)
    np.testing.assert_allclose(np.asarray(p)[0], [x, 30 - 0.1 * x], rtol=1e-6)
    assert bool(ok[0])


@pytest.mark.torch
def test_torch_segment_parity():
    rng = np.random.default_rng(5)
    m = np.stack([fish_mask(), fish_mask(facing=-1), (rng.random((80, 80)) < 0.05)]).astype(np.float32)
    cfg = ProjectionConfig()
    rj = segment_jit(jnp.asarray(m), cfg)
    rt = pt.segment(torch.tensor(m[:, None]), cfg)
    for f in rj._fields:
        a = np.asarray(getattr(rj, f))
        b = getattr(rt, f).numpy()
        if b.ndim == 4:
            b = b[:, 0]
        np.testing.assert_array_equal(a, b, err_msg=f)


@pytest.mark.torch
def test_bad_input():
    with pytest.raises(ValueError):
        pj.segment(jnp.zeros((8, 8)))
    with pytest.raises(ValueError):
        pt.segment(torch.zeros(1, 8, 8))
    with pytest.raises(ValueError):
        ProjectionConfig(threshold=1.5)


@pytest.mark.torch
def test_fit_line_refined_drops_outliers_both_backends():
    """Points on s = 2 + 0.3 t with small noise plus far outliers: the refit line is the
    float64 polyfit of the true inliers (synthetic truth); too few inliers keeps the first fit."""
    rng = np.random.default_rng(3)
    n = 40
    t = np.tile(np.arange(n, dtype=np.float32), (2, 1))
    s = (2.0 + 0.3 * t + rng.uniform(-0.5, 0.5, t.shape)).astype(np.float32)
    outl = np.zeros_like(t, bool)
    outl[0, [3, 11, 27]] = True
    s[outl] += 25.0
    w = np.ones_like(t)
    w[1, 3:] = 0.0  # frame 1: three points, refit with min_points=4 is invalid
    s[1, :3] = [0.0, 10.0, 1.0]
    b_ref, a_ref = np.polyfit(t[0, ~outl[0]].astype(np.float64), s[0, ~outl[0]].astype(np.float64), 1)
    first = lj.fit_line(jnp.asarray(t), jnp.asarray(s), jnp.asarray(w), min_points=3)
    for line, wf in (
        lj.fit_line_refined(jnp.asarray(t), jnp.asarray(s), jnp.asarray(w), 3, 3.0, 2),
        lt.fit_line_refined(torch.tensor(t), torch.tensor(s), torch.tensor(w), 3, 3.0, 2),
    ):
        a, b, wf = np.asarray(line.a), np.asarray(line.b), np.asarray(wf)
        np.testing.assert_allclose([a[0], b[0]], [a_ref, b_ref], atol=1e-4)
        np.testing.assert_array_equal(wf[0], (~outl[0]).astype(np.float32))
        # frame 1: the inlier refit keeps < 3 points, so the plain fit stays.
        np.testing.assert_allclose([a[1], b[1]], [float(first.a[1]), float(first.b[1])], atol=1e-5)
        np.testing.assert_array_equal(wf[1], w[1])
