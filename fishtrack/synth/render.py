"""Renderer for synthetic dives: a largemouth-bass-like fish seen through murky water.

The fish (fish-local coordinates: s forward along the body towards the snout, l lateral,
z down; origin at the **body centre**, the centre of the body ellipsoid):

- body: two half-ellipsoids sharing their s = 0 cross-section, semi-axes (0.33 L, 0.07 L,
  0.135 L) in front and (0.40 L, 0.07 L, 0.135 L) behind, for a fish of total length
  L = ``FishPrior.length_m`` (30 cm → a 4 cm half-height), darker on the back, lighter on the
  belly (countershading), lit from above;
- body line: a dark lateral band of width S = ``FishPrior.body_line_width_m`` (0.7 cm) along
  the mid-flank from s = +0.2 L back along the caudal peduncle to the tail line;
- tail: a planar forked caudal fin in the fish's mid-plane (l = 0) whose full height is
  ``FishPrior.tail_length_m`` (9 cm), reached at s = −0.52 L, with a dark band across it
  (the tail line) between s = −0.57 L and −0.52 L; the tail tip is at s = −0.67 L, the snout
  at +0.33 L, so the total length is L and the body centre lies 0.17 L ahead of the
  length's midpoint;
- a notched dorsal fin and an anal fin in the mid-plane, and an eye near the snout;
- the caudal fin and peduncle lie in their own plane through s = −0.30 L, yawed by the tail
  beat (±15° at 2 Hz).

Each pixel is supersampled (``SUPERSAMPLE``² rays through the pinhole, eq. 5.8), rays are
intersected with the ellipsoid and the fin plane in closed form, the nearest hit wins, and
the hit's lit albedo J at distance r along the ray is seen through the water as
``J·exp(−β r) + B·(1 − exp(−β r))``. All of it is vectorised numpy over the fish's
image-space bounding box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from ..core.config.camera import CameraIntrinsics, FishPrior
from .scenarios import Scenario
from .trajectory import FishState, FishTrajectory

__all__ = ["SUPERSAMPLE", "supersample_for", "FishGeometry", "FishPose", "FrameTruth", "DiveRenderer",
           "fish_axes", "SIDE_ON_MIN_ABS_SIN"]

#: Rays per pixel along each axis (antialiasing of the thin body line and the mask edges):
#: 3 for images up to `_SUPERSAMPLE_WIDTH` columns, where the 0.7 cm body line is about
#: two pixels wide, 2 above (the line is wider there and rays cost more).
SUPERSAMPLE = 3
_SUPERSAMPLE_WIDTH = 400

#: Tail beat: the caudal fin yaws about the peduncle by ±this angle at this rate (a bass
#: cruising: about 2 beats a second).
TAIL_BEAT_AMPLITUDE_RAD = math.radians(15.0)
TAIL_BEAT_HZ = 2.0

#: side_on: |sin(heading)| > cos(30°), i.e. the fish swims within 30° of straight across.
SIDE_ON_MIN_ABS_SIN = math.cos(math.radians(30.0))

#: Reference width for the resolution-dependent settings (blur, snow size).
_REFERENCE_WIDTH = 320

# Fish albedo (linear RGB): olive back, brassy flank, pale belly, near-black bands.
_BACK_RGB = np.array([0.13, 0.18, 0.07])
_FLANK_RGB = np.array([0.30, 0.36, 0.19])
_BELLY_RGB = np.array([0.45, 0.46, 0.35])
_FIN_RGB = np.array([0.26, 0.32, 0.17])
#: Albedo factor inside the dark bands (body line, tail line).
_BAND_DARKNESS = 0.18
_IRIS_RGB = np.array([0.40, 0.34, 0.12])
_PUPIL_RGB = np.array([0.03, 0.03, 0.03])
_KELP_RGB = np.array([0.10, 0.16, 0.06])
_WEED_RGB = np.array([0.05, 0.12, 0.04])
_FLOOR_RGB = np.array([0.30, 0.30, 0.18])


@dataclass(frozen=True)
class FishGeometry:
    """Dimensions of the rendered fish in metres (see the module docstring)."""

    body_semi_axes: tuple[float, float, float]   # front half: (snout, lateral, vertical)
    body_back_semi_axis: float   # the rear half's semi-axis along s (a tapering body)
    peduncle_start_s: float      # where the planar peduncle begins (inside the body)
    fin_start_s: float           # where the caudal fin starts widening
    fin_full_s: float            # where the fin reaches its full height
    tail_tip_s: float            # the tail tip (rearmost point)
    snout_s: float               # the snout (frontmost point)
    peduncle_half_heights: tuple[float, float]  # at peduncle_start_s, fin_start_s
    tail_half_height: float      # = tail_length / 2
    fork_depth: float            # depth of the fork notch at z = 0
    tail_band: tuple[float, float]   # s interval of the tail line band
    body_band_front_s: float     # front end of the body line
    body_band_half_width: float  # S / 2
    dorsal_fin: tuple[float, float, float]   # s start, s end, height (spiny + soft, notched)
    anal_fin: tuple[float, float, float]     # s start, s end, height
    eye: tuple[float, float, float]          # s, z of the centre, radius

    @classmethod
    def from_prior(cls, fish: FishPrior) -> "FishGeometry":
        L = fish.length_m
        return cls(
            body_semi_axes=(0.33 * L, 0.07 * L, 0.135 * L),
            body_back_semi_axis=0.40 * L,
            peduncle_start_s=-0.30 * L,
            fin_start_s=-0.42 * L,
            fin_full_s=-0.52 * L,
            tail_tip_s=-0.67 * L,
            snout_s=0.33 * L,
            peduncle_half_heights=(0.06 * L, 0.042 * L),
            tail_half_height=fish.tail_length_m / 2.0,
            fork_depth=0.075 * L,
            tail_band=(-0.57 * L, -0.52 * L),
            body_band_front_s=0.20 * L,
            body_band_half_width=fish.body_line_width_m / 2.0,
            dorsal_fin=(-0.24 * L, 0.12 * L, 0.075 * L),
            anal_fin=(-0.28 * L, -0.15 * L, 0.05 * L),
            eye=(0.24 * L, -0.035 * L, 0.022 * L),
        )

    def body_half_height(self, s: np.ndarray) -> np.ndarray:
        """Half-height of the body at s (0 beyond the ends)."""
        a = np.where(s >= 0.0, self.body_semi_axes[0], self.body_back_semi_axis)
        return self.body_semi_axes[2] * np.sqrt(np.clip(1.0 - (s / a) ** 2, 0.0, 1.0))

    @property
    def tail_line_s(self) -> float:
        """s of the tail line's centre line."""
        return 0.5 * (self.tail_band[0] + self.tail_band[1])


