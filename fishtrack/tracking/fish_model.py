"""The fish model of dynamic recognition (thesis §3.5): the target's keypoints and box.

Also the selection helpers (keypoints in a box, in its inscribed ellipse) and
:func:`to_numpy`, the one conversion of numpy / JAX / torch arrays to numpy (torch via
``detach().cpu()``, never importing torch).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["FishModel", "keypoints_in_box", "keypoints_in_ellipse", "to_numpy"]


def to_numpy(x: Any) -> np.ndarray:
    """numpy view of a numpy / JAX / torch array (torch via ``detach().cpu()``)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu()
    return np.asarray(x)


def keypoints_in_box(xy: np.ndarray, valid: np.ndarray, box) -> np.ndarray:
    """(K,) bool: valid keypoints whose centre lies inside box (x, y, w, h) (pixels)."""
    x, y, w, h = (float(v) for v in box)
    # Pixel centres at integers: a box (x, y, w, h) covers [x - 0.5, x + w - 0.5).
    return (
        valid
        & (xy[:, 0] >= x - 0.5) & (xy[:, 0] < x + w - 0.5)
        & (xy[:, 1] >= y - 0.5) & (xy[:, 1] < y + h - 0.5)
    )


def keypoints_in_ellipse(xy: np.ndarray, valid: np.ndarray, box) -> np.ndarray:
    """(K,) bool: valid keypoints inside the ellipse inscribed in box (x, y, w, h)."""
    x, y, w, h = (float(v) for v in box)
    cx, cy = x + w / 2 - 0.5, y + h / 2 - 0.5
    u = (xy[:, 0] - cx) / max(w / 2, 1e-6)
    v = (xy[:, 1] - cy) / max(h / 2, 1e-6)
    return valid & (u * u + v * v <= 1.0)



class FishModel(NamedTuple):
    """The target's keypoints and box: the model of dynamic recognition (§3.5).

    Attributes:
        xy: (C, 2) float32 keypoint positions in the frame it came from, pixels.
        scale: (C,) float32 keypoint σ, pixels.
        angle: (C,) float32 orientation, radians (pixel coordinates).
        descriptors: (C, D) float32.
        valid: (C,) bool; C = ``RecognitionConfig.model_capacity``.
        box: (4,) float64 (x, y, w, h) of the fish in that frame, pixels.
        point: (2,) float64 the reference point (x, y) in that frame, pixels: the point
            of the fish the tracker reports (default the box centre; a fish's box centre
            is not its body centre, which lies 0.17 L ahead of the length's midpoint).
    """

    xy: np.ndarray
    scale: np.ndarray
    angle: np.ndarray
    descriptors: np.ndarray
    valid: np.ndarray
    box: np.ndarray
    point: np.ndarray

    @property
    def size(self) -> int:
        """Number of valid keypoints."""
        return int(self.valid.sum())

    @property
    def centre(self) -> np.ndarray:
        """(2,) box centre (x, y), pixels."""
        x, y, w, h = self.box
        return np.array([x + w / 2 - 0.5, y + h / 2 - 0.5])

    @classmethod
    def from_keypoints(cls, keypoints: Any, box, capacity: int = 256, region: str = "box",
                       exclude: np.ndarray | None = None, point=None) -> "FishModel":
        """Model from one frame's keypoints inside ``box`` (the strongest ``capacity``).

        Args:
            keypoints: one frame's keypoints (fields ``xy`` (K, 2), ``scale``, ``angle``,
                ``descriptors`` (K, D), ``valid``, optional ``response``).
            box: (x, y, w, h) of the fish, pixels.
            capacity: fixed number of model slots (padding has ``valid`` False).
            region: "box" (all keypoints inside the box) or "ellipse" (inside the
                ellipse inscribed in it).
            exclude: optional (K,) bool, keypoints never to take (e.g. background).
            point: optional (x, y) reference point; default the box centre.

        Returns:
            The model; it may hold no valid keypoint (check :attr:`size`).
        """
        xy = to_numpy(keypoints.xy).astype(np.float32)
        valid = to_numpy(keypoints.valid).astype(bool)
        desc = to_numpy(keypoints.descriptors).astype(np.float32)
        if xy.ndim != 2 or desc.ndim != 2:
            raise ValueError(f"expected one frame's keypoints (K, 2) / (K, D), got {xy.shape} / {desc.shape}")
        if exclude is not None:
            valid = valid & ~np.asarray(exclude, bool)
        if region == "ellipse":
            inside = keypoints_in_ellipse(xy, valid, box)
        elif region == "box":
            inside = keypoints_in_box(xy, valid, box)
        else:
            raise ValueError(f"region must be 'box' or 'ellipse', got {region!r}")
        resp = getattr(keypoints, "response", None)
        resp = np.abs(to_numpy(resp).astype(np.float64)) if resp is not None else np.zeros(len(xy))
        order = np.flatnonzero(inside)
        order = order[np.argsort(-resp[order], kind="stable")][:capacity]
        n = len(order)

        def pad(a, fill=0.0):
            out = np.full((capacity,) + a.shape[1:], fill, np.float32)
            out[:n] = a[order]
            return out

        v = np.zeros(capacity, bool)
        v[:n] = True
        box = np.asarray(box, np.float64).reshape(4)
        if point is None:
            point = (box[0] + box[2] / 2 - 0.5, box[1] + box[3] / 2 - 0.5)
        return cls(
            xy=pad(xy),
            scale=pad(to_numpy(keypoints.scale).astype(np.float32), 1.0),
            angle=pad(to_numpy(keypoints.angle).astype(np.float32)),
            descriptors=pad(desc),
            valid=v,
            box=box,
            point=np.asarray(point, np.float64).reshape(2),
        )

