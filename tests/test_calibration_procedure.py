"""The calibration procedure of ``benchmarks.calibrate_fusion`` (issue 12) run on 2 + 2 dives
simulated with known noise (``fishtrack_jax.estimation.simulate_dive``: exact truth, no
video): the pooled fit finds the noise the dives were drawn with (pixel sds and the exponent
of the confidence map), keeps the model that describes them, the coverage scales (one per
sensor) are each the smallest k in the bracket that reaches 95 % on the calibration set, and the held-out
coverage is what white noise of the right size gives (~95 %). The stored result of the real
run is documented by ``tests/test_calibration_results.py``."""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig

E = pytest.importorskip("fishtrack_jax.estimation")
cf = pytest.importorskip("benchmarks.calibrate_fusion")

SIGMA = (3.0, 2.0)      # the pixel sds at confidence 1
GAMMA = 1.5             # σ(c) = σ · c^(−γ)
SECONDS, HZ = 16.0, 10.0
#: The starting preset is off (×3 the sds, the monocular scale ×25) so that the fit must move.
BASE = FusionConfig(pixel_sd_u_px=9.0, pixel_sd_v_px=6.0, mono_range_var_scale=25.0)


def _dive(seed: int):
    d = E.simulate_dive(SECONDS, seed=seed, video_hz=HZ, pixel_sd=(0.0, 0.0), mono="white",
                        mono_var_scale=1.0)
    rng = np.random.default_rng(seed + 7)
    conf = rng.uniform(0.4, 1.0, len(d.video_times))
    xy = d.truth_uv + rng.normal(size=d.truth_uv.shape) * np.asarray(SIGMA) * (conf ** -GAMMA)[:, None]
    return cf.from_simulated(f"sim{seed}", d, xy=xy, confidence=conf)


@pytest.fixture(scope="module")
def run():
    cal = [_dive(1), _dive(2)]
    held = [_dive(11), _dive(12)]
    return cal, held, cf.calibrate(cal, held, BASE, max_steps=40, bisect_steps=6,
                                   noise_models=("white", "confidence"), heading_anchor=False)


@pytest.mark.slow  # two pooled BFGS fits and ~10 EKF+RTS runs: compile-bound, ~1-2 min loaded
def test_pooled_fit_finds_the_simulated_noise_and_the_confidence_model(run):
    _, _, doc = run
    conf_fit = doc["pooled_fits"]["confidence"]
    white_fit = doc["pooled_fits"]["white"]
    assert doc["noise_model"] == "confidence"
    assert conf_fit["nll"] < white_fit["nll"]
    v = conf_fit["values"]
    # ~300 accepted frames: the sds to ~6 %, the exponent to ~0.2
    assert math.sqrt(v["pixel_var_u"]) == pytest.approx(SIGMA[0], rel=0.15)
    assert math.sqrt(v["pixel_var_v"]) == pytest.approx(SIGMA[1], rel=0.15)
    assert v["video_confidence_noise_exponent"] == pytest.approx(GAMMA, abs=0.4)
    assert 0.3 < v["mono_var_scale"] < 3.0  # started at 25


