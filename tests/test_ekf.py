"""EKF / RTS smoother / hold-last rule: filterpy references, synthetic dives with truth, bad input."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter
from scipy.stats import chi2

from fishtrack.core.config import FusionConfig
from fishtrack_jax import estimation as E

from _ekf_reference import CAM_T, NumpySensors, cv_process_noise, float64_stream, residual


# --- independent numpy float64 models (measurements: tests/_ekf_reference.py) ---
def _np_F(dt):
    f = np.eye(7)  # position, velocity, log fish-size scale (constant)
    f[:3, 3:6] = dt * np.eye(3)
    return f


def _np_Q(dt, q):
    return cv_process_noise(dt, q, 7)


@pytest.fixture(scope="module")
def dive60():
    return E.simulate_dive(60.0, seed=1)


# --- filterpy references ---------------------------------------------------------------------
def test_linear_cv_matches_filterpy_kalman_filter_and_rts():
    rng = np.random.default_rng(0)
    n = 120
    times = np.cumsum(rng.uniform(0.005, 0.3, n))
    times[40] = times[39]  # a zero interval
    z = rng.normal(size=(n, 3))
    a = rng.normal(size=(n, 3, 3)) * 0.3
    r = a @ np.transpose(a, (0, 2, 1)) + 0.2 * np.eye(3)
    valid = rng.uniform(size=n) > 0.1
    q = 0.3
    x0 = np.array([1.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    p0 = np.diag([1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.01])
    with jax.enable_x64(True):
        stream = E.MeasurementStream(jnp.asarray(times), jnp.full(n, E.KIND_CAMERA_RANGE, jnp.int32),
                                     jnp.asarray(z), jnp.asarray(r), jnp.asarray(valid),
                                     jnp.arange(n, dtype=jnp.int32), jnp.full(n, -1, jnp.int32))
        g = E.make_geometry(300.0, 160.0, 120.0, dtype=jnp.float64)
        params = E.FusionParams(*[jnp.asarray(v, jnp.float64) for v in (1.0, 1.0, 1.0, 1.0, 1.0, q)])
        out = E.ekf_filter(stream, g, params, jnp.asarray(x0), jnp.asarray(p0), use_gate=False,
                           measure_fn=lambda x, kind, geom: x[:3], model="cv")
        sm = E.rts_smooth(out)
        xs, ps = np.asarray(out.x), np.asarray(out.P)
        xsm, psm = np.asarray(sm.x), np.asarray(sm.P)
        ll = float(jnp.sum(out.loglik))
    kf = KalmanFilter(dim_x=7, dim_z=3)
    kf.x, kf.P, kf.H = x0.copy(), p0.copy(), np.hstack([np.eye(3), np.zeros((3, 4))])
    t = times[0]
    ref_x, ref_p, fs, qs, ref_ll = [], [], [], [], 0.0
    for k in range(n):
        dt = times[k] - t
        t = times[k]
        kf.F, kf.Q = _np_F(dt), _np_Q(dt, q)
        kf.predict()
        if valid[k]:
            kf.update(z[k], R=r[k])
            ref_ll += kf.log_likelihood
        ref_x.append(kf.x.copy())
        ref_p.append(kf.P.copy())
        fs.append(kf.F.copy())
        qs.append(kf.Q.copy())
    np.testing.assert_allclose(xs, np.array(ref_x), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ps, np.array(ref_p), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ll, ref_ll, rtol=1e-8)
    rx, rp, _, _ = kf.rts_smoother(np.array(ref_x), np.array(ref_p), np.array(fs), np.array(qs))
    np.testing.assert_allclose(xsm, rx, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(psm, rp, rtol=1e-6, atol=1e-9)


def test_ekf_matches_filterpy_extended_kalman_filter(dive60):
    d = E.simulate_dive(12.0, seed=3, camera_T=tuple(CAM_T))
    model = NumpySensors(d.focal_px, d.cx, d.cy)
    cfg = FusionConfig(motion_model="cv", velocity_tau_s=None, use_gate=False)
    with jax.enable_x64(True):
        g, s, params, x0, p0 = float64_stream(d, cfg)
        x0 = x0.at[:3].set(jnp.asarray(d.truth_p_b[0]) + 0.1).at[6].set(0.05)
        out = E.ekf_filter(s, g, params, x0, p0, use_gate=False, model="cv")
        got_x, got_p = np.asarray(out.x), np.asarray(out.P)
        t, kind, z, r, ok = (np.asarray(a) for a in (s.times, s.kind, s.z, s.R, s.valid))
        x0, p0 = np.asarray(x0), np.asarray(p0)
    assert (kind == E.KIND_SONAR).sum() >= 2 and (kind == E.KIND_CAMERA_RANGE).sum() > 50
    ekf = ExtendedKalmanFilter(dim_x=7, dim_z=3)
    ekf.x, ekf.P = x0.copy(), p0.copy()
    clock = t[0]
    ref_x, ref_p = [], []
    for k in range(t.size):
        dt = t[k] - clock
        clock = t[k]
        ekf.F, ekf.Q = _np_F(dt), _np_Q(dt, cfg.accel_psd_m2ps3)
        ekf.predict()
        if ok[k]:
            m = 3 if kind[k] == E.KIND_CAMERA_RANGE else 2
            ekf.update(z[k, :m], lambda x, kk=kind[k]: model.H(x, kk), lambda x, kk=kind[k]: model.h(x, kk),
                       R=r[k, :m, :m], residual=residual(kind[k]))
        ref_x.append(ekf.x.copy())
        ref_p.append(ekf.P.copy())
    np.testing.assert_allclose(got_x, np.array(ref_x), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(got_p, np.array(ref_p), rtol=1e-6, atol=1e-10)


# --- synthetic dives with truth --------------------------------------------------------------
def _rmse(est, d, start):
    sl = slice(start, None)
    r = np.asarray(est.range_m)[sl] - d.truth_range[sl]
    b = np.asarray(est.bearing_rad)[sl] - d.truth_bearing[sl]
    z = np.asarray(est.depth_m)[sl] - d.truth_depth[sl]
    return tuple(float(np.sqrt(np.mean(a ** 2))) for a in (r, b, z))


def _nees_fraction(est, d, start):
    e = np.asarray(est.position_b, np.float64)[start:] - d.truth_p_b[start:]
    p = np.asarray(est.position_cov_b, np.float64)[start:]
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(p), e)
    return float(np.mean(nees <= chi2.ppf(0.95, 3))), float(np.mean(nees))


@pytest.fixture(scope="module")
def ekf_runs(dive60):
    d = dive60
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    n = d.video_times.size
    # The EKF carries the size prior as its log-size state: it takes the pixel part of the
    # monocular variance (scaling.MonocularRange.var_pixel_m2).
    full = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                          d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var_pixel)
    # A fish 8 % larger than the size prior (about 1σ of §5.4's tail prior): a monocular bias.
    big = E.simulate_dive(60.0, seed=1, fish_size_scale=1.08)
    full_big = full._replace(z=jnp.asarray(E.build_stream(
        big.video_times, big.video_xy, big.video_valid, big.sonar_times, big.sonar_range, big.sonar_bearing,
        mono_range=big.mono_range, mono_range_var=big.mono_range_var_pixel).z))
    assert np.array_equal(big.sonar_times, d.sonar_times)
    # Same shapes for every case (one compilation): drop a sensor by its rows' kind / valid.
    no_sonar = full.valid & (full.kind != E.KIND_SONAR)
    streams = {
        "sonar+mono": full,
        "sonar": full._replace(kind=jnp.where(full.kind == E.KIND_CAMERA_RANGE, E.KIND_CAMERA, full.kind)),
        "mono": full._replace(valid=no_sonar),
        "big sonar+mono": full_big,
        "big mono": full_big._replace(valid=no_sonar),
    }
    runs = {}
    compiled_before = E.ekf_filter._cache_size()
    for name, s in streams.items():
        f, out, sm = E.run_ekf(s, g, FusionConfig(), n_frames=n, smooth=False)
        runs[name] = (f, E.frame_estimates(s, out, g, E.rts_smooth(out), n_frames=n, model="cv_image"), out)
    # Five streams of one shape, different values and sensors: at most one compilation.
    assert E.ekf_filter._cache_size() - compiled_before <= 1
    return d, g, runs


def test_ekf_rmse_targets_and_consistency(ekf_runs):
    d, _, runs = ekf_runs
    start = 150  # 5 s: the first sonar contact and the filter's convergence
    deg = math.radians(1.0)
    # With sonar (and the video's monocular range): the targets.
    for name in ("sonar+mono", "sonar"):
        filt, smooth, out = runs[name]
        assert bool(np.all(np.asarray(smooth.valid)[start:]))
        r, b, z = _rmse(smooth, d, start)
        assert r <= 0.05 and b <= deg and z <= 0.02, (name, r, b, z)
        assert np.any(np.asarray(filt.sensors) & E.SENSOR_SONAR)
    r, b, z = _rmse(runs["sonar+mono"][0], d, start)  # online filter
    assert r <= 0.05 and b <= deg, (r, b)
    # Velocity (body frame) is estimated too.
    for est, bound in ((runs["sonar+mono"][0], 0.05), (runs["sonar+mono"][1], 0.03)):
        v = np.asarray(est.velocity_b)[start:] - d.truth_v_b[start:]
        assert np.all(np.sqrt(np.mean(v ** 2, axis=0)) <= bound), np.sqrt(np.mean(v ** 2, axis=0))
    r, b, _ = _rmse(runs["sonar"][0], d, start)  # online, sonar the only range: stale between sweeps
    assert r <= 0.15 and b <= deg, (r, b)
    # Monocular only: ≤ 15 % of the range (also for a fish 8 % off the size prior).
    for name in ("mono", "big mono"):
        for est in runs[name][:2]:
            r, b, _ = _rmse(est, d, start)
            assert r <= 0.15 * float(np.mean(d.truth_range)) and b <= deg, (name, r)
    # With the sonar, the fish's size (the monocular bias) is estimated: back to the target.
    big = runs["big sonar+mono"][0]
    r, _, _ = _rmse(big, d, start)
    assert r <= 0.05, r
    k = np.asarray(big.size_scale)[-1]
    assert abs(k - 1.08) <= 3 * float(np.asarray(big.size_scale_sd)[-1]) and abs(k - 1.08) < 0.03, k
    k = np.asarray(runs["big mono"][0].size_scale)[-1]
    assert abs(k - 1.0) < 1e-3  # nothing informs the size without the sonar
    # Consistency: the truth inside the 95 % region about 95 % of the time.
    for name in ("sonar+mono", "sonar", "mono", "big sonar+mono", "big mono"):
        frac, mean = _nees_fraction(runs[name][0], d, start)
        assert 0.90 <= frac <= 0.995 and 1.0 <= mean <= 5.0, (name, frac, mean)


def test_hold_last_rule_rmse(ekf_runs):
    d, g, _ = ekf_runs
    start = 150
    with_sonar = E.hold_last_estimates(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                                       mono_range=d.mono_range, mono_range_var=d.mono_range_var, geometry=g)
    mono = E.hold_last_estimates(d.video_times, d.video_xy, d.video_valid, mono_range=d.mono_range,
                                 mono_range_var=d.mono_range_var, geometry=g)
    no_range = E.hold_last_estimates(d.video_times, d.video_xy, d.video_valid, geometry=g)
    r, b, z = _rmse(with_sonar, d, start)
    # Stale held ranges (range rate up to 7 cm/s, 4 s sweeps) cost more than the EKF.
    assert r <= 0.10 and b <= math.radians(1.0) and z <= 0.02, (r, b, z)
    assert np.all(np.asarray(with_sonar.sensors)[start:] & E.SENSOR_SONAR)
    r, b, _ = _rmse(mono, d, start)
    assert r <= 0.15 * float(np.mean(d.truth_range))
    assert not np.any(np.asarray(no_range.valid))  # SIFT-only video cannot range (§5.3.3)
    frac, _ = _nees_fraction(with_sonar, d, start)
    assert 0.85 <= frac <= 1.0, frac


# --- bad input -------------------------------------------------------------------------------
def test_bad_input_gap_outliers_nan_clock_jump():
    d = E.simulate_dive(90.0, seed=5)
    n = d.video_times.size
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    keep = (d.sonar_times < 15.0) | (d.sonar_times > 75.0)  # a minute without sonar
    st, sr, sb = d.sonar_times[keep], d.sonar_range[keep].copy(), d.sonar_bearing[keep].copy()
    late = np.nonzero(st > 75.0)[0]
    sr[late[1]] += 1.5  # one sonar outlier
    xy = d.video_xy.copy()
    valid = d.video_valid.copy()
    xy[300:310] += 60.0  # a burst of video outliers (10 frames)
    xy[400:405] = np.nan  # NaN pixels in frames marked valid
    valid[400:405] = True
    mono = d.mono_range.copy()
    mono[15 * 30:75 * 30] = np.nan  # ... and no monocular range either: no range at all
    mono[500:503] = np.nan
    s = E.build_stream(d.video_times, xy, valid, st, sr, sb, mono_range=mono, mono_range_var=d.mono_range_var)
    # The logger's clock jumps back 3 s at video frame 2000 (rows stay in logged order).
    first = int(np.nonzero(np.asarray(s.frame) == 2000)[0][0])
    s = s._replace(times=s.times.at[first:].add(-3.0))
    est, out, _ = E.run_ekf(s, g, FusionConfig(), n_frames=n)
    for a in est:
        assert np.all(np.isfinite(np.asarray(a)[np.asarray(est.valid)]))
    assert np.all(np.isfinite(np.asarray(out.x))) and np.all(np.isfinite(np.asarray(out.P)))
    flags = np.asarray(out.flags)
    frame = np.asarray(s.frame)
    contact = np.asarray(s.contact)
    row = {f: i for i, f in enumerate(frame) if f >= 0}
    assert all(flags[row[f]] & E.FLAG_NAN for f in range(400, 405))
    assert sum(bool(flags[row[f]] & E.FLAG_GATED) for f in range(300, 310)) >= 8
    outlier_row = int(np.nonzero(contact == late[1])[0][0])
    assert flags[outlier_row] & E.FLAG_GATED
    assert flags[row[2000]] & E.FLAG_CLOCK_BACKWARDS
    assert np.all(np.asarray(out.dt) >= 0)
    # During the gap the range uncertainty grows honestly (no range sensor at all).
    sd = np.asarray(est.range_sd_m)
    assert sd[70 * 30] > 3 * sd[14 * 30]
    # The sonar's return after the gap (and the outlier) brings the range back.
    t_after = int(85 * 30)
    rerr = abs(float(est.range_m[t_after]) - d.truth_range[t_after])
    assert rerr < 0.15, rerr
