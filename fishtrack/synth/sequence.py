"""Tracking sequences: render a `TrackingPreset` frame by frame, with exact truth.

`tracking_sequence(preset, seed, size, seconds)` returns a frame iterator (streaming: one
frame rendered per step, never the whole video) and the `SequenceTruth`, computed up front:
every fish's box, visibility and body centre per frame, the target's id, and the camera's
homography per frame.

Geometry. Background points lie on a plane (the rock wall, the seagrass bed). The camera's
view of it at frame k is the homography ``H_k`` (background canvas → image): the nominal
motion (pan, zoom, roll) times the shake (translation, roll, perspective wobble). The truth's
``homography[k]`` maps a background point's pixel in frame 0 to its pixel in frame k
(``H_k · H_0⁻¹``); `SequenceTruth.frame_to_frame` gives any pair. A fish is a planar sprite
(`fishtrack.synth.sprites`) placed by its path under the nominal camera and moved by the
shake with the background, so its image motion is the camera's plus its own.

Truth definitions (per frame k and fish i):

- ``mask``: pixels where the warped sprite's alpha is at least 0.5 (before motion blur);
- ``boxes[k, i]``: tight (x, y, w, h) pixel box of the mask's pixels inside the frame
  (parts hidden by a nearer fish included), NaN where none is in the frame;
- ``visible_fraction[k, i]``: the fraction of the whole silhouette (inside the frame or not)
  that is inside the frame and not hidden by a nearer fish; ``visible`` where it reaches the
  preset's ``min_visible_fraction``;
- ``centres[k, i]``: the image position of the fish's body centre (may lie outside);
- ``lengths_px[k, i]``: its length, snout to tail tip, under the nominal camera.

Rendering per frame: the background canvas warped by ``H_k`` (OpenCV), the seagrass's
waving as a smooth displacement (``cv2.remap``), camera motion blur along the image motion
of the frame centre, water haze (veiling light brighter towards the surface), the fish far
to near, each hazed by its depth and blurred along its own image motion, vignetting, optical
blur and sensor noise. Vectorised numpy/OpenCV per frame.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from .presets import (
    REFERENCE_WIDTH,
    SIZE_RANGE,
    TrackingPreset,
    get_tracking_preset,
)
from .sprites import FishSprite, fish_sprite, level_for_scale
from .textures import natural_texture
from .truth import mask_bbox

__all__ = ["SequenceTruth", "TrackingScene", "FrameLayers", "tracking_sequence",
           "write_tracking_sequence", "validate_size", "TRACK_TRUTH_COLUMNS",
           "CAMERA_COLUMNS"]

#: Columns of the sequence's truth.csv (one row per frame and fish).
TRACK_TRUTH_COLUMNS = ("frame", "time_s", "fish_id", "is_target", "visible",
                       "visible_fraction", "box_x", "box_y", "box_w", "box_h",
                       "centre_x", "centre_y", "length_px")
#: Columns of camera.csv: the frame-0 → frame-k background homography, row-major.
CAMERA_COLUMNS = ("frame", "time_s") + tuple(f"h{r}{c}" for r in range(3) for c in range(3))


def validate_size(size) -> tuple[int, int]:
    """(width, height) as ints inside `SIZE_RANGE`.

    Raises:
        ValueError: not two integers, or outside the range (the message names it).
    """
    try:
        w, h = size
        if int(w) != w or int(h) != h:
            raise TypeError
        w, h = int(w), int(h)
    except (TypeError, ValueError):
        raise ValueError(f"size must be (width, height) in pixels, two integers, got "
                         f"{size!r}") from None
    (w0, h0), (w1, h1) = SIZE_RANGE
    if not (w0 <= w <= w1 and h0 <= h <= h1):
        raise ValueError(f"size {w}x{h} is outside the presets' range {w0}x{h0} … {w1}x{h1} "
                         f"(designed for 640x360 … 1920x1080)")
    return w, h


@dataclasses.dataclass(frozen=True)
class SequenceTruth:
    """Exact truth of a tracking sequence (see the module docstring for the definitions).

    Attributes:
        preset: the preset's name.
        seed, size (width, height), fps, n_frames.
        target_id: index of the target fish (its column in the per-fish arrays).
        times_s: (N,) frame times.
        boxes: (N, F, 4) float64 (x, y, w, h), NaN where the fish is not in the frame.
        visible: (N, F) bool.
        visible_fraction: (N, F) float64.
        centres: (N, F, 2) float64 body centres, pixels.
        lengths_px: (N, F) float64.
        homography: (N, 3, 3) float64, background pixel in frame 0 → in frame k.
        textures: where each background texture came from ("skimage.data.gravel", or
            "procedural:…" where scikit-image could not load it).
    """

    preset: str
    seed: int
    size: tuple[int, int]
    fps: float
    n_frames: int
    target_id: int
    times_s: np.ndarray
    boxes: np.ndarray
    visible: np.ndarray
    visible_fraction: np.ndarray
    centres: np.ndarray
    lengths_px: np.ndarray
    homography: np.ndarray
    textures: tuple[str, ...]

    @property
    def n_fish(self) -> int:
        return self.boxes.shape[1]

    @property
    def target_boxes(self) -> np.ndarray:
        """(N, 4) the target's boxes."""
        return self.boxes[:, self.target_id]

    @property
    def target_visible(self) -> np.ndarray:
        """(N,) bool, the target's visibility."""
        return self.visible[:, self.target_id]

    def frame_to_frame(self, a: int, b: int) -> np.ndarray:
        """The 3×3 homography taking a background point's pixel in frame *a* to frame *b*."""
        H = self.homography[b] @ np.linalg.inv(self.homography[a])
        return H / H[2, 2]

    def rows(self) -> Iterator[dict]:
        """truth.csv rows (`TRACK_TRUTH_COLUMNS`), frame-major."""
        for k in range(self.n_frames):
            for i in range(self.n_fish):
                x, y, w, h = self.boxes[k, i]
                yield {"frame": k, "time_s": float(self.times_s[k]), "fish_id": i,
                       "is_target": int(i == self.target_id),
                       "visible": int(self.visible[k, i]),
                       "visible_fraction": float(self.visible_fraction[k, i]),
                       "box_x": x, "box_y": y, "box_w": w, "box_h": h,
                       "centre_x": float(self.centres[k, i, 0]),
                       "centre_y": float(self.centres[k, i, 1]),
                       "length_px": float(self.lengths_px[k, i])}


