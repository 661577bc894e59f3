"""Issue 12, round 13: the predicted tail length's relative sd (``FusionConfig.tail_length_rel_sd``)
and its fit, the forward axis's own process noise (``accel_psd_forward_ratio``), and the
calibration's range scale on the monocular log-range bias. Each against float64 references or
exact synthetic truth."""

from __future__ import annotations

import types

import numpy as np
import pytest

from fishtrack.core.config.camera import FishPrior
from fishtrack.core.config.fusion import FusionConfig

FOCAL_PX = 200.0


def _dive():
    return types.SimpleNamespace(metadata=types.SimpleNamespace(
        fish=FishPrior(), camera=types.SimpleNamespace(focal_px=FOCAL_PX)))


def test_relative_tail_sd_enters_the_monocular_variance():
    from fishtrack.monocular import monocular_ranges, tail_length_sd

    span = np.array([8.0, 12.0, 20.0, 31.5, np.nan])
    cfg = FusionConfig(tail_length_offset_px=1.0, tail_length_per_span_px=0.9, tail_length_sd_px=1.5,
                       tail_length_rel_sd=0.2)
    rng, _, var_pix = monocular_ranges(_dive(), span, np.full(span.size, np.nan), np.ones(span.size, bool), cfg,
                                       padding=None)
    l = 1.0 + 0.9 * span
    ok = np.isfinite(l)
    d = FOCAL_PX * FishPrior().tail_length_m / l
    sd_l = np.sqrt((1.5 * 0.9) ** 2 + (0.2 * l) ** 2)  # float64 reference
    np.testing.assert_allclose(rng[ok], d[ok], rtol=1e-5)
    np.testing.assert_allclose(var_pix[ok], (d[ok] * sd_l[ok] / l[ok]) ** 2, rtol=1e-4)
    np.testing.assert_allclose(tail_length_sd(cfg, l[ok]), sd_l[ok], rtol=1e-12)
    # on long tails the relative part dominates: the range's relative sd tends to r
    assert np.sqrt(var_pix[3]) / rng[3] == pytest.approx(np.hypot(1.35 / l[3], 0.2), rel=1e-4)
    # 0 (the default) is the fixed pixel sd alone, as before
    plain = monocular_ranges(_dive(), span, np.full(span.size, np.nan), np.ones(span.size, bool),
                             FusionConfig(tail_length_offset_px=1.0, tail_length_per_span_px=0.9,
                                          tail_length_sd_px=1.5), padding=None)[2]
    np.testing.assert_allclose(plain[ok], (d[ok] * 1.35 / l[ok]) ** 2, rtol=1e-4)


def test_bad_relative_sd_and_forward_ratio_are_named():
    with pytest.raises(ValueError, match="FusionConfig.tail_length_rel_sd must be >= 0"):
        FusionConfig(tail_length_rel_sd=-0.1)
    with pytest.raises(ValueError, match="FusionConfig.accel_psd_forward_ratio must be positive"):
        FusionConfig(accel_psd_forward_ratio=0.0)


def test_fit_recovers_a_known_relative_sd():
    from benchmarks.calibrate_fusion import fit_tail_span

    rng = np.random.default_rng(13)
    span = rng.uniform(8.0, 40.0, 2000)
    # the true length: a known predictor with a multiplicative (relative) error of sd 0.12
    true = (1.0 + 0.85 * span) * np.exp(rng.normal(0.0, 0.12, span.size))
    fit = fit_tail_span(span, true)
    assert fit["tail_length_rel_sd"] == pytest.approx(0.12, rel=0.1)
    # the same relative spread on short and long tails (what makes it a relative sd)
    lo, hi = span < 15, span > 30
    pred = fit["tail_length_offset_px"] + fit["tail_length_per_span_px"] * span
    r = np.log(true / pred)
    assert np.std(r[lo]) == pytest.approx(np.std(r[hi]), rel=0.2)


def _cv_q(dt, q, tau=None):
    # float64 reference: one axis's white-acceleration Q (the constant-velocity model)
    return q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])


