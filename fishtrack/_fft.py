"""Backend-neutral FFT helpers shared by ``fishtrack_jax`` and ``fishtrack_torch``."""

from __future__ import annotations

__all__ = ["fft_size"]


def fft_size(n: int) -> int:
    """Smallest 2^a 3^b 5^c ≥ n (fast FFT lengths); n must be a positive int."""
    if n < 1:
        raise ValueError(f"fft_size: n must be >= 1, got {n}")
    best = None
    p2 = 1
    while p2 < 2 * n:
        p3 = p2
        while p3 < 2 * n:
            p5 = p3
            while p5 < 2 * n:
                if p5 >= n and (best is None or p5 < best):
                    best = p5
                p5 *= 5
            p3 *= 3
        p2 *= 2
    return int(best)
