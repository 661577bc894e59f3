"""The Gabor feature-extraction path end to end (thesis ch. 2, §5.2, §5.3.2) in PyTorch.

The twin of :mod:`fishtrack_jax.features`: same stages, parameters, ``FishObservation`` fields
and conventions (see there), with images (B, 1, H, W) gray or (B, 3, H, W) RGB, float in [0, 1]
or uint8. Runs under ``torch.no_grad``.
"""

from __future__ import annotations

import torch

from fishtrack.core.config.features import FeatureConfig
from fishtrack.core.types import FishObservation, FeatureMaps  # one definition for both backends

from . import canny as _canny
from . import gabor as _gabor
from . import lines as _lines
from . import preprocess as _pre
from . import projection as _proj

__all__ = ["FishObservation", "FeatureMaps", "extract_features", "feature_maps"]


def _as_float_images(images) -> torch.Tensor:
    x = torch.as_tensor(images)
    if x.ndim != 4 or x.shape[1] not in (1, 3):
        raise ValueError(
            "extract_features: expected gray (B, 1, H, W) or RGB (B, 3, H, W) images, got shape "
            f"{tuple(x.shape)}"
        )
    if x.dtype == torch.uint8:
        return x.float() / 255.0
    if not x.is_floating_point():
        raise TypeError(
            f"extract_features: expected float images in [0, 1] or uint8, got dtype {x.dtype}"
        )
    h, w = x.shape[2], x.shape[3]
    if h < 16 or w < 16:
        raise ValueError(f"extract_features: frames of {h}x{w} are too small (need >= 16x16)")
    return x.float()


def _evidence(binary: torch.Tensor, norm: torch.Tensor, roi: torch.Tensor, ring: int) -> torch.Tensor:
    """(B, 4): thresholded pixels inside the roi and in the frame, the mean normalised
    response inside the roi and in a ring of ``ring`` px around it (the JAX twin's)."""
    h, w = binary.shape[1], binary.shape[2]
    dev = binary.device
    rows = torch.arange(h, device=dev)[None, :]
    cols = torch.arange(w, device=dev)[None, :]
    x0, y0, x1, y1 = roi[:, 0:1], roi[:, 1:2], roi[:, 2:3], roi[:, 3:4]
    r_in = (rows >= y0) & (rows <= y1)
    c_in = (cols >= x0) & (cols <= x1)
    r_out = (rows >= y0 - ring) & (rows <= y1 + ring)
    c_out = (cols >= x0 - ring) & (cols <= x1 + ring)
    box = r_in[:, :, None] & c_in[:, None, :]
    around = r_out[:, :, None] & c_out[:, None, :] & ~box
    zero = torch.zeros((), dtype=binary.dtype)
    count_in = torch.where(box, binary, zero).sum(dim=(1, 2))
    count_all = binary.sum(dim=(1, 2))
    mean_in = torch.where(box, norm, zero).sum(dim=(1, 2)) / box.float().sum(dim=(1, 2)).clamp(min=1.0)
    mean_ring = torch.where(around, norm, zero).sum(dim=(1, 2)) / around.float().sum(dim=(1, 2)).clamp(min=1.0)
    return torch.stack([count_in, count_all, mean_in, mean_ring], dim=1).float()


