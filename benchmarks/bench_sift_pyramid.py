"""A/B of Gaussian-pyramid formulations for the JAX SIFT detector (issue 16's SIFT row).

Times one frame's Gaussian levels plus the flat DoG buffer (what ``_detect._pipeline``
builds before the extrema search) for the present ``_scale_space.gaussian_levels`` and for
alternative separable blurs that give the same levels (max difference printed, ≤ 1e-6):

* ``current`` — the library's ``gaussian_levels`` (x pass: reflect pad by an index gather,
  zero pad, block-pair copy, block-Toeplitz product; y pass: gathered reflect pad, folded
  shifted-row sums);
* ``concat_pads`` — both reflect pads from reversed edge slices and a concatenation
  instead of the index gather;
* ``split_product`` — x pass as one product of the blocks with ``[T_top | T_bottom]``
  followed by a shifted add of the two halves (no block-pair copy);
* ``block32`` — the x pass before issue 16's round 7: blocks of at least 32 samples for
  every kernel (``current``, the library's own ``_scale_space._blur_axis``, uses blocks of
  16 where 2r ≤ 16: four of an octave's six blurs). The library's present formulation is
  never copied here: ``current`` calls it, so the A/B cannot drift from it.

Variants run interleaved, in rounds, in one process; process CPU time per frame is reported
beside wall time because this project's shared 2-core machine is usually loaded (CPU time
is the less load-sensitive of the two, though still inflated by contention).

Run: ``python -m benchmarks.bench_sift_pyramid [--size 640x480] [--rounds 4]`` →
``benchmarks/results/sift_pyramid.json``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks._common import write_result
from benchmarks.bench_sift import SIZES, make_frames


def _variants():
    import jax.numpy as jnp
    from jax import lax

    from fishtrack.core.config.sift import SiftConfig
    from fishtrack_jax.sift import _scale_space as ss

    cfg = SiftConfig.opencv_matched()

    def pad_reflect101(x, r, axis):
        n = x.shape[axis]
        left = lax.rev(lax.slice_in_dim(x, 1, r + 1, axis=axis), (axis,))
        right = lax.rev(lax.slice_in_dim(x, n - 1 - r, n - 1, axis=axis), (axis,))
        return jnp.concatenate([left, x, right], axis=axis)

    def y_concat(x, k):
        r, n = len(k) // 2, x.shape[-2]
        xp = pad_reflect101(x, r, x.ndim - 2)
        kf = k.astype(np.float32)
        acc = float(kf[r]) * lax.slice_in_dim(xp, r, r + n, axis=-2)
        for t in range(1, r + 1):
            acc = acc + float(kf[r + t]) * (lax.slice_in_dim(xp, r - t, r - t + n, axis=-2)
                                            + lax.slice_in_dim(xp, r + t, r + t + n, axis=-2))
        return acc

    def x_blocks(x, k, min_block, gather_pad):
        r, n = len(k) // 2, x.shape[-1]
        block = max(min_block, -(-2 * r // 8) * 8)
        nb = -(-n // block)
        if gather_pad:
            xp = jnp.take(x, jnp.asarray(ss._reflect101_index(n, r)), axis=-1)
        else:
            xp = pad_reflect101(x, r, x.ndim - 1)
        xp = jnp.pad(xp, [(0, 0)] * (x.ndim - 1) + [(0, (nb + 1) * block - xp.shape[-1])])
        return xp.reshape(x.shape[:-1] + (nb + 1, block)), block, nb

    def x_pairs(min_block, gather_pad):
        def f(x, k):
            a, block, nb = x_blocks(x, k, min_block, gather_pad)
            t = jnp.asarray(ss._toeplitz_block(k.astype(np.float32), block))
            pairs = jnp.concatenate([a[..., :-1, :], a[..., 1:, :]], axis=-1)
            return (pairs @ t).reshape(x.shape[:-1] + (nb * block,))[..., :x.shape[-1]]
        return f

    def x_split(x, k):
        a, block, nb = x_blocks(x, k, 32, True)
        t = ss._toeplitz_block(k.astype(np.float32), block)
        p = a @ jnp.asarray(np.concatenate([t[:block], t[block:]], axis=1))
        out = p[..., :-1, :block] + p[..., 1:, block:]
        return out.reshape(x.shape[:-1] + (nb * block,))[..., :x.shape[-1]]

    def y_current(x, k):
        return ss._blur_axis(x, k, x.ndim - 2)

    def levels_with(blur_x, blur_y):
        def blur(x, sigma):
            k = ss.gaussian_kernel_1d(float(sigma))
            return blur_y(blur_x(x, k), k)

        def levels(images):
            s = cfg.n_scales_per_octave
            base_sigma, inc = ss.level_sigmas(cfg)
            x = ss.upsample2x(images)
            octaves = []
            for o, (h, w) in enumerate(ss.octave_shapes(images.shape[-2], images.shape[-1], cfg)):
                x = blur(x, base_sigma) if o == 0 else octaves[-1][s][:, ::2, ::2][:, :h, :w]
                lv = [x]
                for sig in inc:
                    lv.append(blur(lv[-1], sig))
                octaves.append(lv)
            return octaves
        return levels

    return {
        "current": lambda im: ss.gaussian_levels(im, cfg),
        "concat_pads": levels_with(x_pairs(32, False), y_concat),
        "split_product": levels_with(x_split, y_current),
        "block32": levels_with(x_pairs(32, True), y_current),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=list(SIZES), default="640x480")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--frames", type=int, default=4, help="frames timed per round")
    ap.add_argument("--variants", nargs="*", default=None)
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    variants = _variants()
    names = args.variants or list(variants)
    unknown = sorted(set(names) - set(variants))
    if unknown:
        ap.error(f"unknown variants {unknown}; known: {sorted(variants)}")
    frames = jnp.asarray(make_frames(SIZES[args.size], args.frames).astype(np.float32) / 255.0)

    def program(levels_fn):
        def one(im):
            lv = levels_fn(im)
            return jnp.concatenate([(l[i + 1] - l[i]).reshape(1, -1)
                                    for l in lv for i in range(len(l) - 1)], axis=1)
        return jax.jit(one)

    progs, compile_s, max_diff, ref = {}, {}, {}, None
    for name in names:
        progs[name] = program(variants[name])
        t0 = time.perf_counter()
        out = np.asarray(jax.block_until_ready(progs[name](frames[:1])))
        compile_s[name] = time.perf_counter() - t0
        ref = out if ref is None else ref
        max_diff[name] = float(np.abs(out - ref).max())
    cpu = {n: [] for n in names}
    wall = {n: [] for n in names}
    for _ in range(args.rounds):
        for name in names:
            c0, t0 = time.process_time(), time.perf_counter()
            for i in range(args.frames):
                jax.block_until_ready(progs[name](frames[i:i + 1]))
            wall[name].append((time.perf_counter() - t0) / args.frames)
            cpu[name].append((time.process_time() - c0) / args.frames)
    result = {"size": args.size, "rounds": args.rounds, "variants": {
        n: {"cpu_per_frame_s_min": min(cpu[n]), "cpu_per_frame_s_median": float(np.median(cpu[n])),
            "wall_per_frame_s_min": min(wall[n]), "first_call_s": compile_s[n],
            "max_abs_diff_vs_first": max_diff[n]} for n in names},
        "reference": names[0],
        "note": "one frame's Gaussian levels + flat DoG buffer; variants interleaved in rounds"}
    for n in names:
        v = result["variants"][n]
        print(f"{n:14s} cpu {v['cpu_per_frame_s_min'] * 1e3:7.1f} ms/frame (median "
              f"{v['cpu_per_frame_s_median'] * 1e3:.1f}), wall {v['wall_per_frame_s_min'] * 1e3:7.1f}, "
              f"first call {v['first_call_s']:.1f} s, max diff {v['max_abs_diff_vs_first']:.1e}")
    write_result("sift_pyramid", result)
    return result


if __name__ == "__main__":
    main()
