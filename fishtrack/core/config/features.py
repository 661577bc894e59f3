"""Configuration of the Gabor feature-extraction path (thesis ch. 2, §5.2, §5.3.2).

The path is: grayscale (eq. 2.1) → percentile contrast stretch (eq. 2.3) → histogram
equalisation (eq. 2.5) → even-symmetric Gabor filter or bank (eq. 2.10–2.12) → response
normalisation and threshold (§2.4) → projection-curve segmentation (eq. 2.13–2.14) → Canny
inside the found region (§2.5.1) → centre points and least-squares lines (eq. 2.20–2.21) →
position (tail/body line intersection plus an offset along the body line, §5.2), orientation,
tail length and body-line width (§5.3.2).

Shape-determining settings (kernel sizes, bank sizes, loop bounds) are Python ints so that
changing a float parameter never changes a shape. All dataclasses are frozen and hashable and
can be passed to ``jax.jit`` as static arguments; the float Gabor parameters can also be passed
as traced values (see ``fishtrack_jax.gabor.GaborParams``) to take gradients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..equations import THESIS_GRAY_WEIGHTS, THESIS_STRETCH_PERCENTILES

__all__ = [
    "PreprocessConfig",
    "GaborConfig",
    "GaborFftConfig",
    "ProjectionConfig",
    "CannyConfig",
    "FeatureConfig",
    "ConfidenceConfig",
]


@dataclass(frozen=True)
class PreprocessConfig:
    """Grayscale conversion, contrast stretch and histogram equalisation (§2.2).

    Attributes:
        gray_weights: (R, G, B) weights of eq. 2.1, thesis 0.30/0.59/0.11 (OpenCV and
            ITU-R BT.601 use 0.299/0.587/0.114).
        stretch: apply the linear contrast stretch of eq. 2.3.
        low_percentile, high_percentile: a and b of eq. 2.3 are these percentiles of the
            frame's intensities (thesis: 5th and 95th, §2.2.2), mapped to c = 0 and d = 1
            and clipped outside.
        percentile_bins: the percentiles are read from a histogram with this many bins
            (static; an exact sort per frame is several times slower on CPU); the error is
            at most 1 / percentile_bins.
        equalize: apply histogram equalisation, eq. 2.5.
        levels: number of grey levels of eq. 2.5 (thesis: 256, 8-bit).
        equalize_subtract_min: eq. 2.5 as written maps level k to cdf(k) / N, so the darkest
            level maps to its own share rather than 0. With True (default) the map is
            (cdf(k) − cdf(k_min)) / (N − cdf(k_min)), OpenCV's ``equalizeHist``, which spans
            the full [0, 1]; False gives eq. 2.5 literally.
        flat_tolerance: a frame whose stretch interval b − a is below this is flat (all
            black, saturated, or empty water) and gives an invalid observation.
    """

    # eq. 2.1
    gray_weights: tuple[float, float, float] = THESIS_GRAY_WEIGHTS
    # eq. 2.3
    stretch: bool = True
    low_percentile: float = THESIS_STRETCH_PERCENTILES[0]
    high_percentile: float = THESIS_STRETCH_PERCENTILES[1]
    percentile_bins: int = 4096
    # eq. 2.5
    equalize: bool = True
    levels: int = 256
    equalize_subtract_min: bool = True
    flat_tolerance: float = 1.0 / 255.0

    def __post_init__(self) -> None:
        if len(self.gray_weights) != 3:
            raise ValueError(f"gray_weights needs 3 values, got {self.gray_weights}")
        if not 0.0 <= self.low_percentile < self.high_percentile <= 100.0:
            raise ValueError(
                "need 0 <= low_percentile < high_percentile <= 100, got "
                f"{self.low_percentile}, {self.high_percentile}"
            )
        if int(self.levels) < 2 or int(self.percentile_bins) < 2:
            raise ValueError("levels and percentile_bins must be >= 2")


@dataclass(frozen=True)
class GaborConfig:
    """Even-symmetric Gabor filter or bank (eq. 2.10–2.12, §2.3).

    h(x, y) = exp(−x_φ² / 2σx²) · cos(2π x_φ / T) · exp(−y_φ² / 2σy²), with
    x_φ = x cos φ + y sin φ, y_φ = −x sin φ + y cos φ (eq. 2.11) in pixel coordinates
    (x = column, y = row, y down). The thesis's h_y lacks the ½; here it has it, so σy is a
    true standard deviation (eq. 2.10). The filter blurs along y_φ and is band-pass along x_φ.

    Attributes:
        sigma_x: σx, pixels, the band-pass axis (thesis 1).
        sigma_y: σy, pixels, the low-pass axis (thesis 4).
        period: T, pixels (thesis "T = 1/8" is the frequency, so T = 8 px).
        orientation: φ, radians (thesis π/3).
        carrier_phase: ψ, radians, the carrier's phase: cos(2π x_φ / T + ψ)
            (``cv2.getGaborKernel``'s psi; not ``phase``, a name other functions' arguments use).
            0 (default) is the thesis's even-symmetric filter; ``fishtrack tune-gabor`` fits
            it (π/2 is the odd, edge-detecting filter; π the even one of the other polarity).
        ksize: kernel side in pixels, odd (static). 31 covers ±3.75 σy.
        zero_mean: remove the DC gain. With σx = 1, T = 8 the thesis filter passes
            exp(−2π²σx²/T²) ≈ 0.73 of a flat image — it is nearly an oriented line blur. The
            zero-mean variant subtracts the envelope times the kernel's mean gain.
        n_orientations: bank size over orientations (static): φ + kπ / n, k = 0..n−1.
            1 is the thesis's single filter.
        periods: extra periods for the bank (T values, px); empty means just ``period``.
        polarity: +1 keeps bright features, −1 dark ones. The fish's lateral band and the
            band across the tail are dark on the equalised image, and the even filter has
            a positive centre, so the default −1 filters the inverted image (1 − I).
        combine: how the bank's responses are combined into one map: "max" over filters.
    """

    sigma_x: float = 1.0
    sigma_y: float = 4.0
    period: float = 8.0
    orientation: float = math.pi / 3.0
    ksize: int = 31
    zero_mean: bool = False
    n_orientations: int = 1
    periods: tuple[float, ...] = ()
    polarity: int = -1
    combine: str = "max"
    # last, so that positional construction keeps its meaning
    carrier_phase: float = 0.0

    def __post_init__(self) -> None:
        if int(self.ksize) < 3 or int(self.ksize) % 2 != 1:
            raise ValueError(f"ksize must be an odd int >= 3, got {self.ksize}")
        if self.sigma_x <= 0 or self.sigma_y <= 0 or self.period <= 0:
            raise ValueError("sigma_x, sigma_y and period must be positive")
        if not math.isfinite(self.carrier_phase):
            raise ValueError(f"carrier_phase must be finite, got {self.carrier_phase}")
        if int(self.n_orientations) < 1:
            raise ValueError(f"n_orientations must be >= 1, got {self.n_orientations}")
        if self.polarity not in (-1, 1):
            raise ValueError(f"polarity must be +1 or -1, got {self.polarity}")
        if self.combine != "max":
            raise ValueError(f"combine must be 'max', got {self.combine!r}")

    @property
    def bank_periods(self) -> tuple[float, ...]:
        """The periods T of the bank (px)."""
        return tuple(self.periods) if self.periods else (float(self.period),)

    @property
    def bank_orientations(self) -> tuple[float, ...]:
        """The orientations φ of the bank (radians), φ + kπ/n."""
        n = int(self.n_orientations)
        return tuple(self.orientation + k * math.pi / n for k in range(n))

    @property
    def bank_size(self) -> int:
        """Number of filters in the bank (orientations × periods)."""
        return int(self.n_orientations) * len(self.bank_periods)


@dataclass(frozen=True)
class GaborFftConfig:
    """How the FFT correlation of a Gabor bank is cut into calls (speed only: outputs equal).

    Attributes:
        transforms_per_call: inverse FFTs (frame × filter spectra) per call of XLA's CPU FFT;
            the frames go through in chunks of max(1, this // bank size). ducc transforms the
            whole call along one axis before the next, so one call over a batch streams every
            spectrum through memory twice: at 640×480 an inverse cost 2.3–2.9 ms CPU in calls
            of 8 against 5.5–6.1 ms in one call of 64 (and 2.9–3.3 ms alone); ``filter2d``
            at batch 8 × 8 filters took 4.2–4.8 ms CPU a (frame, filter) in calls of 8,
            4.4–4.6 in calls of 16, 6.0–7.2 in 32 and 7.1–7.8 in 64 (one run, interleaved,
            load 18; ``fishtrack_jax.gabor._correlate_frames``).
    """

    transforms_per_call: int = 8
    #: Two filters' responses from one complex inverse FFT: for real responses r₁, r₂,
    #: IFFT(F·conj(K₁) + i·F·conj(K₂)) = r₁ + i·r₂, so a bank of K filters takes K/2 complex
    #: inverses (from the frame's full spectrum, completed from its real FFT by Hermitian
    #: symmetry) instead of K real ones — the same flops, fewer passes over memory:
    #: ``filter2d`` (640×480, batch 8, 8 filters) 1.12× and the feature path 1.06× less CPU
    #: (interleaved A/Bs at load 7–8), values within float32 rounding (≤ 2e-6; the feature
    #: path's outputs on 2,218 real and synthetic frames the same but the evidence means,
    #: ≤ 1.5e-7). **Off**: with it XLA:CPU's results are not the same from run to run — the
    #: same frames through the same compiled program gave an evidence mean 1 ulp (3e-8) apart
    #: in 1–2 frames of 480 — and a resumed run must equal an uninterrupted one byte for byte
    #: (docs/batch.md, round 14). An odd bank's last filter takes a real inverse. JAX
    #: backend only (the torch twin's bank is unchanged) and, like ``transforms_per_call``,
    #: read from this class's defaults when a program is traced, not passed per call: an
    #: instance with ``pair_filters=True`` changes nothing; to try it, set
    #: ``fishtrack_jax.gabor._PAIR_FILTERS = True`` before the first call.
    pair_filters: bool = False

    def __post_init__(self) -> None:
        if int(self.transforms_per_call) < 1:
            raise ValueError(f"transforms_per_call must be >= 1, got {self.transforms_per_call}")


@dataclass(frozen=True)
class ProjectionConfig:
    """Threshold and projection-curve segmentation (§2.4, eq. 2.13–2.14).

    The thresholded response is projected onto rows, H_v(y), and columns, H_h(x). The
    tail interval of rows is the run of rows with H_v > A around the peak y_max of H_v
    (eq. 2.13–2.14; the thesis's "scan from the top" reads the first such run, which a
    marine-snow row can capture, so the run holding the largest peak is taken). Inside
    those rows the column histogram has a spike (the band across the tail) and, adjacent
    to it, a plateau (the body's lateral band): the spike's run of columns above
    ``tail_column_fraction`` of its peak is the tail's column interval, the longer
    adjacent run with at least ``body_min_count`` pixels per column (gaps up to
    ``body_gap`` columns bridged) is the body interval.

    Attributes:
        threshold: binary threshold on the normalised response, §2.4 (thesis 0.8).
        tail_width_a: A of eq. 2.13 in pixels: a tail row must hold more than A
            above-threshold pixels. The band across the tail is a few pixels wide; 1 (two
            pixels or more) was tuned on synthetic clear dives (the thesis gives no value).
        slope_window: δ of the slope test (rows), §2.4.
        slope_max: m_min of §2.4: the mean slopes of H_v over [y_max − δ, y_max] and
            [y_max, y_max + δ], divided by H_v(y_max), must both have magnitude below it
            ("it is determined that the fish tail feature is found"). A lone 1-row spike
            (a horizontal streak) has relative slope 1/δ; default 1.0 disables the test in
            practice (every relative slope is ≤ 1/δ ≤ 1) — see the tuning notes in
            ``fishtrack_jax.projection``.
        min_tail_rows: the tail interval must span at least this many rows.
        max_tail_fraction: ... and at most this fraction of the frame height: on a frame
            of noise or texture every row holds above-threshold pixels and the run spans the
            frame (min–max normalisation always leaves something above the threshold).
        tail_column_fraction: the tail's column run is where H_h exceeds this fraction of
            its peak (0.3 tuned on synthetic clear dives: a zero-mean filter splits a wide
            band into its two edges, and the run must hold both).
        body_min_count: a body column holds at least this many pixels.
        body_gap: gaps of up to 2·body_gap columns inside the body run are bridged (static).
        tail_gap: gaps of up to 2·tail_gap rows are bridged in the row search (a band-pass
            filter's response to the tail band breaks where the body band meets it), and the
            tail's rows are refined inside the tail's column strip: the run of rows holding a
            pixel there, gaps bridged alike, around the peak is added to the interval (static).
        min_body_cols: the body interval must span at least this many columns.
        soft_temperature: temperature of the sigmoid twin of the threshold used for
            fitting (response units); the default path uses the hard threshold.
    """

    # §2.4
    threshold: float = 0.8
    # eq. 2.13
    tail_width_a: float = 1.0
    # §2.4 slope test
    slope_window: int = 3
    slope_max: float = 1.0
    min_tail_rows: int = 5
    max_tail_fraction: float = 0.5
    tail_column_fraction: float = 0.3
    body_min_count: float = 1.0
    body_gap: int = 6
    tail_gap: int = 2
    min_body_cols: int = 6
    soft_temperature: float = 0.02

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must be in (0, 1), got {self.threshold}")
        if int(self.slope_window) < 1 or int(self.body_gap) < 0:
            raise ValueError("slope_window must be >= 1 and body_gap >= 0")
        if self.soft_temperature <= 0:
            raise ValueError("soft_temperature must be positive")


@dataclass(frozen=True)
class CannyConfig:
    """Canny edge detector, §2.5.1 (eq. 2.15–2.19).

    Attributes:
        sigma: σ of the Gaussian smoothing of eq. 2.15, pixels (0 disables it).
        ksize: side of the Gaussian kernel, odd (static).
        low_threshold, high_threshold: T_low < T_high on the gradient magnitude of a [0, 1]
            image with 3×3 Sobel derivatives (OpenCV's ``Canny`` thresholds on 8-bit images
            are these × 255). Ridge pixels above T_high are strong, between them weak.
        max_hysteresis_iters: bound on the 8-connected dilation steps that link weak pixels
            to strong ones (step 6); the loop stops early once nothing changes.
    """

    sigma: float = 1.0
    ksize: int = 5
    low_threshold: float = 0.1
    high_threshold: float = 0.3
    max_hysteresis_iters: int = 64

    def __post_init__(self) -> None:
        if int(self.ksize) < 1 or int(self.ksize) % 2 != 1:
            raise ValueError(f"ksize must be an odd int >= 1, got {self.ksize}")
        if not 0.0 <= self.low_threshold < self.high_threshold:
            raise ValueError(
                f"need 0 <= low_threshold < high_threshold, got "
                f"{self.low_threshold}, {self.high_threshold}"
            )
        if int(self.max_hysteresis_iters) < 0:
            raise ValueError("max_hysteresis_iters must be >= 0")


@dataclass(frozen=True)
class FeatureConfig:
    """The whole feature-extraction path (ch. 2) and the image measurements of §5.2, §5.3.2.

    Attributes:
        preprocess, gabor, projection, canny: the stages' configs.
        body_offset_fraction: §5.2 moves the tail/body intersection "along the body line" to
            the body centre. The offset is this fraction of the body-line length from the
            intersection to the line's far (head-side) end.
        body_offset_across_fraction: ... and this fraction of the same length across the
            body line, towards the belly (image down for an upright fish): the lateral band
            runs above the body's centre, so a point on the body line sits above the centre
            by a share of the fish's size (issue 12: without it the position was 2–3 px
            above the centre on every heading).
        body_section_fraction: §5.3.2 measures the body-line width on "a section at the
            centre of the body-line segmented region": the central fraction of the body
            interval's columns whose pixel area, divided by its length, is the width s.
        min_line_points: least-squares lines need n ≥ 2 centre points (eq. 2.21); more
            makes a line from two stray points less likely.
        min_line_angle: the tail and body lines must cross at least at this angle (rad),
            else the intersection is ill-conditioned and the observation invalid.
        line_inlier_px, line_refits: after the least-squares fit (eq. 2.21) each line is
            refitted ``line_refits`` times (static) on the centre points within
            ``line_inlier_px`` of it; the body line's far end is its farthest inlier.
        tail_margin_px: the tail's centre points (eq. 2.20) are searched in the tail columns
            widened by this many pixels each side (static): the Canny edges of a thin
            thresholded band lie just outside it.
        evidence_ring_px: width of the ring around the roi whose mean Gabor response is
            compared with the roi's (``FishObservation.evidence``, the detection
            confidence): a fish's stripes stand out from the water around it, rock and
            weed texture continues past the roi (static; 8 px ≈ one Gabor period).
    """

    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    gabor: GaborConfig = field(default_factory=GaborConfig)
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    canny: CannyConfig = field(default_factory=CannyConfig)
    # §5.2 (no value in the thesis). Both fractions are least-squares fits of the true body
    # centre on the fitted lines over the calibration dives of benchmarks/confidence_dives.py
    # (seeds 100–103, side-on, fully visible frames of every scenario, 320×240); judged on
    # the held-out seeds by benchmarks/calibrate_confidence.py (the position-error table).
    # The former 0.62 (tuned on clear seeds 0 and 1) left the estimate 3–4 px behind the centre.
    body_offset_fraction: float = 0.676
    body_offset_across_fraction: float = 0.045
    # §5.3.2
    body_section_fraction: float = 0.5
    # eq. 2.21
    min_line_points: int = 3
    min_line_angle: float = math.radians(30.0)
    line_inlier_px: float = 3.0
    line_refits: int = 2
    tail_margin_px: int = 2
    # detection confidence (fishtrack.confidence)
    evidence_ring_px: int = 8

    @classmethod
    def thesis(cls) -> "FeatureConfig":
        """The thesis's settings where it gives them (the defaults): the single even Gabor
        filter σx = 1, σy = 4, T = 8, φ = π/3 with its DC gain, threshold 0.8."""
        return cls()

    @classmethod
    def tuned(cls) -> "FeatureConfig":
        """Settings tuned on synthetic clear dives (``fishtrack.synth``, seeds 0–3).

        The thesis filter is nearly an oriented blur (DC gain 0.73), so after a global
        equalisation the darkest *region* — a veiling-light gradient, the image's dark
        bottom — passes the 0.8 threshold instead of the fish's stripes. The tuned path uses
        the zero-mean variant with σx = 2, T = 8 (a band-pass matched to 2–5 px stripes), a
        bank of 4 orientations (the tail band is near vertical, the lateral band near
        horizontal; one orientation cannot keep both), threshold 0.6 and A = 2 (marine snow
        leaves single pixels in many rows).
        """
        return cls(
            gabor=GaborConfig(zero_mean=True, n_orientations=4, sigma_x=2.0, period=8.0),
            projection=ProjectionConfig(threshold=0.6, tail_width_a=2.0),
        )


@dataclass(frozen=True)
class ConfidenceConfig:
    """Detection confidence of the video paths and the threshold below which a frame is
    invalid (issue 12; :mod:`fishtrack.confidence`).

    The confidence is σ(cues · weights + bias), the cues listed in
    ``fishtrack.confidence.GABOR_CUES`` / ``SIFT_CUES``. The weights are fitted (ridge
    logistic regression) on the calibration set of ``benchmarks/confidence_dives.py``
    (seeds 100–103, every scenario with and without the fish, 320×240) by ``python -m
    benchmarks.calibrate_confidence``, which prints the numbers to paste here and judges
    them on the disjoint held-out set (seeds 200–202); the label of a frame is "the path's
    valid observation lies within ``label_radius_fraction`` of the fish's length of the
    true body centre".

    Attributes:
        gabor_weights, gabor_bias: the Gabor path's logistic map.
        sift_weights, sift_bias: the SIFT path's logistic map.
        gabor_threshold: a Gabor frame with confidence below this is invalid
            (valid = the path's own valid & confidence ≥ threshold). 0.7: the smallest of
            0.5, 0.6, … whose valid frames are on the fish in ≥ 90 % of cases on the
            calibration set (0.5: 87 %, 0.7: 92 %; it keeps 90 % of the on-fish frames).
            At 0.5 the real aquarium clip without a bass kept 8 % of its frames valid,
            three quarters of them off every fish; at 0.7, 0.5 %.
        sift_threshold: the same for the SIFT path, by the same rule: 0.7 (precision on the
            calibration set 0.895 at 0.5, 0.901 at 0.7, keeping 98 % of the on-fish frames;
            the tracker holds the fish on most calibration frames, so its cues separate
            little: held out, 98.0 % of frames stay valid, 89.8 % of them on the fish, where
            the hand-set map kept all at 89.2 %).
        label_radius_fraction: the calibration's "on the fish": within this fraction of
            the fish's image length of its body centre (0.25 L: inside the body).
    """

    # fitted by `python -m benchmarks.calibrate_confidence` (benchmarks/results/confidence.json;
    # held-out ECE 0.056 over 929 valid frames, no-fish dives valid 16.7 % -> 0.1 % of frames)
    gabor_weights: tuple[float, ...] = (-3.2072, -1.0301, -0.2245, -0.0066, 4.4129, -1.9807,
                                        2.1428, 4.1164, -38.5473, -2.0927)
    gabor_bias: float = -5.6712
    # fitted by `python -m benchmarks.calibrate_confidence ROOT --only-sift` (round 18: every
    # scenario with the fish, seeds 100-103, 1418 valid frames, the SIFT stage's own OpenCV
    # window detector; benchmarks/results/confidence_sift.json; held-out seeds 200-202: ECE
    # 0.030 over 1080 valid frames, where the first, hand-set mapping (6, 0, 0, 0, -4; -2.1)
    # had 0.081). The lost cue's weight is 0: a lost frame is never valid, so no calibration
    # frame carries it.
    sift_weights: tuple[float, ...] = (6.6319, 1.2768, -2.794, 1.4022, 0.0)
    sift_bias: float = -4.5952
    gabor_threshold: float = 0.7
    sift_threshold: float = 0.7
    label_radius_fraction: float = 0.25

    def __post_init__(self) -> None:
        for name in ("gabor_threshold", "sift_threshold"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if len(self.gabor_weights) != 10 or len(self.sift_weights) != 5:
            raise ValueError("ConfidenceConfig needs 10 Gabor weights and 5 SIFT weights "
                             f"(GABOR_CUES, SIFT_CUES), got {len(self.gabor_weights)} and "
                             f"{len(self.sift_weights)}")
