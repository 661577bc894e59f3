"""Stage 2 compiled once (issue 14): the EKF's stream padded to fixed lengths.

References: the unpadded filter (``padding=None``) for every output column (the same empty
rows and flags; the numbers to 2 float32 steps, XLA's vector/scalar-tail rounding);
JAX's own compile counter (``jax.monitoring``'s backend-compile event) for "compiles
nothing"; the bucket lengths against their definition min_rows · 2^(j / steps).
"""

import math
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fishtrack
from fishtrack.core.config.batch import StreamPaddingConfig
from fishtrack.core.config.fusion import FusionConfig
from fishtrack.fusion import fuse
from fishtrack.sonar.contacts import SonarContact
from conftest import xla_default_level_env

SIZE = (160, 120)


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    return fishtrack.open_dive(fishtrack.make_dive(tmp_path_factory.mktemp("pad") / "d",
                                                   seconds=1.0, seed=2, size=SIZE))


def _measurements(dive, n):
    """Noisy truth positions and ranges (some frames invalid) and sonar contacts every 0.2 s."""
    rng = np.random.default_rng(7)
    t = dive.truth[:n]
    times = t["time_s"].astype(np.float64)
    xy = np.stack([t["x_px"], t["y_px"]], 1) + rng.normal(0, 1.5, (n, 2))
    valid = t["visible"].astype(bool) & (rng.random(n) > 0.2)
    rng_m = t["range_m"] * (1 + rng.normal(0, 0.05, n))
    mono = (rng_m, np.full(n, 0.02), np.full(n, 0.01))
    conf = rng.uniform(0.3, 1.0, n)
    k = np.arange(0, n, 6)
    contacts = [SonarContact(float(times[i] + 0.01), float(t["range_m"][i]),
                             float(t["bearing_rad"][i]), 0.05, 0.03, 0.9, int(j))
                for j, i in enumerate(k)]
    return times, xy, valid, mono, contacts, conf


def _fuse(dive, n, smooth, padding):
    times, xy, valid, mono, contacts, conf = _measurements(dive, n)
    diag = {}
    out = fuse(dive, times, xy, valid, mono, contacts, "ekf", smooth,
               FusionConfig.video_tracking(), None, confidence=conf, diagnostics=diag,
               padding=padding)
    return out, diag


def _at_the_users_level() -> bool:
    return os.environ.get("FISHTRACK_TEST_XLA_OPT") == "default"


def test_padded_stream_bit_for_bit_at_the_users_xla_level():
    """The comparison below, at XLA's default level, as users run it (at the test run's
    level 0, conftest, more values round apart). Bit for bit in every empty row and flag,
    to 2 float32 steps in the numbers (see below)."""
    if _at_the_users_level():
        pytest.skip("this run is already at the default level: the test below runs here")
    env = xla_default_level_env(dict(os.environ, JAX_PLATFORMS="cpu"))
    run = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:xdist", "-q", "-p", "no:cacheprovider",
                          f"{__file__}::test_padded_stream_gives_the_unpadded_result_bit_for_bit"],
                         capture_output=True, text=True, env=env, timeout=900, cwd=os.path.dirname(__file__))
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    assert "2 passed" in run.stdout, run.stdout[-2000:]


@pytest.mark.parametrize("smooth", [True, False])
def test_padded_stream_gives_the_unpadded_result_bit_for_bit(dive, smooth):
    if not _at_the_users_level():
        pytest.skip("compared at XLA's default level by "
                    "test_padded_stream_bit_for_bit_at_the_users_xla_level (a child process)")
    n = dive.n_frames
    plain, d_plain = _fuse(dive, n, smooth, None)
    padded, d_padded = _fuse(dive, n, smooth, StreamPaddingConfig(min_rows=256))
    assert plain.keys() == padded.keys()
    for k in plain:
        assert plain[k].shape == padded[k].shape == (n,), k
        a, b = np.asarray(plain[k]), np.asarray(padded[k])
        if a.dtype.kind != "f":
            np.testing.assert_array_equal(a, b, err_msg=k)
            continue
        # Same rows empty (NaN) in both; the numbers to 2 float32 steps: XLA compiles an
        # elementwise read-out of 30 and of 256 rows with different vector/scalar-tail splits,
        # and whether a multiply-add is fused differs between them, so one value can round
        # one step apart (seen on an AVX-512 host: range_m_sd[24] of 30, 3.7e-9 m).
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
        finite = np.isfinite(a)
        np.testing.assert_array_max_ulp(a[finite], b[finite], maxulp=2)
    assert np.isfinite(plain["range_m"]).any()
    assert d_plain == d_padded


