"""Gabor kernels, banks, filtering and thresholds (thesis §2.3–2.4, eq. 2.10–2.12).

References: an independent float64 evaluation of eq. 2.12, ``cv2.getGaborKernel``,
``skimage.filters.gabor_kernel``, ``cv2.filter2D``; gradients against finite differences in
float64; the torch twin.
"""

import math
import os
import subprocess
import sys
import textwrap

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data
import skimage.filters

from fishtrack.core.config.features import GaborConfig
from fishtrack_jax import gabor as gj
from _optional import torch_module
from conftest import xla_default_level_env

torch = torch_module("torch")
gt = torch_module("fishtrack_torch.gabor")

PARAMS = [
    (1.0, 4.0, 8.0, math.pi / 3),  # the thesis filter
    (2.0, 3.0, 6.0, 0.0),
    (1.5, 5.0, 10.0, 2.3),
    (3.0, 3.0, 5.0, -0.7),
]


def eq_2_12_float64(sx, sy, t, phi, ksize):
    """Independent evaluation: loops over pixels, float64, with the ½ in h_y."""
    r = ksize // 2
    out = np.empty((ksize, ksize))
    for i in range(ksize):
        for j in range(ksize):
            x, y = j - r, i - r
            xp = x * math.cos(phi) + y * math.sin(phi)
            yp = -x * math.sin(phi) + y * math.cos(phi)
            hx = math.exp(-xp * xp / (2 * sx * sx)) * math.cos(2 * math.pi * xp / t)
            hy = math.exp(-yp * yp / (2 * sy * sy))
            out[i, j] = hx * hy
    return out


@pytest.fixture(scope="module")
def camera_small() -> np.ndarray:
    return cv2.resize(skimage.data.camera(), (96, 80), interpolation=cv2.INTER_AREA) / 255.0


@pytest.mark.torch
@pytest.mark.parametrize("p", PARAMS)
def test_kernel_matches_eq_2_12_float64(p):
    ref = eq_2_12_float64(*p, 31)
    np.testing.assert_allclose(np.asarray(gj.gabor_kernel(*p, ksize=31)), ref, atol=2e-6)
    np.testing.assert_allclose(gt.gabor_kernel(*p, ksize=31).numpy(), ref, atol=2e-6)


@pytest.mark.parametrize("p", PARAMS)
def test_kernel_matches_cv2_getGaborKernel(p):
    sx, sy, t, phi = p
    # OpenCV: sigma = σx on x', gamma = σx/σy (σy = σ/γ), lambda = T, psi = 0 (even).
    ref = cv2.getGaborKernel((31, 31), sx, phi, t, sx / sy, 0, ktype=cv2.CV_64F)
    np.testing.assert_allclose(np.asarray(gj.gabor_kernel(*p, ksize=31)), ref, atol=1e-5)


@pytest.mark.parametrize("p", PARAMS)
def test_kernel_matches_skimage_gabor_kernel(p):
    sx, sy, t, phi = p
    g = skimage.filters.gabor_kernel(1.0 / t, theta=phi, sigma_x=sx, sigma_y=sy, n_stds=3)
    ref = np.real(g) * (2 * math.pi * sx * sy)  # undo skimage's normalisation
    r = min(g.shape[0], g.shape[1], 31) // 2
    cy, cx = g.shape[0] // 2, g.shape[1] // 2
    ref = ref[cy - r : cy + r + 1, cx - r : cx + r + 1]
    ours = np.asarray(gj.gabor_kernel(*p, ksize=2 * r + 1))
    np.testing.assert_allclose(ours, ref, atol=1e-5)


def test_zero_mean_and_thesis_dc_gain():
    k = np.asarray(gj.gabor_kernel(1.0, 4.0, 8.0, math.pi / 3, 31), np.float64)
    env = np.abs(np.asarray(gj.gabor_kernel(1.0, 4.0, 1e9, math.pi / 3, 31), np.float64))
    # Thesis eq. 2.12 / §2.3: the thesis filter passes exp(−2π²σx²/T²) ≈ 0.73 of a flat image.
    assert abs(k.sum() / env.sum() - math.exp(-2 * math.pi**2 / 64)) < 2e-3
    k0 = np.asarray(gj.gabor_kernel(1.0, 4.0, 8.0, math.pi / 3, 31, zero_mean=True))
    assert abs(k0.sum()) < 1e-4


