"""Fitting the fusion variances by the innovation likelihood: gradients, recovery, file io."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from fishtrack.core.config import FusionConfig
from fishtrack.cli.fit_fusion import fit_fusion_from_track
from fishtrack.estimation_io import load_fusion_params, save_fusion_params
from fishtrack_jax import estimation as E
from fishtrack_jax.estimation.fitting import objective_and_grad

TRUE_PIXEL_SD = (1.5, 2.5)
TRUE_MONO_SCALE = 2.0


#: The gradient check's parameters.
FIT60 = ("pixel_var_u", "pixel_var_v", "mono_var_scale", "accel_psd")
#: Fitted in the 60 s test: all six. The sonar variances come out, but only to their
#: Cramér–Rao standard errors: 15 contacts in 60 s cannot pin them to 10 % (a variance from n
#: residuals has a relative sd of √(2/n) ≈ 37 %); the slow test fits them on a long dive.
FIT60_ALL = E.PARAM_NAMES[:6]
TRUE_SONAR_VAR = (0.03 ** 2, math.radians(1.5) ** 2)  # simulate_dive's defaults


@pytest.fixture(scope="module")
def dive60():
    """A 60 s dive whose noise differs from the defaults (σu = σv = 2 px, monocular scale 1)."""
    d = E.simulate_dive(60.0, seed=2, mono="white", mono_var_scale=TRUE_MONO_SCALE, pixel_sd=TRUE_PIXEL_SD)
    return d, E.make_geometry(d.focal_px, d.cx, d.cy)


def test_gradient_matches_finite_differences(dive60):
    """∂nll/∂log-variances (reverse mode through the whole scan) vs central differences."""
    d, g = dive60
    init = FusionConfig()
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var, config=init)
    x0, p0 = E.initial_state(g, init)
    log_base = jnp.log(jnp.stack(list(E.params_from_config(init))))
    idx = jnp.asarray([E.PARAM_NAMES.index(n) for n in FIT60], jnp.int32)
    args = (s, g, x0, p0, log_base, idx, init.motion_model, init.velocity_tau_s)  # as fit_variances
    theta = log_base[idx] + jnp.asarray([0.3, -0.2, 0.4, 0.5])
    _, grad = objective_and_grad(theta, args)
    h = 2e-2  # float32: the difference must stand well above the objective's rounding
    fd = np.array([(float(objective_and_grad(theta.at[i].add(h), args)[0])
                    - float(objective_and_grad(theta.at[i].add(-h), args)[0])) / (2 * h) for i in range(4)])
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=2e-2, atol=2e-4)
    assert np.all(np.abs(fd) > 1e-3)


@pytest.fixture(scope="module")
def fitted60(dive60):
    """All six noise parameters fitted on the 60 s dive (with their standard errors)."""
    d, g = dive60
    init = FusionConfig()
    fit = FIT60_ALL
    config, diag = fit_fusion_from_track(d.video_times, d.video_xy, d.video_valid, d.sonar_times,
                                         d.sonar_range, d.sonar_bearing, geometry=g, mono_range=d.mono_range,
                                         mono_range_var=d.mono_range_var, init=init, fit=fit)
    return d, g, config, diag


@pytest.mark.slow  # the 60 s six-parameter fit takes ~100 s; tests/test_fusion_fit.py (slow) checks recovery over 20 dives
def test_fit_recovers_variances_60s(fitted60):
    d, g, config, diag = fitted60
    assert diag["converged"] and diag["nll"] < diag["nll_init"]
    assert abs(config.pixel_sd_u_px ** 2 / TRUE_PIXEL_SD[0] ** 2 - 1) <= 0.10
    assert abs(config.pixel_sd_v_px ** 2 / TRUE_PIXEL_SD[1] ** 2 - 1) <= 0.10
    # The sonar calibrates the monocular variance (both range the fish).
    assert abs(config.mono_range_var_scale / TRUE_MONO_SCALE - 1) <= 0.10
    assert config.accel_psd_m2ps3 > 0


@pytest.mark.slow  # the 60 s six-parameter fit takes ~100 s; tests/test_fusion_fit.py (slow) checks recovery over 20 dives
def test_fit_standard_errors_cramer_rao_60s(fitted60):
    """Every fitted parameter within 3 standard errors of the truth; pixel and monocular
    variances are pinned to a few %, the sonar's (15 contacts) to no better than ~35 %."""
    d, g, config, diag = fitted60
    truth = {"pixel_var_u": TRUE_PIXEL_SD[0] ** 2, "pixel_var_v": TRUE_PIXEL_SD[1] ** 2,
             "mono_var_scale": TRUE_MONO_SCALE, "sonar_range_var": TRUE_SONAR_VAR[0],
             "sonar_bearing_var": TRUE_SONAR_VAR[1]}  # accel_psd: the path is no random process
    rel = diag["relative_std_errors"]
    assert d.sonar_times.size <= 16
    for name, t in truth.items():
        v = diag["values"][name]
        assert abs(math.log(v / t)) <= 3 * rel[name], (name, v, t, rel[name])
    for name in ("pixel_var_u", "pixel_var_v", "mono_var_scale"):
        assert rel[name] < 0.05, rel  # √(2/1800) ≈ 3.3 %: the 10 % target is within reach
        assert abs(diag["values"][name] / truth[name] - 1) <= 0.10
    for name in ("sonar_range_var", "sonar_bearing_var"):
        # ≥ √(2/15) ≈ 37 % (less information than 15 direct residuals): 10 % is out of reach
        assert rel[name] > 0.10 * 3, rel
    assert 0 < rel["accel_psd"] < 1
    for name in FIT60_ALL:
        assert math.isclose(diag["std_errors"][name], rel[name] * diag["values"][name], rel_tol=1e-6)


