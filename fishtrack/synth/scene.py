"""The water scene of the synthetic dives: veiling light, sediment floor and seaweed, the kelp
occluder, marine snow (everything in the view but the fish).

Image formation: per colour channel c, a surface at distance r along the ray is seen as
``J·exp(−β_c r) + B_c(u, v)·(1 − exp(−β_c r))``, J its lit albedo, β_c the attenuation and B
the veiling (backscatter) light, bright and non-uniform (brighter towards the surface, with a
glow patch and a static low-frequency texture). The numbers are
`fishtrack.core.config.synthetic_dive.DiveSceneConfig`; the water's are the scenario's `WaterParams`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..core.config.camera import CameraIntrinsics
from ..core.config.synthetic_dive import DiveSceneConfig
from .fish import smoothstep
from .scenarios import Scenario
from .trajectory import FishTrajectory

__all__ = ["DiveScene"]


class DiveScene:
    """The static and animated scene of one dive.

    Random draws come from *rng* in a fixed order (veiling light, then snow here; the
    renderer then draws the tail-beat phases and calls `draw_seaweed`): the order is part of
    what keeps a seeded dive reproducible bit for bit.

    Args:
        scenario: the preset (its water, and which extras it has).
        camera: intrinsics of the synthetic camera.
        seed: the dive's seed (the flicker's phase).
        seconds: dive length (the kelp sweep is timed by it).
        target: the target fish's trajectory (the kelp sweeps across it).
        rng: the dive's scene random generator.
        scale: image width / the reference width of the pixel sizes.
        config: `DiveSceneConfig`.
    """

    def __init__(self, scenario: Scenario, camera: CameraIntrinsics, seed: int,
                 seconds: float, target: FishTrajectory, rng: np.random.Generator,
                 scale: float, config: DiveSceneConfig):
        self.scenario = scenario
        self.camera = camera
        self.seed = int(seed)
        self.seconds = float(seconds)
        self.target = target
        self.scale = scale
        self.config = cfg = config
        H, W = camera.height, camera.width
        water = scenario.water
        # Static veiling light: vertical gradient (surface light from above), a soft
        # glow patch, low-frequency texture.
        v = np.arange(H, dtype=np.float64)[:, None] / max(H - 1, 1)
        u = np.arange(W, dtype=np.float64)[None, :] / max(W - 1, 1)
        gradient = 1.0 + water.veiling_top_gain * (0.5 - v)
        gu, gv = rng.uniform(*cfg.glow_centre_u), rng.uniform(*cfg.glow_centre_v)
        aspect = H / W
        glow = water.glow_gain * np.exp(-((u - gu) ** 2 + ((v - gv) * aspect) ** 2)
                                        / (2 * water.glow_sigma_frac ** 2))
        coarse = rng.standard_normal(cfg.veiling_texture_grid)
        texture = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC)
        texture = texture / max(np.abs(texture).max(), 1e-9)
        gain = gradient * (1.0 + glow) * (1.0 + water.veiling_texture * texture)
        self.veiling = gain[..., None] * np.asarray(water.veiling_rgb)[None, None, :]
        self.beta = np.asarray(water.attenuation_per_m, dtype=np.float64)
        # Marine snow: particles in a box in front of the camera, drifting.
        n = water.snow_count
        sd = cfg.snow_velocity_sd_m_s
        self._snow_pos = np.stack([rng.uniform(*cfg.snow_range_m, n), rng.uniform(-1, 1, n),
                                   rng.uniform(-1, 1, n)], axis=1)
        self._snow_vel = np.stack([rng.normal(0, sd[0], n), rng.normal(0, sd[1], n),
                                   rng.normal(cfg.snow_sink_m_s, sd[2], n)], axis=1)
        self._snow_gain = rng.uniform(*cfg.snow_gain_range, n)

    def draw_seaweed(self, rng: np.random.Generator) -> None:
        """Draw the seaweed strands and the floor texture (scenarios with ``seaweed``)."""
        if not self.scenario.seaweed:
            return
        cfg, W, H = self.config, self.camera.width, self.camera.height
        # Seaweed strands: base column, height fraction, width, sway phase, distance.
        m = max(cfg.weed_min_count, int(cfg.weed_count * self.scale))
        self._weed = np.stack([rng.uniform(*cfg.weed_base_u, m) * W,
                               rng.uniform(*cfg.weed_height_frac, m) * H,
                               rng.uniform(*cfg.weed_width_px, m) * self.scale,
                               rng.uniform(0, 2 * math.pi, m),
                               rng.uniform(*cfg.weed_distance_m, m)], axis=1)
        floor_tex = cv2.resize(rng.standard_normal(cfg.floor_texture_grid), (W, H),
                               interpolation=cv2.INTER_CUBIC)
        self._floor_tex = 1.0 + cfg.floor_texture_gain * floor_tex \
            / max(np.abs(floor_tex).max(), 1e-9)

    # ------------------------------------------------------------------ background
    def _floor(self) -> tuple[slice, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The sediment floor's per-dive constants (rows it reaches, its weight, its lit
        albedo seen through the water, the water's share), computed on first use."""
        if getattr(self, "_floor_consts", None) is None:
            H = self.camera.height
            cfg = self.config
            # The bottom 30 %, from 2.5 m near the (soft) horizon to 1.0 m at the bottom row.
            v = np.arange(H, dtype=np.float64)
            horizon = cfg.floor_horizon_frac * H
            frac = np.clip((v - horizon) / (H - horizon), 0.0, 1.0)
            d_far, d_near = cfg.floor_distance_m
            floor_dist = (d_far - (d_far - d_near) * frac)[:, None, None]
            edge_offset, edge_width = cfg.floor_edge_frac
            floor_w = smoothstep((v - horizon + edge_offset * H)
                                 / (edge_width * H))[:, None, None]
            t_floor = np.exp(-self.beta * floor_dist)
            floor_rgb = np.asarray(cfg.floor_rgb) * self._floor_tex[..., None]
            # Rows where the weight is 0 keep the veiling light as it is (0·x + 1·bg = bg).
            reached = np.flatnonzero(floor_w[:, 0, 0] != 0.0)
            rows = slice(int(reached[0]), H) if reached.size else slice(H, H)
            self._floor_consts = (rows, floor_w[rows], (floor_rgb * t_floor)[rows],
                                  (1 - t_floor)[rows], (1 - floor_w)[rows])
        return self._floor_consts

    def background(self, t: float) -> np.ndarray:
        """The view without fish, kelp or snow at time *t*: (H, W, 3) float64 linear RGB."""
        H, W = self.camera.height, self.camera.width
        cfg = self.config
        flicker = 1.0 + cfg.flicker_gain * math.sin(2 * math.pi * t / cfg.flicker_period_s
                                                    + self.seed)
        bg = self.veiling * flicker
        if not self.scenario.seaweed:
            return bg
        rows, floor_w, floor_lit, water, other = self._floor()
        part = bg[rows]
        bg[rows] = floor_w * (floor_lit + part * water) + other * part
        # Seaweed strands: swaying bands rising from the bottom row.
        weed = self._weed
        rows = np.arange(H, dtype=np.float64)
        height_from_bottom = (H - 1 - rows)[None, :]                     # (1, H)
        rel = height_from_bottom / weed[:, 1:2]                           # (m, H)
        sway = cfg.weed_sway_px * self.scale * np.sin(
            2 * math.pi * t / cfg.weed_sway_period_s + weed[:, 3:4]) * rel ** 2
        centre = weed[:, 0:1] + sway + cfg.weed_wiggle_px * self.scale * np.sin(
            rows[None, :] / cfg.weed_wiggle_rows + weed[:, 3:4])
        taper_top, taper_floor = cfg.weed_taper
        halfw = 0.5 * weed[:, 2:3] * np.clip(taper_top - rel, taper_floor, 1.0)  # tapers up
        # Each strand covers, in each row it reaches, the columns within halfw of its centre:
        # test (as |col − centre| ≤ halfw) only a window of columns around it.
        k, r = np.nonzero(rel <= 1.0)
        c_k, h_k = centre[k, r], halfw[k, r]
        span = int(math.ceil(2.0 * float(h_k.max()))) + 4 if k.size else 0
        cols = np.floor(c_k - h_k)[:, None] - 1.0 + np.arange(span)[None, :]   # (n, span)
        inside = (np.abs(cols - c_k[:, None]) <= h_k[:, None]) & (cols >= 0) & (cols < W)
        which, _ = np.nonzero(inside)
        pixel = r[which] * W + cols[inside].astype(np.int64)
        dist = np.full(H * W, np.inf)
        np.minimum.at(dist, pixel, weed[k[which], 4])    # the nearest strand at each pixel
        lit = np.flatnonzero(np.isfinite(dist))
        t_w = np.exp(-self.beta * dist[lit][:, None])
        base, amp, rows_per_rad = cfg.weed_stripe
        stripes = base + amp * np.sin(rows / rows_per_rad)
        weed_rgb = np.asarray(cfg.weed_rgb)[None, :] * stripes[lit // W][:, None]
        flat = bg.reshape(-1, 3)
        flat[lit] = weed_rgb * t_w + self.veiling.reshape(-1, 3)[lit] * (1 - t_w)
        return bg

    # ------------------------------------------------------------------ kelp occluder
    def kelp_centre(self, t: float, v: np.ndarray, target_m: np.ndarray | None = None
                    ) -> np.ndarray:
        """Column of the kelp blade's centre line at rows *v* (it sweeps across the target's
        image position, passing it at mid-dive). *target_m*: the target's (1, 3) position
        at *t* when the caller has it (else it is computed)."""
        cfg = self.config
        if target_m is None:
            target_m = self.target.state(np.array([t])).position_m
        u_fish = self.camera.project(target_m)[0, 0]
        phase = t / max(self.seconds, 1e-6) - 0.5
        u_c = u_fish + cfg.kelp_sweep * self.camera.width * phase
        return u_c + cfg.kelp_wiggle_px * self.scale * np.sin(
            v / (cfg.kelp_wiggle_rows * self.scale) + t)

    @property
    def kelp_half_width_px(self) -> float:
        """Half the kelp blade's width in pixels."""
        cfg = self.config
        return 0.5 * self.camera.focal_px * cfg.kelp_width_m / cfg.kelp_distance_m

    def kelp_offset(self, t: float, u: np.ndarray, v: np.ndarray,
                    target_m: np.ndarray | None = None) -> np.ndarray:
        """Signed column distance (len(v), len(u)) of pixel coordinates *u*, *v* from the
        kelp blade's centre line (`kelp_centre`)."""
        return u[None, :] - self.kelp_centre(t, v, target_m)[:, None]

    def kelp_albedo(self, offset: np.ndarray) -> np.ndarray:
        """The kelp's lit albedo (…, 3) at column offsets *offset* from its centre line:
        a brighter midrib."""
        cfg = self.config
        half_w = self.kelp_half_width_px
        rib_base, rib_amp = cfg.kelp_rib
        rib = rib_base + rib_amp * np.cos(np.clip(offset / half_w, -1.0, 1.0) * math.pi)
        return np.asarray(cfg.kelp_rgb) * rib[..., None]

    def kelp(self, t: float, u: np.ndarray, v: np.ndarray, antialias: bool,
             target_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Kelp coverage (len(v), len(u)) in [0, 1] and its lit albedo (…, 3) at pixel
        coordinates *u* (columns) and *v* (rows). With *antialias* the coverage is the
        analytic fraction of a pixel inside the blade, else 0/1 (for supersamples)."""
        half_w = self.kelp_half_width_px
        offset = self.kelp_offset(t, u, v, target_m)
        if antialias:
            cover = np.clip(half_w - np.abs(offset) + 0.5, 0.0, 1.0)
        else:
            cover = (np.abs(offset) <= half_w).astype(np.float64)
        return cover, self.kelp_albedo(offset)

    # ------------------------------------------------------------------ marine snow
    def snow(self, t: float) -> np.ndarray:
        """Additive marine-snow image (H, W, 3): bright particles, dimmer with distance
        (attenuated, and less lit by backscatter), drifting and sinking slowly."""
        out = self.snow_intensity(t)
        if out is None:
            return np.zeros((self.camera.height, self.camera.width, 3))
        return out[..., None].astype(np.float64) * np.array(self.config.snow_rgb)

    def snow_intensity(self, t: float) -> np.ndarray | None:
        """The marine snow's brightness (H, W) float32 (`snow` is it times ``snow_rgb``),
        or None in water without snow. Zero away from the particles' blobs."""
        H, W = self.camera.height, self.camera.width
        cfg = self.config
        water = self.scenario.water
        if water.snow_count == 0:
            return None
        pos = self._snow_pos + self._snow_vel * t
        # Wrap into the box (X 0.15–3 m, lateral ±1 m) so particles keep coming.
        x0, x1 = cfg.snow_range_m
        pos[:, 0] = x0 + np.mod(pos[:, 0] - x0, x1 - x0)
        pos[:, 1:] = np.mod(pos[:, 1:] + 1.0, 2.0) - 1.0
        pos[:, 1:] *= pos[:, 0:1] * cfg.snow_spread  # spread over the frustum
        uv = self.camera.project(pos)
        dist = np.linalg.norm(pos, axis=1)
        # snow_brightness is the peak at 0.3 m; brightness falls as 1 / distance (less of the
        # lamp and veiling light reaches it) and with attenuation.
        ref = cfg.snow_ref_distance_m
        val = water.snow_brightness * self._snow_gain \
            * np.clip(ref / dist, cfg.snow_min_falloff, 1.0) \
            * np.exp(-0.5 * self.beta[1] * (dist - ref))
        ui = np.round(uv[:, 0]).astype(np.int64)
        vi = np.round(uv[:, 1]).astype(np.int64)
        inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        near = pos[:, 0] < cfg.snow_near_m
        far_img = np.zeros((H, W), np.float32)
        sel = inside & ~near
        np.add.at(far_img, (vi[sel], ui[sel]), val[sel].astype(np.float32))
        near_img = np.zeros((H, W), np.float32)
        sel = inside & near
        np.add.at(near_img, (vi[sel], ui[sel]), val[sel].astype(np.float32))
        # A blurred delta peaks at 1 / (2πσ²): scale in-focus blobs to peak at `val`, and
        # let out-of-focus ones spread `snow_near_energy` of the in-focus energy.
        s_far, s_near = (sig * self.scale for sig in cfg.snow_sigma_px)
        peak = 2 * math.pi * s_far * s_far
        out = cv2.GaussianBlur(far_img, (0, 0), s_far) * peak
        out += cv2.GaussianBlur(near_img, (0, 0), s_near) * (peak * cfg.snow_near_energy)
        return out
