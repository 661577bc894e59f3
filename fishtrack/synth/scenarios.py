"""Scenario presets for synthetic dives: water, scene extras, and the fish's trajectory.

Presets (`SCENARIOS`):

- ``clear``: open, fairly clear green lake water, one fish swimming side-on across the view,
  a mildly non-uniform veiling light. The thesis's assumptions hold: the detector is tuned
  on this one.
- ``murky``: stronger attenuation and backscatter, a strongly non-uniform veiling light
  (bright towards the surface, a glow patch), more marine snow, more blur and noise.
- ``seaweed``: a sediment floor with swaying seaweed in the bottom third; the fish swims
  low, just above it (the weed's stripes survive a Gabor filter, as the thesis warns).
- ``two_fish``: a second bass of the same size in the view (the thesis assumes one).
- ``occluded``: a kelp blade close to the camera sweeps across the fish mid-dive.
- ``head_on``: the fish swims towards the camera, tail hidden behind its body.

Image formation (all presets): per colour channel c, a surface at distance r along the ray
is seen as ``J·exp(−β_c r) + B_c(u, v)·(1 − exp(−β_c r))``, J its lit albedo, β_c the
attenuation coefficient and B the veiling (backscatter) light, bright and non-uniform
(brighter towards the surface, with a glow patch). Then marine snow, blur, sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .trajectory import FishTrajectory

__all__ = ["WaterParams", "Scenario", "SCENARIOS", "get_scenario"]


@dataclass(frozen=True)
class WaterParams:
    """Water and sensor parameters of the image formation model.

    Attributes:
        attenuation_per_m: β per RGB channel, 1/m (red is lost fastest in green water).
        veiling_rgb: mean veiling (backscatter) light per channel, linear [0, 1].
        veiling_top_gain: how much brighter the veiling light is at the top row than at
            the bottom row (light comes from the surface).
        glow_gain: peak relative brightening of the glow patch (a bright, soft blob).
        glow_sigma_frac: glow patch standard deviation as a fraction of the image width.
        veiling_texture: relative amplitude of the static low-frequency veiling texture.
        snow_count: number of marine-snow particles in the viewing volume.
        snow_brightness: peak added brightness of a snow particle at 0.3 m.
        blur_sigma_px: Gaussian blur of the whole image at 320 px width (scaled with size).
        read_noise: standard deviation of the additive sensor noise, [0, 1] units.
        shot_noise: signal-dependent noise variance per unit intensity.
        fish_albedo_gain: multiplies the fish's albedo (how bright the fish is lit).
    """

    attenuation_per_m: tuple[float, float, float] = (0.80, 0.30, 0.45)
    veiling_rgb: tuple[float, float, float] = (0.10, 0.24, 0.20)
    veiling_top_gain: float = 0.06
    glow_gain: float = 0.06
    glow_sigma_frac: float = 0.35
    veiling_texture: float = 0.015
    snow_count: int = 120
    snow_brightness: float = 1.0
    blur_sigma_px: float = 0.6
    read_noise: float = 0.008
    shot_noise: float = 0.0004
    fish_albedo_gain: float = 1.0


@dataclass(frozen=True)
class Scenario:
    """A named scenario preset.

    Attributes:
        name: preset name.
        water: `WaterParams`.
        trajectory: keyword arguments for the primary fish's `FishTrajectory` (besides seed).
        seaweed: draw a sediment floor and swaying seaweed in the bottom third.
        second_fish: keyword arguments for a second fish's trajectory, or None.
        occluder: sweep a kelp blade close to the camera across the fish mid-dive.
    """

    name: str
    water: WaterParams = WaterParams()
    trajectory: tuple[tuple[str, object], ...] = ()
    seaweed: bool = False
    second_fish: tuple[tuple[str, object], ...] | None = None
    occluder: bool = False

    def primary_trajectory(self, seed: int) -> FishTrajectory:
        """The target fish's trajectory for this scenario and seed."""
        return FishTrajectory(seed=int(seed), **dict(self.trajectory))

    def second_trajectory(self, seed: int) -> FishTrajectory | None:
        """The second fish's trajectory (its own seed stream, swimming the other way as the
        target, so the two cross), or None."""
        if self.second_fish is None:
            return None
        primary = self.primary_trajectory(seed)
        kwargs = {"direction": -primary.direction, **dict(self.second_fish)}
        return FishTrajectory(seed=int(seed) * 7919 + 104729, **kwargs)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("clear"),
        Scenario(
            "murky",
            water=WaterParams(attenuation_per_m=(2.0, 0.95, 1.15),
                              veiling_rgb=(0.11, 0.23, 0.19), snow_count=400,
                              snow_brightness=1.0, blur_sigma_px=1.1, read_noise=0.012,
                              veiling_top_gain=0.6, glow_gain=0.45, veiling_texture=0.04),
        ),
        Scenario(
            "seaweed",
            trajectory=(("elevation_offset_rad", math.radians(4.0)),
                        ("max_elevation_rad", math.radians(5.0))),
            seaweed=True,
        ),
        Scenario(
            "two_fish",
            second_fish=(("x_min_m", 0.7), ("x_max_m", 1.6),
                         ("max_bearing_rad", math.radians(20.0))),
        ),
        Scenario("occluded", occluder=True),
        Scenario(
            "head_on",
            trajectory=(("kind", "head_on"), ("heading_wobble_rad", math.radians(15.0))),
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    """Look up a preset by name.

    Raises:
        ValueError: unknown name (the message lists the presets).
    """
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}") \
            from None
