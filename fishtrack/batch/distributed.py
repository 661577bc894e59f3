"""Many recordings on a Dask cluster: one task per recording, results in the shared folder.

``--workers N`` starts a ``distributed.LocalCluster`` of N single-threaded worker processes
on this machine; ``--scheduler tcp://HOST:PORT`` connects to a running scheduler whose
workers see the same output folder (a shared file system). Each task is
:func:`fishtrack.batch.runner.process_recording`, which writes only write-then-rename files
and resumes from the chunks already in its folder — so a task that Dask re-runs after its
worker died (Dask reschedules the tasks of a lost worker) continues the dead worker's chunks
and gives the same files.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

from .runner import RecordingResult, process_recording

__all__ = ["run_on_dask"]


def _task(source: str, out: str, kw: dict[str, Any], name: str, video: bool, force: bool,
          batch_config) -> RecordingResult:
    return process_recording(source, out, kw, name=name, video=video, force=force,
                             batch_config=batch_config)


def run_on_dask(jobs: Iterable[tuple[str, str, str]], kw: dict[str, Any], *, video: bool,
                force: bool, batch_config, workers: int | None = None,
                scheduler: str | None = None,
                on_result: Callable[[RecordingResult], None] | None = None
                ) -> list[RecordingResult]:
    """Run ``(source, out, name)`` jobs as Dask tasks; results in completion order.

    Raises:
        ImportError: dask.distributed is not installed (``pip install 'fishtrack[dask]'``).
        ValueError: neither or both of *workers* and *scheduler*.
    """
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - the dask extra is installed in CI
        raise ImportError("--workers/--scheduler need dask.distributed: pip install "
                          "'fishtrack[dask]'") from exc
    if (workers is None) == (scheduler is None):
        raise ValueError("give exactly one of workers= (a LocalCluster) or scheduler=")
    cluster = None
    if workers is not None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        # one thread per worker: the perception stage uses every core XLA gives it, and
        # two recordings in one process would share (and fight over) one JAX runtime
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    results: list[RecordingResult] = []
    jobs = list(jobs)
    try:
        job_of = {}
        futures = []
        for src, out, name in jobs:
            fut = client.submit(_task, src, out, kw, name, video, force, batch_config,
                                key=f"fishtrack-run-{name}", pure=False)
            job_of[fut.key] = (src, out, name)
            futures.append(fut)
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. the task's workers kept dying
                src, out, name = job_of[fut.key]
                why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                res = RecordingResult(name=name, source=src, ok=False, out=out,
                                      message=f"{name}: the task failed on the cluster: {why}")
            results.append(res)
            if on_result is not None:
                on_result(res)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results

