"""tune-gabor: the soft surrogate of the feature path, its gradient, its fit and the command.

References: synthetic stripe frames and a synthetic barred fish (``flank_stripes``) with
exact orientation and period (the fish's checked by a numpy FFT); float64 central
finite differences of the loss; the torch twin (loss and gradient); the hard path's own
detection on held-out frames for the command's decision (measured here, not printed).
"""

import dataclasses
import functools
import json
import math

import jax
import numpy as np
import pytest

from fishtrack.core.config.features import FeatureConfig, GaborConfig
from fishtrack.core.config.tuning import TuneConfig
from fishtrack.tune_gabor import load_feature_config, save_feature_config, tune_gabor
from fishtrack_jax import gabor_fit as gf
from _optional import HAS_TORCH, torch_module

tgf = torch_module("fishtrack_torch.gabor_fit")

H, W = 96, 128
PHI_TRUE, PERIOD_TRUE = 0.5, 10.0


def stripe_frames(phi: float, period: float, n: int, seed: int, noise: float = 0.2,
                  h: int = H, w: int = W):
    """Noisy frames, each with one 36×28 patch of dark stripes across (cos φ, sin φ) with
    period ``period`` px: the frames, the patch masks, the patch centres (x, y)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    frames, masks, centres = [], [], []
    for _ in range(n):
        cx, cy = rng.uniform(0.28 * w, 0.72 * w), rng.uniform(0.31 * h, 0.69 * h)
        across = (xx - cx) * math.cos(phi) + (yy - cy) * math.sin(phi)
        patch = (np.abs(xx - cx) < 18) & (np.abs(yy - cy) < 14)
        img = 0.5 + noise * rng.standard_normal((h, w))
        img -= 0.25 * (patch & (np.cos(2 * math.pi * across / period) > 0.5))
        frames.append(np.clip(img, 0, 1).astype(np.float32))
        masks.append(patch)
        centres.append((cx, cy))
    return np.stack(frames), np.stack(masks), np.asarray(centres, np.float32)


def _angle_diff(a: float, b: float, period: float = math.pi) -> float:
    d = (a - b) % period
    return min(d, period - d)


@pytest.fixture(scope="module")
def stripes():
    f, m, c = stripe_frames(PHI_TRUE, PERIOD_TRUE, n=4, seed=0)
    from fishtrack_jax import preprocess

    enh, _ = preprocess.preprocess(f, FeatureConfig().preprocess)
    return f, np.asarray(enh), m.astype(np.float32), c, np.full(len(c), 36.0, np.float32)


def _assert_gradient_matches_central_differences(f, theta, eps: float = 1e-5):
    """``jax.grad(f)`` at ``theta`` (5 parameters, float64) against central differences."""
    import jax
    import jax.numpy as jnp

    grad = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(theta)))
    steps = jnp.asarray(np.concatenate([eps * np.eye(5), -eps * np.eye(5)]))
    vals = np.asarray(jax.lax.map(f, jnp.asarray(theta)[None, :] + steps))
    fd = (vals[:5] - vals[5:]) / (2 * eps)
    assert np.all(np.isfinite(grad))
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-7)


@functools.partial(jax.jit, static_argnames=("cfg", "tune"))
def _surrogate_jit(th, data, temperature, bands, cfg, tune):
    return gf.surrogate_loss(th, *data, cfg, tune, temperature, bands)


def _surrogate_of_theta(data, cfg, tune, temperature, bands=None):
    """θ ↦ the surrogate loss on ``data``, one compiled program with the data as arguments
    (not closed over as constants): the FD tests with and without band labels share the
    no-band program, which the band test once ran eagerly (~270 operations compiled one by
    one)."""
    return lambda th: _surrogate_jit(th, data, temperature, bands, cfg=cfg, tune=tune)


WRONG = FeatureConfig(gabor=GaborConfig(zero_mean=True, sigma_x=2.0, sigma_y=4.0, period=7.0,
                                        orientation=PHI_TRUE + 0.6))


def test_fit_recovers_stripe_orientation_and_period_from_a_wrong_start(stripes):
    """Bare stripe patches (no tail, no body) in noise, start 34° and 30 % off: the fit lands
    within 5° and 10 % of the rendered stripes. The texture stage reads them (the soft
    projection search, a fish detector, alone landed 9.3° off with the centroid position and
    10.6° off with the line position); the detection stage then holds φ and T."""
    f, enh, m, c, s = stripes
    tune = TuneConfig(refine_starts=1, max_steps=30)
    res = gf.fit_gabor(enh, m, c, s, np.ones(len(c)), WRONG, tune)
    g = res["gabor"]
    print(f"bare stripes: {g}")
    assert res["texture"]["loss"] < res["texture"]["initial_loss"]
    assert math.degrees(_angle_diff(g.orientation, PHI_TRUE)) <= 5.0, g
    assert abs(g.period - PERIOD_TRUE) <= 0.10 * PERIOD_TRUE, g


def test_reparametrisation_keeps_parameters_in_bounds():
    tune = TuneConfig()
    g = FeatureConfig.tuned().gabor
    b = gf.bounds(g, tune)
    for z in (-50.0, 0.0, 50.0):
        out = gf.gabor_from_theta(np.array([z, z, z, 7.0, 4.0 + z]), g, tune)
        assert b["sigma_x"][0] <= out.sigma_x <= b["sigma_x"][1]
        assert b["sigma_y"][0] <= out.sigma_y <= b["sigma_y"][1]
        assert 2.0 <= out.period <= b["period"][1]  # Nyquist
        assert 0.0 <= out.orientation < math.pi / g.n_orientations  # wrapped
        assert -math.pi <= out.carrier_phase < math.pi  # wrapped
        # the same carrier: ψ and its wrapped value differ by a multiple of 2π
        assert math.isclose(math.cos(out.carrier_phase), math.cos(4.0 + z), abs_tol=1e-9)
    back = gf.gabor_from_theta(gf.theta_from_gabor(g, tune), g, tune)
    assert math.isclose(back.sigma_x, g.sigma_x, rel_tol=1e-6)
    assert math.isclose(back.period, g.period, rel_tol=1e-6)
    # the same bank: orientation wrapped by the bank's spacing π/4
    assert set(np.round(np.mod(back.bank_orientations, math.pi), 6)) == \
        set(np.round(np.mod(g.bank_orientations, math.pi), 6))


def test_surrogate_gradient_matches_finite_differences(stripes):
    import jax

    _, enh, m, c, s = stripes
    cfg = FeatureConfig.tuned()
    tune = TuneConfig()
    theta = gf.theta_from_gabor(dataclasses.replace(cfg.gabor, period=9.0, orientation=0.3,
                                                    carrier_phase=0.4), tune)
    assert theta.shape == (5,)  # z_σx, z_σy, z_T, φ, ψ
    # a 48×64 crop holding most of frame 0's patch, and an empty crop as a negative
    crop = (slice(None, 2), slice(24, 72), slice(32, 96))
    args = (enh[crop].astype(np.float64), m[crop].astype(np.float64),
            np.asarray(c[:2] - [32, 24], np.float64), np.asarray(s[:2], np.float64),
            np.array([1.0, 0.0]))
    with jax.enable_x64(True):
        import jax.numpy as jnp

        data = tuple(map(jnp.asarray, args))
        f = _surrogate_of_theta(data, cfg, tune, jnp.float64(0.1))
        _assert_gradient_matches_central_differences(f, theta)


@pytest.mark.torch
def test_torch_twin_matches_jax_loss_and_gradient(stripes):
    from fishtrack.backends import get

    _, enh, m, c, s = stripes
    cfg, tune = FeatureConfig.tuned(), TuneConfig()
    pos = np.array([1, 1, 0, 1], np.float32)  # one frame treated as a negative
    for phi, period, temp, psi in ((0.3, 9.0, 0.1, 0.0), (1.2, 6.0, 0.02, -0.7)):
        th = gf.theta_from_gabor(dataclasses.replace(cfg.gabor, period=period, orientation=phi,
                                                     carrier_phase=psi), tune).astype(np.float32)
        lj, gj = get("jax").surrogate_loss(th, enh, m, c, s, pos, cfg, tune, temp)
        lt, gt = get("torch").surrogate_loss(th, enh, m, c, s, pos, cfg, tune, temp)
        assert math.isclose(lj, lt, rel_tol=1e-4)
        np.testing.assert_allclose(gj, gt, rtol=2e-3, atol=1e-5 * np.abs(gj).max())


@pytest.mark.torch
def test_torch_lbfgs_fit_lowers_the_loss_and_keeps_the_bank_layout(stripes):
    _, enh, m, c, s = stripes
    cfg = FeatureConfig.tuned()
    tune = TuneConfig(refine_starts=1, max_steps=8, temperatures=(0.05,), period_factors=(1.0,),
                      orientation_starts=2)
    res = tgf.fit_gabor(enh[:2], m[:2], c[:2], s[:2], np.ones(2), cfg, tune)
    g = res["gabor"]
    assert res["fitted_loss"] <= res["initial_loss"]
    assert g.n_orientations == 4 and g.zero_mean and g.ksize == cfg.gabor.ksize
    np.testing.assert_allclose(np.diff(g.bank_orientations), math.pi / 4, atol=1e-9)


@pytest.mark.slow
@pytest.mark.torch
def test_torch_fit_recovers_stripe_orientation_and_period(stripes):
    _, enh, m, c, s = stripes
    res = tgf.fit_gabor(enh, m, c, s, np.ones(len(c)), WRONG,  # as the JAX test
                        TuneConfig(refine_starts=1, max_steps=30))
    g = res["gabor"]
    print(f"torch, bare stripes: {g}")
    assert math.degrees(_angle_diff(g.orientation, PHI_TRUE)) <= 5.0, g
    assert abs(g.period - PERIOD_TRUE) <= 0.10 * PERIOD_TRUE, g


@pytest.mark.parametrize("psi", [0.0, 0.6, math.pi / 2, -2.5])
def test_phase_kernel_matches_cv2_getGaborKernel_psi(psi):
    """cos(2π x_φ / T + ψ) is OpenCV's psi (σ = σx, γ = σx / σy, λ = T), both backends.

    OpenCV stores the value at offset (x, y) at index (r − y, r − x) (its loop writes
    ``kernel(ymax - y, xmax - x)``), ours at (r + y, r + x): the same for an even kernel
    (ψ = 0), point-reflected otherwise, so the reference is OpenCV's kernel turned by 180°."""
    import cv2

    from fishtrack_jax import gabor as gj

    sx, sy, t, phi = 1.5, 4.0, 7.0, 0.4
    ref = cv2.getGaborKernel((31, 31), sx, phi, t, sx / sy, psi, ktype=cv2.CV_64F)[::-1, ::-1]
    np.testing.assert_allclose(np.asarray(gj.gabor_kernel(sx, sy, t, phi, 31, phase=psi)), ref,
                               atol=1e-5)
    bank = gj.gabor_bank(GaborConfig(sigma_x=sx, sigma_y=sy, period=t, orientation=phi,
                                     carrier_phase=psi))
    np.testing.assert_allclose(np.asarray(bank[0]), ref, atol=1e-5)
    if HAS_TORCH:  # the twin, where installed (the JAX kernel above is the core)
        gt = torch_module("fishtrack_torch.gabor")
        np.testing.assert_allclose(gt.gabor_kernel(sx, sy, t, phi, 31, phase=psi).numpy(), ref,
                                   atol=1e-5)


