"""The dive renderer's fast paths against straightforward references, bit for bit.

Each optimised piece of `fishtrack.synth` (the ray cast that works only on the rays that can
reach each part, the seaweed strands tested on a window of columns, the kelp over the
columns it covers, the snow added where it is lit, the supersample mean from strided sums,
the fish states computed per block of frames, `make_dive` with worker processes) is
compared with the plain formulation it replaces, written out here, with exact equality.
The whole renderer against the code before the speed-up is compared by
``python -m benchmarks.bench_render --check`` (docs/batch.md, "Rendering speed").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fishtrack.core.config.camera import CameraIntrinsics, FishPrior
from fishtrack.core.config.synthetic_dive import (
    BASS_LOOK,
    DEFAULT_DIVE_CONFIG,
    FishLook,
    FishProportions,
)
from fishtrack.synth import DiveRenderer, get_scenario, load_truth_masks, make_dive
from fishtrack.synth.fish import (
    FishGeometry,
    FishLayer,
    FishPose,
    fish_axes,
    render_fish,
    smoothstep,
)
from fishtrack.synth.render import _add_snow, _block_mean


# ------------------------------------------------------------------ the reference cast
def _reference_cast(geom: FishGeometry, pose: FishPose, dirs: np.ndarray, albedo_gain: float,
                    look: FishLook = BASS_LOOK) -> FishLayer:
    """The straightforward cast (the renderer's before its speed-up): every part's
    arithmetic on every ray, masks applied at the end."""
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
    notch_u, notch_w, notch_depth = geom.dorsal_notch
    power = geom.fin_profile_power
    ud = (s_m - d0) / (d1 - d0)
    dorsal_h = dh * np.sin(np.pi * np.clip(ud, 0.0, 1.0)) ** power \
        * (1.0 - notch_depth * np.exp(-(((ud - notch_u) / notch_w) ** 2)))
    dorsal = (ud >= 0.0) & (ud <= 1.0) & (z_m <= -0.5 * c_s) & (z_m >= -c_s - dorsal_h)
    a0, a1, ah = geom.anal_fin
    ua = (s_m - a0) / (a1 - a0)
    anal_h = ah * np.sin(np.pi * np.clip(ua, 0.0, 1.0)) ** power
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
    back_rgb, flank_rgb, belly_rgb = (np.asarray(look.back_rgb), np.asarray(look.flank_rgb),
                                      np.asarray(look.belly_rgb))
    fin_rgb0 = np.asarray(look.fin_rgb)
    rgb = np.zeros(a.shape)
    sel_b = hit & use_body
    sel_f = hit & ~use_body
    a_b = a[sel_b]
    q = t_body[sel_b][:, None] * a_b - c   # (n, 3) fish-local hit points on the body
    s_b, z_b = q[:, 0], q[:, 2]
    A = np.where(s_b[:, None] >= 0.0, A_front, A_back)  # semi-axes of the half that was hit
    zn = np.clip(z_b / A[:, 2], -1.0, 1.0)  # −1 back … +1 belly
    w_belly = smoothstep((zn - look.belly_ramp[0]) / look.belly_ramp[1])[:, None]
    w_back = smoothstep((-zn - look.back_ramp[0]) / look.back_ramp[1])[:, None]
    body_rgb = flank_rgb * (1 - w_back - w_belly) + back_rgb * w_back + belly_rgb * w_belly
    normal = (q / (A * A)) @ R           # ellipsoid normal, camera axes
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    d_b = dirs[sel_b]
    view = d_b / np.linalg.norm(d_b, axis=-1, keepdims=True)
    facing = np.abs(np.sum(normal * view, axis=-1))          # 1 at the centre of the flank
    from_above = np.maximum(-normal[:, 2], 0.0)              # light comes from −Z (up)
    ambient, k_facing, k_above = look.shade
    shade = (ambient + k_facing * facing + k_above * from_above)[:, None]
    band = (np.abs(z_b) <= geom.body_band_half_width) & (s_b <= geom.body_band_front_s)
    # A bass's lateral band is a row of merging blotches: modulate its darkness along s.
    blotch = 1.0 + geom.blotch_gain * (0.5 + 0.5 * np.cos(2 * math.pi * s_b
                                                           / geom.blotch_period))
    body_rgb = np.where(band[:, None], body_rgb * (look.band_darkness * blotch)[:, None],
                        body_rgb)
    if geom.flank_stripes is not None:  # a barred fish: dark stripes over the flank
        angle, period = geom.flank_stripes
        u = s_b * math.cos(angle) + z_b * math.sin(angle)
        bar = np.cos(2 * math.pi * u / period) > 0.5
        body_rgb = np.where(bar[:, None], body_rgb * look.band_darkness, body_rgb)
    # The eye: a dark pupil in a brassy iris.
    es, ez, er = geom.eye
    r_eye = np.hypot(s_b - es, z_b - ez)
    body_rgb = np.where((r_eye <= er)[:, None], np.asarray(look.iris_rgb), body_rgb)
    body_rgb = np.where((r_eye <= look.pupil_frac * er)[:, None], np.asarray(look.pupil_rgb),
                        body_rgb)
    rgb[sel_b] = body_rgb * shade * albedo_gain

    # Fin shading: flat, with the tail band and the body line continued along the peduncle.
    s_fh, z_fh = s_f[sel_f], z_f[sel_f]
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
    return FishLayer(hit, np.where(hit, depth, np.inf), rgb)


# ---------------------------------------------------------------------------------- ray cast
def _rays(h: int, w: int, r0: int, c0: int, focal: float, S: int) -> np.ndarray:
    """(h, w, 3) rays (1, x, y) through supersamples (r0 …, c0 …) of a camera at *focal*."""
    xs = ((np.arange(c0, c0 + w) + 0.5) / S - 0.5) / focal
    ys = ((np.arange(r0, r0 + h) + 0.5) / S - 0.5) / focal
    d = np.empty((h, w, 3))
    d[..., 0] = 1.0
    d[..., 1] = xs[None, :]
    d[..., 2] = ys[:, None]
    return d


def _poses(n: int, seed: int) -> list[FishPose]:
    """Fish near the optical axis at 0.3–2 m, any heading, pitch and tail beat."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = rng.uniform(0.3, 2.0)
        centre = np.array([x, rng.uniform(-0.15, 0.15) * x, rng.uniform(-0.1, 0.1) * x])
        out.append(FishPose(centre, rng.uniform(-math.pi, math.pi), rng.uniform(-0.4, 0.4),
                            rng.uniform(-0.3, 0.3)))
    return out


def _assert_layers_equal(got: FishLayer, want: FishLayer) -> None:
    for name, g, w in zip(FishLayer._fields, got, want):
        assert g.shape == w.shape and g.dtype == w.dtype, name
        assert np.array_equal(g, w), f"{name}: {np.count_nonzero(g != w)} rays differ"


GEOMETRY = FishGeometry.from_prior(FishPrior())
BARRED = FishGeometry.from_prior(FishPrior(), FishProportions(flank_stripes=(0.4, 0.12)))


@pytest.mark.parametrize("geom", [GEOMETRY, BARRED], ids=["bass", "barred"])
def test_cast_equals_the_straightforward_cast(geom):
    """Random poses on a 90 × 120 ray grid around the fish (hits, misses, fins, eye,
    band, the tail beat's extremes): every output bit for bit the plain cast's."""
    hits = 0
    for pose in _poses(24, seed=3):
        focal = 260.0 / pose.centre[0]          # the fish about 80 supersamples long
        dirs = _rays(90, 120, -45 + int(pose.centre[2] * focal * 3),
                     -60 + int(pose.centre[1] * focal * 3), focal, 3)
        got = render_fish(geom, pose, dirs, 1.1)
        _assert_layers_equal(got, _reference_cast(geom, pose, dirs, 1.1))
        hits += int(got.hit.sum())
    assert hits > 24 * 500                        # the fish was on the grids


def test_cast_of_a_window_equals_the_window_of_a_bigger_cast():
    """The cast on a ROI equals the same rays cut out of a cast over a larger grid (the
    candidate tests depend on nothing but the ray), also for a one-ray and a one-row ROI."""
    pose = FishPose(np.array([0.8, 0.02, -0.01]), 1.9, 0.1, 0.2)
    big = _rays(150, 240, -75, -120, 320.0, 3)
    whole = render_fish(GEOMETRY, pose, big, 1.0)
    for r0, r1, c0, c1 in ((30, 90, 50, 170), (70, 71, 100, 101), (60, 61, 0, 240),
                           (0, 150, 119, 120)):
        part = render_fish(GEOMETRY, pose, big[r0:r1, c0:c1], 1.0)
        for g, w in zip(part, whole):
            assert np.array_equal(g, w[r0:r1, c0:c1])


def test_cast_of_rays_that_all_miss():
    pose = FishPose(np.array([1.0, 0.0, 0.0]), math.pi / 2, 0.0, 0.0)
    dirs = _rays(12, 15, 900, 900, 300.0, 3)      # far off to the lower right
    layer = render_fish(GEOMETRY, pose, dirs, 1.0)
    assert not layer.hit.any() and np.isinf(layer.depth).all() and not layer.rgb.any()
    _assert_layers_equal(layer, _reference_cast(GEOMETRY, pose, dirs, 1.0))


# ---------------------------------------------------------------------------------- scene
SMALL = CameraIntrinsics.default(96, 72)


def _renderer(scenario: str, seed: int = 2, camera: CameraIntrinsics = SMALL) -> DiveRenderer:
    return DiveRenderer(get_scenario(scenario), camera, FishPrior(), seed, 4.0, 30.0)


def _reference_background(scene, t: float) -> np.ndarray:
    """The seaweed scene's background as a dense (strands, rows, columns) test."""
    H, W = scene.camera.height, scene.camera.width
    cfg = scene.config
    flicker = 1.0 + cfg.flicker_gain * math.sin(2 * math.pi * t / cfg.flicker_period_s
                                                + scene.seed)
    bg = scene.veiling * flicker
    v = np.arange(H, dtype=np.float64)
    horizon = cfg.floor_horizon_frac * H
    frac = np.clip((v - horizon) / (H - horizon), 0.0, 1.0)
    d_far, d_near = cfg.floor_distance_m
    floor_dist = (d_far - (d_far - d_near) * frac)[:, None, None]
    edge_offset, edge_width = cfg.floor_edge_frac
    floor_w = smoothstep((v - horizon + edge_offset * H) / (edge_width * H))[:, None, None]
    t_floor = np.exp(-scene.beta * floor_dist)
    floor_rgb = np.asarray(cfg.floor_rgb) * scene._floor_tex[..., None]
    bg = floor_w * (floor_rgb * t_floor + bg * (1 - t_floor)) + (1 - floor_w) * bg
    weed = scene._weed
    rows = np.arange(H, dtype=np.float64)
    cols = np.arange(W, dtype=np.float64)
    height_from_bottom = (H - 1 - rows)[None, :]
    rel = height_from_bottom / weed[:, 1:2]
    sway = cfg.weed_sway_px * scene.scale * np.sin(
        2 * math.pi * t / cfg.weed_sway_period_s + weed[:, 3:4]) * rel ** 2
    centre = weed[:, 0:1] + sway + cfg.weed_wiggle_px * scene.scale * np.sin(
        rows[None, :] / cfg.weed_wiggle_rows + weed[:, 3:4])
    taper_top, taper_floor = cfg.weed_taper
    halfw = 0.5 * weed[:, 2:3] * np.clip(taper_top - rel, taper_floor, 1.0)
    inside = (np.abs(cols[None, None, :] - centre[:, :, None]) <= halfw[:, :, None]) \
        & (rel <= 1.0)[:, :, None]
    any_weed = inside.any(axis=0)
    dist = np.where(inside, weed[:, 4:5, None], np.inf).min(axis=0)
    t_w = np.exp(-scene.beta[None, None, :]
                 * np.where(any_weed, dist, cfg.weed_far_m)[..., None])
    base, amp, rows_per_rad = cfg.weed_stripe
    stripes = base + amp * np.sin(rows / rows_per_rad)[:, None, None]
    weed_rgb = np.asarray(cfg.weed_rgb) * stripes
    return np.where(any_weed[..., None], weed_rgb * t_w + scene.veiling * (1 - t_w), bg)


@pytest.mark.parametrize("seed", [0, 5])
def test_seaweed_background_equals_the_dense_strand_test(seed):
    scene = _renderer("seaweed", seed).scene
    for t in (0.0, 0.7, 2.35, 3.9):
        got = scene.background(t)
        want = _reference_background(scene, t)
        assert np.array_equal(got, want), f"t={t}: {np.count_nonzero(got != want)} differ"


def test_kelp_over_its_columns_equals_the_whole_frame_blend():
    r = _renderer("occluded")
    H, W = SMALL.height, SMALL.width
    for t in (0.5, 2.0, 3.5):                      # the blade left, across, right of the fish
        target = r.trajectory.state(np.array([t])).position_m
        img = r.scene.background(t)
        want = img.copy()
        cover, rgb = r.scene.kelp(t, np.arange(W, dtype=np.float64),
                                  np.arange(H, dtype=np.float64), antialias=True)
        trans = np.exp(-r.beta * DEFAULT_DIVE_CONFIG.scene.kelp_distance_m * np.sqrt(
            1.0 + r._ray_at_pixels_sq()))
        seen = rgb * trans + r.veiling * (1.0 - trans)
        want = cover[..., None] * seen + (1.0 - cover[..., None]) * want
        r._draw_kelp(img, t, target)
        assert np.array_equal(img, want)


def test_snow_added_where_lit_equals_the_dense_sum():
    r = _renderer("murky")
    for t in (0.0, 1.3):
        img = r.scene.background(t)
        want = img + r.scene.snow(t)
        _add_snow(img, r.scene.snow_intensity(t), r._snow_rgb)
        assert np.array_equal(img, want)
    with pytest.raises(ValueError, match="C-contiguous"):
        _add_snow(np.zeros((8, 6, 3))[::2, ::2], np.ones((4, 3), np.float32), r._snow_rgb)


@pytest.mark.parametrize("S, ph, pw", [(3, 7, 11), (2, 5, 9), (3, 1, 1), (3, 1, 13),
                                       (2, 12, 1)])
def test_block_mean_equals_numpys_mean(S, ph, pw):
    seen = np.random.default_rng(S * ph + pw).uniform(0.0, 1.0, (ph * S, pw * S, 3))
    want = seen.reshape(ph, S, pw, S, 3).mean(axis=(1, 3))
    assert np.array_equal(_block_mean(seen, S), want)


def test_fish_states_per_block_equal_one_call_per_frame():
    r = _renderer("two_fish")
    for which, traj in ((0, r.trajectory), (1, r.second)):
        for index in (0, 1, 255, 256, 257, 700, 3):       # across blocks, and back
            got = r._state(which, index)
            want = traj.state(np.array([index / r.fps]))
            for g, w in zip(got, want):
                assert np.array_equal(g, w)


# ---------------------------------------------------------------------------------- dives
def test_make_dive_with_workers_writes_the_same_files(tmp_path):
    """Two spawned workers, blocks of 16 frames, 40 frames: the files one process writes."""
    kw = dict(scenario="two_fish", seconds=40 / 30.0, seed=4, size=(64, 48), sonar=False)
    one = make_dive(tmp_path / "one", **kw)
    two = make_dive(tmp_path / "two", workers=2, **kw)
    for name in ("truth.csv", "video_crc32.txt"):
        assert (one / name).read_bytes() == (two / name).read_bytes()
    assert np.array_equal(load_truth_masks(one), load_truth_masks(two))


def test_make_dive_rejects_bad_workers(tmp_path):
    for bad in (0, -1, 1.5):
        with pytest.raises(ValueError, match="workers must be an integer >= 1"):
            make_dive(tmp_path / "d", seconds=0.1, workers=bad)


def test_cli_synth_workers_flag_is_checked(tmp_path, capsys):
    import argparse

    from fishtrack.cli.synth import add_parser, run

    parser = argparse.ArgumentParser(prog="fishtrack")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["synth", str(tmp_path / "d"), "--seconds", "0.1", "--workers",
                              "0", "--quiet"])
    assert run(args) == 1
    assert "workers must be an integer >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
