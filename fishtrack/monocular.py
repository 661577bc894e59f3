"""Monocular feature-scaling ranges of a dive's track (thesis eq. 5.10–5.12).

The adapters between a track's per-frame image measurements and the scaling estimator
:func:`fishtrack_jax.estimation.monocular_range`, with the dive's camera and fish-size prior:
the Gabor path measures the tail line and the body-line width; the SIFT path measures the
tracked box, whose scale stands for the whole fish's length. Both return numpy ranges and
variances, NaN where nothing was measured, for the EKF (``fishtrack.fusion``).
"""

from __future__ import annotations

import numpy as np

from .core.config.batch import StreamPaddingConfig
from .core.config.fusion import FusionConfig
from .dive import Dive

__all__ = ["monocular_ranges", "gabor_monocular_ranges", "box_monocular_ranges", "tail_length_sd",
           "extent_px_from_lines", "combine_extent_range", "column_extent_px"]


def _padded_monocular_range(monocular_range, *arrays, padding: StreamPaddingConfig | None,
                            **kw):
    """``monocular_range`` on (F,) arrays padded to a fixed length (``StreamPaddingConfig``),
    cut back to F: its eager JAX ops compile once per length, so recordings of other lengths
    reuse them (and the persistent cache holds them). Padding entries are invalid (1 px,
    ``*_valid`` False); the per-frame arithmetic is elementwise, so real frames are unchanged."""
    n = int(np.shape(arrays[0])[0])
    size = n if padding is None else padding.bucket(n)

    def pad(a, fill):
        a = np.asarray(a)
        if a.ndim == 0 or size == n:
            return a
        return np.concatenate([a, np.full((size - n,) + a.shape[1:], fill, a.dtype)])

    kw = {k: (pad(v, False) if k.endswith("_valid") else pad(v, 1.0))
          if np.ndim(v) == 1 else v for k, v in kw.items()}
    mono = monocular_range(*(pad(a, 1.0) for a in arrays), **kw)
    return type(mono)(*(np.asarray(v)[:n] for v in mono))


def extent_px_from_lines(tail_x0, tail_y0, tail_x1, tail_y1, body_x0, body_y0, body_x1, body_y1):
    """(F,) the fish's extent along its body axis, px: from the tail line's midpoint to the
    lateral band's end farther from it (the head end), NaN where a line is missing.

    The Gabor path's tail line is the caudal fin's edge and its body line the lateral band
    from the tail/body intersection towards the head, so this is the fish's length less the
    snout beyond the band's end (≈ 0.8 L side-on on the calibration dives)."""
    a = [np.asarray(v, np.float64) for v in (tail_x0, tail_y0, tail_x1, tail_y1, body_x0, body_y0, body_x1, body_y1)]
    tx, ty = 0.5 * (a[0] + a[2]), 0.5 * (a[1] + a[3])
    with np.errstate(invalid="ignore"):
        out = np.fmax(np.hypot(a[4] - tx, a[5] - ty), np.hypot(a[6] - tx, a[7] - ty))
        bad = ~(np.isfinite(a[0]) & np.isfinite(a[1]) & np.isfinite(a[2]) & np.isfinite(a[3])
                & np.isfinite(a[4]) & np.isfinite(a[5]) & np.isfinite(a[6]) & np.isfinite(a[7]))
    return np.where(bad, np.nan, out)


