"""Settings of ``fishtrack tune-gabor``: the differentiable surrogate of the Gabor path and its fit.

The surrogate mirrors the hard feature path (``fishtrack_jax.features``) softly: Gabor bank →
min–max normalisation → sigmoid threshold (temperature annealed towards the hard threshold) →
soft projection curves and soft tail/body band selection → fish position. Its loss compares
with a user's labels (boxes or polygons; frames without a fish are labelled negatives).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TuneConfig"]


@dataclass(frozen=True)
class TuneConfig:
    """Parameter constraints, loss weights, starts and optimiser settings of the Gabor fit.

    Attributes:
        sigma_min: lower bound of σx and σy (px): below half a pixel the envelope samples a
            single pixel and the kernel aliases.
        sigma_max_fraction: upper bound of σx, σy as a fraction of the kernel side: 1/6 keeps
            ±3σ inside the kernel (unbounded, σ grows into a blur that fills the silhouette
            and erases the stripes — the failure of the old Fisher fit).
        period_min: lower bound of the period T (px): the Nyquist limit, two pixels a cycle.
        period_max_fraction: upper bound of T as a fraction of the kernel side (two periods
            fit the kernel).
        temperatures: the sigmoid threshold's temperatures (normalised-response units), one
            BFGS run per entry, annealed towards the hard threshold. Warmer than 0.05 the
            sigmoid's leak (≈ e^(−Δ/τ) per pixel) summed over a 320-px row passes the tail-row
            count A in every row, and the soft search sees nothing (measured on 320×240 dives).
        count_temperature: softness (pixels) of the soft projection search's counts ("H_v(y)
            > A", "H_h(x) ≥ body_min_count", the tail strip's "≥ 1"), each centred midway
            between the integers around its hard threshold. 0.1: an empty row then counts
            0.7 % (at 1 px it counted 38 %, and the runs and extremes built from the counts
            spread over the whole frame); a count one pixel past the threshold, 99 %.
        rows_temperature: softness (rows) of the detection test on the number of tail rows
            (at least ``min_tail_rows``, at most ``max_tail_fraction`` of the frame).
        side_temperature: softness (pixels of column-histogram mass) of the hard path's "the
            body lies on the side of the tail spike with more mass".
        inlier_temperature: softness (px) of the line refits' inlier test |residual| ≤
            ``FeatureConfig.line_inlier_px``.
        weight_iou, weight_precision, weight_position, weight_detection: weights of the loss
            terms: 1 − soft IoU of the band box (soft tail rows × soft band columns) with the
            label; 1 − the share of the thresholded band mass on the label (a matched filter
            maximises it; an overlap of the mask itself would reward a blur filling the
            silhouette); the position error e² = |p − centre|² / long side² of the position
            the hard path computes (line intersection moved along and across the body line),
            bounded as e² / (1 + e²) so that lines missing by far cannot swamp the fit; and
            the detection Brier score (all frames, negatives included).
        position_estimate: which position the position term compares with the label's
            centre: "centroid" (the soft band mass's centroid) or "lines" (the hard path's
            estimate: the tail/body lines' intersection moved along and across the body
            line, ``SoftPath.position``). Measured on the brown-water transfer test
            (640×480, held-out detection of the hard path, preset 33 %, position error 28
            px): "centroid" 80 % at 32.7 px, "lines" 47 % at 25.2 px. Detection is what the
            command judges, so "centroid" is the default; "lines" places the fish better
            where it finds it. Neither alone recovers the orientation of a bare stripe
            patch (9.3° and 10.6° off in the stripes test): ``texture_stage`` does.
        weight_band: weight of 1 − soft IoU of the selected tail band (tail rows × tail
            columns) and of the body band (tail rows × body columns) with the labelled tail
            and body boxes, on the frames whose labels carry them.
        fit_phase: fit the carrier phase ψ (``GaborConfig.carrier_phase``) as well, freed in the
            last solve, at the coldest temperature (held through the warmer ones: freed from
            the start, the extra flat direction left BFGS at worse optima of the others;
            a separate solve for ψ alone cost a third of the tune time); False holds it at
            the preset's.
        orientation_starts: starts spread over one bank spacing π / n_orientations (the loss
            is periodic in the orientation and multi-modal).
        period_factors: starts at these multiples of the preset's period.
        refine_starts: the best of the screened starts and the preset (by their loss at the
            last, coldest temperature: one cheap batched evaluation each) that BFGS refines,
            batched (JAX: one vmapped solve). 2 (was 2 plus the preset always, 3 solves): the
            preset competes in the screen and is the fallback anyway (the fit never returns
            a loss above it).
        max_steps, solver_rtol, solver_atol: optimistix BFGS settings per temperature
            (torch: LBFGS iterations per temperature; its tolerances follow from them).
        heldout_fraction: share of the labelled frames kept out of the fit to judge it.
        mass_eps: added to denominators of the soft masses.
        texture_stage: the fit's first stage (``gabor_fit.texture_loss``): σx, σy, T and φ
            matched to the pattern inside the labels (the bank's response energy per unit
            kernel energy over the label, from the same screened starts, ψ held), before
            the detection surrogate. "hold" (default): the detection stage then refines
            σx, σy and ψ with φ and T held at the texture's, and its result is returned
            even where its surrogate loss is above the preset's (the command's held-out
            judgement still decides); "start": the texture's θ is one more start of a
            free detection stage; "off": no texture stage (the fit of the previous round).
            Why "hold": the detection surrogate alone leaves a stripe pattern's φ (bare
            stripe patches 9.3° off; a barred fish, from the same wrong start, 28° off,
            and 30° off with "start"), the texture stage alone recovers it (2.5° and 4 %
            on the barred fish); on the brown-water transfer test "hold" found the fish
            in 87 % of held-out frames (preset 33 %; "off" 80 %), at a larger position
            error (45.5 px against "off"'s 32.7 px).
    """

    sigma_min: float = 0.5
    sigma_max_fraction: float = 1.0 / 6.0
    period_min: float = 2.0
    period_max_fraction: float = 0.5
    temperatures: tuple[float, ...] = (0.05, 0.02)
    count_temperature: float = 0.1
    rows_temperature: float = 2.0
    weight_iou: float = 1.0
    weight_precision: float = 1.0
    weight_position: float = 1.0
    weight_detection: float = 0.5
    weight_band: float = 1.0
    position_estimate: str = "centroid"
    side_temperature: float = 5.0
    inlier_temperature: float = 0.5
    fit_phase: bool = True
    orientation_starts: int = 4
    period_factors: tuple[float, ...] = (0.7, 1.0, 1.4)
    refine_starts: int = 2
    max_steps: int = 25
    solver_rtol: float = 1e-4
    solver_atol: float = 1e-5
    heldout_fraction: float = 0.5
    mass_eps: float = 1e-6
    texture_stage: str = "hold"

    def __post_init__(self) -> None:
        if not 0 < self.sigma_min:
            raise ValueError(f"sigma_min must be > 0, got {self.sigma_min}")
        if self.period_min < 2.0:
            raise ValueError(f"period_min must be >= 2 px (Nyquist), got {self.period_min}")
        if not self.temperatures or min(self.temperatures) <= 0:
            raise ValueError(f"temperatures must be positive, got {self.temperatures}")
        if int(self.orientation_starts) < 1 or not self.period_factors:
            raise ValueError("need at least one orientation start and one period factor")
        if int(self.refine_starts) < 1 or int(self.max_steps) < 1:
            raise ValueError("refine_starts and max_steps must be >= 1")
        if self.position_estimate not in ("lines", "centroid"):
            raise ValueError("position_estimate must be 'lines' or 'centroid', got "
                             f"{self.position_estimate!r}")
        if self.texture_stage not in ("hold", "start", "off"):
            raise ValueError("texture_stage must be 'hold', 'start' or 'off', got "
                             f"{self.texture_stage!r}")
        if not 0.0 < self.heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction must be in (0, 1), got {self.heldout_fraction}")