@pytest.mark.torch
def test_bank_orientations_and_shape():
    cfg = GaborConfig(n_orientations=8, periods=(6.0, 8.0))
    bank = np.asarray(gj.gabor_bank(cfg))
    assert bank.shape == (16, 31, 31) and cfg.bank_size == 16
    # filter k: orientation φ + (k % 8)·π/8, period index k // 8
    ref = eq_2_12_float64(1.0, 4.0, 8.0, math.pi / 3 + 3 * math.pi / 8, 31)
    np.testing.assert_allclose(bank[8 + 3], ref, atol=2e-6)
    np.testing.assert_allclose(gt.gabor_bank(cfg).numpy(), bank, atol=2e-6)


@pytest.mark.torch
@pytest.mark.parametrize("border,cvb", [("reflect", cv2.BORDER_REFLECT_101),
                                        ("constant", cv2.BORDER_CONSTANT)])
@pytest.mark.parametrize("method", ["fft", "direct"])
def test_filter2d_matches_cv2(camera_small, border, cvb, method):
    rng = np.random.default_rng(0)
    # An asymmetric kernel pins correlation (OpenCV) vs convolution.
    kernels = np.stack([np.asarray(gj.gabor_kernel(1.0, 4.0, 8.0, 1.0, 15)),
                        rng.standard_normal((15, 15)).astype(np.float32)])
    img = camera_small.astype(np.float32)
    out = np.asarray(gj.filter2d(jnp.asarray(img[None]), jnp.asarray(kernels), border, method))
    out_t = gt.filter2d(torch.tensor(img[None, None]), torch.tensor(kernels), border, method)
    for k in range(2):
        ref = cv2.filter2D(img, cv2.CV_32F, kernels[k], borderType=cvb)
        np.testing.assert_allclose(out[0, k], ref, atol=1e-4)
        np.testing.assert_allclose(out_t[0, k].numpy(), ref, atol=1e-4)


@pytest.mark.torch
def test_gabor_filter_polarity_and_bank_max(camera_small):
    x = jnp.asarray(camera_small[None], jnp.float32)
    cfg = GaborConfig(n_orientations=4)
    resp = np.asarray(gj.gabor_filter(x, cfg))
    per = np.asarray(gj.filter2d(1.0 - x, gj.gabor_bank(cfg)))
    np.testing.assert_allclose(resp, per.max(axis=1), atol=1e-6)
    pos = np.asarray(gj.gabor_filter(x, GaborConfig(polarity=1)))
    ref = cv2.filter2D(camera_small.astype(np.float32), cv2.CV_32F,
                       np.asarray(gj.gabor_kernel(1.0, 4.0, 8.0, math.pi / 3)))
    np.testing.assert_allclose(pos[0], ref, atol=1e-4)
    tt = gt.gabor_filter(torch.tensor(camera_small[None, None], dtype=torch.float32), cfg)
    np.testing.assert_allclose(tt[:, 0].numpy(), resp, atol=1e-4)


@pytest.mark.torch
def test_normalize_and_thresholds():
    r = jnp.asarray(np.random.default_rng(1).normal(size=(3, 20, 30)), jnp.float32)
    r = r.at[1].set(2.0)  # a flat frame
    n, span = gj.normalize_response(r)
    n = np.asarray(n)
    assert n[0].min() == 0.0 and abs(n[0].max() - 1.0) < 1e-6
    assert float(span[1]) == 0.0 and np.all(n[1] == 0.0)
    hard = np.asarray(gj.hard_threshold(jnp.asarray(n), 0.8))
    np.testing.assert_array_equal(hard, (n > 0.8).astype(np.float32))
    soft = np.asarray(gj.soft_threshold(jnp.asarray(n), 0.8, 1e-4))
    far = np.abs(n - 0.8) > 1e-2
    np.testing.assert_allclose(soft[far], hard[far], atol=1e-6)
    g = jax.grad(lambda t: jnp.sum(gj.soft_threshold(jnp.asarray(n), 0.8, t)))(0.05)
    assert np.isfinite(float(g))
    nt, _ = gt.normalize_response(torch.tensor(np.asarray(r))[:, None])
    np.testing.assert_allclose(nt[:, 0].numpy(), n, atol=1e-6)