def supersample_for(width: int) -> int:
    """Rays per pixel along each axis for an image *width* pixels wide."""
    return SUPERSAMPLE if width <= _SUPERSAMPLE_WIDTH else 2


class FishPose(NamedTuple):
    """A fish's pose for one frame: body centre (3,) in the camera frame, heading, pitch,
    and the tail-beat yaw of the caudal fin about the peduncle (radians)."""

    centre: np.ndarray
    heading: float
    pitch: float
    tail_beat: float = 0.0


def fish_axes(heading: float, pitch: float) -> np.ndarray:
    """Rotation matrix R (3, 3) whose rows are the fish axes (s, l, z) in the camera frame.

    s = (cos p cos h, cos p sin h, −sin p) is the snout direction, z the fish's "down"
    (perpendicular to s in its vertical plane), l = z × s. A fish-local point q maps to the
    camera frame as ``centre + R.T @ q``.
    """
    ch, sh, cp, sp = math.cos(heading), math.sin(heading), math.cos(pitch), math.sin(pitch)
    e_s = np.array([cp * ch, cp * sh, -sp])
    e_z = np.array([sp * ch, sp * sh, cp])
    e_l = np.cross(e_z, e_s)
    return np.stack([e_s, e_l, e_z])


class FrameTruth(NamedTuple):
    """Ground truth for one frame (see `fishtrack.synth.make_dive` for the definitions)."""

    row: dict
    mask: np.ndarray  # (H, W) bool, visible pixels of the target fish


