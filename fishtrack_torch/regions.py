"""Generic segmentation ops on batches of images (B, 1, H, W): 3×3 median and the modified median
(thesis eq. 4.4), grey or binary opening with a disk (eq. 4.5–4.7), 8-connected component
labelling and the statistics of labelled regions.

Nothing here knows about sonar: the thesis's §4.3.2 chain that composes these ops (special
thresholding, region grouping with its echo test, target identification,
``process_scans``) lives in :mod:`fishtrack_torch.sonar`.
Border conventions are OpenCV's and scipy's (see that module). Twin: :mod:`fishtrack_jax.regions`.
"""

from __future__ import annotations


import numpy as np
import torch
import torch.nn.functional as F

from fishtrack.core.host_regions import label_batch
from fishtrack.core.plans import disk_footprint

def _check_batch(x: torch.Tensor, name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 4 or x.shape[1] != 1:
        raise ValueError(f"{name}: expected a batch of polar scans (B, 1, N_bearing, N_bin), got shape {tuple(x.shape)}")


def _med3(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.minimum(a, b), torch.minimum(torch.maximum(a, b), c))


def median3x3(x: torch.Tensor) -> torch.Tensor:
    """3×3 median with a replicated border (== ``kornia.filters.median_blur(x, 3,
    border_type="replicate")``, which the tests check).

    Our own selection (the JAX twin's: each column's three values sorted once, then the
    median of 9 is med3(max of the lows, med3 of the middles, min of the highs), exact, 17
    min/max) rather than kornia's: kornia's CPU path is ~30× slower on scan batches (1 s for
    16 scans of 304 × 208 on this machine).
    """
    _check_batch(x, "median3x3")
    H, W = x.shape[2:]
    # On (B, H, W) views: elementwise ops on strided 4-D views of a padded tensor are ~20×
    # slower on a CPU (torch allocates their outputs with the input's strides).
    p = F.pad(x, (1, 1, 1, 1), mode="replicate")[:, 0]
    a, b, c = p[:, 0:H], p[:, 1:H + 1], p[:, 2:H + 2]
    lo, hi = torch.minimum(a, b), torch.maximum(a, b)
    mid, hi = torch.minimum(hi, c), torch.maximum(hi, c)
    lo, mid = torch.minimum(lo, mid), torch.maximum(lo, mid)

    def col(t: torch.Tensor, d: int) -> torch.Tensor:
        return t[:, :, d:d + W]

    lows = torch.maximum(torch.maximum(col(lo, 0), col(lo, 1)), col(lo, 2))
    highs = torch.minimum(torch.minimum(col(hi, 0), col(hi, 1)), col(hi, 2))
    return _med3(lows, _med3(col(mid, 0), col(mid, 1), col(mid, 2)), highs)[:, None]


def modified_median3x3(x: torch.Tensor) -> torch.Tensor:
    """Modified median (§4.3.2): ``max(x, median3x3(x))``: fills valleys, keeps peaks."""
    return torch.maximum(x, median3x3(x))


def _disk_reduce(x: torch.Tensor, radius: int, pad_value: float, op) -> torch.Tensor:
    """min / max (``op``: torch.minimum / torch.maximum) of x over a disk, ignoring
    out-of-image pixels: the windows of half-width 1, …, r built from one another, then one
    shifted slice per row offset (the JAX twin's decomposition; ~3× faster on a CPU than a
    ``max_pool2d`` per width)."""
    fp = disk_footprint(radius)
    r = radius
    H, W = x.shape[2:]
    half = [int(np.count_nonzero(fp[dy + r]) // 2) for dy in range(-r, r + 1)]
    wmax = max(half)
    p = F.pad(x, (wmax, wmax, r, r), value=pad_value)[:, 0]  # (B, H, W) views: see median3x3
    windows = [p]
    for w in range(1, wmax + 1):
        prev = windows[-1]
        cur = op(F.pad(prev[..., :-1], (1, 0), value=pad_value), F.pad(prev[..., 1:], (0, 1), value=pad_value))
        windows.append(op(cur, prev) if w == 1 else cur)
    out = None
    for dy in range(-r, r + 1):
        sl = windows[half[dy + r]][:, r + dy:r + dy + H, wmax:wmax + W]
        out = sl if out is None else op(out, sl)
    return out[:, None]


def open_disk(x: torch.Tensor, radius: int = 3, *, binary: bool = False) -> torch.Tensor:
    """Opening with a disk of ``radius`` px (eq. 4.5–4.7); out-of-image pixels are ignored.

    Equal to ``kornia.morphology.opening(x, disk, border_type="geodesic")`` (the tests check:
    "geodesic" ignores outside pixels as eq. 4.5–4.6 and OpenCV do), computed with max-pools
    because kornia's per-cell ``index_select`` path takes ~5 s for 16 scans on this CPU.
    """
    _check_batch(x, "open_disk")
    v = (x > 0).to(x.dtype) if binary else x
    if radius == 0:
        return v
    eroded = _disk_reduce(v, radius, float("inf"), torch.minimum)
    return _disk_reduce(eroded, radius, -float("inf"), torch.maximum)


def _host_label(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """scipy.ndimage.label per scan, inside its foreground's box, on the host (the JAX twin's
    :func:`fishtrack.core.host_regions.label_batch`, one implementation)."""
    labels, counts = label_batch(mask[:, 0].detach().cpu().numpy().astype(bool))
    return (torch.from_numpy(labels).long()[:, None].to(mask.device), torch.from_numpy(counts).to(mask.device))


def label_regions(mask: torch.Tensor, max_iters: int = 0,
                  method: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
    """8-connected labels numbered as scipy.ndimage.label (see fishtrack_jax.sonar.label_regions).

    ``method``: "host" (scipy.ndimage.label), "propagate" (below), "auto": host when the mask
    is on the CPU. Same labels either way.

    Min-pool propagation with pointer jumping, bounded by ``max_iters`` sweeps (0: H·W). The
    loop checks convergence on the host every sweep; sweeps are few (each at least doubles a
    label's reach).

    Args:
        mask: (B, 1, H, W) bool.
    Returns:
        (labels (B, 1, H, W) int64, 0 background; n_labels (B,) int64).
    """
    _check_batch(mask, "label_regions")
    if method not in ("auto", "host", "propagate"):
        raise ValueError(f"label_regions: method must be 'auto', 'host' or 'propagate', got {method!r}")
    if method == "host" or (method == "auto" and mask.device.type == "cpu"):
        return _host_label(mask)
    B, _, H, W = mask.shape
    HW = H * W
    if HW >= 2 ** 24:
        raise ValueError(f"label_regions: {H}x{W} scans exceed the 2**24-pixel float32 label range")
    bound = HW if max_iters <= 0 else max_iters
    m = mask.reshape(B, HW)
    # Labels are held as float32 (exact below 2**24) so that the min-pool is a max_pool2d
    # of the negation with no dtype round trips; background is 2**24.
    big = float(2 ** 24)
    idx = torch.arange(HW, device=mask.device, dtype=torch.float32).expand(B, HW)
    lab = torch.where(m, idx, torch.full_like(idx, big))
    for _ in range(bound):
        pooled = -F.max_pool2d(F.pad(-lab.reshape(B, 1, H, W), (1, 1, 1, 1), value=-big), 3, stride=1)
        new = torch.where(m, pooled.reshape(B, HW), lab)
        jumped = torch.gather(new, 1, new.clamp(0, HW - 1).long())
        new = torch.where(m, torch.minimum(new, jumped), new)
        if torch.equal(new, lab):
            break
        lab = new
    is_root = m & (lab == idx)
    number = torch.cumsum(is_root.to(torch.int64), dim=1)
    labels = torch.where(m, torch.gather(number, 1, lab.clamp(0, HW - 1).long()), torch.zeros_like(number))
    return labels.reshape(B, 1, H, W), number[:, -1]
