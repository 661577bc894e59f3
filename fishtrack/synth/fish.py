"""Fish rendering: the fish's geometry and a closed-form ray caster for it.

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
- optionally (``FishProportions.flank_stripes``, off by default) dark stripes over the
  body's flank at a given angle and period in the flank's (s, z) plane (a barred fish);
- a notched dorsal fin and an anal fin in the mid-plane, and an eye near the snout;
- the caudal fin and peduncle lie in their own plane through s = −0.30 L, yawed by the tail
  beat.

The proportions are `fishtrack.core.config.synthetic_dive.FishProportions`, the colours and shading
`FishLook`. Rays are intersected with the ellipsoid and the fin planes in closed form, the
nearest hit wins; all of it is vectorised numpy over the rays given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..core.config.camera import FishPrior
from ..core.config.synthetic_dive import BASS_LOOK, FishLook, FishProportions, RenderSettings

#: Relative width by which the ray caster's candidate tests (which rays can reach a part)
#: are widened: far above rounding (1e-16), far below a ray's spacing, so that they skip
#: only rays that miss.
_CANDIDATE_SLACK = 1e-9

__all__ = ["FishGeometry", "FishPose", "FishLayer", "fish_axes", "render_fish",
           "fish_points", "fish_bbox_points", "supersample_for", "smoothstep"]

_DEFAULT_PROPORTIONS = FishProportions()


@dataclass(frozen=True)
class FishGeometry:
    """Dimensions of the rendered fish in metres (see the module docstring), and the
    dimensionless shape numbers of `FishProportions` the ray caster needs."""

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
    blotch_period: float = 0.1   # metres along s between body-line blotches
    blotch_gain: float = _DEFAULT_PROPORTIONS.blotch_gain
    dorsal_notch: tuple[float, float, float] = _DEFAULT_PROPORTIONS.dorsal_notch
    fin_profile_power: float = _DEFAULT_PROPORTIONS.fin_profile_power
    flank_stripes: tuple[float, float] | None = None  # (angle rad, period m) or None

    @classmethod
    def from_prior(cls, fish: FishPrior,
                   proportions: FishProportions = _DEFAULT_PROPORTIONS) -> "FishGeometry":
        p, L = proportions, fish.length_m
        snout_s = p.body_front[0] * L
        return cls(
            body_semi_axes=(p.body_front[0] * L, p.body_front[1] * L, p.body_front[2] * L),
            body_back_semi_axis=p.body_back_s * L,
            peduncle_start_s=p.peduncle_start_s * L,
            fin_start_s=p.fin_start_s * L,
            fin_full_s=p.fin_full_s * L,
            tail_tip_s=p.tail_tip_s * L,
            snout_s=snout_s,
            peduncle_half_heights=(p.peduncle_half_heights[0] * L,
                                   p.peduncle_half_heights[1] * L),
            tail_half_height=fish.tail_length_m / 2.0,
            fork_depth=p.fork_depth * L,
            tail_band=(p.tail_band[0] * L, p.tail_band[1] * L),
            body_band_front_s=p.body_band_front_s * L,
            body_band_half_width=fish.body_line_width_m / 2.0,
            dorsal_fin=(p.dorsal_fin[0] * L, p.dorsal_fin[1] * L, p.dorsal_fin[2] * L),
            anal_fin=(p.anal_fin[0] * L, p.anal_fin[1] * L, p.anal_fin[2] * L),
            eye=(p.eye[0] * L, p.eye[1] * L, p.eye[2] * L),
            # Written as the blotch period over the snout's share of L, so that it rounds
            # as it always has (the dives must stay bit-identical).
            blotch_period=p.blotch_period * snout_s / p.body_front[0],
            blotch_gain=p.blotch_gain,
            dorsal_notch=p.dorsal_notch,
            fin_profile_power=p.fin_profile_power,
            flank_stripes=(None if p.flank_stripes is None
                           else (float(p.flank_stripes[0]), float(p.flank_stripes[1]) * L)),
        )

    def body_half_height(self, s: np.ndarray) -> np.ndarray:
        """Half-height of the body at s (0 beyond the ends)."""
        a = np.where(s >= 0.0, self.body_semi_axes[0], self.body_back_semi_axis)
        return self.body_semi_axes[2] * np.sqrt(np.clip(1.0 - (s / a) ** 2, 0.0, 1.0))

    @property
    def tail_line_s(self) -> float:
        """s of the tail line's centre line."""
        return 0.5 * (self.tail_band[0] + self.tail_band[1])