def test_grad_wrt_gabor_parameters_matches_finite_differences(camera_small):
    img = camera_small[:48, :56]
    cfg = GaborConfig(ksize=15)
    names = ["sigma_x", "sigma_y", "period", "orientation"]
    with jax.enable_x64(True):
        x = jnp.asarray(img[None], jnp.float64)
        w = jnp.asarray(np.random.default_rng(2).standard_normal((1,) + img.shape))
        theta0 = jnp.asarray([1.3, 3.5, 7.0, 0.9], jnp.float64)

        def loss(theta):
            p = gj.GaborParams(*(theta[i : i + 1] for i in range(4)))
            r = gj.gabor_filter(x, cfg, params=p)
            return jnp.sum(w * r) + 0.1 * jnp.sum(r**2)

        g = np.asarray(jax.jit(jax.grad(loss))(theta0))
        loss = jax.jit(loss)
        assert g.dtype == np.float64
        for i, name in enumerate(names):
            e = np.zeros(4)
            e[i] = 1e-5
            fd = (float(loss(theta0 + e)) - float(loss(theta0 - e))) / 2e-5
            assert abs(g[i] - fd) <= 1e-5 * max(1.0, abs(fd)), (name, g[i], fd)


def test_changing_float_parameters_does_not_recompile(camera_small):
    traces = []

    @jax.jit
    def run(x, p):
        traces.append(1)
        return gj.gabor_filter(x, GaborConfig(ksize=15), params=p)

    x = jnp.asarray(camera_small[None], jnp.float32)
    for s in (1.0, 1.5, 2.0):
        p = gj.GaborParams(*(jnp.asarray([v], jnp.float32) for v in (s, 4.0, 8.0, 0.3)))
        run(x, p).block_until_ready()
    assert len(traces) == 1


@pytest.mark.torch
def test_bad_arguments():
    with pytest.raises(ValueError):
        gj.gabor_kernel(1.0, 4.0, 8.0, 0.0, ksize=30)
    with pytest.raises(ValueError):
        GaborConfig(ksize=4)
    with pytest.raises(ValueError):
        gj.filter2d(jnp.zeros((8, 8)), jnp.zeros((1, 3, 3)))
    with pytest.raises(ValueError):
        gj.filter2d(jnp.zeros((1, 8, 8)), jnp.zeros((1, 3, 3)), border="wrap")
    with pytest.raises(ValueError):
        gt.filter2d(torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 3))


def test_optimal_dft_size_is_scipy_next_fast_len():
    """The FFT path pads to ``cv2.getOptimalDFTSize``; it is scipy's fast real-FFT length."""
    import scipy.fft

    for n in list(range(1, 300)) + [1001, 4097, 12345]:
        assert cv2.getOptimalDFTSize(n) == scipy.fft.next_fast_len(n, real=True), n


# --- The bank as applied (issue 16): one shared forward FFT a frame, fused pads, the maximum
# fused with the crop, frames split over devices. References: cv2.filter2D in float64 on a real
# photograph, per kernel; finite differences in float64 for the gradients.

BANKS = {
    "thesis8": GaborConfig(n_orientations=8),
    "tuned": GaborConfig(zero_mean=True, n_orientations=4, sigma_x=2.0, period=8.0),
}
# Even and odd sides, portrait and landscape, one FFT size exactly at h + 30 (270 = 240 + 30).
SHAPES = [(48, 64), (61, 77), (80, 45), (240, 320)]


@pytest.fixture(scope="module")
def photographs() -> dict:
    """scikit-image's camera (512²) resized per shape with INTER_AREA, float32 in [0, 1]."""
    cam = skimage.data.camera().astype(np.float32) / 255.0
    return {hw: cv2.resize(cam, (hw[1], hw[0]), interpolation=cv2.INTER_AREA) for hw in SHAPES}


