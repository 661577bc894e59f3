"""Generic segmentation ops on batches of images (B, H, W): 3×3 median and the modified median
(thesis eq. 4.4), grey or binary opening with a disk (eq. 4.5–4.7), 8-connected component
labelling and the statistics of labelled regions.

Nothing here knows about sonar: the thesis's §4.3.2 chain that composes these ops (special
thresholding, region grouping with its echo test, target identification,
``process_scans``) lives in :mod:`fishtrack_jax.sonar`.
Border conventions are OpenCV's and scipy's (see that module). Twin: :mod:`fishtrack_torch.regions`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from fishtrack.core.plans import disk_footprint

#: Compare-exchange pairs of the median-of-9 network; after them element 4 is the median.
_MED9_NETWORK = ((1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8),
                 (0, 3), (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2))

#: Foreground pixels per scan that region statistics (all but the area) are summed over.
_FG_CAPACITY = 8192

#: Label value of background pixels during propagation (larger than any pixel index + 1).
_BIG = np.iinfo(np.int32).max


def _check_batch(x: jax.Array, name: str) -> None:
    if x.ndim != 3:
        raise ValueError(f"{name}: expected a batch of polar scans (B, N_bearing, N_bin), got shape {x.shape}")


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


def _host_label(mask: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """scipy.ndimage.label per scan (a scan-line / union-find labelling), on the host.

    Called back from jit-compiled code, which may hand it a JAX array: ``ArrayLike``."""
    labels, counts = _label_batch(np.asarray(mask, bool))
    return labels, counts.astype(np.int32)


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


def _label_batch(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy.ndimage.label of each scan, numbered per scan, and each scan's count.

    Each scan is labelled inside the bounding box of its foreground only (after the
    thresholds a few hundred pixels of ~63,000): a translation keeps the raster order of the
    components' first pixels, so the numbering is scipy's on the whole scan."""
    from scipy import ndimage

    s8 = np.ones((3, 3), bool)
    labels = np.zeros(m.shape, np.int32)
    counts = np.zeros(m.shape[0], np.int64)
    rows_any, cols_any = m.any(axis=2), m.any(axis=1)
    for b in range(m.shape[0]):  # one C call per scan, on its foreground's box
        r = np.flatnonzero(rows_any[b])
        if r.size == 0:
            continue
        c = np.flatnonzero(cols_any[b])
        box = (slice(r[0], r[-1] + 1), slice(c[0], c[-1] + 1))
        counts[b] = ndimage.label(m[b][box], structure=s8, output=labels[b][box])
    return labels, counts


