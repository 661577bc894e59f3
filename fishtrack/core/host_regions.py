"""Region grouping on the host (numpy + scipy), the CPU path of both backends'
``group_regions`` (``labelling="host"``, or "auto" on a CPU): scipy's scan-line labelling
per scan, inside each scan's foreground box, then the statistics of the whole batch at once
(``np.bincount`` sums; ``reduceat`` minima and maxima over the pixels sorted by region).
The same labels, areas and boxes as the fixed-shape label propagation of the accelerator
path; centroids and variances are summed in float64 (to 1e-5 of the float32 device path).

Backend-neutral: imports numpy and scipy only, so both twins share one implementation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["label_batch", "host_regions"]


def label_batch(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def host_regions(mask: ArrayLike, support: ArrayLike, img: ArrayLike, w: ArrayLike, K: int):
    """The CPU path of ``group_regions`` (both backends): scipy's labelling per scan, then the statistics of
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
    labels, counts = label_batch(mask)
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
    slab, scount = label_batch(support)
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