@pytest.mark.slow
def test_each_coverage_scale_is_the_smallest_bracketed_k_reaching_95_percent(run):
    cal, _, doc = run
    inf = doc["inflation"]
    assert inf["scales"] == "per_sensor"
    # one scale per sensor, each set by its own quantity (bearing, range, depth)
    assert set(inf["k"]) == {"pixel_u", "pixel_v", "mono"} == set(inf["bisection"])
    for name, k in inf["k"].items():
        tried = inf["bisection"][name]
        assert inf["reached"][name], name
        # every k tried below the chosen one missed the target, the chosen one reaches it
        assert all(c < cf.TARGET_COVERAGE for kk, c in tried if kk < k - 1e-12), (name, tried)
        # right noise: the scale stays near 1 (the bisection's resolution at 6 steps is ~×1.6)
        assert 0.4 < k < 2.5, (name, k)
    for q in ("range_m", "bearing_rad", "depth_m"):
        assert doc["calibration"][q]["coverage_2sd"] >= cf.TARGET_COVERAGE, q
    p = doc["preset"]
    fitted = doc["pooled_fit"]["values"]
    k = inf["k"]
    assert p["pixel_sd_u_px"] == pytest.approx(math.sqrt(fitted["pixel_var_u"]) * k["pixel_u"], rel=1e-5)
    assert p["pixel_sd_v_px"] == pytest.approx(math.sqrt(fitted["pixel_var_v"]) * k["pixel_v"], rel=1e-5)
    assert p["mono_range_var_scale"] == pytest.approx(fitted["mono_var_scale"] * k["mono"] ** 2, rel=1e-5)


def test_inflated_takes_one_common_or_per_sensor_scales():
    per = cf.inflated(BASE, {"pixel_u": 2.0, "pixel_v": 0.5, "mono": 3.0})
    assert (per.pixel_sd_u_px, per.pixel_sd_v_px, per.mono_range_var_scale) == (18.0, 3.0, 225.0)
    common = cf.inflated(BASE, 2.0)
    assert (common.pixel_sd_u_px, common.pixel_sd_v_px, common.mono_range_var_scale) == (18.0, 12.0, 100.0)


@pytest.mark.slow
def test_held_out_coverage_is_near_nominal_and_better_than_the_mis_set_start(run):
    _, held, doc = run
    new = doc["held_out"]["smoothed_with_sonar"]
    old = doc["held_out_previous_preset"]["smoothed_with_sonar"]
    assert new["range_m"]["frames"] >= 0.9 * sum(len(d.time_s) for d in held)
    for q in ("bearing_rad", "depth_m"):
        assert 0.85 <= new[q]["coverage_2sd"] <= 1.0, (q, new[q]["coverage_2sd"])
    # the start's sds are ×3 too wide: it over-covers; the calibrated preset is nearer 95 %
    b_new, b_old = new["bearing_rad"]["coverage_2sd"], old["bearing_rad"]["coverage_2sd"]
    assert abs(b_new - 0.95) < abs(b_old - 0.95), (b_new, b_old)
    # the four variants are all reported, online and without sonar too
    assert set(doc["held_out"]) == {"smoothed_with_sonar", "online_with_sonar", "smoothed_without_sonar",
                                    "online_without_sonar"}
    assert np.isfinite(doc["held_out"]["smoothed_without_sonar"]["range_rel_error"]["median"])


def test_calibrate_refuses_a_dive_in_both_sets():
    d = _dive(1)
    with pytest.raises(ValueError, match=r"dives in both sets: \['sim1'\]"):
        cf.calibrate([d], [d], BASE)
    with pytest.raises(ValueError, match="needs calibration and held-out dives, got 1 and 0"):
        cf.calibrate([d], [], BASE)
    with pytest.raises(ValueError, match="scales must be 'per_sensor' or 'common', got 'one'"):
        cf.calibrate([d], [_dive(2)], BASE, scales="one")


def test_score_counts_hits_against_the_truth():
    # a dive scored with its own truth-sized noise: hits are |error| <= 2 sd, every frame scored
    d = _dive(3)
    cfg = dataclasses.replace(BASE, pixel_sd_u_px=SIGMA[0], pixel_sd_v_px=SIGMA[1], mono_range_var_scale=1.0,
                              video_confidence_noise_exponent=GAMMA)
    s = cf.score(d, cfg)
    h, e = s["hits"]["bearing_rad"]
    assert h.size == e.size == s["eval"]["tracked_frames"] == len(d.time_s)
    assert s["eval"]["bearing_rad_rmse"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))))
    assert s["eval"]["bearing_rad_within_2sd"] == pytest.approx(float(h.mean()))
    assert 0.8 <= h.mean() <= 1.0


