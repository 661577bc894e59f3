"""The synthetic dive renderer's scene numbers, one frozen dataclass per concept (issue 17).

These numbers used to be inline literals of ``synth/render.py``. They set how the synthetic
dives look; none is a tracker parameter. The defaults reproduce the earlier renderer bit for
bit (the demo's figures depend on it), so change them only on purpose: every dive, test
fixture and benchmark figure made from the presets changes with them.

- `FishProportions`: the fish's shape as fractions of its length L (a largemouth bass).
- `FishLook`: its colours (linear RGB albedo) and shading.
- `RenderSettings`: ray sampling, tail beat, the resolution reference.
- `DiveSceneConfig`: the water scene around the fish: veiling-light layout, flicker, the
  sediment floor and seaweed, the kelp occluder, marine snow.

`DEFAULT_DIVE_CONFIG` bundles the defaults (`DiveConfig`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["FishProportions", "FishLook", "RenderSettings", "DiveSceneConfig", "DiveConfig",
           "DEFAULT_DIVE_CONFIG", "BASS_LOOK"]

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class FishProportions:
    """Fish dimensions as fractions of its total length L (s forward, l lateral, z down;
    origin at the body centre). Two half-ellipsoids make a body that tapers towards the
    tail; the snout at +0.33 L and the tail tip at −0.67 L make the total length exactly L.

    Attributes:
        body_front: front half-ellipsoid semi-axes (s, l, z): 0.33 L to the snout, a body
            7 % of L thick and 27 % of L high (a bass's depth).
        body_back_s: the rear half's semi-axis along s (longer: the body tapers).
        peduncle_start_s: where the planar caudal peduncle begins (inside the body).
        fin_start_s: where the caudal fin starts widening.
        fin_full_s: where the caudal fin reaches its full height (= tail length).
        tail_tip_s: the rearmost point.
        peduncle_half_heights: half-heights at ``peduncle_start_s`` and ``fin_start_s``.
        fork_depth: depth of the caudal fork's notch at z = 0.
        tail_band: s interval of the dark tail line across the caudal fin.
        body_band_front_s: front end of the dark lateral body line.
        dorsal_fin: (s start, s end, height) of the notched dorsal fin.
        anal_fin: (s start, s end, height) of the anal fin.
        eye: (s, z, radius) of the eye.
        dorsal_notch: (centre, width, depth) of the notch between the spiny and soft dorsal
            fins, in units of the fin's length and relative height.
        fin_profile_power: fins' height profile sin(π u)^power (a rounded, steep-edged fin).
        blotch_period: period of the body line's blotches along s (a bass's lateral band is a
            row of merging blotches), and their darkness modulation.
        flank_stripes: None (the default: the bass, no stripes; every dive renders as it
            always has), or (angle, period) of dark stripes over the body's flank (a barred
            fish, e.g. a perch; issue 15's stripe-recovery test): the stripes' normal makes
            ``angle`` radians with s, turned towards z (down), so a fish swimming side-on to
            the right (+s = image right, z = image down) shows them at image orientation
            ``angle``, one swimming left at π − angle; the period is a fraction of L along
            that normal, and the dark third of each period (cos(2π u / period) > 1/2, u the
            flank point's coordinate along the normal) takes ``FishLook.band_darkness``.
    """

    body_front: RGB = (0.33, 0.07, 0.135)
    body_back_s: float = 0.40
    peduncle_start_s: float = -0.30
    fin_start_s: float = -0.42
    fin_full_s: float = -0.52
    tail_tip_s: float = -0.67
    peduncle_half_heights: tuple[float, float] = (0.06, 0.042)
    fork_depth: float = 0.075
    tail_band: tuple[float, float] = (-0.57, -0.52)
    body_band_front_s: float = 0.20
    dorsal_fin: RGB = (-0.24, 0.12, 0.075)
    anal_fin: RGB = (-0.28, -0.15, 0.05)
    eye: RGB = (0.24, -0.035, 0.022)
    dorsal_notch: RGB = (0.45, 0.08, 0.55)
    fin_profile_power: float = 0.7
    blotch_period: float = 0.1
    blotch_gain: float = 0.5
    flank_stripes: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.flank_stripes is not None and not (
                len(self.flank_stripes) == 2 and all(math.isfinite(v) for v in self.flank_stripes)
                and self.flank_stripes[1] > 0):
            raise ValueError("flank_stripes must be None or (angle rad, period > 0 as a fraction "
                             f"of L), got {self.flank_stripes}")


@dataclass(frozen=True)
class FishLook:
    """The fish's lit albedo (linear RGB) and shading.

    Attributes:
        back_rgb, flank_rgb, belly_rgb: countershading, dark back to pale belly.
        fin_rgb: fin albedo; dorsal and anal fins take ``mid_fin_gain`` of it.
        band_darkness: albedo factor inside the dark bands (body line, tail line).
        iris_rgb, pupil_rgb: the eye; the pupil's radius is ``pupil_frac`` of the eye's.
        belly_ramp, back_ramp: (offset, width) of the smoothsteps that blend the flank into
            belly and back over the normalised height −1 (back) … +1 (belly).
        shade: (ambient, facing, from-above) weights of the body's lighting (lit from above).
        caudal_shade: (base, ramp, offset, width) of the caudal fin's darkening towards its
            upper lobe.
    """

    back_rgb: RGB = (0.13, 0.18, 0.07)
    flank_rgb: RGB = (0.30, 0.36, 0.19)
    belly_rgb: RGB = (0.45, 0.46, 0.35)
    fin_rgb: RGB = (0.26, 0.32, 0.17)
    mid_fin_gain: float = 0.8
    band_darkness: float = 0.18
    iris_rgb: RGB = (0.40, 0.34, 0.12)
    pupil_rgb: RGB = (0.03, 0.03, 0.03)
    pupil_frac: float = 0.6
    belly_ramp: tuple[float, float] = (0.15, 0.6)
    back_ramp: tuple[float, float] = (0.1, 0.7)
    shade: RGB = (0.55, 0.30, 0.25)
    caudal_shade: tuple[float, float, float, float] = (0.9, 0.25, 0.2, 1.2)


#: The largemouth bass of the thesis's dives: olive back, brassy flank, pale belly.
BASS_LOOK = FishLook()


@dataclass(frozen=True)
class RenderSettings:
    """Sampling and animation of the ray caster.

    Attributes:
        supersample: rays per pixel along each axis for images up to ``supersample_width``
            columns (where the 0.7 cm body line is about two pixels wide) …
        supersample_wide: … and above (the line is wider there and rays cost more).
        supersample_width: the column count where the sampling drops.
        tail_beat_amplitude_rad, tail_beat_hz: the caudal fin yaws about the peduncle by ±15°
            at 2 Hz (a bass cruising: about two beats a second).
        side_on_max_angle_rad: ``side_on`` truth flag: within 30° of swimming straight across.
        reference_width: image width at which pixel sizes (blur, snow, weed) are given.
        roi_margin_px: the fish's ray-cast window extends this far beyond its projected box.
        pool_chunk_frames: frames a worker renders per task in ``make_dive(workers=N)``:
            enough to amortise a task's start (a renderer, a few ms) and the transfer, small
            enough that the few blocks in flight hold little memory (16 frames of 640×480 ≈
            15 MB).
        state_block_frames, state_blocks_kept: `DiveRenderer` computes the fish states of
            this many frames in one vectorised call (the per-call overhead of a few dozen
            small numpy operations, paid once a block), and keeps this many blocks per fish
            (frames come in order, or nearly so). Neither changes a pixel.
    """

    supersample: int = 3
    supersample_wide: int = 2
    supersample_width: int = 400
    tail_beat_amplitude_rad: float = math.radians(15.0)
    tail_beat_hz: float = 2.0
    side_on_max_angle_rad: float = math.radians(30.0)
    reference_width: int = 320
    roi_margin_px: float = 3.0
    pool_chunk_frames: int = 16
    state_block_frames: int = 256
    state_blocks_kept: int = 4


@dataclass(frozen=True)
class DiveSceneConfig:
    """The water scene of the dive presets (`fishtrack.synth.scenarios`). Distances in
    metres, pixel sizes at `RenderSettings.reference_width`.

    Attributes:
        glow_centre_u, glow_centre_v: ranges the glow patch's centre is drawn from, as
            fractions of the width and height (upper part of the view: light from above).
        veiling_texture_grid: (rows, cols) of the random grid the veiling texture is
            interpolated from (a few blobs across the view).
        flicker_gain, flicker_period_s: slow global brightness flicker of the veiling light.
        floor_horizon_frac: the sediment floor fills the view below this fraction of the height.
        floor_distance_m: (at the horizon, at the bottom row).
        floor_edge_frac: (offset, width) of the soft horizon's smoothstep, fractions of height.
        floor_texture_grid, floor_texture_gain: the floor's random brightness pattern.
        floor_rgb, weed_rgb, kelp_rgb: albedos.
        weed_min_count, weed_count: number of strands (at least, and per reference width).
        weed_base_u: range of strand base columns, fractions of the width (a little beyond).
        weed_height_frac: strand heights, fractions of the image height.
        weed_width_px: strand widths.
        weed_distance_m: strand distances from the camera.
        weed_sway_px, weed_sway_period_s: tip sway (grows with the square of the height).
        weed_wiggle_px, weed_wiggle_rows: the strands' static wiggle along their length.
        weed_taper: (top, floor) of the width factor ``clip(top − rel, floor, 1)``.
        weed_far_m: distance used for water attenuation where no strand is hit.
        weed_stripe: (base, amplitude, rows per radian) of the strands' dark stripes.
        kelp_distance_m, kelp_width_m: the "occluded" preset's kelp blade.
        kelp_sweep: how many image widths the blade sweeps across over the dive.
        kelp_wiggle_px, kelp_wiggle_rows: its static wiggle.
        kelp_rib: (base, amplitude) of its brighter midrib.
        snow_range_m: the snow box's forward range; lateral ±1 m is spread over the frustum by
            ``snow_spread`` (× forward distance).
        snow_velocity_sd_m_s: (forward, lateral, vertical) drift spread; snow sinks at
            ``snow_sink_m_s`` on average.
        snow_gain_range: per-particle brightness factors.
        snow_ref_distance_m: ``snow_brightness`` is the peak at this distance; brightness
            falls as 1/distance, floored at ``snow_min_falloff``.
        snow_near_m: particles nearer than this are out of focus and drawn as wide blobs.
        snow_sigma_px: blob standard deviations for in-focus and out-of-focus particles.
        snow_near_energy: out-of-focus blobs carry this fraction of an in-focus blob's light.
        snow_rgb: the particles' colour.
    """

    glow_centre_u: tuple[float, float] = (0.2, 0.8)
    glow_centre_v: tuple[float, float] = (0.0, 0.35)
    veiling_texture_grid: tuple[int, int] = (6, 8)
    flicker_gain: float = 0.02
    flicker_period_s: float = 3.7
    floor_horizon_frac: float = 0.70
    floor_distance_m: tuple[float, float] = (2.5, 1.0)
    floor_edge_frac: tuple[float, float] = (0.04, 0.08)
    floor_texture_grid: tuple[int, int] = (12, 16)
    floor_texture_gain: float = 0.25
    floor_rgb: RGB = (0.30, 0.30, 0.18)
    weed_rgb: RGB = (0.05, 0.12, 0.04)
    kelp_rgb: RGB = (0.10, 0.16, 0.06)
    weed_min_count: int = 8
    weed_count: int = 30
    weed_base_u: tuple[float, float] = (-0.05, 1.05)
    weed_height_frac: tuple[float, float] = (0.18, 0.45)
    weed_width_px: tuple[float, float] = (3.0, 7.0)
    weed_distance_m: tuple[float, float] = (1.0, 1.7)
    weed_sway_px: float = 6.0
    weed_sway_period_s: float = 3.0
    weed_wiggle_px: float = 3.0
    weed_wiggle_rows: float = 9.0
    weed_taper: tuple[float, float] = (1.2, 0.2)
    weed_far_m: float = 2.0
    weed_stripe: RGB = (0.75, 0.25, 2.5)
    kelp_distance_m: float = 0.45
    kelp_width_m: float = 0.07
    kelp_sweep: float = 1.6
    kelp_wiggle_px: float = 5.0
    kelp_wiggle_rows: float = 25.0
    kelp_rib: tuple[float, float] = (0.8, 0.2)
    snow_range_m: tuple[float, float] = (0.15, 3.0)
    snow_spread: float = 0.7
    snow_velocity_sd_m_s: RGB = (0.01, 0.02, 0.01)
    snow_sink_m_s: float = 0.015
    snow_gain_range: tuple[float, float] = (0.3, 1.0)
    snow_ref_distance_m: float = 0.3
    snow_min_falloff: float = 0.3
    snow_near_m: float = 0.5
    snow_sigma_px: tuple[float, float] = (0.7, 1.8)
    snow_near_energy: float = 0.8
    snow_rgb: RGB = (0.9, 1.0, 0.95)


@dataclass(frozen=True)
class DiveConfig:
    """All of the dive renderer's scene numbers (see the module docstring)."""

    proportions: FishProportions = field(default_factory=FishProportions)
    look: FishLook = field(default_factory=FishLook)
    render: RenderSettings = field(default_factory=RenderSettings)
    scene: DiveSceneConfig = field(default_factory=DiveSceneConfig)


DEFAULT_DIVE_CONFIG = DiveConfig()