def test_second_length_in_the_same_bucket_compiles_nothing(dive):
    from fishtrack.monocular import monocular_ranges

    padding = StreamPaddingConfig(min_rows=256)
    _fuse(dive, 20, True, padding)  # compiles the filter, smoother and read-outs once
    tail = np.full(20, 20.0)
    monocular_ranges(dive, tail, tail / 5, np.ones(20, bool), extent_px=tail * 3, padding=padding)
    compiles = []

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    def cache_listener(event, **kw):
        # A program the persistent cache (the test run's, tests/conftest.py) already holds is
        # loaded, not compiled: count the request too, so a hit cannot hide a recompilation.
        if event == "/jax/compilation_cache/compile_requests_use_cache":
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    jax.monitoring.register_event_listener(cache_listener)
    try:
        out, _ = _fuse(dive, dive.n_frames, True, padding)  # another length, same bucket
        tail = np.full(dive.n_frames, 20.0)
        monocular_ranges(dive, tail, tail / 5, np.ones(dive.n_frames, bool), extent_px=tail * 3, padding=padding)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
        jax.monitoring.unregister_event_listener(cache_listener)
    assert len(out["range_m"]) == dive.n_frames
    assert compiles == [], f"{len(compiles)} programs compiled for a second stream length"


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 10 ** 7), min_rows=st.integers(1, 5000), steps=st.integers(1, 8))
def test_bucket_holds_n_and_is_one_of_the_fixed_lengths(n, min_rows, steps):
    cfg = StreamPaddingConfig(min_rows=min_rows, steps_per_octave=steps)
    b = cfg.bucket(n)
    assert b >= n and b >= min_rows
    lengths = [min_rows] + [int(math.ceil(math.ceil(min_rows * 2 ** (j / steps)) / 64) * 64)
                            for j in range(1, 200)]
    assert b in lengths
    # the smallest length that holds n
    assert all(x < n for x in lengths if x < b)


def test_bad_padding_settings_are_refused():
    with pytest.raises(ValueError, match="min_rows must be >= 1"):
        StreamPaddingConfig(min_rows=0)
    with pytest.raises(ValueError, match="steps_per_octave must be >= 1"):
        StreamPaddingConfig(steps_per_octave=0)


def test_padded_monocular_ranges_equal_the_unpadded(dive):
    from fishtrack.monocular import box_monocular_ranges, monocular_ranges

    rng = np.random.default_rng(3)
    n = dive.n_frames
    tail = np.where(rng.random(n) > 0.3, rng.uniform(5, 40, n), np.nan)
    width = np.where(rng.random(n) > 0.3, rng.uniform(1, 6, n), np.nan)
    valid = rng.random(n) > 0.1
    pad = StreamPaddingConfig(min_rows=256)
    extent = np.where(rng.random(n) > 0.2, rng.uniform(20, 120, n), np.nan)  # the preset's tail + extent
    for a, b in zip(monocular_ranges(dive, tail, width, valid, extent_px=extent, padding=None),
                    monocular_ranges(dive, tail, width, valid, extent_px=extent, padding=pad)):
        assert a.shape == b.shape == (n,)
        np.testing.assert_array_equal(a, b)
    box_w = rng.uniform(20, 60, n)
    sd = rng.uniform(0, 0.1, n)
    for a, b in zip(box_monocular_ranges(dive, box_w, sd, (1, 2, 30, 12), valid, padding=None),
                    box_monocular_ranges(dive, box_w, sd, (1, 2, 30, 12), valid, padding=pad)):
        assert a.shape == b.shape == (n,)
        np.testing.assert_array_equal(a, b)
