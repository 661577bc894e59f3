"""The synthetic dive renderer: a largemouth-bass-like fish seen through murky water.

`DiveRenderer` puts the parts together per frame: the water scene (`fishtrack.synth.scene`),
one or two ray-cast fish (`fishtrack.synth.fish`) z-buffered with the kelp occluder, water
between camera and fish, marine snow, blur and sensor noise, and the frame's ground truth
(`fishtrack.synth.truth`). Each pixel is supersampled (``RenderSettings.supersample``² rays
through the pinhole, eq. 5.8) over the fish's image-space bounding box; the hit's lit albedo
J at distance r along the ray is seen as ``J·exp(−β r) + B·(1 − exp(−β r))``.

The scene numbers are `fishtrack.core.config.synthetic_dive.DiveConfig`; its defaults reproduce the
dives bit for bit as they were before the split (issue 17).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..core.config.camera import CameraIntrinsics, FishPrior
from ..core.config.synthetic_dive import DEFAULT_DIVE_CONFIG, DiveConfig
from .fish import (
    FishGeometry,
    FishPose,
    fish_axes,
    fish_bbox_points,
    fish_points,
    render_fish,
    supersample_for,
)
from .scenarios import Scenario
from .scene import DiveScene
from .trajectory import FishState, FishTrajectory
from .truth import FrameTruth, blank_truth_row, truth_row

def _covers_half(hits: np.ndarray, ph: int, pw: int, S: int) -> np.ndarray:
    """(ph, pw) bool: at least half of each pixel's S × S supersamples are True (the count
    compared as an integer: the same as the mean ≥ 0.5)."""
    return 2 * hits.reshape(ph, S, pw, S).sum(axis=(1, 3)) >= S * S


def _block_mean(seen: np.ndarray, S: int) -> np.ndarray:
    """(ph, pw, 3) mean of each S × S block of *seen* (ph·S, pw·S, 3), bit for bit
    ``seen.reshape(ph, S, pw, S, 3).mean(axis=(1, 3))``: the same sums in the same order
    (block row by block row), from strided views instead of a reduction over two axes."""
    total = seen[0::S, 0::S].copy()
    for i in range(S):
        for j in range(S):
            if i or j:
                total += seen[i::S, j::S]
    return total / (S * S)


def _add_snow(img: np.ndarray, snow: np.ndarray, snow_rgb: np.ndarray) -> None:
    """``img += snow[..., None] * snow_rgb`` (float64) in place, only where *snow* is not
    zero: adding 0 leaves a pixel as it was. *img* must be C-contiguous."""
    lit = np.flatnonzero(snow)
    flat = img.reshape(-1, 3)
    if not np.shares_memory(flat, img):
        raise ValueError("img must be C-contiguous")
    flat[lit] = flat[lit] + snow.ravel()[lit][:, None].astype(np.float64) * snow_rgb


__all__ = ["SUPERSAMPLE", "supersample_for", "FishGeometry", "FishPose", "FrameTruth",
           "DiveRenderer", "fish_axes", "SIDE_ON_MIN_ABS_SIN"]

#: Rays per pixel along each axis for narrow images (`RenderSettings.supersample`).
SUPERSAMPLE = DEFAULT_DIVE_CONFIG.render.supersample
#: side_on: |sin(heading)| > cos(30°), i.e. the fish swims within 30° of straight across.
SIDE_ON_MIN_ABS_SIN = math.cos(DEFAULT_DIVE_CONFIG.render.side_on_max_angle_rad)


class DiveRenderer:
    """Render the frames and ground truth of one synthetic dive.

    Args:
        scenario: a `Scenario` preset.
        camera: `CameraIntrinsics` of the synthetic camera.
        fish: the `FishPrior` whose sizes the rendered fish has.
        seed: integer seed: everything random (trajectories, water texture, snow, noise)
            derives from it, per frame, so frame k is the same however it is reached.
        seconds: dive length (the occluder's sweep is timed by it).
        fps: frame rate, Hz.
        config: the scene numbers (`DiveConfig`); the default is the thesis's bass in
            green lake water.
        target_fish: False renders the scene without the target fish (a no-fish dive:
            the same water, snow, weed and second fish, the truth row's fish columns blank
            and ``visible`` 0), to measure how often a detector reports a fish that is not
            there.
    """

    def __init__(self, scenario: Scenario, camera: CameraIntrinsics, fish: FishPrior,
                 seed: int, seconds: float, fps: float,
                 config: DiveConfig = DEFAULT_DIVE_CONFIG, *, target_fish: bool = True):
        self.scenario = scenario
        self.target_fish = bool(target_fish)
        self.camera = camera
        self.fish = fish
        self.seed = int(seed)
        self.seconds = float(seconds)
        self.fps = float(fps)
        self.config = config
        settings = config.render
        self.geometry = FishGeometry.from_prior(fish, config.proportions)
        self.trajectory: FishTrajectory = scenario.primary_trajectory(self.seed)
        self.second: FishTrajectory | None = scenario.second_trajectory(self.seed)
        self.scale = camera.width / settings.reference_width
        self.S = supersample_for(camera.width, settings)
        self._side_on_min_abs_sin = math.cos(settings.side_on_max_angle_rad)
        H, W = camera.height, camera.width
        rng = np.random.default_rng([self.seed, 0x5EED, 1])
        self.scene = DiveScene(scenario, camera, self.seed, self.seconds, self.trajectory,
                               rng, self.scale, config.scene)
        self.veiling = self.scene.veiling
        self.beta = self.scene.beta
        # Ray slopes (u − cx) / f and (v − cy) / f of every supersample column and row;
        # the ray through supersample (r, c) is (1, _ray_x[c], _ray_y[r]).
        S = self.S
        us = (np.arange(W * S) + 0.5) / S - 0.5
        vs = (np.arange(H * S) + 0.5) / S - 0.5
        self._ray_x = (us - camera.cx) / camera.focal_px
        self._ray_y = (vs - camera.cy) / camera.focal_px
        self._beat_phase = rng.uniform(0.0, 2 * math.pi, 2)
        self.scene.draw_seaweed(rng)
        self._states: dict[tuple[int, int], FishState] = {}
        self._snow_rgb = np.array(config.scene.snow_rgb)
        if scenario.occluder:
            # The water between the camera and the kelp blade, per pixel: the same every frame.
            self._kelp_trans = np.exp(-self.beta * config.scene.kelp_distance_m * np.sqrt(
                1.0 + self._ray_at_pixels_sq()))

    # ------------------------------------------------------------------ fish placement
    def _state(self, which: int, index: int) -> FishState:
        """Fish *which*'s state at frame *index* (time index / fps), from a per-dive table
        filled `RenderSettings.state_block_frames` frames at a time: one vectorised
        `FishTrajectory.state` call gives bit for bit the rows of one call per frame."""
        settings = self.config.render
        traj = self.trajectory if which == 0 else self.second
        block, row = divmod(index, settings.state_block_frames)
        key = (which, block)
        table = self._states.get(key)
        if table is None:
            first = block * settings.state_block_frames
            table = traj.state(np.arange(first, first + settings.state_block_frames) / self.fps)
            if len(self._states) >= settings.state_blocks_kept:
                self._states.pop(next(iter(self._states)))
            self._states[key] = table
        return FishState(*(field[row:row + 1] for field in table))

    def _pose(self, which: int, index: int, t: float) -> tuple[FishPose, FishState]:
        st = self._state(which, index)
        settings = self.config.render
        beat = settings.tail_beat_amplitude_rad * math.sin(
            2 * math.pi * settings.tail_beat_hz * t + self._beat_phase[which])
        return FishPose(st.position_m[0], float(st.heading_rad[0]), float(st.pitch_rad[0]),
                        beat), st

    def _roi(self, pts_cam: np.ndarray, margin_px: float | None = None):
        """Supersampled-grid ROI (r0, r1, c0, c1) covering the projected points, or None."""
        if margin_px is None:
            margin_px = self.config.render.roi_margin_px
        if np.any(pts_cam[:, 0] <= 0.05):
            return None
        uv = self.camera.project(pts_cam)
        S = self.S
        W, H = self.camera.width, self.camera.height
        c0 = int(math.floor((uv[:, 0].min() - margin_px + 0.5) * S))
        c1 = int(math.ceil((uv[:, 0].max() + margin_px + 0.5) * S))
        r0 = int(math.floor((uv[:, 1].min() - margin_px + 0.5) * S))
        r1 = int(math.ceil((uv[:, 1].max() + margin_px + 0.5) * S))
        # Align to whole pixels so the ROI downsamples exactly.
        c0, r0 = max(0, (c0 // S) * S), max(0, (r0 // S) * S)
        c1, r1 = min(W * S, -(-c1 // S) * S), min(H * S, -(-r1 // S) * S)
        if c1 <= c0 or r1 <= r0:
            return None
        return r0, r1, c0, c1

    def _dirs(self, roi) -> np.ndarray:
        r0, r1, c0, c1 = roi
        xs = self._ray_x[c0:c1]
        ys = self._ray_y[r0:r1]
        d = np.empty((r1 - r0, c1 - c0, 3))
        d[..., 0] = 1.0
        d[..., 1] = xs[None, :]
        d[..., 2] = ys[:, None]
        return d

    # ------------------------------------------------------------------ one frame
    def render(self, index: int) -> tuple[np.ndarray, FrameTruth]:
        """Render frame *index* (time index / fps).

        Returns:
            (image (H, W, 3) uint8 RGB, `FrameTruth`).
        """
        t = index / self.fps
        cam = self.camera
        H, W, S = cam.height, cam.width, self.S
        geom = self.geometry
        img = self.scene.background(t)                                  # (H, W, 3)
        pose, state = self._pose(0, index, t)
        kelp = self.scenario.occluder
        if kelp:
            self._draw_kelp(img, t, state.position_m)
        corners = fish_bbox_points(geom)
        fishes = [(pose, self._roi(fish_points(pose, corners)) if self.target_fish else None)]
        if self.second is not None:
            pose2, _ = self._pose(1, index, t)
            fishes.append((pose2, self._roi(fish_points(pose2, corners))))
        full_mask = np.zeros((H, W), bool)
        vis_mask = np.zeros((H, W), bool)
        if any(roi is not None for _, roi in fishes):
            self._draw_fish(img, t, fishes, state.position_m, full_mask, vis_mask)
        water = self.scenario.water
        # Whole-frame stages in float32 (8-bit output; halves the memory traffic). The snow
        # is added only where it is not zero (adding 0 leaves a pixel as it was).
        snow = self.scene.snow_intensity(t)
        if snow is not None:
            _add_snow(img, snow, self._snow_rgb)
        img = img.astype(np.float32)
        sigma = water.blur_sigma_px * self.scale
        if sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        rng = np.random.default_rng([self.seed, 0x5EED, 2, index])
        noise = np.clip(img, 0, 1)
        noise *= np.float32(water.shot_noise)
        noise += np.float32(water.read_noise ** 2)
        np.sqrt(noise, out=noise)                                       # the noise's sd
        noise *= rng.standard_normal(img.shape, dtype=np.float32)
        img += noise
        img *= np.float32(255.0)
        np.rint(img, out=img)
        np.clip(img, 0, 255, out=img)
        image = img.astype(np.uint8)
        row = self._truth_row(index, t, pose, state, full_mask, vis_mask)
        if not self.target_fish:
            row = blank_truth_row(row)
        return image, FrameTruth(row, vis_mask)

    def _draw_kelp(self, img: np.ndarray, t: float, target_m: np.ndarray) -> None:
        """Lay the kelp blade over *img* in place, at pixel resolution with analytic edge
        coverage (the fish's supersampled window redoes it per supersample). Only the
        columns the blade covers in some row are computed: elsewhere its coverage is 0 and
        the pixel stays as it is."""
        W = self.camera.width
        rows = np.arange(self.camera.height, dtype=np.float64)
        centre = self.scene.kelp_centre(t, rows, target_m)
        reach = self.scene.kelp_half_width_px + 0.5 + 1.0
        c0 = max(0, int(math.floor(centre.min() - reach)))
        c1 = min(W, int(math.ceil(centre.max() + reach)) + 1)
        if c1 <= c0:
            return
        cover, rgb = self.scene.kelp(t, np.arange(W, dtype=np.float64)[c0:c1], rows,
                                     antialias=True, target_m=target_m)
        trans = self._kelp_trans[:, c0:c1]
        seen = rgb * trans + self.veiling[:, c0:c1] * (1.0 - trans)
        img[:, c0:c1] = cover[..., None] * seen + (1.0 - cover[..., None]) * img[:, c0:c1]

    def _draw_fish(self, img: np.ndarray, t: float, fishes: list, target_m: np.ndarray,
                   full_mask: np.ndarray, vis_mask: np.ndarray) -> None:
        """Ray-cast the fish (and the kelp, where it crosses them) into *img* and the masks,
        in place: a z-buffer on the supersampled grid over the union of the fish ROIs, water
        between the camera and each hit, each pixel the mean of its supersamples."""
        S, geom = self.S, self.geometry
        rois = [r for _, r in fishes if r is not None]
        R0 = min(r[0] for r in rois)
        R1 = max(r[1] for r in rois)
        C0 = min(r[2] for r in rois)
        C1 = max(r[3] for r in rois)
        shape = (R1 - R0, C1 - C0)
        active = [(k, p, roi) for k, (p, roi) in enumerate(fishes) if roi is not None]
        albedo_gain = self.scenario.water.fish_albedo_gain
        if len(active) == 1:   # one fish: its layer is the z-buffer
            k, p, roi = active[0]
            layer = render_fish(geom, p, self._dirs(roi), albedo_gain, self.config.look)
            depth, rgb = layer.depth, layer.rgb
            owner = np.where(layer.hit, k, -1).astype(np.int8)
            target_full = layer.hit if k == 0 else np.zeros(shape, bool)
        else:
            depth = np.full(shape, np.inf)
            rgb = np.zeros(shape + (3,))
            owner = np.full(shape, -1, np.int8)
            target_full = np.zeros(shape, bool)
            for k, p, roi in active:
                r0, r1, c0, c1 = roi
                layer = render_fish(geom, p, self._dirs(roi), albedo_gain, self.config.look)
                sl = (slice(r0 - R0, r1 - R0), slice(c0 - C0, c1 - C0))
                closer = layer.depth < depth[sl]
                depth[sl][closer] = layer.depth[closer]
                rgb[sl][closer] = layer.rgb[closer]
                owner[sl][closer] = k
                if k == 0:
                    target_full[sl] = layer.hit
        if self.scenario.occluder:
            us = (np.arange(C0, C1) + 0.5) / S - 0.5
            vs = (np.arange(R0, R1) + 0.5) / S - 0.5
            offset = self.scene.kelp_offset(t, us, vs, target_m)
            kelp_d = self.config.scene.kelp_distance_m
            closer = (np.abs(offset) <= self.scene.kelp_half_width_px) & (kelp_d < depth)
            depth[closer] = kelp_d
            rgb[closer] = self.scene.kelp_albedo(offset[closer])
            owner[closer] = 9   # any label but a fish's index
        hit = np.isfinite(depth)
        hit_r, hit_c = np.nonzero(hit)
        pr0, pr1, pc0, pc1 = R0 // S, R1 // S, C0 // S, C1 // S
        ph, pw = pr1 - pr0, pc1 - pc0
        # Water between the camera and the hit: distance along the ray; only the rays that
        # hit something (the others show the background).
        rr = self._ray_x[C0 + hit_c] ** 2 + self._ray_y[R0 + hit_r] ** 2
        dist = depth[hit] * np.sqrt(1.0 + rr)
        trans = np.exp(-dist[:, None] * self.beta)
        veil = self.veiling[pr0 + hit_r // S, pc0 + hit_c // S]
        seen = np.repeat(np.repeat(img[pr0:pr1, pc0:pc1], S, 0), S, 1)
        seen[hit] = rgb[hit] * trans + veil * (1.0 - trans)
        img[pr0:pr1, pc0:pc1] = _block_mean(seen, S)
        full_mask[pr0:pr1, pc0:pc1] = _covers_half(target_full, ph, pw, S)
        vis_mask[pr0:pr1, pc0:pc1] = _covers_half(owner == 0, ph, pw, S)

    def _ray_at_pixels_sq(self) -> np.ndarray:
        """(H, W, 1) squared lateral ray slopes at pixel centres: |d|² − 1."""
        cam = self.camera
        u = (np.arange(cam.width) - cam.cx) / cam.focal_px
        v = (np.arange(cam.height) - cam.cy) / cam.focal_px
        return (u[None, :] ** 2 + v[:, None] ** 2)[..., None]

    def _truth_row(self, index: int, t: float, pose: FishPose, state: FishState,
                   full_mask: np.ndarray, vis_mask: np.ndarray) -> dict:
        return truth_row(self.camera, self.geometry, self.fish, index, t, pose, state,
                         full_mask, vis_mask, self._side_on_min_abs_sin)
