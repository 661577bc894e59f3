"""Documentation of the stored result of ``python -m benchmarks.calibrate_fusion`` (issue 12):
the json it wrote (``benchmarks/results/calibrate_fusion.json``) read against the issue's
bands. The procedure itself is tested on simulated dives with known noise in
``tests/test_calibration_procedure.py``; this file records what the committed run on
rendered dives found: 2σ coverage of range, bearing and depth within 90–98 % pooled over the
held-out frames and within 80–100 % on at least 90 % of the held-out dives, range RMSE
≤ 5 cm and bearing ≤ 1° with sonar, monocular-only range error ≤ 15 %. Where the run does
not reach a band the test is an xfail(strict=True) naming the measured figure, so that
reaching it shows up."""

from __future__ import annotations

import json
import math
import pathlib

import pytest

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "calibrate_fusion.json"


def _stored_run(path: pathlib.Path) -> dict:
    """A stored calibration run, or a skip naming the file where it is not written."""
    if not path.exists():
        pytest.skip(f"{path} not written")
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def doc():
    if not RESULTS.exists():
        pytest.skip(f"{RESULTS} not written (run python -m benchmarks.calibrate_fusion)")
    return json.loads(RESULTS.read_text())


def test_sets_are_disjoint_cover_every_scenario_two_resolutions_and_1_to_15_contacts(doc):
    from fishtrack.synth import SCENARIOS

    cal = {(s["scenario"], s["seed"], tuple(s["size"])) for s in doc["calibration_set"]}
    held = {(s["scenario"], s["seed"], tuple(s["size"])) for s in doc["held_out_set"]}
    assert cal and held and not cal & held
    assert not {s for _, s, _ in cal} & {s for _, s, _ in held}
    for ss in (doc["calibration_set"], doc["held_out_set"]):
        assert {s["scenario"] for s in ss} == set(SCENARIOS)
        assert len({tuple(s["size"]) for s in ss}) >= 2
        assert all(1 <= s["contacts"] <= 15 for s in ss), [s["contacts"] for s in ss]
        assert all(10.0 <= s["seconds"] <= 60.0 for s in ss)
    assert doc["sizes"]["held_out_dives"] == len(doc["held_out_set"])


# The set design against the issue's (">= 20 seeds x every scenario x two resolutions, 10-60 s,
# with 1-15 sonar contacts each", and a disjoint held-out set). Round 16 rendered 12 of the 20
# calibration seeds; round 17 the other 8 (seeds 1012-1019, round 16's design unchanged) and
# one contact-dense seed per set (1020, 2006: every scenario at 160x120, a contacts target of
# 13-15 times a sweep of 3.6-4 s; docs/uncertainty.md "Round 17").
def _regular(ss, doc):
    dense = doc["sizes"].get("dense_seeds", 0), doc["sizes"].get("held_dense_seeds", 0)
    return [s for s in ss if "contacts_target" not in s], [s for s in ss if "contacts_target" in s], dense


def test_calibration_set_has_every_scenario_both_sizes_each_seed(doc):
    from fishtrack.synth import SCENARIOS

    cal, dense, _ = _regular(doc["calibration_set"], doc)
    seeds = {s["seed"] for s in cal}
    sizes = {tuple(s["size"]) for s in cal}
    assert len(sizes) == 2 and {s["scenario"] for s in cal} == set(SCENARIOS)
    # every seed with every scenario at both sizes: a full grid, no dive missing
    assert {(s["scenario"], s["seed"], tuple(s["size"])) for s in cal} == {
        (sc, seed, sz) for sc in SCENARIOS for seed in seeds for sz in sizes}
    assert doc["sizes"]["skipped_uncached"] == []
    # mostly short, some long, the contacts from 1 to more than 10, the sweep varied
    secs = [s["seconds"] for s in cal]
    assert 0.03 <= sum(x > 10 for x in secs) / len(secs) <= 0.15 and max(secs) >= 50
    contacts = [s["contacts"] for s in cal]
    assert min(contacts) == 1 and max(contacts) >= 10
    assert len({s["sweep_s"] for s in cal}) > 10
    # the contact-dense seeds: every scenario at each of their sizes, seeds after the others
    dsz = {tuple(s["size"]) for s in dense}
    assert {(s["scenario"], s["seed"], tuple(s["size"])) for s in dense} == {
        (sc, seed, sz) for sc in SCENARIOS for seed in {s["seed"] for s in dense} for sz in dsz}
    assert all(s["seed"] > max(seeds) for s in dense)
    # the held-out set: new seeds, the same design, 3x round 15's 24 dives
    held, held_dense, _ = _regular(doc["held_out_set"], doc)
    assert len(held) >= 72 and {tuple(s["size"]) for s in held} == sizes
    assert max(s["seconds"] for s in held) >= 50 and min(s["contacts"] for s in held) == 1


