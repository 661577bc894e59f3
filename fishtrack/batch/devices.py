"""How many JAX CPU devices stage 1 gets: one per core by default (issue 14).

XLA:CPU runs a Gabor frame's ops on one thread (ducc's FFTs have no thread pool there), so a
second core is reached only through a second CPU *device*: the JAX backend then splits each
perception batch along its frames with ``jax.shard_map`` (``fishtrack_jax.backend``), every
device running the same one-frame-a-step program on its share, and the per-frame results are
the one-device run's bit for bit (``tests/test_batch_cpu_devices.py``). On the 2-core machine
the 60 s dive's steady perception went from 40 to 58 frames/s under load ≈ 5, at the same CPU
time (docs/batch.md, "Stage 1 over the cores, round 14").

Only the Gabor method takes this default; ``--method sift`` keeps JAX's one device unless
``--cpu-devices`` asks (its tracker gained nothing from two). JAX fixes its CPU device count
when its runtime starts (the first JAX operation of the process): ``fishtrack run`` calls
:func:`use_cpu_devices` before anything runs, and so do
:func:`fishtrack.batch.run_batch` and :func:`fishtrack.track` when they are the process's
first JAX work. A library user whose program ran JAX before should put, right after
``import jax``::

    import fishtrack.batch
    fishtrack.batch.use_cpu_devices()  # one per core; or use_cpu_devices(1) for one

(the same as ``jax.config.update("jax_num_cpu_devices", N)`` or ``JAX_NUM_CPU_DEVICES=N``).
GPUs are not affected: when there are some, they are JAX's default devices and all are used.
"""

from __future__ import annotations

import os

__all__ = ["ENV", "default_cpu_devices", "use_cpu_devices", "stage1_devices"]

#: JAX's own environment variable for its CPU device count; set, it is the user's choice and
#: the default (``None``) leaves it alone. Dask worker processes inherit it.
ENV = "JAX_NUM_CPU_DEVICES"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def default_cpu_devices(workers: int | None = None) -> int:
    """One CPU device per core this process may use, shared among ``workers`` local Dask
    worker processes (each gets ``cores // workers``, at least 1)."""
    return max(1, _cores() // max(1, int(workers or 1)))


def _backends_started() -> bool:
    from jax._src import xla_bridge

    return xla_bridge.backends_are_initialized()


def use_cpu_devices(n: int | None = None, workers: int | None = None) -> int | None:
    """Set JAX's CPU device count for this process (and the workers it starts) before JAX runs.

    Args:
        n: the count (≥ 1); None: ``$JAX_NUM_CPU_DEVICES`` when set, else
            :func:`default_cpu_devices` (``workers``).
        workers: local Dask worker processes that will share the cores (``--workers``).

    Returns:
        The count set, or None when JAX's runtime had already started (then the count it
        started with stays; an explicit ``n`` that differs is an error).

    Raises:
        ValueError: ``n < 1``, or an explicit ``n`` after JAX started with another count.
    """
    if n is not None and int(n) < 1:
        raise ValueError(f"--cpu-devices must be >= 1, got {n}")
    if n is None:
        env = os.environ.get(ENV, "").strip()
        n = int(env) if env.isdigit() and int(env) >= 1 else default_cpu_devices(workers)
        explicit = False
    else:
        explicit = True
    n = int(n)
    import jax

    if _backends_started():
        have = len(jax.local_devices(backend="cpu"))
        if explicit and have != n:
            raise ValueError(f"cannot use {n} CPU devices: JAX already started in this process "
                             f"with {have} (set "
                             f"{ENV}={n} or call fishtrack.batch.use_cpu_devices({n}) "
                             "before the first JAX operation)")
        return None
    os.environ[ENV] = str(n)  # Dask worker processes inherit it
    jax.config.update("jax_num_cpu_devices", n)
    return n


def stage1_devices() -> dict:
    """What stage 1 runs on in this process: the default devices' platform and count (the
    JAX backend splits a batch over all of them). For ``summary.json``'s ``run``."""
    import jax

    devs = jax.local_devices()
    return {"platform": devs[0].platform, "count": len(devs)}
