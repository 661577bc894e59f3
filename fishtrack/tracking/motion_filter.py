"""The fish's image state, filtered in the camera-compensated frame.

The fish's image motion is the camera's plus its own. Each frame the state is first
carried by the camera's homography (position mapped, velocity and size by its local
linear part), then the fish's own constant-velocity prediction is added: a Kalman
filter on (x, y, vx, vy) whose velocity is the fish's motion relative to the background,
and one on (log w, its rate) for the box size (approach and retreat).
"""

from __future__ import annotations

import math

import numpy as np

from fishtrack.tracking.camera_motion import apply_homography

__all__ = ["FishMotionFilter"]

_F = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])
_H = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0]])


class FishMotionFilter:
    """Constant-velocity filter of the box centre and log width (pixels, per frame).

    Args:
        centre: (x, y) initial box centre.
        size: (w, h) initial box size.
        velocity_sd: initial sd of the own velocity, px/frame.
        velocity_noise: process noise sd of the velocity per frame, px/frame.
        log_rate_sd: initial sd of the log-width rate per frame.
        log_rate_noise: process noise sd of the log-width rate per frame.
    """

    def __init__(self, centre, size, *, velocity_sd: float, velocity_noise: float,
                 log_rate_sd: float = 0.01, log_rate_noise: float = 0.003):
        self.x = np.array([float(centre[0]), float(centre[1]), 0.0, 0.0])
        self.p = np.diag([0.0, 0.0, velocity_sd**2, velocity_sd**2])
        self.velocity_noise = float(velocity_noise)
        self.aspect = float(size[1]) / float(size[0])
        self.s = np.array([math.log(float(size[0])), 0.0])
        self.sp = np.diag([0.0, log_rate_sd**2])
        self.log_rate_noise = float(log_rate_noise)

    @property
    def centre(self) -> np.ndarray:
        return self.x[:2].copy()

    @property
    def velocity(self) -> np.ndarray:
        """The fish's own velocity relative to the background, px/frame."""
        return self.x[2:].copy()

    @property
    def size(self) -> np.ndarray:
        w = math.exp(self.s[0])
        return np.array([w, w * self.aspect])

    @property
    def position_sd(self) -> float:
        """sd of the centre (the larger axis), pixels."""
        return float(math.sqrt(max(self.p[0, 0], self.p[1, 1])))

    @property
    def log_size_var(self) -> float:
        return float(self.sp[0, 0])

    def box(self) -> np.ndarray:
        (cx, cy), (w, h) = self.x[:2], self.size
        return np.array([cx - w / 2 + 0.5, cy - h / 2 + 0.5, w, h])

    def predict(self, homography: np.ndarray | None = None) -> None:
        """One frame: carry the state with the camera's motion, then the fish's own."""
        if homography is not None:
            c = self.x[:2]
            mapped = apply_homography(homography, c[None])[0]
            # Local linear part of the homography at the centre (finite differences).
            e = 1.0
            jx = apply_homography(homography, (c + [e, 0])[None])[0] - mapped
            jy = apply_homography(homography, (c + [0, e])[None])[0] - mapped
            a = np.c_[jx, jy] / e
            self.x[:2] = mapped
            self.x[2:] = a @ self.x[2:]
            t = np.zeros((4, 4))
            t[:2, :2] = a
            t[2:, 2:] = a
            self.p = t @ self.p @ t.T
            det = float(np.linalg.det(a))
            if det > 0:
                self.s[0] += 0.5 * math.log(det)
        q = self.velocity_noise**2
        self.x = _F @ self.x
        self.p = _F @ self.p @ _F.T + q * np.array([[1 / 3, 0, 1 / 2, 0], [0, 1 / 3, 0, 1 / 2],
                                                     [1 / 2, 0, 1, 0], [0, 1 / 2, 0, 1]])
        fs = np.array([[1.0, 1.0], [0.0, 1.0]])
        self.s = fs @ self.s
        self.sp = fs @ self.sp @ fs.T + self.log_rate_noise**2 * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])

    def update_position(self, centre, sd: float) -> None:
        """Kalman update with a measured centre of isotropic sd ``sd`` pixels."""
        r = np.eye(2) * sd * sd
        s = _H @ self.p @ _H.T + r
        k = self.p @ _H.T @ np.linalg.inv(s)
        self.x = self.x + k @ (np.asarray(centre, np.float64) - self.x[:2])
        self.p = (np.eye(4) - k @ _H) @ self.p

    def update_log_width(self, log_w: float, var: float) -> None:
        """Kalman update with a measured log box width of variance ``var``."""
        s = self.sp[0, 0] + var
        if not s > 0.0:  # a certain size measured with no error: nothing to weigh
            return
        k = self.sp[:, 0] / s
        self.s = self.s + k * (log_w - self.s[0])
        # Joseph form: stays positive semi-definite under rounding, where P - k kᵀ s need not
        # (a negative width variance made sqrt(log_size_var) raise mid-run; the cause found
        # was reset's, below, and this keeps rounding from doing the same).
        a = np.eye(2) - np.outer(k, (1.0, 0.0))
        self.sp = a @ self.sp @ a.T + np.outer(k, k) * var

    def set_width(self, width: float) -> None:
        """Take a measured box width as the filtered one, leaving its rate and variances
        (a blob's box measures the width of a turning fish, which says nothing of the
        approach rate the keypoint scales measure; fed to the rate, a turn extrapolated
        into a box growing 10 % a frame)."""
        if width > 0 and math.isfinite(width):
            self.s[0] = math.log(float(width))

    def hold_width(self, width: float) -> None:
        """Keep the box at ``width`` and stop its growth (a box coasting through a merge
        measures no size: the rate extrapolated over 20 frames grew it 8 % a frame, from
        107 to 457 px, on real track 3)."""
        if width > 0 and math.isfinite(width):
            self.s = np.array([math.log(float(width)), 0.0])

    def hold_rate_step(self) -> None:
        """Undo this frame's extrapolation of the log width by its rate (a frame that
        measures no size keeps the box's width; the rate stays for the next measurement;
        the camera's zoom, applied in :meth:`predict`, stays)."""
        self.s[0] -= self.s[1]

    def update_aspect(self, aspect: float, rate: float) -> None:
        """Move the box's aspect (h / w) towards a measured one by ``rate`` in log (a
        turning fish's box changes shape; 1: take it)."""
        if aspect > 0 and math.isfinite(aspect):
            self.aspect = math.exp(math.log(self.aspect) + rate * (math.log(aspect) - math.log(self.aspect)))

    def reset(self, centre, size, velocity_sd: float) -> None:
        """Restart at a re-acquired position, velocity unknown."""
        self.x = np.array([float(centre[0]), float(centre[1]), 0.0, 0.0])
        self.p = np.diag([0.0, 0.0, velocity_sd**2, velocity_sd**2])
        self.s = np.array([math.log(float(size[0])), 0.0])
        # the re-acquired width is taken as known: its row and column go, not only the
        # variance (a zero variance beside a non-zero covariance is no covariance at all,
        # and the updates after it drove the width's variance negative)
        self.sp[0, :] = 0.0
        self.sp[:, 0] = 0.0
        self.aspect = float(size[1]) / float(size[0])
