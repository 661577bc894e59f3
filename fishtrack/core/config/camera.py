"""Camera, sensor-mounting and fish-size configuration (thesis §5.2–5.4, eq. 5.8, 5.10, 5.14).

Frames: every frame in fishtrack is X forward, Y starboard (right), Z down. The camera frame
has X along the optical axis, so a point (X, Y, Z) in the camera frame projects (pinhole,
eq. 5.8) to the pixel ``u = cx + focal_px * Y / X``, ``v = cy + focal_px * Z / X``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["CameraIntrinsics", "SensorMounting", "FishPrior"]

#: Default horizontal field of view in water. Refraction at a flat port narrows an in-air
#: lens by about a factor 1.33; 60° is typical of the small ROV cameras the thesis used.
DEFAULT_HFOV_RAD = math.radians(60.0)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera intrinsics in pixels.

    Attributes:
        width: image width in pixels (columns).
        height: image height in pixels (rows).
        focal_px: d = k·f, the focal length in pixels (eq. 5.8: k pixels per metre on the
            sensor times the focal length f in metres). Square pixels are assumed.
        cx: principal point column in pixels (pixel centres at integer coordinates, so the
            image centre of a W-wide image is (W - 1) / 2).
        cy: principal point row in pixels.
    """

    width: int
    height: int
    # eq. 5.8: d = k f, focal length in pixels.
    focal_px: float
    # eq. 5.5: origin of the image-frame coordinates (the principal point), pixels.
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (math.isfinite(self.focal_px) and self.focal_px > 0):
            raise ValueError(f"focal_px must be a positive finite number, got {self.focal_px}")
        if not (math.isfinite(self.cx) and math.isfinite(self.cy)):
            raise ValueError(f"principal point must be finite, got ({self.cx}, {self.cy})")

    @classmethod
    def from_fov(
        cls, width: int, height: int, hfov_rad: float = DEFAULT_HFOV_RAD
    ) -> "CameraIntrinsics":
        """Intrinsics for an ideal centred pinhole with the given horizontal field of view.

        Args:
            width, height: image size in pixels.
            hfov_rad: full horizontal field of view in radians, in (0, π).

        Returns:
            ``CameraIntrinsics`` with ``focal_px = (width / 2) / tan(hfov / 2)`` and the
            principal point at the image centre ((W - 1) / 2, (H - 1) / 2).
        """
        if not 0.0 < hfov_rad < math.pi:
            raise ValueError(f"hfov_rad must be in (0, pi), got {hfov_rad}")
        focal = (width / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(int(width), int(height), float(focal), (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def default(cls, width: int = 320, height: int = 240) -> "CameraIntrinsics":
        """The default camera: ``from_fov(width, height)`` with a 60° horizontal view."""
        return cls.from_fov(width, height, DEFAULT_HFOV_RAD)

    def project(self, xyz_cam_m):
        """Pinhole projection (eq. 5.8) of camera-frame points.

        Args:
            xyz_cam_m: array-like (..., 3) of (X forward, Y starboard, Z down) in metres,
                X > 0 for points in front of the camera.

        Returns:
            numpy float64 array (..., 2) of pixel (u = column, v = row).
        """
        import numpy as np

        p = np.asarray(xyz_cam_m, dtype=np.float64)
        x = p[..., 0]
        u = self.cx + self.focal_px * p[..., 1] / x
        v = self.cy + self.focal_px * p[..., 2] / x
        return np.stack([u, v], axis=-1)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SensorMounting:
    """Where a sensor sits on the vehicle: P_b = T + P_i (eq. 5.14).

    Attributes:
        translation_m: T, the sensor origin in the vehicle body frame (X fwd, Y stbd,
            Z down), metres.
        rotation_rpy_rad: roll, pitch, yaw of the sensor frame relative to the body frame,
            radians (the thesis mounts both sensors unrotated: all zeros).
    """

    # eq. 5.14: T, translation of the sensor frame in the body frame, metres.
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # eq. 5.14 assumes aligned frames; kept for sensors mounted at an angle.
    rotation_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("translation_m", "rotation_rpy_rad"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ValueError(f"SensorMounting.{name} must be 3 finite numbers, got {value}")
            object.__setattr__(self, name, value)

    def to_dict(self) -> dict:
        return {"translation_m": list(self.translation_m),
                "rotation_rpy_rad": list(self.rotation_rpy_rad)}


#: Thesis mounting (§5.5): camera on the front, sonar on the frontal top of the vehicle.
DEFAULT_CAMERA_MOUNTING = SensorMounting((0.20, 0.0, 0.05))
DEFAULT_SONAR_MOUNTING = SensorMounting((0.15, 0.0, -0.10))


@dataclass(frozen=True)
class FishPrior:
    """Size prior of the target fish, a largemouth bass (§5.4, eq. 5.10).

    Attributes:
        length_m: mean body length, 30 cm (§5.4).
        tail_length_m: L, the tail-line length (tail height), 9 cm (eq. 5.10, §5.4).
        tail_length_var_m2: σt² of L, 0.5 cm² = 0.5e-4 m² (§5.4).
        body_line_width_m: S, the width of the body's central dark band, 0.7 cm (eq. 5.10).
        body_line_width_var_m2: σb² of S, 0.05 cm² = 0.05e-4 m² (§5.4).
    """

    # §5.4: average largemouth bass length.
    length_m: float = 0.30
    # eq. 5.10 / §5.4: L, tail length.
    tail_length_m: float = 0.09
    # §5.4: σ² = 0.5 cm² of the tail length.
    tail_length_var_m2: float = 0.5e-4
    # eq. 5.10 / §5.4: S, body central-pattern width.
    body_line_width_m: float = 0.007
    # §5.4: σ² = 0.05 cm² of the body-line width.
    body_line_width_var_m2: float = 0.05e-4

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FishPrior.{name} must be positive and finite, got {value}")

    def to_dict(self) -> dict:
        return asdict(self)