class _Layer(NamedTuple):
    """One object's rays inside an ROI of the supersampled grid."""

    hit: np.ndarray    # (h, w) bool
    depth: np.ndarray  # (h, w) camera X of the hit (inf where no hit)
    rgb: np.ndarray    # (h, w, 3) lit albedo


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _render_fish(geom: FishGeometry, pose: FishPose, dirs: np.ndarray, albedo_gain: float
                 ) -> _Layer:
    """Ray-cast one fish. *dirs* (h, w, 3) are rays (1, (u−cx)/f, (v−cy)/f)."""
    R = fish_axes(pose.heading, pose.pitch)
    a = dirs @ R.T                       # ray direction in fish axes, (h, w, 3)
    c = R @ pose.centre                  # q(t) = t a − c
    A_front = np.asarray(geom.body_semi_axes)
    A_back = np.array([geom.body_back_semi_axis, A_front[1], A_front[2]])
    # Body: a front and a rear half-ellipsoid sharing their s = 0 cross-section (a body that
    # tapers towards the tail). Nearest root of |(t a − c) / A| = 1 for each; a root counts
    # when its hit lies on that half.
    t_body = np.full(a.shape[:-1], np.inf)
    for A, front in ((A_front, True), (A_back, False)):
        a_s, c_s = a / A, c / A
        qa = np.sum(a_s * a_s, axis=-1)
        qb = np.sum(a_s * c_s, axis=-1)
        qc = float(np.sum(c_s * c_s)) - 1.0
        disc = qb * qb - qa * qc
        ok = disc >= 0.0
        t_half = np.where(ok, (qb - np.sqrt(np.maximum(disc, 0.0))) / qa, np.inf)
        s_hit = t_half * a[..., 0] - c[0]
        ok &= (t_half > 0.0) & ((s_hit >= 0.0) if front else (s_hit <= 0.0))
        t_body = np.where(ok & (t_half < t_body), t_half, t_body)
    body_hit = np.isfinite(t_body)
    def plane_hit(normal, point):
        """Ray parameter t of the plane through *point* with *normal* (fish axes)."""
        den = a @ normal
        num = float(np.dot(c + point, normal))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(np.abs(den) > 1e-12, num / den, np.inf)
        return np.where(t > 0.0, t, np.inf)

    # Caudal fin and peduncle: a plane through the peduncle's start, yawed by the tail beat.
    ped0, fin0, full, tip = geom.peduncle_start_s, geom.fin_start_s, geom.fin_full_s, \
        geom.tail_tip_s
    beat = pose.tail_beat
    e_t = np.array([math.cos(beat), math.sin(beat), 0.0])   # along the fin, towards the head
    pivot = np.array([ped0, 0.0, 0.0])
    t_tail = plane_hit(np.array([-math.sin(beat), math.cos(beat), 0.0]), pivot)
    fin_t = np.isfinite(t_tail)
    q_t = np.where(fin_t, t_tail, 0.0)[..., None] * a - c
    s_t = ped0 + (q_t - pivot) @ e_t            # s measured along the (yawed) tail plane
    z_t = q_t[..., 2]
    h0, h1 = geom.peduncle_half_heights
    H = geom.tail_half_height
    half = np.where(s_t > fin0, h0 + (h1 - h0) * (ped0 - s_t) / (ped0 - fin0),
                    h1 + (H - h1) * (fin0 - s_t) / (fin0 - full))
    half = np.where(s_t < full, H, half)
    fork_cut = s_t < tip + geom.fork_depth * (1.0 - np.abs(z_t) / H)
    caudal = fin_t & (s_t <= ped0) & (s_t >= tip) & (np.abs(z_t) <= half) & ~fork_cut
    t_tail = np.where(caudal, t_tail, np.inf)
    # Dorsal (spiny front, soft rear, a notch between) and anal fins in the mid-plane l = 0.
    t_mid = plane_hit(np.array([0.0, 1.0, 0.0]), np.zeros(3))
    fin_m = np.isfinite(t_mid)
    q_m = np.where(fin_m, t_mid, 0.0)[..., None] * a - c
    s_m, z_m = q_m[..., 0], q_m[..., 2]
    c_s = geom.body_half_height(s_m)
    d0, d1, dh = geom.dorsal_fin
    ud = (s_m - d0) / (d1 - d0)
    dorsal_h = dh * np.sin(np.pi * np.clip(ud, 0.0, 1.0)) ** 0.7 \
        * (1.0 - 0.55 * np.exp(-(((ud - 0.45) / 0.08) ** 2)))
    dorsal = (ud >= 0.0) & (ud <= 1.0) & (z_m <= -0.5 * c_s) & (z_m >= -c_s - dorsal_h)
    a0, a1, ah = geom.anal_fin
    ua = (s_m - a0) / (a1 - a0)
    anal_h = ah * np.sin(np.pi * np.clip(ua, 0.0, 1.0)) ** 0.7
    anal = (ua >= 0.0) & (ua <= 1.0) & (z_m >= 0.5 * c_s) & (z_m <= c_s + anal_h)
    t_mid = np.where(fin_m & (dorsal | anal), t_mid, np.inf)
    caudal = t_tail <= t_mid                      # which fin a fin ray sees
    t_fin = np.minimum(t_tail, t_mid)
    fin_hit = np.isfinite(t_fin)
    caudal &= fin_hit
    s_f = np.where(caudal, s_t, s_m)
    z_f = np.where(caudal, z_t, z_m)

    use_body = t_body <= t_fin
    hit = body_hit | fin_hit
    depth = np.minimum(t_body, t_fin)

    # Shading, only where a ray hits: body rays (b) and fin rays (f).
    rgb = np.zeros(a.shape)
    sel_b = hit & use_body
    sel_f = hit & ~use_body
    a_b = a[sel_b]
    q = t_body[sel_b][:, None] * a_b - c   # (n, 3) fish-local hit points on the body
    s_b, z_b = q[:, 0], q[:, 2]
    A = np.where(s_b[:, None] >= 0.0, A_front, A_back)  # semi-axes of the half that was hit
    zn = np.clip(z_b / A[:, 2], -1.0, 1.0)  # −1 back … +1 belly
    w_belly = _smoothstep((zn - 0.15) / 0.6)[:, None]
    w_back = _smoothstep((-zn - 0.1) / 0.7)[:, None]
    body_rgb = _FLANK_RGB * (1 - w_back - w_belly) + _BACK_RGB * w_back + _BELLY_RGB * w_belly
    normal = (q / (A * A)) @ R           # ellipsoid normal, camera axes
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    d_b = dirs[sel_b]
    view = d_b / np.linalg.norm(d_b, axis=-1, keepdims=True)
    facing = np.abs(np.sum(normal * view, axis=-1))          # 1 at the centre of the flank
    from_above = np.maximum(-normal[:, 2], 0.0)              # light comes from −Z (up)
    shade = (0.55 + 0.30 * facing + 0.25 * from_above)[:, None]
    band = (np.abs(z_b) <= geom.body_band_half_width) & (s_b <= geom.body_band_front_s)
    # A bass's lateral band is a row of merging blotches: modulate its darkness along s.
    blotch = 1.0 + 0.5 * (0.5 + 0.5 * np.cos(2 * math.pi * s_b / (0.1 * geom.snout_s / 0.33)))
    body_rgb = np.where(band[:, None], body_rgb * (_BAND_DARKNESS * blotch)[:, None], body_rgb)
    # The eye: a dark pupil in a brassy iris.
    es, ez, er = geom.eye
    r_eye = np.hypot(s_b - es, z_b - ez)
    body_rgb = np.where((r_eye <= er)[:, None], _IRIS_RGB, body_rgb)
    body_rgb = np.where((r_eye <= 0.6 * er)[:, None], _PUPIL_RGB, body_rgb)
    rgb[sel_b] = body_rgb * shade * albedo_gain

    # Fin shading: flat, with the tail band and the body line continued along the peduncle.
    s_fh, z_fh = s_f[sel_f], z_f[sel_f]
    on_caudal = caudal[sel_f]
    tail_band = on_caudal & (s_fh >= geom.tail_band[0]) & (s_fh <= geom.tail_band[1])
    ped_line = on_caudal & (np.abs(z_fh) <= geom.body_band_half_width) \
        & (s_fh >= geom.tail_band[1])
    fin_rgb = _FIN_RGB[None, :] * (0.9 - 0.25 * _smoothstep((-z_fh / H + 0.2) / 1.2))[:, None]
    fin_rgb = np.where(on_caudal[:, None], fin_rgb, _FIN_RGB * 0.8)  # dorsal and anal fins
    fin_rgb = np.where((tail_band | ped_line)[:, None], fin_rgb * _BAND_DARKNESS, fin_rgb)
    rgb[sel_f] = fin_rgb * albedo_gain
    return _Layer(hit, np.where(hit, depth, np.inf), rgb)


