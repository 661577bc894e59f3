"""The tail's length predicted from the Gabor path's tail span (issue 12, round 12):
``FusionConfig.tail_length_offset_px`` / ``tail_length_per_span_px`` in the monocular range,
and their fit in ``benchmarks.calibrate_fusion`` (Theil–Sen on exact synthetic truth)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from fishtrack.core.config.camera import FishPrior
from fishtrack.core.config.fusion import FusionConfig

FOCAL_PX = 200.0


def _dive():
    # what monocular_ranges reads of a dive: the focal length and the fish prior
    return types.SimpleNamespace(metadata=types.SimpleNamespace(
        fish=FishPrior(), camera=types.SimpleNamespace(focal_px=FOCAL_PX)))


def test_the_range_divides_the_length_predicted_from_the_span():
    from fishtrack.monocular import monocular_ranges

    span = np.array([8.0, 12.0, 20.0, 31.5, 2.0, np.nan])
    cfg = FusionConfig(tail_length_offset_px=-2.5, tail_length_per_span_px=1.2, tail_length_sd_px=2.0)
    rng, _, var_pix = monocular_ranges(_dive(), span, np.full(span.size, np.nan), np.ones(span.size, bool), cfg,
                                       padding=None)
    # float64 reference, eq. 5.10 on l = a + b · span; its pixel variance (d · b·σ / l)²
    l = -2.5 + 1.2 * span
    ok = np.isfinite(l) & (l > 0)
    want = FOCAL_PX * FishPrior().tail_length_m / l
    np.testing.assert_allclose(rng[ok], want[ok], rtol=1e-5)
    np.testing.assert_allclose(var_pix[ok], (want[ok] * (2.0 * 1.2) / l[ok]) ** 2, rtol=1e-4)
    # a predicted length ≤ 0 measures nothing (NaN, not a negative range)
    assert not ok[4]
    assert np.all(np.isnan(rng[~ok]))
    # the default is the thesis's l = span
    plain = monocular_ranges(_dive(), span, np.full(span.size, np.nan), np.ones(span.size, bool), FusionConfig(),
                             padding=None)[0]
    np.testing.assert_allclose(plain[:5], FOCAL_PX * FishPrior().tail_length_m / span[:5], rtol=1e-5)


def test_gain_must_be_positive():
    with pytest.raises(ValueError, match="FusionConfig.tail_length_per_span_px must be positive"):
        FusionConfig(tail_length_per_span_px=0.0)


def test_fit_recovers_a_known_predictor_despite_outliers():
    from benchmarks.calibrate_fusion import fit_tail_span

    rng = np.random.default_rng(5)
    span = rng.uniform(10.0, 40.0, 800)
    true = 1.0 + 0.85 * span + rng.normal(0.0, 0.8, span.size)
    bad = rng.random(span.size) < 0.1  # a line that caught a fin: the span far too long
    true[bad] -= rng.uniform(5.0, 12.0, bad.sum())
    fit = fit_tail_span(span, true)
    assert fit["tail_length_per_span_px"] == pytest.approx(0.85, abs=0.02)
    assert fit["tail_length_offset_px"] == pytest.approx(1.0, abs=0.4)
    assert abs(fit["median_rel_bias_after"]) < 0.01 < abs(fit["median_rel_bias_before"])


def test_fit_needs_frames():
    from benchmarks.calibrate_fusion import fit_tail_span

    with pytest.raises(ValueError, match="fit_tail_span: needs at least 10 on-fish frames, got 3"):
        fit_tail_span(np.ones(3), np.ones(3))
