"""Exact nearest-neighbour descriptor matching with Lowe's ratio test (thesis §3.3).

The thesis finds each keypoint's nearest neighbour with a Best-Bin-First k-d tree
(:mod:`fishtrack.kdtree`, the reference algorithm). On an accelerator the exhaustive
search is faster than any tree: all squared distances come out of one batched matrix
product, ``|a|^2 + |b|^2 - 2 a.b``, and the two smallest per row from two arg-min passes.
The result is exact (up to float32 rounding of the distances), fixed-size and
batched over frames.

The twin is :func:`fishtrack_torch.matching.match_descriptors`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from fishtrack.core.types import Matches  # one definition for both backends

__all__ = ["Matches", "match_descriptors"]

#: Lowe's ratio threshold d1 / d2 (thesis §3.3, DESIGN.md §4: 0.8).
DEFAULT_RATIO = 0.8


def _check(desc: Array, valid: Array, name: str) -> None:
    if desc.ndim not in (2, 3):
        raise ValueError(f"{name}: descriptors must be (K, D) or (B, K, D), got shape {desc.shape}")
    if valid.shape != desc.shape[:-1]:
        raise ValueError(f"{name}: valid mask shape {valid.shape} does not match descriptors {desc.shape}")


def match_descriptors(
    desc_a: Float[Array, "*Ba Ka D"],
    valid_a: Bool[Array, "*Ba Ka"],
    desc_b: Float[Array, "*Bb Kb D"],
    valid_b: Bool[Array, "*Bb Kb"],
    ratio: float | Float[Array, ""] = DEFAULT_RATIO,
    *,
    mutual: bool = False,
) -> Matches:
    """Match every descriptor of ``a`` to its nearest neighbour in ``b`` (thesis §3.3).

    Exhaustive Euclidean search via a batched matrix product, then Lowe's ratio test:
    a match is kept when ``d1 < ratio * d2`` (strict, as in OpenCV samples' use of
    ``knnMatch(k=2)``). A descriptor with fewer than two valid neighbours in ``b`` has
    no ratio and is never valid. Either side may carry a leading frame axis; a single
    ``a`` (e.g. the fish model) is broadcast against a batch of frames ``b``.

    Args:
        desc_a: (Ka, D) or (B, Ka, D) float descriptors (e.g. SIFT, D = 128, unit norm).
        valid_a: (Ka,) or (B, Ka) bool mask of real entries in ``desc_a``.
        desc_b: (Kb, D) or (B, Kb, D) float descriptors.
        valid_b: (Kb,) or (B, Kb) bool mask of real entries in ``desc_b``.
        ratio: Lowe's ratio threshold in (0, 1]; may be a traced scalar.
        mutual: also require that ``a[i]`` is the nearest valid ``a`` of its match ``b[j]``.

    Returns:
        :class:`Matches` shaped (Ka,) or (B, Ka).

    Raises:
        ValueError: on ranks other than 2 or 3, mismatched masks or descriptor lengths,
            a capacity Kb < 2, or a Python-number ``ratio`` outside (0, 1].

    Example:
        >>> a = jnp.eye(4, 8); b = jnp.eye(6, 8)
        >>> m = match_descriptors(a, jnp.ones(4, bool), b, jnp.ones(6, bool))
        >>> m.index.shape, m.index.tolist()
        ((4,), [0, 1, 2, 3])
    """
    if isinstance(ratio, (int, float)) and not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")
    desc_a = jnp.asarray(desc_a, jnp.float32)
    desc_b = jnp.asarray(desc_b, jnp.float32)
    valid_a = jnp.asarray(valid_a, bool)
    valid_b = jnp.asarray(valid_b, bool)
    _check(desc_a, valid_a, "desc_a")
    _check(desc_b, valid_b, "desc_b")
    if desc_a.shape[-1] != desc_b.shape[-1]:
        raise ValueError(f"descriptor lengths differ: {desc_a.shape[-1]} vs {desc_b.shape[-1]}")
    batched = desc_a.ndim == 3 or desc_b.ndim == 3
    if desc_a.ndim == 2:
        desc_a, valid_a = desc_a[None], valid_a[None]
    if desc_b.ndim == 2:
        desc_b, valid_b = desc_b[None], valid_b[None]
    if desc_b.shape[1] < 2:
        raise ValueError(f"desc_b needs a capacity of at least 2 for the ratio test, got {desc_b.shape[1]}")
    out = _match(desc_a, valid_a, desc_b, valid_b, jnp.asarray(ratio, jnp.float32), mutual)
    if not batched:
        out = Matches(*(f[0] for f in out))
    return out


@functools.partial(jax.jit, static_argnames=("mutual",))
def _match(desc_a, valid_a, desc_b, valid_b, ratio, mutual):
    """Batched core: (Ba, Ka, D) x (Bb, Kb, D) with Ba, Bb in {1, B}."""
    # Squared distances from one matrix product; clamp the float32 cancellation at 0.
    na = jnp.sum(desc_a * desc_a, axis=-1)
    nb = jnp.sum(desc_b * desc_b, axis=-1)
    dot = jnp.matmul(desc_a, jnp.swapaxes(desc_b, -1, -2))
    d2 = jnp.maximum(na[:, :, None] + nb[:, None, :] - 2.0 * dot, 0.0)
    d2_ab = jnp.where(valid_b[:, None, :], d2, jnp.inf)
    # Two nearest by two arg-min passes: XLA on CPU lowers lax.top_k here to a full sort
    # of every row (50x slower); two reductions fuse with the distance computation.
    kb = d2_ab.shape[-1]
    i1 = jnp.argmin(d2_ab, axis=-1).astype(jnp.int32)
    first = jnp.arange(kb, dtype=jnp.int32)[None, None, :] == i1[..., None]
    d2_rest = jnp.where(first, jnp.inf, d2_ab)
    i2 = jnp.argmin(d2_rest, axis=-1).astype(jnp.int32)
    top1 = jnp.min(d2_ab, axis=-1)
    top2 = jnp.min(d2_rest, axis=-1)
    idx = jnp.stack([i1, i2], axis=-1)
    has_two = jnp.isfinite(top2)
    nn = i1
    # The product form loses precision for close pairs (cancellation); recompute the two
    # chosen distances directly from differences, which costs only (B, Ka, 2, D).
    nb_b = jnp.broadcast_to(desc_b, (idx.shape[0],) + desc_b.shape[1:])
    cand = jnp.take_along_axis(nb_b[:, None, :, :], idx[..., None], axis=2)  # (B, Ka, 2, D)
    exact = jnp.sqrt(jnp.sum((cand - desc_a[:, :, None, :]) ** 2, axis=-1))
    d1 = jnp.where(jnp.isfinite(top1), exact[..., 0], jnp.inf)
    d2nd = jnp.where(has_two, exact[..., 1], jnp.inf)
    # Double where: 0/0 (two neighbours at distance 0) is an ambiguous match, ratio 1.
    safe_d2 = jnp.where(d2nd > 0, d2nd, 1.0)
    r = jnp.where(d2nd > 0, d1 / safe_d2, 1.0)
    r = jnp.where(has_two, r, jnp.inf)
    valid = valid_a & has_two & (d1 < ratio * d2nd)
    if mutual:
        d2_ba = jnp.where(valid_a[:, :, None], d2, jnp.inf)
        nn_ba = jnp.argmin(d2_ba, axis=1).astype(jnp.int32)  # (B, Kb): nearest a of each b
        back = jnp.take_along_axis(nn_ba, jnp.clip(nn, 0, None), axis=1)
        valid = valid & (back == jnp.arange(desc_a.shape[1], dtype=jnp.int32)[None, :])
    return Matches(
        index=jnp.where(valid, nn, -1),
        distance=jnp.where(valid_a & jnp.isfinite(d1), d1, jnp.inf),
        ratio=r,
        valid=valid,
    )
