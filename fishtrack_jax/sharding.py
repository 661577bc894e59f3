"""Split a batch of frames across devices (data parallelism over the frame axis).

Batch reprocessing is embarrassingly parallel over frames. On one GPU a batch is vectorised;
on a CPU, XLA runs one frame's ops mostly one after another on one thread, so a second core
helps only when the frames are split between two CPU *devices*, each running its share:

    import jax
    jax.config.update("jax_num_cpu_devices", 2)  # before JAX first runs anything
    from fishtrack_jax.sharding import shard_frames
    kp = detect_and_compute(shard_frames(frames), config)  # each device gets B / 2 frames

Functions that accept sharded frames (:func:`fishtrack_jax.sift.detect_and_compute`) follow
the data: a batch sharded along its first axis is processed with ``jax.shard_map`` over that
mesh, and the results come back sharded the same way. Per-frame results are identical to an
unsharded run. On this project's 2-core machine two CPU devices took a batch of 16 SIFT
frames from 66 to 55 ms per frame at 640×480 and from 22 to 15 ms at 320×240
(``benchmarks/bench_sift.py``, ``jax_b16`` vs ``jax_b16_split``).

The torch backend has no counterpart: torch already spreads its ops over
``torch.get_num_threads()`` cores.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["FRAME_AXIS", "shard_frames", "frame_mesh"]

FRAME_AXIS = "frames"


def shard_frames(frames, devices: Sequence[jax.Device] | None = None) -> jax.Array:
    """Put a ``(B, …)`` batch on a 1-D mesh of ``devices``, split along the first axis.

    Args:
        frames: array-like with a leading frame axis.
        devices: default every local device of the default backend (on a CPU, as many as
            ``jax_num_cpu_devices``).

    Returns:
        A ``jax.Array`` sharded ``PartitionSpec("frames")`` over the devices.

    Raises:
        ValueError: no frame axis, or B not a multiple of the number of devices.
    """
    devices = list(devices) if devices is not None else jax.local_devices()
    shape = np.shape(frames)
    if len(shape) < 1:
        raise ValueError(f"shard_frames needs a leading frame axis, got shape {shape}")
    if not devices:
        raise ValueError("shard_frames needs at least one device")
    if shape[0] % len(devices):
        raise ValueError(f"a batch of {shape[0]} frames does not split evenly over "
                         f"{len(devices)} devices: pad or trim it to a multiple of "
                         f"{len(devices)}")
    mesh = Mesh(np.asarray(devices), (FRAME_AXIS,))
    return jax.device_put(frames, NamedSharding(mesh, PartitionSpec(FRAME_AXIS)))


def frame_mesh(x) -> tuple[Mesh, object] | None:
    """``(mesh, axis)`` when ``x`` is split along its first axis over several devices.

    Returns None for unsharded or fully replicated arrays (they run as one program).

    Raises:
        ValueError: ``x`` is sharded along another axis than the first.
    """
    sharding = getattr(x, "sharding", None)
    if not isinstance(sharding, NamedSharding) or len(sharding.device_set) < 2:
        return None
    spec = tuple(sharding.spec) + (None,) * (x.ndim - len(sharding.spec))
    if any(s is not None for s in spec[1:]):
        raise ValueError(f"frames must be split along the frame axis only, got sharding "
                         f"spec {sharding.spec} for shape {x.shape}")
    if spec[0] is None:
        return None
    return sharding.mesh, spec[0]
