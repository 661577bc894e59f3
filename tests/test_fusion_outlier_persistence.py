"""The persistent off-fish state of the video mixture (``FusionConfig.video_outlier_persistence``,
issue 12: a path that follows a second fish does so for seconds, not for single frames).

Reference: the two-state Markov chain's forward recursion written here in float64 numpy
(each row's off-fish prior ε(1 − ρ) + ρ π from the last camera row's posterior π, then the
moment-matched Gaussian sum of the two Kalman updates), over rows at one time so that the
prediction is the identity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig

E = pytest.importorskip("fishtrack_jax.estimation")
jnp = pytest.importorskip("jax.numpy")

EPS, RATIO_SD, RHO = 0.1, 6.0, 0.9
H = np.zeros((2, 7))
H[0, 0], H[0, 1], H[1, 2] = 100.0, 3.0, 100.0
R = np.diag([4.0, 9.0])


def _linear_h(x, kind, g):
    return jnp.stack([100.0 * x[0] + 3.0 * x[1], 100.0 * x[2], jnp.zeros((), x.dtype)])


def _stream(zs, valid=None):
    n = len(zs)
    return E.MeasurementStream(times=jnp.zeros(n), kind=jnp.full(n, E.KIND_CAMERA, jnp.int32),
                               z=jnp.asarray([[a, b, 0.0] for a, b in zs], jnp.float32),
                               R=jnp.asarray([np.diag([R[0, 0], R[1, 1], 0.0])] * n, jnp.float32),
                               valid=jnp.asarray([True] * n if valid is None else valid),
                               frame=jnp.arange(n, dtype=jnp.int32), contact=jnp.full(n, -1, jnp.int32))


def _mixture(x, P, z, eps):
    # float64 Gaussian sum of the on-fish (R) and off-fish (ratio² R) Kalman updates
    y = z - H @ x
    comps = []
    for w_prior, Rk in ((1 - eps, R), (eps, RATIO_SD ** 2 * R)):
        S = H @ P @ H.T + Rk
        K = P @ H.T @ np.linalg.inv(S)
        ll = -0.5 * (y @ np.linalg.solve(S, y) + np.log(np.linalg.det(S)) + 2 * np.log(2 * np.pi))
        comps.append((w_prior * np.exp(ll), x + K @ y, (np.eye(7) - K @ H) @ P))
    total = comps[0][0] + comps[1][0]
    xm = sum(w * xk for w, xk, _ in comps) / total
    Pm = sum(w * (Pk + np.outer(xk - xm, xk - xm)) for w, xk, Pk in comps) / total
    return xm, Pm, math.log(total), comps[1][0] / total


def _prior():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(7, 7)) * 0.005
    return (np.array([0.01, 0.02, -0.01, 0.1, 0.0, 0.05, 0.0]),
            A @ A.T + np.diag([1e-4, 2e-4, 1e-4, 0.05, 0.05, 0.05, 0.01]))


def _run(zs, rho, *, valid=None, use_gate=False):
    x0, P0 = _prior()
    params = E.params_from_config(FusionConfig(video_outlier_prob=EPS, video_outlier_sd_ratio=RATIO_SD,
                                               video_outlier_persistence=rho))
    return E.ekf_filter(_stream(zs, valid), E.make_geometry(300.0, 160.0, 120.0), params,
                        jnp.asarray(x0, jnp.float32), jnp.asarray(P0, jnp.float32), use_gate=use_gate,
                        measure_fn=_linear_h, model="cv", video_outliers=True)


ROWS = [(25.0, -20.0), (6.0, 4.0), (1.0, 0.5)]  # far off, half-way (a few sd), near the prediction


@pytest.mark.parametrize("rho", [0.0, RHO])
def test_markov_chain_over_three_rows_equals_float64_numpy(rho):
    out = _run(ROWS, rho)
    x, P = _prior()
    pi = EPS
    for k, z in enumerate(ROWS):
        eps_k = EPS * (1 - rho) + rho * pi
        x, P, ll, pi = _mixture(x, P, np.asarray(z), eps_k)
        np.testing.assert_allclose(np.asarray(out.x[k]), x, rtol=2e-4, atol=2e-6)
        np.testing.assert_allclose(np.asarray(out.P[k]), P, rtol=2e-3, atol=1e-7)
        assert float(out.loglik[k]) == pytest.approx(ll, rel=1e-4, abs=2e-4)


def test_persistence_keeps_the_row_after_an_off_fish_row_off():
    # after a far row the half-way row is taken for off-fish with the chain, for on-fish without
    x0, P0 = _prior()
    _, _, _, w_first = _mixture(x0, P0, np.asarray(ROWS[0]), EPS)
    assert w_first > 0.99
    xs = {rho: np.asarray(_run(ROWS[:2], rho).x[1]) for rho in (0.0, RHO)}
    x1, P1, _, _ = _mixture(x0, P0, np.asarray(ROWS[0]), EPS)
    _, _, _, w_indep = _mixture(x1, P1, np.asarray(ROWS[1]), EPS)
    _, _, _, w_chain = _mixture(x1, P1, np.asarray(ROWS[1]), EPS * (1 - RHO) + RHO * w_first)
    assert w_indep < 0.5 < w_chain
    # the chain moves the state less towards the half-way row
    move = {rho: abs((H @ xs[rho])[0] - (H @ x1)[0]) for rho in xs}
    assert move[RHO] < 0.5 * move[0.0], move


def test_a_gated_row_sets_the_chain_off_and_an_invalid_row_carries_its_prior():
    far = (400.0, -300.0)  # fails even the off-fish component's gate
    out = _run([far, ROWS[1]], RHO, use_gate=True)
    assert int(out.flags[0]) & E.FLAG_GATED and bool(out.accepted[1])
    x, P = _prior()  # the gated row leaves the state; π = 1
    xm, _, ll, _ = _mixture(x, P, np.asarray(ROWS[1]), EPS * (1 - RHO) + RHO * 1.0)
    np.testing.assert_allclose(np.asarray(out.x[1]), xm, rtol=2e-4, atol=2e-6)
    # an invalid row between: the chain steps once without a measurement
    out = _run([ROWS[0], ROWS[2], ROWS[1]], RHO, valid=[True, False, True])
    x1, P1, _, w1 = _mixture(x, P, np.asarray(ROWS[0]), EPS)
    pi_mid = EPS * (1 - RHO) + RHO * w1
    xm, _, _, _ = _mixture(x1, P1, np.asarray(ROWS[1]), EPS * (1 - RHO) + RHO * pi_mid)
    np.testing.assert_allclose(np.asarray(out.x[2]), xm, rtol=2e-4, atol=2e-6)


def test_persistence_is_checked():
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"video_outlier_persistence must be in \[0, 1\)"):
            FusionConfig(video_outlier_persistence=bad)
    assert FusionConfig().video_outlier_persistence == 0.0