def _host_regions(mask: ArrayLike, support: ArrayLike, img: ArrayLike, w: ArrayLike, K: int):
    """The CPU path of :func:`group_regions`: scipy's labelling per scan, then the statistics of
    the whole batch at once over the foreground pixels only (``np.bincount`` sums; minima and
    maxima by ``reduceat`` over the pixels sorted by region, raster order kept) — the same
    numbers as the fixed-shape path, which scatters over B·H·W segments. Returns labels
    (B, H, W), area, top (component index) and the 12 statistics of the K largest regions,
    each (B, K)."""
    mask, support = np.asarray(mask, bool), np.asarray(support, bool)
    img, w = np.asarray(img, np.float32), np.asarray(w, np.float32)
    B, H, W = mask.shape
    HW = H * W
    area = np.zeros((B, K), np.float32)
    top = np.zeros((B, K), np.int32)
    st = np.zeros((12, B, K), np.float32)
    labels, counts = _label_batch(mask)
    n_all = int(counts.sum())
    if n_all == 0:
        return (labels, area, top) + tuple(st)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])  # global number of each scan's label 1, less 1
    flat = labels.reshape(-1)
    fg = np.flatnonzero(mask.reshape(-1))  # raster order, scan by scan (labels > 0 exactly there)
    scan_of = fg // HW
    g = flat[fg].astype(np.int64) - 1 + first[scan_of]  # global component, 0-based
    a = np.bincount(g, minlength=n_all)
    comp_scan = np.repeat(np.arange(B), counts)
    comp_local = np.arange(n_all) - first[comp_scan]
    # Per scan, the K largest (ties: the lower component number first).
    order = np.lexsort((comp_local, -a, comp_scan))
    rank = np.arange(n_all) - first[comp_scan[order]]
    keep = order[rank < K]
    kr = rank[rank < K]
    slot = np.full(n_all, -1, np.int64)
    slot[keep] = comp_scan[keep] * K + kr
    area.reshape(-1)[slot[keep]] = a[keep]
    top.reshape(-1)[slot[keep]] = comp_local[keep]
    sl = slot[g]
    sel = sl >= 0
    sl, px = sl[sel], fg[sel]
    n_slots = B * K
    loc = px % HW
    rows, cols = (loc // W).astype(np.float64), (loc % W).astype(np.float64)
    cnt = np.bincount(sl, minlength=n_slots).astype(np.float64)
    safe = np.where(cnt > 0, cnt, 1.0)
    mr = np.bincount(sl, rows, n_slots) / safe
    mc = np.bincount(sl, cols, n_slots) / safe
    vr = np.bincount(sl, (rows - mr[sl]) ** 2, n_slots) / safe
    vc = np.bincount(sl, (cols - mc[sl]) ** 2, n_slots) / safe
    wv = w.reshape(-1)[px].astype(np.float64)
    sw = np.bincount(sl, wv, n_slots)
    safe_w = np.where(sw > 0, sw, 1.0)
    wr = np.where(sw > 0, np.bincount(sl, wv * rows, n_slots) / safe_w, mr)
    wc = np.where(sw > 0, np.bincount(sl, wv * cols, n_slots) / safe_w, mc)
    # Minima and maxima: pixels grouped by slot (a stable sort keeps raster order inside each).
    by = np.argsort(sl, kind="stable")
    s_sorted = sl[by]
    starts = np.flatnonzero(np.r_[True, s_sorted[1:] != s_sorted[:-1]])
    used = s_sorted[starts]
    ends = np.r_[starts[1:], s_sorted.size] - 1

    def red(ufunc, v):
        out = np.zeros(n_slots, np.float64)
        out[used] = ufunc.reduceat(v[by], starts)
        return out

    peak = red(np.maximum, img.reshape(-1)[px].astype(np.float64))
    cmin, cmax = red(np.minimum, cols), red(np.maximum, cols)
    rmin = np.zeros(n_slots)
    rmax = np.zeros(n_slots)
    root = np.zeros(n_slots, np.int64)
    rmin[used], rmax[used] = rows[by[starts]], rows[by[ends]]  # raster order: first and last rows
    root[used] = px[by[starts]]  # global flat index of the region's first pixel
    # Weighted centroid over the region's support (see the fixed-shape path).
    slab, scount = _label_batch(support)
    if scount.sum():
        sfirst = np.concatenate([[0], np.cumsum(scount)[:-1]])
        sflat = slab.reshape(-1)
        sfg = np.flatnonzero(support.reshape(-1))
        sg = sflat[sfg].astype(np.int64) - 1 + sfirst[sfg // HW]
        n_s = int(scount.sum())
        sloc = sfg % HW
        swv = w.reshape(-1)[sfg].astype(np.float64)
        tw = np.bincount(sg, swv, n_s)
        twr = np.bincount(sg, swv * (sloc // W), n_s)
        twc = np.bincount(sg, swv * (sloc % W), n_s)
        sk_local = np.zeros(n_slots, np.int64)
        sk_local[used] = sflat[root[used]]
        ok = sk_local > 0
        sk = np.where(ok, sk_local - 1 + sfirst[np.arange(n_slots) // K], 0)
        s_ok = ok & (tw[sk] > 0)
        safe_s = np.where(s_ok, tw[sk], 1.0)
        wr = np.where(s_ok, twr[sk] / safe_s, wr)
        wc = np.where(s_ok, twc[sk] / safe_s, wc)
    filled = np.zeros(n_slots, bool)
    filled[used] = True
    stats = np.stack([mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax])
    st = np.where(filled[None, :], stats, 0.0).astype(np.float32).reshape(12, B, K)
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
