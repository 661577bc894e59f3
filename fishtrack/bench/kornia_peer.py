"""kornia as a *peer* of the benchmarks (what a torch user would pick instead of fishtrack).

The one module of :mod:`fishtrack` that imports torch: it measures kornia, not our torch
backend (which the benchmarks reach through :func:`fishtrack.backends.get`), and it is
imported only when kornia and torch are installed.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np


def sift_feature(gray: np.ndarray, num_features: int) -> Callable[[], Any]:
    """A call of ``kornia.feature.SIFTFeature`` on (1, H, W) float32 grey frames."""
    import torch
    from kornia.feature import SIFTFeature

    feat = SIFTFeature(num_features=num_features)
    x = torch.from_numpy(np.ascontiguousarray(gray[:, None], np.float32))

    def run():
        with torch.no_grad():
            return feat(x)

    return run