@torch.no_grad()
def _pipeline(images: torch.Tensor, cfg: FeatureConfig):
    b = images.shape[0]
    finite = torch.isfinite(images).flatten(1).all(dim=1)
    images = torch.where(finite[:, None, None, None], images, torch.zeros(()))
    images = images.clamp(0.0, 1.0)

    enhanced, spread = _pre.preprocess(images, cfg.preprocess)
    not_flat = spread > cfg.preprocess.flat_tolerance
    resp = _gabor.gabor_filter(enhanced, cfg.gabor)
    norm, span = _gabor.normalize_response(resp)
    binary = _gabor.hard_threshold(norm, cfg.projection.threshold)
    binary = binary * (not_flat & (span > 1e-4))[:, None, None, None].float()

    proj = _proj.segment(binary, cfg.projection)
    edges = _canny.canny(binary, cfg.canny).edges
    h, w = binary.shape[2], binary.shape[3]
    dev = binary.device
    rows = torch.arange(h, device=dev)[None, :]
    cols = torch.arange(w, device=dev)[None, :]
    ty0, ty1 = proj.tail_rows[:, 0], proj.tail_rows[:, 1]
    tx0, tx1 = proj.tail_cols[:, 0], proj.tail_cols[:, 1]
    bx0, bx1 = proj.body_cols[:, 0], proj.body_cols[:, 1]
    row_mask = (rows >= ty0[:, None]) & (rows <= ty1[:, None])
    m = int(cfg.tail_margin_px)
    tail_col_mask = (cols >= (tx0 - m)[:, None]) & (cols <= (tx1 + m)[:, None])
    body_col_mask = (cols >= bx0[:, None]) & (cols <= bx1[:, None])

    xc, xok = _lines.row_centres(edges, row_mask & proj.tail_found[:, None], tail_col_mask)
    yc, yok = _lines.col_centres(edges, row_mask, body_col_mask & proj.body_found[:, None])
    yy = rows.float().expand_as(xc)
    xx = cols.float().expand_as(yc)
    tail, _ = _lines.fit_line_refined(yy, xc, xok.float(), cfg.min_line_points,
                                      cfg.line_inlier_px, cfg.line_refits)
    body, body_w = _lines.fit_line_refined(xx, yc, yok.float(), cfg.min_line_points,
                                           cfg.line_inlier_px, cfg.line_refits)
    inl = body_w > 0
    ex0 = torch.where(inl, cols, torch.full_like(cols, w)).amin(dim=1)
    ex1 = torch.where(inl, cols, torch.full_like(cols, -1)).amax(dim=1)
    has_inl = ex1 >= ex0
    bx0 = torch.where(has_inl, ex0, bx0)
    bx1 = torch.where(has_inl, ex1, bx1)
    body_col_mask = (cols >= bx0[:, None]) & (cols <= bx1[:, None])
    inter, inter_ok = _lines.intersect_tail_body(tail, body)

    ty0f, ty1f = ty0.float(), ty1.float()
    tail_line = torch.stack(
        [torch.stack([tail.a + tail.b * ty0f, ty0f], 1),
         torch.stack([tail.a + tail.b * ty1f, ty1f], 1)], dim=1)
    side = proj.body_side.float()
    near_x = torch.where(side > 0, bx0, bx1).float()
    far_x = torch.where(side > 0, bx1, bx0).float()
    body_line = torch.stack(
        [torch.stack([near_x, body.a + body.b * near_x], 1),
         torch.stack([far_x, body.a + body.b * far_x], 1)], dim=1)
    vec = body_line[:, 1] - inter
    body_len = torch.sqrt((vec * vec).sum(dim=1) + 1e-12)
    dvec = torch.stack([side, side * body.b], dim=1)
    dvec = dvec / torch.sqrt((dvec * dvec).sum(dim=1, keepdim=True))
    orientation = torch.atan2(dvec[:, 1], dvec[:, 0])
    across = torch.stack([-dvec[:, 1], dvec[:, 0]], dim=1)
    across = torch.where(across[:, 1:2] < 0, -across, across)
    position = (inter + (cfg.body_offset_fraction * body_len)[:, None] * dvec
                + (cfg.body_offset_across_fraction * body_len)[:, None] * across)
    tail_length = torch.sqrt(((tail_line[:, 0] - inter) ** 2).sum(dim=1))

    centre = 0.5 * (bx0 + bx1).float()
    half = 0.5 * cfg.body_section_fraction * (bx1 - bx0 + 1).float()
    colf = cols.float()
    sec = (colf >= (centre - half)[:, None]) & (colf <= (centre + half)[:, None]) & body_col_mask
    line_row = torch.round(body.a[:, None] + body.b[:, None] * colf).clamp(0, h - 1)
    col_on = (binary[:, 0] > 0.5).transpose(1, 2).reshape(b * w, h)
    r0, r1, on = _proj.run_around(col_on, line_row.long().reshape(b * w))
    run_len = torch.where(on, r1 - r0 + 1, torch.zeros_like(r0)).reshape(b, w).float()
    area = torch.where(sec, run_len, torch.zeros_like(run_len)).sum(dim=1)
    sec_len = sec.float().sum(dim=1) * torch.sqrt(1.0 + body.b**2)
    body_width = area / sec_len.clamp(min=1.0)
    tail_span = torch.sqrt(((tail_line[:, 1] - tail_line[:, 0]) ** 2).sum(dim=1))

    cosang = (tail.b + body.b).abs() / torch.sqrt((1 + tail.b**2) * (1 + body.b**2))
    angle_ok = cosang <= torch.cos(torch.tensor(cfg.min_line_angle))
    in_frame = ((inter[:, 0] >= -0.5 * w) & (inter[:, 0] <= 1.5 * w)
                & (inter[:, 1] >= -0.5 * h) & (inter[:, 1] <= 1.5 * h))
    tail_valid = finite & not_flat & proj.tail_found & tail.valid
    body_valid = finite & not_flat & proj.body_found & body.valid
    valid = tail_valid & body_valid & inter_ok & angle_ok & in_frame
    outs = torch.cat([position, orientation[:, None], tail_length[:, None], body_width[:, None],
                      tail_line.reshape(b, 4), body_line.reshape(b, 4), inter], dim=1)
    valid = valid & torch.isfinite(outs).all(dim=1)

    def z(x, ok):
        return torch.where(ok.reshape((b,) + (1,) * (x.ndim - 1)), x, torch.zeros((), dtype=x.dtype))

    roi = torch.stack([torch.minimum(tx0, bx0), ty0, torch.maximum(tx1, bx1), ty1], dim=1).int()
    evidence = _evidence(binary[:, 0], norm[:, 0], roi, int(cfg.evidence_ring_px))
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
    return obs, FeatureMaps(enhanced=enhanced, response=norm, binary=binary, edges=edges,
                            projection=proj)


def extract_features(images, config: FeatureConfig | None = None) -> FishObservation:
    """Find the fish in each frame (ch. 2); (B, 1|3, H, W) float [0, 1] or uint8 → ``FishObservation``.

    Raises:
        ValueError: wrong rank/shape. TypeError: a dtype other than float or uint8.
    """
    return _pipeline(_as_float_images(images), config or FeatureConfig())[0]


def feature_maps(images, config: FeatureConfig | None = None):
    """``extract_features`` plus the intermediate maps."""
    return _pipeline(_as_float_images(images), config or FeatureConfig())