def test_confidence_pixel_sd_is_sigma_times_c_to_the_minus_gamma():
    from fishtrack.confidence import confidence_pixel_sd

    cfg = FusionConfig(pixel_sd_u_px=2.0, pixel_sd_v_px=1.0, video_confidence_noise_exponent=2.0)
    su, sv = confidence_pixel_sd(cfg, np.array([1.0, 0.5, 0.0, np.nan, 2.0]))
    np.testing.assert_allclose(su, [2.0, 8.0, 2.0e4, 2.0e4, 2.0])
    np.testing.assert_allclose(sv, [1.0, 4.0, 1.0e4, 1.0e4, 1.0])
    su0, _ = confidence_pixel_sd(FusionConfig(pixel_sd_u_px=2.0), np.array([0.3, 1.0]))
    np.testing.assert_allclose(su0, [2.0, 2.0])
    with pytest.raises(ValueError, match="video_confidence_noise_exponent must be >= 0"):
        FusionConfig(video_confidence_noise_exponent=-1.0)


@pytest.mark.slow  # renders a small dive and runs stage 1 (~1 min loaded)
def test_score_of_a_rendered_dive_equals_fuse_and_evaluate(tmp_path):
    # the calibration's scorer is the EKF run directly; it must give what a user's
    # fishtrack.track(...) + fishtrack.evaluate report for the same stage-1 output
    from fishtrack.dive import open_dive
    from fishtrack.evaluation import evaluate
    from fishtrack.fusion import fuse
    from fishtrack.monocular import column_extent_px, monocular_ranges
    from fishtrack.tracks import Track

    spec = cf._spec("clear", 4242, (160, 120), 5.0, 5.0)
    a = cf._stage1(spec, tmp_path)
    dive = open_dive(tmp_path / spec["name"])
    base = FusionConfig.video_tracking(video_confidence_noise_exponent=1.0)
    rec = cf.from_stage1(spec["name"], dive, a, base)
    got = cf.score(rec, base)["eval"]
    valid = a["valid"].astype(bool)
    cols = {k: a[k] for k in ("frame", "time_s", "valid", "x_px", "y_px")}
    contacts = [types.SimpleNamespace(time_s=t, range_m=r, bearing_rad=b, range_sd_m=rs, bearing_sd_rad=bs)
                for t, r, b, rs, bs in zip(a["c_t"], a["c_r"], a["c_b"], a["c_rsd"], a["c_bsd"])]
    cols.update(fuse(dive, a["time_s"], np.stack([a["x_px"], a["y_px"]], 1).astype(float), valid,
                     monocular_ranges(dive, a["tail_span_px"], a["body_width_px"], valid, base,
                                      extent_px=column_extent_px(a)), contacts,
                     "ekf", True, base, None, confidence=a["confidence"]))
    want = evaluate(Track(columns=cols), dive)
    assert got["tracked_frames"] == int(cols["state_valid"].sum())
    for q in ("range_m", "bearing_rad", "depth_m"):
        np.testing.assert_allclose(got[f"{q}_rmse"], want[f"{q}_rmse"], rtol=1e-6, equal_nan=True)
        np.testing.assert_allclose(got[f"{q}_within_2sd"], want[f"{q}_within_2sd"], rtol=1e-9, equal_nan=True)


# --- round 16: the set design as arguments, the padded scorer, the bucketed pooled fit ---

def _design(argv):
    import argparse

    ap = argparse.ArgumentParser()
    cf.add_design_args(ap)
    return ap.parse_args(argv)


ROUND12 = ("--seeds 2 --held-seeds 2 --more-seeds 2 --more-seconds-max 30 --sizes 160x120,320x240 "
           "--seconds-min 10 --seconds-max 10").split()
