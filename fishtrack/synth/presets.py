"""Tracking presets: synthetic sequences that look like real footage (issue 11).

Each preset is a frozen `TrackingPreset`: a textured natural background, a camera that pans
and shakes (a known homography per frame), a target fish on a scripted path and similar fish
that cross it. `fishtrack.synth.tracking_sequence` renders one; ``fishtrack synth OUT
--scenario NAME`` writes one to disk.

Presets (`TRACKING_PRESETS`):

- ``aquarium_pan``: a hand-held camera pans slowly over a rock wall (gravel and brick
  photographs, dark branches across it) in teal water and shakes; five similar silvery fish;
  the target swims diagonally (most of its box is rock), four others cross its path, it
  leaves the frame at the top right (about 2.4 s) and comes back (about 3.1 s).
- ``aquarium_crossing``: the same wall, an almost still camera; the target wanders on a
  diagonal loop in view while four similar fish cross it, in front of and behind it.
- ``seagrass_approach``: a fixed camera over a waving seagrass bed; the target swims towards
  the camera, its box growing ×2 in 2 s for 3 s, then turns away and leaves the frame on the
  left; three other fish cross.
- ``handheld_shake``: strong shake, roll and perspective wobble with long exposures (motion
  blur) over a brick-dominated wall; four fish; the target leaves the frame on the left and
  comes back.

Units: positions are fractions of the image (x of the width, y of the height), under the
camera's *nominal* motion (pan, zoom and roll without shake), so a preset looks the same at
640×360 and 1920×1080; pixel amounts are given at `REFERENCE_WIDTH` and scaled with the width.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..core.config.camera import FishPrior
from ..core.config.synthetic_dive import FishLook, FishProportions

__all__ = ["CameraMotion", "FishPath", "Distractors", "TrackingWater", "WallLook",
           "TrackingPreset", "TRACKING_PRESETS", "get_tracking_preset", "REFERENCE_WIDTH",
           "SILVER_LOOK", "TROUT_PROPORTIONS", "SIZE_RANGE", "SequenceRender"]

#: Image width at which the presets' pixel amounts (shake, blur, speeds) are given.
REFERENCE_WIDTH = 640

#: Smallest and largest (width, height) a preset renders at. The presets are designed for
#: 640×360 … 1920×1080; smaller sizes serve fast tests, larger ones are allowed.
SIZE_RANGE = ((160, 90), (3840, 2160))

Pair = tuple[float, float]


@dataclass(frozen=True)
class CameraMotion:
    """The camera's motion, as a homography of the background plane per frame.

    Nominal motion: the view pans at ``pan_px_s`` (image pixels per second: background points
    move the opposite way), zooms at ``zoom_per_s`` (relative, per second) and rolls at
    ``roll_deg_s``, all about the image centre. Shake on top: translation, roll and a
    perspective wobble, each a sum of `shake_terms` seeded sinusoids with frequencies drawn
    from ``shake_hz`` (a hand-held camera's tremor and sway).

    Attributes:
        pan_px_s: (x, y) pan speed, pixels per second at `REFERENCE_WIDTH`.
        zoom_per_s: relative zoom rate (0.02 = 2 % larger per second).
        roll_deg_s: roll rate, degrees per second.
        shake_px: translation shake amplitude per axis, pixels at `REFERENCE_WIDTH`.
        shake_roll_deg: roll shake amplitude, degrees.
        shake_tilt: perspective wobble: the homography's h20, h21 reach ``shake_tilt / width``
            (0.02 moves a corner by about 1 % of the width).
        shake_hz: band the shake frequencies are drawn from, Hz.
        shake_terms: sinusoids per shake component.
        exposure: fraction of the frame interval the shutter is open: motion blur spans the
            image motion over that time (0 disables motion blur).
    """

    pan_px_s: Pair = (0.0, 0.0)
    zoom_per_s: float = 0.0
    roll_deg_s: float = 0.0
    shake_px: float = 0.0
    shake_roll_deg: float = 0.0
    shake_tilt: float = 0.0
    shake_hz: Pair = (0.8, 3.5)
    shake_terms: int = 3
    exposure: float = 0.5


@dataclass(frozen=True)
class FishPath:
    """A scripted fish: a closed loop of waypoints visited in turn (a smooth cubic through
    them, its tangents limited so that it never doubles back between two waypoints), facing
    where it swims.

    Attributes:
        waypoints: (x, y) image fractions under the nominal camera; points outside [0, 1]
            take the fish out of the frame.
        durations_s: time from each waypoint to the next (the last one back to the first).
        length: fish length (snout to tail tip) as a fraction of the image width.
        growth_per_s: the length is multiplied by 2^(growth_per_s · min(t, growth_s)):
            0.5 doubles it in 2 s (a fish swimming towards the camera).
        growth_s: how long the growth lasts.
        depth: drawing order and water haze, 0 (far, hazier) … 1 (near, clearer).
    """

    waypoints: tuple[Pair, ...]
    durations_s: tuple[float, ...]
    length: float = 0.16
    growth_per_s: float = 0.0
    growth_s: float = 0.0
    depth: float = 0.5

    def __post_init__(self) -> None:
        if len(self.waypoints) < 3 or len(self.durations_s) != len(self.waypoints):
            raise ValueError("a FishPath needs at least 3 waypoints and one duration each, "
                             f"got {len(self.waypoints)} and {len(self.durations_s)}")
        if min(self.durations_s) <= 0 or self.length <= 0:
            raise ValueError("FishPath durations and length must be positive")


@dataclass(frozen=True)
class Distractors:
    """Similar fish that cross the target's path.

    Fish k passes the point where the target is at ``crossing_times_s[k]`` (offset sideways
    by up to ``offset`` of its length, drawn), swimming at an angle to the target's heading
    drawn from ``angle_deg`` (either side), at a speed drawn from ``speed`` (image widths per
    second), and turns back far outside the frame (``turn_distance`` image widths from its
    crossing point), so it crosses again and again in long sequences.

    Attributes:
        crossing_times_s: one per fish.
        length: range of their lengths, as a fraction of the target's (similar fish).
        angle_deg: range of the crossing angle to the target's heading.
        speed: range of speeds, image widths per second.
        offset: range of the sideways offset at the crossing, fraction of their length.
        depths: each fish's `FishPath.depth` (0 far … 1 near; nearer than the target's
            passes in front of it).
        turn_distance: where a fish turns back, image widths from its crossing point.
    """

    crossing_times_s: tuple[float, ...] = ()
    length: Pair = (0.85, 1.15)
    angle_deg: Pair = (50.0, 130.0)
    speed: Pair = (0.22, 0.38)
    offset: Pair = (0.0, 0.3)
    depths: tuple[float, ...] = ()
    turn_distance: float = 1.6

    def __post_init__(self) -> None:
        if len(self.depths) != len(self.crossing_times_s):
            raise ValueError("Distractors needs one depth per crossing time")


@dataclass(frozen=True)
class TrackingWater:
    """Water between the camera and the scene, and the sensor.

    Attributes:
        veil_rgb: veiling (backscatter) light, linear RGB (teal in an aquarium).
        veil_top_gain: the veiling light is this much brighter at the top row than at the
            middle (daylight from above).
        wall_transmission: fraction of the background's light reaching the camera.
        fish_transmission: (far, near) fraction of a fish's light reaching the camera, by
            its `FishPath.depth`.
        fish_gain: brightness of the fish's lit albedo (silvery fish catch the light).
        vignette: relative darkening at the image corners.
        blur_sigma_px: optical blur, pixels at `REFERENCE_WIDTH`.
        noise_sd: sensor noise standard deviation, [0, 1] units.
    """

    veil_rgb: tuple[float, float, float] = (0.06, 0.32, 0.40)
    veil_top_gain: float = 0.35
    wall_transmission: float = 0.75
    fish_transmission: Pair = (0.55, 0.85)
    fish_gain: float = 1.0
    vignette: float = 0.25
    blur_sigma_px: float = 0.4
    noise_sd: float = 0.012


@dataclass(frozen=True)
class WallLook:
    """The background plane: photographs mixed into a rock wall or a seagrass bed.

    Attributes:
        kind: "rock_wall" (a wall the camera looks at) or "seagrass" (a bed seen from the
            side, open water above it, waving).
        textures: (skimage texture name, weight, tile size as a fraction of the width); a
            name may come twice, at a coarse and a fine scale.
        rock_rgb, moss_rgb: albedo of bare rock and of moss/algae patches (linear RGB).
        moss_cover: fraction of the wall under moss (mixed by a smooth random map).
        relief: contrast of the large-scale shading (slabs and shadowed hollows): the
            shading is exp(relief · smooth noise), so hollows go deep.
        contrast: contrast of the photographs' fine texture (1 = ±20 % standard deviation).
        branches: dark branches drawn across the wall (like the real aquarium's).
        branch_width: their width, fraction of the image width.
        branch_rgb: their albedo.
        grass_top: (seagrass) the bed's top edge, fraction of the height.
        sway_px: (seagrass) amplitude of the waving, pixels at `REFERENCE_WIDTH`.
        sway_period_s: (seagrass) period of the waving.
        sway_wavelength: (seagrass) wavelength of the waving across the bed, fraction of the
            width.
    """

    kind: str = "rock_wall"
    textures: tuple[tuple[str, float, float], ...] = (("gravel", 0.45, 0.9),
                                                      ("brick", 0.3, 1.8),
                                                      ("gravel", 0.35, 0.2))
    rock_rgb: tuple[float, float, float] = (0.08, 0.23, 0.31)
    moss_rgb: tuple[float, float, float] = (0.12, 0.24, 0.14)
    moss_cover: float = 0.35
    relief: float = 0.9
    contrast: float = 2.2
    branches: int = 2
    branch_width: float = 0.05
    branch_rgb: tuple[float, float, float] = (0.12, 0.10, 0.08)
    grass_top: float = 0.35
    sway_px: float = 4.0
    sway_period_s: float = 2.6
    sway_wavelength: float = 0.35

    def __post_init__(self) -> None:
        if self.kind not in ("rock_wall", "seagrass"):
            raise ValueError(f"WallLook.kind must be 'rock_wall' or 'seagrass', got {self.kind!r}")


@dataclass(frozen=True)
class SequenceRender:
    """How a tracking sequence is rendered (not what it shows).

    Attributes:
        sprite_length_px: bounds of the fish sprite's length, pixels: fish larger than the
            cap are warped up from it (a little soft; the render's blur hides it); a sprite
            costs about length² rays per phase.
        sprite_phases: tail-beat phases pre-rendered per sprite.
        beat_amplitude_deg: the caudal fin's yaw amplitude.
        mask_level: the alpha at which a pixel belongs to a fish's mask (half covered).
        fish_gain_range: similar, not identical fish: each one's brightness is the
            preset's times a factor drawn from this range.
        canvas_margin: background canvas beyond what the camera sees, fraction of the width.
        fine_sd: standard deviation of the mixed photographs' fine texture before
            `WallLook.contrast` (mixing photographs must not flatten them).
        domain_warp: amplitude of the texture's smooth random displacement (it breaks the
            mirror tiling's straight symmetry lines), fraction of the width.
        moss_edge: softness of the moss patches' edges (units of the smooth noise's range).
        display_gamma: gamma of the written video (the scene is rendered in linear light).
        noise_pad_px: sensor noise is cropped at a per-frame offset from two fields drawn
            once, this much larger than the frame (a fresh draw per frame cost more than the
            rest of the frame).
        sway_grid_step: the seagrass's waving is computed on a grid this many pixels apart.
    """

    sprite_length_px: tuple[int, int] = (24, 320)
    sprite_phases: int = 6
    beat_amplitude_deg: float = 18.0
    mask_level: float = 0.5
    fish_gain_range: Pair = (0.9, 1.1)
    canvas_margin: float = 0.06
    fine_sd: float = 0.2
    domain_warp: float = 0.05
    moss_edge: float = 0.08
    display_gamma: float = 2.2
    noise_pad_px: int = 64
    sway_grid_step: int = 8


#: Trout-like fish (the real aquarium's): dark grey back, pinkish-grey flank, a faint band.
SILVER_LOOK = FishLook(
    back_rgb=(0.22, 0.24, 0.26), flank_rgb=(0.50, 0.46, 0.46), belly_rgb=(0.68, 0.66, 0.64),
    fin_rgb=(0.38, 0.35, 0.34), band_darkness=0.8, iris_rgb=(0.45, 0.40, 0.30),
    shade=(0.60, 0.30, 0.25),
)
#: A slimmer body than the bass's (salmonid) tapering into a slender peduncle, a low dorsal
#: fin, a forked tail without the bass's dark tail band.
TROUT_PROPORTIONS = FishProportions(
    body_front=(0.33, 0.055, 0.10), body_back_s=0.47, peduncle_half_heights=(0.045, 0.03),
    fin_start_s=-0.46, fin_full_s=-0.58, fork_depth=0.07, tail_band=(-0.585, -0.58),
    dorsal_fin=(-0.12, 0.06, 0.05), anal_fin=(-0.32, -0.20, 0.04), eye=(0.25, -0.025, 0.018),
)


@dataclass(frozen=True)
class TrackingPreset:
    """A tracking sequence preset (see the module docstring).

    Attributes:
        name: preset name.
        description: one line for ``--help`` and the README.
        camera: `CameraMotion`.
        target: the target's `FishPath`.
        distractors: `Distractors` crossing it.
        wall: `WallLook`.
        water: `TrackingWater`.
        look, proportions: the fish's appearance (all fish alike: similar fish).
        fish_prior: its tail height and body-line width (a trout's tail is lower than the
            bass's); only the proportions to its length matter in the image.
        tail_beat_hz: tail beats per second.
        fps: frame rate of the rendered sequence.
        min_visible_fraction: a fish is ``visible`` in the truth where at least this
            fraction of its silhouette is in the frame and not hidden by a nearer fish (a
            sliver at the border or behind another fish is not followable).
        render: `SequenceRender`, how it is rendered.
    """

    name: str
    description: str
    camera: CameraMotion
    target: FishPath
    distractors: Distractors = field(default_factory=Distractors)
    wall: WallLook = field(default_factory=WallLook)
    water: TrackingWater = field(default_factory=TrackingWater)
    look: FishLook = SILVER_LOOK
    proportions: FishProportions = TROUT_PROPORTIONS
    fish_prior: FishPrior = FishPrior(tail_length_m=0.065, body_line_width_m=0.005)
    tail_beat_hz: float = 2.5
    fps: float = 30.0
    min_visible_fraction: float = 0.3
    render: SequenceRender = field(default_factory=SequenceRender)

    @property
    def n_fish(self) -> int:
        """The target and its distractors."""
        return 1 + len(self.distractors.crossing_times_s)


# The target's diagonal path in the aquarium: up and to the right, out at the top right,
# back in from the right, down and back to the start.
_AQUARIUM_TARGET = FishPath(
    waypoints=((0.20, 0.80), (0.45, 0.52), (0.72, 0.24), (1.14, -0.12), (1.18, 0.40),
               (0.80, 0.70), (0.08, 0.93)),
    durations_s=(0.9, 0.8, 0.7, 0.7, 0.6, 1.2, 1.0),
    length=0.16, depth=0.5,
)

TRACKING_PRESETS: dict[str, TrackingPreset] = {
    p.name: p
    for p in (
        TrackingPreset(
            name="aquarium_pan",
            description="hand-held pan over a rock wall, 5 similar fish crossing, diagonal "
                        "target leaving and re-entering the frame",
            camera=CameraMotion(pan_px_s=(22.0, -6.0), zoom_per_s=0.01, shake_px=1.5,
                                shake_roll_deg=0.25, shake_tilt=0.01, exposure=0.5),
            target=_AQUARIUM_TARGET,
            distractors=Distractors(crossing_times_s=(0.45, 1.1, 1.75, 3.6),
                                    depths=(0.3, 0.7, 0.3, 0.7)),
        ),
        TrackingPreset(
            name="aquarium_crossing",
            description="almost still camera over a rock wall, 4 similar fish crossing the "
                        "diagonal target in front of and behind it",
            camera=CameraMotion(pan_px_s=(4.0, 0.0), shake_px=0.8, shake_roll_deg=0.1,
                                exposure=0.4),
            target=FishPath(
                waypoints=((0.25, 0.72), (0.50, 0.45), (0.72, 0.25), (0.62, 0.55),
                           (0.40, 0.75)),
                durations_s=(1.0, 0.9, 1.0, 1.0, 1.0), length=0.17, depth=0.5),
            distractors=Distractors(crossing_times_s=(0.5, 1.2, 1.9, 2.8),
                                    depths=(0.8, 0.2, 0.8, 0.2), offset=(0.0, 0.15)),
        ),
        TrackingPreset(
            name="seagrass_approach",
            description="fixed camera over waving seagrass, the target swims towards the "
                        "camera (box x2 in 2 s) and away out of the frame",
            camera=CameraMotion(shake_px=0.5, shake_roll_deg=0.05, exposure=0.5),
            # W5, W0, W1, W2 are collinear: the approach (W0 -> W1) keeps its heading.
            target=FishPath(
                waypoints=((0.36, 0.60), (0.44, 0.54), (0.50, 0.495), (0.35, 0.25),
                           (-0.45, 0.30), (-0.28, 1.08)),
                durations_s=(2.4, 1.0, 1.2, 1.4, 1.2, 2.0),
                length=0.14, growth_per_s=0.5, growth_s=3.0, depth=0.5),
            distractors=Distractors(crossing_times_s=(0.8, 1.8, 2.8),
                                    depths=(0.3, 0.7, 0.3)),
            wall=WallLook(kind="seagrass", textures=(("grass", 0.8, 0.5), ("gravel", 0.2, 0.6)),
                          rock_rgb=(0.08, 0.20, 0.09), moss_rgb=(0.13, 0.25, 0.09),
                          moss_cover=0.5, relief=0.35, branches=0),
            water=TrackingWater(veil_rgb=(0.12, 0.38, 0.42), wall_transmission=0.6),
        ),
        TrackingPreset(
            name="handheld_shake",
            description="strong hand-held shake and motion blur over a brick-like wall, 4 "
                        "fish, target leaving and re-entering on the left",
            camera=CameraMotion(pan_px_s=(-15.0, 5.0), shake_px=4.0, shake_roll_deg=0.6,
                                shake_tilt=0.03, shake_hz=(1.0, 5.0), exposure=0.8),
            target=FishPath(
                waypoints=((0.70, 0.35), (0.45, 0.55), (0.18, 0.72), (-0.20, 0.70),
                           (-0.18, 0.30), (0.20, 0.25), (0.50, 0.20)),
                durations_s=(0.9, 0.9, 0.8, 0.7, 0.7, 0.9, 1.0),
                length=0.15, depth=0.5),
            distractors=Distractors(crossing_times_s=(0.4, 1.1, 1.8),
                                    depths=(0.3, 0.7, 0.7)),
            wall=WallLook(textures=(("brick", 0.5, 0.7), ("gravel", 0.3, 0.4),
                                    ("gravel", 0.2, 0.15)), branches=1,
                          moss_cover=0.3),
        ),
    )
}


def get_tracking_preset(name: str) -> TrackingPreset:
    """Look up a tracking preset by name.

    Raises:
        ValueError: unknown name (the message lists the presets).
    """
    try:
        return TRACKING_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown tracking preset {name!r}; choose one of "
                         f"{sorted(TRACKING_PRESETS)}") from None