def supersample_for(width: int, settings: RenderSettings = RenderSettings()) -> int:
    """Rays per pixel along each axis for an image *width* pixels wide."""
    return settings.supersample if width <= settings.supersample_width \
        else settings.supersample_wide


class FishPose(NamedTuple):
    """A fish's pose for one frame: body centre (3,) in the camera frame, heading, pitch,
    and the tail-beat yaw of the caudal fin about the peduncle (radians)."""

    centre: np.ndarray
    heading: float
    pitch: float
    tail_beat: float = 0.0


class FishLayer(NamedTuple):
    """One fish's rays: where they hit, how far, and the lit albedo there."""

    hit: np.ndarray    # (h, w) bool
    depth: np.ndarray  # (h, w) camera X of the hit (inf where no hit)
    rgb: np.ndarray    # (h, w, 3) lit albedo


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


def smoothstep(x: np.ndarray) -> np.ndarray:
    """3x² − 2x³ on x clipped to [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def fish_points(pose: FishPose, q: np.ndarray) -> np.ndarray:
    """Fish-local points (N, 3) → camera frame (N, 3)."""
    R = fish_axes(pose.heading, pose.pitch)
    return pose.centre[None, :] + q @ R


def fish_bbox_points(geom: FishGeometry) -> np.ndarray:
    """The 8 corners (8, 3) of a fish-local box that holds the whole fish, fins included."""
    A = geom.body_semi_axes
    s = np.array([geom.snout_s, geom.tail_tip_s])
    l_ = np.array([-A[1], A[1]])
    z = np.array([-max(A[2] + geom.dorsal_fin[2], geom.tail_half_height),
                  max(A[2] + geom.anal_fin[2], geom.tail_half_height)])
    return np.array(np.meshgrid(s, l_, z, indexing="ij")).reshape(3, -1).T


def render_fish(geom: FishGeometry, pose: FishPose, dirs: np.ndarray, albedo_gain: float,
                look: FishLook = BASS_LOOK) -> FishLayer:
    """Ray-cast one fish. *dirs* (h, w, 3) are rays (1, (u−cx)/f, (v−cy)/f) from the camera
    centre; returns the hits, their camera-X depth and the lit albedo (× *albedo_gain*).

    Each part's arithmetic runs only on the rays that can reach it (a conservative test
    first, `_CANDIDATE_SLACK`), element for element the same operations as a cast of every
    ray (`tests/test_synth_render_fast.py` holds that straightforward cast and checks the
    two are bit-identical).
    """
    R = fish_axes(pose.heading, pose.pitch)
    shape = dirs.shape[:-1]
    # The matrix products stay whole-array: BLAS rounds a row alike at any row count
    # (≥ 2), but not like an elementwise rewrite (it fuses multiply-adds).
    a = (dirs @ R.T).reshape(-1, 3)      # ray directions in fish axes, (n, 3)
    c = R @ pose.centre                  # q(t) = t a − c
    n = a.shape[0]
    a_s_, a_l, a_z = a[:, 0], a[:, 1], a[:, 2]
    A_front = np.asarray(geom.body_semi_axes)
    A_back = np.array([geom.body_back_semi_axis, A_front[1], A_front[2]])
    slack = _CANDIDATE_SLACK * (geom.snout_s - geom.tail_tip_s)
    # Body: a front and a rear half-ellipsoid sharing their s = 0 cross-section (a body that
    # tapers towards the tail). Nearest root of |(t a − c) / A| = 1 for each; a root counts
    # when its hit lies on that half. The halves share their l and z semi-axes.
    t_body = np.full(n, np.inf)
    al_s, az_s = a_l / A_front[1], a_z / A_front[2]
    sq_l, sq_z = al_s * al_s, az_s * az_s
    for A, front in ((A_front, True), (A_back, False)):
        c_s = c / A
        as_s = a_s_ / A[0]
        qa = as_s * as_s + sq_l + sq_z
        qb = as_s * c_s[0] + al_s * c_s[1] + az_s * c_s[2]
        qc = float(np.sum(c_s * c_s)) - 1.0
        disc = qb * qb - qa * qc
        cand = np.flatnonzero(disc >= 0.0)
        if cand.size == 0:
            continue
        t_half = (qb[cand] - np.sqrt(np.maximum(disc[cand], 0.0))) / qa[cand]
        s_hit = t_half * a_s_[cand] - c[0]
        ok = (t_half > 0.0) & ((s_hit >= 0.0) if front else (s_hit <= 0.0))
        before = t_body[cand]
        t_body[cand] = np.where(ok & (t_half < before), t_half, before)
    body_hit = np.isfinite(t_body)

    def plane_hit(den, num):
        """Ray parameter t of a plane, from den = a · normal and num = (c + point) · normal."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(np.abs(den) > 1e-12, num / den, np.inf)
        return np.where(t > 0.0, t, np.inf)

    # Caudal fin and peduncle: a plane through the peduncle's start, yawed by the tail beat.
    ped0, fin0, full, tip = geom.peduncle_start_s, geom.fin_start_s, geom.fin_full_s, \
        geom.tail_tip_s
    beat = pose.tail_beat
    cb, sb = math.cos(beat), math.sin(beat)
    e_t = np.array([cb, sb, 0.0])        # along the fin, towards the head
    pivot = np.array([ped0, 0.0, 0.0])
    normal_t = np.array([-sb, cb, 0.0])
    t_tail = plane_hit(a @ normal_t, float(np.dot(c + pivot, normal_t)))
    h0, h1 = geom.peduncle_half_heights
    H = geom.tail_half_height
    # Candidates: plane hits whose s along the fin (here without fused multiply-adds, so
    # widened by the slack) lies on [tip, ped0] and whose |z| is within the fin's height.
    cand = np.flatnonzero(np.isfinite(t_tail))
    tt = t_tail[cand]
    q0 = tt * a_s_[cand] - c[0]
    q1 = tt * a_l[cand] - c[1]
    z_t = tt * a_z[cand] - c[2]
    s_near = ped0 + ((q0 - ped0) * cb + q1 * sb)
    keep = (s_near >= tip - slack) & (s_near <= ped0 + slack) \
        & (np.abs(z_t) <= max(h0, h1, H) * (1.0 + _CANDIDATE_SLACK))
    cand, tt, q_t = cand[keep], tt[keep], np.stack([q0[keep], q1[keep], z_t[keep]], axis=1)
    s_t = ped0 + (q_t - pivot) @ e_t            # s measured along the (yawed) tail plane
    z_t = q_t[:, 2]
    half = np.where(s_t > fin0, h0 + (h1 - h0) * (ped0 - s_t) / (ped0 - fin0),
                    h1 + (H - h1) * (fin0 - s_t) / (fin0 - full))
    half = np.where(s_t < full, H, half)
    fork_cut = s_t < tip + geom.fork_depth * (1.0 - np.abs(z_t) / H)
    on_fin = (s_t <= ped0) & (s_t >= tip) & (np.abs(z_t) <= half) & ~fork_cut
    t_tail = np.full(n, np.inf)
    t_tail[cand[on_fin]] = tt[on_fin]
    s_f_all, z_f_all = np.zeros(n), np.zeros(n)
    s_f_all[cand], z_f_all[cand] = s_t, z_t
    # Dorsal (spiny front, soft rear, a notch between) and anal fins in the mid-plane l = 0
    # (a · (0, 1, 0) is a's l component exactly, however the product is rounded).
    t_mid = plane_hit(a_l, float(np.dot(c + np.zeros(3), np.array([0.0, 1.0, 0.0]))))
    d0, d1, dh = geom.dorsal_fin
    an0, an1, ah = geom.anal_fin
    cand = np.flatnonzero(np.isfinite(t_mid))
    tm = t_mid[cand]
    s_m = tm * a_s_[cand] - c[0]
    keep = (s_m >= min(d0, d1, an0, an1) - slack) & (s_m <= max(d0, d1, an0, an1) + slack)
    cand, tm, s_m = cand[keep], tm[keep], s_m[keep]
    z_m = tm * a_z[cand] - c[2]
    c_s = geom.body_half_height(s_m)
    notch_u, notch_w, notch_depth = geom.dorsal_notch
    power = geom.fin_profile_power
    # The fins' profiles (sin^power ≤ 1, the notch's factor ≤ max(1, 1 − depth)) never
    # exceed their full heights: rays beyond those bounds in z need no profile.
    dorsal_max = dh * max(1.0, 1.0 - notch_depth) * (1.0 + _CANDIDATE_SLACK) + slack
    anal_max = ah * (1.0 + _CANDIDATE_SLACK) + slack
    ud = (s_m - d0) / (d1 - d0)
    ua = (s_m - an0) / (an1 - an0)
    dorsal = np.flatnonzero((ud >= 0.0) & (ud <= 1.0) & (z_m <= -0.5 * c_s)
                            & (z_m >= -c_s - dorsal_max))
    anal = np.flatnonzero((ua >= 0.0) & (ua <= 1.0) & (z_m >= 0.5 * c_s)
                          & (z_m <= c_s + anal_max))
    u = ud[dorsal]
    dorsal_h = dh * np.sin(np.pi * np.clip(u, 0.0, 1.0)) ** power \
        * (1.0 - notch_depth * np.exp(-(((u - notch_u) / notch_w) ** 2)))
    u = ua[anal]
    anal_h = ah * np.sin(np.pi * np.clip(u, 0.0, 1.0)) ** power
    on_mid = np.zeros(cand.size, bool)
    on_mid[dorsal[z_m[dorsal] >= -c_s[dorsal] - dorsal_h]] = True
    on_mid[anal[z_m[anal] <= c_s[anal] + anal_h]] = True
    t_mid = np.full(n, np.inf)
    t_mid[cand[on_mid]] = tm[on_mid]
    caudal = t_tail <= t_mid                      # which fin a fin ray sees
    t_fin = np.minimum(t_tail, t_mid)
    fin_hit = np.isfinite(t_fin)
    caudal &= fin_hit
    # s and z of the fin each fin ray sees: the tail plane's, overwritten by the
    # mid-plane's where a ray sees a dorsal or anal fin.
    mid_idx = cand[on_mid]
    seen = ~caudal[mid_idx]
    s_f_all[mid_idx[seen]] = s_m[on_mid][seen]
    z_f_all[mid_idx[seen]] = z_m[on_mid][seen]

    use_body = t_body <= t_fin
    hit = body_hit | fin_hit
    depth = np.minimum(t_body, t_fin)

    # Shading, only where a ray hits: body rays (b) and fin rays (f).
    back_rgb, flank_rgb, belly_rgb = (np.asarray(look.back_rgb), np.asarray(look.flank_rgb),
                                      np.asarray(look.belly_rgb))
    fin_rgb0 = np.asarray(look.fin_rgb)
    rgb = np.zeros(a.shape)
    sel_b = hit & use_body
    sel_f = hit & ~use_body
    a_b = a[sel_b]
    q = t_body[sel_b][:, None] * a_b - c   # (n, 3) fish-local hit points on the body
    s_b, z_b = q[:, 0], q[:, 2]
    # Semi-axes of the half that was hit: they differ in s only, so z divides by one number.
    front = s_b[:, None] >= 0.0
    zn = np.clip(z_b / A_front[2], -1.0, 1.0)  # −1 back … +1 belly
    w_belly = smoothstep((zn - look.belly_ramp[0]) / look.belly_ramp[1])[:, None]
    w_back = smoothstep((-zn - look.back_ramp[0]) / look.back_ramp[1])[:, None]
    body_rgb = flank_rgb * (1 - w_back - w_belly) + back_rgb * w_back + belly_rgb * w_belly
    normal = (q / np.where(front, A_front * A_front, A_back * A_back)) @ R   # camera axes
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    d_b = dirs.reshape(-1, 3)[sel_b]
    view = d_b / np.linalg.norm(d_b, axis=-1, keepdims=True)
    facing = np.abs(np.sum(normal * view, axis=-1))          # 1 at the centre of the flank
    from_above = np.maximum(-normal[:, 2], 0.0)              # light comes from −Z (up)
    ambient, k_facing, k_above = look.shade
    shade = (ambient + k_facing * facing + k_above * from_above)[:, None]
    # The few rays on the body line, the stripes and the eye are shaded as subsets.
    band = np.flatnonzero((np.abs(z_b) <= geom.body_band_half_width)
                          & (s_b <= geom.body_band_front_s))
    # A bass's lateral band is a row of merging blotches: modulate its darkness along s.
    blotch = 1.0 + geom.blotch_gain * (0.5 + 0.5 * np.cos(2 * math.pi * s_b[band]
                                                           / geom.blotch_period))
    body_rgb[band] = body_rgb[band] * (look.band_darkness * blotch)[:, None]
    if geom.flank_stripes is not None:  # a barred fish: dark stripes over the flank
        angle, period = geom.flank_stripes
        u = s_b * math.cos(angle) + z_b * math.sin(angle)
        bar = np.cos(2 * math.pi * u / period) > 0.5
        body_rgb = np.where(bar[:, None], body_rgb * look.band_darkness, body_rgb)
    # The eye: a dark pupil in a brassy iris (hypot ≥ either leg: the box holds the disc).
    es, ez, er = geom.eye
    near_eye = np.flatnonzero((np.abs(s_b - es) <= er) & (np.abs(z_b - ez) <= er))
    r_eye = np.hypot(s_b[near_eye] - es, z_b[near_eye] - ez)
    body_rgb[near_eye[r_eye <= er]] = np.asarray(look.iris_rgb)
    body_rgb[near_eye[r_eye <= look.pupil_frac * er]] = np.asarray(look.pupil_rgb)
    rgb[sel_b] = body_rgb * shade * albedo_gain

    # Fin shading: flat, with the tail band and the body line continued along the peduncle.
    s_fh, z_fh = s_f_all[sel_f], z_f_all[sel_f]
    on_caudal = caudal[sel_f]
    tail_band = on_caudal & (s_fh >= geom.tail_band[0]) & (s_fh <= geom.tail_band[1])
    ped_line = on_caudal & (np.abs(z_fh) <= geom.body_band_half_width) \
        & (s_fh >= geom.tail_band[1])
    base, ramp, offset, width = look.caudal_shade
    fin_rgb = fin_rgb0[None, :] * (base - ramp * smoothstep((-z_fh / H + offset)
                                                             / width))[:, None]
    fin_rgb = np.where(on_caudal[:, None], fin_rgb, fin_rgb0 * look.mid_fin_gain)
    fin_rgb = np.where((tail_band | ped_line)[:, None], fin_rgb * look.band_darkness, fin_rgb)
    rgb[sel_f] = fin_rgb * albedo_gain
    return FishLayer(hit.reshape(shape), np.where(hit, depth, np.inf).reshape(shape),
                     rgb.reshape(shape + (3,)))
