"""The tracker's log-width Kalman update against filterpy, and its variance staying >= 0."""

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from fishtrack.tracking.motion_filter import FishMotionFilter


def _filter(sp):
    f = FishMotionFilter((10.0, 10.0), (40.0, 20.0), velocity_sd=2.0, velocity_noise=0.5)
    f.sp = np.array(sp, dtype=np.float64)
    return f


def test_log_width_update_equals_filterpy():
    f = _filter([[4e-3, 1e-4], [1e-4, 2e-4]])
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = f.s.reshape(2, 1).copy()
    kf.P = f.sp.copy()
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[2.5e-3]])
    z = math.log(44.0)
    f.update_log_width(z, 2.5e-3)
    kf.update(np.array([[z]]))
    np.testing.assert_allclose(f.s, kf.x.ravel(), rtol=1e-12)
    np.testing.assert_allclose(f.sp, kf.P, rtol=1e-9, atol=1e-15)


def test_log_width_variance_stays_non_negative_with_sure_measurements():
    # a measurement far surer than the state, many times over: the variance must not
    # round below zero (sqrt(log_size_var) is taken for every tracked frame)
    f = _filter([[1.0, 0.3], [0.3, 0.2]])
    for i in range(200):
        f.update_log_width(math.log(40.0 + i % 3), 1e-18)
        assert f.log_size_var >= 0.0
        math.sqrt(f.log_size_var)
        f.sp = f.sp + np.diag([1e-3, 1e-4])


def test_log_width_update_with_zero_prior_and_zero_noise_is_a_no_op():
    f = _filter([[0.0, 0.0], [0.0, 1e-4]])
    s0 = f.s.copy()
    f.update_log_width(math.log(50.0), 0.0)
    np.testing.assert_array_equal(f.s, s0)


def test_reset_keeps_the_size_covariance_positive_semidefinite():
    f = _filter([[4e-3, 1.5e-3], [1.5e-3, 1e-3]])
    f.reset((30.0, 30.0), (50.0, 25.0), velocity_sd=2.0)
    for i in range(50):
        f.predict()
        f.update_log_width(math.log(50.0 + i % 4), 1e-6 if i % 2 else 1e-2)
        assert np.linalg.eigvalsh(f.sp).min() >= -1e-15
        assert f.log_size_var >= 0.0


def test_hold_width_keeps_the_size_and_stops_its_growth():
    f = FishMotionFilter((50.0, 50.0), (40.0, 20.0), velocity_sd=1.0, velocity_noise=0.1)
    f.s[1] = 0.08  # growing 8 % a frame (log rate), as a coasting box did
    f.predict(None)
    assert f.size[0] > 43.0
    f.hold_width(44.0)
    for _ in range(20):
        f.predict(None)
    assert math.isclose(f.size[0], 44.0, rel_tol=1e-9)
