"""Natural textures for the tracking presets' backgrounds.

The photographs come from scikit-image's bundled sample data (``skimage.data``: ``gravel``,
``brick``, ``grass``), which ship inside the scikit-image wheel and load without a network
(checked on scikit-image 0.26; some other samples need a download and are not used). Where
scikit-image is missing or a sample will not load, `natural_texture` falls back to a
procedural texture (a seeded sum of octaves of smoothed noise, ridged for "brick"/"gravel",
streaked for "grass"), and says so in its result's ``source``: the sequence's truth records
it, so a test can tell which background it ran on.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import cv2
import numpy as np

__all__ = ["Texture", "natural_texture", "TEXTURE_NAMES"]

#: The skimage.data samples the presets use (all bundled with the wheel).
TEXTURE_NAMES = ("gravel", "brick", "grass")

#: Side of the square procedural fallback texture, pixels (that of the photographs).
_FALLBACK_SIDE = 512


class Texture(NamedTuple):
    """A grayscale texture: (H, W) float32 in [0, 1], stretched between its 1st and 99th
    percentiles, and where it came from ("skimage.data.gravel" or "procedural:gravel")."""

    image: np.ndarray
    source: str


def _normalise(img: np.ndarray) -> np.ndarray:
    """Stretch to [0, 1] between the 1st and 99th percentiles (photographs differ in
    exposure; the presets set contrast themselves)."""
    img = img.astype(np.float32)
    lo, hi = np.percentile(img, (1.0, 99.0))
    out = (img - np.float32(lo)) / np.float32(max(float(hi - lo), 1e-6))
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _procedural(name: str) -> np.ndarray:
    """A seeded stand-in for the photograph *name* (used only where it cannot load)."""
    rng = np.random.default_rng(sum(map(ord, name)))
    side = _FALLBACK_SIDE
    out = np.zeros((side, side), np.float32)
    for octave in range(2, 8):        # 4 … 128 cells across: a 1/f-like spectrum
        cells = 2 ** octave
        grid = rng.standard_normal((cells, cells)).astype(np.float32)
        if name == "grass":           # long vertical streaks, like blades
            grid = rng.standard_normal((max(2, cells // 8), cells)).astype(np.float32)
        out += cv2.resize(grid, (side, side), interpolation=cv2.INTER_CUBIC) / octave
    if name in ("brick", "gravel"):   # ridged: sharp dark cracks between smooth stones
        out = -np.abs(out)
    return out


@functools.lru_cache(maxsize=None)
def _load(name: str) -> Texture:
    if name not in TEXTURE_NAMES:
        raise ValueError(f"unknown texture {name!r}; choose one of {list(TEXTURE_NAMES)}")
    try:
        import skimage.data

        img = np.asarray(getattr(skimage.data, name)())
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
        source = f"skimage.data.{name}"
    except Exception:  # noqa: BLE001 - any failure to load means: use the fallback
        img = _procedural(name)
        source = f"procedural:{name}"
    image = _normalise(img)
    image.setflags(write=False)
    return Texture(image, source)


def natural_texture(name: str) -> Texture:
    """The grayscale texture *name* ("gravel", "brick" or "grass"), cached, read-only.

    Raises:
        ValueError: unknown name (the message lists the names).
    """
    return _load(name)
