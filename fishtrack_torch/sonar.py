"""Sonar scan processing in PyTorch (kornia where it fits): the twin of :mod:`fishtrack_jax.sonar`.

Same functions, parameters and output NamedTuples; scans are tensors (B, 1, N_bearing, N_bin)
float32 in [0, 1] (rows = bearings, columns = range bins); per-region outputs are (B, K, …) and
per-scan outputs (B,), as in JAX.

kornia and our own ops (both checked against kornia and OpenCV in the tests):

* median: kornia's ``median_blur`` fits once its border is set (``border_type="replicate"``:
  kornia defaults to "reflect", OpenCV's medianBlur and our JAX op replicate the edge), but its
  CPU path is ~30× slower on scan batches, so we run a median-of-9 selection network and test
  it against kornia.
* opening: ``kornia.morphology.opening(x, disk, border_type="geodesic")`` fits ("geodesic"
  ignores out-of-image pixels, eq. 4.5–4.6's (x+m, y+n) ∈ D_f, OpenCV's default), but its
  per-cell ``index_select`` takes seconds per batch; we decompose the disk into max-pools and
  test against kornia.
* labels: kornia's ``contrib.connected_components`` runs a caller-chosen, fixed number of
  3×3 max-pool sweeps with no convergence test and no pointer jumping (a snake-shaped component
  needs up to H·W sweeps; too few leave it split) and names each component by its largest pixel
  id, not scipy's raster numbering. We write our own: the JAX algorithm (8-connected min-pool
  propagation with pointer jumping, stopping at convergence, bounded by ``max_iters``).
"""

from __future__ import annotations

import numpy as np
import torch

from fishtrack.core import equations
from fishtrack.core.host_regions import host_regions
from fishtrack.core.config.sonar import SonarProcessingConfig
from fishtrack.core.plans import disk_footprint  # one definition for both backends
from fishtrack.core.types import ProcessedScans, Regions, Target  # one definition for both backends

# The generic image ops this chain composes (re-exported: they were first defined here).
from .regions import (  # noqa: F401
    _check_batch,
    median3x3,
    modified_median3x3,
    open_disk,
    label_regions,
)

__all__ = [
    "Regions",
    "Target",
    "ProcessedScans",
    "disk_footprint",
    "special_threshold",
    "median3x3",
    "modified_median3x3",
    "open_disk",
    "label_regions",
    "group_regions",
    "identify_target",
    "process_scans",
]

#: Orders of multiple echoes looked for behind a region, and the search window half-size.
_ECHO_ORDERS = (2, 3)
_ECHO_WINDOW = 3


def special_threshold(polar: torch.Tensor, bin_spacing_m: torch.Tensor, *,
                      far_cut_m: float = SonarProcessingConfig.far_cut_m,
                      near_cut_m: float = SonarProcessingConfig.near_cut_m,
                      intensity_floor: float = SonarProcessingConfig.intensity_floor) -> torch.Tensor:
    """Special thresholding (eq. 4.3); see fishtrack_jax.sonar.special_threshold.

    Args:
        polar: (B, 1, H, W) float32 in [0, 1]. bin_spacing_m: (B,) metres.
    """
    _check_batch(polar, "special_threshold")
    W = polar.shape[3]
    dr = torch.as_tensor(bin_spacing_m, dtype=torch.float32, device=polar.device).reshape(-1, 1)
    rng = equations.bin_range_m(torch.arange(W, dtype=torch.float32, device=polar.device)[None, :], dr)
    keep_r = (rng <= far_cut_m) & (rng >= near_cut_m)
    keep = keep_r[:, None, None, :] & (polar >= intensity_floor)
    return torch.where(keep, polar, torch.zeros_like(polar))


