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
# The CPU path's labelling and region statistics: numpy + scipy, shared with the torch twin.
from fishtrack.core.host_regions import host_regions as _host_regions, label_batch as _label_batch

#: Foreground pixels per scan that region statistics (all but the area) are summed over.
_FG_CAPACITY = 8192

#: Label value of background pixels during propagation (larger than any pixel index + 1).
_BIG = np.iinfo(np.int32).max


def _check_batch(x: jax.Array, name: str) -> None:
    if x.ndim != 3:
        raise ValueError(f"{name}: expected a batch of polar scans (B, N_bearing, N_bin), got shape {x.shape}")


def _med3(a: jax.Array, b: jax.Array, c: jax.Array) -> jax.Array:
    return jnp.maximum(jnp.minimum(a, b), jnp.minimum(jnp.maximum(a, b), c))


@jax.jit
def median3x3(x: Float[Array, "B H W"]) -> Float[Array, "B H W"]:
    """3×3 median filter (eq. 4.4) with a replicated border, like ``cv2.medianBlur(x, 3)``.

    Each column's three values are sorted once (3 compare-exchanges, shared by the three
    windows that hold the column); the median of the 9 is then med3(max of the lows, med3 of
    the middles, min of the highs) — exact (it only moves values), 17 min/max in all where a
    median-of-9 network takes 38 (Paeth's opt_med9) and a sort far more.

    Args:
        x: (B, H, W) float32.
    Returns:
        (B, H, W) float32.
    """
    _check_batch(x, "median3x3")
    H, W = x.shape[1:]
    p = jnp.pad(x, ((0, 0), (1, 1), (1, 1)), mode="edge")
    a, b, c = p[:, 0:H], p[:, 1:H + 1], p[:, 2:H + 2]
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    mid, hi = jnp.minimum(hi, c), jnp.maximum(hi, c)
    lo, mid = jnp.minimum(lo, mid), jnp.maximum(lo, mid)

    def col(t: jax.Array, d: int) -> jax.Array:
        return t[:, :, d:d + W]

    lows = jnp.maximum(jnp.maximum(col(lo, 0), col(lo, 1)), col(lo, 2))
    highs = jnp.minimum(jnp.minimum(col(hi, 0), col(hi, 1)), col(hi, 2))
    return _med3(lows, _med3(col(mid, 0), col(mid, 1), col(mid, 2)), highs)


@jax.jit
def modified_median3x3(x: Float[Array, "B H W"]) -> Float[Array, "B H W"]:
    """Modified median (§4.3.2): fills valleys, keeps peaks: ``max(x, median3x3(x))``.

    A pixel below its neighbourhood's median (a valley: a dropout or speckle minimum) is
    raised to the median; a pixel at or above it (a peak, possibly the target) is left as it
    is, so the filter never lowers a pixel.
    """
    return jnp.maximum(x, median3x3(x))


def _disk_reduce(x: jax.Array, radius: int, pad_value: float, op) -> jax.Array:
    """min / max (``op``: jnp.minimum / jnp.maximum) of x over a disk, as rows of 1-D windows:
    for each row offset dy the disk holds the columns |dx| <= w(dy). The windows of half-width
    1, 2, …, r are built from one another (half-width w is ``op`` of the window of w − 1
    shifted one column left and right), then one shifted slice per row offset: 3r elementwise
    ops on shifted slices, which XLA fuses, where ``reduce_window`` per width is ~30 % slower
    on a CPU (the disk of r = 3: 9 ops instead of 3 windows and 7 slices)."""
    fp = disk_footprint(radius)
    r = radius
    H, W = x.shape[1:]
    half = [int(np.count_nonzero(fp[dy + r]) // 2) for dy in range(-r, r + 1)]
    wmax = max(half)
    p = jnp.pad(x, ((0, 0), (r, r), (wmax, wmax)), constant_values=pad_value)
    edge = ((0, 0), (0, 0))
    windows = [p]
    for w in range(1, wmax + 1):
        prev = windows[-1]
        left = jnp.pad(prev[:, :, :-1], edge + ((1, 0),), constant_values=pad_value)
        right = jnp.pad(prev[:, :, 1:], edge + ((0, 1),), constant_values=pad_value)
        cur = op(left, right)
        # Half-width 1 also needs the centre column; from 2 on the two shifts overlap.
        windows.append(op(cur, prev) if w == 1 else cur)
    out = None
    for dy in range(-r, r + 1):
        s = windows[half[dy + r]][:, r + dy:r + dy + H, wmax:wmax + W]
        out = s if out is None else op(out, s)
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
    eroded = _disk_reduce(v, radius, jnp.inf, jnp.minimum)
    return _disk_reduce(eroded, radius, -jnp.inf, jnp.maximum)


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
