"""Flat per-frame buffers over all octaves, so that one gather serves keypoints of any octave.

Octave images differ in shape, so the stages after extremum detection index a flat
``(B, T)`` buffer that concatenates every octave's ``(L, H_o, W_o)`` stack; a sample of
octave o, level l, row r, column c sits at ``base[o] + (l·H_o + r)·W_o + c``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int

from fishtrack.core.plans import FlatLayout  # one definition for both backends


def flatten_octaves(stacks: list[Float[Array, "B L Ho Wo"]]) -> tuple[Float[Array, "B T"], FlatLayout]:
    """Concatenate ``(B, L, H_o, W_o)`` stacks into ``(B, T)`` and return the layout."""
    b = stacks[0].shape[0]
    sizes = [int(np.prod(s.shape[1:])) for s in stacks]
    base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    layout = FlatLayout(base=base,
                        levels=np.array([s.shape[1] for s in stacks]),
                        heights=np.array([s.shape[2] for s in stacks]),
                        widths=np.array([s.shape[3] for s in stacks]))
    flat = jnp.concatenate([s.reshape(b, -1) for s in stacks], axis=1)
    return flat, layout


def octave_table(layout: FlatLayout, octave: Int[Array, "..."]):
    """Per-element (base, H, W) of the given octave indices (traced), int32 arrays."""
    base = jnp.asarray(layout.base, jnp.int32)[octave]
    h = jnp.asarray(layout.heights, jnp.int32)[octave]
    w = jnp.asarray(layout.widths, jnp.int32)[octave]
    return base, h, w


def gather(flat: Float[Array, "B T ..."], index: Int[Array, "B ..."]) -> Array:
    """``flat[b, index[b, ...]]`` for every frame b (indices must be in range)."""
    b = flat.shape[0]
    idx = index.reshape(b, -1)
    out = jnp.take_along_axis(flat, idx.reshape(idx.shape + (1,) * (flat.ndim - 2)), axis=1,
                              mode="clip") if flat.ndim > 2 else jnp.take_along_axis(
                                  flat, idx, axis=1, mode="clip")
    return out.reshape(index.shape + flat.shape[2:])


def gather_windows(flat: Float[Array, "B T"], starts: Int[Array, "B ..."],
                   length: int) -> Float[Array, "B ... L"]:
    """``flat[b, s : s + length]`` for every start s of frame b: contiguous windows.

    One gather with a ``length``-sample window per start, instead of ``length`` scalar
    gathers: a row of an image patch is one window. Starts are clamped so that the window
    fits the buffer (XLA's rule), which shifts a window's data: callers keep a margin of
    zeros around the levels they read (see ``_detect._flatten_levels``) so that every
    window they use is in range, and mask the samples outside the level.
    """
    b = flat.shape[0]
    dn = lax.GatherDimensionNumbers(offset_dims=(2,), collapsed_slice_dims=(),
                                    start_index_map=(1,), operand_batching_dims=(0,),
                                    start_indices_batching_dims=(0,))
    out = lax.gather(flat, starts.reshape(b, -1, 1), dn, slice_sizes=(1, length),
                     mode="clip")
    return out.reshape(starts.shape + (length,))