@pytest.mark.slow  # the 60 s six-parameter fit takes ~100 s; tests/test_fusion_fit.py (slow) checks recovery over 20 dives
def test_fit_hessian_matches_finite_differences_of_the_gradient(fitted60):
    """The observed information (jax.hessian through the scan) vs central differences of the
    reverse-mode gradient, at the fit."""
    from fishtrack_jax.estimation.fitting import _hessian

    d, g, config, diag = fitted60
    init = FusionConfig()
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var, config=init)
    x0, p0 = E.initial_state(g, init)
    log_base = jnp.log(jnp.stack(list(E.params_from_config(init))))
    idx = jnp.arange(6, dtype=jnp.int32)
    args = (s, g, x0, p0, log_base, idx, init.motion_model, init.velocity_tau_s, (False, False))
    theta = jnp.log(jnp.asarray([diag["values"][n] for n in FIT60_ALL], jnp.float32))
    hess, n_rows = _hessian(theta, args)
    hess = np.asarray(hess, np.float64) / float(n_rows)  # per row, as objective_and_grad
    h = 5e-2
    for i in (0, 2, 3):
        gp = np.asarray(objective_and_grad(theta.at[i].add(h), args)[1], np.float64)
        gm = np.asarray(objective_and_grad(theta.at[i].add(-h), args)[1], np.float64)
        np.testing.assert_allclose(hess[:, i], (gp - gm) / (2 * h), rtol=0.05, atol=2e-4)


@pytest.mark.slow  # the 60 s six-parameter fit takes ~100 s; tests/test_fusion_fit.py (slow) checks recovery over 20 dives
def test_nees_consistent_with_fitted_variances(fitted60):
    d, g, config, _ = fitted60
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var, config=config)
    est, _, _ = E.run_ekf(s, g, config, n_frames=d.video_times.size)
    start = 150
    e = np.asarray(est.position_b, np.float64)[start:] - d.truth_p_b[start:]
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(np.asarray(est.position_cov_b, np.float64)[start:]), e)
    frac = float(np.mean(nees <= chi2.ppf(0.95, 3)))
    assert 0.90 <= frac <= 0.99, frac
    r = np.asarray(est.range_m)[start:] - d.truth_range[start:]
    assert float(np.sqrt(np.mean(r ** 2))) <= 0.05