ROUND16 = ("--seeds 2 --held-seeds 2 --seconds-min 10 --seconds-max 10 --sizes 160x120,320x240 --more-seeds 18 "
           "--held-more-seeds 4 --more-seconds-min 20 --more-seconds-max 60 --more-long-share 0.08 "
           "--more-sweep-s 4,8").split()


def test_round12_design_gives_round12s_dives():
    # the cache of rounds 12-15 was written under these names (seed 1002 drew 17.6 s from
    # [10, 30]); the new options' defaults must not rename a dive
    a = _design(ROUND12)
    cal, held = cf.design_specs(a, "calibration"), cf.design_specs(a, "held_out")
    assert len(cal) == len(held) == 6 * 2 * 4
    names = {s["name"] for s in cal}
    assert {"clear_s1000_160x120_10s", "head_on_s1001_320x240_10s", "two_fish_s1002_160x120_17.6s"} <= names
    assert all(s["sweep_s"] == 4.0 and "_sw" not in s["name"] for s in cal + held)
    assert {s["seed"] for s in held} == {2000, 2001, 2002, 2003}


def test_round16_design_lengths_sweeps_and_disjoint_sets():
    from fishtrack.synth import SCENARIOS

    a = _design(ROUND16)
    cal, held = cf.design_specs(a, "calibration"), cf.design_specs(a, "held_out")
    assert len(cal) == 20 * len(SCENARIOS) * 2 and len(held) == 6 * len(SCENARIOS) * 2
    assert {s["seed"] for s in cal} == set(range(1000, 1020)) and {s["seed"] for s in held} == set(range(2000, 2006))
    assert len({s["name"] for s in cal + held}) == len(cal) + len(held)
    for s in cal + held:
        first = s["seed"] % 1000 < 2
        if first:  # round 12's dives: 10 s, the thesis's sweep
            assert s["seconds"] == 10.0 and s["sweep_s"] == 4.0
        else:
            assert s["seconds"] == 10.0 or 20.0 <= s["seconds"] <= 60.0
            assert 4.0 <= s["sweep_s"] <= 8.0
            assert s["name"].endswith(f"_sw{s['sweep_s']:g}") == (s["sweep_s"] != 4.0)
    longs = [s for s in cal if s["seconds"] > 10.0]
    assert 0.02 < len(longs) / len(cal) < 0.15  # the share drawn per dive: 8 % expected
    assert len({s["sweep_s"] for s in cal}) > 10
    # deterministic: the same options, the same dives
    assert cf.design_specs(_design(ROUND16), "calibration") == cal


ROUND17 = ROUND16 + "--dense-seeds 1 --dense-contacts 13,15 --dense-sweep-s 3.6,4 --dense-sizes 160x120".split()


def test_round17_dense_dives_follow_round16s_and_keep_its_names():
    # round 17 adds contact-dense seeds after round 16's: round 16's dives keep their names
    # (the cache), the new ones are seeds 1020 / 2006, every scenario at --dense-sizes, each
    # lasting its contacts target (13-15) times its sweep (3.6-4 s), inside the 10-60 s
    from fishtrack.synth import SCENARIOS

    old = {k: cf.design_specs(_design(ROUND16), k) for k in ("calibration", "held_out")}
    new = {k: cf.design_specs(_design(ROUND17), k) for k in ("calibration", "held_out")}
    for k, seed in (("calibration", 1020), ("held_out", 2006)):
        assert new[k][:len(old[k])] == old[k]
        dense = new[k][len(old[k]):]
        assert len(dense) == len(SCENARIOS) and {s["scenario"] for s in dense} == set(SCENARIOS)
        assert {s["seed"] for s in dense} == {seed} and {tuple(s["size"]) for s in dense} == {(160, 120)}
        for s in dense:
            assert 13 <= s["contacts_target"] <= 15 and 3.6 <= s["sweep_s"] <= 4.0
            assert s["seconds"] == pytest.approx(round(s["contacts_target"] * s["sweep_s"], 1))
            assert 10.0 <= s["seconds"] <= 60.0
            assert s["name"] == f"{s['scenario']}_s{seed}_160x120_{s['seconds']:g}s" + (
                f"_sw{s['sweep_s']:g}" if s["sweep_s"] != 4.0 else "")
    assert len({s["name"] for s in new["calibration"] + new["held_out"]}) == sum(map(len, new.values()))
    # the held-out set's own count, the default sizes both, and deterministic
    a = _design(ROUND17 + ["--held-dense-seeds", "2", "--dense-sizes", ""])
    held = cf.design_specs(a, "held_out")[len(old["held_out"]):]
    assert {s["seed"] for s in held} == {2006, 2007} and len(held) == 2 * len(SCENARIOS) * 2
    assert cf.design_specs(_design(ROUND17), "calibration") == new["calibration"]
    # the defaults add no dense dive: round 12's and 16's options give their sets unchanged
    assert all("contacts_target" not in s for s in old["calibration"] + old["held_out"])


