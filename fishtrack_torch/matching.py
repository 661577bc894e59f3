"""Exact nearest-neighbour descriptor matching with Lowe's ratio test (thesis §3.3).

Torch twin of :mod:`fishtrack_jax.matching`: the same function, parameters and output
fields. All squared distances come from one batched matrix product and the two
smallest per row from ``torch.topk``; exact, fixed-size and batched over frames.
"""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from fishtrack.core.types import Matches  # one definition for both backends

__all__ = ["Matches", "match_descriptors"]

#: Lowe's ratio threshold d1 / d2 (thesis §3.3, DESIGN.md §4: 0.8).
DEFAULT_RATIO = 0.8


def _check(desc: Tensor, valid: Tensor, name: str) -> None:
    if desc.ndim not in (2, 3):
        raise ValueError(f"{name}: descriptors must be (K, D) or (B, K, D), got shape {tuple(desc.shape)}")
    if tuple(valid.shape) != tuple(desc.shape[:-1]):
        raise ValueError(
            f"{name}: valid mask shape {tuple(valid.shape)} does not match descriptors {tuple(desc.shape)}"
        )


def match_descriptors(
    desc_a: Float[Tensor, "*Ba Ka D"],
    valid_a: Bool[Tensor, "*Ba Ka"],
    desc_b: Float[Tensor, "*Bb Kb D"],
    valid_b: Bool[Tensor, "*Bb Kb"],
    ratio: float = DEFAULT_RATIO,
    *,
    mutual: bool = False,
) -> Matches:
    """Match every descriptor of ``a`` to its nearest neighbour in ``b`` (thesis §3.3).

    See :func:`fishtrack_jax.matching.match_descriptors` (same semantics): exhaustive
    Euclidean search, kept when ``d1 < ratio * d2``; fewer than two valid neighbours
    in ``b`` never match.

    Args:
        desc_a: (Ka, D) or (B, Ka, D) float descriptors.
        valid_a: (Ka,) or (B, Ka) bool mask.
        desc_b: (Kb, D) or (B, Kb, D) float descriptors.
        valid_b: (Kb,) or (B, Kb) bool mask.
        ratio: Lowe's ratio threshold in (0, 1].
        mutual: also require that ``a[i]`` is the nearest valid ``a`` of its match.

    Returns:
        :class:`Matches` shaped (Ka,) or (B, Ka), on the descriptors' device.

    Raises:
        ValueError: on ranks other than 2 or 3, mismatched masks or descriptor lengths,
            a capacity Kb < 2, or a Python-number ``ratio`` outside (0, 1].
    """
    if isinstance(ratio, (int, float)) and not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")
    desc_a = torch.as_tensor(desc_a).float()
    desc_b = torch.as_tensor(desc_b, device=desc_a.device).float()
    valid_a = torch.as_tensor(valid_a, device=desc_a.device).bool()
    valid_b = torch.as_tensor(valid_b, device=desc_a.device).bool()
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

    na = (desc_a * desc_a).sum(-1)
    nb = (desc_b * desc_b).sum(-1)
    dot = torch.matmul(desc_a, desc_b.transpose(-1, -2))
    d2 = (na[:, :, None] + nb[:, None, :] - 2.0 * dot).clamp_min(0.0)
    inf = torch.tensor(float("inf"), device=d2.device)
    d2_ab = torch.where(valid_b[:, None, :], d2, inf)
    top, idx = torch.topk(d2_ab, 2, dim=-1, largest=False, sorted=True)
    has_two = torch.isfinite(top[..., 1])
    nn = idx[..., 0].to(torch.int32)
    # The product form loses precision for close pairs; recompute the two chosen
    # distances directly from differences, (B, Ka, 2, D) only.
    nb_b = desc_b.expand(idx.shape[0], -1, -1)
    rows = torch.arange(idx.shape[0], device=idx.device)[:, None, None]
    cand = nb_b[rows, idx]  # (B, Ka, 2, D)
    exact = ((cand - desc_a[:, :, None, :]) ** 2).sum(-1).sqrt()
    d1 = torch.where(torch.isfinite(top[..., 0]), exact[..., 0], inf)
    d2nd = torch.where(has_two, exact[..., 1], inf)
    one = torch.ones_like(d1)
    safe_d2 = torch.where(d2nd > 0, d2nd, one)
    r = torch.where(d2nd > 0, d1 / safe_d2, one)
    r = torch.where(has_two, r, inf)
    valid = valid_a & has_two & (d1 < ratio * d2nd)
    if mutual:
        d2_ba = torch.where(valid_a[:, :, None], d2, inf)
        nn_ba = d2_ba.argmin(dim=1)  # (B, Kb)
        nn_ba = nn_ba.expand(valid.shape[0], -1)
        back = torch.gather(nn_ba, 1, nn.clamp_min(0).long())
        valid = valid & (back == torch.arange(desc_a.shape[1], device=back.device)[None, :])
    out = Matches(
        index=torch.where(valid, nn, torch.full_like(nn, -1)),
        distance=torch.where(valid_a & torch.isfinite(d1), d1, inf),
        ratio=r,
        valid=valid,
    )
    if not batched:
        out = Matches(*(f[0] for f in out))
    return out