def test_forward_ratio_scales_only_the_forward_axis():
    import jax.numpy as jnp

    from fishtrack_jax.estimation.motion import process_noise
    from fishtrack_jax.estimation.params import params_from_config

    dt, q, xc, r = 0.2, 0.01, 1.6, 4.0
    x = jnp.asarray([0.1, -0.05, xc, 0.0, 0.0, 0.0, 0.0], jnp.float32)
    cfg = FusionConfig(accel_psd_m2ps3=q, accel_psd_forward_ratio=r, velocity_tau_s=None)
    p = params_from_config(cfg)
    assert float(p.accel_forward_ratio) == r
    Q = np.asarray(process_noise(dt, p.accel_psd, x, "cv_image", None, p), np.float64)
    # state order (a, b, X', ȧ, ḃ, Ẋ', s): axis i is (i, i + 3)
    for axis, qa in ((0, q / xc ** 2), (1, q / xc ** 2), (2, r * q)):
        sub = Q[np.ix_([axis, axis + 3], [axis, axis + 3])]
        np.testing.assert_allclose(sub, _cv_q(dt, qa), rtol=1e-5)
    assert Q[6, 6] == 0.0  # κ has no process noise
    # ratio 1 (the default) is the model before: q on X'
    Q1 = np.asarray(process_noise(dt, p.accel_psd, x, "cv_image", None, params_from_config(
        FusionConfig(accel_psd_m2ps3=q, velocity_tau_s=None))), np.float64)
    np.testing.assert_allclose(Q1[np.ix_([2, 5], [2, 5])], _cv_q(dt, q), rtol=1e-5)
    np.testing.assert_allclose(Q1[np.ix_([0, 3], [0, 3])], Q[np.ix_([0, 3], [0, 3])], rtol=1e-6)


def test_fitted_ratio_round_trips_through_the_config():
    from fishtrack_jax.estimation.fitting import config_with_params
    from fishtrack_jax.estimation.params import params_from_config

    cfg = FusionConfig(accel_psd_forward_ratio=6.5, accel_psd_m2ps3=0.004)
    back = config_with_params(FusionConfig(), params_from_config(cfg))
    assert back.accel_psd_forward_ratio == pytest.approx(6.5, rel=1e-6)
    assert back.accel_psd_m2ps3 == pytest.approx(0.004, rel=1e-6)


def test_range_scale_widens_the_monocular_bias_too():
    from benchmarks.calibrate_fusion import inflated

    cfg = FusionConfig(mono_bias=True, mono_bias_sd=0.1, mono_range_var_scale=2.0, pixel_sd_u_px=1.0,
                       pixel_sd_v_px=0.5)
    out = inflated(cfg, {"pixel_u": 3.0, "pixel_v": 2.0, "mono": 1.5})
    assert out.mono_range_var_scale == pytest.approx(2.0 * 1.5 ** 2)
    assert out.mono_bias_sd == pytest.approx(0.15)
    assert (out.pixel_sd_u_px, out.pixel_sd_v_px) == pytest.approx((3.0, 1.0))
    # without the bias state its sd is not the range's (it is not used)
    plain = inflated(FusionConfig(mono_bias_sd=0.1), {"pixel_u": 1.0, "pixel_v": 1.0, "mono": 1.5})
    assert plain.mono_bias_sd == pytest.approx(0.1)


def _short_reference(labels, n_min, causal):
    # float-free reference loop: a frame is short when its tracklet has < n_min frames
    # (causal: counted up to and including it)
    out = np.zeros(len(labels), bool)
    for i, lab in enumerate(labels):
        if lab < 0 or n_min <= 1:
            continue
        pool = labels[: i + 1] if causal else labels
        out[i] = np.sum(pool == lab) < n_min
    return out


@pytest.mark.parametrize("causal", [False, True])
def test_short_tracklet_frames_match_a_loop(causal):
    from fishtrack_jax.estimation.identity import short_tracklet_frames

    rng = np.random.default_rng(3)
    labels = rng.integers(-1, 6, 200)
    for n_min in (0, 1, 2, 5, 40):
        np.testing.assert_array_equal(short_tracklet_frames(labels, n_min, causal=causal),
                                      _short_reference(labels, n_min, causal))


def test_a_two_frame_jump_is_left_out_and_the_fish_kept():
    from fishtrack_jax.estimation.identity import short_tracklet_frames, video_tracklets

    # a fish moving slowly across a 320 px frame, and two frames 90 px away (the other fish)
    n = 60
    t = np.arange(n) / 30.0
    xy = np.stack([100.0 + 20.0 * t, np.full(n, 120.0)], axis=1)
    xy[30:32, 0] += 90.0
    valid = np.ones(n, bool)
    labels = video_tracklets(t, xy, valid, 320.0, FusionConfig())
    short = short_tracklet_frames(labels, 3)
    assert np.flatnonzero(short).tolist() == [30, 31]
    # online the fish's first two frames are short too (its length not known yet)
    assert np.flatnonzero(short_tracklet_frames(labels, 3, causal=True)).tolist() == [0, 1, 30, 31]
    with pytest.raises(ValueError, match="FusionConfig.tracklet_min_frames must be >= 0"):
        FusionConfig(tracklet_min_frames=-1)
