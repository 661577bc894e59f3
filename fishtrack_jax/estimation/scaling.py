"""Feature-based scaling: a monocular range from the fish's size (thesis §5.3.2, eq. 5.10–5.12).

A fish feature of true size L seen l pixels long lies at the plane distance D = d·L/l (pinhole,
fronto-parallel feature): D_t from the tail length, D_b from the body-line width (eq. 5.10).
The two are fused by variance weighting (eq. 5.11–5.12): D = D_t + K(D_b − D_t) with
K = σt²/(σt² + σb²), whose variance is σt²σb²/(σt² + σb²).

Variances (first-order propagation, eq. 5.13, with independent prior and pixel errors):
D_t = d·L/l gives ∂D_t/∂L = d/l = D_t/L and ∂D_t/∂l = −d·L/l² = −D_t/l, so

    σt² = D_t² · (σ_L²/L² + σ_l²/l²),      σb² = D_b² · (σ_S²/S² + σ_s²/s²),

the relative variances of the size prior and of the pixel measurement adding up. With the
thesis's priors (§5.4) the tail's prior alone is 7.9 % (σ_L = 0.71 cm of 9 cm) and the body
line's 32 % (σ_S = 0.22 cm of 0.7 cm), so the tail dominates unless its pixel length is short.

Note: the size prior's error is one draw per fish (a bias shared by every frame of a dive), not
white noise; a filter that treats D as independent per frame will grow overconfident over a
long monocular-only stretch. The EKF's ``mono_range_var_scale`` and the fitting against the
sonar exist to keep this honest.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from fishtrack.core.config import FishPrior

__all__ = ["MonocularRange", "range_from_tail", "range_from_body", "scaled_range_variance",
           "fuse_ranges", "monocular_range"]


class MonocularRange(NamedTuple):
    """A fused feature-scaling range (eq. 5.10–5.12).

    Attributes:
        range_m: (...) plane distance D along the optical axis, m; 0 where not valid.
        var_m2: (...) its propagated variance, m²; 1 where not valid.
        gain: (...) K of eq. 5.12 (0: tail only, 1: body only).
        valid: (...) bool, at least one of the two features was measured.
        var_pixel_m2: (...) the part of ``var_m2`` due to the pixel measurements alone,
            (1 − K)² D_t² σ_l²/l² + K² D_b² σ_s²/s²: the frame-to-frame noise. The size prior's
            part is one error for the whole dive; the EKF carries it as its log-size state,
            so feed it this variance (``var_m2`` counts the prior twice there; the hold-last
            rule, which has no such state, takes ``var_m2``).
    """

    range_m: Float[Array, "..."]
    var_m2: Float[Array, "..."]
    gain: Float[Array, "..."]
    valid: Bool[Array, "..."]
    var_pixel_m2: Float[Array, "..."]


def range_from_tail(tail_px, focal_px, tail_length_m=FishPrior.tail_length_m):
    """D_t = d·L/l (eq. 5.10): plane distance from a tail l pixels long, m."""
    return focal_px * tail_length_m / tail_px


def range_from_body(width_px, focal_px, body_width_m=0.007):
    """D_b = d·S/s (eq. 5.10): plane distance from a body line s pixels wide, m."""
    return focal_px * body_width_m / width_px


def scaled_range_variance(distance, size_m, size_var_m2, length_px, length_var_px2):
    """σ² of D = d·L/l by first-order propagation: D² (σ_L²/L² + σ_l²/l²) (eq. 5.13)."""
    return distance ** 2 * (size_var_m2 / size_m ** 2 + length_var_px2 / length_px ** 2)


def fuse_ranges(d_t, var_t, d_b, var_b):
    """Variance-weighted fusion of two ranges (eq. 5.11–5.12).

    Returns:
        (D, var, K): D = D_t + K (D_b − D_t), K = σt²/(σt² + σb²), var = σt²σb²/(σt² + σb²).
    """
    k = var_t / (var_t + var_b)
    return d_t + k * (d_b - d_t), var_t * var_b / (var_t + var_b), k


def monocular_range(tail_px: Float[Array, "..."], width_px: Float[Array, "..."], focal_px, *,
                    tail_valid: Bool[Array, "..."] | None = None,
                    width_valid: Bool[Array, "..."] | None = None,
                    tail_length_m=FishPrior.tail_length_m, tail_length_var_m2=FishPrior.tail_length_var_m2,
                    body_width_m=FishPrior.body_line_width_m,
                    body_width_var_m2=FishPrior.body_line_width_var_m2,
                    tail_sd_px=1.0, width_sd_px=0.25) -> MonocularRange:
    """Fused feature-scaling range with its variance (eq. 5.10–5.13).

    Where only one feature was measured the range is that feature's (the thesis's Fig. 5.8
    note: no body line in the first two frames, so the tail's range is used).

    Args:
        tail_px: (...) l, tail length in pixels (> 0 where valid).
        width_px: (...) s, body-line width in pixels (> 0 where valid).
        focal_px: d = k·f, pixels.
        tail_valid, width_valid: (...) bool masks; default: the length is finite and > 0.
        tail_length_m, tail_length_var_m2, body_width_m, body_width_var_m2: the fish priors
            L, σ_L², S, σ_S² (§5.4; ``FusionConfig``'s defaults).
        tail_sd_px, width_sd_px: σ_l, σ_s of the pixel measurements.

    Returns:
        ``MonocularRange``.
    """
    tail_px = jnp.asarray(tail_px)
    width_px = jnp.asarray(width_px)
    ok_t = jnp.isfinite(tail_px) & (tail_px > 0)
    ok_b = jnp.isfinite(width_px) & (width_px > 0)
    if tail_valid is not None:
        ok_t = ok_t & tail_valid
    if width_valid is not None:
        ok_b = ok_b & width_valid
    l = jnp.where(ok_t, tail_px, 1.0)  # double-where: no division by 0 / NaN in gradients
    s = jnp.where(ok_b, width_px, 1.0)
    d_t = range_from_tail(l, focal_px, tail_length_m)
    d_b = range_from_body(s, focal_px, body_width_m)
    var_t = scaled_range_variance(d_t, tail_length_m, tail_length_var_m2, l, tail_sd_px ** 2)
    var_b = scaled_range_variance(d_b, body_width_m, body_width_var_m2, s, width_sd_px ** 2)
    both = ok_t & ok_b
    d_f, var_f, k = fuse_ranges(d_t, var_t, d_b, var_b)
    rng = jnp.where(both, d_f, jnp.where(ok_t, d_t, jnp.where(ok_b, d_b, 0.0)))
    var = jnp.where(both, var_f, jnp.where(ok_t, var_t, jnp.where(ok_b, var_b, 1.0)))
    gain = jnp.where(both, k, jnp.where(ok_b, 1.0, 0.0))
    pix_t = d_t ** 2 * tail_sd_px ** 2 / l ** 2
    pix_b = d_b ** 2 * width_sd_px ** 2 / s ** 2
    var_pix = jnp.where(ok_t | ok_b, (1 - gain) ** 2 * jnp.where(ok_t, pix_t, 0.0)
                        + gain ** 2 * jnp.where(ok_b, pix_b, 0.0), 1.0)
    return MonocularRange(rng, var, gain, ok_t | ok_b, var_pix)
