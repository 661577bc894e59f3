"""Independent float64 numpy measurement models for the EKF tests (test_ekf, test_estimation_ct).

The mounting used by their synthetic dives, the Z-Y-X rotation, and h / H of the camera
(pixel position, optionally the monocular range D = X_c e^(−s)) and the sonar (range,
bearing), written from the thesis's equations without the library's code.
"""

from __future__ import annotations

import math

import numpy as np

from fishtrack_jax import estimation as E

CAM_T = np.array([0.20, 0.02, 0.05])
SON_T = np.array([0.15, 0.0, -0.10])
CAM_RPY = (0.02, -0.05, 0.03)
SON_RPY = (0.0, 0.04, -0.02)


def cv_process_noise(dt: float, q: float, n: int) -> np.ndarray:
    """(n, n) process noise with the continuous white-acceleration block of a constant-velocity
    position/velocity state (PSD q) in its first 6 rows and columns, zeros elsewhere."""
    out = np.zeros((n, n))
    out[:6, :6] = q * np.block([[dt ** 3 / 3 * np.eye(3), dt ** 2 / 2 * np.eye(3)],
                                [dt ** 2 / 2 * np.eye(3), dt * np.eye(3)]])
    return out


def residual(kind):
    """filterpy residual z − h(x) for a measurement kind, the sonar bearing wrapped to (−π, π]."""
    def res(a, b):
        y = a - b
        if kind == E.KIND_SONAR:
            y[1] = (y[1] + np.pi) % (2 * np.pi) - np.pi
        return y
    return res


def rot(rpy):
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


class NumpySensors:
    """h and H for a state (position 3, velocity 3, log fish size s, then ``extra`` states
    that no sensor sees, e.g. the turn rate of the "ct" model)."""

    def __init__(self, focal, cx, cy, extra: int = 0):
        self.f, self.cx, self.cy, self.extra = focal, cx, cy, extra
        self.rc, self.rs = rot(CAM_RPY), rot(SON_RPY)

    def h(self, x, kind):
        if kind == E.KIND_SONAR:
            p = self.rs.T @ (x[:3] - SON_T)
            return np.array([np.linalg.norm(p), math.atan2(p[1], p[0])])
        p = self.rc.T @ (x[:3] - CAM_T)
        out = [self.cx + self.f * p[1] / p[0], self.cy + self.f * p[2] / p[0]]
        return np.array(out + ([p[0] * math.exp(-x[6])] if kind == E.KIND_CAMERA_RANGE else []))

    def H(self, x, kind):
        if kind == E.KIND_SONAR:
            p = self.rs.T @ (x[:3] - SON_T)
            rho, r2 = np.linalg.norm(p), p[0] ** 2 + p[1] ** 2
            j = np.array([p / rho, [-p[1] / r2, p[0] / r2, 0.0]]) @ self.rs.T
            ds = np.zeros((2, 1))
        else:
            X, Y, Z = self.rc.T @ (x[:3] - CAM_T)
            rows = [[-self.f * Y / X ** 2, self.f / X, 0.0], [-self.f * Z / X ** 2, 0.0, self.f / X]]
            ds = np.zeros((2, 1))
            if kind == E.KIND_CAMERA_RANGE:  # D = X_c e^(−s)
                rows.append([math.exp(-x[6]), 0.0, 0.0])
                ds = np.array([[0.0], [0.0], [-X * math.exp(-x[6])]])
            j = np.array(rows) @ self.rc.T
        n = j.shape[0]
        return np.concatenate([j, np.zeros((n, 3)), ds, np.zeros((n, self.extra))], axis=1)


def float64_stream(d, cfg):
    """The float64 geometry, measurement stream (a 10-frame video gap, a monocular range on
    every third frame), parameters and initial state both filterpy comparisons run on."""
    import jax.numpy as jnp

    g = E.make_geometry(d.focal_px, d.cx, d.cy, E.mounting(tuple(CAM_T), CAM_RPY, jnp.float64),
                        E.mounting(tuple(SON_T), SON_RPY, jnp.float64), dtype=jnp.float64)
    valid = d.video_valid.copy()
    valid[50:60] = False
    xy = np.where(valid[:, None], d.video_xy, np.nan)
    s = E.build_stream(d.video_times, xy, valid, d.sonar_times, d.sonar_range, d.sonar_bearing,
                       mono_range=np.where(np.arange(xy.shape[0]) % 3 == 0, d.mono_range, np.nan),
                       mono_range_var=d.mono_range_var_pixel, dtype=jnp.float64)
    params = E.params_from_config(cfg, jnp.float64)
    x0, p0 = E.initial_state(g, cfg)
    return g, s, params, x0, p0