def test_calibration_set_is_the_issues_size(doc):
    # round 17: 20 calibration seeds (240 dives of round 16's design) + the contact-dense seed
    cal, _, _ = _regular(doc["calibration_set"], doc)
    assert len({s["seed"] for s in cal}) >= 20
    assert len(cal) >= 240


def test_both_sets_have_dives_with_13_to_15_contacts(doc):
    # the issue's 1-15 contacts: round 16's sets reached 12 (its longest dives drew slow
    # sweeps); round 17's contact-dense seeds add dives of 13-15 to each set
    for ss in (doc["calibration_set"], doc["held_out_set"]):
        contacts = [s["contacts"] for s in ss]
        assert min(contacts) == 1 and max(contacts) <= 15
        assert sum(13 <= c <= 15 for c in contacts) >= 3, sorted(contacts)[-10:]


def test_the_preset_is_the_fit_times_the_coverage_scale(doc):
    inf = doc["inflation"]
    k = inf["k"] if isinstance(inf["k"], dict) else dict.fromkeys(("pixel_u", "pixel_v", "mono"), inf["k"])
    fit = doc["pooled_fit"]["values"]
    assert doc["preset"]["pixel_sd_u_px"] == pytest.approx(math.sqrt(fit["pixel_var_u"]) * k["pixel_u"], rel=1e-4)
    assert doc["preset"]["pixel_sd_v_px"] == pytest.approx(math.sqrt(fit["pixel_var_v"]) * k["pixel_v"], rel=1e-4)
    assert doc["preset"]["mono_range_var_scale"] == pytest.approx(fit["mono_var_scale"] * k["mono"] ** 2, rel=1e-4)
    # the off-fish mixture is kept where its pooled NLL is the lower, with its fitted ε and ratio
    fits = doc["pooled_fits"]
    assert doc["noise_model"] == min((m for m in fits if m != "confidence"
                                      or fits[m]["values"]["video_confidence_noise_exponent"] > 0),
                                     key=lambda m: fits[m]["nll"])
    if doc["noise_model"] in ("mixture", "markov"):
        assert doc["preset"]["video_outlier_model"]
        assert doc["preset"]["video_outlier_clutter"] == (doc["noise_model"] == "markov")
        assert doc["preset"]["video_outlier_prob"] == pytest.approx(fit["video_outlier_prob"], rel=1e-4)
        assert doc["preset"]["video_outlier_sd_ratio"] == pytest.approx(fit["video_outlier_sd_ratio"], rel=1e-4)


def test_the_shipped_gabor_preset_is_the_calibrated_one(doc):
    from fishtrack.core.config import FusionConfig

    shipped = FusionConfig.video_tracking()
    for name, value in doc["preset"].items():
        got = getattr(shipped, name)
        assert got == (pytest.approx(value, rel=0.01) if isinstance(value, float) else value), name


def test_the_coverage_scale_reaches_95_percent_on_the_calibration_set(doc):
    # round 12 (tail length from the span, the veto's whole-window rule, three passes,
    # bracket top 40): bearing 19.36, depth 25.64, range 15.69, calibration coverage
    # 95.0 / 95.0 / 95.7 %
    reached = doc["inflation"]["reached"]
    assert all(reached.values()) if isinstance(reached, dict) else reached
    for q in doc["inflation"]["targets"]:
        assert doc["calibration"][q]["coverage_2sd"] >= 0.95, q