def test_default_phase_leaves_the_bank_unchanged():
    """ψ = 0 by default: the tuned preset's bank is the even filter it was (cv2, psi = 0, then
    the zero-mean correction of eq. 2.12's envelope), and a scalar ψ broadcasts over the bank."""
    import cv2

    from fishtrack_jax import gabor as gj

    g = FeatureConfig.tuned().gabor
    assert g.carrier_phase == 0.0 and GaborConfig().carrier_phase == 0.0
    bank = np.asarray(gj.gabor_bank(g), np.float64)
    for k, phi in enumerate(g.bank_orientations):
        h = cv2.getGaborKernel((g.ksize,) * 2, g.sigma_x, phi, g.period, g.sigma_x / g.sigma_y, 0,
                               ktype=cv2.CV_64F)
        env = cv2.getGaborKernel((g.ksize,) * 2, g.sigma_x, phi, 1e12, g.sigma_x / g.sigma_y, 0,
                                 ktype=cv2.CV_64F)
        np.testing.assert_allclose(bank[k], h - env * h.sum() / env.sum(), atol=2e-5)
    p = gj.params_from_config(g)
    scalar = gj.gabor_bank(p._replace(phase=0.3), g.ksize, g.zero_mean)
    per_filter = gj.gabor_bank(p._replace(phase=jnp_full(len(g.bank_orientations), 0.3)),
                               g.ksize, g.zero_mean)
    np.testing.assert_allclose(np.asarray(scalar), np.asarray(per_filter), atol=1e-7)