def group_regions(image: torch.Tensor, valid: torch.Tensor | None = None, *,
                  fraction: float = SonarProcessingConfig.THESIS_REGION_FRACTION,
                  max_regions: int = SonarProcessingConfig.max_regions, max_iters: int = 0, weights: torch.Tensor | None = None,
                  labelling: str = "auto") -> Regions:
    """Region grouping (§4.3.2); see fishtrack_jax.sonar.group_regions. Inputs (B, 1, H, W)."""
    _check_batch(image, "group_regions")
    B, _, H, W = image.shape
    HW = H * W
    dev = image.device
    img = image if valid is None else torch.where(valid, image, torch.zeros_like(image))
    w = img if weights is None else (weights if valid is None else torch.where(valid, weights, torch.zeros_like(weights)))
    vmax = img.amax(dim=(1, 2, 3))
    mask = (img >= (fraction * vmax)[:, None, None, None]) & (img > 0)
    if _use_host(labelling, dev):
        return _regions_on_host(mask, img, w, max_regions)
    labels, _ = label_regions(mask, max_iters, labelling)
    lab = labels.reshape(B, HW)
    # Eager torch may use data-dependent sizes: reduce over the foreground pixels only (few,
    # after the 80 % threshold), with bincount for the sums. Segment = b·HW + component − 1.
    bi, pi = torch.nonzero(lab > 0, as_tuple=True)
    seg = bi * HW + lab[bi, pi] - 1
    n_seg = B * HW
    rows = (pi // W).to(torch.float32)
    cols = (pi % W).to(torch.float32)
    wf = w.reshape(B, HW)[bi, pi].to(torch.float32)
    vf = img.reshape(B, HW)[bi, pi].to(torch.float32)

    def ssum(v):
        return torch.bincount(seg, weights=v.to(torch.float64), minlength=n_seg).to(torch.float32).reshape(B, HW)

    def sext(v, how):
        init = float("inf") if how == "amin" else -float("inf")
        out = torch.full((n_seg,), init, dtype=torch.float32, device=dev)
        return out.scatter_reduce(0, seg, v, reduce=how, include_self=True).reshape(B, HW)

    area = ssum(torch.ones_like(rows))
    s_r, s_c = ssum(rows), ssum(cols)
    # Second moments about each component's mean (see the JAX twin).
    safe_area = area.clamp_min(1.0).reshape(-1)
    mean_r, mean_c = (s_r.reshape(-1) / safe_area)[seg], (s_c.reshape(-1) / safe_area)[seg]
    m_rr, m_cc = ssum((rows - mean_r) ** 2), ssum((cols - mean_c) ** 2)
    s_w, s_wr, s_wc = ssum(wf), ssum(wf * rows), ssum(wf * cols)
    peak = sext(vf, "amax")
    rmin, rmax = sext(rows, "amin"), sext(rows, "amax")
    cmin, cmax = sext(cols, "amin"), sext(cols, "amax")

    K = max_regions
    # Largest areas first; ties → lower component number (as lax.top_k), via a stable sort.
    top = torch.sort(area, dim=1, descending=True, stable=True).indices[:, :K]

    def pick(a):
        return torch.gather(a, 1, top)

    a_k = pick(area)
    ok = a_k > 0
    safe_a = torch.where(ok, a_k, torch.ones_like(a_k))
    mr, mc = pick(s_r) / safe_a, pick(s_c) / safe_a
    vr = pick(m_rr) / safe_a
    vc = pick(m_cc) / safe_a
    sw = pick(s_w)
    w_ok = sw > 0
    safe_w = torch.where(w_ok, sw, torch.ones_like(sw))
    wr = torch.where(w_ok, pick(s_wr) / safe_w, mr)
    wc = torch.where(w_ok, pick(s_wc) / safe_w, mc)
    # Weighted centroid over the region's support (the connected weight > 0 pixels holding
    # it: the whole echo); see the JAX twin.
    sup_labels, _ = label_regions((w > 0), max_iters, labelling)
    sup = sup_labels.reshape(B, HW)
    pix_f = pi.to(torch.float32)
    root = pick(sext(pix_f, "amin"))  # first pixel of each kept region (inf where none)
    root = torch.where(ok, root, torch.zeros_like(root)).long()
    sup_k = torch.where(ok, torch.gather(sup, 1, root), torch.zeros_like(root))
    sbi, spi = torch.nonzero(sup > 0, as_tuple=True)
    sseg = sbi * HW + sup[sbi, spi] - 1
    sw_f = w.reshape(B, HW)[sbi, spi].to(torch.float64)

    def sup_sum(v):
        tot = torch.bincount(sseg, weights=v, minlength=n_seg).to(torch.float32).reshape(B, HW)
        return torch.gather(tot, 1, (sup_k - 1).clamp(0, HW - 1))

    s_w = sup_sum(sw_f)
    s_ok = (sup_k > 0) & (s_w > 0)
    safe_sw = torch.where(s_ok, s_w, torch.ones_like(s_w))
    wr = torch.where(s_ok, sup_sum(sw_f * (spi // W).to(torch.float64)) / safe_sw, wr)
    wc = torch.where(s_ok, sup_sum(sw_f * (spi % W).to(torch.float64)) / safe_sw, wc)
    z = torch.zeros_like(mr)
    okc = ok[..., None]
    bbox = torch.stack([pick(rmin), pick(cmin), pick(rmax), pick(cmax)], -1)
    bbox = torch.where(okc, bbox, torch.zeros_like(bbox)).to(torch.int32)
    echo = _echo_ratio(w.reshape(B, H, W), wr, wc)
    return Regions(
        labels=labels,
        label=torch.where(ok, top + 1, torch.zeros_like(top)).to(torch.int32),
        area=torch.where(ok, a_k, z).to(torch.int32),
        centroid=torch.where(okc, torch.stack([mr, mc], -1), 0.0),
        weighted_centroid=torch.where(okc, torch.stack([wr, wc], -1), 0.0),
        variance=torch.where(okc, torch.stack([vr, vc], -1), 0.0),
        peak=torch.where(ok, pick(peak), z),
        strength=torch.where(ok, sw, z),
        bbox=bbox,
        echo_ratio=torch.where(ok, echo, z),
        valid=ok,
    )


def _use_host(method: str, device: torch.device) -> bool:
    if method not in ("auto", "host", "propagate"):
        raise ValueError(f"label_regions: method must be 'auto', 'host' or 'propagate', got {method!r}")
    return method == "host" or (method == "auto" and device.type == "cpu")


def _regions_on_host(mask: torch.Tensor, img: torch.Tensor, w: torch.Tensor, K: int) -> Regions:
    """The CPU path of :func:`group_regions`: the JAX twin's host path
    (:func:`fishtrack.core.host_regions.host_regions`, one implementation): scipy's labelling
    in each scan's foreground box, the statistics of the whole batch at once."""
    dev = img.device
    as_np = lambda t: t[:, 0].detach().cpu().numpy()  # noqa: E731
    labels, a_k, top, *res = host_regions(as_np(mask), as_np(w > 0), as_np(img), as_np(w), K)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(dev)  # noqa: E731
    a_k, top = t(a_k), t(top).long()
    mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax = (t(a) for a in res)
    ok = a_k > 0
    okc = ok[..., None]
    z = torch.zeros_like(mr)
    bbox = torch.stack([rmin, cmin, rmax, cmax], -1)
    bbox = torch.where(okc, bbox, torch.zeros_like(bbox)).to(torch.int32)
    B, _, H, W = img.shape
    echo = _echo_ratio(w.reshape(B, H, W), wr, wc)
    return Regions(
        labels=t(labels).long()[:, None],
        label=torch.where(ok, top + 1, torch.zeros_like(top)).to(torch.int32),
        area=torch.where(ok, a_k, z).to(torch.int32),
        centroid=torch.where(okc, torch.stack([mr, mc], -1), 0.0),
        weighted_centroid=torch.where(okc, torch.stack([wr, wc], -1), 0.0),
        variance=torch.where(okc, torch.stack([vr, vc], -1), 0.0),
        peak=torch.where(ok, peak, z),
        strength=torch.where(ok, sw, z),
        bbox=bbox,
        echo_ratio=torch.where(ok, echo, z),
        valid=ok,
    )


def _window_max(img: torch.Tensor, row: torch.Tensor, col: torch.Tensor) -> torch.Tensor:
    """Max of img (B, H, W) over a (2w+1)² window around (row, col) (B, K) (rounded, clipped)."""
    B, H, W = img.shape
    w = _ECHO_WINDOW
    d = torch.arange(-w, w + 1, device=img.device)
    # torch.round and jnp.round both round half to even.
    rr = (torch.round(row).long()[..., None, None] + d[:, None]).clamp(0, H - 1)
    cc = (torch.round(col).long()[..., None, None] + d[None, :]).clamp(0, W - 1)
    ix2 = rr * W + cc  # (B, K, 2w+1, 2w+1)
    vals = torch.gather(img.reshape(B, H * W), 1, ix2.reshape(B, -1)).reshape(ix2.shape)
    return vals.amax(dim=(-2, -1))


def _echo_ratio(img: torch.Tensor, row: torch.Tensor, col: torch.Tensor) -> torch.Tensor:
    """Return at range/k (k in _ECHO_ORDERS) on the region's bearing over the return at it."""
    own = _window_max(img, row, col)
    src = torch.stack([_window_max(img, row, (col + 0.5) / k - 0.5) for k in _ECHO_ORDERS]).amax(dim=0)
    return torch.where(own > 0, src / torch.where(own > 0, own, torch.ones_like(own)), torch.zeros_like(own))


def identify_target(regions: Regions, bin_spacing_m, bearing0_rad, bearing_step_rad,
                    gate_range_m=None, gate_bearing_rad=None, gate_valid=None, *,
                    gate_radius_m: float = SonarProcessingConfig.gate_radius_m,
                    echo_bearing_tol_rad: float = SonarProcessingConfig.echo_bearing_tol_rad,
                    echo_range_tol_m: float = SonarProcessingConfig.echo_range_tol_m,
                    echo_source_fraction: float = SonarProcessingConfig.echo_source_fraction,
                    min_region_px: int = SonarProcessingConfig.min_region_px) -> Target:
    """Target identification (§4.3.2) and range/bearing (eq. 5.6–5.7); see the JAX twin."""
    dev = regions.area.device
    f32 = dict(dtype=torch.float32, device=dev)
    dr = torch.as_tensor(bin_spacing_m, **f32).reshape(-1, 1)
    st = torch.as_tensor(bearing_step_rad, **f32).reshape(-1, 1)
    b0 = torch.as_tensor(bearing0_rad, **f32).reshape(-1, 1)
    row = regions.weighted_centroid[..., 0]
    col = regions.weighted_centroid[..., 1]
    rng = equations.bin_range_m(col, dr)
    brg = b0 + row * st
    sized = regions.valid & (regions.area >= min_region_px)
    ri, rj = rng[:, :, None], rng[:, None, :]
    k = torch.round(rj / torch.where(ri > 0, ri, torch.ones_like(ri)))
    echo_pair = (sized[:, :, None] & regions.valid[:, None, :] & (k >= 2)
                 & ((rj - k * ri).abs() <= echo_range_tol_m)
                 & ((brg[:, None, :] - brg[:, :, None]).abs() <= echo_bearing_tol_rad))
    ok = sized & ~(echo_pair.any(dim=1) | (regions.echo_ratio >= echo_source_fraction))
    x, y = rng * torch.cos(brg), rng * torch.sin(brg)
    inf = torch.tensor(float("inf"), **f32)
    if gate_range_m is None:
        any_gate = torch.zeros(rng.shape[0], dtype=torch.bool, device=dev)
        dist = torch.full_like(rng, float("inf"))
    else:
        gr = torch.as_tensor(gate_range_m, **f32)
        gb = torch.as_tensor(gate_bearing_rad, **f32)
        gv = torch.as_tensor(gate_valid, dtype=torch.bool, device=dev)
        gx, gy = gr * torch.cos(gb), gr * torch.sin(gb)
        d = torch.hypot(x[:, :, None] - gx[:, None, :], y[:, :, None] - gy[:, None, :])
        rad = torch.as_tensor(gate_radius_m, **f32).expand(gv.shape)
        inside = (gv[:, None, :] & (d <= rad[:, None, :])).any(dim=2)
        dist = torch.where(gv[:, None, :], d, inf).amin(dim=2)
        any_gate = gv.any(dim=1)
    if gate_range_m is None:
        inside = torch.ones_like(ok)
    in_gate = torch.where(any_gate[:, None], inside, torch.ones_like(ok))
    ok = ok & in_gate
    # The gate filters; of what is left the largest (then strongest) region wins.
    score = regions.area.to(torch.float32) + 1e-3 * regions.strength
    score = torch.where(ok, score, -inf)
    best = torch.argmax(score, dim=1)
    found = ok.any(dim=1)

    def at(a):
        return torch.gather(a, 1, best[:, None])[:, 0]

    var = regions.variance
    r_var = at(var[..., 1]) * dr[:, 0] ** 2 + dr[:, 0] ** 2 / 12.0
    b_var = at(var[..., 0]) * st[:, 0] ** 2 + st[:, 0] ** 2 / 12.0
    nan = torch.tensor(float("nan"), **f32)
    return Target(
        range_m=torch.where(found, at(rng), nan),
        bearing_rad=torch.where(found, at(brg), nan),
        range_var_m2=torch.where(found, r_var, nan),
        bearing_var_rad2=torch.where(found, b_var, nan),
        row=torch.where(found, at(row), nan),
        strength=torch.where(found, at(regions.peak), torch.zeros_like(nan)),
        area=torch.where(found, at(regions.area), torch.zeros_like(best, dtype=torch.int32)),
        region=torch.where(found, best, torch.full_like(best, -1)).to(torch.int32),
        valid=found,
    )


@torch.no_grad()
def process_scans(polar: torch.Tensor, valid: torch.Tensor, bin_spacing_m, bearing0_rad, bearing_step_rad,
                  config: SonarProcessingConfig | None = None, *, gate_range_m=None,
                  gate_bearing_rad=None, gate_valid=None) -> ProcessedScans:
    """The whole §4.3.2 chain on a batch of scans (B, 1, H, W); see fishtrack_jax.sonar.process_scans."""
    config = config or SonarProcessingConfig()
    polar = torch.as_tensor(polar, dtype=torch.float32)
    _check_batch(polar, "process_scans")
    valid = torch.as_tensor(valid, dtype=torch.bool, device=polar.device)
    if valid.shape != polar.shape:
        raise ValueError(f"process_scans: valid {tuple(valid.shape)} does not match polar {tuple(polar.shape)}")
    B = polar.shape[0]
    dr, b0, st = (torch.as_tensor(v, dtype=torch.float32, device=polar.device).reshape(-1)
                  for v in (bin_spacing_m, bearing0_rad, bearing_step_rad))
    for v in (dr, b0, st):
        if v.shape != (B,):
            raise ValueError(f"process_scans: per-scan grid arrays must have shape ({B},), got {tuple(v.shape)}")
    gates = (gate_range_m, gate_bearing_rad, gate_valid)
    n_given = sum(a is not None for a in gates)
    if n_given not in (0, 3):
        raise ValueError("process_scans: gate_range_m, gate_bearing_rad and gate_valid must be given together")
    if n_given:
        shapes = [tuple(torch.as_tensor(a).shape) for a in gates]
        if len(shapes[0]) != 2 or shapes[0][0] != B or shapes[1] != shapes[0] or shapes[2] != shapes[0]:
            raise ValueError(f"process_scans: gates must all be shaped ({B}, G), got {shapes}")
    zero = torch.zeros_like(polar)
    x = torch.where(valid, polar, zero)
    x = special_threshold(x, dr, far_cut_m=config.effective_far_cut_m(), near_cut_m=config.near_cut_m,
                          intensity_floor=config.intensity_floor)
    if config.median == "modified":
        x = modified_median3x3(x)
    elif config.median == "standard":
        x = median3x3(x)
    x = torch.where(valid, x, zero)
    opened = open_disk(x, config.opening_radius_px, binary=config.opening == "binary")
    if config.opening == "binary":
        opened = opened * x
    opened = torch.where(valid, opened, zero)
    regions = group_regions(opened, valid, fraction=config.region_fraction, max_regions=config.max_regions,
                            max_iters=config.label_max_iters, weights=x, labelling=config.labelling)
    target = identify_target(regions, dr, b0, st, gate_range_m, gate_bearing_rad, gate_valid,
                             gate_radius_m=config.gate_radius_m, echo_bearing_tol_rad=config.echo_bearing_tol_rad,
                             echo_range_tol_m=config.echo_range_tol_m,
                             echo_source_fraction=config.echo_source_fraction, min_region_px=config.min_region_px)
    return ProcessedScans(target, regions, x, opened)