# (quantity, xfail reason or None): the committed run (round 18: 246 calibration dives, seeds
# 1000-1019 x every scenario x 160x120 and 320x240 plus the contact-dense seed 1020 at 160x120,
# 1-15 contacts; 78 held-out dives, seeds 2000-2006, 67 scored), the veto's reachability check
# on, the coverage scales chosen for the per-dive band as well (round 18's step 4).
# Pooled held-out coverage 91.8 / 95.7 / 97.1 % (round 17's run, calibrate_fusion_round17.json:
# 92.1 / 94.6 / 95.6 %)
POOLED = [("range_m", None), ("bearing_rad", None), ("depth_m", None)]
# range 61, bearing 63, depth 63 of 67 dives inside 80-100 % (91.0 / 94.0 / 94.0 %; round 17's
# run 62 / 60 / 58, bearing and depth short of the issue's 90 %)
PER_DIVE = [("range_m", None), ("bearing_rad", None), ("depth_m", None)]


def _case(name, reason):
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", [_case(*c) for c in POOLED])
def test_held_out_pooled_coverage_in_the_issue_band(doc, name):
    cov = doc["held_out"]["smoothed_with_sonar"][name]["coverage_2sd"]
    assert 0.90 <= cov <= 0.98, cov


@pytest.mark.parametrize("name", [_case(*c) for c in PER_DIVE])
def test_held_out_per_dive_coverage_in_80_100_on_90_percent_of_dives(doc, name):
    share = doc["held_out"]["smoothed_with_sonar"][name]["per_dive_coverage"]["share_in_80_100"]
    assert share >= 0.90, share


@pytest.mark.xfail(strict=True, reason="held-out range RMSE with sonar 16.0 cm on the 67 scored dives (the issue "
                   "asks <= 5 cm; round 17's preset 15.1 cm; per dive median 12.3, 90th percentile 25.0 cm, "
                   "the worst 59.9 cm)")
def test_held_out_range_rmse_with_sonar(doc):
    assert doc["held_out"]["smoothed_with_sonar"]["range_m"]["rmse"] <= 0.05


@pytest.mark.xfail(strict=True, reason="held-out bearing RMSE with sonar 3.44 deg on the 67 scored dives (the "
                   "issue asks <= 1 deg; round 17's preset 3.52; per dive median 1.58, 90th percentile 5.0, "
                   "the worst 14.8 deg)")
def test_held_out_bearing_rmse_with_sonar(doc):
    assert doc["held_out"]["smoothed_with_sonar"]["bearing_rad"]["rmse"] <= math.radians(1.0)


def test_held_out_monocular_only_range_error(doc):
    # round 18: 14.8 % smoothed, 12.0 % online (round 17: 14.1 / 11.3 %) on the 78 dives (round 16's preset 13.8 / 11.0 %;
    # round 16 on its 72 dives 11.1 / 8.6 %, round 15 on its 20 dives 10.0 / 8.0 %)
    assert doc["held_out"]["smoothed_without_sonar"]["range_rel_error"]["median"] <= 0.15
    assert doc["held_out"]["online_without_sonar"]["range_rel_error"]["median"] <= 0.15


# Round 13's two candidates (docs/uncertainty.md, "Round 13"): calibrated by the same
# procedure with a different model structure (--base-overrides), judged held out once each,
# and not adopted. Their jsons record the procedure's output; these tests read them.
CANDIDATES = sorted(RESULTS.parent.glob("calibrate_fusion_round13_candidate*.json"))


def test_round13_rebuilt_cache_reproduces_round_12s_held_out_figures():
    # the stage-1 cache was rebuilt in round 13: round 12's preset on it (held out) against
    # the committed round-12 run (calibrate_fusion.json until round 14)
    shipped = RESULTS.parent / "calibrate_fusion_round13_shipped.json"
    round12 = RESULTS.parent / "calibrate_fusion_round12.json"
    if not (shipped.exists() and round12.exists()):
        pytest.skip(f"{shipped} or {round12} not written")
    new = json.loads(shipped.read_text())["held_out"]["smoothed_with_sonar"]
    old = json.loads(round12.read_text())["held_out"]["smoothed_with_sonar"]
    for q in ("range_m", "bearing_rad", "depth_m"):
        assert new[q]["rmse"] == pytest.approx(old[q]["rmse"], rel=0.02), q