@pytest.mark.parametrize("argv, message", [
    (["--dense-contacts", "15,13"], "--dense-contacts: expected 'MIN,MAX' with whole numbers 1 <= MIN <= MAX, got '15,13'"),
    (["--dense-contacts", "13.5"], "--dense-contacts: expected 'MIN,MAX' with whole numbers"),
    (["--dense-contacts", "many"], "--dense-contacts: expected 'MIN,MAX' or one whole number, got 'many'"),
    (["--dense-seeds", "-1"], "--dense-seeds must be a whole number >= 0, got -1"),
    (["--dense-sweep-s", "4,3"], "--dense-sweep-s: expected 'MIN,MAX' with 0 < MIN <= MAX, got '4,3'"),
    (["--dense-seeds", "1", "--dense-sizes", "160"], "--dense-sizes: expected 'WxH\\[,WxH...\\]', got '160'"),
    (["--dense-seeds", "1", "--dense-sizes", "8x8"], "--dense-sizes: expected sizes of at least 16x16, got '8x8'"),
])
def test_bad_dense_design_is_refused_with_the_option(argv, message):
    with pytest.raises(ValueError, match=message):
        cf.design_specs(_design(argv), "calibration")


def test_bad_held_dense_seeds_is_refused_with_the_option():
    with pytest.raises(ValueError, match="--held-dense-seeds must be a whole number >= 0, got -2"):
        cf.design_specs(_design(["--held-dense-seeds", "-2"]), "held_out")


@pytest.mark.parametrize("argv, message", [
    (["--more-sweep-s", "8,4"], "--more-sweep-s: expected 'MIN,MAX' with 0 < MIN <= MAX, got '8,4'"),
    (["--sweep-s", "fast"], "--sweep-s: expected 'MIN,MAX' or one number, got 'fast'"),
    (["--more-long-share", "1.5"], r"--more-long-share must be in \[0, 1\], got 1.5"),
    (["--seeds", "-1"], "--seeds / --held-seeds must be a whole number >= 0, got -1"),
    (["--seconds-min", "30", "--seconds-max", "10"], "--seconds-min/--seconds-max: expected 'MIN,MAX'"),
])
def test_bad_set_design_is_refused_with_the_option(argv, message):
    with pytest.raises(ValueError, match=message):
        cf.design_specs(_design(argv), "calibration")
    with pytest.raises(ValueError, match="set must be 'calibration' or 'held_out', got 'train'"):
        cf.design_specs(_design([]), "train")


