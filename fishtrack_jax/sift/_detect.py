"""The SIFT pipeline: detect and describe, batched and jit-compiled (thesis §3.2).

Stages and shapes for a batch of B frames (S scales per octave, O octaves, K = capacity):

1. ``gaussian_levels`` → O × (S + 3) levels ``(B, H_o, W_o)`` (``build_gaussian_pyramid``
   stacks them); the DoG (eq. 3.6) is written straight into one flat ``(B, T)`` buffer.
2. ``find_extrema_flat`` on that buffer → ``(B, C)`` candidate slots (raster order, valid
   first).
3. ``refine_slots`` on the chunks of slots that hold candidates, then
   ``remove_duplicates`` → accepted slots ``(B, C)``.
4. The K accepted slots with the largest |D(x̂)| (ties: lower slot index first).
5. Gaussian levels 1 … S are written into a second flat buffer (``_flatten_levels``);
   ``orientation_histograms_from_levels`` / ``orientation_peaks`` → ``(B, K, P)``
   orientations (in chunks of 128 slots, a ``while_loop`` over the non-empty chunks only);
   the K (location, orientation) pairs with the largest response (ties: lower index
   ``slot·P + peak`` first) become the keypoints.
6. ``descriptor_histograms_from_levels`` + ``normalize_descriptors`` → ``(B, K, 128)``,
   chunked the same way (``compute_descriptors`` keeps a reverse-differentiable ``lax.map``
   instead). Both stages difference the levels themselves; the gradient-buffer forms
   (``orientation_histograms``, ``descriptor_histograms``) are the torch twin's and the
   tests' reference.

Coordinates: the doubled image's sample u is the input's u/2 − 0.25 (half-pixel bilinear
doubling), octave o's sample p is the base's 2^o·p, so a keypoint at octave position p has
input position x = 2^(o + o_min)·p + δ with o_min = −1, δ = −0.25 when doubling (else 0, 0).
OpenCV reports ``pt`` = 2^(o + o_min)·p, i.e. our x + 0.25 (see :mod:`fishtrack.keypoints`).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax import lax
from jax.sharding import PartitionSpec
from jaxtyping import Array, Float, Int

from fishtrack.core.config.sift import SiftConfig
from fishtrack_jax import executables
from fishtrack_jax.sharding import frame_mesh

from ._descriptor import descriptor_histograms_from_levels, normalize_descriptors
from ._extrema import find_extrema_flat
from fishtrack.core.plans import flat_layout
from fishtrack.core.types import Keypoints  # one definition for both backends
from ._orientation import max_octave_sigma, orientation_histograms_from_levels, orientation_peaks
from ._refine import Refined, refine_slots, remove_duplicates
from ._scale_space import gaussian_levels, octave_shapes

__all__ = ["Keypoints", "detect_and_compute", "compute_descriptors", "input_offset"]


def input_offset(config: SiftConfig) -> tuple[int, float]:
    """(o_min, δ): octave 0's index relative to the input and the half-pixel offset."""
    return (-1, -0.25) if config.double_image else (0, 0.0)


def _check_images(images) -> jnp.ndarray:
    shape = getattr(images, "shape", None)
    if shape is None or len(shape) != 3:
        raise ValueError(f"images must be shaped (B, H, W), got shape {shape}")
    if not jnp.issubdtype(jnp.asarray(images).dtype, jnp.floating):
        raise TypeError(f"images must be float32 in [0, 1], got dtype {images.dtype}")
    if shape[0] == 0 or shape[1] == 0 or shape[2] == 0:
        raise ValueError(f"images must be non-empty, got shape {tuple(shape)}")
    return jnp.asarray(images, jnp.float32)


def _empty(b: int, k: int, config: SiftConfig) -> Keypoints:
    z = jnp.zeros((b, k), jnp.float32)
    zi = jnp.zeros((b, k), jnp.int32)
    return Keypoints(xy=jnp.zeros((b, k, 2), jnp.float32), scale=z, angle=z, response=z,
                     octave=zi, layer=zi,
                     descriptors=jnp.zeros((b, k, config.descriptor_size), jnp.float32),
                     valid=jnp.zeros((b, k), bool))