ROUND14 = RESULTS.parent / "calibrate_fusion_round14_extent.json"


@pytest.fixture(scope="module")
def round14():
    return _stored_run(ROUND14)


def test_round14_extent_cue_paid_on_the_calibration_dives(round14):
    # the preset with the tail + extent range (round 14) against round 12's on the same
    # calibration dives (the rebuilt cache: 14.75 cm / 2.485 deg / 7.32 cm): the range better,
    # bearing and depth within 1 % (kept as the default on that, before the held-out look)
    from fishtrack.core.config import FusionConfig

    doc = round14
    assert doc["preset"]["mono_length_cue"] == "tail+extent" == FusionConfig.video_tracking().mono_length_cue
    cal = doc["calibration"]
    assert cal["range_m"]["rmse"] < 0.9 * 0.1475
    assert cal["bearing_rad"]["rmse"] <= 1.01 * math.radians(2.485)
    assert cal["depth_m"]["rmse"] <= 1.01 * 0.0732
    # step 2b's extent model is the preset's
    assert doc["preset"]["extent_length_fraction"] == pytest.approx(
        doc["tail_span_model"]["extent"]["extent_length_fraction"], rel=1e-9)
    assert doc["preset"]["extent_rel_sd"] == pytest.approx(doc["tail_span_model"]["extent"]["extent_rel_sd"], rel=1e-9)


@pytest.mark.parametrize("path", CANDIDATES, ids=lambda p: p.name)
def test_round13_candidate_is_its_fit_times_its_scales(path):
    doc = json.loads(path.read_text())
    k, fit, pre = doc["inflation"]["k"], doc["pooled_fit"]["values"], doc["preset"]
    assert pre["pixel_sd_u_px"] == pytest.approx(math.sqrt(fit["pixel_var_u"]) * k["pixel_u"], rel=1e-4)
    assert pre["pixel_sd_v_px"] == pytest.approx(math.sqrt(fit["pixel_var_v"]) * k["pixel_v"], rel=1e-4)
    assert pre["mono_range_var_scale"] == pytest.approx(fit["mono_var_scale"] * k["mono"] ** 2, rel=1e-4)
    # the log-range bias is fitted with the white parts and widened by the range's scale
    assert pre["mono_bias"] and doc["base_overrides"]["mono_bias"]
    assert pre["mono_bias_sd"] == pytest.approx(math.sqrt(fit["mono_bias_var"]) * k["mono"], rel=1e-4)
    assert pre["mono_bias_tau_s"] == pytest.approx(fit["mono_bias_tau"], rel=1e-4)
    # step 2b's relative sd, and the structure the overrides set
    assert pre["tail_length_rel_sd"] == pytest.approx(doc["tail_span_model"]["tail_length_rel_sd"], rel=1e-6)
    for name in ("accel_psd_forward_ratio", "video_outlier_clutter", "tail_length_sd_px"):
        if name in doc["base_overrides"]:
            assert pre[name] == pytest.approx(doc["base_overrides"][name], rel=1e-6), name
    assert all(doc["inflation"]["reached"].values())


@pytest.mark.parametrize("path", CANDIDATES, ids=lambda p: p.name)
def test_round13_candidate_did_not_pay_held_out_so_it_is_not_the_preset(path):
    from fishtrack.core.config import FusionConfig

    doc = json.loads(path.read_text())
    shipped = RESULTS.parent / "calibrate_fusion_round13_shipped.json"
    if not shipped.exists():
        pytest.skip(f"{shipped} not written")
    new = doc["held_out"]["smoothed_with_sonar"]
    old = json.loads(shipped.read_text())["held_out"]["smoothed_with_sonar"]
    # better on its calibration dives than the shipped preset is (14.75 cm / 2.48 deg) ...
    assert doc["calibration"]["range_m"]["rmse"] < 0.1475 and doc["calibration"]["bearing_rad"]["rmse"] < math.radians(2.48)
    # ... but held out it is not better on both: per-dive median range RMSE worse (7.3-8.3 cm
    # against 5.7 cm), and range or bearing RMSE pooled worse, so it is not shipped
    assert new["range_m"]["per_dive_rmse"]["median"] > old["range_m"]["per_dive_rmse"]["median"]
    assert (new["range_m"]["rmse"] > old["range_m"]["rmse"]) or (new["bearing_rad"]["rmse"] > old["bearing_rad"]["rmse"])
    assert not FusionConfig.video_tracking().mono_bias
    assert FusionConfig.video_tracking().accel_psd_forward_ratio == 1.0