def jnp_full(n, v):
    import jax.numpy as jnp

    return jnp.full((n,), v, jnp.float32)


def test_bad_input():
    f, m, c = stripe_frames(0.5, 8.0, n=1, seed=0, h=48, w=64)
    with pytest.raises(ValueError, match="disagree"):
        tune_gabor(f, m[:, :10], c, np.ones(1), np.ones(1))
    with pytest.raises(ValueError, match="no labelled frame shows the fish"):
        tune_gabor(f, m, c, np.ones(1), np.zeros(1))
    with pytest.raises(ValueError, match="Nyquist"):
        TuneConfig(period_min=1.5)
    with pytest.raises(ValueError, match="carrier_phase must be finite"):
        GaborConfig(carrier_phase=float("nan"))


def test_config_json_round_trip_and_errors(tmp_path):
    g = dataclasses.replace(FeatureConfig().gabor, sigma_x=1.3, period=7.5)
    p = save_feature_config(tmp_path / "g.json", g, {"note": 1})
    cfg = load_feature_config(p)
    assert cfg.gabor == g
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"gabor": {"sigma_z": 1}}))
    with pytest.raises(ValueError, match="sigma_z"):
        load_feature_config(bad)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="junk.json"):
        load_feature_config(tmp_path / "junk.json")