@pytest.mark.slow  # two EKF+RTS compiles each way (~40 s loaded)
def test_padded_scorer_equals_the_unpadded_filter():
    # score() pads every stream to a few lengths (one compiled filter for hundreds of dives);
    # the per-frame estimates and the confirmation age must be the unpadded run's, exactly
    d = _dive(3)
    cfg = dataclasses.replace(BASE, video_sonar_veto=False)
    for smooth in (True, False):
        frames, age = cf._run(d, cfg, smooth=smooth)
        s = cf._stream(d, cfg, smooth=smooth)
        n = len(d.time_s)
        want, filtered, _ = E.run_ekf(s, d.geometry, cfg, n_frames=n, smooth=smooth)
        want_age = np.asarray(E.confirmation_age(s, filtered, n_frames=n, two_sided=smooth))
        assert int(s.times.shape[0]) < cf.SCORE_PADDING.bucket(int(s.times.shape[0]))  # it was padded
        for k in ("range_m", "bearing_rad", "depth_m", "range_sd_m", "bearing_sd_rad", "depth_sd_m"):
            np.testing.assert_array_equal(np.asarray(getattr(frames, k)), np.asarray(getattr(want, k)), err_msg=k)
        np.testing.assert_array_equal(age, want_age)


@pytest.mark.slow  # four vmapped-filter gradient compiles (~2 min loaded)
def test_pooled_fit_over_length_buckets_is_one_objective(monkeypatch):
    # dives of different lengths go to different padded lengths (vmapped groups); the pooled
    # NLL must be the one of all dives padded to a common length (the single group before)
    from fishtrack.core.config.batch import StreamPaddingConfig

    short = _dive(4)
    d = E.simulate_dive(60.0, seed=5, video_hz=HZ, pixel_sd=SIGMA, mono="white", mono_var_scale=1.0)
    long_ = cf.from_simulated("sim5_long", d)
    dives = [short, long_]
    got, _ = cf.pooled_fit(dives, BASE, max_steps=1)
    monkeypatch.setattr(cf, "SCORE_PADDING", StreamPaddingConfig(min_rows=4096))
    one, _ = cf.pooled_fit(dives, BASE, max_steps=1)
    assert got["nll_init"] == pytest.approx(one["nll_init"], rel=1e-5)


