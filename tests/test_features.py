"""The Gabor feature path end to end (thesis ch. 2, §5.2, §5.3.2) on images with exact truth.

The fish images are drawn here: a body, a dark lateral band along its axis, a forked tail with
a dark band across it, on a low-contrast noisy background with a light gradient — the
features the thesis's filter is after — so position, orientation and line truth are exact.
Also: frames with no fish, all-black and NaN frames, batch independence, input validation,
and that a second call does not recompile.
"""

import math

import jax
import numpy as np
import pytest

from fishtrack.core.config.features import FeatureConfig
from fishtrack_jax import features as fj

H, W = 120, 160


def make_fish(cx=80.0, cy=60.0, length=90.0, tilt=0.0, facing=1, seed=0, contrast=1.0,
              noise=0.01, h=H, w=W):
    """Gray (h, w) float32 image of a side-on fish and its truth.

    Fish frame: u along the body towards the snout, v across it. The body is an ellipse over
    u ∈ [−0.3L, 0.5L]; the tail u ∈ [−0.5L, −0.3L] is forked and 0.3 L tall at u = −0.4L;
    the thin lateral band |v| ≤ 0.012L runs over u ∈ [−0.4L, 0.35L], from the band across
    the tail, |u + 0.4L| ≤ 0.015L (as the thesis's Fig. 2.10 and the synthetic dives). Truth position: the
    length's midpoint u = 0 (cx, cy); the tail line is u = −0.4L.
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    ax, ay = facing * math.cos(tilt), facing * math.sin(tilt)
    dx, dy = xx - cx, yy - cy
    u = dx * ax + dy * ay
    v = -dx * ay + dy * ax
    L = length
    img = 0.30 + 0.05 * (xx / w) + 0.03 * (yy / h)
    body = ((u - 0.1 * L) / (0.4 * L)) ** 2 + (v / (0.12 * L)) ** 2 <= 1.0
    ut = -0.3 * L - u
    fin_half = 0.06 * L + ut * 0.9
    notch = np.clip((ut - 0.12 * L) * 1.2, 0, None)
    tail = (ut >= 0) & (ut <= 0.2 * L) & (np.abs(v) <= fin_half) & (np.abs(v) >= notch)
    img[body | tail] += 0.02 * contrast
    img[(u >= -0.4 * L) & (u <= 0.35 * L) & (np.abs(v) <= 0.012 * L) & (body | tail)] -= 0.10 * contrast
    img[(np.abs(u + 0.4 * L) <= 0.015 * L) & tail] -= 0.10 * contrast
    img += rng.normal(0, noise, img.shape)
    truth = dict(x=cx, y=cy, length=L, orientation=math.atan2(ay, ax),
                 tail_x=cx - 0.4 * L * ax, tail_y=cy - 0.4 * L * ay,
                 body_x=cx + 0.1 * L * ax, body_y=cy + 0.1 * L * ay)
    return np.clip(img, 0, 1).astype(np.float32), truth


CASES = [
    dict(cx=80, cy=60, tilt=0.0, facing=1, seed=1),
    dict(cx=75, cy=55, tilt=0.0, facing=-1, seed=2),
    dict(cx=85, cy=62, tilt=0.12, facing=1, seed=3),
    dict(cx=78, cy=58, tilt=-0.15, facing=-1, seed=4),
    dict(cx=70, cy=66, tilt=0.0, facing=1, seed=5, length=80.0),
    dict(cx=90, cy=56, tilt=0.08, facing=-1, seed=6, length=100.0),
]


@pytest.fixture(scope="module")
def fish_batch():
    imgs, truths = zip(*(make_fish(**c) for c in CASES))
    return np.stack(imgs), list(truths)


@pytest.fixture(scope="module")
def tuned_obs(fish_batch):
    return fj.extract_features(fish_batch[0], FeatureConfig.tuned())


def test_finds_fish_with_exact_truth(fish_batch, tuned_obs):
    _, truths = fish_batch
    obs = tuned_obs
    # The tuned settings were fitted to the synthetic dives, not to these images: at least
    # 5 of the 6 are found, and every one found is measured right.
    assert np.asarray(obs.valid).sum() >= 5
    for i, t in enumerate(truths):
        if not bool(obs.valid[i]):
            continue
        pos = np.asarray(obs.position_xy[i])
        # Position within 10 % of the fish length (the bound on synthetic dives) of
        # the body's centre (§5.2; the ellipse's centre, u = 0.1 L, here; issue 12 moved the
        # estimate from near the length's midpoint to the body centre). This drawing's band
        # runs on the body axis, the dives' above it, so the across-offset adds ~0.03 L.
        assert np.hypot(pos[0] - t["body_x"], pos[1] - t["body_y"]) <= 0.10 * t["length"], (i, pos, t)
        # Orientation: the body line points to the head (within 0.15 rad, angle wrapped).
        d = (float(obs.orientation_rad[i]) - t["orientation"] + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 0.15, (i, float(obs.orientation_rad[i]), t["orientation"])
        # The intersection lies on the tail band (u = −0.4 L) near the body axis.
        ix, iy = np.asarray(obs.intersection_xy[i])
        assert np.hypot(ix - t["tail_x"], iy - t["tail_y"]) <= 0.06 * t["length"]
        # Tail length (§5.3.2: top of the tail line to the intersection) is at most the
        # tail's upper half (the drawn fin's half-height at u = −0.4L is 0.15 L; a broken
        # band can shorten it), and the whole tail line at most the band's length (≤ 0.33 L + edges).
        assert 0.0 < float(obs.tail_length_px[i]) <= 0.18 * t["length"]
        assert 0.08 * t["length"] <= float(obs.tail_span_px[i]) <= 0.36 * t["length"]
        # Body band width: drawn 0.024 L (about 2 px); the band-pass widens it a little.
        assert 0.5 * 0.024 * t["length"] <= float(obs.body_width_px[i]) <= 2.5 * 0.024 * t["length"]
        x0, y0, x1, y1 = np.asarray(obs.roi[i])
        assert x0 <= t["x"] <= x1 + 0.2 * t["length"] and y0 <= t["y"] <= y1


def test_no_fish_black_and_nan_frames_are_invalid_and_isolated(fish_batch, tuned_obs):
    imgs, _ = fish_batch
    rng = np.random.default_rng(9)
    noise = (0.3 + rng.normal(0, 0.01, (H, W))).astype(np.float32)
    nan = imgs[0].copy()
    nan[10, 10] = np.nan
    inf = imgs[1].copy()
    inf[5, 7] = np.inf
    batch = np.stack([imgs[0], np.zeros((H, W), np.float32), nan, noise, imgs[1], inf])
    obs = fj.extract_features(batch, FeatureConfig.tuned())
    alone = np.asarray(tuned_obs.valid)
    assert list(np.asarray(obs.valid)) == [alone[0], False, False, False, alone[1], False]
    for f in obs._fields:
        assert np.all(np.isfinite(np.asarray(getattr(obs, f), np.float64))), f
    # Neighbours of bad frames give what they give alone (every reduction is per frame).
    np.testing.assert_allclose(np.asarray(obs.position_xy[0]), np.asarray(tuned_obs.position_xy[0]),
                               atol=1e-3)
    np.testing.assert_allclose(np.asarray(obs.position_xy[4]), np.asarray(tuned_obs.position_xy[1]),
                               atol=1e-3)
    assert not np.asarray(obs.tail_valid[1]) and not np.asarray(obs.body_valid[2])


def test_rgb_uint8_and_gray_float_agree(fish_batch):
    imgs, _ = fish_batch
    u8 = np.round(imgs * 255).astype(np.uint8)  # the batch of 6: shapes shared with others
    rgb = np.repeat(u8[..., None], 3, axis=-1)  # gray RGB: 0.30 + 0.59 + 0.11 = 1
    cfg = FeatureConfig.tuned()
    a = fj.extract_features(rgb, cfg)
    b = fj.extract_features(u8.astype(np.float32) / 255.0, cfg)
    np.testing.assert_array_equal(np.asarray(a.valid), np.asarray(b.valid))
    assert np.asarray(a.valid).sum() >= 5
    np.testing.assert_allclose(np.asarray(a.position_xy), np.asarray(b.position_xy), atol=0.05)


def test_thesis_defaults_run_and_return_fixed_shapes(fish_batch):
    imgs, _ = fish_batch
    obs = fj.extract_features(imgs)  # thesis filter: no claim on accuracy, only the contract
    assert obs.position_xy.shape == (6, 2) and obs.tail_line.shape == (6, 2, 2)
    assert obs.body_line.shape == (6, 2, 2) and obs.roi.shape == (6, 4)
    assert obs.valid.dtype == bool and obs.orientation_rad.shape == (6,)
    for f in obs._fields:
        assert np.all(np.isfinite(np.asarray(getattr(obs, f), np.float64))), f


def test_second_call_does_not_recompile(fish_batch):
    imgs, _ = fish_batch
    cfg = FeatureConfig.tuned()
    fj.extract_features(imgs, cfg)
    before = fj._extract_jit._cache_size()
    fj.extract_features(imgs[::-1].copy(), cfg)
    assert fj._extract_jit._cache_size() == before


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="expected gray"):
        fj.extract_features(np.zeros((32, 32), np.float32))
    with pytest.raises(ValueError, match="expected gray"):
        fj.extract_features(np.zeros((1, 32, 32, 4), np.float32))
    with pytest.raises(TypeError, match="dtype"):
        fj.extract_features(np.zeros((1, 32, 32), np.int64))
    with pytest.raises(ValueError, match="too small"):
        fj.extract_features(np.zeros((1, 8, 8), np.float32))