def _cv2_float64(img: np.ndarray, kernels: np.ndarray, border=cv2.BORDER_REFLECT_101) -> np.ndarray:
    x = img.astype(np.float64)
    return np.stack([cv2.filter2D(x, cv2.CV_64F, k.astype(np.float64), borderType=border)
                     for k in kernels])


@pytest.mark.parametrize("bank", sorted(BANKS))
@pytest.mark.parametrize("hw", SHAPES)
def test_bank_equals_cv2_float64_every_orientation(photographs, bank, hw):
    cfg = BANKS[bank]
    img = photographs[hw]
    kernels = np.asarray(gj.gabor_bank(cfg))
    ref = _cv2_float64(img, kernels)  # (K, H, W)
    out = np.asarray(gj.filter2d(jnp.asarray(img[None]), jnp.asarray(kernels)))[0]
    assert out.shape == ref.shape == (cfg.bank_size,) + hw
    for k in range(cfg.bank_size):  # every orientation on its own
        err = float(np.abs(out[k] - ref[k]).max())
        assert err <= 1e-5, (bank, hw, k, err)
    # The bank's response: max over filters of the inverted image (polarity −1).
    resp = np.asarray(gj.gabor_filter(jnp.asarray(img[None]), cfg))[0]
    ref_max = _cv2_float64(1.0 - img, kernels).max(axis=0)
    assert float(np.abs(resp - ref_max).max()) <= 1e-5


def test_zero_border_and_batch_of_two_photographs(photographs):
    # Zero border, a batch whose frames differ (the shared forward FFT is per frame).
    img = photographs[(61, 77)]
    x = np.stack([img, img[::-1, ::-1].copy()])
    kernels = np.asarray(gj.gabor_bank(BANKS["tuned"]))
    out = np.asarray(gj.filter2d(jnp.asarray(x), jnp.asarray(kernels), border="constant"))
    for b in range(2):
        ref = _cv2_float64(x[b], kernels, cv2.BORDER_CONSTANT)
        assert float(np.abs(out[b] - ref).max()) <= 1e-5


def test_frames_in_fft_chunks_with_a_remainder_equal_cv2(photographs):
    # 4 filters: GaborFftConfig's 8 transforms a call are 2 frames a chunk, so 5 frames are two
    # chunks and a remainder of one; every frame against cv2.filter2D in float64.
    from fishtrack.core.config.features import GaborFftConfig

    cfg = BANKS["tuned"]
    assert gj._frames_per_fft_chunk(cfg.bank_size) == 2 == GaborFftConfig().transforms_per_call // 4
    img = photographs[(48, 64)]
    x = np.stack([img, img[::-1], img[:, ::-1], 1.0 - img, np.roll(img, 7, axis=1)])
    kernels = np.asarray(gj.gabor_bank(cfg))
    out = np.asarray(gj.filter2d(jnp.asarray(x), jnp.asarray(kernels)))
    resp = np.asarray(gj.gabor_filter(jnp.asarray(x), cfg))
    for b in range(len(x)):
        ref = _cv2_float64(x[b], kernels)
        assert float(np.abs(out[b] - ref).max()) <= 1e-5, b
        ref_max = _cv2_float64(1.0 - x[b], kernels).max(axis=0)
        assert float(np.abs(resp[b] - ref_max).max()) <= 1e-5, b


@pytest.mark.parametrize("nx", [8, 9])
def test_full_spectrum_from_the_real_fft_equals_numpy_fft2(nx):
    # Hermitian completion of rfft2 (pair_filters' forward transform), even and odd widths,
    # against numpy's complex FFT of the same real array in float64.
    x = np.random.default_rng(1).random((2, 7, nx))
    with jax.enable_x64(True):
        full = np.asarray(gj._full_spectrum(jnp.asarray(np.fft.rfft2(x)), nx))
    np.testing.assert_allclose(full, np.fft.fft2(x), rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [3, 4])