ROUND15 = RESULTS.parent / "calibrate_fusion_round15_veto_range.json"


@pytest.fixture(scope="module")
def round15():
    return _stored_run(ROUND15)


def test_round15_range_check_paid_on_the_calibration_dives(round15, round14):
    # round 15: the veto's range check and cut contacts checking by range only, calibrated by
    # the same procedure (--base-overrides), against round 14's preset on the same calibration
    # dives (13.15 cm / 2.47 deg / 7.38 cm): range and bearing lower, depth within 2 %; held
    # out 8.58 cm / 2.43 deg / 6.05 cm against 8.67 / 2.47 / 5.13 (docs/uncertainty.md "Round 15")
    from fishtrack.core.config import FusionConfig

    doc = round15
    shipped = FusionConfig.video_tracking()
    for name, value in doc["base_overrides"].items():
        assert getattr(shipped, name) == value, name
    assert shipped.sonar_veto_range_log > 0 and shipped.sonar_veto_cut_range_only
    new, old = doc["calibration"], round14["calibration"]
    assert new["range_m"]["rmse"] < old["range_m"]["rmse"]
    assert new["bearing_rad"]["rmse"] < old["bearing_rad"]["rmse"]
    assert new["depth_m"]["rmse"] <= 1.02 * old["depth_m"]["rmse"]


ROUND16 = RESULTS.parent / "calibrate_fusion_round16.json"


@pytest.fixture(scope="module")
def round16():
    return _stored_run(ROUND16)


ROUND17_NOREACH = RESULTS.parent / "calibrate_fusion_round17_noreach.json"
ROUND17 = RESULTS.parent / "calibrate_fusion_round17.json"


@pytest.fixture(scope="module")
def round17():
    return _stored_run(ROUND17)


@pytest.fixture(scope="module")
def round17_noreach():
    return _stored_run(ROUND17_NOREACH)


def test_round17_preset_against_round16s_on_the_same_held_out_dives(round17_noreach):
    # round 17, the reachability check off (branch calset20's run): the preset the 246
    # calibration dives chose against round 16's (144 dives), both on the same 78 held-out dives,
    # once each: both inside 90-98 % pooled in all three; the new one a little worse in RMSE
    # (range 14.93 against 14.85 cm, bearing 3.66 against 3.53 deg, depth 10.88 against 10.79 cm)
    doc = round17_noreach
    assert doc["base_overrides"] == {}
    new, old = doc["held_out"]["smoothed_with_sonar"], doc["held_out_shipped_preset"]["smoothed_with_sonar"]
    assert doc["shipped_preset"]["pixel_sd_u_px"] == pytest.approx(39.39, rel=1e-3)  # round 16's
    assert len(doc["calibration_set"]) == 246 and len(doc["held_out_set"]) == 78
    for q in ("range_m", "bearing_rad", "depth_m"):
        assert 0.90 <= new[q]["coverage_2sd"] <= 0.98 and 0.90 <= old[q]["coverage_2sd"] <= 0.98, q
        assert old[q]["rmse"] <= new[q]["rmse"] <= 1.05 * old[q]["rmse"], q