def texture_mosaics(n: int, seed: int, h: int = H, w: int = W):
    """Mosaics of scikit-image textures: a 48×36 patch of brick on a background of grass or
    gravel (random crops), with the patch's mask: the true region."""
    import skimage.data

    rng = np.random.default_rng(seed)
    tex = {k: getattr(skimage.data, k)().astype(np.float32) / 255.0
           for k in ("brick", "grass", "gravel")}

    def crop(name, hh, ww):
        t = tex[name]
        y, x = rng.integers(0, t.shape[0] - hh), rng.integers(0, t.shape[1] - ww)
        return t[y:y + hh, x:x + ww]

    frames, masks, centres = [], [], []
    for k in range(n):
        img = crop(("grass", "gravel")[k % 2], h, w).copy()
        y0, x0 = int(rng.integers(8, h - 44)), int(rng.integers(8, w - 56))
        img[y0:y0 + 36, x0:x0 + 48] = crop("brick", 36, 48)
        m = np.zeros((h, w), bool)
        m[y0:y0 + 36, x0:x0 + 48] = True
        frames.append(img)
        masks.append(m)
        centres.append((x0 + 23.5, y0 + 17.5))
    return np.stack(frames), np.stack(masks), np.asarray(centres, np.float32)


@pytest.mark.slow
def test_texture_mosaic_heldout_segmentation_iou_improves():
    """Fit on 4 mosaics, judge on 4 others: IoU of the hard-thresholded response with the
    brick region, the tuned preset's bank against the fitted one (printed: the report)."""
    from fishtrack.backends import get

    be = get("jax")
    cfg = FeatureConfig.tuned()
    f, m, c = texture_mosaics(8, seed=3)
    enh, _ = be.preprocess(f, cfg.preprocess)
    fit, held = slice(0, 4), slice(4, 8)
    res = gf.fit_gabor(enh[fit], m[fit], c[fit], np.full(4, 48.0), np.ones(4), cfg,
                       TuneConfig(refine_starts=1, max_steps=30))

    def iou(gabor_cfg):
        norm, _ = be.gabor_response(enh[held], gabor_cfg)
        seg = norm > cfg.projection.threshold
        return float(np.mean([(s & t).sum() / max((s | t).sum(), 1) for s, t in zip(seg, m[held])]))

    before, after = iou(cfg.gabor), iou(res["gabor"])
    print(f"texture mosaics, held-out IoU: tuned preset {before:.3f} -> fitted {after:.3f} "
          f"({res['gabor']})")
    assert after > before