@pytest.mark.parametrize("border", ["reflect", "constant"])
def test_paired_inverse_ffts_equal_cv2_and_the_one_filter_a_transform_path(photographs, k, border):
    # GaborFftConfig.pair_filters (an option, off): two filters' responses as the real and
    # imaginary parts of one complex inverse FFT (k = 3: one pair and a real inverse). References: cv2.filter2D
    # in float64 (the bank's 1e-5) and the previous implementation, a real inverse per filter
    # (pair=False; float32 rounding apart, ≤ 1e-5 as well). 5 frames in chunks of 2 and 1.
    img = photographs[(48, 64)]
    x = jnp.asarray(np.stack([img, img[::-1], img[:, ::-1], 1.0 - img, np.roll(img, 7, axis=1)]))
    kernels = np.asarray(gj.gabor_bank(GaborConfig(zero_mean=True, n_orientations=k)))
    h, w = img.shape

    def crop(full, offset):
        return full[:, :, :h, :w] + offset[:, :, None, None]

    cvb = cv2.BORDER_REFLECT_101 if border == "reflect" else cv2.BORDER_CONSTANT
    paired = np.asarray(gj._correlate_frames(x, jnp.asarray(kernels), border, crop, pair=True))
    single = np.asarray(gj._correlate_frames(x, jnp.asarray(kernels), border, crop, pair=False))
    assert paired.shape == single.shape == (5, k, h, w)
    for b in range(len(x)):
        ref = _cv2_float64(np.asarray(x[b]), kernels, cvb)
        assert float(np.abs(paired[b] - ref).max()) <= 1e-5, b
        assert float(np.abs(single[b] - ref).max()) <= 1e-5, b
    assert float(np.abs(paired - single).max()) <= 1e-5
    assert not gj._PAIR_FILTERS, "pair_filters is off by default (docs/batch.md, round 14)"


def test_fft_chunk_config_rejects_zero():
    from fishtrack.core.config.features import GaborFftConfig

    with pytest.raises(ValueError, match="transforms_per_call must be >= 1, got 0"):
        GaborFftConfig(transforms_per_call=0)


@pytest.mark.torch
@pytest.mark.parametrize("bank", sorted(BANKS))
@pytest.mark.parametrize("hw", SHAPES)
def test_torch_bank_equals_cv2_float64_every_orientation(photographs, bank, hw):
    cfg = BANKS[bank]
    img = photographs[hw]
    kernels = gt.gabor_bank(cfg)
    ref = _cv2_float64(img, kernels.numpy())
    xt = torch.from_numpy(img[None, None].copy())
    with torch.no_grad():
        out = gt.filter2d(xt, kernels)[0].numpy()
        resp = gt.gabor_filter(xt, cfg)[0, 0].numpy()
    for k in range(cfg.bank_size):
        err = float(np.abs(out[k] - ref[k]).max())
        assert err <= 1e-5, (bank, hw, k, err)
    ref_max = _cv2_float64(1.0 - img, kernels.numpy()).max(axis=0)
    assert float(np.abs(resp - ref_max).max()) <= 1e-5


def test_grad_through_bank_maximum_matches_finite_differences(camera_small):
    """The tuner differentiates the bank: gradients through the fused maximum of 3 filters."""
    img = camera_small[:40, :52]
    cfg = GaborConfig(ksize=15, n_orientations=3, zero_mean=True)
    with jax.enable_x64(True):
        x = jnp.asarray(img[None], jnp.float64)
        w = jnp.asarray(np.random.default_rng(3).standard_normal((1,) + img.shape))
        base = gj.params_from_config(cfg)
        theta0 = jnp.asarray([1.4, 3.2, 7.5, 0.4], jnp.float64)

        def loss(theta):
            one = jnp.ones((3,), jnp.float64)
            p = gj.GaborParams(theta[0] * one, theta[1] * one, theta[2] * one,
                               theta[3] + (base.orientation.astype(jnp.float64) - base.orientation[0]))
            r = gj.gabor_filter(x, cfg, params=p)
            return jnp.sum(w * r) + 0.1 * jnp.sum(r**2)

        g = np.asarray(jax.jit(jax.grad(loss))(theta0))
        loss = jax.jit(loss)
        for i in range(4):
            e = np.zeros(4)
            e[i] = 1e-5
            fd = (float(loss(theta0 + e)) - float(loss(theta0 - e))) / 2e-5
            assert abs(g[i] - fd) <= 1e-5 * max(1.0, abs(fd)), (i, g[i], fd)


