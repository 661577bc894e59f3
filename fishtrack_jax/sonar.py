"""Sonar scan processing in JAX, batched over scans (thesis §4.3.2, eq. 4.3–4.7, 5.6–5.7).

Stage 1 of the sonar path: polar scan images (B, N_bearing, N_bin), float32 in [0, 1] (rows =
bearings, columns = range bins), go through special thresholding (eq. 4.3), a 3×3 median or the
modified median that fills valleys and keeps peaks (eq. 4.4), a grey opening with a disk of
radius 3 (eq. 4.5–4.7), region grouping at 80 % of each scan's maximum with connected-component
labelling, and target identification (gate, multiple-echo rejection, minimum size). Everything is
fixed-shape and jit-compiled (every public op is ``jax.jit``-wrapped, shape settings static); regions come padded to a capacity with a ``valid`` mask.

Border conventions, matched to OpenCV so that the tests can compare:

* median: replicated border (``cv2.medianBlur``, ``scipy.ndimage.median_filter(mode="nearest")``);
* erosion / dilation: pixels outside the image are ignored (eq. 4.5–4.6 take the min / max over
  ``(x+m, y+n) ∈ D_f``; OpenCV's default border value does the same);
* labels: 8-connectivity, numbered 1, 2, … in raster order of each component's first pixel,
  exactly as ``scipy.ndimage.label(mask, structure=np.ones((3, 3)))``.

The twin is :mod:`fishtrack_torch.sonar` (tensors (B, 1, N_bearing, N_bin)).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from fishtrack.core import equations
from fishtrack.core.config.sonar import SonarProcessingConfig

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

#: Orders of multiple echoes looked for behind a region (§4.3.1: equispaced along a bearing).
_ECHO_ORDERS = (2, 3)
#: Half-size (pixels) of the window searched for the echo's source and at the region itself.
_ECHO_WINDOW = 3
#: Foreground pixels per scan that region statistics (all but the area) are summed over.
_FG_CAPACITY = 8192
#: Label value of background pixels during propagation (larger than any pixel index + 1).
_BIG = np.iinfo(np.int32).max


class Regions(NamedTuple):
    """Connected regions per scan, padded to a capacity K (the K largest by area).

    Rows are bearings, columns are bins (pixel units of the polar image).

    Attributes:
        labels: (B, H, W) int32; 0 background, 1… component number in raster order
            (scipy.ndimage.label's numbering), covering every component, kept or not.
        label: (B, K) int32; the component number of each kept region (0 where invalid).
        area: (B, K) int32 pixel count.
        centroid: (B, K, 2) float32 (row, col) mean of the region's pixels (its "centroid of
            object area", §5.2).
        weighted_centroid: (B, K, 2) float32 (row, col) mean weighted by the weight image
            (the filtered scan before opening) over the region's support: the connected
            pixels of the weight image (> 0) that contain the region (the whole echo).
            Sub-bin accurate; the target's range and bearing come from it.
        variance: (B, K, 2) float32 (row, col) second central moment of the pixels (extent).
        peak: (B, K) float32 maximum of the grouped image inside the region.
        strength: (B, K) float32 sum of the weight image inside the region.
        bbox: (B, K, 4) int32 (row_min, col_min, row_max, col_max), inclusive.
        echo_ratio: (B, K) float32; the strongest weight-image return at 1/2 or 1/3 of the
            region's range on its bearing (a 7×7 window), relative to the return at the region
            itself: near 1 when the region is a multiple echo of something nearer.
        valid: (B, K) bool.
    """

    labels: Int[Array, "B H W"]
    label: Int[Array, "B K"]
    area: Int[Array, "B K"]
    centroid: Float[Array, "B K 2"]
    weighted_centroid: Float[Array, "B K 2"]
    variance: Float[Array, "B K 2"]
    peak: Float[Array, "B K"]
    strength: Float[Array, "B K"]
    bbox: Int[Array, "B K 4"]
    echo_ratio: Float[Array, "B K"]
    valid: Bool[Array, "B K"]


class Target(NamedTuple):
    """The identified target per scan (eq. 5.6–5.7), in the sonar's frame.

    Attributes:
        range_m: (B,) range of the region's weighted centroid (bin centre convention).
        bearing_rad: (B,) bearing of the weighted centroid (0 ahead, + starboard).
        range_var_m2: (B,) variance: region extent along range plus bin quantisation Δ²/12.
        bearing_var_rad2: (B,) variance: region extent across bearings plus step²/12.
        row: (B,) fractional row (bearing index) of the weighted centroid, for timing.
        strength: (B,) peak intensity in [0, 1] of the region.
        area: (B,) region size in pixels.
        region: (B,) index into the Regions capacity axis (-1 when invalid).
        valid: (B,) bool; False when no region passed identification.
    """

    range_m: Float[Array, " B"]
    bearing_rad: Float[Array, " B"]
    range_var_m2: Float[Array, " B"]
    bearing_var_rad2: Float[Array, " B"]
    row: Float[Array, " B"]
    strength: Float[Array, " B"]
    area: Int[Array, " B"]
    region: Int[Array, " B"]
    valid: Bool[Array, " B"]


class ProcessedScans(NamedTuple):
    """Everything :func:`process_scans` produced: the target, the regions, the images."""

    target: Target
    regions: Regions
    filtered: Float[Array, "B H W"]
    opened: Float[Array, "B H W"]


def disk_footprint(radius: int) -> np.ndarray:
    """Disk structuring element {(m, n): m² + n² <= r²}, bool (2r+1, 2r+1) (skimage ``disk``)."""
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return (x * x + y * y) <= radius * radius


def _check_batch(x: jax.Array, name: str) -> None:
    if x.ndim != 3:
        raise ValueError(f"{name}: expected a batch of polar scans (B, N_bearing, N_bin), got shape {x.shape}")


@jax.jit
def special_threshold(polar: Float[ArrayLike, "B H W"], bin_spacing_m: Float[ArrayLike, " B"], *,
                      far_cut_m: float | Float[Array, ""] = SonarProcessingConfig.far_cut_m,
                      near_cut_m: float | Float[Array, ""] = SonarProcessingConfig.near_cut_m,
                      intensity_floor: float | Float[Array, ""] = SonarProcessingConfig.intensity_floor
                      ) -> Float[Array, "B H W"]:
    """Special thresholding (eq. 4.3): zero bins beyond T1, nearer than T2 or weaker than T3.

    Args:
        polar: (B, H, W) float32 in [0, 1]; column j lies at range (j + 0.5) · spacing.
        bin_spacing_m: (B,) range step of each scan's columns (metres).
        far_cut_m: T1, metres. near_cut_m: T2, metres. intensity_floor: T3 in [0, 1].

    Returns:
        (B, H, W) float32, the kept bins unchanged and the rest 0.
    """
    _check_batch(polar, "special_threshold")
    W = polar.shape[2]
    rng = equations.bin_range_m(jnp.arange(W, dtype=jnp.float32)[None, :], jnp.asarray(bin_spacing_m, jnp.float32)[:, None])
    keep_r = (rng <= far_cut_m) & (rng >= near_cut_m)
    keep = keep_r[:, None, :] & (polar >= intensity_floor)
    return jnp.where(keep, polar, 0.0).astype(polar.dtype)


#: Compare-exchange pairs of the median-of-9 network; after them element 4 is the median.
_MED9_NETWORK = ((1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8),
                 (0, 3), (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2))


def _neighbours3x3(x: jax.Array) -> jax.Array:
    """The 9 replicate-padded 3×3 neighbours of each pixel, stacked on axis 0."""
    H, W = x.shape[1:]
    p = jnp.pad(x, ((0, 0), (1, 1), (1, 1)), mode="edge")
    return jnp.stack([p[:, dy:dy + H, dx:dx + W] for dy in range(3) for dx in range(3)])


@jax.jit
def median3x3(x: Float[Array, "B H W"]) -> Float[Array, "B H W"]:
    """3×3 median filter (eq. 4.4) with a replicated border, like ``cv2.medianBlur(x, 3)``.

    Args:
        x: (B, H, W) float32.
    Returns:
        (B, H, W) float32.
    """
    _check_batch(x, "median3x3")
    n = _neighbours3x3(x)
    p = [n[i] for i in range(9)]
    # Median-of-9 selection network (19 compare-exchanges; Paeth / Devillard's opt_med9):
    # far faster than a sort on CPU and exact (it only moves values).
    for a, b in _MED9_NETWORK:
        p[a], p[b] = jnp.minimum(p[a], p[b]), jnp.maximum(p[a], p[b])
    return p[4]


@jax.jit
def modified_median3x3(x: Float[Array, "B H W"]) -> Float[Array, "B H W"]:
    """Modified median (§4.3.2): fills valleys, keeps peaks: ``max(x, median3x3(x))``.

    A pixel below its neighbourhood's median (a valley: a dropout or speckle minimum) is
    raised to the median; a pixel at or above it (a peak, possibly the target) is left as it
    is, so the filter never lowers a pixel.
    """
    return jnp.maximum(x, median3x3(x))


def _disk_reduce(x: jax.Array, radius: int, pad_value: float, reducer, init) -> jax.Array:
    """min / max of x over a disk, as rows of a 1-D window: for each row offset dy the disk
    holds the columns |dx| <= w(dy), so one ``reduce_window`` per distinct half-width and one
    shifted slice per row offset (11 ops at r = 3 instead of 37 shifted copies)."""
    fp = disk_footprint(radius)
    r = radius
    H, W = x.shape[1:]
    p = jnp.pad(x, ((0, 0), (r, r), (r, r)), constant_values=pad_value)
    half = {dy: int(np.count_nonzero(fp[dy + r]) // 2) for dy in range(-r, r + 1)}
    rows = {}
    for w in sorted(set(half.values())):
        # Horizontal window of half-width w, centred: output column j covers p[:, :, j-w+r : j+w+r+1].
        win = jax.lax.reduce_window(p, init, reducer, (1, 1, 2 * w + 1), (1, 1, 1), "VALID")
        rows[w] = win[:, :, r - w:r - w + W]
    out = None
    for dy in range(-r, r + 1):
        s = rows[half[dy]][:, r + dy:r + dy + H, :]
        out = s if out is None else (jnp.minimum(out, s) if reducer is jax.lax.min else jnp.maximum(out, s))
    return out


@functools.partial(jax.jit, static_argnames=("radius", "binary"))
def open_disk(x: Float[Array, "B H W"], radius: int = 3, *, binary: bool = False) -> Float[Array, "B H W"]:
    """Opening with a disk of ``radius`` pixels (eq. 4.5–4.7): erosion, then dilation.

    Out-of-image pixels are ignored by both (eq. 4.5–4.6), as OpenCV's ``morphologyEx`` does
    by default and as ``scipy.ndimage.grey_opening(mode="nearest")`` does for this symmetric
    convex footprint.

    Args:
        x: (B, H, W) float32.
        radius: disk radius in pixels (static); 0 returns x.
        binary: open the binary image ``x > 0`` (returned as 0/1 float32) instead of the
            grey levels.
    """
    _check_batch(x, "open_disk")
    if radius == 0:
        return (x > 0).astype(x.dtype) if binary else x
    v = (x > 0).astype(x.dtype) if binary else x
    # The disk is symmetric, so dilation needs no reflection of the footprint.
    eroded = _disk_reduce(v, radius, jnp.inf, jax.lax.min, jnp.array(jnp.inf, v.dtype))
    return _disk_reduce(eroded, radius, -jnp.inf, jax.lax.max, jnp.array(-jnp.inf, v.dtype))


def _host_label(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy.ndimage.label per scan (a scan-line / union-find labelling), on the host."""
    from scipy import ndimage

    m = np.asarray(mask, bool)
    labels = np.zeros(m.shape, np.int32)
    counts = np.zeros(m.shape[0], np.int32)
    for b in range(m.shape[0]):  # one C call per scan
        labels[b], counts[b] = ndimage.label(m[b], structure=np.ones((3, 3), bool))
    return labels, counts


def _use_host(method: str) -> bool:
    if method not in ("auto", "host", "propagate"):
        raise ValueError(f"label_regions: method must be 'auto', 'host' or 'propagate', got {method!r}")
    return method == "host" or (method == "auto" and jax.default_backend() == "cpu")


@functools.partial(jax.jit, static_argnames=("max_iters", "method"))
def label_regions(mask: Bool[Array, "B H W"], max_iters: int = 0,
                  method: str = "auto") -> tuple[Int[Array, "B H W"], Int[Array, " B"]]:
    """8-connected component labels, numbered as ``scipy.ndimage.label`` numbers them.

    ``method``: "host" runs scipy.ndimage.label (scan-line labelling, linear in the pixels) on
    the host through ``jax.pure_callback``; "propagate" the fixed-shape propagation below,
    which suits an accelerator; "auto" (default) picks the host on a CPU backend. Both give
    the same labels.

    Label propagation: every foreground pixel starts with its own flat index; each sweep takes
    the minimum over its 3×3 neighbourhood (a min-pool restricted to the foreground) and then
    jumps pointers (a pixel takes the label of the pixel its label names), so a label's reach
    at least doubles per sweep. A bounded ``lax.while_loop`` stops when nothing changes or after
    ``max_iters`` sweeps (0: H·W, always enough). Roots (pixels that keep their own index) are
    the first pixel of their component in raster order, so numbering roots by a cumulative sum
    reproduces scipy's numbering.

    Args:
        mask: (B, H, W) bool foreground.
        max_iters: bound on sweeps (static).

    Returns:
        (labels (B, H, W) int32 with 0 for background, n_labels (B,) int32).
    """
    _check_batch(mask, "label_regions")
    B, H, W = mask.shape
    if _use_host(method):
        shapes = (jax.ShapeDtypeStruct((B, H, W), jnp.int32), jax.ShapeDtypeStruct((B,), jnp.int32))
        return jax.pure_callback(_host_label, shapes, mask)
    HW = H * W
    bound = HW if max_iters <= 0 else max_iters
    idx = jnp.broadcast_to(jnp.arange(HW, dtype=jnp.int32).reshape(1, H, W), (B, H, W))
    lab0 = jnp.where(mask, idx, _BIG)

    def sweep(lab):
        p = jnp.pad(lab, ((0, 0), (1, 1), (1, 1)), constant_values=_BIG)
        m = lab
        for dy in range(3):
            for dx in range(3):
                m = jnp.minimum(m, p[:, dy:dy + H, dx:dx + W])
        m = jnp.where(mask, m, _BIG)
        flat = m.reshape(B, HW)
        jumped = jnp.take_along_axis(flat, jnp.clip(flat, 0, HW - 1), axis=1)
        flat = jnp.where(flat < _BIG, jnp.minimum(flat, jumped), _BIG)
        return flat.reshape(B, H, W)

    def cond(c):
        _, changed, it = c
        return changed & (it < bound)

    def body(c):
        lab, _, it = c
        new = sweep(lab)
        return new, jnp.any(new != lab), it + 1

    lab, _, _ = jax.lax.while_loop(cond, body, (lab0, jnp.array(True), jnp.array(0, jnp.int32)))
    is_root = mask & (lab == idx)
    # associative_scan: XLA's CPU cumsum is ~5x slower on rows of 10⁴–10⁵ elements.
    number = jax.lax.associative_scan(jnp.add, is_root.reshape(B, HW).astype(jnp.int32), axis=1)
    flat = lab.reshape(B, HW)
    labels = jnp.where(flat < _BIG, jnp.take_along_axis(number, jnp.clip(flat, 0, HW - 1), axis=1), 0)
    return labels.reshape(B, H, W).astype(jnp.int32), number[:, -1]


def _host_regions(mask: np.ndarray, support: np.ndarray, img: np.ndarray, w: np.ndarray, K: int):
    """The CPU path of :func:`group_regions`: scipy's labelling and ``np.bincount`` statistics
    over the foreground pixels only, scan by scan on the host (the same numbers as the
    fixed-shape path, which scatters over B·H·W segments). Returns labels (B, H, W), area,
    top (component index) and the 12 statistics of the K largest regions, each (B, K)."""
    from scipy import ndimage

    mask, support = np.asarray(mask, bool), np.asarray(support, bool)
    img, w = np.asarray(img, np.float32), np.asarray(w, np.float32)
    B, H, W = mask.shape
    s8 = np.ones((3, 3), bool)
    labels = np.zeros((B, H, W), np.int32)
    area = np.zeros((B, K), np.float32)
    top = np.zeros((B, K), np.int32)
    st = np.zeros((12, B, K), np.float32)
    for b in range(B):  # one labelling and a few bincounts per scan
        lab, n = ndimage.label(mask[b], structure=s8)
        labels[b] = lab
        if n == 0:
            continue
        flat = lab.ravel()
        fg = np.flatnonzero(flat)
        lf = flat[fg]
        a = np.bincount(lf, minlength=n + 1)[1:]
        order = np.argsort(-a, kind="stable")[:K]  # ties: the lower component number first
        kk = order.size
        area[b, :kk], top[b, :kk] = a[order], order
        slot = np.full(n + 1, -1)
        slot[order + 1] = np.arange(kk)
        sl = slot[lf]
        sel = sl >= 0
        sl, px = sl[sel], fg[sel]
        rows, cols = (px // W).astype(np.float64), (px % W).astype(np.float64)
        cnt = np.bincount(sl, minlength=kk).astype(np.float64)
        mr = np.bincount(sl, rows, kk) / cnt
        mc = np.bincount(sl, cols, kk) / cnt
        vr = np.bincount(sl, (rows - mr[sl]) ** 2, kk) / cnt
        vc = np.bincount(sl, (cols - mc[sl]) ** 2, kk) / cnt
        wv = w[b].ravel()[px].astype(np.float64)
        sw = np.bincount(sl, wv, kk)
        safe = np.where(sw > 0, sw, 1.0)
        wr = np.where(sw > 0, np.bincount(sl, wv * rows, kk) / safe, mr)
        wc = np.where(sw > 0, np.bincount(sl, wv * cols, kk) / safe, mc)

        def red(op, v, init):
            out = np.full(kk, init, np.float64)
            op.at(out, sl, v)
            return out

        peak = red(np.maximum, img[b].ravel()[px], -np.inf)
        rmin, rmax = red(np.minimum, rows, np.inf), red(np.maximum, rows, -np.inf)
        cmin, cmax = red(np.minimum, cols, np.inf), red(np.maximum, cols, -np.inf)
        root = red(np.minimum, px.astype(np.float64), np.inf).astype(np.int64)
        # Weighted centroid over the region's support (see the fixed-shape path).
        slab, _ = ndimage.label(support[b], structure=s8)
        sflat = slab.ravel()
        sfg = np.flatnonzero(sflat)
        if sfg.size:
            sv = sflat[sfg]
            swv = w[b].ravel()[sfg].astype(np.float64)
            m = int(sv.max()) + 1
            tw = np.bincount(sv, swv, m)
            twr = np.bincount(sv, swv * (sfg // W), m)
            twc = np.bincount(sv, swv * (sfg % W), m)
            sk = sflat[root]
            s_ok = (sk > 0) & (tw[sk] > 0)
            safe_s = np.where(s_ok, tw[sk], 1.0)
            wr = np.where(s_ok, twr[sk] / safe_s, wr)
            wc = np.where(s_ok, twc[sk] / safe_s, wc)
        st[:, b, :kk] = np.stack([mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax])
    return (labels, area, top) + tuple(st)


def _device_regions(img, w, mask, K: int, max_iters: int, labelling: str):
    """The fixed-shape path of :func:`group_regions` (label propagation, segment sums)."""
    B, H, W = img.shape
    HW = H * W
    labels, _ = label_regions(mask, max_iters, labelling)

    # Areas of every component with one segment sum over every possible component number
    # (H·W per scan), so the K largest are kept whatever their numbering. The other statistics
    # are summed over the foreground pixels only, compacted to a fixed capacity
    # (_FG_CAPACITY per scan, raster order): after the 80 % threshold the foreground is a few
    # hundred pixels, and scattering those into B·K segments is far cheaper than a dozen
    # scatters over every pixel.
    lab_flat = labels.reshape(B, HW)
    seg_all = jnp.where(lab_flat > 0, lab_flat - 1 + (jnp.arange(B, dtype=jnp.int32) * HW)[:, None], B * HW)
    area_all = jax.ops.segment_sum(jnp.ones((B * HW,), jnp.float32), seg_all.reshape(-1),
                                   num_segments=B * HW + 1)[:-1].reshape(B, HW)
    a_k, top = jax.lax.top_k(area_all, K)  # ties: the lower component number first
    ok = a_k > 0
    sup_labels, _ = label_regions(w > 0, max_iters, labelling)
    sup_flat = jnp.concatenate([sup_labels.reshape(B, HW), jnp.zeros((B, 1), jnp.int32)], 1)

    def stats(cap):
        pix = jax.vmap(lambda m: jnp.nonzero(m, size=cap, fill_value=HW)[0])(lab_flat > 0)  # (B, cap)
        pad0 = jnp.zeros((B, 1), jnp.int32)
        lab_fg = jnp.take_along_axis(jnp.concatenate([lab_flat, pad0], 1), pix, axis=1)
        slot_table = jnp.full((B, HW + 1), -1, jnp.int32)
        slot_table = slot_table.at[jnp.arange(B)[:, None], jnp.where(ok, top + 1, 0)].set(
            jnp.where(ok, jnp.arange(K, dtype=jnp.int32)[None, :], -1))
        slot_table = slot_table.at[:, 0].set(-1)
        slot = jnp.take_along_axis(slot_table, lab_fg, axis=1)
        seg = jnp.where(slot >= 0, slot + (jnp.arange(B, dtype=jnp.int32) * K)[:, None], B * K).reshape(-1)
        n_seg = B * K + 1
        rows = (pix // W).astype(jnp.float32).reshape(-1)
        cols = (pix % W).astype(jnp.float32).reshape(-1)
        wf = jnp.take_along_axis(jnp.concatenate([w.reshape(B, HW), pad0.astype(w.dtype)], 1), pix, axis=1)
        vf = jnp.take_along_axis(jnp.concatenate([img.reshape(B, HW), pad0.astype(img.dtype)], 1), pix, axis=1)
        wf = wf.reshape(-1).astype(jnp.float32)
        vf = vf.reshape(-1).astype(jnp.float32)

        def ssum(v):
            return jax.ops.segment_sum(v, seg, num_segments=n_seg)[:-1].reshape(B, K)

        def sred(op, v):
            return op(v, seg, num_segments=n_seg)[:-1].reshape(B, K)

        n_k = ssum(jnp.ones_like(rows))  # = a_k unless the capacity bound bit
        safe_n = jnp.where(n_k > 0, n_k, 1.0)
        mr, mc = ssum(rows) / safe_n, ssum(cols) / safe_n
        # Second moments about the mean (E[x²] − E[x]² in float32 loses digits at columns ~200).
        mean_r = jnp.concatenate([mr.reshape(-1), jnp.zeros(1)])[seg]
        mean_c = jnp.concatenate([mc.reshape(-1), jnp.zeros(1)])[seg]
        vr, vc = ssum((rows - mean_r) ** 2) / safe_n, ssum((cols - mean_c) ** 2) / safe_n
        sw = ssum(wf)
        w_ok = sw > 0
        safe_w = jnp.where(w_ok, sw, 1.0)
        wr = jnp.where(w_ok, ssum(wf * rows) / safe_w, mr)
        wc = jnp.where(w_ok, ssum(wf * cols) / safe_w, mc)
        # The weighted centroid over the region's *support*: the connected pixels of the weight
        # image (> 0) that hold the region, i.e. the whole echo rather than its top 20 % after the
        # opening, which on a long fish is often a patch off its centre (§4.3.2: range and bearing
        # come "from the scanline through the centre of this area").
        root = sred(jax.ops.segment_min, pix.reshape(-1).astype(jnp.float32)).astype(jnp.int32)
        sup_k = jnp.take_along_axis(sup_flat, jnp.clip(root, 0, HW), axis=1)  # (B, K), 0 = none
        spix = jax.vmap(lambda m: jnp.nonzero(m, size=cap, fill_value=HW)[0])(sup_flat[:, :HW] > 0)
        slab = jnp.take_along_axis(sup_flat, spix, axis=1)
        sseg = jnp.where(slab > 0, slab - 1 + (jnp.arange(B, dtype=jnp.int32) * HW)[:, None], B * HW).reshape(-1)
        sw_f = jnp.take_along_axis(jnp.concatenate([w.reshape(B, HW), pad0.astype(w.dtype)], 1), spix, axis=1)
        sw_f = sw_f.reshape(-1).astype(jnp.float32)
        s_rows = (spix // W).astype(jnp.float32).reshape(-1)
        s_cols = (spix % W).astype(jnp.float32).reshape(-1)

        def sup_sum(v):
            tot = jax.ops.segment_sum(v, sseg, num_segments=B * HW + 1)[:-1].reshape(B, HW)
            return jnp.take_along_axis(tot, jnp.clip(sup_k - 1, 0, HW - 1), axis=1)

        s_w = sup_sum(sw_f)
        s_ok = (sup_k > 0) & (s_w > 0)
        safe_sw = jnp.where(s_ok, s_w, 1.0)
        wr = jnp.where(s_ok, sup_sum(sw_f * s_rows) / safe_sw, wr)
        wc = jnp.where(s_ok, sup_sum(sw_f * s_cols) / safe_sw, wc)
        peak = sred(jax.ops.segment_max, vf)
        rmin, rmax = sred(jax.ops.segment_min, rows), sred(jax.ops.segment_max, rows)
        cmin, cmax = sred(jax.ops.segment_min, cols), sred(jax.ops.segment_max, cols)
        return mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax

    # Compact to _FG_CAPACITY pixels per scan; when a scan holds more foreground (or
    # support) pixels than that, take the exact full-size path instead (lax.cond runs one).
    n_fg = jnp.maximum(jnp.max(jnp.sum(lab_flat > 0, axis=1)), jnp.max(jnp.sum(sup_flat > 0, axis=1)))
    small = min(HW, _FG_CAPACITY)
    if small < HW:
        res = jax.lax.cond(n_fg > small, lambda: stats(HW), lambda: stats(small))
    else:
        res = stats(HW)
    return labels, a_k, top, ok, res


@functools.partial(jax.jit, static_argnames=("max_regions", "max_iters", "labelling"))
def group_regions(image: Float[Array, "B H W"], valid: Bool[Array, "B H W"] | None = None, *,
                  fraction: float | Float[Array, ""] = SonarProcessingConfig.THESIS_REGION_FRACTION,
                  max_regions: int = SonarProcessingConfig.max_regions, max_iters: int = 0,
                  weights: Float[Array, "B H W"] | None = None, labelling: str = "auto") -> Regions:
    """Region grouping (§4.3.2): pixels ≥ ``fraction`` of the scan's maximum, 8-connected.

    Args:
        image: (B, H, W) float32 (the opened scan).
        valid: (B, H, W) bool, pixels that hold data (default all).
        fraction: threshold as a fraction of each scan's maximum (thesis: 0.8). A scan whose
            maximum is 0 has no regions.
        max_regions: capacity K (static); the K largest regions by area are kept.
        max_iters: label-propagation bound (see :func:`label_regions`).
        weights: (B, H, W) weights for the weighted centroid and strength (default: image).
        labelling: :func:`label_regions`' method (static).

    Returns:
        :class:`Regions` with arrays (B, K, …).
    """
    _check_batch(image, "group_regions")
    B, H, W = image.shape
    HW = H * W
    img = image if valid is None else jnp.where(valid, image, 0.0)
    w = img if weights is None else (weights if valid is None else jnp.where(valid, weights, 0.0))
    vmax = jnp.max(img, axis=(1, 2))
    mask = (img >= (fraction * vmax)[:, None, None]) & (img > 0)
    K = max_regions
    if _use_host(labelling):
        shapes = ((jax.ShapeDtypeStruct((B, H, W), jnp.int32), jax.ShapeDtypeStruct((B, K), jnp.float32),
                   jax.ShapeDtypeStruct((B, K), jnp.int32)) + (jax.ShapeDtypeStruct((B, K), jnp.float32),) * 12)
        labels, a_k, top, *res = jax.pure_callback(functools.partial(_host_regions, K=K), shapes,
                                                   mask, w > 0, img, w)
        ok = a_k > 0
        mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax = res
    else:
        labels, a_k, top, ok, res = _device_regions(img, w, mask, K, max_iters, labelling)
        mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax = res
    z = jnp.zeros_like(mr)
    bbox = jnp.stack([rmin, cmin, rmax, cmax], axis=-1)
    bbox = jnp.where(ok[..., None], bbox, 0.0).astype(jnp.int32)

    echo = _echo_ratio(w, wr, wc)
    return Regions(
        labels=labels,
        label=jnp.where(ok, top + 1, 0).astype(jnp.int32),
        area=jnp.where(ok, a_k, 0).astype(jnp.int32),
        centroid=jnp.where(ok[..., None], jnp.stack([mr, mc], -1), 0.0),
        weighted_centroid=jnp.where(ok[..., None], jnp.stack([wr, wc], -1), 0.0),
        variance=jnp.where(ok[..., None], jnp.stack([vr, vc], -1), 0.0),
        peak=jnp.where(ok, peak, z),
        strength=jnp.where(ok, sw, z),
        bbox=bbox,
        echo_ratio=jnp.where(ok, echo, 0.0),
        valid=ok,
    )


def _window_max(img: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """Max of img (B, H, W) over a (2w+1)² window around (row, col) (B, ...) (rounded, clipped)."""
    B, H, W = img.shape
    w = _ECHO_WINDOW
    d = jnp.arange(-w, w + 1, dtype=jnp.int32)
    n = 2 * w + 1
    rr = jnp.clip(jnp.round(row).astype(jnp.int32)[..., None, None] + d.reshape(1, 1, n, 1), 0, H - 1)
    cc = jnp.clip(jnp.round(col).astype(jnp.int32)[..., None, None] + d.reshape(1, 1, 1, n), 0, W - 1)
    flat = img.reshape(B, H * W)
    ix = (rr * W + cc).reshape(B, -1)
    vals = jnp.take_along_axis(flat, ix, axis=1).reshape(rr.shape[:-2] + (2 * w + 1, 2 * w + 1))
    return jnp.max(vals, axis=(-2, -1))


def _echo_ratio(img: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """Return at range/k (k in _ECHO_ORDERS) on the region's bearing over the return at it."""
    own = _window_max(img, row, col)
    src = jnp.max(jnp.stack([_window_max(img, row, (col + 0.5) / k - 0.5) for k in _ECHO_ORDERS]), axis=0)
    return jnp.where(own > 0, src / jnp.where(own > 0, own, 1.0), 0.0)


@functools.partial(jax.jit, static_argnames=("min_region_px",))
def identify_target(regions: Regions, bin_spacing_m: Float[Array, " B"],
                    bearing0_rad: Float[Array, " B"], bearing_step_rad: Float[Array, " B"],
                    gate_range_m: Float[Array, "B G"] | None = None,
                    gate_bearing_rad: Float[Array, "B G"] | None = None,
                    gate_valid: Bool[Array, "B G"] | None = None, *,
                    gate_radius_m: float | Float[Array, ""] = SonarProcessingConfig.gate_radius_m,
                    echo_bearing_tol_rad: float | Float[Array, ""] = SonarProcessingConfig.echo_bearing_tol_rad,
                    echo_range_tol_m: float | Float[Array, ""] = SonarProcessingConfig.echo_range_tol_m,
                    echo_source_fraction: float | Float[Array, ""] = SonarProcessingConfig.echo_source_fraction,
                    min_region_px: int = SonarProcessingConfig.min_region_px) -> Target:
    """Target identification (§4.3.2 "Object identification") and its range/bearing (eq. 5.6–5.7).

    1. Minimum size: regions smaller than ``min_region_px`` are abandoned.
    2. Multiple echoes: a region lying within ``echo_bearing_tol_rad`` of the bearing of a
       nearer region, at k = 2, 3, … times that region's range (within ``echo_range_tol_m``),
       is an echo of it and is discarded ("discarded behind the nearest target along
       equivalent space of scanline"). A region is also an echo when the filtered scan holds
       a return of at least ``echo_source_fraction`` of its own at 1/2 or 1/3 of its range on
       its bearing (``Regions.echo_ratio``): the source may be too weak after the opening to be
       a region itself while its echo is.
    3. Gate: when any gate is valid (the previous sonar position, the current video estimate),
       only regions within ``gate_radius_m`` (Cartesian distance) of a valid gate remain.
    4. Of the remaining regions the largest (then the strongest) wins.

    Range and bearing come from the region's weighted centroid: ρ = (col + 0.5) · Δ (eq. 5.6
    with the ADInterval spacing), φ = φ0 + row · step. Their variances add the region's extent
    (second moment) and the quantisation of a bin / a step (Δ²/12, step²/12).

    Args:
        regions: from :func:`group_regions`, (B, K).
        bin_spacing_m, bearing0_rad, bearing_step_rad: (B,) polar grid of each scan.
        gate_range_m, gate_bearing_rad, gate_valid: (B, G) gates, or None for no gating.
        gate_radius_m: a float or a (B, G) array (e.g. growing with the gate's age).

    Returns:
        :class:`Target`, (B,) arrays.
    """
    dr = jnp.asarray(bin_spacing_m, jnp.float32)[:, None]
    st = jnp.asarray(bearing_step_rad, jnp.float32)[:, None]
    b0 = jnp.asarray(bearing0_rad, jnp.float32)[:, None]
    row = regions.weighted_centroid[..., 0]
    col = regions.weighted_centroid[..., 1]
    rng = equations.bin_range_m(col, dr)
    brg = b0 + row * st
    sized = regions.valid & (regions.area >= min_region_px)

    # Multiple echoes: pair (i nearer, j farther).
    ri, rj = rng[:, :, None], rng[:, None, :]
    k = jnp.round(rj / jnp.where(ri > 0, ri, 1.0))
    echo_pair = (sized[:, :, None] & regions.valid[:, None, :] & (k >= 2)
                 & (jnp.abs(rj - k * ri) <= echo_range_tol_m)
                 & (jnp.abs(brg[:, None, :] - brg[:, :, None]) <= echo_bearing_tol_rad))
    is_echo = jnp.any(echo_pair, axis=1) | (regions.echo_ratio >= echo_source_fraction)
    ok = sized & ~is_echo

    x, y = rng * jnp.cos(brg), rng * jnp.sin(brg)
    if gate_range_m is None:
        any_gate = jnp.zeros(rng.shape[:1], bool)
        dist = jnp.full(rng.shape, jnp.inf)
    else:
        gv = jnp.asarray(gate_valid, bool)
        gx = gate_range_m * jnp.cos(gate_bearing_rad)
        gy = gate_range_m * jnp.sin(gate_bearing_rad)
        d = jnp.hypot(x[:, :, None] - gx[:, None, :], y[:, :, None] - gy[:, None, :])
        rad = jnp.broadcast_to(jnp.asarray(gate_radius_m, jnp.float32), gv.shape)
        inside = jnp.any(gv[:, None, :] & (d <= rad[:, None, :]), axis=2)
        dist = jnp.min(jnp.where(gv[:, None, :], d, jnp.inf), axis=2)
        any_gate = jnp.any(gv, axis=1)
    in_gate = jnp.where(any_gate[:, None], inside if gate_range_m is not None else True, True)
    ok = ok & in_gate
    # The gate filters ("we only consider those objects that fall into this region"); among
    # what is left the largest region wins (then the strongest).
    score = regions.area.astype(jnp.float32) + 1e-3 * regions.strength
    score = jnp.where(ok, score, -jnp.inf)
    best = jnp.argmax(score, axis=1)
    found = jnp.any(ok, axis=1)

    def at(a):
        return jnp.take_along_axis(a, best[:, None], axis=1)[:, 0]

    var = regions.variance
    r_var = at(var[..., 1]) * dr[:, 0] ** 2 + dr[:, 0] ** 2 / 12.0
    b_var = at(var[..., 0]) * st[:, 0] ** 2 + st[:, 0] ** 2 / 12.0
    nan = jnp.float32(jnp.nan)
    return Target(
        range_m=jnp.where(found, at(rng), nan),
        bearing_rad=jnp.where(found, at(brg), nan),
        range_var_m2=jnp.where(found, r_var, nan),
        bearing_var_rad2=jnp.where(found, b_var, nan),
        row=jnp.where(found, at(row), nan),
        strength=jnp.where(found, at(regions.peak), 0.0),
        area=jnp.where(found, at(regions.area), 0),
        region=jnp.where(found, best, -1).astype(jnp.int32),
        valid=found,
    )


#: Config fields that only enter arithmetic: passed traced, so changing them never recompiles.
_TRACED_FIELDS = ("far_cut_m", "near_cut_m", "intensity_floor", "region_fraction", "gate_radius_m",
                  "echo_bearing_tol_rad", "echo_range_tol_m", "echo_source_fraction")


#: Config fields the jitted chain depends on statically (modes, kernel size, capacities).
_STATIC_FIELDS = ("median", "opening", "opening_radius_px", "max_regions", "label_max_iters", "min_region_px",
                  "labelling")


def _static_config(config: SonarProcessingConfig) -> SonarProcessingConfig:
    """The jit cache key: the defaults with only the static fields taken from ``config``
    (thresholds are traced; gating ages and the polar grid never enter the jitted chain)."""
    return dataclasses.replace(SonarProcessingConfig(), **{f: getattr(config, f) for f in _STATIC_FIELDS})


def _process(polar, valid, bin_spacing_m, bearing0_rad, bearing_step_rad,
             gate_range_m, gate_bearing_rad, gate_valid, floats, config: SonarProcessingConfig):
    x = jnp.where(valid, polar, 0.0).astype(jnp.float32)
    x = special_threshold(x, bin_spacing_m, far_cut_m=floats["far_cut_m"],
                          near_cut_m=floats["near_cut_m"], intensity_floor=floats["intensity_floor"])
    if config.median == "modified":
        x = modified_median3x3(x)
    elif config.median == "standard":
        x = median3x3(x)
    x = jnp.where(valid, x, 0.0)
    opened = open_disk(x, config.opening_radius_px, binary=config.opening == "binary")
    if config.opening == "binary":
        # A binary opening keeps the shape; the grouping threshold acts on the filtered grey
        # levels inside it.
        opened = opened * x
    opened = jnp.where(valid, opened, 0.0)
    regions = group_regions(opened, valid, fraction=floats["region_fraction"],
                            max_regions=config.max_regions, max_iters=config.label_max_iters,
                            weights=x, labelling=config.labelling)
    target = identify_target(regions, bin_spacing_m, bearing0_rad, bearing_step_rad,
                             gate_range_m, gate_bearing_rad, gate_valid,
                             gate_radius_m=floats["gate_radius_m"],
                             echo_bearing_tol_rad=floats["echo_bearing_tol_rad"],
                             echo_range_tol_m=floats["echo_range_tol_m"],
                             echo_source_fraction=floats["echo_source_fraction"],
                             min_region_px=config.min_region_px)
    return ProcessedScans(target, regions, x, opened)


_process_jit = jax.jit(_process, static_argnames=("config",))


def process_scans(polar: Float[ArrayLike, "B H W"], valid: Bool[ArrayLike, "B H W"],
                  bin_spacing_m: Float[ArrayLike, " B"], bearing0_rad: Float[ArrayLike, " B"],
                  bearing_step_rad: Float[ArrayLike, " B"], config: SonarProcessingConfig | None = None,
                  *, gate_range_m: Float[ArrayLike, "B G"] | None = None,
                  gate_bearing_rad: Float[ArrayLike, "B G"] | None = None,
                  gate_valid: Bool[ArrayLike, "B G"] | None = None) -> ProcessedScans:
    """The whole §4.3.2 chain on a batch of scans, jit-compiled.

    The config's shape and mode fields are static; its thresholds are traced, so tuning them
    never recompiles.

    special threshold (eq. 4.3) → (modified) median (eq. 4.4) → opening, disk r = 3
    (eq. 4.5–4.7) → region grouping at 80 % of the maximum → target identification → range and
    bearing with variances (eq. 5.6–5.7).

    Args:
        polar: (B, H, W) float32 in [0, 1] (``fishtrack.sonar.scans_to_batch``).
        valid: (B, H, W) bool.
        bin_spacing_m, bearing0_rad, bearing_step_rad: (B,) the polar grid of each scan.
        config: :class:`~fishtrack.core.config.SonarProcessingConfig` (default thesis settings).
        gate_range_m, gate_bearing_rad, gate_valid: optional (B, G) gates.

    Returns:
        :class:`ProcessedScans` (target (B,), regions (B, K), filtered and opened images).

    Raises:
        ValueError: when shapes do not match, or only some of the gate arrays are given.
    """
    config = config or SonarProcessingConfig()
    polar = jnp.asarray(polar, jnp.float32)
    _check_batch(polar, "process_scans")
    valid = jnp.asarray(valid, bool)
    if valid.shape != polar.shape:
        raise ValueError(f"process_scans: valid {valid.shape} does not match polar {polar.shape}")
    B = polar.shape[0]
    vecs = [jnp.asarray(v, jnp.float32).reshape(-1) for v in (bin_spacing_m, bearing0_rad, bearing_step_rad)]
    for v in vecs:
        if v.shape != (B,):
            raise ValueError(f"process_scans: per-scan grid arrays must have shape ({B},), got {v.shape}")
    n_given = sum(a is not None for a in (gate_range_m, gate_bearing_rad, gate_valid))
    if n_given not in (0, 3):
        raise ValueError("process_scans: gate_range_m, gate_bearing_rad and gate_valid must be given together")
    if gate_range_m is None:
        gate_range_m = jnp.zeros((B, 1), jnp.float32)
        gate_bearing_rad = jnp.zeros((B, 1), jnp.float32)
        gate_valid = jnp.zeros((B, 1), bool)
    g = [jnp.asarray(gate_range_m, jnp.float32), jnp.asarray(gate_bearing_rad, jnp.float32),
         jnp.asarray(gate_valid, bool)]
    if g[0].ndim != 2 or g[0].shape[0] != B or g[1].shape != g[0].shape or g[2].shape != g[0].shape:
        raise ValueError(f"process_scans: gates must all be shaped ({B}, G), got "
                         f"{[tuple(a.shape) for a in g]}")
    floats = {f: jnp.float32(getattr(config, f)) for f in _TRACED_FIELDS if f != "far_cut_m"}
    floats["far_cut_m"] = jnp.float32(config.effective_far_cut_m())
    return _process_jit(polar, valid, *vecs, *g, floats, config=_static_config(config))