# --- the tail/body lines in the surrogate (issue 15) ------------------------------------------

@pytest.fixture(scope="module")
def dive_frames():
    """Four 160×120 frames of a clear synthetic dive (seed 0) that show the fish side-on,
    with the fish's exact body centre; pre-processed as the hard path does."""
    from fishtrack.core.config.camera import CameraIntrinsics, FishPrior
    from fishtrack.synth import DEFAULT_DIVE_CONFIG, DiveRenderer
    from fishtrack.synth.scenarios import SCENARIOS
    from fishtrack_jax import preprocess

    renderer = DiveRenderer(SCENARIOS["clear"], CameraIntrinsics.default(160, 120), FishPrior(),
                            0, 2.0, 30.0, DEFAULT_DIVE_CONFIG)
    images = np.stack([renderer.render(i)[0] for i in (0, 6, 12, 18)])
    x = images.astype(np.float32) / 255.0
    enh, _ = preprocess.preprocess(x, FeatureConfig.tuned().preprocess)
    return x, np.asarray(enh)


def test_soft_position_follows_the_hard_paths_line_intersection(dive_frames):
    """At a cold temperature the soft path's tail rows, band columns and position are the
    hard path's (``extract_features``: Canny edges, centre points, least-squares lines, their
    intersection moved along and across the body line), within a few pixels; the reference
    is the hard path itself on the same frames, not a printed number."""
    import jax.numpy as jnp

    from fishtrack_jax import features

    x, enh = dive_frames
    cfg, tune = FeatureConfig.tuned(), TuneConfig()
    obs, maps = features.feature_maps(x, cfg)
    valid = np.asarray(obs.valid)
    assert valid.sum() >= 3  # the premise: the hard path finds this fish
    th = jnp.asarray(gf.theta_from_gabor(cfg.gabor, tune), jnp.float32)
    # one compiled program (called eagerly, its ~250 operations compiled one by one)
    sp = jax.jit(gf.soft_path, static_argnums=(2, 3))(th, jnp.asarray(enh), cfg, tune,
                                                      jnp.float32(0.005))
    assert np.array_equal(np.asarray(sp.soft) > 0.5, np.asarray(maps.binary) > 0.5)
    pr = maps.projection
    overlaps, dist = [], []
    for k in np.flatnonzero(valid):
        assert float(sp.found[k]) > 0.9
        assert float(sp.side_right[k] > 0.5) == float(np.asarray(pr.body_side[k]) > 0)
        (y0, y1), (tx0, tx1) = np.asarray(pr.tail_rows[k]), np.asarray(pr.tail_cols[k])
        (bx0, bx1) = np.asarray(pr.body_cols[k])
        rows = np.asarray(sp.rows[k]) > 0.5
        assert np.array_equal(np.flatnonzero(rows), np.arange(y0, y1 + 1)), k
        # the soft column histogram is taken in soft rows (a hard row's membership can be
        # below 1), so a column at the hard run's end may fall just under its threshold
        tail = np.flatnonzero(np.asarray(sp.tail_cols[k]) > 0.5)
        assert abs(int(tail.min()) - int(tx0)) <= 1 and abs(int(tail.max()) - int(tx1)) <= 1, k
        body = set(np.flatnonzero(np.asarray(sp.body_cols[k]) > 0.5).tolist())
        hard = set(range(int(bx0), int(bx1) + 1))
        overlaps.append(len(body & hard) / len(body | hard))
        dist.append(np.hypot(*(np.asarray(sp.position[k]) - np.asarray(obs.position_xy[k]))))
    print(f"soft vs hard: body-column IoU {np.round(overlaps, 2)}, position {np.round(dist, 1)} px")
    # measured: IoU 1.0, 0.76, 0.59, 0.83 (the soft body columns are the columns that hold
    # pixels; the hard interval also spans the empty columns inside the bridged run), the
    # positions 0.6–2.2 px apart
    assert min(overlaps) >= 0.5
    assert max(dist) <= 4.0