def test_round17_13_to_15_contact_dives_under_cover_the_range(round17):
    doc = round17
    # the 6 held-out dives with 13-15 contacts (all of seed 2006, 46.8-60 s at 160x120): the
    # bearing covered (98.9 %), the range not (75.7 % pooled, 1 of 6 dives inside 80-100 %; round
    # 16's preset 75.5 %, 1 of 6): a weakness the short dives of rounds 12-16 did not show
    sub = doc["held_out"]["subsets"]["contacts_13_15"]
    assert len(sub["dives"]) == 6
    s = sub["smoothed_with_sonar"]
    assert s["bearing_rad"]["coverage_2sd"] >= 0.95
    assert s["range_m"]["coverage_2sd"] < 0.80 and s["range_m"]["per_dive_coverage"]["share_in_80_100"] < 0.5
    old = doc["held_out_shipped_preset"]["subsets"]["contacts_13_15"]["smoothed_with_sonar"]
    assert old["range_m"]["coverage_2sd"] < 0.80


def test_round16_preset_reaches_the_coverage_bands_where_round15s_did_not(round16):
    doc = round16
    # the preset the 144 calibration dives chose against round 15's (28 dives), both on the
    # same 72 held-out dives, once each: the new one inside 90-98 % pooled and 80-100 % on
    # >= 90 % of dives in all three quantities; round 15's per-dive bearing and depth at 85 %
    # (52 of 61). The pooled RMSE the same to within 5 % (range 12.85 against 12.80 cm, bearing
    # 3.79 against 3.97 deg, depth 8.35 against 8.25 cm); per dive the new one is better on
    # fewer than half (its wider pixel sds: 39.4 / 18.1 px against 19.3 / 8.0)
    new, old = doc["held_out"]["smoothed_with_sonar"], doc["held_out_shipped_preset"]["smoothed_with_sonar"]
    assert doc["shipped_preset"]["pixel_sd_u_px"] == pytest.approx(19.34, rel=1e-3)  # round 15's
    for q in ("range_m", "bearing_rad", "depth_m"):
        assert 0.90 <= new[q]["coverage_2sd"] <= 0.98, q
        assert new[q]["per_dive_coverage"]["share_in_80_100"] >= 0.90, q
        assert new[q]["rmse"] <= 1.05 * old[q]["rmse"], q
    assert old["bearing_rad"]["per_dive_coverage"]["share_in_80_100"] < 0.90
    assert old["depth_m"]["per_dive_coverage"]["share_in_80_100"] < 0.90


def test_round17_reach_calibration_against_round16s_values_with_the_check(round17):
    doc = round17
    # round 17's committed run: the 246 dives with the reachability check on (the procedure's answer,
    # shipped) against round 16's noise values with the check on (branch wrongfish's preset),
    # both on the same 78 held-out dives once each. Both inside 90-98 % pooled; the procedure's
    # preset 1-6 % worse in RMSE (range 15.06 / 14.89 cm, bearing 3.52 / 3.31 deg, depth 10.05 /
    # 9.97 cm) and short of the issue's per-dive 90 % in bearing (89.6 %) and depth (86.6 %), where
    # round 16's values reach 95.5 / 92.5 %: not chosen, as that would be a choice on these dives
    assert doc["base_overrides"] == {"sonar_veto_reach_speed_mps": 0.1}
    assert doc["preset"].get("sonar_veto_reach_speed_mps", 0.1) == 0.1
    new, old = doc["held_out"]["smoothed_with_sonar"], doc["held_out_shipped_preset"]["smoothed_with_sonar"]
    assert doc["shipped_preset"]["pixel_sd_u_px"] == pytest.approx(39.39, rel=1e-3)  # round 16's
    for q in ("range_m", "bearing_rad", "depth_m"):
        assert 0.90 <= new[q]["coverage_2sd"] <= 0.98 and 0.90 <= old[q]["coverage_2sd"] <= 0.98, q
        assert old[q]["rmse"] <= new[q]["rmse"] <= 1.07 * old[q]["rmse"], q
    for q in ("bearing_rad", "depth_m"):
        assert new[q]["per_dive_coverage"]["share_in_80_100"] < 0.90 <= old[q]["per_dive_coverage"]["share_in_80_100"]
    # the check's gain at the procedure's own values: bearing and depth lower than the check-off run
    # of the same procedure on the same dives (3.66 deg, 10.88 cm), range within 1 %
    off = json.loads(ROUND17_NOREACH.read_text())["held_out"]["smoothed_with_sonar"] if ROUND17_NOREACH.exists() else None
    if off is not None:
        assert new["bearing_rad"]["rmse"] < off["bearing_rad"]["rmse"]
        assert new["depth_m"]["rmse"] < off["depth_m"]["rmse"]
        assert new["range_m"]["rmse"] <= 1.01 * off["range_m"]["rmse"]