class FrameLayers:
    """Per-fish masks of one frame (what the truth was computed from), for tests.

    Attributes:
        full: list of (H, W) bool, each fish's silhouette inside the frame.
        visible: list of (H, W) bool, its pixels not hidden by a nearer fish.
    """

    def __init__(self, full: list[np.ndarray], visible: list[np.ndarray]):
        self.full = full
        self.visible = visible


# --------------------------------------------------------------------------- helpers
def _translate(x: float, y: float) -> np.ndarray:
    return np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])


def _similarity(angle: float, sx: float, sy: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c * sx, -s * sy, 0.0], [s * sx, c * sy, 0.0], [0.0, 0.0, 1.0]])


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply homography H (3, 3) to points (N, 2)."""
    p = pts @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:3]


def _loop_path(points: np.ndarray, durations: np.ndarray, t: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity (N, 2) at times *t* on a closed cubic Hermite loop through
    *points* (n, 2), *durations* (n,) apart. The tangent at a waypoint points along the
    mean of the two chords' directions with the slower chord's speed, so the curve never
    overshoots and doubles back."""
    n = len(points)
    chords = np.roll(points, -1, axis=0) - points              # i -> i+1
    speed = np.linalg.norm(chords, axis=1) / durations
    unit = chords / np.maximum(np.linalg.norm(chords, axis=1, keepdims=True), 1e-12)
    mean_dir = unit + np.roll(unit, 1, axis=0)                 # chord i-1 and chord i
    mean_dir /= np.maximum(np.linalg.norm(mean_dir, axis=1, keepdims=True), 1e-12)
    tangent = mean_dir * np.minimum(speed, np.roll(speed, 1))[:, None]   # per second
    period = float(durations.sum())
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    tm = np.mod(t, period)
    i = np.clip(np.searchsorted(starts, tm, side="right") - 1, 0, n - 1)
    d = durations[i][:, None]
    u = ((tm - starts[i]) / durations[i])[:, None]
    p0, p1 = points[i], points[(i + 1) % n]
    m0, m1 = tangent[i] * d, tangent[(i + 1) % n] * d
    u2, u3 = u * u, u * u * u
    pos = (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 \
        + (u3 - u2) * m1
    dpos = (6 * u2 - 6 * u) * p0 + (3 * u2 - 4 * u + 1) * m0 + (-6 * u2 + 6 * u) * p1 \
        + (3 * u2 - 2 * u) * m1
    return pos, dpos / d


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float
                  ) -> np.ndarray:
    """Smooth random field in [-1, 1] of *shape* (h, w), features about *cell_px* across."""
    h, w = shape
    grid = rng.standard_normal((max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)))
    field = cv2.resize(grid.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return field / max(float(np.abs(field).max()), 1e-6)


def _mirror_tile(tex: np.ndarray, shape: tuple[int, int], offset: tuple[int, int]
                 ) -> np.ndarray:
    """Cover *shape* with *tex* tiled by mirroring (seamless), starting at *offset*."""
    block = np.block([[tex, tex[:, ::-1]], [tex[::-1], tex[::-1, ::-1]]])
    bh, bw = block.shape
    h, w = shape
    reps = (-(-(h + offset[0]) // bh), -(-(w + offset[1]) // bw))
    big = np.tile(block, reps)
    return big[offset[0]:offset[0] + h, offset[1]:offset[1] + w]


def _line_kernel(dx: float, dy: float) -> np.ndarray | None:
    """Normalised motion-blur kernel along (dx, dy) pixels, or None below a pixel."""
    length = math.hypot(dx, dy)
    if length < 1.0:
        return None
    r = int(math.ceil(length / 2.0)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    # Anti-aliased line, drawn with 4 bits of sub-pixel precision.
    sh = 4
    p0 = (int(round((r - dx / 2) * 16)), int(round((r - dy / 2) * 16)))
    p1 = (int(round((r + dx / 2) * 16)), int(round((r + dy / 2) * 16)))
    cv2.line(k, p0, p1, 1.0, 1, cv2.LINE_AA, sh)
    return k / max(float(k.sum()), 1e-6)


# --------------------------------------------------------------------------- the scene
class TrackingScene:
    """One seeded tracking sequence of a preset: truth up front, frames on demand.

    Args:
        preset: a `TrackingPreset` or its name.
        seed: integer seed (shake, distractors, textures' placement, noise).
        size: (width, height) in `SIZE_RANGE`.
        seconds: duration, > 0.
        fps: frame rate; None takes the preset's.

    Raises:
        ValueError: unknown preset, bad size, non-positive seconds or fps.
    """

    def __init__(self, preset: TrackingPreset | str, seed: int = 0,
                 size: tuple[int, int] = (640, 360), seconds: float = 4.0,
                 fps: float | None = None):
        self.preset = get_tracking_preset(preset) if isinstance(preset, str) else preset
        if not isinstance(self.preset, TrackingPreset):
            raise ValueError(f"preset must be a TrackingPreset or a name, got {preset!r}")
        self.width, self.height = validate_size(size)
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds must be positive, got {seconds!r}")
        rate = self.preset.fps if fps is None else fps
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"fps must be positive, got {fps!r}")
        self.seed = int(seed)
        self.fps = float(rate)
        self.n_frames = max(1, int(round(seconds * self.fps)))
        self.times = np.arange(self.n_frames) / self.fps
        self.scale = self.width / REFERENCE_WIDTH
        W, H = self.width, self.height
        self._centre = ((W - 1) / 2.0, (H - 1) / 2.0)
        rng = np.random.default_rng([self.seed, 0x7AC4])
        self._draw_shake(rng)
        self._draw_fish(rng)
        self._texture_rng_seed = int(rng.integers(2**31))
        # Fish sprite: one for all (similar fish), sized for the largest image length.
        self._paths = self._fish_paths(self.times)
        # Where each fish was when the shutter opened (its motion blur).
        self._shutter_s = self.preset.camera.exposure / self.fps
        self._paths_open = self._fish_paths(self.times - self._shutter_s)
        max_len = float(np.max(self._paths["length"]))
        settings = self.preset.render
        lo, hi = settings.sprite_length_px
        self.sprite: FishSprite = fish_sprite(self.preset.look, self.preset.proportions,
                                              int(min(hi, max(lo, math.ceil(max_len)))),
                                              settings.sprite_phases,
                                              math.radians(settings.beat_amplitude_deg),
                                              self.preset.fish_prior)
        self._H = np.stack([self._world_to_image(t) for t in self.times])
        self._canvas: np.ndarray | None = None
        self._noise_bank: np.ndarray | None = None
        self._textures: tuple[str, ...] = ()
        self.truth = self._compute_truth()

    # ------------------------------------------------------------------ camera
    def _draw_shake(self, rng: np.random.Generator) -> None:
        cam = self.preset.camera
        n = max(1, cam.shake_terms)
        # Five components: x, y (pixels), roll (radians), tilt x, tilt y (h20, h21 · width).
        self._shake_freq = rng.uniform(*cam.shake_hz, size=(5, n))
        self._shake_phase = rng.uniform(0.0, 2 * math.pi, size=(5, n))
        amp = rng.uniform(0.5, 1.0, size=(5, n))
        self._shake_amp = amp / np.sqrt(np.sum(amp * amp, axis=1, keepdims=True))

    def _shake(self, t: float) -> np.ndarray:
        """(5,) shake components at time t, each with RMS-normalised unit amplitude."""
        return np.sum(self._shake_amp * np.sin(2 * math.pi * self._shake_freq * t
                                               + self._shake_phase), axis=1) * math.sqrt(2)

    def _nominal(self, t: float) -> np.ndarray:
        """Nominal camera: background (frame-0 nominal pixels) → image, without shake."""
        cam = self.preset.camera
        cx, cy = self._centre
        pan = np.asarray(cam.pan_px_s) * self.scale * t
        zoom = 1.0 + cam.zoom_per_s * t
        return _translate(cx, cy) @ _similarity(math.radians(cam.roll_deg_s * t), zoom, zoom) \
            @ _translate(-cx - pan[0], -cy - pan[1])

    def _shake_h(self, t: float) -> np.ndarray:
        """The shake: nominal image → image (translation, roll, perspective wobble)."""
        cam = self.preset.camera
        sx, sy, roll, gx, gy = self._shake(t)
        cx, cy = self._centre
        P = np.eye(3)
        P[2, 0] = cam.shake_tilt * gx / self.width
        P[2, 1] = cam.shake_tilt * gy / self.width
        shift = cam.shake_px * self.scale
        return _translate(cx + shift * sx, cy + shift * sy) \
            @ _similarity(math.radians(cam.shake_roll_deg) * roll, 1.0, 1.0) @ P \
            @ _translate(-cx, -cy)

    def _world_to_image(self, t: float) -> np.ndarray:
        """Background (frame-0 nominal pixels) → image at time t."""
        return self._shake_h(t) @ self._nominal(t)

    # ------------------------------------------------------------------ fish
    def _draw_fish(self, rng: np.random.Generator) -> None:
        p = self.preset
        dist = p.distractors
        n = len(dist.crossing_times_s)
        self._dist_angle = np.radians(rng.uniform(*dist.angle_deg, n)) \
            * np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
        self._dist_speed = rng.uniform(*dist.speed, n)
        self._dist_offset = rng.uniform(*dist.offset, n) \
            * np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
        self._dist_length = rng.uniform(*dist.length, n)
        self._beat_phase = rng.uniform(0.0, 1.0, p.n_fish)
        self._gain = rng.uniform(*p.render.fish_gain_range, p.n_fish) * p.water.fish_gain
        self.depths = np.array([p.target.depth, *dist.depths], dtype=np.float64)
        # Drawing order; among equal depths the later fish is drawn over the earlier one.
        self._far_to_near = np.argsort(self.depths, kind="stable")
        self.target_id = 0

    def _target_path(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tgt = self.preset.target
        pts = np.asarray(tgt.waypoints, dtype=np.float64) * [self.width, self.height]
        return _loop_path(pts, np.asarray(tgt.durations_s, dtype=np.float64), t)

    def _fish_paths(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Positions (N, F, 2) and velocities (N, F, 2) under the nominal camera, and
        lengths (N, F), at times *t* (N,)."""
        p = self.preset
        tgt, dist = p.target, p.distractors
        target_pos, target_vel = self._target_path(t)
        pos, vel = [target_pos], [target_vel]
        base_len = tgt.length * self.width
        growth = 2.0 ** (tgt.growth_per_s * np.minimum(t, tgt.growth_s))
        lengths = [base_len * growth]
        W = self.width
        for j, tc in enumerate(dist.crossing_times_s):
            c_pos, c_vel = self._target_path(np.array([tc]))
            heading = math.atan2(c_vel[0, 1], c_vel[0, 0]) + self._dist_angle[j]
            u = np.array([math.cos(heading), math.sin(heading)])
            nrm = np.array([-u[1], u[0]])
            length = self._dist_length[j] * base_len
            R = dist.turn_distance * W
            v = self._dist_speed[j] * W
            s = v * (t - tc)
            m = np.mod(s + R, 4 * R)
            along = R - np.abs(m - 2 * R)                  # triangle wave: out and back
            sign = np.sign(2 * R - m)
            pos.append(c_pos[0] + nrm * self._dist_offset[j] * length + along[:, None] * u)
            vel.append((sign * v)[:, None] * u)
            lengths.append(np.full_like(t, length))
        return {"pos": np.stack(pos, axis=1), "vel": np.stack(vel, axis=1),
                "length": np.stack(lengths, axis=1)}

    def _placement(self, k: int, i: int, shutter_open: bool = False
                   ) -> tuple[np.ndarray, int, int, np.ndarray]:
        """(M, level, phase, centre): the 3×3 transform from sprite level-ℓ pixels to image
        pixels of fish *i* at frame *k* (or when its shutter opened, for motion blur), its
        mip level and tail-beat phase, and its body centre's image position (2,)."""
        t = float(self.times[k])
        paths = self._paths
        if shutter_open:
            t -= self._shutter_s
            paths = self._paths_open
        pos, vel, length = (paths[name][k, i] for name in ("pos", "vel", "length"))
        G = self._shake_h(t)
        sprite = self.sprite
        scale = float(length) / sprite.length_px
        level = level_for_scale(scale, len(sprite.levels))
        angle = math.atan2(vel[1], vel[0])
        flip = -1.0 if vel[0] < 0 else 1.0             # swimming left: keep the back up
        f = 2.0 ** level
        # Level-ℓ pixel x_ℓ sits at level-0 pixel f·(x_ℓ + 0.5) − 0.5 (pyrDown's centres).
        to_level0 = np.array([[f, 0.0, 0.5 * f - 0.5], [0.0, f, 0.5 * f - 0.5], [0, 0, 1.0]])
        A = _translate(pos[0], pos[1]) @ _similarity(angle, scale, scale * flip) \
            @ _translate(-sprite.centre[0], -sprite.centre[1]) @ to_level0
        phase = int(math.floor((self.preset.tail_beat_hz * t + self._beat_phase[i])
                               * sprite.phases)) % sprite.phases
        return G @ A, level, phase, _apply(G, np.asarray(pos)[None, :])[0]

    def _warp_fish(self, k: int, i: int, channels: slice, pad: int = 0
                   ) -> tuple[np.ndarray, tuple[int, int]] | None:
        """Fish *i* warped into its unclipped image ROI: (array (h, w[, c]), (x0, y0)), or
        None when it lies wholly outside the frame (grown by *pad*)."""
        M, level, phase, _ = self._placement(k, i)
        src = self.sprite.levels[level][phase]
        h, w = src.shape[:2]
        corners = _apply(M, np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5],
                                      [-0.5, h - 0.5]]))
        x0, y0 = np.floor(corners.min(axis=0)).astype(int) - 1 - pad
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 2 + pad
        if x1 <= 0 or y1 <= 0 or x0 >= self.width or y0 >= self.height:
            return None
        Mr = _translate(-x0, -y0) @ M
        out = cv2.warpPerspective(np.ascontiguousarray(src[..., channels]), Mr,
                                  (int(x1 - x0), int(y1 - y0)), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out, (int(x0), int(y0))

    def _masks(self, k: int) -> tuple[list, list, np.ndarray]:
        """Per fish: full in-frame mask (H, W) or None, visible mask or None; and the
        silhouette areas (F,) (inside the frame or not)."""
        W, H = self.width, self.height
        F = self.preset.n_fish
        full: list = [None] * F
        area = np.zeros(F)
        for i in range(F):
            warped = self._warp_fish(k, i, slice(3, 4))
            if warped is None:
                continue
            alpha, (x0, y0) = warped
            mask = alpha >= self.preset.render.mask_level
            area[i] = mask.sum()
            frame_mask = np.zeros((H, W), bool)
            xs0, ys0 = max(0, x0), max(0, y0)
            xs1, ys1 = min(W, x0 + mask.shape[1]), min(H, y0 + mask.shape[0])
            if xs1 > xs0 and ys1 > ys0:
                frame_mask[ys0:ys1, xs0:xs1] = mask[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0]
                full[i] = frame_mask
        visible: list = [None] * F
        order = self._far_to_near[::-1]                  # near to far
        cover = np.zeros((H, W), bool)
        for i in order:
            if full[i] is not None:
                visible[i] = full[i] & ~cover
                cover |= full[i]
        return full, visible, area

    def _compute_truth(self) -> SequenceTruth:
        N, F = self.n_frames, self.preset.n_fish
        boxes = np.full((N, F, 4), np.nan)
        frac = np.zeros((N, F))
        centres = np.zeros((N, F, 2))
        for k in range(N):   # a few small warps per frame, no background
            full, visible, area = self._masks(k)
            for i in range(F):
                if full[i] is not None:
                    boxes[k, i] = mask_bbox(full[i])
                    if area[i] > 0:
                        frac[k, i] = visible[i].sum() / area[i]
            G = self._shake_h(float(self.times[k]))
            centres[k] = _apply(G, self._paths["pos"][k])
        H0inv = np.linalg.inv(self._H[0])
        homog = np.stack([h @ H0inv for h in self._H])
        homog /= homog[:, 2:3, 2:3]
        return SequenceTruth(
            preset=self.preset.name, seed=self.seed, size=(self.width, self.height),
            fps=self.fps, n_frames=N, target_id=self.target_id, times_s=self.times.copy(),
            boxes=boxes, visible=frac >= self.preset.min_visible_fraction,
            visible_fraction=frac, centres=centres, lengths_px=self._paths["length"].copy(),
            homography=homog, textures=self._texture_sources())

    # ------------------------------------------------------------------ background
    def _texture_sources(self) -> tuple[str, ...]:
        return tuple(natural_texture(name).source for name, _, _ in self.preset.wall.textures)

    def _build_canvas(self) -> None:
        """The background plane's albedo, covering everything the camera sees."""
        W, H = self.width, self.height
        corners = np.array([[0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]], np.float64)
        seen = np.concatenate([_apply(np.linalg.inv(h), corners) for h in self._H])
        settings = self.preset.render
        margin = settings.canvas_margin * W
        lo = np.floor(seen.min(axis=0) - margin)
        hi = np.ceil(seen.max(axis=0) + margin)
        self._canvas_origin = lo
        cw, ch = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        wall = self.preset.wall
        rng = np.random.default_rng([self.seed, self._texture_rng_seed])
        fine = np.zeros((ch, cw), np.float32)
        for name, weight, tile_frac in wall.textures:
            tex = natural_texture(name).image
            if name == "brick":   # mortar lines horizontal and dark: ledges and crevices
                tex = 1.0 - tex.T
            tile = max(8, int(round(tile_frac * W)))
            tex = cv2.resize(tex, (tile, tile), interpolation=cv2.INTER_AREA
                             if tile < tex.shape[0] else cv2.INTER_LINEAR)
            off = (int(rng.integers(2 * tile)), int(rng.integers(2 * tile)))
            fine += np.float32(weight) * _mirror_tile(tex, (ch, cw), off)
        # Zero mean and a fixed spread: mixing photographs must not flatten them.
        fine = (fine - fine.mean()) * np.float32(settings.fine_sd
                                                 / max(float(fine.std()), 1e-6))
        # A smooth random displacement breaks the mirror tiling's straight symmetry lines
        # into organic shapes.
        warp = settings.domain_warp * W
        gx, gy = np.meshgrid(np.arange(cw, dtype=np.float32), np.arange(ch, dtype=np.float32))
        fine = cv2.remap(fine, gx + np.float32(warp) * _smooth_noise(rng, (ch, cw), 0.2 * W),
                         gy + np.float32(warp) * _smooth_noise(rng, (ch, cw), 0.2 * W),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        relief = _smooth_noise(rng, (ch, cw), 0.22 * W)
        moss_field = _smooth_noise(rng, (ch, cw), 0.15 * W)
        thresh = np.float32(np.quantile(moss_field[::7, ::7], 1.0 - wall.moss_cover))
        moss = 1.0 / (1.0 + np.exp((thresh - moss_field) / np.float32(settings.moss_edge)))
        rgb = (np.asarray(wall.rock_rgb, np.float32) * (1 - moss[..., None])
               + np.asarray(wall.moss_rgb, np.float32) * moss[..., None])
        # Median shading 1: lit slabs brighten, hollows darken (multiplicatively: they go deep).
        relief = relief - np.float32(np.median(relief[::7, ::7]))
        shade = np.exp(np.float32(wall.relief) * relief) * (1.0 + wall.contrast * fine)
        canvas = rgb * np.clip(shade, 0.05, None)[..., None]
        if wall.kind == "seagrass":
            # Open water above the bed: the bed's ragged top edge, a soft fade.
            rows = np.arange(ch, dtype=np.float32)[:, None] + np.float32(lo[1])
            top = wall.grass_top * H + 0.06 * H * _smooth_noise(rng, (1, cw), 0.05 * W)
            bed = np.clip((rows - top) / (0.04 * H), 0.0, 1.0)
            canvas = canvas * bed[..., None]
        for _ in range(wall.branches):
            # A dark branch across the wall: a thick anti-aliased line, textured.
            mask = np.zeros((ch, cw), np.float32)
            x_a = rng.uniform(0.1, 0.9) * cw
            x_b = x_a + rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.8) * ch  # diagonal
            p0 = (int(x_a), int(-0.1 * ch))
            p1 = (int(x_b), int(1.1 * ch))
            thick = max(2, int(wall.branch_width * W * rng.uniform(0.7, 1.3)))
            cv2.line(mask, p0, p1, 1.0, thick, cv2.LINE_AA)
            # A round branch: lit along its middle, dark at its sides (a cylinder's profile
            # from the distance to its edge); rough bark.
            inside = cv2.distanceTransform((mask > 0.5).astype(np.uint8), cv2.DIST_L2, 3)
            r = np.clip(inside / np.float32(0.5 * thick), 0.0, 1.0)
            round_ = np.sqrt(1.0 - (1.0 - r) ** 2)
            bark = np.asarray(wall.branch_rgb, np.float32) \
                * ((0.4 + 1.2 * round_) * (1.0 + 1.5 * fine))[..., None]
            canvas = canvas * (1 - mask[..., None]) + bark * mask[..., None]
        self._canvas = np.ascontiguousarray(canvas, dtype=np.float32)
        # Veiling light and vignette in image coordinates.
        water = self.preset.water
        v = np.arange(H, dtype=np.float32)[:, None] / max(H - 1, 1)
        u = np.arange(W, dtype=np.float32)[None, :] / max(W - 1, 1)
        gain = 1.0 + water.veil_top_gain * (1.0 - 2.0 * v)
        self._veil = (gain[..., None] * np.asarray(water.veil_rgb, np.float32)
                      * np.ones((1, W, 1), np.float32)).astype(np.float32)
        self._veil_wall = np.ascontiguousarray(self._veil * np.float32(
            1.0 - water.wall_transmission))
        r2 = ((u - 0.5) ** 2 + (v - 0.5) ** 2) / 0.5
        self._vignette = np.ascontiguousarray(np.repeat(
            (1.0 - water.vignette * r2).astype(np.float32)[..., None], 3, axis=2))
        if wall.kind == "seagrass":
            step = settings.sway_grid_step
            gy, gx = np.mgrid[0:H:step, 0:W:step].astype(np.float32)
            self._sway_grid = (gx, gy)
            self._base_map = np.meshgrid(np.arange(W, dtype=np.float32),
                                         np.arange(H, dtype=np.float32))

    def _background(self, k: int) -> np.ndarray:
        if self._canvas is None:
            self._build_canvas()
        W, H = self.width, self.height
        Hc = self._H[k] @ _translate(*self._canvas_origin)    # canvas pixel → image
        bg = cv2.warpPerspective(self._canvas, Hc, (W, H), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
        wall = self.preset.wall
        t = float(self.times[k])
        if wall.kind == "seagrass":
            gx, gy = self._sway_grid
            lean = np.clip(1.0 - (gy / H - wall.grass_top) / (1.0 - wall.grass_top), 0.3, 1.0)
            dx = wall.sway_px * self.scale * lean * np.sin(
                2 * math.pi * (t / wall.sway_period_s + gx / (wall.sway_wavelength * W)))
            dx = cv2.resize(dx.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
            bx, by = self._base_map
            bg = cv2.remap(bg, bx + dx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # Camera motion blur: the frame centre's image motion while the shutter is open.
        exposure = self.preset.camera.exposure
        if exposure > 0:
            c = np.array([self._centre])
            t0 = t - exposure / self.fps
            prev = _apply(self._world_to_image(t0) @ np.linalg.inv(self._H[k]), c)[0]
            kernel = _line_kernel(*(c[0] - prev))
            if kernel is not None:
                bg = cv2.filter2D(bg, -1, kernel, borderType=cv2.BORDER_REFLECT)
        return bg

    # ------------------------------------------------------------------ rendering
    def render(self, k: int, layers: bool = False, hide: tuple[int, ...] = ()
               ) -> np.ndarray | tuple[np.ndarray, FrameLayers]:
        """Render frame *k*: (H, W, 3) uint8 RGB (and its `FrameLayers` with *layers*).

        *hide* lists fish ids left out of the image (a background plate, or a frame to
        compare with: the truth and the layers still describe every fish).

        Raises:
            IndexError: *k* outside 0 … n_frames − 1.
        """
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} outside 0 … {self.n_frames - 1}")
        p = self.preset
        water = p.water
        W, H = self.width, self.height
        img = cv2.scaleAdd(self._background(k), float(water.wall_transmission),
                           self._veil_wall)
        exposure = p.camera.exposure
        for i in self._far_to_near:
            if i in hide:
                continue
            kernel = None
            if exposure > 0:
                # The fish's image motion (its own and the camera's) while the shutter is open.
                c1 = self._placement(k, i)[3]
                c0 = self._placement(k, i, shutter_open=True)[3]
                kernel = _line_kernel(*(c1 - c0))
            pad = 0 if kernel is None else kernel.shape[0] // 2 + 1
            warped = self._warp_fish(k, i, slice(0, 4), pad)
            if warped is None:
                continue
            rgba, (x0, y0) = warped
            xs0, ys0 = max(0, x0), max(0, y0)
            xs1, ys1 = min(W, x0 + rgba.shape[1]), min(H, y0 + rgba.shape[0])
            if xs1 <= xs0 or ys1 <= ys0:
                continue
            d = float(self.depths[i])
            tf = np.float32(water.fish_transmission[0]
                            + (water.fish_transmission[1] - water.fish_transmission[0]) * d)
            veil = self._veil[ys0:ys1, xs0:xs1]
            roi = rgba[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0]
            alpha = roi[..., 3:4]
            seen = roi[..., :3] * np.float32(self._gain[i]) * tf + veil * (1 - tf) * alpha
            layer = np.concatenate([seen, alpha], axis=-1)
            if kernel is not None:
                layer = cv2.filter2D(layer, -1, kernel, borderType=cv2.BORDER_CONSTANT)
            region = img[ys0:ys1, xs0:xs1]
            img[ys0:ys1, xs0:xs1] = region * (1 - layer[..., 3:4]) + layer[..., :3]
        img = cv2.multiply(img, self._vignette)
        sigma = water.blur_sigma_px * self.scale
        if sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        if water.noise_sd > 0:
            img = cv2.add(img, self._noise(k))
        # Display gamma: the scene is linear light, the video sRGB-like; 8-bit with rounding
        # and saturation at 1.
        np.maximum(img, 0.0, out=img)
        image = cv2.convertScaleAbs(cv2.pow(img, 1.0 / p.render.display_gamma), alpha=255.0)
        if not layers:
            return image
        full, visible, _ = self._masks(k)
        empty = np.zeros((H, W), bool)
        return image, FrameLayers([m if m is not None else empty for m in full],
                                  [m if m is not None else empty for m in visible])

    def _noise(self, k: int) -> np.ndarray:
        """Sensor noise of frame *k*: a seeded crop of one of two noise fields drawn once
        (a fresh draw per frame costs more than the rest of the frame); the crop's offset is
        drawn per frame, so consecutive frames' noise is unrelated."""
        W, H = self.width, self.height
        pad = self.preset.render.noise_pad_px
        if self._noise_bank is None:
            rng = np.random.default_rng([self.seed, 0x7AC4, 2])
            self._noise_bank = np.float32(self.preset.water.noise_sd) * rng.standard_normal(
                (2, H + pad, W + pad, 3), np.float32)
        pick = np.random.default_rng([self.seed, 0x7AC4, 3, k]).integers(0, pad, 3)
        return self._noise_bank[pick[0] % 2, pick[1]:pick[1] + H, pick[2]:pick[2] + W]

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
        """Render frames *start* … *stop* − 1 one at a time (RGB uint8)."""
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        for k in range(start, stop):
            yield self.render(k)


def tracking_sequence(preset: TrackingPreset | str, seed: int = 0,
                      size: tuple[int, int] = (640, 360), seconds: float = 4.0,
                      fps: float | None = None
                      ) -> tuple[Iterator[np.ndarray], SequenceTruth]:
    """A synthetic tracking sequence: (frame iterator, truth).

    The iterator renders each frame when asked for it ((H, W, 3) uint8 RGB); the truth is
    complete at once (see `SequenceTruth`). Deterministic: the same arguments give the same
    frames and truth. The truth of frame k does not depend on *seconds*; the background
    does (its canvas covers what this sequence's camera sees).

    Args:
        preset: a name of `fishtrack.synth.TRACKING_PRESETS` ("aquarium_pan",
            "aquarium_crossing", "seagrass_approach", "handheld_shake") or a
            `TrackingPreset`.
        seed: integer seed.
        size: (width, height); 640×360 … 1920×1080 are the designed sizes.
        seconds: duration.
        fps: frame rate; None takes the preset's (30 Hz).

    Raises:
        ValueError: unknown preset name, bad size, seconds or fps.

    Example:
        >>> frames, truth = tracking_sequence("aquarium_pan", seed=0, size=(640, 360))
        >>> first = next(frames); first.shape, truth.target_boxes[0]   # doctest: +SKIP
    """
    scene = TrackingScene(preset, seed=seed, size=size, seconds=seconds, fps=fps)
    return scene.frames(), scene.truth


def _fmt(value) -> str:
    if isinstance(value, (float, np.floating)):
        return "" if math.isnan(value) else repr(float(value))
    return str(value)


def write_tracking_sequence(path: str | Path, preset: str, seed: int = 0,
                            size: tuple[int, int] = (640, 360), seconds: float = 4.0,
                            fps: float | None = None, progress: bool = False) -> Path:
    """Write a tracking sequence to folder *path*: ``video.mkv`` (HuffYUV, lossless where the
    OpenCV build has it, else ``video.avi``), ``truth.csv`` (`TRACK_TRUTH_COLUMNS`, one row
    per frame and fish), ``camera.csv`` (`CAMERA_COLUMNS`) and ``sequence.json`` (preset,
    seed, size, fps, frame count, target id, the target's first visible box, textures).

    Returns:
        The folder.
    """
    from ..video import VideoWriter

    scene = TrackingScene(preset, seed=seed, size=size, seconds=seconds, fps=fps)
    truth = scene.truth
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    video = "video.mkv"
    writer = VideoWriter(out / video, scene.fps, (scene.width, scene.height))
    if not writer.lossless:  # pragma: no cover - depends on the OpenCV build
        writer.close()
        (out / video).unlink(missing_ok=True)
        video = "video.avi"
        writer = VideoWriter(out / video, scene.fps, (scene.width, scene.height))
    frames = scene.frames()
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=scene.n_frames, desc=f"synth {truth.preset}",
                      unit="frame")
    with writer:
        for image in frames:
            writer.write(image)
    with (out / "truth.csv").open("w", newline="", encoding="utf-8") as fh:
        rows = csv.writer(fh)
        rows.writerow(TRACK_TRUTH_COLUMNS)
        for row in truth.rows():
            rows.writerow([_fmt(row[c]) for c in TRACK_TRUTH_COLUMNS])
    with (out / "camera.csv").open("w", newline="", encoding="utf-8") as fh:
        rows = csv.writer(fh)
        rows.writerow(CAMERA_COLUMNS)
        for k in range(truth.n_frames):
            rows.writerow([k, repr(float(truth.times_s[k]))]
                          + [repr(float(v)) for v in truth.homography[k].ravel()])
    seen = np.nonzero(truth.target_visible)[0]
    first = None if len(seen) == 0 else {
        "frame": int(seen[0]), "box": [float(v) for v in truth.target_boxes[seen[0]]]}
    meta = {"preset": truth.preset, "seed": truth.seed, "size": list(truth.size),
            "fps": truth.fps, "n_frames": truth.n_frames, "n_fish": truth.n_fish,
            "target_id": truth.target_id, "target_first_visible": first, "video": video,
            "truth": "truth.csv", "camera": "camera.csv", "textures": list(truth.textures),
            "homography": "camera.csv maps a background pixel of frame 0 to frame k"}
    (out / "sequence.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return out