def _band_crop(stripes):
    """The FD test's crop with a tail and a body band box on its first frame."""
    _, enh, m, c, s = stripes
    crop = (slice(None, 2), slice(24, 72), slice(32, 96))
    bands = np.zeros((2, 2, 48, 64))
    bands[0, 0, 8:40, 10:16] = 1.0
    bands[0, 1, 16:24, 16:50] = 1.0
    return (enh[crop].astype(np.float64), m[crop].astype(np.float64),
            np.asarray(c[:2] - [32, 24], np.float64), np.asarray(s[:2], np.float64),
            np.array([1.0, 0.0])), bands


def test_surrogate_gradient_with_band_labels_matches_finite_differences(stripes):
    import jax

    args, bands = _band_crop(stripes)
    cfg, tune = FeatureConfig.tuned(), TuneConfig()
    theta = gf.theta_from_gabor(dataclasses.replace(cfg.gabor, period=9.0, orientation=0.3,
                                                    carrier_phase=0.4), tune)
    with jax.enable_x64(True):
        import jax.numpy as jnp

        data = tuple(map(jnp.asarray, args))
        f = _surrogate_of_theta(data, cfg, tune, jnp.float64(0.1), jnp.asarray(bands))
        no_bands = float(_surrogate_of_theta(data, cfg, tune, jnp.float64(0.1))(jnp.asarray(theta)))
        assert float(f(jnp.asarray(theta))) > no_bands  # the band terms count
        _assert_gradient_matches_central_differences(f, theta)


@pytest.mark.torch
def test_torch_twin_matches_jax_with_band_labels(stripes):
    from fishtrack.backends import get

    args, bands = _band_crop(stripes)
    args = tuple(np.asarray(a, np.float32) for a in args)
    cfg, tune = FeatureConfig.tuned(), TuneConfig()
    th = gf.theta_from_gabor(dataclasses.replace(cfg.gabor, period=9.0, orientation=0.3,
                                                 carrier_phase=0.4), tune).astype(np.float32)
    lj, gj = get("jax").surrogate_loss(th, *args, cfg, tune, 0.05, bands=bands)
    lt, gt = get("torch").surrogate_loss(th, *args, cfg, tune, 0.05, bands=bands)
    assert math.isclose(lj, lt, rel_tol=1e-4)
    np.testing.assert_allclose(gj, gt, rtol=2e-3, atol=1e-5 * np.abs(gj).max())


def test_band_labels_from_a_csv(tmp_path):
    """Boxes named "tail" and "body" beside the fish are its bands, not fish; the CSV's
    bytes are written here, independently of our writer."""
    from fishtrack.labels import read_labels
    from fishtrack.tune_gabor import band_arrays, label_arrays

    p = tmp_path / "l.csv"
    p.write_text("frame,x,y,w,h,label\n3,10,5,40,20,fish\n3,12,6,4,18,tail\n3,16,10,30,4,Body\n"
                 "7,20,20,30,10,fish\n9,,,,,\n")
    lab = read_labels(p)
    mask, centre, side, pos, box = label_arrays(lab, [3, 7, 9], 40, 64)
    np.testing.assert_allclose(box[0], [10, 5, 50, 25])  # the fish, not a band
    bands = band_arrays(lab, [3, 7, 9], 40, 64)
    assert bands.shape == (3, 2, 40, 64)
    assert bands[0, 0, 6:24, 12:16].all() and bands[0, 0].sum() == 18 * 4
    assert bands[0, 1, 10:14, 16:46].all() and bands[0, 1].sum() == 4 * 30
    assert bands[1:].sum() == 0
    assert band_arrays(lab, [7, 9], 40, 64) is None
    q = tmp_path / "bad.csv"
    q.write_text("frame,x,y,w,h,label\n4,12,6,4,18,tail\n")
    with pytest.raises(ValueError, match="frame 4: a tail/body band is drawn but no fish"):
        band_arrays(read_labels(q), [4], 40, 64)


# --- a fish whose pattern is rendered at a known stripe orientation and period (issue 15) -----