@pytest.mark.parametrize("n, step", [(1501, 0.5), (800, 0.0), (11, 1.0)])
def test_theil_sen_gives_scipys_numbers_in_less_memory(n, step):
    # round 17: step 2b's Theil-Sen without scipy's n x n matrices (29 000 on-fish frames made
    # them ~11 GB); the same slope and interval as scipy.stats.theilslopes, ties and outliers too
    from scipy.stats import theilslopes

    rng = np.random.default_rng(n)
    x = rng.uniform(5.0, 40.0, n)
    y = 3.0 + 0.8 * x + rng.normal(0.0, 2.0, n)
    if step:
        x, y = np.round(x / step) * step, np.round(y)
    y[: n // 10] += 30.0
    want = theilslopes(y, x)
    assert cf.theil_sen(y, x) == (want[0], want[2], want[3])
    with pytest.raises(ValueError, match="theil_sen: all x are identical"):
        cf.theil_sen(y[:5], np.ones(5))


# Round 18: the per-sensor coverage scale chosen for the per-dive band as well. A fake scorer
# gives each dive a known coverage as a function of the scale, so the right scale is known
# exactly: dive i covers a quantity in all its frames from the scale THRESH[i] on, in half of
# them below it (outside 80-100 %).
FRAMES = 100
#: 17 dives in band from k = 1 on, then one each from 2, 3 and 5 (the bracket is 0.5-8).
THRESH = [1.0] * 17 + [2.0, 3.0, 5.0]
UNIT = FusionConfig(pixel_sd_u_px=1.0, pixel_sd_v_px=1.0, mono_range_var_scale=1.0)


def _fake_score(d, config):
    k = {"bearing_rad": config.pixel_sd_u_px, "depth_m": config.pixel_sd_v_px,
         "range_m": math.sqrt(config.mono_range_var_scale)}
    name, thresh = d
    ev, hits = {"name": name, "tracked_frames": FRAMES, "frames": FRAMES}, {}
    for q, kq in k.items():
        h = np.ones(FRAMES, bool) if kq >= thresh else np.arange(FRAMES) % 2 == 0
        hits[q] = (h, np.zeros(FRAMES))
        ev[f"{q}_within_2sd"] = float(h.mean())
        ev[f"{q}_rmse"] = 0.0
    hits["range_rel"] = (np.zeros(FRAMES, bool), np.zeros(FRAMES))
    return {"eval": ev, "hits": hits}


FAKE_DIVES = [(f"d{i}", t) for i, t in enumerate(THRESH)]


def _pooled_at(k):
    # the exact pooled coverage and dives in band of the fake set at scale k
    inside = sum(k >= t for t in THRESH)
    return (inside * FRAMES + (len(THRESH) - inside) * FRAMES // 2) / (len(THRESH) * FRAMES), inside


@pytest.mark.parametrize("share, confidence, want, capped", [
    (None, 0.0, 2.0, False),    # the pooled 95 % alone: 18 dives in from k = 2 (pooled 95.0 %)
    (0.90, 0.0, 2.0, False),    # 18 of 20 = 90 % in band at the same k
    (0.95, 0.0, 3.0, False),    # 19 of 20 from k = 3 (pooled 97.5 %, under the 98 % cap)
    (0.60, 0.95, 2.0, False),   # Wilson 95 % lower bounds: 17/20 0.68, 18/20 0.74 (pooled 95 % from k = 2 anyway)
    (0.70, 0.95, 2.0, False),
    (0.75, 0.95, 3.0, False),   # 18/20 0.74 < 0.75 <= 19/20 0.80
    (1.00, 0.0, 5.0, True),     # all 20 only from k = 5, where pooled is 100 % > 98 %: capped just below 5
])
def test_per_dive_scale_is_the_smallest_meeting_both_criteria(share, confidence, want, capped):
    steps = 14  # the bisection's resolution on [0.5, 8]: ×16^(1/2^14), ~0.02 %
    if share is None:
        k, tried = cf.coverage_scales(FAKE_DIVES, UNIT, ["bearing_rad"], bracket=(0.5, 8.0), steps=steps,
                                      score_fn=_fake_score)
        assert k["pixel_u"] == pytest.approx(want, rel=1e-3) and k["pixel_u"] >= want
        return
    k, tried, final = cf.coverage_scales(FAKE_DIVES, UNIT, ["bearing_rad"], bracket=(0.5, 8.0), steps=steps,
                                         per_dive_share=share, per_dive_confidence=confidence, score_fn=_fake_score)
    assert (k["pixel_v"], k["mono"]) == (1.0, 1.0)  # not targets
    f = final["bearing_rad"]
    assert f["capped"] == capped
    if capped:
        # the largest k keeping pooled <= 98 %: just under the threshold at which it jumps to 100 %
        assert k["pixel_u"] < want and k["pixel_u"] == pytest.approx(want, rel=1e-3)
        assert f["coverage"] <= cf.POOLED_MAX and not f["met"]
    else:
        assert k["pixel_u"] >= want and k["pixel_u"] == pytest.approx(want, rel=1e-3)
        assert f["met"]
        # every k tried below the chosen one fails a criterion, the chosen one meets both
        assert all(not r["met"] for r in tried["pixel_u"] if r["k"] < k["pixel_u"] - 1e-12)
    cov, inside = _pooled_at(k["pixel_u"])
    assert (f["coverage"], f["inside"], f["dives"]) == (pytest.approx(cov), inside, len(THRESH))
    assert f["share_bound"] == pytest.approx(cf.share_lower_bound(inside, len(THRESH), confidence))


def test_per_dive_scale_passes_keep_every_target_met():
    # three targets, each scale its own quantity; the second pass finds nothing to raise
    k, tried, final = cf.coverage_scales(FAKE_DIVES, UNIT, ["bearing_rad", "range_m", "depth_m"], bracket=(0.5, 8.0),
                                         steps=12, passes=3, per_dive_share=0.95, score_fn=_fake_score)
    for name in ("pixel_u", "pixel_v", "mono"):
        assert k[name] == pytest.approx(3.0, rel=1e-3) and k[name] >= 3.0, name
    assert all(f["met"] and not f["capped"] and f["inside"] == 19 for f in final.values())


@pytest.mark.parametrize("inside, n", [(90, 100), (18, 20), (195, 208), (0, 7), (7, 7)])
def test_share_lower_bound_is_the_one_sided_wilson_bound(inside, n):
    # scipy's two-sided Wilson interval at 90 % has the one-sided 95 % bound as its low end
    from scipy.stats import binomtest

    want = binomtest(inside, n).proportion_ci(confidence_level=0.90, method="wilson").low
    assert cf.share_lower_bound(inside, n, 0.95) == pytest.approx(want, abs=1e-12)
    assert cf.share_lower_bound(inside, n) == inside / n
    assert math.isnan(cf.share_lower_bound(0, 0, 0.95))


def test_bad_per_dive_options_are_refused():
    d = _dive(1)
    with pytest.raises(ValueError, match=r"per_dive_share must be in \(0, 1\], got 1.5"):
        cf.calibrate([d], [_dive(2)], BASE, per_dive_share=1.5)
    with pytest.raises(ValueError, match="per_dive_share needs scales='per_sensor'"):
        cf.calibrate([d], [_dive(2)], BASE, per_dive_share=0.9, scales="common")
    with pytest.raises(ValueError, match=r"pooled_max must be in \[0.95, 1\], got 0.9"):
        cf.calibrate([d], [_dive(2)], BASE, pooled_max=0.9)
    with pytest.raises(ValueError, match=r"confidence must be in \(0, 1\) or 0, got 1.0"):
        cf.share_lower_bound(9, 10, 1.0)
    with pytest.raises(ValueError, match=r"inside must be in \[0, n\], got 11 of 10"):
        cf.share_lower_bound(11, 10)


@pytest.mark.slow
def test_fitted_config_rebuilds_the_pooled_fit_the_run_scaled(run):
    # round 18's --pooled-fits-from: a finished fit taken as pooled_fit built it; the run's preset
    # is that config times the chosen scales, exactly
    _, _, doc = run
    cfg = cf.inflated(cf.fitted_config(BASE, doc["noise_model"], doc["pooled_fit"]["values"]), doc["inflation"]["k"])
    for name, value in doc["preset"].items():
        assert getattr(cfg, name) == value, name


def test_fitted_config_takes_the_mixtures_values_and_refuses_missing_ones():
    values = {"pixel_var_u": 4.0, "pixel_var_v": 2.25, "mono_var_scale": 0.5, "video_outlier_prob": 0.25,
              "video_outlier_sd_ratio": 6.0}
    cfg = cf.fitted_config(BASE, "mixture", values)
    assert (cfg.pixel_sd_u_px, cfg.pixel_sd_v_px, cfg.mono_range_var_scale) == (2.0, 1.5, 0.5)
    assert cfg.video_outlier_model and not cfg.video_outlier_clutter and cfg.video_outlier_persistence == 0.0
    assert cfg.video_outlier_prob == 0.25 and cfg.video_outlier_sd_ratio == pytest.approx(6.0, rel=1e-12)
    white = cf.fitted_config(BASE, "white", {k: values[k] for k in ("pixel_var_u", "pixel_var_v", "mono_var_scale")})
    assert not white.video_outlier_model and white.pixel_sd_u_px == 2.0
    with pytest.raises(ValueError, match=r"the mixture fit's values lack \['video_outlier_prob'\]"):
        cf.fitted_config(BASE, "mixture", {k: v for k, v in values.items() if k != "video_outlier_prob"})
    with pytest.raises(ValueError, match="noise_model must be one of"):
        cf.fitted_config(BASE, "pink", values)
