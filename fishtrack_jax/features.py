"""The Gabor feature-extraction path end to end (thesis ch. 2, §5.2, §5.3.2), one jit call a batch.

``extract_features(images, config)`` runs: grayscale (eq. 2.1) → percentile stretch (2.3) →
histogram equalisation (2.5) → Gabor filter / bank (2.10–2.12) → min–max normalisation and
threshold 0.8 (§2.4) → projection-curve search for the tail and body intervals (2.13–2.14) →
Canny on the thresholded image, kept inside the found regions (§2.5.1) → centre points and
least-squares tail and body lines (2.20–2.21) → measurements:

* ``position_xy``: the tail/body line intersection moved along the body line towards the head
  (§5.2) by ``body_offset_fraction`` × the body-line length (intersection to the body line's
  far end), and across it towards the belly by ``body_offset_across_fraction`` × that length
  (the lateral band runs above the body's centre; issue 12).
* ``orientation_rad``: the body-line direction from the intersection towards the head,
  atan2(dy, dx) in pixel coordinates (x right, y down), so 0 faces +x and +π/2 faces down.
* ``tail_length_px``: distance from the topmost tail-line point to the intersection (§5.3.2,
  l in D_t = kf·L / l).
* ``tail_span_px``: the whole fitted tail line (top to bottom end).
* ``body_width_px``: area (pixel count) of the thresholded body band — in each column the run
  of thresholded pixels that the fitted body line crosses — over the central
  ``body_section_fraction`` of the body interval, divided by that section's length along the
  body line: the band's mean width s in D_b = kf·S / s, in pixels, so that S (0.7 cm, the
  band's width) and s have the same meaning (§5.3.2, §5.4). The band as thresholded is wider
  than the painted band by the filter's blur; calibrate S or its variance accordingly.

Frames with no fish, flat (all-black) frames and frames with NaN/inf give ``valid = False`` and
zeros in the measurements; they never affect their batch neighbours (every reduction is per
frame, and non-finite frames are replaced by zeros before any arithmetic).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fishtrack.core.config.features import FeatureConfig
from fishtrack.core.types import FishObservation, FeatureMaps  # one definition for both backends

from . import canny as _canny
from . import executables
from . import gabor as _gabor
from . import lines as _lines
from . import preprocess as _pre
from . import projection as _proj

__all__ = ["FishObservation", "FeatureMaps", "extract_features", "feature_maps"]


def _as_float_images(images) -> jax.Array:
    x = jnp.asarray(images)
    if x.ndim not in (3, 4) or (x.ndim == 4 and x.shape[-1] != 3):
        raise ValueError(
            "extract_features: expected gray (B, H, W) or RGB (B, H, W, 3) images, got shape "
            f"{x.shape}"
        )
    h, w = x.shape[1], x.shape[2]
    if h < 16 or w < 16:
        raise ValueError(f"extract_features: frames of {h}x{w} are too small (need >= 16x16)")
    if x.dtype == jnp.uint8:
        return x  # converted to float inside the jit call (one fused pass)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise TypeError(
            f"extract_features: expected float images in [0, 1] or uint8, got dtype {x.dtype}"
        )
    return x.astype(jnp.float32)


def _front(images: jax.Array, cfg: FeatureConfig, reference: bool = False
           ) -> tuple[jax.Array, jax.Array]:
    """(gray (B, H, W) float32 in [0, 1], finite (B,)): non-finite frames zeroed, clipped,
    then eq. 2.1 for RGB."""
    b = images.shape[0]
    was_uint8 = images.dtype == jnp.uint8
    if was_uint8:
        images = images.astype(jnp.float32) / 255.0
    if was_uint8 and not reference:
        # u / 255 is finite and in [0, 1]: the checks below would change nothing (and cost a
        # pass over the frame's three channels).
        finite = jnp.ones((b,), bool)
    else:
        axes = tuple(range(1, images.ndim))
        finite = jnp.all(jnp.isfinite(images), axis=axes)
        images = jnp.where(
            finite.reshape((b,) + (1,) * (images.ndim - 1)), images, jnp.zeros((), images.dtype)
        )
        images = jnp.clip(images, 0.0, 1.0)
    with jax.named_scope("preprocess"):
        if images.ndim == 4:
            images = _pre.grayscale(images, cfg.preprocess.gray_weights)
        return images.astype(jnp.float32), finite


def _enhance(gray: jax.Array, cfg: FeatureConfig):
    """(enhanced, spread): the stretch and equalisation of §2.2 (``preprocess``)."""
    with jax.named_scope("preprocess"):
        return _pre.preprocess(gray, cfg.preprocess)


#: Equalise in loops of their own (``_enhance_in_loops``); False: in one (``_enhance``), as
#: before round 16 (kept for the A/B: ``benchmarks/ab_features_loops.py``).
SPLIT_EQUALIZE = True


def _enhance_in_loops(gray: jax.Array, cfg: FeatureConfig, frames):
    """``_enhance`` of a batch as three per-frame loops — stretch, equalisation map, look-up —
    so that the stretched frame and the 256-entry map are each computed once into a buffer.
    In one loop body XLA fused the stretch and the map's arithmetic into the look-up's
    scalar gather loop, recomputing both per pixel. The same operations on the same values
    (no multiply–add is split from its add, so XLA contracts the same FMAs): the same bits
    (``tests/test_features_fast.py``)."""
    p = cfg.preprocess
    if not p.equalize:
        return frames(lambda g: _enhance(g, cfg), gray)

    def stretch(g):
        with jax.named_scope("preprocess"):
            g = g.astype(jnp.float32)
            if p.stretch:
                return _pre.contrast_stretch(g, p.low_percentile, p.high_percentile,
                                             p.percentile_bins)
            return g, jnp.max(g, axis=(1, 2)) - jnp.min(g, axis=(1, 2))

    def lut(s):
        with jax.named_scope("preprocess"):
            return _pre._equalize_lut(s, p.levels, p.equalize_subtract_min)

    def look_up(s, m):
        with jax.named_scope("preprocess"):
            return _pre._apply_lut(s, m, p.levels)

    stretched, spread = frames(stretch, gray)
    maps = frames(lut, stretched)
    return frames(look_up, stretched, maps), spread


def _pipeline(images: jax.Array, cfg: FeatureConfig, reference: bool = False
              ) -> tuple[FishObservation, FeatureMaps]:
    gray, finite = _front(images, cfg, reference)
    enhanced, spread = _enhance(gray, cfg)
    return _after_enhance(enhanced, spread, finite, cfg)


def _after_enhance(enhanced, spread, finite, cfg: FeatureConfig
                   ) -> tuple[FishObservation, FeatureMaps]:
    """The path from the enhanced frames on: Gabor bank, threshold, projection search, Canny,
    lines and measurements."""
    # The named scopes label the stages in XLA's metadata (benchmarks/profile_features.py).
    not_flat = spread > cfg.preprocess.flat_tolerance

    with jax.named_scope("gabor_bank"):
        resp = _gabor.gabor_filter(enhanced, cfg.gabor)
    with jax.named_scope("normalise_threshold"):
        norm, span = _gabor.normalize_response(resp)
        binary = _gabor.hard_threshold(norm, cfg.projection.threshold)
        binary = binary * (not_flat & (span > 1e-4))[:, None, None].astype(binary.dtype)

    with jax.named_scope("projection_search"):
        proj = _proj.segment(binary, cfg.projection)
    with jax.named_scope("canny"):
        edges = _canny.canny(binary, cfg.canny).edges
    with jax.named_scope("lines_measurements"):
        return _measure(binary, norm, edges, proj, finite, not_flat, cfg, enhanced)


def _measure(binary, norm, edges, proj, finite, not_flat, cfg: FeatureConfig, enhanced):
    """Centre points, line fits and the measurements of §5.2, §5.3.2 from the stage maps."""
    b = binary.shape[0]
    h, w = binary.shape[1], binary.shape[2]

    rows = jnp.arange(h, dtype=jnp.int32)[None, :]
    cols = jnp.arange(w, dtype=jnp.int32)[None, :]
    ty0, ty1 = proj.tail_rows[:, 0], proj.tail_rows[:, 1]
    tx0, tx1 = proj.tail_cols[:, 0], proj.tail_cols[:, 1]
    bx0, bx1 = proj.body_cols[:, 0], proj.body_cols[:, 1]
    row_mask = (rows >= ty0[:, None]) & (rows <= ty1[:, None])
    # Edge pixels of a thin tail band straddle its thresholded columns: widen the search.
    m = int(cfg.tail_margin_px)
    tail_col_mask = (cols >= (tx0 - m)[:, None]) & (cols <= (tx1 + m)[:, None])
    body_col_mask = (cols >= bx0[:, None]) & (cols <= bx1[:, None])

    # eq. 2.20: centre points; eq. 2.21: lines.
    xc, xok = _lines.row_centres(edges, row_mask & proj.tail_found[:, None], tail_col_mask)
    yc, yok = _lines.col_centres(edges, row_mask, body_col_mask & proj.body_found[:, None])
    yy = jnp.broadcast_to(rows.astype(jnp.float32), xc.shape)
    xx = jnp.broadcast_to(cols.astype(jnp.float32), yc.shape)
    tail, _ = _lines.fit_line_refined(yy, xc, xok.astype(jnp.float32), cfg.min_line_points,
                                      cfg.line_inlier_px, cfg.line_refits)
    body, body_w = _lines.fit_line_refined(xx, yc, yok.astype(jnp.float32), cfg.min_line_points,
                                           cfg.line_inlier_px, cfg.line_refits)
    # The body line ends at its extreme inlier centre points (stray columns do not stretch it).
    inl = body_w > 0
    ex0 = jnp.min(jnp.where(inl, cols, w), axis=1)
    ex1 = jnp.max(jnp.where(inl, cols, -1), axis=1)
    has_inl = ex1 >= ex0
    bx0 = jnp.where(has_inl, ex0, bx0)
    bx1 = jnp.where(has_inl, ex1, bx1)
    body_col_mask = (cols >= bx0[:, None]) & (cols <= bx1[:, None])
    inter, inter_ok = _lines.intersect_tail_body(tail, body)

    f32 = jnp.float32
    ty0f, ty1f = ty0.astype(f32), ty1.astype(f32)
    tail_line = jnp.stack(
        [jnp.stack([tail.a + tail.b * ty0f, ty0f], 1), jnp.stack([tail.a + tail.b * ty1f, ty1f], 1)],
        axis=1,
    )
    side = proj.body_side.astype(f32)
    near_x = jnp.where(side > 0, bx0, bx1).astype(f32)
    far_x = jnp.where(side > 0, bx1, bx0).astype(f32)
    body_line = jnp.stack(
        [jnp.stack([near_x, body.a + body.b * near_x], 1),
         jnp.stack([far_x, body.a + body.b * far_x], 1)],
        axis=1,
    )
    far = body_line[:, 1]
    vec = far - inter
    body_len = jnp.sqrt(jnp.sum(vec * vec, axis=1) + 1e-12)
    # Direction along the body line towards the head: (1, b_b) oriented by the body side.
    dvec = jnp.stack([side, side * body.b], axis=1)
    dvec = dvec / jnp.sqrt(jnp.sum(dvec * dvec, axis=1, keepdims=True))
    orientation = jnp.arctan2(dvec[:, 1], dvec[:, 0])
    # §5.2: along the body line towards the head, and across it towards the belly (the
    # lateral band runs above the body's centre); both in units of the body line's length.
    across = jnp.stack([-dvec[:, 1], dvec[:, 0]], axis=1)
    across = jnp.where(across[:, 1:2] < 0, -across, across)
    position = (inter + (cfg.body_offset_fraction * body_len)[:, None] * dvec
                + (cfg.body_offset_across_fraction * body_len)[:, None] * across)

    top = tail_line[:, 0]
    tail_length = jnp.sqrt(jnp.sum((top - inter) ** 2, axis=1))

    # §5.3.2: the body band's area in the central section of the body interval divided by
    # the section's length along the line. The band's pixels in a column are the run of
    # thresholded pixels that the fitted body line crosses (other stripes in the region —
    # a dark back, the belly outline — are not the band).
    centre = 0.5 * (bx0 + bx1).astype(f32)
    half = 0.5 * cfg.body_section_fraction * (bx1 - bx0 + 1).astype(f32)
    colsf = cols.astype(f32)
    sec = (colsf >= (centre - half)[:, None]) & (colsf <= (centre + half)[:, None]) & body_col_mask
    line_row = jnp.clip(jnp.round(body.a[:, None] + body.b[:, None] * colsf), 0, h - 1)
    with jax.named_scope("body_width"):
        col_on = jnp.swapaxes(binary > 0.5, 1, 2).reshape(b * w, h)  # (B·W, H) columns
        r0, r1, on = _proj.run_around(col_on, line_row.astype(jnp.int32).reshape(b * w))
        run_len = jnp.where(on, r1 - r0 + 1, 0).reshape(b, w).astype(f32)
    area = jnp.sum(jnp.where(sec, run_len, 0.0), axis=1)
    sec_len = jnp.sum(sec.astype(f32), axis=1) * jnp.sqrt(1.0 + body.b**2)
    body_width = area / jnp.maximum(sec_len, 1.0)
    tail_span = jnp.sqrt(jnp.sum((tail_line[:, 1] - tail_line[:, 0]) ** 2, axis=1))

    # Lines must cross at a reasonable angle: tail direction (b_t, 1), body (1, b_b).
    cosang = jnp.abs(tail.b + body.b) / jnp.sqrt((1 + tail.b**2) * (1 + body.b**2))
    angle_ok = cosang <= jnp.cos(cfg.min_line_angle)
    in_frame = (
        (inter[:, 0] >= -0.5 * w) & (inter[:, 0] <= 1.5 * w)
        & (inter[:, 1] >= -0.5 * h) & (inter[:, 1] <= 1.5 * h)
    )
    tail_valid = finite & not_flat & proj.tail_found & tail.valid
    body_valid = finite & not_flat & proj.body_found & body.valid
    valid = tail_valid & body_valid & inter_ok & angle_ok & in_frame
    outs = jnp.concatenate(
        [position, orientation[:, None], tail_length[:, None], body_width[:, None],
         tail_line.reshape(b, 4), body_line.reshape(b, 4), inter],
        axis=1,
    )
    valid = valid & jnp.all(jnp.isfinite(outs), axis=1)

    def z(x, ok):
        return jnp.where(ok.reshape((b,) + (1,) * (x.ndim - 1)), x, jnp.zeros((), x.dtype))

    roi = jnp.stack(
        [jnp.minimum(tx0, bx0), ty0, jnp.maximum(tx1, bx1), ty1], axis=1
    ).astype(jnp.int32)
    with jax.named_scope("evidence"):
        evidence = _evidence(binary, norm, roi, int(cfg.evidence_ring_px))
    obs = FishObservation(
        valid=valid,
        position_xy=z(position, valid),
        orientation_rad=z(orientation, valid),
        tail_line=z(tail_line, tail_valid),
        body_line=z(body_line, body_valid),
        intersection_xy=z(inter, valid),
        tail_length_px=z(tail_length, valid),
        tail_span_px=z(tail_span, tail_valid),
        body_width_px=z(body_width, body_valid),
        roi=z(roi, tail_valid | body_valid),
        tail_valid=tail_valid,
        body_valid=body_valid,
        evidence=z(evidence, tail_valid | body_valid),
    )
    maps = FeatureMaps(enhanced=enhanced, response=norm, binary=binary, edges=edges, projection=proj)
    return obs, maps


def _evidence(binary: jax.Array, norm: jax.Array, roi: jax.Array, ring: int) -> jax.Array:
    """(B, 4): thresholded pixels inside the roi and in the frame, the mean normalised
    response inside the roi and in a ring of ``ring`` px around it (the confidence's inputs)."""
    h, w = binary.shape[1], binary.shape[2]
    rows = jnp.arange(h, dtype=jnp.int32)[None, :]
    cols = jnp.arange(w, dtype=jnp.int32)[None, :]
    x0, y0, x1, y1 = roi[:, 0:1], roi[:, 1:2], roi[:, 2:3], roi[:, 3:4]
    r_in = (rows >= y0) & (rows <= y1)
    c_in = (cols >= x0) & (cols <= x1)
    r_out = (rows >= y0 - ring) & (rows <= y1 + ring)
    c_out = (cols >= x0 - ring) & (cols <= x1 + ring)
    box = r_in[:, :, None] & c_in[:, None, :]
    around = r_out[:, :, None] & c_out[:, None, :] & ~box
    f32 = jnp.float32
    count_in = jnp.sum(jnp.where(box, binary, 0.0), axis=(1, 2))
    count_all = jnp.sum(binary, axis=(1, 2))
    mean_in = jnp.sum(jnp.where(box, norm, 0.0), axis=(1, 2)) / jnp.maximum(
        jnp.sum(box.astype(f32), axis=(1, 2)), 1.0)
    mean_ring = jnp.sum(jnp.where(around, norm, 0.0), axis=(1, 2)) / jnp.maximum(
        jnp.sum(around.astype(f32), axis=(1, 2)), 1.0)
    return jnp.stack([count_in, count_all, mean_in, mean_ring], axis=1).astype(f32)


def _per_frame(images: jax.Array, config: FeatureConfig, with_maps: bool, reference: bool = False):
    # The batch is walked frame by frame inside the one compiled call (``lax.map``): every
    # stage is written batched, but on CPU one frame's intermediates stay in cache, which
    # measured ~1.8× faster than the fully vectorised batch at 320×240; results are identical.
    def frames(fn, *arrays):
        return jax.lax.map(lambda a: jax.tree.map(lambda t: t[0], fn(*(x[None] for x in a))),
                           arrays)

    def keep(out):
        return out if with_maps else out[0]

    if reference:  # the path as one loop body: the implementation before the split below
        return frames(lambda f: keep(_pipeline(f, config, True)), images)
    # Three loops, so that the gray and the enhanced frames are each computed once into a
    # buffer (a loop's output): in one body XLA fused the chain u8 → gray → stretch → levels
    # into every consumer (histograms, the LUT gather, the FFT input), recomputing it there
    # in scalar loops — 4.3 of a 320×240 frame's 14.6 ms in benchmarks/profile_features.py.
    # Same values (tests/test_features_fast.py). Two frames a step in the last loop (vmapped)
    # cost ~5 % less CPU but not the same values: ducc's FFT of 8 transforms rounds some
    # outputs differently from two calls of 4, which flipped one thresholded pixel of a real
    # frame — so one frame a step.
    gray, finite = frames(lambda f: _front(f, config), images)
    if SPLIT_EQUALIZE:
        enhanced, spread = _enhance_in_loops(gray, config, frames)
    else:
        enhanced, spread = frames(lambda g: _enhance(g, config), gray)
    return frames(lambda e, s, ok: keep(_after_enhance(e, s, ok, config)), enhanced, spread, finite)


@functools.partial(jax.jit, static_argnames=("config", "reference"))
def _extract_jit(images: jax.Array, config: FeatureConfig, reference: bool = False) -> FishObservation:
    return _per_frame(images, config, False, reference)


#: ``_extract_jit`` with its compiled programs kept on disk when the command line asks
#: (:mod:`fishtrack_jax.executables`; the same binary, so the same outputs).
_extract_persistent = executables.persistent(_extract_jit, "features_extract", ("config", "reference"))


@functools.partial(jax.jit, static_argnames=("config",))
def _maps_jit(images: jax.Array, config: FeatureConfig) -> tuple[FishObservation, FeatureMaps]:
    return _per_frame(images, config, True)


def extract_features(images, config: FeatureConfig | None = None) -> FishObservation:
    """Find the fish in each frame with the Gabor/projection method of ch. 2 (one jit call).

    Args:
        images: (B, H, W, 3) RGB or (B, H, W) gray; float in [0, 1] or uint8. H, W ≥ 16.
        config: ``FeatureConfig`` (thesis defaults when None); static — one compile per
            config and shape. The thesis's single filter is nearly an oriented blur and finds
            the darkest *region* of a frame with a veiling-light gradient; on the synthetic
            dives use ``FeatureConfig.tuned()`` (zero-mean 4-orientation bank), which finds
            the fish in ≥ 90 % of side-on frames of the clear preset.

    Returns:
        ``FishObservation`` with leading axis B.

    Raises:
        ValueError: wrong rank/shape. TypeError: a dtype other than float or uint8.

    Example:
        >>> import numpy as np
        >>> obs = extract_features(np.zeros((2, 64, 64), np.float32))
        >>> obs.position_xy.shape, bool(obs.valid.any())
        ((2, 2), False)
    """
    x = _as_float_images(images)
    return _extract_persistent(x, config or FeatureConfig())


def feature_maps(images, config: FeatureConfig | None = None) -> tuple[FishObservation, FeatureMaps]:
    """``extract_features`` plus the intermediate maps (enhanced, response, binary, edges)."""
    x = _as_float_images(images)
    return _maps_jit(x, config or FeatureConfig())

