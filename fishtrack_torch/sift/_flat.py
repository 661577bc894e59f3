"""Flat per-frame buffers over all octaves (twin of ``fishtrack_jax.sift._flat``).

Octave images differ in shape, so the stages after extremum detection index a flat
``(B, T)`` buffer that concatenates every octave's ``(L, H_o, W_o)`` stack; a sample of
octave o, level l, row r, column c sits at ``base[o] + (l·H_o + r)·W_o + c``.
"""

from __future__ import annotations

import numpy as np
import torch

from fishtrack.core.plans import FlatLayout, flat_layout  # one definition for both backends

#: the shared plan, under this module's former name
layout_of = flat_layout

__all__ = ["FlatLayout", "flatten_octaves", "flat_buffer", "layout_of", "octave_table", "gather", "gather_rows"]


def flatten_octaves(stacks: list[torch.Tensor]) -> tuple[torch.Tensor, FlatLayout]:
    """Concatenate ``(B, L, H_o, W_o)`` stacks into ``(B, T)`` and return the layout."""
    b = stacks[0].shape[0]
    sizes = [int(np.prod(s.shape[1:])) for s in stacks]
    base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    layout = FlatLayout(base=base,
                        levels=np.array([s.shape[1] for s in stacks]),
                        heights=np.array([s.shape[2] for s in stacks]),
                        widths=np.array([s.shape[3] for s in stacks]))
    flat = torch.cat([s.reshape(b, -1) for s in stacks], dim=1)
    return flat, layout


def octave_table(layout: FlatLayout, octave: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-element (base, H, W) int64 tensors of the given octave indices."""
    dev = octave.device
    base = torch.as_tensor(layout.base, dtype=torch.int64, device=dev)[octave]
    h = torch.as_tensor(layout.heights, dtype=torch.int64, device=dev)[octave]
    w = torch.as_tensor(layout.widths, dtype=torch.int64, device=dev)[octave]
    return base, h, w


def flat_buffer(b: int, shapes: list[tuple[int, int, int]], like: torch.Tensor,
                leading: tuple[int, ...] = ()) -> tuple[torch.Tensor, list[torch.Tensor],
                                                        FlatLayout]:
    """An uninitialised flat ``(*leading, B, T)`` buffer and its per-octave views.

    Args:
        b: frames.
        shapes: per octave ``(L, H_o, W_o)``.
        like: dtype and device.
        leading: extra leading axes (``(2,)`` for the gx and gy planes).

    Returns:
        ``(flat, views, layout)``: ``views[o]`` is ``(*leading, B, L, H_o, W_o)``, a view of
        ``flat``, so stages can write octaves in place (no ``flatten_octaves`` copy).
    """
    layout = layout_of(shapes)
    sizes = [l * h * w for l, h, w in shapes]
    lead = tuple(leading)
    flat = like.new_empty(lead + (b, int(sum(sizes))))
    views = [flat[..., int(o0):int(o0) + n].view(lead + (b,) + tuple(sh))
             for o0, n, sh in zip(layout.base, sizes, shapes)]
    return flat, views, layout


def gather(flat: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``flat[b, index[b, ...]]`` for every frame b; indices clipped to range (JAX ``clip``)."""
    b, t = flat.shape[:2]
    idx = index.reshape(b, -1).clamp(0, t - 1)
    if flat.ndim == 2:
        return torch.gather(flat, 1, idx).reshape(index.shape)
    rows = torch.arange(b, device=flat.device)[:, None]
    return flat[rows, idx].reshape(index.shape + flat.shape[2:])


def gather_rows(flat: torch.Tensor, frame: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``flat[frame[n], index[n, ...]]`` for a compacted list of N keypoints (any frames)."""
    t = flat.shape[1]
    idx = index.clamp(0, t - 1)
    fr = frame.reshape(frame.shape + (1,) * (idx.ndim - frame.ndim))
    return flat[fr, idx]
