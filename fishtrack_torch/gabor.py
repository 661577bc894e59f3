"""Even-symmetric Gabor kernels, banks and filtering in PyTorch: twin of :mod:`fishtrack_jax.gabor`.

Kernel eq. 2.12 with the ½ in h_y (see the JAX module). Images (B, 1, H, W); ``filter2d``
returns (B, K, H, W). ``method="direct"`` uses ``kornia.filters.filter2d`` (correlation,
``border_type="reflect"`` = reflect-101, OpenCV's default); ``method="fft"`` (default, faster
for 31×31 kernels) is the same batched real-FFT correlation as the JAX twin.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence

import cv2
import numpy as np
import kornia
import torch
import torch.nn.functional as F

from fishtrack.core.config.features import GaborConfig, ProjectionConfig
from fishtrack.core.types import GaborParams  # one definition for both backends

__all__ = [
    "GaborParams",
    "params_from_config",
    "gabor_kernel",
    "gabor_bank",
    "fft_sizes",
    "filter2d",
    "filter2d_stream",
    "gabor_filter",
    "normalize_response",
    "hard_threshold",
    "soft_threshold",
]


def params_from_config(config: GaborConfig | None = None) -> GaborParams:
    """The bank's parameters from a ``GaborConfig`` (orientation varies fastest)."""
    cfg = config or GaborConfig()
    phis, ts = [], []
    for t in cfg.bank_periods:
        for phi in cfg.bank_orientations:
            phis.append(phi)
            ts.append(t)
    k = len(phis)
    return GaborParams(
        sigma_x=torch.full((k,), float(cfg.sigma_x)),
        sigma_y=torch.full((k,), float(cfg.sigma_y)),
        period=torch.tensor(ts, dtype=torch.float32),
        orientation=torch.tensor(phis, dtype=torch.float32),
        phase=torch.full((k,), float(cfg.carrier_phase)),
    )


def gabor_kernel(
    sigma_x, sigma_y, period, orientation, ksize: int = 31, zero_mean: bool = False,
    phase=GaborConfig.carrier_phase,
) -> torch.Tensor:
    """One Gabor kernel (eq. 2.12, even at the default phase ψ = 0; cos(2π x_φ / T + ψ)),
    (ksize, ksize) float32; row = y, column = x."""
    if int(ksize) % 2 != 1 or int(ksize) < 1:
        raise ValueError(f"gabor_kernel: ksize must be a positive odd int, got {ksize}")
    r = int(ksize) // 2
    t = lambda v: torch.as_tensor(v, dtype=torch.float32)  # noqa: E731
    sx, sy, per, phi, psi = t(sigma_x), t(sigma_y), t(period), t(orientation), t(phase)
    coords = torch.arange(-r, r + 1, dtype=torch.float32)
    y = coords[:, None]
    x = coords[None, :]
    c, s = torch.cos(phi), torch.sin(phi)
    xp = x * c + y * s
    yp = -x * s + y * c
    env = torch.exp(-0.5 * (xp**2 / sx**2 + yp**2 / sy**2))
    h = env * torch.cos(2.0 * math.pi * xp / per + psi)
    if zero_mean:
        h = h - env * (h.sum() / env.sum())
    return h


def gabor_bank(
    params: GaborParams | GaborConfig | None = None, ksize: int = 31, zero_mean: bool = False
) -> torch.Tensor:
    """(K, ksize, ksize) bank from ``GaborParams`` or a ``GaborConfig`` (its ksize/zero_mean win)."""
    if params is None or isinstance(params, GaborConfig):
        cfg = params or GaborConfig()
        ksize, zero_mean = cfg.ksize, cfg.zero_mean
        params = params_from_config(cfg)
    fields = [torch.atleast_1d(torch.as_tensor(p, dtype=torch.float32)) for p in params]
    fields[-1] = fields[-1].expand_as(fields[0])  # a scalar phase ψ holds for the whole bank
    return torch.stack(
        [gabor_kernel(sx, sy, t, phi, ksize=ksize, zero_mean=zero_mean, phase=psi)
         for sx, sy, t, phi, psi in zip(*fields)]
    )


