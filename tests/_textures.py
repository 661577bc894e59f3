"""Synthetic scene parts shared by the tracker tests with exact truth: a blurred-noise
texture (rock, fish skin) and a filled ellipse (a fish's silhouette)."""

import numpy as np


def blurred_noise(shape, seed: int, sigma: float) -> np.ndarray:
    """Uniform noise blurred by a Gaussian of ``sigma`` px, stretched to [0, 1] (float32)."""
    import cv2

    t = cv2.GaussianBlur(np.random.default_rng(seed).random(shape).astype(np.float32), (0, 0), sigma)
    return (t - t.min()) / (t.max() - t.min())


def ellipse_mask(size) -> np.ndarray:
    """The filled ellipse inscribed in a ``size`` = (width, height) box, 1 inside (float32)."""
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    return (((xx - size[0] / 2 + 0.5) / (size[0] / 2)) ** 2
            + ((yy - size[1] / 2 + 0.5) / (size[1] / 2)) ** 2 <= 1).astype(np.float32)