#: The barred fish: dark flank stripes whose normal makes BARRED_PHI with the body axis
#: (image orientation BARRED_PHI: the fish swims side-on to the right), BARRED_PERIOD_PX
#: pixels apart at the fish's steady range BARRED_RANGE_M through a 30° lens at 160×120.
BARRED_PHI, BARRED_PERIOD_PX, BARRED_RANGE_M = 0.5, 10.0, 1.0


def barred_fish_dive(frames=(0, 15, 30, 45), seed: int = 0, stripes: bool = True):
    """Frames of a clear dive whose fish carries flank stripes at a known orientation and
    period (``FishProportions.flank_stripes``), swimming side-on to the right at a steady
    range (1 m ± 1 cm, no heading wobble, no pitch), so that the stripes' orientation in
    the image is BARRED_PHI and their period BARRED_PERIOD_PX: (RGB (N, H, W, 3) uint8,
    boxes (N, 4) x0, y0, x1, y1 of the rendered fish)."""
    from fishtrack.core.config.camera import CameraIntrinsics, FishPrior
    from fishtrack.synth import DEFAULT_DIVE_CONFIG, DiveRenderer, Scenario

    cam = CameraIntrinsics.from_fov(160, 120, math.radians(30.0))
    fish = FishPrior()
    period_m = BARRED_PERIOD_PX * BARRED_RANGE_M / cam.focal_px  # pinhole: px = f·m / range
    props = dataclasses.replace(DEFAULT_DIVE_CONFIG.proportions,
                                flank_stripes=(BARRED_PHI, period_m / fish.length_m)
                                if stripes else None)
    scenario = Scenario("barred", trajectory=(
        ("direction", 1), ("x_min_m", BARRED_RANGE_M - 0.01), ("x_max_m", BARRED_RANGE_M + 0.01),
        ("heading_wobble_rad", 0.0), ("max_pitch_rad", 0.0),
        ("max_bearing_rad", math.radians(4.0)), ("max_elevation_rad", math.radians(3.0))))
    renderer = DiveRenderer(scenario, cam, fish, seed, 4.0, 30.0,
                            dataclasses.replace(DEFAULT_DIVE_CONFIG, proportions=props))
    images, boxes = [], []
    for i in frames:
        image, truth = renderer.render(int(i))
        ys, xs = np.nonzero(truth.mask)
        images.append(image)
        boxes.append((xs.min(), ys.min(), xs.max(), ys.max()))
    return np.stack(images), np.asarray(boxes, np.float32)


@pytest.fixture(scope="module")
def barred():
    """The barred fish's frames pre-processed as the hard path does, with box labels.

    Seed 1: the texture stage's loss and its ``"hold"`` mode were chosen looking at seed 0,
    so the test judges on a dive its design did not see."""
    from fishtrack_jax import preprocess

    images, boxes = barred_fish_dive(seed=1)
    x = images.astype(np.float32) / 255.0
    enh, _ = preprocess.preprocess(x, FeatureConfig().preprocess)
    mask = np.zeros(x.shape[:3], np.float32)
    for k, (x0, y0, x1, y1) in enumerate(boxes.astype(int)):
        mask[k, y0:y1 + 1, x0:x1 + 1] = 1.0
    centre = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], 1)
    side = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) + 1.0
    return (images, np.asarray(enh), mask, centre.astype(np.float32), side.astype(np.float32),
            boxes)


