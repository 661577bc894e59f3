"""fit-fusion per recording (issue 12): dives simulated with known measurement noise
(``fishtrack_jax.estimation.simulate``, no video): the fit recovers the noise within its
reported standard errors, and says so — keeping the starting preset — where a recording
cannot determine a parameter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig

E = pytest.importorskip("fishtrack_jax.estimation")

#: The noise the dives are simulated with (and the fit must find); starting values are off.
TRUE = {"pixel_var_u": 3.0 ** 2, "pixel_var_v": 1.5 ** 2, "mono_var_scale": 2.0,
        "sonar_range_var": 0.05 ** 2, "sonar_bearing_var": math.radians(2.0) ** 2}
INIT = FusionConfig(pixel_sd_u_px=2.0, pixel_sd_v_px=2.0, mono_range_var_scale=1.0,
                    sonar_range_sd_m=0.03, sonar_bearing_sd_rad=math.radians(1.5))


def _dive(seed: int, seconds: float):
    return E.simulate_dive(seconds, seed=seed, pixel_sd=(3.0, 1.5), sonar_range_sd=0.05,
                           sonar_bearing_sd=math.radians(2.0), mono="white", mono_var_scale=2.0)


def _fit(d, n_contacts: int | None = None, fit=None):
    from fishtrack.cli.fit_fusion import fit_fusion_from_track

    g = E.make_geometry(d.focal_px, d.cx, d.cy,
                        camera_mounting=E.mounting(d.camera_T, (0.0, 0.0, 0.0)),
                        sonar_mounting=E.mounting(d.sonar_T, (0.0, 0.0, 0.0)))
    c = slice(None) if n_contacts is None else slice(0, n_contacts)
    return fit_fusion_from_track(d.video_times, d.video_xy, d.video_valid, d.sonar_times[c], d.sonar_range[c],
                                 d.sonar_bearing[c], geometry=g, mono_range=d.mono_range,
                                 mono_range_var=d.mono_range_var, init=INIT, fit=fit)


@pytest.mark.slow  # two fits and two float64 Hessians: compile-bound, minutes on a loaded 2-core CPU
def test_few_contacts_are_poorly_determined_and_keep_the_preset():
    d = _dive(5, 20.0)
    config, diag = _fit(d, n_contacts=3,
                        fit=("pixel_var_u", "pixel_var_v", "sonar_range_var", "sonar_bearing_var"))
    assert {"sonar_range_var", "sonar_bearing_var"} <= set(diag["poorly_determined"])
    assert "poorly determined" in diag["message"] and "sonar_range_var" in diag["message"]
    # kept: the starting values, not whatever three contacts suggest
    assert config.sonar_range_sd_m == pytest.approx(INIT.sonar_range_sd_m, rel=1e-6)
    assert config.sonar_bearing_sd_rad == pytest.approx(INIT.sonar_bearing_sd_rad, rel=1e-6)
    # the pixel noise (600 frames) is determined, and found within 15 %
    assert "pixel_var_u" in diag["fitted"]
    assert config.pixel_sd_u_px == pytest.approx(3.0, rel=0.15)
    assert config.pixel_sd_v_px == pytest.approx(1.5, rel=0.15)


@pytest.mark.slow
def test_fit_recovers_known_noise_within_its_standard_errors_over_20_dives():
    # 20 dives of 30 s (~8 contacts each, cut to a common count so that one compile serves)
    dives = [_dive(100 + i, 30.0) for i in range(20)]
    n_c = min(len(d.sonar_times) for d in dives)
    hits, total, kept = 0, 0, 0
    for d in dives:
        _, diag = _fit(d, n_contacts=n_c, fit=tuple(TRUE))  # values: the full fit, with its SEs
        kept += len(diag["poorly_determined"])
        for name in diag["fitted"]:
            # 2σ interval of log σ² (the relative standard error is that of log σ²)
            err = abs(math.log(diag["values"][name] / TRUE[name]))
            total += 1
            hits += err <= 2 * diag["relative_std_errors"][name]
    coverage = hits / total
    assert total >= 60, (total, kept)
    assert 0.88 <= coverage <= 1.0, (coverage, total)