@pytest.fixture(scope="module")
def round18(doc):
    # round 18's run is the committed one (calibrate_fusion.json)
    return doc


def _wilson_low(inside, n, confidence):
    # the one-sided Wilson score bound, from scipy's two-sided interval (independent of the
    # procedure's own share_lower_bound)
    from scipy.stats import binomtest

    return binomtest(inside, n).proportion_ci(confidence_level=2 * confidence - 1, method="wilson").low


def test_round18_steps_before_the_scale_are_round_17s_but_the_mixture_optimum_moved(round18, round17):
    doc = round17
    # round 18 changed step 4 only: the same 246 + 78 dives, the same step 2b as the committed
    # round-17 run (calibrate_fusion_round17.json), the same base structure (the reachability
    # check on). The mixture fit starts from the base preset's ε and ratio, and the base is now
    # round 17's output (ε 0.086, ratio 9.5; round 17 started from calset20's 0.038, 10.5): it
    # ends at another point of a flat likelihood, NLL per row 3.2236 against 3.2247, with ε 0.33
    # and ratio 6.5 (stopped at the 150-step cap)
    assert round18["base_overrides"] == doc["base_overrides"] == {"sonar_veto_reach_speed_mps": 0.1}
    assert [d["name"] for d in round18["calibration_set"]] == [d["name"] for d in doc["calibration_set"]]
    assert [d["name"] for d in round18["held_out_set"]] == [d["name"] for d in doc["held_out_set"]]
    for name in ("tail_length_offset_px", "tail_length_per_span_px"):
        assert round18["tail_span_model"][name] == pytest.approx(doc["tail_span_model"][name], rel=1e-9), name
    # the white fit from the new start too: within 1 % of round 17's (NLL per row 4.47079 against 4.47072)
    white, white17 = round18["pooled_fits"]["white"], doc["pooled_fits"]["white"]
    for name, v in white17["values"].items():
        assert white["values"][name] == pytest.approx(v, rel=0.01), name
    assert white["nll"] == pytest.approx(white17["nll"], rel=1e-4)
    assert round18["noise_model"] == doc["noise_model"] == "mixture"
    new, old = round18["pooled_fit"], doc["pooled_fit"]
    assert new["nll"] <= old["nll"] * 1.001 and new["nll"] >= old["nll"] * 0.999
    assert new["values"]["video_outlier_prob"] > 2 * old["values"]["video_outlier_prob"]


def test_round18_preset_is_the_fit_times_its_scales(round18):
    k, fit, p = round18["inflation"]["k"], round18["pooled_fit"]["values"], round18["preset"]
    assert p["pixel_sd_u_px"] == pytest.approx(math.sqrt(fit["pixel_var_u"]) * k["pixel_u"], rel=1e-4)
    assert p["pixel_sd_v_px"] == pytest.approx(math.sqrt(fit["pixel_var_v"]) * k["pixel_v"], rel=1e-4)
    assert p["mono_range_var_scale"] == pytest.approx(fit["mono_var_scale"] * k["mono"] ** 2, rel=1e-4)


def test_round18_scales_meet_both_criteria_on_the_calibration_set(round18, round17):
    doc = round17
    # the procedure's output on the calibration dives: each quantity's pooled coverage inside
    # 95-98 % and the dives inside 80-100 % a share whose one-sided 95 % Wilson bound is >= 90 %,
    # recounted here from the per-dive rows
    per_dive = round18["inflation"]["per_dive"]
    assert (per_dive["share"], per_dive["confidence"], per_dive["pooled_max"]) == (0.9, 0.95, 0.98)
    cal = round18["calibration"]
    for q in ("range_m", "bearing_rad", "depth_m"):
        f = per_dive["final"][q]
        per = [e[f"{q}_within_2sd"] for e in cal["per_dive"] if math.isfinite(e[f"{q}_within_2sd"])]
        inside = sum(0.8 <= c <= 1.0 for c in per)
        assert (f["inside"], f["dives"]) == (inside, len(per)), q
        assert 0.95 <= cal[q]["coverage_2sd"] <= 0.98, q
        assert f["met"] and not f["capped"], q
        assert _wilson_low(inside, len(per), 0.95) >= 0.90, q
        # the round-17 scale (pooled 95 % alone) stopped short of it
        old = [e[f"{q}_within_2sd"] for e in doc["calibration"]["per_dive"] if math.isfinite(e[f"{q}_within_2sd"])]
        assert _wilson_low(sum(0.8 <= c <= 1.0 for c in old), len(old), 0.95) < 0.90, q