def test_barred_fish_renders_its_stripes_at_the_known_orientation_and_period(barred):
    """The premise, checked independently of the fit: the windowed power spectrum (numpy
    FFT) of each labelled box peaks at BARRED_PHI and BARRED_PERIOD_PX (between 6 and 16 px),
    and without the option the renderer draws no stripes (the default is the bass)."""
    images, enh, _, _, _, boxes = barred
    for k, (x0, y0, x1, y1) in enumerate(boxes.astype(int)):
        patch = enh[k, y0:y1 + 1, x0:x1 + 1].astype(np.float64)
        patch = (patch - patch.mean()) * np.outer(np.hanning(patch.shape[0]),
                                                   np.hanning(patch.shape[1]))
        power = np.abs(np.fft.fft2(patch, s=(256, 256))) ** 2
        fy, fx = np.fft.fftfreq(256)[:, None], np.fft.fftfreq(256)[None, :]
        radius = np.hypot(fx, fy) + np.zeros_like(power)
        power[(radius < 1 / 16) | (radius > 1 / 6)] = 0.0
        r, c = np.unravel_index(np.argmax(power), power.shape)
        phi = math.atan2(fy[r, 0], fx[0, c]) % math.pi
        assert math.degrees(_angle_diff(phi, BARRED_PHI)) <= 3.0, (k, phi)
        assert abs(1.0 / radius[r, c] - BARRED_PERIOD_PX) <= 0.05 * BARRED_PERIOD_PX, k
    plain, plain_boxes = barred_fish_dive(frames=(0,), seed=1, stripes=False)
    again, _ = barred_fish_dive(frames=(0,), seed=1, stripes=False)
    np.testing.assert_array_equal(plain, again)
    assert not np.array_equal(plain[0], images[0])  # the stripes are drawn, only with the option
    np.testing.assert_array_equal(plain_boxes[0], boxes[0])  # same fish, same place


def test_fit_recovers_a_barred_fishs_stripe_orientation_and_period_from_a_wrong_start(barred):
    """Issue 15's first test on what it names: a synthetic dive whose fish pattern is rendered
    at a known stripe orientation (0.5 rad) and period (10 px), from a start 34° and 30 %
    off (WRONG), labels the fish's boxes: the fit lands within 5° and 10 %."""
    _, enh, m, c, s, _ = barred
    res = gf.fit_gabor(enh, m, c, s, np.ones(len(c)), WRONG,
                       TuneConfig(refine_starts=1, max_steps=30))
    g = res["gabor"]
    print(f"barred fish: {g}; texture stage {res['texture']['gabor']}")
    assert res["texture"]["loss"] < res["texture"]["initial_loss"]
    assert math.degrees(_angle_diff(g.orientation, BARRED_PHI)) <= 5.0, g
    assert abs(g.period - BARRED_PERIOD_PX) <= 0.10 * BARRED_PERIOD_PX, g


def test_texture_loss_gradient_matches_finite_differences(barred):
    """The texture stage's loss, float64, against central differences (a 48×64 crop around
    frame 0's fish and a frame without a label as a negative)."""
    import jax

    _, enh, m, c, s, boxes = barred
    x0, y0 = int(boxes[0, 0]), int(boxes[0, 1])
    crop = (slice(None, 2), slice(max(y0 - 8, 0), max(y0 - 8, 0) + 48), slice(x0, x0 + 64))
    pos = np.array([1.0, 0.0])
    theta = gf.theta_from_gabor(dataclasses.replace(WRONG.gabor, period=9.0, orientation=0.3,
                                                    carrier_phase=0.4), TuneConfig())
    with jax.enable_x64(True):
        import jax.numpy as jnp

        e, lm = jnp.asarray(enh[crop], jnp.float64), jnp.asarray(m[crop], jnp.float64)
        f = jax.jit(lambda th: gf.texture_loss(th, e, lm, jnp.asarray(pos), WRONG.gabor,
                                               TuneConfig()))
        _assert_gradient_matches_central_differences(f, theta)


@pytest.mark.torch
def test_torch_twin_matches_jax_texture_loss_and_gradient(barred):
    _, enh, m, _, _, _ = barred
    cfg, tune = FeatureConfig.tuned(), TuneConfig()
    pos = np.array([1, 1, 0, 1], np.float32)
    for phi, period, psi in ((0.3, 9.0, 0.0), (1.2, 6.0, -0.7)):
        th = gf.theta_from_gabor(dataclasses.replace(cfg.gabor, period=period, orientation=phi,
                                                     carrier_phase=psi), tune).astype(np.float32)
        lj, gj = gf.texture_loss_and_grad(th, enh, m, pos, cfg.gabor, tune)
        lt, gt = tgf.texture_loss_and_grad(th, enh, m, pos, cfg.gabor, tune)
        assert math.isclose(float(lj), lt, rel_tol=1e-4)
        np.testing.assert_allclose(np.asarray(gj), gt, rtol=2e-3, atol=1e-5 * np.abs(gj).max())