def _sanitize(images):
    """Non-finite frames are computed as zeros and flagged (no keypoints)."""
    ok = jnp.all(jnp.isfinite(images), axis=(1, 2))
    return jnp.where(ok[:, None, None], jnp.nan_to_num(images), 0.0), ok


def _top_k_stable(score: Float[Array, "B N"], k: int) -> Int[Array, "B K"]:
    """Indices of the k largest scores per row, ties broken by lower index (deterministic)."""
    # ``lax.top_k`` breaks ties by lower index (documented), as a stable argsort would, and
    # costs ~5× less than sorting every candidate (1 vs 5 ms for 20 000 on this CPU).
    n = score.shape[1]
    _, order = lax.top_k(score, min(k, n))
    if k <= n:
        return order
    return jnp.concatenate([order, jnp.broadcast_to(order[:, :1], (score.shape[0], k - n))], 1)


def _flatten_levels(levels, config: SiftConfig):
    """Gaussian levels 1 … S of every octave in one flat ``(B, T)`` buffer, and its layout.

    Orientation and descriptors read it (they difference the levels themselves instead of a
    gradient buffer). A margin of zeros before and after keeps every patch-row window they
    read in range (see ``gather_windows``): ⌈ori_radius_factor·σ_max⌉ + 2 samples.
    """
    s = config.n_scales_per_octave
    b = levels[0][0].shape[0]
    margin = int(math.ceil(config.ori_radius_factor * max_octave_sigma(config))) + 2
    pad = jnp.zeros((b, margin), jnp.float32)
    flat = jnp.concatenate([pad] + [lv[i].reshape(b, -1) for lv in levels
                                    for i in range(1, s + 1)] + [pad], axis=1)
    layout = flat_layout([(s,) + lv[0].shape[1:] for lv in levels])
    return flat, layout._replace(base=layout.base + margin)


# Keypoint slots are processed in chunks of this many; a chunk with no valid slot is skipped
# (``lax.cond``), so the cost follows the number of keypoints found, not the capacity.
_CHUNK = 128
_REFINE_CHUNK = 512


