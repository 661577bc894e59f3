"""Smooth, seeded 3-D fish trajectories relative to the camera.

Frames: X forward along the optical axis, Y starboard (right in the image), Z down — the
camera frame of `fishtrack.core.config.camera`. The fish's heading is the yaw of its snout
direction in the camera's X–Y plane: ``(cos h, sin h, 0)``, so h = +90° swims to the right
across the view (side-on), h = ±180° swims straight at the camera (head-on), h = 0 swims away.
Pitch p tilts the snout up (positive = nose up, i.e. towards −Z).

Every coordinate is a sum of a few slow sinusoids with seeded amplitudes, frequencies and
phases, squashed by ``tanh`` into its allowed band, so the trajectory is C∞-smooth, defined for
any time (the sonar timeline can outlast the video), and identical for identical seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

__all__ = ["FishState", "FishTrajectory", "SCENARIO_HEADINGS"]

#: Central-difference step for velocities, seconds. The trajectory's time scales are
#: seconds, so the O(h²) error is far below a micrometre per second.
_VELOCITY_STEP_S = 1e-4

#: Number of sinusoids summed per coordinate.
_N_TERMS = 3
#: Sinusoid periods are drawn from this band (seconds): slow, fish-like wandering.
_PERIOD_RANGE_S = (6.0, 20.0)
#: Gain inside the tanh squash: larger fills the band more evenly, but moves faster through
#: its middle. 1.2 keeps the relative speed below about 0.5 m/s.
_SQUASH_GAIN = 1.2

#: Nominal heading per scenario kind: "side" swims across the view, "head_on" at the camera.
SCENARIO_HEADINGS = {"side": math.pi / 2, "head_on": math.pi}


class FishState(NamedTuple):
    """Fish state at N times, in the camera frame.

    Attributes:
        position_m: (N, 3) float64, the body centre (X fwd, Y stbd, Z down), metres.
        velocity_m_s: (N, 3) float64, d position / dt, metres per second.
        heading_rad: (N,) float64, snout yaw in the X–Y plane (see the module docstring).
        pitch_rad: (N,) float64, snout pitch, positive nose up.
    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    heading_rad: np.ndarray
    pitch_rad: np.ndarray


def _squashed_series(rng: np.random.Generator, scale: float) -> np.ndarray:
    """Seeded (amplitude, angular frequency, phase) rows for one coordinate."""
    periods = rng.uniform(*_PERIOD_RANGE_S, size=_N_TERMS)
    amps = rng.uniform(0.4, 1.0, size=_N_TERMS) * scale / math.sqrt(_N_TERMS)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=_N_TERMS)
    return np.stack([amps, 2.0 * math.pi / periods, phases], axis=1)


def _evaluate(series: np.ndarray, t: np.ndarray) -> np.ndarray:
    a, w, p = series[:, 0], series[:, 1], series[:, 2]
    return np.sum(a[None, :] * np.sin(w[None, :] * t[:, None] + p[None, :]), axis=1)


@dataclass(frozen=True)
class FishTrajectory:
    """A seeded smooth trajectory of the fish's body centre and pose relative to the camera.

    The forward distance X stays in [x_min_m, x_max_m]; the bearing atan2(Y, X) within
    ±max_bearing_rad of bearing_offset_rad; the elevation atan2(Z, X) within
    ±max_elevation_rad of elevation_offset_rad; the heading within ±heading_wobble_rad of
    the nominal heading (times ``direction`` for side-on kinds: +1 swims right, −1 left).

    Args:
        seed: integer seed; the same seed gives the same trajectory.
        kind: "side" (swims across the view) or "head_on" (swims at the camera).
        x_min_m, x_max_m: forward-distance band, metres (defaults keep the range in 0.5–2 m).
        max_bearing_rad: bearing amplitude; default 15° keeps a 30 cm fish inside a 60° view.
        max_elevation_rad: elevation amplitude, radians.
        bearing_offset_rad, elevation_offset_rad: centre of the bearing / elevation bands.
        heading_wobble_rad: heading amplitude about the nominal heading.
        max_pitch_rad: pitch amplitude.
        direction: +1 or −1 for side-on kinds; None draws it from the seed.

    Example:
        >>> traj = FishTrajectory(seed=0)
        >>> traj.state(np.array([0.0, 0.5])).position_m.shape
        (2, 3)
    """

    seed: int = 0
    kind: str = "side"
    x_min_m: float = 0.6
    x_max_m: float = 1.6
    max_bearing_rad: float = math.radians(15.0)
    max_elevation_rad: float = math.radians(10.0)
    bearing_offset_rad: float = 0.0
    elevation_offset_rad: float = 0.0
    heading_wobble_rad: float = math.radians(20.0)
    max_pitch_rad: float = math.radians(8.0)
    direction: int | None = None
    _series: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in SCENARIO_HEADINGS:
            raise ValueError(f"kind must be one of {sorted(SCENARIO_HEADINGS)}, got {self.kind!r}")
        if not 0.0 < self.x_min_m < self.x_max_m:
            raise ValueError(f"need 0 < x_min_m < x_max_m, got {self.x_min_m}, {self.x_max_m}")
        rng = np.random.default_rng([int(self.seed), 0x7A1])
        series = tuple(_squashed_series(rng, 1.0) for _ in range(5))  # x, bearing, elev, h, p
        direction = self.direction
        if direction is None:
            direction = 1 if rng.uniform() < 0.5 else -1
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction}")
        object.__setattr__(self, "_series", series)
        object.__setattr__(self, "direction", int(direction))

    def _position(self, t: np.ndarray) -> np.ndarray:
        sx, sb, se = self._series[:3]
        frac = 0.5 + 0.5 * np.tanh(_SQUASH_GAIN * _evaluate(sx, t))
        x = self.x_min_m + (self.x_max_m - self.x_min_m) * frac
        bearing = self.bearing_offset_rad + self.max_bearing_rad * np.tanh(
            _SQUASH_GAIN * _evaluate(sb, t))
        elev = self.elevation_offset_rad + self.max_elevation_rad * np.tanh(
            _SQUASH_GAIN * _evaluate(se, t))
        return np.stack([x, x * np.tan(bearing), x * np.tan(elev)], axis=1)

    def state(self, times_s: np.ndarray) -> FishState:
        """The fish state at the given times.

        Args:
            times_s: (N,) times in seconds (any real values).

        Returns:
            `FishState` with (N, 3) position and velocity in the camera frame and (N,)
            heading and pitch in radians; heading is wrapped to (−π, π].
        """
        t = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"times_s must be 1-D, got shape {t.shape}")
        position = self._position(t)
        h = _VELOCITY_STEP_S
        velocity = (self._position(t + h) - self._position(t - h)) / (2.0 * h)
        sh, sp = self._series[3:]
        nominal = SCENARIO_HEADINGS[self.kind]
        if self.kind == "side":
            nominal = self.direction * nominal
        heading = nominal + self.heading_wobble_rad * np.tanh(_SQUASH_GAIN * _evaluate(sh, t))
        heading = np.angle(np.exp(1j * heading))  # wrap to (-pi, pi]
        pitch = self.max_pitch_rad * np.tanh(_SQUASH_GAIN * _evaluate(sp, t))
        return FishState(position, velocity, heading, pitch)