_TWO_DEVICES = textwrap.dedent("""
    import jax
    jax.config.update("jax_num_cpu_devices", 2)
    import cv2, numpy as np, jax.numpy as jnp, skimage.data
    from jax.sharding import PartitionSpec as P
    from fishtrack.core.config.features import GaborConfig
    from fishtrack_jax import gabor as gj
    from fishtrack_jax.sharding import shard_frames

    assert len(jax.devices()) == 2, jax.devices()
    cam = skimage.data.camera().astype(np.float32) / 255
    x = np.stack([cv2.resize(cam[r:r + 200, c:c + 240], (60, 50), interpolation=cv2.INTER_AREA)
                  for r, c in [(0, 0), (100, 150), (200, 60), (250, 250)]])
    cfg = GaborConfig(n_orientations=4, zero_mean=True, sigma_x=2.0)
    kernels = gj.gabor_bank(cfg)
    xs = shard_frames(x)
    for name, ref, out in [
        ("filter2d", gj.filter2d(jnp.asarray(x), kernels), gj.filter2d(xs, kernels)),
        ("gabor_filter", gj.gabor_filter(jnp.asarray(x), cfg), gj.gabor_filter(xs, cfg)),
    ]:
        assert out.sharding.spec[0] == "frames", (name, out.sharding)
        assert len(out.sharding.device_set) == 2, name
        # 5e-6, half the bank's contract (issue 16: same outputs to 1e-5): the 2-frame and the
        # 4-frame FFT programs vectorise differently by host (1.1e-6 apart on an AVX-512 host
        # at the default level; 2.3e-6 at the test run's level 0).
        np.testing.assert_allclose(np.asarray(out), np.asarray(ref), atol=5e-6, err_msg=name)
    # Built once: a second split call is a dispatch of the cached program, not a new trace.
    misses = gj._split_program.cache_info().misses
    gj.filter2d(xs, kernels).block_until_ready()
    gj.gabor_filter(xs, cfg).block_until_ready()
    assert gj._split_program.cache_info().misses == misses, gj._split_program.cache_info()
    # Each device filters its own frames: no gather of the batch in the compiled program.
    prog = gj._split_program(gj._filter2d, ("reflect", "fft"), xs.sharding.mesh, "frames", 1)
    hlo = prog.lower(xs, kernels).compile().as_text()
    assert "all-gather" not in hlo and "c64[2," in hlo, hlo[:2000]
    # The backend's gabor_response splits the same way and gives the one-device result.
    from fishtrack.backends import get
    be = get("jax")
    resp = be.gabor_response(x, cfg)
    ref = np.asarray(gj.normalize_response(gj.gabor_filter(jnp.asarray(x), cfg))[0])
    np.testing.assert_allclose(np.asarray(resp[0]), ref, atol=5e-6)
    # filter2d_stream over both devices (a batch whole on each, alternating): the one-device
    # result of each batch, as host arrays, in order.
    batches = [x, x[::-1].copy(), x[:, ::-1].copy()]
    outs = list(gj.filter2d_stream(batches, kernels))
    assert len(outs) == 3
    for xb, out in zip(batches, outs):
        assert isinstance(out, np.ndarray)
        np.testing.assert_allclose(out, np.asarray(gj.filter2d(jnp.asarray(xb), kernels)),
                                   atol=5e-6)
    print("OK")
""")


def test_frames_split_over_two_devices_give_the_one_device_result():
    # At XLA's default level, as users run it: the test run's level 0 (conftest) rounds the
    # split and the one-device programs differently (up to 2.3e-6 on values near 1).
    env = xla_default_level_env(dict(os.environ, JAX_PLATFORMS="cpu"))
    run = subprocess.run([sys.executable, "-c", _TWO_DEVICES], capture_output=True, text=True,
                         env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-4000:]
    assert run.stdout.startswith("OK"), run.stdout