def test_round18_held_out_meets_both_coverage_criteria_where_round_17s_did_not(round18):
    # the held-out dives scored once with the preset the round-18 procedure chose (78 dives, 67
    # scored): smoothed + sonar pooled 91.8 / 95.7 / 97.1 %, inside 80-100 % on 61 / 63 / 63 of
    # 67 dives (91.0 / 94.0 / 94.0 %); round 17's shipped preset on the same dives 92.1 / 94.6 /
    # 95.6 %, 62 / 60 / 58 (bearing and depth short of 90 %). Online + sonar too (92.4 / 95.5 /
    # 93.9 % of 66 dives). The price: wider bands (pixel sds 35.6 / 29.4 px against 23.3 / 13.9,
    # monocular x526 against x235) and RMSE range +6 %, depth +5 %, bearing -2 %
    new, old = round18["held_out"], round18["held_out_shipped_preset"]
    assert round18["shipped_preset"]["pixel_sd_u_px"] == pytest.approx(23.34, rel=1e-3)  # round 17's
    for run in ("smoothed_with_sonar", "online_with_sonar"):
        for q in ("range_m", "bearing_rad", "depth_m"):
            assert 0.90 <= new[run][q]["coverage_2sd"] <= 0.98, (run, q)
            assert new[run][q]["per_dive_coverage"]["share_in_80_100"] >= 0.90, (run, q)
    s, s_old = new["smoothed_with_sonar"], old["smoothed_with_sonar"]
    for q in ("bearing_rad", "depth_m"):
        assert s_old[q]["per_dive_coverage"]["share_in_80_100"] < 0.90, q
    assert s["bearing_rad"]["rmse"] < s_old["bearing_rad"]["rmse"]
    assert s_old["range_m"]["rmse"] < s["range_m"]["rmse"] <= 1.07 * s_old["range_m"]["rmse"]
    assert s_old["depth_m"]["rmse"] < s["depth_m"]["rmse"] <= 1.05 * s_old["depth_m"]["rmse"]
    # monocular-only range error still inside the issue's 15 %, narrowly (14.8 % smoothed, 12.0 % online)
    assert new["smoothed_without_sonar"]["range_rel_error"]["median"] <= 0.15
    assert new["online_without_sonar"]["range_rel_error"]["median"] <= 0.15


@pytest.mark.xfail(strict=True, reason="round 18's preset, smoothed without sonar: inside 80-100 % on 46 / 45 / 43 "
                                       "of 52 held-out dives (88.5 / 86.5 / 82.7 %; round 17's 81.8 / 81.8 / 80.0 %)")
def test_round18_held_out_per_dive_band_without_sonar(round18):
    s = round18["held_out"]["smoothed_without_sonar"]
    assert all(s[q]["per_dive_coverage"]["share_in_80_100"] >= 0.90 for q in ("range_m", "bearing_rad", "depth_m"))


def test_round18_13_to_15_contact_dives_still_under_cover_the_range(round18):
    # the wider monocular band does not reach them: range 72.8 % pooled, 0 of 6 dives in band
    # (round 17's preset 74.6 %, 1 of 6); their range is the sonar's between contacts 3.7 s apart
    s = round18["held_out"]["subsets"]["contacts_13_15"]["smoothed_with_sonar"]
    assert s["range_m"]["coverage_2sd"] < 0.80 and s["range_m"]["per_dive_coverage"]["share_in_80_100"] < 0.5