def _fish_points(pose: FishPose, q: np.ndarray) -> np.ndarray:
    """Fish-local points (N, 3) → camera frame (N, 3)."""
    R = fish_axes(pose.heading, pose.pitch)
    return pose.centre[None, :] + q @ R


def _fish_bbox_points(geom: FishGeometry) -> np.ndarray:
    A = geom.body_semi_axes
    s = np.array([geom.snout_s, geom.tail_tip_s])
    l_ = np.array([-A[1], A[1]])
    z = np.array([-max(A[2] + geom.dorsal_fin[2], geom.tail_half_height),
                  max(A[2] + geom.anal_fin[2], geom.tail_half_height)])
    return np.array(np.meshgrid(s, l_, z, indexing="ij")).reshape(3, -1).T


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
    """

    def __init__(self, scenario: Scenario, camera: CameraIntrinsics, fish: FishPrior,
                 seed: int, seconds: float, fps: float):
        self.scenario = scenario
        self.camera = camera
        self.fish = fish
        self.seed = int(seed)
        self.seconds = float(seconds)
        self.fps = float(fps)
        self.geometry = FishGeometry.from_prior(fish)
        self.trajectory: FishTrajectory = scenario.primary_trajectory(self.seed)
        self.second: FishTrajectory | None = scenario.second_trajectory(self.seed)
        self.scale = camera.width / _REFERENCE_WIDTH
        self.S = supersample_for(camera.width)
        H, W = camera.height, camera.width
        rng = np.random.default_rng([self.seed, 0x5EED, 1])
        water = scenario.water
        # Static veiling light: vertical gradient (surface light from above), a soft
        # glow patch, low-frequency texture.
        v = np.arange(H, dtype=np.float64)[:, None] / max(H - 1, 1)
        u = np.arange(W, dtype=np.float64)[None, :] / max(W - 1, 1)
        gradient = 1.0 + water.veiling_top_gain * (0.5 - v)
        gu, gv = rng.uniform(0.2, 0.8), rng.uniform(0.0, 0.35)
        aspect = H / W
        glow = water.glow_gain * np.exp(-((u - gu) ** 2 + ((v - gv) * aspect) ** 2)
                                        / (2 * water.glow_sigma_frac ** 2))
        coarse = rng.standard_normal((6, 8))
        texture = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC)
        texture = texture / max(np.abs(texture).max(), 1e-9)
        gain = gradient * (1.0 + glow) * (1.0 + water.veiling_texture * texture)
        self.veiling = gain[..., None] * np.asarray(water.veiling_rgb)[None, None, :]
        self.beta = np.asarray(water.attenuation_per_m, dtype=np.float64)
        # Ray slopes (u − cx) / f and (v − cy) / f of every supersample column and row;
        # the ray through supersample (r, c) is (1, _ray_x[c], _ray_y[r]).
        S = self.S
        us = (np.arange(W * S) + 0.5) / S - 0.5
        vs = (np.arange(H * S) + 0.5) / S - 0.5
        self._ray_x = (us - camera.cx) / camera.focal_px
        self._ray_y = (vs - camera.cy) / camera.focal_px
        # Marine snow: particles in a box in front of the camera, drifting.
        n = water.snow_count
        self._snow_pos = np.stack([rng.uniform(0.15, 3.0, n), rng.uniform(-1, 1, n),
                                   rng.uniform(-1, 1, n)], axis=1)
        self._snow_vel = np.stack([rng.normal(0, 0.01, n), rng.normal(0, 0.02, n),
                                   rng.normal(0.015, 0.01, n)], axis=1)
        self._snow_gain = rng.uniform(0.3, 1.0, n)
        self._beat_phase = rng.uniform(0.0, 2 * math.pi, 2)
        # Seaweed strands: base column, height fraction, width, sway phase.
        if scenario.seaweed:
            m = max(8, int(30 * self.scale))
            self._weed = np.stack([rng.uniform(-0.05, 1.05, m) * W,
                                   rng.uniform(0.18, 0.45, m) * H,
                                   rng.uniform(3.0, 7.0, m) * self.scale,
                                   rng.uniform(0, 2 * math.pi, m),
                                   rng.uniform(1.0, 1.7, m)], axis=1)
            floor_tex = cv2.resize(rng.standard_normal((12, 16)), (W, H),
                                   interpolation=cv2.INTER_CUBIC)
            self._floor_tex = 1.0 + 0.25 * floor_tex / max(np.abs(floor_tex).max(), 1e-9)

    # ------------------------------------------------------------------ scene parts
    def _pose(self, traj: FishTrajectory, t: float, which: int
              ) -> tuple[FishPose, FishState]:
        st = traj.state(np.array([t]))
        beat = TAIL_BEAT_AMPLITUDE_RAD * math.sin(
            2 * math.pi * TAIL_BEAT_HZ * t + self._beat_phase[which])
        return FishPose(st.position_m[0], float(st.heading_rad[0]), float(st.pitch_rad[0]),
                        beat), st

    def _roi(self, pts_cam: np.ndarray, margin_px: float = 3.0):
        """Supersampled-grid ROI (r0, r1, c0, c1) covering the projected points, or None."""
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

    def _background(self, t: float) -> np.ndarray:
        H, W = self.camera.height, self.camera.width
        flicker = 1.0 + 0.02 * math.sin(2 * math.pi * t / 3.7 + self.seed)
        bg = self.veiling * flicker
        if not self.scenario.seaweed:
            return bg
        # Sediment floor: bottom 30 %, at 2.5 m near the (soft) horizon to 1.0 m at the
        # bottom row.
        v = np.arange(H, dtype=np.float64)
        horizon = 0.70 * H
        frac = np.clip((v - horizon) / (H - horizon), 0.0, 1.0)
        floor_dist = (2.5 - 1.5 * frac)[:, None, None]
        floor_w = _smoothstep((v - horizon + 0.04 * H) / (0.08 * H))[:, None, None]
        t_floor = np.exp(-self.beta * floor_dist)
        floor_rgb = _FLOOR_RGB * self._floor_tex[..., None]
        bg = floor_w * (floor_rgb * t_floor + bg * (1 - t_floor)) + (1 - floor_w) * bg
        # Seaweed strands: swaying bands rising from the bottom row.
        weed = self._weed
        rows = np.arange(H, dtype=np.float64)
        cols = np.arange(W, dtype=np.float64)
        height_from_bottom = (H - 1 - rows)[None, :]                     # (1, H)
        rel = height_from_bottom / weed[:, 1:2]                           # (m, H)
        sway = 6.0 * self.scale * np.sin(2 * math.pi * t / 3.0 + weed[:, 3:4]) * rel ** 2
        centre = weed[:, 0:1] + sway + 3.0 * self.scale * np.sin(rows[None, :] / 9.0
                                                                  + weed[:, 3:4])
        halfw = 0.5 * weed[:, 2:3] * np.clip(1.2 - rel, 0.2, 1.0)          # tapers upwards
        inside = (np.abs(cols[None, None, :] - centre[:, :, None]) <= halfw[:, :, None]) \
            & (rel <= 1.0)[:, :, None]                                     # (m, H, W)
        any_weed = inside.any(axis=0)
        dist = np.where(inside, weed[:, 4:5, None], np.inf).min(axis=0)    # (H, W)
        t_w = np.exp(-self.beta[None, None, :] * np.where(any_weed, dist, 2.0)[..., None])
        stripes = 0.75 + 0.25 * np.sin(rows / 2.5)[:, None, None]
        weed_rgb = _WEED_RGB * stripes
        return np.where(any_weed[..., None], weed_rgb * t_w + self.veiling * (1 - t_w), bg)

    #: The kelp blade of the "occluded" scenario: distance and width, metres.
    _KELP_X_M = 0.45
    _KELP_WIDTH_M = 0.07

    def _kelp_centre(self, t: float, v: np.ndarray) -> np.ndarray:
        """Column of the kelp blade's centre line at rows *v* (it sweeps across the target's
        image position, passing it at mid-dive)."""
        u_fish = self.camera.project(self.trajectory.state(np.array([t])).position_m)[0, 0]
        phase = t / max(self.seconds, 1e-6) - 0.5
        u_c = u_fish + 1.6 * self.camera.width * phase
        return u_c + 5.0 * self.scale * np.sin(v / (25.0 * self.scale) + t)

    def _kelp(self, t: float, u: np.ndarray, v: np.ndarray, antialias: bool
              ) -> tuple[np.ndarray, np.ndarray]:
        """Kelp coverage (len(v), len(u)) in [0, 1] and its lit albedo (…, 3) at pixel
        coordinates *u* (columns) and *v* (rows). With *antialias* the coverage is the
        analytic fraction of a pixel inside the blade, else 0/1 (for supersamples)."""
        half_w = 0.5 * self.camera.focal_px * self._KELP_WIDTH_M / self._KELP_X_M
        offset = u[None, :] - self._kelp_centre(t, v)[:, None]
        if antialias:
            cover = np.clip(half_w - np.abs(offset) + 0.5, 0.0, 1.0)
        else:
            cover = (np.abs(offset) <= half_w).astype(np.float64)
        rib = 0.8 + 0.2 * np.cos(np.clip(offset / half_w, -1.0, 1.0) * math.pi)
        return cover, _KELP_RGB[None, None, :] * rib[..., None]

    #: Marine snow: particles nearer than this (m) are out of focus and drawn as wide blobs.
    _SNOW_NEAR_M = 0.5
    #: Blob standard deviations (px at 320 wide) for in-focus and out-of-focus particles.
    _SNOW_SIGMA_PX = (0.7, 1.8)
    #: Out-of-focus blobs carry this fraction of an in-focus blob's light, spread wider.
    _SNOW_NEAR_ENERGY = 0.8

    def _snow(self, t: float) -> np.ndarray:
        """Additive marine-snow image (H, W, 3): bright particles, dimmer with distance
        (attenuated, and less lit by backscatter), drifting and sinking slowly."""
        H, W = self.camera.height, self.camera.width
        water = self.scenario.water
        if water.snow_count == 0:
            return np.zeros((H, W, 3))
        pos = self._snow_pos + self._snow_vel * t
        # Wrap into the box (X 0.15–3 m, lateral ±1 m) so particles keep coming.
        pos[:, 0] = 0.15 + np.mod(pos[:, 0] - 0.15, 2.85)
        pos[:, 1:] = np.mod(pos[:, 1:] + 1.0, 2.0) - 1.0
        pos[:, 1:] *= pos[:, 0:1] * 0.7  # spread over the frustum
        uv = self.camera.project(pos)
        dist = np.linalg.norm(pos, axis=1)
        # snow_brightness is the peak at 0.3 m; brightness falls as 1 / distance (less of the
        # lamp and veiling light reaches it) and with attenuation.
        val = water.snow_brightness * self._snow_gain * np.clip(0.3 / dist, 0.3, 1.0) \
            * np.exp(-0.5 * self.beta[1] * (dist - 0.3))
        ui = np.round(uv[:, 0]).astype(np.int64)
        vi = np.round(uv[:, 1]).astype(np.int64)
        inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        near = pos[:, 0] < self._SNOW_NEAR_M
        far_img = np.zeros((H, W), np.float32)
        sel = inside & ~near
        np.add.at(far_img, (vi[sel], ui[sel]), val[sel].astype(np.float32))
        near_img = np.zeros((H, W), np.float32)
        sel = inside & near
        np.add.at(near_img, (vi[sel], ui[sel]), val[sel].astype(np.float32))
        # A blurred delta peaks at 1 / (2πσ²): scale in-focus blobs to peak at `val`, and
        # let out-of-focus ones spread `_SNOW_NEAR_ENERGY` of the in-focus energy.
        s_far, s_near = (sig * self.scale for sig in self._SNOW_SIGMA_PX)
        peak = 2 * math.pi * s_far * s_far
        out = cv2.GaussianBlur(far_img, (0, 0), s_far) * peak
        out += cv2.GaussianBlur(near_img, (0, 0), s_near) * (peak * self._SNOW_NEAR_ENERGY)
        snow_rgb = np.array([0.9, 1.0, 0.95])
        return out[..., None].astype(np.float64) * snow_rgb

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
        img = self._background(t)                                  # (H, W, 3)
        kelp = self.scenario.occluder
        if kelp:
            # The kelp blade, at pixel resolution with analytic edge coverage; the fish
            # ROI below redoes it per supersample.
            cover, rgb = self._kelp(t, np.arange(W, dtype=np.float64),
                                    np.arange(H, dtype=np.float64), antialias=True)
            trans = np.exp(-self.beta * self._KELP_X_M * np.sqrt(
                1.0 + self._ray_at_pixels_sq()))
            seen = rgb * trans + self.veiling * (1.0 - trans)
            img = cover[..., None] * seen + (1.0 - cover[..., None]) * img
        pose, state = self._pose(self.trajectory, t, 0)
        corners = _fish_bbox_points(geom)
        fishes = [(pose, self._roi(_fish_points(pose, corners)))]
        if self.second is not None:
            pose2, _ = self._pose(self.second, t, 1)
            fishes.append((pose2, self._roi(_fish_points(pose2, corners))))
        rois = [r for _, r in fishes if r is not None]
        full_mask = np.zeros((H, W), bool)
        vis_mask = np.zeros((H, W), bool)
        if rois:
            # Union of the fish ROIs on the supersampled grid: a z-buffer over the fish (and
            # the kelp, where it crosses them).
            R0 = min(r[0] for r in rois)
            R1 = max(r[1] for r in rois)
            C0 = min(r[2] for r in rois)
            C1 = max(r[3] for r in rois)
            shape = (R1 - R0, C1 - C0)
            depth = np.full(shape, np.inf)
            rgb = np.zeros(shape + (3,))
            owner = np.full(shape, -1, np.int8)
            target_full = np.zeros(shape, bool)
            for k, (p, roi) in enumerate(fishes):
                if roi is None:
                    continue
                r0, r1, c0, c1 = roi
                layer = _render_fish(geom, p, self._dirs(roi),
                                     self.scenario.water.fish_albedo_gain)
                sl = (slice(r0 - R0, r1 - R0), slice(c0 - C0, c1 - C0))
                closer = layer.depth < depth[sl]
                depth[sl] = np.where(closer, layer.depth, depth[sl])
                rgb[sl] = np.where(closer[..., None], layer.rgb, rgb[sl])
                owner[sl] = np.where(closer, k, owner[sl])
                if k == 0:
                    target_full[sl] = layer.hit
            if kelp:
                us = (np.arange(C0, C1) + 0.5) / S - 0.5
                vs = (np.arange(R0, R1) + 0.5) / S - 0.5
                cover, kelp_rgb = self._kelp(t, us, vs, antialias=False)
                closer = (cover > 0.5) & (self._KELP_X_M < depth)
                depth = np.where(closer, self._KELP_X_M, depth)
                rgb = np.where(closer[..., None], kelp_rgb, rgb)
                owner = np.where(closer, 9, owner)
            hit = np.isfinite(depth)
            # Water between the camera and the hit: distance along the ray.
            rr = self._ray_x[C0:C1][None, :] ** 2 + self._ray_y[R0:R1][:, None] ** 2
            dist = np.where(hit, depth, 0.0) * np.sqrt(1.0 + rr)
            trans = np.exp(-dist[..., None] * self.beta)
            pr0, pr1, pc0, pc1 = R0 // S, R1 // S, C0 // S, C1 // S
            veil = np.repeat(np.repeat(self.veiling[pr0:pr1, pc0:pc1], S, 0), S, 1)
            back = np.repeat(np.repeat(img[pr0:pr1, pc0:pc1], S, 0), S, 1)
            seen = np.where(hit[..., None], rgb * trans + veil * (1.0 - trans), back)
            ph, pw = pr1 - pr0, pc1 - pc0
            img[pr0:pr1, pc0:pc1] = seen.reshape(ph, S, pw, S, 3).mean(axis=(1, 3))
            cover_full = target_full.reshape(ph, S, pw, S).mean(axis=(1, 3))
            cover_vis = (owner == 0).reshape(ph, S, pw, S).mean(axis=(1, 3))
            full_mask[pr0:pr1, pc0:pc1] = cover_full >= 0.5
            vis_mask[pr0:pr1, pc0:pc1] = cover_vis >= 0.5
        water = self.scenario.water
        # Whole-frame stages in float32 (8-bit output; halves the memory traffic).
        img = (img + self._snow(t)).astype(np.float32)
        sigma = water.blur_sigma_px * self.scale
        if sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        rng = np.random.default_rng([self.seed, 0x5EED, 2, index])
        noise_sd = np.sqrt(np.float32(water.read_noise ** 2)
                           + np.float32(water.shot_noise) * np.clip(img, 0, 1))
        img += noise_sd * rng.standard_normal(img.shape, dtype=np.float32)
        image = np.clip(np.rint(img * np.float32(255.0)), 0, 255).astype(np.uint8)
        row = self._truth_row(index, t, pose, state, full_mask, vis_mask)
        return image, FrameTruth(row, vis_mask)

    def _ray_at_pixels_sq(self) -> np.ndarray:
        """(H, W, 1) squared lateral ray slopes at pixel centres: |d|² − 1."""
        cam = self.camera
        u = (np.arange(cam.width) - cam.cx) / cam.focal_px
        v = (np.arange(cam.height) - cam.cy) / cam.focal_px
        return (u[None, :] ** 2 + v[:, None] ** 2)[..., None]

    def _truth_row(self, index: int, t: float, pose: FishPose, state: FishState,
                   full_mask: np.ndarray, vis_mask: np.ndarray) -> dict:
        cam, geom = self.camera, self.geometry
        C = pose.centre
        X, Y, Z = (float(v) for v in C)
        u, v = cam.project(C)
        # The body line lies on the flank that faces the camera.
        R = fish_axes(pose.heading, pose.pitch)
        side = 1.0 if float(np.dot(R[1], -C)) >= 0 else -1.0
        A = geom.body_semi_axes
        s_front = geom.body_band_front_s
        l_front = side * A[1] * math.sqrt(max(0.0, 1.0 - (s_front / A[0]) ** 2))
        s_tl = geom.tail_line_s
        beat = pose.tail_beat

        def on_tail(s_: float, z_: float) -> list[float]:
            """Fish-local point at (s_, z_) of the yawed tail plane."""
            ds = s_ - geom.peduncle_start_s
            return [geom.peduncle_start_s + ds * math.cos(beat), ds * math.sin(beat), z_]

        pts = np.array([
            on_tail(s_tl, -geom.tail_half_height),   # tail line top
            on_tail(s_tl, geom.tail_half_height),    # tail line bottom
            [s_front, l_front, 0.0],                 # body line front end
            on_tail(s_tl, 0.0),                      # body line rear end (meets tail line)
            [geom.snout_s, 0.0, 0.0],                # snout
            on_tail(geom.tail_tip_s, 0.0),           # tail tip
        ])
        cam_pts = _fish_points(pose, pts)
        uv = cam.project(cam_pts)
        length_px = float(np.linalg.norm(uv[4] - uv[5]))
        tail_length_px = float(np.linalg.norm(uv[0] - uv[1]))
        x_mid = 0.5 * (cam_pts[2, 0] + cam_pts[3, 0])
        body_width_px = cam.focal_px * self.fish.body_line_width_m / x_mid
        visible = bool(vis_mask.any())
        H, W = full_mask.shape
        touches_border = bool(full_mask[0].any() or full_mask[-1].any()
                              or full_mask[:, 0].any() or full_mask[:, -1].any())
        fully_visible = visible and not touches_border and bool(
            np.array_equal(full_mask, vis_mask))
        if full_mask.any():
            rows = np.nonzero(full_mask.any(axis=1))[0]
            cols = np.nonzero(full_mask.any(axis=0))[0]
            bbox = (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1),
                    int(rows[-1] - rows[0] + 1))
        else:
            bbox = (math.nan,) * 4
        heading = float(state.heading_rad[0])
        return {
            "frame": index,
            "time_s": t,
            "visible": int(visible),
            "x_px": float(u),
            "y_px": float(v),
            "range_m": math.sqrt(X * X + Y * Y + Z * Z),
            "bearing_rad": math.atan2(Y, X),
            "depth_m": Z,
            "heading_rad": heading,
            "length_px": length_px,
            "side_on": int(abs(math.sin(heading)) > SIDE_ON_MIN_ABS_SIN),
            "fully_visible": int(fully_visible),
            "bbox_x": bbox[0], "bbox_y": bbox[1], "bbox_w": bbox[2], "bbox_h": bbox[3],
            "x_cam_m": X, "y_cam_m": Y, "z_cam_m": Z,
            "tail_x0": float(uv[0, 0]), "tail_y0": float(uv[0, 1]),
            "tail_x1": float(uv[1, 0]), "tail_y1": float(uv[1, 1]),
            "body_x0": float(uv[2, 0]), "body_y0": float(uv[2, 1]),
            "body_x1": float(uv[3, 0]), "body_y1": float(uv[3, 1]),
            "tail_length_px": tail_length_px,
            "body_width_px": body_width_px,
            "pitch_rad": float(state.pitch_rad[0]),
            "tail_beat_rad": beat,
        }