def fft_sizes(h: int, w: int, kh: int, kw: int) -> tuple[int, int]:
    """FFT lengths (ny, nx) for an h × w frame and a kh × kw kernel (``cv2.getOptimalDFTSize``
    of h + kh − 1 and w + kw − 1), as :func:`fishtrack_jax.gabor.fft_sizes`."""
    return cv2.getOptimalDFTSize(h + kh - 1), cv2.getOptimalDFTSize(w + kw - 1)


def _check_filter_args(images, kernels, border: str, method: str) -> None:
    if images.ndim != 4 or images.shape[1] != 1:
        raise ValueError(f"filter2d: expected (B, 1, H, W), got shape {tuple(images.shape)}")
    if kernels.ndim != 3 or kernels.shape[1] % 2 != 1 or kernels.shape[2] % 2 != 1:
        raise ValueError(f"filter2d: expected (K, kh, kw) with odd sides, got {tuple(kernels.shape)}")
    if border not in ("reflect", "constant"):
        raise ValueError(f"filter2d: border must be 'reflect' or 'constant', got {border!r}")
    if method not in ("fft", "direct"):
        raise ValueError(f"filter2d: method must be 'fft' or 'direct', got {method!r}")
    h, w = images.shape[2], images.shape[3]
    kh, kw = kernels.shape[1], kernels.shape[2]
    if border == "reflect" and (kh // 2 >= h or kw // 2 >= w):
        raise ValueError(f"filter2d: kernel {kh}x{kw} too large for {h}x{w} reflect border")


def _correlate_uncropped(images: torch.Tensor, kernels: torch.Tensor, border: str) -> torch.Tensor:
    """(B, K, ny, nx) circular correlation at the FFT size; [..., :h, :w] is ``filter2d``.
    One forward real FFT a frame shared by the bank, one real inverse a (frame, filter). The
    frame's mean c is filtered apart (c·Σk added back, exact for the reflect border; a zero
    border keeps c = 0) as in the JAX twin: the FFT's
    rounding error grows with the DC term (8.3e-6 → 6.0e-6 against cv2 float64 at 640×480)."""
    _, kh, kw = kernels.shape
    h, w = images.shape[2], images.shape[3]
    ny, nx = fft_sizes(h, w, kh, kw)
    ry, rx = kh // 2, kw // 2
    mean = (images.mean(dim=(1, 2, 3), keepdim=True) if border == "reflect"
            else images.new_zeros((images.shape[0], 1, 1, 1)))
    padded = F.pad(images - mean, (rx, rx, ry, ry),
                   mode="reflect" if border == "reflect" else "constant")
    fp = torch.fft.rfft2(padded[:, 0], s=(ny, nx))
    fk = torch.conj(torch.fft.rfft2(kernels, s=(ny, nx)))
    full = torch.fft.irfft2(fp[:, None] * fk[None], s=(ny, nx))
    return full.add_(mean * kernels.sum(dim=(1, 2))[None, :, None, None])


def filter2d(
    images: torch.Tensor, kernels: torch.Tensor, border: str = "reflect", method: str = "fft"
) -> torch.Tensor:
    """Correlation of (B, 1, H, W) images with (K, kh, kw) kernels → (B, K, H, W) (``cv2.filter2D``).

    Borders: "reflect" (reflect-101) or "constant" (zeros).
    """
    _check_filter_args(images, kernels, border, method)
    h, w = images.shape[2], images.shape[3]
    images = images.float()
    kernels = kernels.float().to(images.device)
    if method == "direct":
        # kornia applies one kernel to every channel, so the bank is a loop over kernels.
        return torch.cat(
            [kornia.filters.filter2d(images, kern[None], border_type=border) for kern in kernels],
            dim=1,
        )
    return _correlate_uncropped(images, kernels, border)[:, :, :h, :w].contiguous()


def filter2d_stream(
    batches: Iterable,
    kernels,
    border: str = "reflect",
    method: str = "fft",
    devices: Sequence[torch.device | str] | None = None,
) -> Iterator[np.ndarray]:
    """``filter2d`` of each (B, 1, H, W) batch of a stream, yielded in order as host numpy
    (B, K, H, W) float32 arrays: twin of :func:`fishtrack_jax.gabor.filter2d_stream`.

    Torch spreads each batch over its own threads (``torch.get_num_threads()``), so there are
    no lanes to fill on a CPU: batch i runs on ``devices[i % len(devices)]`` (default the
    kernels' device, or the CPU), one batch at a time.

    Raises:
        ValueError: a bad batch (its index named) or bad kernels, when that batch is reached.
    """
    kernels = _as_tensor(kernels)
    devices = list(devices) if devices is not None else [kernels.device]
    if not devices:
        raise ValueError("filter2d_stream: no devices given")
    on_device = {}
    for i, batch in enumerate(batches):
        x = _as_tensor(batch)
        try:
            _check_filter_args(x, kernels, border, method)
        except ValueError as exc:
            raise ValueError(f"filter2d_stream: batch {i}: {exc}") from None
        dev = torch.device(devices[i % len(devices)])
        if dev not in on_device:
            on_device[dev] = kernels.to(dev)
        with torch.no_grad():
            out = filter2d(x.to(dev), on_device[dev], border, method)
        yield out.cpu().numpy()


def _as_tensor(a) -> torch.Tensor:
    """A tensor of ``a``; a read-only numpy array (a JAX result's view, say) is copied first."""
    if isinstance(a, np.ndarray) and not a.flags.writeable:
        a = a.copy()
    return torch.as_tensor(a)


def gabor_filter(
    images: torch.Tensor,
    config: GaborConfig | None = None,
    params: GaborParams | None = None,
    method: str = "fft",
) -> torch.Tensor:
    """Gabor filter / bank response combined by max over the bank: (B, 1, H, W) raw response.

    ``polarity == −1`` filters 1 − I (dark stripes respond).
    """
    cfg = config or GaborConfig()
    if params is None:
        params = params_from_config(cfg)
    kernels = gabor_bank(params, cfg.ksize, cfg.zero_mean).to(images.device)
    _check_filter_args(images, kernels, "reflect", method)
    x = 1.0 - images if cfg.polarity < 0 else images
    if method == "direct":
        return filter2d(x, kernels, border="reflect", method=method).amax(dim=1, keepdim=True)
    # The maximum over the bank before the crop: no (B, K, H, W) copy of the cropped responses.
    h, w = images.shape[2], images.shape[3]
    full = _correlate_uncropped(x.float(), kernels.float(), "reflect")
    return full.amax(dim=1, keepdim=True)[:, :, :h, :w].contiguous()


def normalize_response(response: torch.Tensor, eps: float = 1e-4) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame min–max normalisation to [0, 1]; returns (normalised, span (B,))."""
    lo = response.amin(dim=(1, 2, 3), keepdim=True)
    hi = response.amax(dim=(1, 2, 3), keepdim=True)
    span = hi - lo
    ok = span > eps
    out = torch.where(ok, (response - lo) / torch.where(ok, span, torch.ones_like(span)),
                      torch.zeros_like(response))
    return out, span[:, 0, 0, 0]


def hard_threshold(response: torch.Tensor, threshold: float = ProjectionConfig.threshold) -> torch.Tensor:
    """Binary image of §2.4 (float32 0/1)."""
    return (response > threshold).float()


def soft_threshold(response: torch.Tensor, threshold=ProjectionConfig.threshold, temperature=0.02) -> torch.Tensor:
    """sigmoid((response − threshold) / temperature), the differentiable twin."""
    return torch.sigmoid((response - threshold) / temperature)