def combine_extent_range(tail_range_m, tail_var_pixel_m2, tail_var_m2, extent_px, focal_px: float,
                         fish_length_m: float, fusion_config):
    """The ``"tail+extent"`` monocular range (``FusionConfig.mono_length_cue``), numpy float64.

    D_E = f · ``extent_length_fraction`` · L / extent; log D = w · log D_E + (1 − w) · log D_T
    (w = ``extent_weight``) where both exist and log(D_E / D_T) ≤ ``extent_guard_log``, else
    D_T (a missing extent, or one much shorter than the tail predicts: foreshortened or cut).
    Variances by first-order propagation in log: the per-frame part
    D² · (w² · ``extent_rel_sd``² + (1 − w)² · var_T,pixel / D_T²) — the two cues' pixel
    errors taken as independent — plus D² · c · (log D_E − log D_T)² where both cues are
    measured (c = ``extent_disagreement_gain``; also on the frames the guard gives the tail
    alone), and the size prior's relative part of the tail's (var_T − var_T,pixel) / D_T²,
    the fish's one size ratio for both cues.

    Returns (range_m, var_m2, var_pixel_m2), each (F,); NaN where the tail's range is NaN.
    """
    fc = fusion_config
    d_t = np.asarray(tail_range_m, np.float64)
    v_pix_t = np.asarray(tail_var_pixel_m2, np.float64)
    v_t = np.asarray(tail_var_m2, np.float64)
    ext = np.asarray(extent_px, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        d_e = focal_px * fc.extent_length_fraction * fish_length_m / ext
        both = np.isfinite(d_t) & np.isfinite(d_e) & (np.nan_to_num(ext) > 0)
        log_ratio = np.where(both, np.log(d_e / d_t), 0.0)
        use = both & (log_ratio <= fc.extent_guard_log)
        w = fc.extent_weight
        d = np.where(use, np.exp(w * np.log(d_e) + (1.0 - w) * np.log(d_t)), d_t)
        rel_pix_t = v_pix_t / d_t ** 2
        rel_prior = (v_t - v_pix_t) / d_t ** 2
        rel_dis = fc.extent_disagreement_gain * log_ratio ** 2
        var_pix = np.where(use, d ** 2 * (w ** 2 * fc.extent_rel_sd ** 2 + (1.0 - w) ** 2 * rel_pix_t),
                           v_pix_t) + d ** 2 * rel_dis
        var = var_pix + np.where(use, d ** 2 * rel_prior, v_t - v_pix_t)
    return d, var, var_pix


def monocular_ranges(dive: Dive, tail_span_px: np.ndarray, body_width_px: np.ndarray,
                     valid: np.ndarray, fusion_config=None, *, extent_px: np.ndarray | None = None,
                     padding: StreamPaddingConfig | None = StreamPaddingConfig()):
    """Feature-scaling ranges of every frame (eq. 5.10–5.12) with the dive's fish prior.

    Args:
        dive: the dive (intrinsics and fish-size prior from its metadata).
        tail_span_px, body_width_px: (F,) the whole fitted tail line and the body-line width
            in pixels, NaN (or ≤ 0) where not measured; the tail's length is predicted from
            the span by ``fusion_config``'s ``tail_length_offset_px`` +
            ``tail_length_per_span_px`` · span (a prediction ≤ 0 measures nothing), its sd
            :func:`tail_length_sd`.
        valid: (F,) the frame's observation is valid.
        fusion_config: ``FusionConfig`` for the pixel sds of the two sizes; its
            ``mono_length_cue`` ``"tail+extent"`` combines that range with the extent's
            (:func:`combine_extent_range`).
        extent_px: (F,) the fish's extent along the body axis
            (:func:`extent_px_from_lines`), NaN where not measured; used only with
            ``"tail+extent"``, which requires it.
        padding: compute on arrays padded to these fixed lengths (one compile for many
            recordings; the result is the unpadded one); None pads nothing.

    Returns:
        (range_m, var_m2, var_pixel_m2), each (F,), NaN where no feature was measured:
        ``var_m2`` includes the size prior's variance, ``var_pixel_m2`` only the per-frame
        measurement part (what the EKF takes, as it estimates the size bias as a state).

    §5.3.2 measures l from the tail's topmost point to the tail/body intersection, but the
    prior it divides (L = 9 cm, §5.4) is the tail's whole length; l and L must describe the
    same segment, so the whole fitted tail line is used.
    """
    from fishtrack_jax.estimation import monocular_range  # stage 2: JAX (README)

    fc = fusion_config or FusionConfig.video_tracking()
    fish = dive.metadata.fish
    # the tail's length predicted from the fitted line's span (FusionConfig.tail_length_*)
    tail_px = fc.tail_length_offset_px + fc.tail_length_per_span_px * np.asarray(tail_span_px, np.float64)
    width_px = np.asarray(body_width_px, np.float64)
    valid = np.asarray(valid, bool)
    tail_ok = valid & np.isfinite(tail_px) & (np.nan_to_num(tail_px) > 0)
    width_ok = valid & np.isfinite(width_px) & (np.nan_to_num(width_px) > 0)
    mono = _padded_monocular_range(
        monocular_range, np.where(tail_ok, tail_px, 1.0), np.where(width_ok, width_px, 1.0),
        padding=padding, focal_px=dive.metadata.camera.focal_px, tail_valid=tail_ok,
        width_valid=width_ok,
        tail_length_m=fish.tail_length_m, tail_length_var_m2=fish.tail_length_var_m2,
        body_width_m=fish.body_line_width_m, body_width_var_m2=fish.body_line_width_var_m2,
        tail_sd_px=tail_length_sd(fc, np.where(tail_ok, tail_px, 1.0)), width_sd_px=fc.body_line_width_sd_px)
    ok = np.asarray(mono.valid, bool)
    out = (np.where(ok, np.asarray(mono.range_m, np.float64), np.nan),
           np.where(ok, np.asarray(mono.var_m2, np.float64), np.nan),
           np.where(ok, np.asarray(mono.var_pixel_m2, np.float64), np.nan))
    if fc.mono_length_cue == "tail+extent":
        if extent_px is None:
            raise ValueError("monocular_ranges: FusionConfig.mono_length_cue 'tail+extent' needs extent_px "
                             "(the fish's extent along the body axis, fishtrack.monocular.extent_px_from_lines)")
        ext = np.asarray(extent_px, np.float64)
        if ext.shape != valid.shape:
            raise ValueError(f"monocular_ranges: extent_px has shape {ext.shape}, the frames {valid.shape}")
        d, var, var_pix = combine_extent_range(out[0], out[2], out[1], np.where(valid, ext, np.nan),
                                               dive.metadata.camera.focal_px, fish.length_m, fc)
        out = (d, var, var_pix)
    return out


def tail_length_sd(fusion_config, tail_px) -> np.ndarray:
    """σ_l of the predicted tail length l (px): the span's pixel sd times the predictor's gain
    and ``tail_length_rel_sd`` · l in quadrature (``FusionConfig.tail_length_rel_sd``)."""
    fc = fusion_config
    return np.hypot(fc.tail_length_sd_px * fc.tail_length_per_span_px,
                    fc.tail_length_rel_sd * np.asarray(tail_px, np.float64))


def gabor_monocular_ranges(dive: Dive, obs: dict[str, np.ndarray], fusion_config):
    """:func:`monocular_ranges` of the Gabor path's per-frame observation columns (``obs``:
    ``tail_span_px`` (or ``tail_length_px``), ``body_width_px``, ``valid``, ``tail_valid``,
    ``body_valid``)."""
    tail_px = obs["tail_span_px"] if "tail_span_px" in obs else obs["tail_length_px"]
    v = obs["valid"].astype(bool)
    extent = None
    if getattr(fusion_config, "mono_length_cue", "tail") == "tail+extent":
        tl, bl = np.asarray(obs["tail_line"], np.float64), np.asarray(obs["body_line"], np.float64)
        extent = np.where(obs["tail_valid"] & obs["body_valid"] & v,
                          extent_px_from_lines(tl[:, 0, 0], tl[:, 0, 1], tl[:, 1, 0], tl[:, 1, 1],
                                               bl[:, 0, 0], bl[:, 0, 1], bl[:, 1, 0], bl[:, 1, 1]), np.nan)
    return monocular_ranges(dive, np.where(obs["tail_valid"] & v, tail_px, np.nan),
                            np.where(obs["body_valid"] & v, obs["body_width_px"], np.nan), v,
                            fusion_config, extent_px=extent)


def column_extent_px(columns) -> np.ndarray | None:
    """:func:`extent_px_from_lines` of a track's (or stage-1 cache's) ``tail_*`` / ``body_*``
    columns, or None where they are missing."""
    names = ("tail_x0", "tail_y0", "tail_x1", "tail_y1", "body_x0", "body_y0", "body_x1", "body_y1")
    if not all(k in columns for k in names):
        return None
    return extent_px_from_lines(*(columns[k] for k in names))


def box_monocular_ranges(dive: Dive, box_w_px: np.ndarray, log_scale_sd: np.ndarray,
                         init_box, valid: np.ndarray, fusion_config=None, *,
                         padding: StreamPaddingConfig | None = StreamPaddingConfig()):
    """Monocular ranges of the SIFT path from its tracked box scale (eq. 5.10 on the whole fish).

    The fish's apparent length is the initial box's length (its longer side: a side-on
    fish) times the tracked scale (box width / initial box width), and D = d·L/l with the
    fish's body length prior L (``dive.metadata.fish.length_m``), through the same scaling
    function as the Gabor path (``fishtrack_jax.estimation.monocular_range``, tail term
    only). The size prior's relative variance is the tail prior's (σ_L/L of §5.4: the
    fish's size, one ratio κ for all its parts). The per-frame length sd is the scale
    filter's relative sd times l, plus ``fusion_config.tail_length_sd_px`` in quadrature
    (the box's own pixel error; the filter's variance is 0 right after init).

    Args:
        dive: the dive (focal length and fish prior from its metadata).
        box_w_px: (F,) tracked box width, px; NaN where not tracked.
        log_scale_sd: (F,) the scale filter's sd of log box width.
        init_box: (x, y, w, h) the track started from.
        valid: (F,) the frame's observation is valid.
        fusion_config: ``FusionConfig`` (``tail_length_sd_px``); None takes
            ``FusionConfig.sift_tracking()``.

    Returns:
        (range_m, var_m2, var_pixel_m2) as :func:`monocular_ranges`; the EKF takes
        ``var_pixel_m2`` (× ``mono_range_var_scale``) as for the Gabor path.
    """
    from fishtrack_jax.estimation import monocular_range  # stage 2: JAX (README)

    fc = fusion_config or FusionConfig.sift_tracking()
    fish = dive.metadata.fish
    _, _, w0, h0 = (float(v) for v in init_box)
    length_px = max(w0, h0) * np.asarray(box_w_px, np.float64) / w0
    rel_sd = np.nan_to_num(np.asarray(log_scale_sd, np.float64), nan=0.0)
    ok = np.asarray(valid, bool) & np.isfinite(length_px) & (np.nan_to_num(length_px) > 0)
    l = np.where(ok, length_px, 1.0)
    sd_px = np.sqrt((l * rel_sd) ** 2 + fc.tail_length_sd_px ** 2)
    rel_prior_var = fish.tail_length_var_m2 / fish.tail_length_m ** 2
    mono = _padded_monocular_range(
        monocular_range, l, np.ones_like(l), padding=padding,
        focal_px=dive.metadata.camera.focal_px, tail_valid=ok,
        width_valid=np.zeros_like(ok), tail_length_m=fish.length_m,
        tail_length_var_m2=rel_prior_var * fish.length_m ** 2, tail_sd_px=sd_px)
    ok = np.asarray(mono.valid, bool)
    return (np.where(ok, np.asarray(mono.range_m, np.float64), np.nan),
            np.where(ok, np.asarray(mono.var_m2, np.float64), np.nan),
            np.where(ok, np.asarray(mono.var_pixel_m2, np.float64), np.nan))
