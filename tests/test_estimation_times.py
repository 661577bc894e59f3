"""Times through the estimators: POSIX clock times (~1.8e9 s) must give the same track as
times from 0 (the float32 filters work relative to a float64 origin), and a track that is
all NaN is an error that names its cause. Reference: the synthetic dive's truth and the same
dive with its times starting at 0."""

import numpy as np
import pytest

from fishtrack_jax import estimation as E

POSIX_T0 = 1_797_768_000.0  # 2026-12-20 as POSIX seconds


@pytest.fixture(scope="module")
def dive():
    return E.simulate_dive(20.0, seed=3)


def _stream(d, shift=0.0, sonar_shift=None):
    sonar_shift = shift if sonar_shift is None else sonar_shift
    return E.build_stream(d.video_times + shift, d.video_xy, d.video_valid, d.sonar_times + sonar_shift,
                          d.sonar_range, d.sonar_bearing, mono_range=d.mono_range,
                          mono_range_var=d.mono_range_var_pixel)


def test_build_stream_keeps_a_float64_origin(dive):
    s = _stream(dive, POSIX_T0)
    assert s.time_origin_s == POSIX_T0 + min(dive.video_times.min(), dive.sonar_times.min())
    t = np.asarray(s.times, np.float64) + s.time_origin_s
    want = np.sort(np.concatenate([dive.video_times, dive.sonar_times])) + POSIX_T0
    np.testing.assert_allclose(t, want, rtol=0, atol=1e-5)  # float32 alone: 128 s steps
    assert E.build_stream([5.0], [[1.0, 2.0]], time_origin_s=1.0).times[0] == 4.0


def test_posix_times_give_the_same_track(dive):
    geometry = E.make_geometry(dive.focal_px, dive.cx, dive.cy)
    n = dive.video_times.size
    est0, _, _ = E.run_ekf(_stream(dive), geometry, n_frames=n, smooth=True)
    est1, _, _ = E.run_ekf(_stream(dive, POSIX_T0), geometry, n_frames=n, smooth=True)
    assert np.asarray(est1.time).dtype == np.float64
    np.testing.assert_allclose(est1.time, dive.video_times + POSIX_T0, rtol=0, atol=1e-5)
    ok = np.asarray(est0.valid)
    assert ok.mean() > 0.9 and np.array_equal(np.asarray(est1.valid), ok)
    np.testing.assert_allclose(np.asarray(est1.range_m)[ok], np.asarray(est0.range_m)[ok], atol=1e-3)
    # and both are the dive's truth to within the filter's own error
    err = np.abs(np.asarray(est1.range_m)[ok] - dive.truth_range[ok])
    assert np.median(err) < 0.05


def test_hold_last_with_posix_times(dive):
    geometry = E.make_geometry(dive.focal_px, dive.cx, dive.cy)
    args = dict(mono_range=dive.mono_range, mono_range_var=dive.mono_range_var, geometry=geometry)
    a = E.hold_last_estimates(dive.video_times, dive.video_xy, dive.video_valid, dive.sonar_times,
                              dive.sonar_range, **args)
    b = E.hold_last_estimates(dive.video_times + POSIX_T0, dive.video_xy, dive.video_valid,
                              dive.sonar_times + POSIX_T0, dive.sonar_range, **args)
    np.testing.assert_allclose(b.time, dive.video_times + POSIX_T0, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(b.sensors), np.asarray(a.sensors))
    np.testing.assert_allclose(np.asarray(b.range_m), np.asarray(a.range_m), atol=1e-4)


def test_unaligned_clocks_are_reported(dive):
    # Video from 0, sonar on the POSIX clock (no time offset applied): the sonar rows would
    # all come after the last frame and be of no use; the stream says why.
    with pytest.warns(UserWarning, match=r"do not overlap the video times.*sonar\.time_offset_s"):
        _stream(dive, 0.0, sonar_shift=POSIX_T0)


def test_all_nan_is_an_error_naming_the_cause(dive):
    geometry = E.make_geometry(float("nan"), dive.cx, dive.cy)
    with pytest.raises(ValueError, match=r"run_ekf: every estimate is NaN \(600 frames\): the filtered state "
                                         r"first became NaN at row 0 \(camera, time 0 s"):
        E.run_ekf(_stream(dive), geometry, n_frames=dive.video_times.size)
    with pytest.raises(ValueError, match="hold_last_estimates: every estimate is NaN"):
        E.hold_last_estimates(dive.video_times, dive.video_xy, dive.video_valid, dive.sonar_times,
                              dive.sonar_range, geometry=geometry)