def _chunked(fn, args, valid, out_like):
    """Apply ``fn(*args)`` (each ``(B, K, …)``) over chunks of K, skipping empty chunks.

    Slots are sorted by response with the valid ones first, so trailing chunks are empty.
    ``out_like``: a pytree of ``jax.ShapeDtypeStruct`` for one ``(B, chunk, …)`` call.
    """
    b, k = valid.shape
    ch = min(_CHUNK, k)
    nc = -(-k // ch)
    pad = nc * ch - k

    def split(a):
        a = jnp.pad(a, [(0, 0), (0, pad)] + [(0, 0)] * (a.ndim - 2))
        return jnp.moveaxis(a.reshape((b, nc, ch) + a.shape[2:]), 1, 0)

    def zeros(*_):
        return jax.tree_util.tree_map(lambda t: jnp.zeros(t.shape, t.dtype), out_like)

    def body(xs):
        v, a = xs
        return lax.cond(jnp.any(v), fn, zeros, *a)

    out = lax.map(body, (split(valid), tuple(split(a) for a in args)))

    def merge(a):
        a = jnp.moveaxis(a, 0, 1)
        return a.reshape((b, nc * ch) + a.shape[3:])[:, :k]

    return jax.tree_util.tree_map(merge, out)


def _chunked_forward(fn, args, valid, out_like, chunk: int = _CHUNK):
    """Like :func:`_chunked`, for forward-only stages: a ``while_loop`` over the non-empty
    chunks only.

    ``lax.map`` + ``lax.cond`` visits every chunk, and on XLA CPU each visit copied the
    flat buffer the stage reads into the conditional (measured with the former gradient
    buffer: ~0.5-1 ms a chunk at 320×240, whether or not the chunk was empty). Valid slots come first, so the loop stops after
    ceil(n_valid / chunk) chunks. Not reverse-differentiable (``while_loop``).
    """
    b, k = valid.shape
    ch = min(chunk, k)
    nc = -(-k // ch)
    pad = nc * ch - k

    def split(a):
        return jnp.pad(a, [(0, 0), (0, pad)] + [(0, 0)] * (a.ndim - 2))

    args = tuple(split(a) for a in args)
    n_needed = (jnp.max(jnp.sum(valid, axis=1)) + ch - 1) // ch
    out0 = jax.tree_util.tree_map(
        lambda t: jnp.zeros((t.shape[0], nc * ch) + t.shape[2:], t.dtype), out_like)

    def take(i):
        return tuple(lax.dynamic_slice_in_dim(a, i * ch, ch, axis=1) for a in args)

    # Each iteration slices the *next* chunk into the loop state, so ``fn`` reads its inputs
    # from loop-carried buffers. Sliced in the same iteration, XLA fused the dynamic slices
    # into every elementwise loop of ``fn`` and lost vectorisation (4× slower); a ``cond``
    # materialised them but copied the flat level buffer into the branch on every chunk.
    def body(state):
        i, out, chunk = state
        res = fn(*chunk)
        out = jax.tree_util.tree_map(
            lambda o, r: lax.dynamic_update_slice_in_dim(o, r, i * ch, axis=1), out, res)
        return i + 1, out, take(jnp.minimum(i + 1, nc - 1))

    _, out, _ = lax.while_loop(lambda st: st[0] < n_needed, body,
                               (jnp.int32(0), out0, take(jnp.int32(0))))
    return jax.tree_util.tree_map(lambda a: a[:, :k], out)


def _describe(level_flat, layout, octave, layer, pos, sigma_oct, angle, valid, config,
              differentiable: bool = True):
    """Normalised descriptors ``(B, K, 128)`` of the given slots, chunked over K.

    ``differentiable=False`` (the detector) visits only the non-empty chunks with a
    ``while_loop``; the default keeps ``lax.map``, which reverse mode can differentiate.
    """
    b, k = valid.shape
    ch = min(_CHUNK, k)

    def fn(o, l, p, s, a, v):
        h = descriptor_histograms_from_levels(level_flat, layout, o, l, p, s, a, v, config)
        return normalize_descriptors(h, config)

    like = jax.ShapeDtypeStruct((b, ch, config.descriptor_size), jnp.float32)
    chunker = _chunked if differentiable else _chunked_forward
    return chunker(fn, (octave, layer, pos, sigma_oct, angle, valid), valid, like)


def _orient(level_flat, layout, octave, layer, row, col, sigma_oct, valid, config):
    """Orientation peaks ``(B, K, P)`` (angles, ok) of the given slots, chunked over K."""
    b, k = valid.shape
    ch = min(_CHUNK, k)
    p = min(config.max_orientations, config.ori_bins)

    def fn(o, l, r, c, s, v):
        hist = orientation_histograms_from_levels(level_flat, layout, o, l, r, c, s, v, config)
        return orientation_peaks(hist, config)

    like = (jax.ShapeDtypeStruct((b, ch, p), jnp.float32),
            jax.ShapeDtypeStruct((b, ch, p), jnp.bool_))
    return _chunked_forward(fn, (octave, layer, row, col, sigma_oct, valid), valid, like)


@functools.partial(jax.jit, static_argnames=("config", "max_keypoints"))
def _detect_and_compute(images, config: SiftConfig, max_keypoints: int) -> Keypoints:
    # On CPU, frames run one after another inside the compiled program (``lax.map``): the
    # per-frame working set stays in cache, and a batch of 16 measured slower per frame
    # than one frame when vectorised. On accelerators the batch is vectorised.
    if jax.default_backend() == "cpu" and images.shape[0] > 1:
        out = lax.map(lambda im: _pipeline(im[None], config, max_keypoints), images)
        return jax.tree_util.tree_map(lambda a: a[:, 0], out)
    return _pipeline(images, config, max_keypoints)


def _pipeline(images, config: SiftConfig, max_keypoints: int) -> Keypoints:
    """The batched pipeline (stages 1-6 of the module docstring)."""
    b = images.shape[0]
    k = max_keypoints
    s = config.n_scales_per_octave
    images, frame_ok = _sanitize(images)
    levels = gaussian_levels(images, config)
    # The DoG is written once, straight into the flat buffer that the extrema search and
    # the refinement read.
    dog_flat = jnp.concatenate([(lv[i + 1] - lv[i]).reshape(b, -1)
                                for lv in levels for i in range(len(lv) - 1)], axis=1)
    # The barrier keeps XLA from rewriting the extrema search's shifted slices of the buffer
    # into concatenations of slices of the DoG layers, which it then materialised (three
    # octave-sized copies; ~6 % of the 640×480 detector).
    dog_flat = lax.optimization_barrier(dog_flat)
    dog_layout = flat_layout([(len(lv) - 1,) + lv[0].shape[1:] for lv in levels])
    cand = find_extrema_flat(dog_flat, [tuple(int(v) for v in t) for t in zip(
        dog_layout.base, dog_layout.levels, dog_layout.heights, dog_layout.widths)], config)
    valid = cand.valid & frame_ok[:, None]
    # Refinement is per slot: only the chunks holding candidates (valid slots come first)
    # are refined; the capacity is typically ~10× the number found.
    c = valid.shape[1]
    like = Refined(octave=jax.ShapeDtypeStruct((b, _REFINE_CHUNK), jnp.int32),
                   layer=jax.ShapeDtypeStruct((b, _REFINE_CHUNK), jnp.int32),
                   row=jax.ShapeDtypeStruct((b, _REFINE_CHUNK), jnp.int32),
                   col=jax.ShapeDtypeStruct((b, _REFINE_CHUNK), jnp.int32),
                   offset=jax.ShapeDtypeStruct((b, _REFINE_CHUNK, 3), jnp.float32),
                   contrast=jax.ShapeDtypeStruct((b, _REFINE_CHUNK), jnp.float32),
                   valid=jax.ShapeDtypeStruct((b, _REFINE_CHUNK), jnp.bool_))
    ref = _chunked_forward(
        lambda o, l, r, cc, v: refine_slots(dog_flat, dog_layout, o, l, r, cc, v, config),
        (cand.octave, cand.layer, cand.row, cand.col, valid), valid, like,
        chunk=min(_REFINE_CHUNK, c))
    ref = remove_duplicates(ref, dog_layout)

    # Stage 4: the K strongest accepted locations.
    score = jnp.where(ref.valid, jnp.abs(ref.contrast), -jnp.inf)
    sel = _top_k_stable(score, k)
    take = functools.partial(jnp.take_along_axis, indices=sel, axis=1)
    octave, layer, row, col = take(ref.octave), take(ref.layer), take(ref.row), take(ref.col)
    off = jnp.take_along_axis(ref.offset, sel[..., None], axis=1)
    contrast, loc_ok = take(ref.contrast), take(ref.valid)
    sigma_oct = config.sigma0 * 2.0 ** ((layer.astype(jnp.float32) + off[..., 2]) / s)

    # Stage 5: orientations.
    level_flat, level_layout = _flatten_levels(levels, config)
    angles, peak_ok = _orient(level_flat, level_layout, octave, layer, row, col, sigma_oct,
                              loc_ok, config)
    p = angles.shape[-1]
    pair_ok = peak_ok & loc_ok[..., None]
    pair_score = jnp.where(pair_ok, jnp.abs(contrast)[..., None], -jnp.inf).reshape(b, k * p)
    sel2 = _top_k_stable(pair_score, k)
    loc = sel2 // p
    t2 = functools.partial(jnp.take_along_axis, indices=loc, axis=1)
    octave, layer, row, col = t2(octave), t2(layer), t2(row), t2(col)
    off = jnp.take_along_axis(off, loc[..., None], axis=1)
    contrast, sigma_oct = t2(contrast), t2(sigma_oct)
    angle = jnp.take_along_axis(angles.reshape(b, k * p), sel2, axis=1)
    ok = jnp.take_along_axis(pair_ok.reshape(b, k * p), sel2, axis=1)

    # Stage 6: descriptors.
    pos = jnp.stack([col + off[..., 0], row + off[..., 1]], axis=-1)
    desc = _describe(level_flat, level_layout, octave, layer, pos, sigma_oct, angle, ok, config,
                     differentiable=False)
    o_min, delta = input_offset(config)
    factor = 2.0 ** (octave + o_min).astype(jnp.float32)
    xy = pos * factor[..., None] + delta
    return Keypoints(
        xy=jnp.where(ok[..., None], xy, 0.0),
        scale=jnp.where(ok, sigma_oct * factor, 0.0),
        angle=jnp.where(ok, angle, 0.0),
        response=jnp.where(ok, jnp.abs(contrast), 0.0),
        octave=jnp.where(ok, octave + o_min, 0).astype(jnp.int32),
        layer=jnp.where(ok, layer, 0).astype(jnp.int32),
        descriptors=jnp.where(ok[..., None], desc, 0.0),
        valid=ok,
    )


def detect_and_compute(images: Float[Array, "B H W"], config: SiftConfig | None = None,
                       max_keypoints: int | None = None) -> Keypoints:
    """Detect SIFT keypoints and compute their descriptors, batched (thesis §3.2).

    Args:
        images: ``(B, H, W)`` float32 grey images in [0, 1], one size per batch.
        config: :class:`~fishtrack.core.config.SiftConfig` (static: one compile per config and
            image shape); default the thesis's settings.
        max_keypoints: capacity K per frame (top-K by response); default
            ``config.max_keypoints``.

    Returns:
        :class:`Keypoints` with ``(B, K, …)`` fields; frames too small for one octave, and
        frames with non-finite pixels, have no valid keypoints. Frames sharded along the
        batch axis over several devices (:func:`fishtrack_jax.sharding.shard_frames`) are
        processed in parallel, each device its share, and the fields come back sharded the
        same way.

    Raises:
        ValueError: images not shaped (B, H, W), empty, or sharded along H or W.
        TypeError: non-float images.

    Note:
        The detector skips empty keypoint chunks with ``while_loop``s, which reverse mode
        cannot differentiate: to differentiate descriptors with respect to the image, pass
        the keypoints found here to :func:`compute_descriptors`.

    Example:
        >>> import jax.numpy as jnp
        >>> kp = detect_and_compute(jnp.zeros((2, 64, 64)), max_keypoints=16)
        >>> kp.xy.shape, kp.descriptors.shape, int(kp.valid.sum())
        ((2, 16, 2), (2, 16, 128), 0)
    """
    config = config if config is not None else SiftConfig()
    k = int(max_keypoints if max_keypoints is not None else config.max_keypoints)
    if k < 1:
        raise ValueError(f"max_keypoints must be >= 1, got {k}")
    images = _check_images(images)
    if not octave_shapes(images.shape[1], images.shape[2], config):
        return _empty(images.shape[0], k, config)
    split = frame_mesh(images)
    if split is not None:
        if SPLIT_AS_LANES and _lane_shards(images) is not None:
            return _detect_and_compute_lanes(images, config, k, *split)
        return _detect_and_compute_sharded(images, config, k, *split)
    return _detect_and_compute_persistent(images, config, k)


#: On: a batch split over several devices runs as one single-device program per device, all
#: dispatched before any is waited on (the batch runner's stage-1 "lanes", round 17),
#: instead of one ``shard_map`` program (XLA's CPU client launches a multi-device program's
#: per-device parts as one collective launch). Same per-frame outputs (the same
#: single-device program on each device's frames). Off by default: on this 2-core CPU the
#: lanes were slower than or tied with shard_map in round 18's runs (docs/batch.md, "SIFT
#: detect + describe per frame, round 18").
SPLIT_AS_LANES = False


def _lane_shards(images):
    """The shards of a batch split along frames, one per device in frame order, or None
    where the layout is not that (replicas, shards on other processes)."""
    if not images.is_fully_addressable:
        return None
    shards = [sh for sh in images.addressable_shards if sh.replica_id == 0]
    starts = [sh.index[0].start or 0 for sh in shards]
    if len(set(starts)) != len(shards) or len({sh.device for sh in shards}) != len(shards):
        return None
    return [sh for _, sh in sorted(zip(starts, shards), key=lambda t: t[0])]


def _detect_and_compute_lanes(images, config: SiftConfig, k: int, mesh, axis) -> Keypoints:
    shards = _lane_shards(images)
    # Dispatch is asynchronous: every device's program is queued before any result is read.
    outs = [_detect_and_compute_persistent(sh.data, config, k) for sh in shards]
    sharding = jax.sharding.NamedSharding(mesh, PartitionSpec(axis))

    def assemble(*parts):
        shape = (images.shape[0],) + parts[0].shape[1:]
        return jax.make_array_from_single_device_arrays(shape, sharding, list(parts))

    return jax.tree_util.tree_map(assemble, *outs)


#: ``_detect_and_compute`` with its compiled programs kept on disk when the command line asks
#: (:mod:`fishtrack_jax.executables`; the same binary, so the same outputs).
_detect_and_compute_persistent = executables.persistent(_detect_and_compute, "sift_detect_and_compute",
                                                        ("config", "max_keypoints"))


@functools.partial(jax.jit, static_argnames=("config", "max_keypoints", "mesh", "axis"))
def _detect_and_compute_sharded(images, config: SiftConfig, max_keypoints: int, mesh,
                                axis) -> Keypoints:
    # Each device runs the single-device program on its frames. check_vma is off because
    # the chunk loops carry arrays that start replicated and become per-device.
    spec = PartitionSpec(axis)
    return jax.shard_map(lambda x: _detect_and_compute(x, config, max_keypoints), mesh=mesh,
                         in_specs=spec, out_specs=spec, check_vma=False)(images)


@functools.partial(jax.jit, static_argnames=("config",))
def _compute_descriptors(images, xy, scale, angle, octave, layer, valid, config: SiftConfig):
    images, frame_ok = _sanitize(images)
    levels = gaussian_levels(images, config)
    n_oct = len(levels)
    s = config.n_scales_per_octave
    level_flat, level_layout = _flatten_levels(levels, config)
    o_min, delta = input_offset(config)
    o = octave.astype(jnp.int32) - o_min
    ok = valid & (o >= 0) & (o < n_oct) & (layer >= 1) & (layer <= s) & frame_ok[:, None]
    ok = ok & jnp.all(jnp.isfinite(xy), -1) & jnp.isfinite(scale) & jnp.isfinite(angle)
    o = jnp.clip(o, 0, n_oct - 1)
    l = jnp.clip(layer.astype(jnp.int32), 1, s)
    factor = 2.0 ** (o + o_min).astype(jnp.float32)
    pos = (jnp.where(ok[..., None], xy, 0.0) - delta) / factor[..., None]
    sigma_oct = jnp.where(ok, scale, 1.0) / factor
    desc = _describe(level_flat, level_layout, o, l, pos, sigma_oct, jnp.where(ok, angle, 0.0),
                     ok, config)
    return jnp.where(ok[..., None], desc, 0.0)


def compute_descriptors(images: Float[Array, "B H W"], keypoints: Keypoints,
                        config: SiftConfig | None = None) -> Float[Array, "B K D"]:
    """Descriptors of the given keypoints (e.g. OpenCV's), differentiable in ``images``.

    Uses each keypoint's ``xy``, ``scale``, ``angle``, ``octave`` and ``layer`` (the
    Gaussian level sampled) and ``valid``; ``descriptors`` and ``response`` are ignored.

    Args:
        images: ``(B, H, W)`` float32 in [0, 1].
        keypoints: :class:`Keypoints` with ``(B, K)`` fields.
        config: SIFT settings (static).

    Returns:
        ``(B, K, 128)`` float32 unit-norm descriptors; zeros for invalid keypoints or
        keypoints outside the octaves built for this image size.

    Note:
        Forward and reverse mode (``jax.jvp``, ``jax.grad``, under ``jit``) are checked
        against each other and against finite differences. The differentiable path avoids
        ``jnp.minimum``/``jnp.maximum``: their JVP picks the tangent by exact equality with
        the result, which XLA CPU's differently-rounded recomputation in separate fused
        kernels breaks (it used to drop part of the reverse-mode gradient).
    """
    config = config if config is not None else SiftConfig()
    images = _check_images(images)
    k = keypoints.xy.shape[1]
    if not octave_shapes(images.shape[1], images.shape[2], config):
        return jnp.zeros((images.shape[0], k, config.descriptor_size), jnp.float32)
    return _compute_descriptors(images, jnp.asarray(keypoints.xy, jnp.float32),
                                jnp.asarray(keypoints.scale, jnp.float32),
                                jnp.asarray(keypoints.angle, jnp.float32),
                                jnp.asarray(keypoints.octave, jnp.int32),
                                jnp.asarray(keypoints.layer, jnp.int32),
                                jnp.asarray(keypoints.valid, bool), config)