@pytest.mark.slow
def test_gradient_matches_finite_differences_float64(request):
    # Its own float64 compilation costs ~20 s here; the default run checks the float32
    # gradient that the 60 s fit compiles anyway.
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow: run with -m slow")
    with jax.enable_x64(True):
        d = E.simulate_dive(20.0, seed=7, video_hz=10.0, mono="white", mono_var_scale=TRUE_MONO_SCALE)
        g = E.make_geometry(d.focal_px, d.cx, d.cy, dtype=jnp.float64)
        s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                           d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var,
                           dtype=jnp.float64)
        cfg = FusionConfig()
        x0, p0 = E.initial_state(g, cfg)
        log_base = jnp.log(jnp.stack(list(E.params_from_config(cfg, jnp.float64))))
        idx = jnp.arange(6, dtype=jnp.int32)
        args = (s, g, x0, p0, log_base, idx, cfg.motion_model, cfg.velocity_tau_s)
        theta = log_base + jnp.asarray([0.3, -0.2, 0.5, 0.4, -0.3, 0.2])
        _, grad = objective_and_grad(theta, args)
        f = jax.jit(lambda th: E.negative_log_likelihood(th, s, g, x0, p0, model=cfg.motion_model,
                                                         velocity_tau_s=cfg.velocity_tau_s))
        h = 1e-5
        fd = np.array([(float(f(theta.at[i].add(h))) - float(f(theta.at[i].add(-h)))) / (2 * h)
                       for i in range(6)])
        np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-4, atol=1e-7)
        assert np.all(np.abs(fd) > 1e-5)  # every parameter matters to this likelihood


@pytest.mark.slow
def test_fit_recovers_sonar_variances_long_dive(request):
    # 20 minutes of measurements (36,000 rows, 300 contacts): minutes of CPU. `make test` does
    # not deselect slow tests, so this one runs only when asked for with `-m slow`.
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow: run with -m slow")
    d = E.simulate_dive(1200.0, seed=4, mono="white", mono_var_scale=TRUE_MONO_SCALE, pixel_sd=TRUE_PIXEL_SD)
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    s = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                       d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var)
    init = FusionConfig(sonar_range_sd_m=0.05, sonar_bearing_sd_rad=math.radians(3.0))
    res = E.fit_variances(s, g, init, rtol=1e-4, atol=1e-4, max_steps=80)
    assert d.sonar_times.size >= 250
    ratio = np.array([float(v) for v in res.params[:5]]) / np.array(
        [TRUE_PIXEL_SD[0] ** 2, TRUE_PIXEL_SD[1] ** 2, TRUE_MONO_SCALE, 0.03 ** 2, math.radians(1.5) ** 2])
    assert np.all(np.abs(ratio - 1) <= 0.10), ratio


def test_fit_fusion_cli_pieces():
    import argparse

    from fishtrack.cli.fit_fusion import add_fit_fusion_parser

    parser = argparse.ArgumentParser(prog="fishtrack")
    add_fit_fusion_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["fit-fusion", "dive0", "--out", "p.json", "--fit", "pixel_var_u,accel_psd"])
    assert str(args.dive) == "dive0" and str(args.out) == "p.json" and callable(args.func)
    g = E.make_geometry(277.0, 159.5, 119.5)
    with pytest.raises(ValueError, match="no valid video frame"):
        fit_fusion_from_track(np.arange(5) / 30.0, np.full((5, 2), np.nan), np.zeros(5, bool), geometry=g)
    with pytest.raises(ValueError, match="unknown parameters"):
        s = E.build_stream(np.arange(3) / 30.0, np.full((3, 2), 100.0))
        E.fit_variances(s, g, fit=("pixel_sd",))


def test_fusion_params_file_round_trip(tmp_path):
    cfg = FusionConfig(pixel_sd_u_px=1.25, sonar_range_sd_m=0.02, velocity_tau_s=None)
    path = save_fusion_params(tmp_path / "p.json", cfg, {"nll": float("nan"), "steps": 3})
    assert load_fusion_params(path) == cfg
    doc = json.loads((tmp_path / "p.json").read_text())
    assert doc["fit"]["nll"] is None and doc["config"]["pixel_sd_u_px"] == 1.25
    doc["config"]["pixel_sd_uu_px"] = 1.0
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="bad.json.*unknown"):
        load_fusion_params(tmp_path / "bad.json")
    (tmp_path / "neg.json").write_text(json.dumps({"format": "fishtrack-fusion-params", "version": 1,
                                                   "config": {"pixel_sd_u_px": -1.0}}))
    with pytest.raises(ValueError, match="neg.json"):
        load_fusion_params(tmp_path / "neg.json")
    (tmp_path / "junk.json").write_text("{")
    with pytest.raises(ValueError, match="junk.json"):
        load_fusion_params(tmp_path / "junk.json")
    (tmp_path / "latin.json").write_bytes(b'{"format": "\xe9"}')  # not UTF-8
    with pytest.raises(ValueError, match="latin.json.*UTF-8"):
        load_fusion_params(tmp_path / "latin.json")
    with pytest.raises(TypeError):
        save_fusion_params(tmp_path / "x.json", {"pixel_sd_u_px": 1.0})
