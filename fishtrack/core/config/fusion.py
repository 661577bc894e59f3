"""Configuration for state estimation and fusion (thesis ch. 5, §6.2).

``FusionConfig`` holds every number the estimators of :mod:`fishtrack_jax.estimation` use:
the measurement noise of the camera (pixel position, eq. 5.1–5.5), of the feature-scaling
monocular range (eq. 5.10–5.12 with the fish-size priors of §5.4), of the sonar (eq. 5.6–5.7),
the process noise of the motion model, the Mahalanobis gate, the thesis's hold-last rule
(§5.3.3) and the EKF's initial state. Defaults are the thesis's values where it gives one; the
others are chosen and marked "(chosen)".

Units: metres, seconds, radians, pixels. Variances are stored as standard deviations where a
person would set them by hand (pixel noise, sonar noise) and as variances where the thesis
states variances (the fish priors).
"""

from __future__ import annotations

import dataclasses
import math
import numbers

from .camera import FishPrior

__all__ = ["FusionConfig"]

_MOTION_MODELS = ("cv", "cv_image", "ct")
_MONO_LENGTH_CUES = ("tail", "tail+extent")
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")
_NONE = ("none", "null", "")


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Noise, gating and motion-model settings of the estimators (thesis ch. 5).

    Frames: body, camera and sonar frames are X forward, Y starboard, Z down; sensor
    mountings (eq. 5.14) come from the dive metadata (``fishtrack.core.config.SensorMounting``),
    not from here.
    """

    # --- camera: image-plane position (eq. 5.1–5.5, 5.13's σu², σv²) -------------------
    #: σ_u, standard deviation of the fish's image column (centroid / keypoint centre), px.
    #: The thesis names σu² (eq. 5.13) without a value (chosen: 2 px at 320×240).
    pixel_sd_u_px: float = 2.0
    #: σ_v, standard deviation of the fish's image row, px (chosen, as σ_u).
    pixel_sd_v_px: float = 2.0

    # --- feature-based scaling (eq. 5.10–5.12, §5.4) -----------------------------------
    #: L, tail length of the target fish, m (§5.4: 9 cm).
    tail_length_m: float = FishPrior.tail_length_m
    #: σ_L², variance of the tail length prior, m² (§5.4: 0.5 cm²).
    tail_length_var_m2: float = FishPrior.tail_length_var_m2
    #: S, width of the fish's body-line (central pattern), m (§5.4: 0.7 cm).
    body_line_width_m: float = FishPrior.body_line_width_m
    #: σ_S², variance of the body-line width prior, m² (§5.4: 0.05 cm²).
    body_line_width_var_m2: float = FishPrior.body_line_width_var_m2
    #: σ_l, standard deviation of the measured tail length l, px (eq. 5.13's σ_l²; chosen).
    tail_length_sd_px: float = 1.0
    #: σ_s, standard deviation of the measured body-line width s, px (eq. 5.13's σ_s²;
    #: chosen: a quarter pixel, the width being averaged along a section of the line).
    body_line_width_sd_px: float = 0.25
    #: Multiplier on the propagated monocular-range variance (1 = trust eq. 5.13's
    #: propagation). ``fit_variances`` calibrates it against the sonar where both overlap.
    mono_range_var_scale: float = 1.0
    #: Prior sd of log κ, κ = the fish's true size / the size prior (the EKF's seventh state,
    #: a per-dive bias of the monocular range that the sonar calibrates). Default: the tail
    #: prior's relative sd, √0.5 cm² / 9 cm = 0.079 (§5.4).
    mono_scale_sd: float = math.sqrt(0.5e-4) / 0.09

    # --- sonar (eq. 5.6–5.7) -----------------------------------------------------------
    #: Standard deviation of a sonar contact's slant range ρ, m (chosen: about one 2.5 cm
    #: bin of the thesis's 5 m / 200-bin setting, eq. 5.6, plus the fish's extent).
    sonar_range_sd_m: float = 0.03
    #: Standard deviation of a sonar contact's bearing φ, rad (chosen: 1.5°, about half the
    #: Micron's 3° horizontal beam).
    sonar_bearing_sd_rad: float = math.radians(1.5)

    # --- motion model (§6.2 future work) ----------------------------------------------
    #: Motion model and state coordinates of the fish relative to the vehicle (see
    #: fishtrack_jax.estimation.motion): "cv", constant velocity in the body frame, or
    #: "cv_image", constant rates of the normalised image coordinates and forward distance in
    #: the camera frame (no spurious range information from bearing-only video updates), or
    #: "ct", a nearly-constant turn in the body frame (a turn-rate state; for a fish circling).
    motion_model: str = "cv_image"
    #: q_ω, random-walk spectral density of the turn rate ("ct"), rad²/s³ (chosen: the turn
    #: rate changes by about 0.1 rad/s within a second).
    turn_rate_psd_rad2ps3: float = 0.01
    #: Initial turn-rate standard deviation ("ct"), rad/s (chosen).
    initial_turn_rate_sd_radps: float = 0.5
    #: q, spectral density of the white acceleration per axis, m²/s³ (chosen: 0.02, a fish
    #: changing its relative speed by about 0.15 m/s within a second; synthetic dives of a
    #: followed fish give consistent NEES with it).
    accel_psd_m2ps3: float = 0.02
    #: The forward axis's spectral density over ``accel_psd_m2ps3`` ("cv_image": q on the
    #: forward distance X′ is this × q, the image coordinates keep q/X′²; no effect on "cv" /
    #: "ct"). Why (issue 12, round 13): the range of a followed fish changes faster than its
    #: bearing (the vehicle turns to keep it centred but closes and opens the distance more
    #: slowly), so one q is too stiff for the range between sonar contacts and too loose for
    #: the bearing next to wrong-fish rows (chosen: 1, the model before; ``video_tracking()``
    #: holds the calibration's value).
    accel_psd_forward_ratio: float = 1.0
    #: τ, time constant with which the relative velocity decays, s (an integrated
    #: Ornstein–Uhlenbeck model: the vehicle follows the fish); None = constant velocity.
    #: Between sonar contacts 4 s apart, a persistent range rate extrapolates badly (chosen: 4 s).
    velocity_tau_s: float | None = 4.0

    # --- correlated video errors: Gauss–Markov bias states (motion.StateLayout) --------
    #: Model the image position's error as white noise plus a first-order Gauss–Markov bias
    #: (b_u, b_v) with the sds and time constant below (two extra states, fitted by
    #: ``fit_variances``).
    pixel_bias: bool = False
    #: Stationary sd of the column bias b_u, px (chosen).
    pixel_bias_sd_u_px: float = 3.0
    #: Stationary sd of the row bias b_v, px (chosen).
    pixel_bias_sd_v_px: float = 2.0
    #: Time constant of the pixel biases, s (chosen: "a bias that lasts seconds").
    pixel_bias_tau_s: float = 2.0
    #: Model the monocular range's error as white noise plus a Gauss–Markov log-range bias b_m
    #: (D = X_c e^(−s − b_m)), one extra state.
    mono_bias: bool = False
    #: Stationary sd of b_m (relative range error; chosen: 10 %).
    mono_bias_sd: float = 0.1
    #: Time constant of b_m, s (chosen: the ~3 s of the tail-length error).
    mono_bias_tau_s: float = 3.0

    # --- gating ------------------------------------------------------------------------
    #: Probability mass of the chi-square gate: a measurement whose squared Mahalanobis
    #: distance exceeds the chi-square quantile (dof = measurement size) is rejected.
    gate_probability: float = 0.999
    #: Whether the EKF gates at all (fitting switches gating off: it is not differentiable).
    use_gate: bool = True
    #: After this many consecutive gated sonar contacts the next one is applied anyway with
    #: the prediction's covariance inflated (the filter is lost, not the sonar); 0 = never.
    reacquire_after_sonar: int = 2
    #: The same for video frames (30 = one second of rejected frames).
    reacquire_after_camera: int = 30
    #: The estimator's own floor: video rows whose confidence (in [0, 1]) is below this are
    #: rejected by the EKF (``FLAG_LOW_CONFIDENCE``) (chosen: 0.5, a detection rated no
    #: likelier than not to be the fish is not a measurement of it). It guards any
    #: confidence stream handed to the filter (``build_stream(video_confidence=...)``, a
    #: user's own detector); fishtrack's two video paths have already marked their frames
    #: invalid below their own calibrated thresholds (``ConfidenceConfig.gabor_threshold``,
    #: ``.sift_threshold``), which are at or above it.
    min_video_confidence: float = 0.5
    #: Down-weight the accepted video frames by their confidence, R / confidence (off by
    #: default: the confidence is a first mapping, and the presets were calibrated without it).
    video_confidence_weighting: bool = False
    #: Exponent γ of the pixel noise's dependence on the detection confidence c of a video
    #: frame: σ(c) = σ · c^(−γ) for σ_u and σ_v (0: every frame the same sd; issue 12, a
    #: frame the path doubts gets a wider band instead of every frame a wide one). Fitted
    #: with the pixel sds by ``python -m benchmarks.calibrate_fusion`` (its "confidence"
    #: noise model); a preset sets it only where that fit was better held out.
    video_confidence_noise_exponent: float = 0.0

    # --- outlier-robust video update (issue 12: one preset for clear and fooled frames) ---
    #: Treat each video row as drawn from a two-component mixture: on the fish (the white
    #: pixel noise above) with probability 1 − ε, off it (the same noise × the sd ratio below:
    #: a second fish, weed, a foreshortened fish) with probability ε. The EKF's update is the
    #: moment-matched mixture of the two Kalman updates, weighted by each component's
    #: likelihood of the innovation, and its log-likelihood the mixture's (exact under the
    #: Gaussian prediction), so the fit sees it. The gate then tests the off-fish component's
    #: NIS. Off by default (the presets before it were calibrated without it).
    video_outlier_model: bool = False
    #: ε, the prior probability that an accepted video row is off the fish (chosen: 0.1;
    #: ``python -m benchmarks.calibrate_fusion`` fits it with the pixel sds).
    video_outlier_prob: float = 0.1
    #: The off-fish component's sd over the on-fish one's (chosen: 10, a clear frame's few
    #: pixels against the tens of pixels of a fooled one; fitted by the calibration).
    video_outlier_sd_ratio: float = 10.0
    #: ρ, the persistence of the off-fish state from one video row to the next: the rows'
    #: off-fish states form a two-state Markov chain with stationary probability ε, and a
    #: row's prior is ε(1 − ρ) + ρ × the last row's posterior (0: independent rows, the
    #: mixture above). A path that follows a second fish or weed does so for seconds, which
    #: independent rows read as the fish turning (chosen: 0; the calibration's "markov"
    #: noise model fits it with ``video_outlier_clutter``: ρ 0.81, but a worse pooled NLL than
    #: the independent mixture on the calibration dives, so the preset leaves it off).
    video_outlier_persistence: float = 0.0
    #: The off-fish component as clutter: a row off the fish keeps the prediction (its
    #: likelihood stays the wide Gaussian's). Without it the off-fish component is a wide
    #: measurement of the fish, so thirty frames a second of a second fish 90 px away still
    #: drag the state onto it within seconds (chosen: False, the model the presets before it
    #: were calibrated with; the "markov" calibration fits with it on).
    video_outlier_clutter: bool = False

    # --- heading-dependent image anchor (README "Position bias (§5.2)") ------------------
    #: Predict the video path's image anchor instead of the body centre: the mean of the
    #: projections of the fish's two ends, centre ± (L/2)·v̂ with v̂ the state's relative
    #: velocity direction (a yawed fish's nearer end looks larger, so any image-anchored point
    #: moves by ≈ (L/4)·sin δ / Z of its length towards it, which one frame does not show but
    #: the 3-D velocity does). L = ``FishPrior.length_m`` × the state's size scale κ.
    video_heading_anchor: bool = False
    #: Speed below which the heading is taken as unknown, m/s: v̂ = v / √(|v|² + v₀²), so a
    #: resting fish's anchor is its centre (chosen: 0.05, a few px a frame at a metre; the
    #: synthetic fish swim at 0.1–0.4 m/s).
    video_heading_anchor_speed_mps: float = 0.05
    #: The fish's mean length used for L, m (§5.4's 30 cm largemouth bass).
    video_heading_anchor_length_m: float = FishPrior.length_m

    # --- the sonar's veto of video stretches on another object (issue 12, round 11) ------
    #: Split the video path's positions into tracklets (runs that one object's motion can
    #: explain) and reject every frame of a tracklet whose nearest sonar check contradicts it:
    #: a sonar contact whose predicted image column lies farther from the tracklet's than
    #: ``sonar_veto_lengths`` fish lengths or the contact's 2σ bearing band, the wider. On the
    #: calibration dives the Gabor path's stretches on a second fish are separate tracklets
    #: (it jumps 40–85 px between the fish), 0.8–1.2 fish lengths off the contact, and a
    #: likelihood model sees each of their frames as inside its band (README "Known limits").
    #: Offline (``smooth``) a tracklet takes the verdict of the nearest check either side;
    #: online only of checks at or before the frame (``fishtrack_jax.estimation.identity``).
    video_sonar_veto: bool = False
    #: A valid video position continues a tracklet whose last position lies within
    #: (``tracklet_jump_width`` + ``tracklet_speed_width_s`` × the time since) × the image
    #: width (chosen: 0.06 and 0.3/s: 19 px between frames at 320 px wide, 3× the largest
    #: step of the path on one fish on the calibration dives; a fish crossing the frame in
    #: 3 s; the jumps onto the other fish there are 40–85 px).
    tracklet_jump_width: float = 0.06
    tracklet_speed_width_s: float = 0.3
    #: A tracklet not continued for longer than this ends, s (chosen: 1 s, a fish can reappear
    #: anywhere after that).
    tracklet_max_gap_s: float = 1.0
    #: Tracklet slots the labeller keeps (chosen: 4; two fish and weed seldom make more).
    tracklet_slots: int = 4
    #: Leave out of the filter the frames of tracklets with fewer valid frames than this
    #: (online: fewer so far), with or without sonar (0 or 1: none; issue 12, round 13). Why:
    #: on the calibration dives 30 of the 72 frames in tracklets under 8 frames are off the
    #: fish (the path's jumps to the other fish or weed for a frame or two), against 248 of
    #: 2940 in longer ones; with 3 the calibration pool's bearing RMSE goes 2.48 → 1.90° and
    #: range 14.75 → 13.68 cm, but the tracked share 78 → 70 % (the isolated frames kept the
    #: state confirmed). Held out, recalibrated: 8.9 cm / 1.92° against 10.2 cm / 2.35°, but
    #: on 70 % of the frames against 83 % (two head-on dives never tracked), the frames still
    #: scored the same or worse (chosen: 0, off; docs/uncertainty.md, candidate 4).
    tracklet_min_frames: int = 0
    #: Video rows within this of a contact's time are checked against it (the median of each
    #: tracklet's offsets there), s (chosen: 0.5 s; at 0.25 s the one contradicting contact of
    #: calibration dive two-fish 320×240 seed 1001 had no valid frame near it).
    sonar_veto_window_s: float = 0.5
    #: The check's tolerance, fish lengths at the contact's range, or the contact's own 2σ
    #: bearing band where that is wider (chosen: 0.5, half a body: a position farther than
    #: that from the fish the sonar saw is not on it; on the calibration dives the on-fish
    #: checks lie within 0.23 L of the contact, those on the other fish 0.7–1.2 L).
    sonar_veto_lengths: float = 0.5
    #: The fish length the check scales by, m (§5.4).
    sonar_veto_fish_length_m: float = FishPrior.length_m
    #: How a tracklet's checks give a frame's verdict: "unanimous" vetoes a tracklet only
    #: where no check of it (online: none so far) confirms it; "nearest" takes the check
    #: nearest in time (either side; online the latest), so a tracklet that slid from one fish
    #: onto the other without a jump loses only its part near the contradicting check
    #: (chosen: "nearest", the better on the calibration dives — pooled bearing RMSE 2.36°
    #: against 2.83°, two of their two-fish dives slide onto the other fish; "unanimous" is
    #: safer against a wrong contact: on six held-out dives the last contact, from a scan cut
    #: by the recording's end, is 0.55 L off the fish with a bearing sd of 0.6°, and "nearest"
    #: vetoes the right fish's last seconds there; docs/uncertainty.md).
    sonar_veto_rule: str = "nearest"
    #: A contact checks (confirms or contradicts) only where its whole window
    #: (± ``sonar_veto_window_s``) lies inside the recording's frames (issue 12, round 12).
    #: Why: a contact at the recording's end comes from a scan the end may have cut (its
    #: echo region clipped at the last ping, its bearing sd from that clipped region), and
    #: the rows after it that would show the fish are missing; such a contact, 0.55 L off
    #: the fish with a 0.6° sd, vetoed the right fish's last ~1.8 s on six held-out dives.
    #: The frames it would have judged take the verdict of the tracklet's other checks.
    sonar_veto_whole_window: bool = False
    #: The range check (issue 12, round 15; 0: off): a contact also contradicts a tracklet
    #: whose monocular range there (the median over its rows in the window) differs from the
    #: contact's camera distance by more than this, in |log|, where at least
    #: ``sonar_veto_range_min_rows`` of those rows have a range. Why: the 2-D sonar cannot see
    #: elevation, so a second fish at nearly the same bearing but another height passes the
    #: column check (calibration two-fish 160×120 seed 1002: 0.32 L off in column, its range
    #: log −0.45 short of the contact's); on the calibration dives' on-target checks with ≥ 4
    #: rows |log| ≤ 0.12, with 1–3 rows up to 0.71 (chosen: 0.3 and 4; 0.25–0.4 veto the same
    #: rows there; docs/uncertainty.md "Round 15"; 0.3 in ``video_tracking()``).
    sonar_veto_range_log: float = 0.0
    sonar_veto_range_min_rows: int = 4
    #: With the range check and ``sonar_veto_whole_window``: a contact whose window the
    #: recording's end cuts checks by its range only, and only to contradict (round 15; a cut
    #: scan clips the echo's bearing extent, not its range: on the calibration dives the 10
    #: cut contacts' bearing RMSE is 1.27°, the whole ones' 0.31°, their ranges as good).
    sonar_veto_cut_range_only: bool = False
    #: Rivals (round 15): a frame of a tracklet no contact checked is vetoed where a frame of
    #: another tracklet a contact confirmed lies within ``sonar_veto_rival_s`` of it (online:
    #: at or before it) — the sonar saw the fish there, so the concurrent object is not it.
    sonar_veto_rivals: bool = False
    sonar_veto_rival_s: float = 1.0
    #: Unchecked short tracklets (round 15; 0 or 1: off): the frames of a tracklet no contact
    #: checked with fewer valid frames than this (online: so far) are vetoed; unlike
    #: ``tracklet_min_frames`` a tracklet a contact confirmed is kept however short.
    sonar_veto_unchecked_min_frames: int = 0
    #: Reachability (issue 12, round 17; 0: off): a tracklet no contact checked is vetoed
    #: where a contact outside its window could not have been it — the lateral offset (m, at
    #: the contact's camera distance) of its ``sonar_veto_reach_rows`` rows nearest in time
    #: to the contact, less this speed × their time from it, exceeds the check's own
    #: tolerance (``sonar_veto_lengths`` fish lengths or the contact's 2σ bearing band) in the
    #: median: the check's tolerance grown by a plausible sideways fish speed per second
    #: away from the contact. Offline every contact counts and the verdict holds for the
    #: whole tracklet; online only contacts at or before the frame and the tracklet's rows up
    #: to it. With ``sonar_veto_whole_window`` contacts whose window the recording's end cuts
    #: do not count (their bearing is clipped). Why: with slow sweeps most wrong-fish
    #: stretches have no contact in their window (round 16's calibration dives: 98 of 108
    #: off-fish tracklets unchecked). Chosen: 0.1 m/s in ``video_tracking()`` (of 0.05–0.3 on
    #: the calibration dives: bearing RMSE 3.42 → 3.15°, 210 off-fish rows vetoed for 21
    #: on-fish ones; 5–20 rows the same); docs/uncertainty.md "Round 17".
    sonar_veto_reach_speed_mps: float = 0.0
    sonar_veto_reach_rows: int = 10

    # --- lost state ----------------------------------------------------------------------
    #: The fused state is reported lost (``state_valid`` False, its columns NaN, not
    #: extrapolated) where no sensor has confirmed the fish (an accepted update) for longer
    #: than this, s (chosen: a little over one 4 s sweep of the thesis's sector scan, so a fish
    #: the sonar still sees once a sweep stays tracked; the constant-velocity prediction
    #: drifts by tens of cm within a few seconds). With ``smooth`` the time to the nearest
    #: confirmation before or after counts.
    lost_after_s: float = 4.5

    # --- consistency diagnostics (normalised innovation squared, NIS) --------------------
    #: Probability mass of the two-sided NIS band: a consistent filter's NIS of an m-dim
    #: measurement lies between the chi-square(m) quantiles (1 ∓ p)/2 for a fraction p of rows.
    nis_band_probability: float = 0.95
    #: Warn (``Track.info["consistency"]``, the terminal) when a sensor's fraction of rows
    #: inside the band is below this (chosen: 0.85, ten points under the nominal 95 %, well
    #: outside the sampling spread of a few hundred rows; on simulated dives a filter whose
    #: noise sds are mis-set ×3 falls to ~40 % (too small) or ~83 % (too large)).
    nis_min_inside_fraction: float = 0.85
    #: Also warn when a sensor's mean NIS / dof is above this or below its inverse (chosen:
    #: 2; the mean is 1 for a consistent filter; on simulated dives ~5 or ~0.4 with the
    #: noise sds mis-set ×3, the monocular range's part being unchanged).
    nis_mean_ratio_limit: float = 2.0
    #: Judge a sensor only with at least this many updates (chosen: 20; fewer say little).
    nis_min_rows: int = 20

    # --- per-recording fit (fit-fusion) --------------------------------------------------
    #: A parameter whose fitted relative standard error (Cramér–Rao, √diag of the inverse
    #: Hessian of log σ²) exceeds this is poorly determined: fit-fusion says so and keeps the
    #: starting (calibrated) value (chosen: 0.5, a variance known no better than ×/÷ 1.6;
    #: ~8 sonar contacts give √(2/8) = 0.5).
    fit_max_relative_se: float = 0.5

    # --- hold-last rule (§5.3.3) -------------------------------------------------------
    #: Seconds a sonar range is held after its contact; after that the rule falls back to
    #: feature scaling (chosen: two sweeps of the thesis's 4 s sector scan).
    hold_timeout_s: float = 8.0
    #: Standard deviation of the rate at which the held range goes stale, m/s: the held
    #: range's variance grows by (rate · age)² (chosen).
    hold_range_drift_sd_mps: float = 0.1

    # --- EKF initial state ---------------------------------------------------------------
    #: Initial fish distance straight ahead of the camera, m (chosen: §5.4's < 2 m).
    initial_range_m: float = 1.0
    #: Initial position standard deviation per axis (body frame), m.
    initial_position_sd_m: float = 1.0
    #: Initial velocity standard deviation per axis, m/s.
    initial_velocity_sd_mps: float = 0.5
    #: A per-frame estimate is reported valid when its largest position standard deviation is
    #: below this, m (chosen).
    max_valid_position_sd_m: float = 0.5

    # --- the Gabor path's tail span, read as the tail's length (issue 12) -----------------
    #: The tail's projected length l the monocular range divides (eq. 5.10) is predicted
    #: from the Gabor path's fitted tail-line span as l = ``tail_length_offset_px`` +
    #: ``tail_length_per_span_px`` · span (``fishtrack.monocular.monocular_ranges``; its pixel
    #: sd × the gain). Default the thesis's l = span; ``video_tracking()`` holds the fit of
    #: the calibration set (``benchmarks.calibrate_fusion`` step 2b: on-fish frames, Theil–Sen
    #: of the true length on the span, the intercept the median residual). Why: the Gabor
    #: kernel's length (σy = 4 px) lengthens a short tail's line, so spans of 10–12 px read
    #: ~+36 % long and the range as much short, spans above 20 px about right; a predictor of
    #: l from the span (rather than the span model inverted, which divides its noise by a
    #: gain below 1) removes that bias without widening the scatter.
    tail_length_offset_px: float = 0.0
    #: The gain of the predictor above (> 0; 1 = the thesis).
    tail_length_per_span_px: float = 1.0
    #: Relative sd of the predicted tail length, on top of ``tail_length_sd_px`` (gain ×) in
    #: quadrature: σ_l = √((gain · σ_px)² + (r · l)²) (issue 12, round 13). Why: on the
    #: calibration dives' on-fish frames the log error of the predicted length has about the
    #: same spread on 10 px and 30 px tails (it is the tail line's fit, which scales with the
    #: tail), so a fixed pixel sd makes small tails' ranges far too wide and large ones' too
    #: narrow, and one variance scale cannot fit both. Default 0 (the fixed pixel sd alone).
    tail_length_rel_sd: float = 0.0

    # --- the fish's extent along the body axis as a second length cue (issue 12, round 14) --
    #: Which image lengths the Gabor path's monocular range divides
    #: (``fishtrack.monocular.monocular_ranges``): ``"tail"`` (the thesis: the tail line's
    #: length, with the body-line width where measured) or ``"tail+extent"``: that range and
    #: the range from the fish's **extent along its body axis** (the tail line's midpoint to
    #: the lateral band's far end, :func:`fishtrack.monocular.extent_px_from_lines`),
    #: D_E = f · ``extent_length_fraction`` · L / extent, averaged in log with the weight
    #: ``extent_weight`` on D_E — unless D_E reads farther than the tail's range by more than
    #: ``extent_guard_log`` (log ratio), where the tail's range is kept alone: the extent only
    #: shrinks (yaw foreshortens it, an occluder or a short band cuts it) while the tail's
    #: height does not, so an extent much shorter than the tail predicts is not the fish's.
    #: Why: on the calibration dives' on-fish frames the tail line's fit has a log error of
    #: 1.4826 × MAD 0.15 that lasts seconds (the monocular range's frame errors, 62 % of the
    #: fused range's squared error, round 13), the extent 0.08, and the two are only weakly
    #: correlated (r 0.26 with the band's length); docs/uncertainty.md "Round 14".
    mono_length_cue: str = "tail"
    #: The extent over the fish's length prior ``FishPrior.length_m`` (step 2b of
    #: ``benchmarks.calibrate_fusion``: the median of extent / true projected length on the
    #: calibration set's on-fish frames).
    extent_length_fraction: float = 0.80
    #: Relative sd of the extent (per frame, the log error's 1.4826 × MAD; step 2b).
    extent_rel_sd: float = 0.08
    #: Weight of the extent's log-range in ``"tail+extent"`` (in [0, 1]; 0 is the tail alone).
    extent_weight: float = 0.8
    #: Log ratio D_E / D_tail above which ``"tail+extent"`` keeps the tail's range alone (> 0).
    extent_guard_log: float = 0.5
    #: Gain c of the two cues' disagreement in the combined range's relative variance:
    #: ``"tail+extent"`` adds c · (log D_E − log D_T)² (where both are measured; ≥ 0, 0 =
    #: none). Why: where the cues disagree one of them is wrong — the tail line caught a fin
    #: (clear, two-fish) or the extent is foreshortened or cut (head-on, occluded) — and a
    #: frame does not say which; on the calibration dives' on-fish frames the combined
    #: range's 2σ coverage with one relative sd falls from 96 % (cues within 0.1 in log) to
    #: 61 % (more than 0.5 apart), with c = 0.32 (step 2b's maximum-likelihood fit) about
    #: 94 / 88 %. Off in ``video_tracking()``: calibrated with it (round 14's candidate 2)
    #: the calibration range RMSE was the same (13.11 against 13.15 cm) and the bearing worse
    #: (2.51 against 2.47°).
    extent_disagreement_gain: float = 0.0

    def __post_init__(self) -> None:
        # Coerce first (a hand-edited JSON file gives "2.5" or "true"), then check ranges.
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _coerce(f.name, f.type, getattr(self, f.name)))
        if self.motion_model not in _MOTION_MODELS:
            raise ValueError(
                f"FusionConfig.motion_model must be one of {_MOTION_MODELS}, got {self.motion_model!r}")
        positive = ("pixel_sd_u_px", "pixel_sd_v_px", "tail_length_m", "tail_length_var_m2",
                    "body_line_width_m", "body_line_width_var_m2", "tail_length_sd_px",
                    "body_line_width_sd_px", "mono_range_var_scale", "mono_scale_sd", "sonar_range_sd_m",
                    "sonar_bearing_sd_rad", "accel_psd_m2ps3", "turn_rate_psd_rad2ps3",
                    "initial_turn_rate_sd_radps", "pixel_bias_sd_u_px", "pixel_bias_sd_v_px",
                    "pixel_bias_tau_s", "mono_bias_sd", "mono_bias_tau_s", "hold_timeout_s",
                    "initial_range_m", "initial_position_sd_m", "initial_velocity_sd_mps",
                    "max_valid_position_sd_m", "lost_after_s", "tail_length_per_span_px", "nis_mean_ratio_limit",
                    "fit_max_relative_se", "video_outlier_sd_ratio", "video_heading_anchor_speed_mps",
                    "video_heading_anchor_length_m", "tracklet_jump_width", "tracklet_speed_width_s",
                    "tracklet_max_gap_s", "sonar_veto_window_s", "sonar_veto_lengths",
                    "sonar_veto_fish_length_m", "accel_psd_forward_ratio", "sonar_veto_rival_s")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FusionConfig.{name} must be positive and finite, got {value}")
        if self.mono_length_cue not in _MONO_LENGTH_CUES:
            raise ValueError(f"FusionConfig.mono_length_cue must be one of {_MONO_LENGTH_CUES}, "
                             f"got {self.mono_length_cue!r}")
        for name in ("extent_length_fraction", "extent_rel_sd", "extent_guard_log"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"FusionConfig.{name} must be positive and finite, got {getattr(self, name)}")
        if not (math.isfinite(self.extent_disagreement_gain) and self.extent_disagreement_gain >= 0):
            raise ValueError("FusionConfig.extent_disagreement_gain must be >= 0 and finite, "
                             f"got {self.extent_disagreement_gain}")
        if not (math.isfinite(self.extent_weight) and 0.0 <= self.extent_weight <= 1.0):
            raise ValueError(f"FusionConfig.extent_weight must be in [0, 1], got {self.extent_weight}")
        if not (math.isfinite(self.tail_length_rel_sd) and self.tail_length_rel_sd >= 0):
            raise ValueError(f"FusionConfig.tail_length_rel_sd must be >= 0 and finite, got {self.tail_length_rel_sd}")
        if not (math.isfinite(self.hold_range_drift_sd_mps) and self.hold_range_drift_sd_mps >= 0):
            raise ValueError("FusionConfig.hold_range_drift_sd_mps must be >= 0, "
                             f"got {self.hold_range_drift_sd_mps}")
        if self.velocity_tau_s is not None and not (math.isfinite(self.velocity_tau_s) and self.velocity_tau_s > 0):
            raise ValueError(f"FusionConfig.velocity_tau_s must be positive or None, got {self.velocity_tau_s}")
        for name in ("reacquire_after_sonar", "reacquire_after_camera"):
            if getattr(self, name) < 0:
                raise ValueError(f"FusionConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("min_video_confidence", "nis_min_inside_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"FusionConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if not (math.isfinite(self.video_confidence_noise_exponent) and self.video_confidence_noise_exponent >= 0):
            raise ValueError("FusionConfig.video_confidence_noise_exponent must be >= 0 and finite, "
                             f"got {self.video_confidence_noise_exponent}")
        if not (math.isfinite(self.video_outlier_persistence) and 0.0 <= self.video_outlier_persistence < 1.0):
            raise ValueError("FusionConfig.video_outlier_persistence must be in [0, 1), "
                             f"got {self.video_outlier_persistence}")
        if not 0.0 < self.video_outlier_prob < 1.0:
            raise ValueError(f"FusionConfig.video_outlier_prob must be in (0, 1), got {self.video_outlier_prob}")
        if not 0.0 < self.nis_band_probability < 1.0:
            raise ValueError(f"FusionConfig.nis_band_probability must be in (0, 1), got {self.nis_band_probability}")
        if self.sonar_veto_rule not in ("unanimous", "nearest"):
            raise ValueError(f"FusionConfig.sonar_veto_rule must be 'unanimous' or 'nearest', got {self.sonar_veto_rule!r}")
        if not (math.isfinite(self.sonar_veto_range_log) and self.sonar_veto_range_log >= 0):
            raise ValueError("FusionConfig.sonar_veto_range_log must be >= 0 and finite (0: no range check), "
                             f"got {self.sonar_veto_range_log}")
        if self.sonar_veto_unchecked_min_frames < 0:
            raise ValueError("FusionConfig.sonar_veto_unchecked_min_frames must be >= 0, got "
                             f"{self.sonar_veto_unchecked_min_frames}")
        if not (math.isfinite(self.sonar_veto_reach_speed_mps) and self.sonar_veto_reach_speed_mps >= 0):
            raise ValueError("FusionConfig.sonar_veto_reach_speed_mps must be >= 0 and finite (0: no reachability "
                             f"check), got {self.sonar_veto_reach_speed_mps}")
        if self.sonar_veto_reach_rows < 1:
            raise ValueError(f"FusionConfig.sonar_veto_reach_rows must be >= 1, got {self.sonar_veto_reach_rows}")
        if self.sonar_veto_range_min_rows < 1:
            raise ValueError(f"FusionConfig.sonar_veto_range_min_rows must be >= 1, got {self.sonar_veto_range_min_rows}")
        if self.tracklet_min_frames < 0:
            raise ValueError(f"FusionConfig.tracklet_min_frames must be >= 0, got {self.tracklet_min_frames}")
        if self.tracklet_slots < 1:
            raise ValueError(f"FusionConfig.tracklet_slots must be >= 1, got {self.tracklet_slots}")
        if self.nis_min_rows < 1:
            raise ValueError(f"FusionConfig.nis_min_rows must be >= 1, got {self.nis_min_rows}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"FusionConfig.gate_probability must be in (0, 1), got {self.gate_probability}")

    @classmethod
    def video_tracking(cls, **overrides) -> "FusionConfig":
        """Noise settings for the Gabor video path as the tracker measures it (its default).

        The defaults above describe white measurement noise, the model the filter assumes
        (and the one ``simulate`` draws). The tuned Gabor path's errors are not white: on
        synthetic clear dives at 320×240 its image position has an RMS error of 4.5 px
        (column) and 2.9 px (row), mostly a bias that lasts seconds (the §5.2
        intersection-plus-offset is not the body centre), and its tail length an RMS error of
        4.3 px of ~28 px that follows the tail beat and the pose for ~3 s. A filter fed 30
        such frames a second as if independent is overconfident (truth inside the reported
        2σ band for 33 % of frames in range, 40 % in bearing). The values before issue 12 were the measured
        errors, inflated (pixels ×2.2; monocular variance ×100 ≈ the frames in 3 s) until the
        2σ coverage on those dives is ~95 % or more; ``fishtrack fit-fusion`` refits them
        for a recording.

        The principled alternative is ``pixel_bias=True`` / ``mono_bias=True`` (Gauss–Markov
        bias states, fitted by ``fit-fusion``): on synthetic measurements with AR(1) errors it
        gives ~95 % 2σ coverage at the white-noise sds, where this inflation does not (see
        tests/test_estimation_bias.py). It is not this preset's default, as it is not better on
        every one of the tracker's synthetic dives. With bias parameters derived from the
        error autocorrelation on training dives (clear seeds 0–2; pixels white 5.2/1.5 px +
        bias 2.9/2.6 px, τ 3 s; log monocular range bias 0.21, τ 0.8 s, propagated variance
        ×0.25), the RTS-smoothed range RMSE is 0.096/0.059/0.207 m on seeds 0/1/2 against this
        preset's 0.102/0.005/0.352 m (worse on seed 1), and on held-out seed 7 range 0.039 m
        against 0.083 m, bearing 0.51° against 0.53°, but depth 0.013 m against 0.011 m; 2σ
        coverage is ≥ 0.84 with it and ≥ 0.62 with this preset (mostly 1.00 with both:
        bearing is overcovered by either). See tests/test_tracking_bias.py.

        Since issue 12's fourth round the preset runs with the sonar's veto of video
        stretches on another object (``video_sonar_veto``, rule "nearest"), and the pixel sds,
        the monocular scale and the off-fish mixture (``video_outlier_model``) are those
        ``python -m benchmarks.calibrate_fusion`` derives with it on 28 calibration dives
        (seeds 1000/1001 × every scenario × 160×120 and 320×240, 10 s, and seed 1002 at
        160×120, 17.6 s, for clear, murky, seaweed and two-fish; 2–4 sonar contacts a dive):
        the pooled innovation-likelihood fit gives an on-fish σ of 1.21 / 0.62 px, ε = 24.8 %
        of the accepted frames off the fish with 6.3× that sd, monocular ×0.10 (NLL per row
        3.73; white 4.61). Each sensor's coverage scale (column sd for bearing, monocular
        variance for range, row sd for depth), the smallest reaching 95 % pooled calibration
        coverage with the others held, over three passes (``--scale-passes 3``) until all
        three reach it together, now stays inside its bracket: bearing 17.06, depth 17.08,
        range 19.59 (before the veto bearing and depth ran to the bound 20). Held out (24
        dives, seeds 2000/2001; the four seaweed ones never tracked), smoothed with sonar:
        pooled 2σ coverage range / bearing / depth 100 / 95.7 / 94.7 % (before this round
        100 / 94.2 / 90.9 %), RMSE 9.3 cm / 2.8° / 6.4 cm (9.9 cm / 3.8° / 7.0 cm), inside
        80–100 % on 20 / 20 / 19 of 20 dives; docs/uncertainty.md. The tail and body-line sds
        are the measured ones above (the calibration held them).

        Round 12 (the same 28 + 24 dives, ``--scale-passes 3 --k-max 40``): the tail's length
        is predicted from the Gabor path's span, l = 0.97 px + 0.875 · span
        (``tail_length_offset_px``, ``tail_length_per_span_px``; step 2b, on-fish calibration
        frames: the monocular range's median bias −8.6 % → −1.1 %, median |error| 11.8 →
        10.2 %); a contact checks the video only where its whole window lies inside the
        recording (``sonar_veto_whole_window``); the noise refitted with both: on-fish σ
        1.10 / 0.48 px, ε = 37.1 % with 5.5× that sd, monocular ×0.092 (NLL per row 3.75;
        white 4.58); scales bearing 19.36, depth 25.64 (the bracket's top is now 40: at 20
        depth stopped at 94.4 %), range 15.69. Held out, smoothed with sonar: coverage
        97.8 / 97.2 / 95.5 %, RMSE 10.2 cm / 2.4° / 5.5 cm, inside 80–100 % on 19 / 20 / 19
        of 20 dives; monocular-only range error 19.3 % smoothed, 17.2 % online (22 / 20 %
        before). The whole-window rule's held-out figures are not clean: the weakness it
        mends was found on these dives (docs/uncertainty.md).

        Round 13 left these values as they are. On the calibration dives (the stage 1
        re-rendered: range / bearing RMSE 14.75 cm / 2.48°) 62 % of the range's squared error
        goes when the monocular range is replaced by the truth (its seconds-long frame errors;
        its per-dive bias 6 %, the sonar's contacts nothing) and 66 % of the bearing's when the
        off-fish rows are dropped. A candidate that trusts the monocular range more (a relative
        tail-length sd ``tail_length_rel_sd``, the log-range bias state ``mono_bias``, a
        lower lateral and 4× forward process noise ``accel_psd_forward_ratio``, the off-fish
        component as clutter), calibrated by the same procedure, gave 12.0 cm / 1.97° on the
        calibration dives but held out 14.2 cm / 2.42° (9.6 cm / 2.47° with
        ``reacquire_after_sonar=1``, made after seeing a held-out dive; the monocular part
        alone 10.8 cm / 2.31°) against this preset's 10.2 cm / 2.35° on the same cache, so it
        is not the preset (docs/uncertainty.md,
        ``benchmarks/results/calibrate_fusion_round13_*.json``).

        Round 14 (the same 28 + 24 dives, the same command with ``--base-overrides
        '{"mono_length_cue": "tail+extent"}'``): the monocular range also divides the fish's
        extent along its body axis (``mono_length_cue="tail+extent"``: the tail line's
        midpoint to the lateral band's far end, ``extent_length_fraction`` = 0.797 of the
        length and ``extent_rel_sd`` 0.081 from step 2b; log-averaged with the tail's range at
        ``extent_weight`` 0.8 unless it reads more than ``extent_guard_log`` 0.5 farther).
        On the calibration dives' on-fish frames the monocular range's log-RMS error 0.229 →
        0.173, its 1 s running mean (the seconds-long part) 0.195 → 0.139, median |error|
        10.6 → 6.1 %. Refitted: on-fish σ 0.98 / 0.46 px, ε = 30.5 % with 6.9× that sd,
        monocular ×0.175 (NLL per row 3.18; 3.75 before); scales bearing 22.69, depth 27.72,
        range 21.77. Calibration RMSE 14.75 → 13.15 cm / 2.48 → 2.47° / 7.32 → 7.38 cm.
        Held out, smoothed with sonar: coverage 100 / 96.9 / 95.6 % (range above the band's
        98 %: before 97.8 / 97.2 / 95.5 %), RMSE 8.7 cm / 2.47° / 5.1 cm (10.2 cm / 2.35° /
        5.5 cm), inside 80–100 % on 20 / 20 / 19 of 20 dives; monocular-only range error
        9.8 % smoothed, 8.1 % online (19.3 / 17.2 %: the issue's ≤ 15 % reached);
        docs/uncertainty.md "Round 14".

        Round 15 (the same 28 + 24 dives, the same command with ``--base-overrides
        '{"sonar_veto_range_log": 0.3, "sonar_veto_cut_range_only": true}'``): the sonar's veto
        also checks the range — a contact contradicts a tracklet whose median monocular range
        over ≥ ``sonar_veto_range_min_rows`` (4) rows in its window is more than 0.3 (log) from
        the contact's camera distance (``sonar_veto_range_log``; a second fish at the same
        bearing but another elevation, which the 2-D sonar cannot see, passes the column check),
        and a contact whose window the recording's end cuts checks by its range only, only to
        contradict (``sonar_veto_cut_range_only``). On the calibration dives the off-fish video
        rows reaching the filter 124 → 44 (on-fish rows vetoed 37 → 56). Refitted: on-fish σ
        0.98 / 0.46 px, ε = 30.2 % with 6.9× that sd, monocular ×0.163 (NLL per row 3.15);
        scales bearing 19.71, depth 17.40, range 20.29. Calibration RMSE 13.15 → 12.71 cm /
        2.47 → 2.41° / 7.38 → 7.49 cm. Held out, smoothed with sonar: coverage 100 / 96.2 /
        93.3 % (before 100 / 96.9 / 95.6 %), RMSE 8.58 cm / 2.43° / 6.05 cm (8.67 cm / 2.47° /
        5.13 cm: depth worse, from the smaller row scale), inside 80–100 % on 20 / 19 / 18 of
        20 dives; monocular-only 10.0 % smoothed, 8.0 % online; docs/uncertainty.md "Round 15".

        Round 16: the same procedure, unchanged, on a calibration set of
        **144 dives** — seeds 1000–1011 × every scenario × 160×120 and 320×240, 10 s with 8 %
        of the dives 20–60 s, the simulated sonar sweeping its sector in 4–8 s, 1–12 contacts
        a dive (the issue's design; 12 of its 20 seeds, the rest not rendered for time) — and
        judged once on **72 held-out dives** (seeds 2000–2005, the same design; 61 tracked).
        Step 2b: l = 3.09 px + 0.784 · span, extent 0.803 L with relative sd 0.064. Pooled
        fit: on-fish σ 1.24 / 0.64 px, ε = 17.4 % with 10.3× that sd, monocular ×0.337 (NLL
        per row 3.35; white 4.97); scales bearing 31.86, depth 28.16, range 21.47. Held out,
        smoothed with sonar: coverage 97.6 / 94.5 / 95.6 % pooled (round 15's values on the
        same dives 96.4 / 92.7 / 93.1 %), inside 80–100 % on 60 / 56 / 55 of 61 dives (58 /
        52 / 52), RMSE 12.85 cm / 3.79° / 8.35 cm (12.80 cm / 3.97° / 8.25 cm; per-dive median
        10.3 cm / 1.80° / 3.2 cm); monocular-only 11.1 % smoothed, 8.6 % online. The wider
        pixel sds trust a clear dive's video less (the demo dive's bearing 0.27 → 0.53°).
        Its values were pixel sds 39.39 / 18.12 px, monocular ×155.6, ε 0.1735 with ratio
        10.35, l = 3.089 + 0.7844 · span, extent 0.8032 L (sd 0.0638).

        Round 17, the set (branch calset20; its fit with the reachability check off, kept in
        ``calibrate_fusion_round17_noreach.json``): the same procedure and command, unchanged, on the
        issue's full design — **246 calibration dives**: seeds 1000–1019 × every scenario ×
        160×120 and 320×240 (round 16's design, its 8 missing seeds rendered) and one
        contact-dense seed (1020, every scenario at 160×120, 46.8–60 s with a 3.6–4 s sweep:
        13–15 contacts each), 1–15 contacts a dive; judged once on **78 held-out dives**
        (seeds 2000–2006, 2006 the dense one; 67 scored). Step 2b on 27 654 on-fish frames:
        l = 2.03 px + 0.833 · span, extent 0.799 L (relative sd 0.068). Pooled fit (mixture,
        NLL per row 3.44 against white 4.96; it stopped at the 150-step cap): on-fish σ 1.52 /
        1.01 px, ε = 3.8 % with 10.5× that sd, monocular ×0.626; scales bearing 21.89, depth
        21.77, range 19.36. Held out, smoothed with sonar: coverage 92.5 / 95.3 / 95.7 %
        pooled (round 16's values on the same dives 91.6 / 95.8 / 95.3 %), inside 80–100 % on
        62 / 61 / 60 of 67 dives (61 / 62 / 60), RMSE 14.93 cm / 3.66° / 10.88 cm (14.85 cm /
        3.53° / 10.79 cm: a little worse, shipped as the calibration set chose it);
        monocular-only 14.1 % smoothed, 11.3 % online. docs/uncertainty.md "Round 17".

        Round 17, the veto (branch wrongfish): the
        veto's reachability check between contacts, ``sonar_veto_reach_speed_mps`` = 0.1 (a
        tracklet no contact checks is vetoed where its rows nearest a contact lie farther
        from the contact's column than the check's tolerance plus 0.1 m/s × their time from
        it). Chosen on the 144 calibration dives among 0.05–0.3 m/s: smoothed with sonar
        RMSE 15.25 → 14.99 cm / 3.42 → 3.15° / 7.58 → 6.03 cm, coverage 95.0 / 96.0 /
        96.1 %, 210 more off-fish rows vetoed for 21 on-fish ones (online 22.80 → 22.95 cm /
        4.64 → 4.55° / 8.61 → 8.36 cm). Held out once (72 dives): 12.85 → 12.85 cm / 3.79 →
        3.47° / 8.35 → 7.57 cm, coverage 97.6 / 95.0 / 96.2 %, inside 80–100 % on 60 / 58 /
        57 of 61 dives; online 20.40 → 20.22 cm / 4.77 → 4.37° / 7.58 → 6.64 cm;
        docs/uncertainty.md "Round 17".

        Round 17, the two together (the values below): the same command on the 246 dives with
        the reachability check on (``--base-overrides '{"sonar_veto_reach_speed_mps": 0.1}'``).
        Pooled fit (mixture, 96 steps, NLL per row 3.22): on-fish σ 1.32 / 0.89 px, ε = 8.6 %
        with 9.5× that sd, monocular ×0.495; scales bearing 17.64, depth 15.69, range 21.77:
        pixel sds 23.34 / 13.89 px, monocular ×234.8. Held out once (78 dives, 67 scored),
        smoothed with sonar: coverage 92.1 / 94.6 / 95.6 % pooled, inside 80–100 % on 92.5 /
        89.6 / 86.6 % of the dives (bearing and depth short of the issue's 90 %), RMSE
        15.06 cm / 3.52° / 10.05 cm; monocular-only 14.1 % smoothed, 11.3 % online. Round 16's
        values with the check on (wrongfish's preset, not the procedure's answer on this set)
        gave 14.89 cm / 3.31° / 9.97 cm and 91.0 / 95.5 / 92.5 % of dives in band on the same
        held-out dives; it was not chosen because that choice would be made on the held-out
        set. docs/uncertainty.md "Round 17".

        Round 18 (the values below): the procedure's coverage scales target the issue's
        per-dive band as well as the pooled 95 % (``--per-dive-share 0.9
        --per-dive-confidence 0.95``: the smallest scale whose pooled calibration coverage is
        ≥ 95 % and whose one-sided 95 % Wilson bound on the share of calibration dives inside
        80–100 % is ≥ 90 %, pooled capped at 98 %). The same 246 dives, the same step 2b and
        reachability check; the mixture fit, started from round 17's output, ended at another
        point of a flat likelihood (NLL per row 3.2236 against 3.2247): on-fish σ 0.99 / 0.50
        px, ε = 32.8 % with 6.5× that sd, monocular ×0.119; scales bearing 36.0, depth 58.4,
        range 66.4: pixel sds 35.58 / 29.37 px, monocular ×526.2. Held out once (78 dives,
        67 scored), smoothed with sonar: coverage 91.8 / 95.7 / 97.1 % pooled, inside 80–100 %
        on 91.0 / 94.0 / 94.0 % of the dives (both of the issue's coverage criteria; online
        with sonar too), RMSE 15.99 cm / 3.44° / 10.52 cm (range +6 %, depth +5 % against
        round 17's on the same dives); monocular-only 14.8 % smoothed, 12.0 % online.
        docs/uncertainty.md "Round 18".
        """
        values = dict(pixel_sd_u_px=35.578, pixel_sd_v_px=29.366, tail_length_sd_px=4.3,
                      body_line_width_sd_px=1.5, mono_range_var_scale=526.23, video_outlier_model=True,
                      video_outlier_prob=0.32773, video_outlier_sd_ratio=6.5107, video_sonar_veto=True,
                      tail_length_offset_px=2.026, tail_length_per_span_px=0.8328,
                      sonar_veto_whole_window=True, mono_length_cue="tail+extent",
                      extent_length_fraction=0.7992, extent_rel_sd=0.06849, extent_weight=0.8,
                      extent_guard_log=0.5, sonar_veto_range_log=0.3, sonar_veto_cut_range_only=True,
                      sonar_veto_reach_speed_mps=0.1)
        values.update(overrides)
        return cls(**values)

    @classmethod
    def sift_tracking(cls, **overrides) -> "FusionConfig":
        """Noise settings for the SIFT video path as the tracker measures it (its default
        for ``method="sift"``): :meth:`video_tracking` with the SIFT path's pixel sds.

        The SIFT path's image position (the tracked body-centre point) was measured on the
        training dives (synthetic "clear", seeds 0, 1, 2, 9 s, 320×240, JAX SIFT; 799
        tracked frames): RMS error 3.64 px (column) and 1.12 px (row), heavy-tailed (median
        |error| 1.3 / 0.4 px: frames located through the anchor model are exact to a pixel
        or two, those through the refreshed model drift by up to ~10 px along the body). A
        filter fed 30 such frames a second as if independent is overconfident (bearing 2σ
        coverage 30–74 % on those dives), so they are inflated ×2.2, as the Gabor preset's
        are, to 8.0 / 2.5 px, which gives ≥ 95 % coverage there. Held-out dives (seed 7 and
        others) were not used.

        Monocular range: the SIFT path's fish length is the initial box's length times the
        tracked box scale (``fishtrack.tracker.box_monocular_ranges``: eq. 5.10 with the body
        length prior). Its pixel sd is the scale filter's relative sd × l and
        ``tail_length_sd_px`` (inherited, 4.3 px: a floor, the filter's variance being 0
        right after init) in quadrature, the variance × ``mono_range_var_scale`` (inherited,
        100). On the training dives (OpenCV keypoints, 806 frames) the log-range error, less
        each dive's size bias (+0.07/+0.01/+0.04, which the EKF's κ state takes), has
        0.24–0.54 × that propagated variance and is correlated over 8–37 frames
        (integrated autocorrelation time; the scale is itself filtered), so variance ratio
        × correlation time asks for ×3–9: the inherited ×100 is conservative (range 2σ
        coverage 1.00 there; RTS-smoothed range RMSE 0.019/0.019/0.059 m against
        0.046/0.069/0.219 m without the monocular range). A 1 px floor with ×60 (the same
        derivation) gives 0.027/0.020/0.026 m, also at coverage 1.00.

        The SIFT path was not recalibrated with the Gabor path's calibration of issue 12, so
        this preset keeps the white model and the monocular scale (×100) that
        :meth:`video_tracking` had before it, and leaves the sonar's veto
        (``video_sonar_veto``) off: it was judged on the Gabor path's dives only.
        """
        values = dict(pixel_sd_u_px=8.0, pixel_sd_v_px=2.5, mono_range_var_scale=100.0,
                      video_outlier_model=False, video_sonar_veto=False)
        values.update(overrides)
        return cls.video_tracking(**values)

    @property
    def pixel_sd(self) -> tuple[float, float]:
        """(σ_u, σ_v) in pixels, as ``build_stream(pixel_sd=...)`` takes them."""
        return (self.pixel_sd_u_px, self.pixel_sd_v_px)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict, source: str | None = None) -> "FusionConfig":
        """A ``FusionConfig`` from a mapping (e.g. a JSON object), strings coerced.

        Args:
            values: field name → value; numbers may be given as strings ("2.5"), booleans as
                true/false/yes/no/on/off/1/0 (any case), an optional field as null/"none".
            source: where the values come from (a file name), put at the start of errors.

        Raises:
            ValueError: on an unknown field name or a value that cannot be coerced or is out of
                range; the message names ``source`` and the field.
        """
        prefix = f"{source}: " if source else ""
        if not isinstance(values, dict):
            raise ValueError(f"{prefix}FusionConfig values must be an object/dict, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{prefix}unknown FusionConfig fields {unknown}")
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{prefix}{exc}") from exc


def _is_bool(value) -> bool:
    # numpy's bool is no subclass of bool (and no number either)
    return isinstance(value, bool) or (type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"))


def _coerce(name: str, annotation, value):
    """``value`` as the field's type (annotation string: float, int, bool, str, float | None)."""
    kind = str(annotation).replace(" ", "")
    where = f"FusionConfig.{name}"
    if kind == "float|None":
        if value is None or (isinstance(value, str) and value.strip().lower() in _NONE):
            return None
        kind = "float"
    if kind == "float":
        if _is_bool(value) or not isinstance(value, (numbers.Real, str)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"{where} must be a number, got {value!r}") from None
    if kind == "int":
        if _is_bool(value):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        given = value
        if isinstance(value, str):
            try:
                value = float(value.strip())
            except ValueError:
                raise ValueError(f"{where} must be an integer, got {given!r}") from None
        if isinstance(value, numbers.Integral):
            return int(value)
        if isinstance(value, numbers.Real) and math.isfinite(value) and float(value).is_integer():
            return int(value)
        raise ValueError(f"{where} must be an integer, got {given!r}")
    if kind == "bool":
        if _is_bool(value):
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
            return value.strip().lower() in _TRUE
        if isinstance(value, numbers.Real) and value in (0, 1):
            return bool(value)
        raise ValueError(f"{where} must be true or false, got {value!r}")
    if kind == "str":
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value.strip()
    return value