def test_bad_bank_input_messages():
    with pytest.raises(ValueError, match="too large for 10x40 reflect border"):
        gj.gabor_filter(jnp.zeros((1, 10, 40)), GaborConfig())
    with pytest.raises(ValueError, match="expected \\(B, H, W\\)"):
        gj.gabor_filter(jnp.zeros((40, 40)), GaborConfig())
    with pytest.raises(ValueError, match="method must be 'fft' or 'direct'"):
        gj.filter2d(jnp.zeros((1, 40, 40)), jnp.zeros((1, 3, 3)), method="svd")


# --- filter2d_stream (round 18): batches in flight, each whole on one device (a lane).

@pytest.mark.parametrize("border", ["reflect", "constant"])
def test_filter2d_stream_equals_cv2_and_filter2d_batch_by_batch(photographs, border):
    # Three batches of odd and even sides (shapes the tests above compile already) over two
    # lanes (the one CPU device of the test run, twice: the alternation and the read-back
    # order are what is under test); each batch against cv2.filter2D in float64 (the bank's
    # 1e-5) and against filter2d of the same batch (the same program: float32 rounding).
    cvb = cv2.BORDER_REFLECT_101 if border == "reflect" else cv2.BORDER_CONSTANT
    kernels = np.asarray(gj.gabor_bank(BANKS["tuned"]))
    a, b = photographs[(48, 64)], photographs[(61, 77)]
    batches = [np.stack([a, a[::-1]]), b[None], np.stack([1.0 - a, a[:, ::-1]])]
    dev = jax.local_devices()[0]
    outs = list(gj.filter2d_stream(iter(batches), kernels, border, devices=[dev, dev]))
    assert len(outs) == 3
    for i, (x, out) in enumerate(zip(batches, outs)):
        assert isinstance(out, np.ndarray) and out.shape == (len(x), 4) + x.shape[1:], i
        ref = np.asarray(gj.filter2d(jnp.asarray(x), jnp.asarray(kernels), border))
        assert float(np.abs(out - ref).max()) <= 4e-6, i
        for f in range(len(x)):
            err = float(np.abs(out[f] - _cv2_float64(x[f], kernels, cvb)).max())
            assert err <= 1e-5, (i, f, err)


def test_filter2d_stream_names_the_bad_batch():
    good = np.zeros((1, 48, 64), np.float32)
    kernels = np.asarray(gj.gabor_bank(BANKS["tuned"]))
    stream = gj.filter2d_stream([good, np.zeros((48, 64), np.float32)], kernels)
    msg = r"filter2d_stream: batch 1: filter2d: expected \(B, H, W\)"
    with pytest.raises(ValueError, match=msg):
        list(stream)
    with pytest.raises(ValueError, match="no devices given"):
        list(gj.filter2d_stream([good], kernels, devices=[]))
    with pytest.raises(ValueError, match="batch 0: .*border must be"):
        list(gj.filter2d_stream([good], kernels, border="wrap"))


@pytest.mark.torch
def test_torch_filter2d_stream_equals_cv2_and_the_jax_stream(photographs):
    # The twin: (B, 1, H, W) batches in order, as numpy; against cv2.filter2D in float64 and
    # the JAX stream of the same frames.
    kernels = np.asarray(gj.gabor_bank(BANKS["tuned"]))
    a, b = photographs[(48, 64)], photographs[(61, 77)]
    batches = [np.stack([a, a[::-1]]), b[None]]
    outs = list(gt.filter2d_stream((x[:, None] for x in batches), kernels))  # read-only numpy
    jouts = list(gj.filter2d_stream(batches, kernels))
    assert len(outs) == 2
    for x, out, jout in zip(batches, outs, jouts):
        assert isinstance(out, np.ndarray) and out.shape == jout.shape == (len(x), 4) + x.shape[1:]
        for f in range(len(x)):
            assert float(np.abs(out[f] - _cv2_float64(x[f], kernels)).max()) <= 1e-5
        assert float(np.abs(out - jout).max()) <= 1e-5
    with pytest.raises(ValueError, match=r"batch 0: filter2d: expected \(B, 1, H, W\)"):
        list(gt.filter2d_stream([a[None]], kernels))
