"""Many recordings on a Dask cluster: one task per recording or per chunk, in the shared folder.

``--workers N`` starts a ``distributed.LocalCluster`` of N single-threaded worker processes
on this machine; ``--scheduler tcp://HOST:PORT`` connects to a running scheduler whose
workers see the same output folder (a shared file system). Each task is
:func:`fishtrack.batch.runner.process_recording`, which writes only write-then-rename files
and resumes from the chunks already in its folder — so a task that Dask re-runs after its
worker died (Dask reschedules the tasks of a lost worker) continues the dead worker's chunks
and gives the same files.

A Gabor recording longer than one chunk runs its stage 1 as one task per chunk
(:func:`fishtrack.batch.runner.compute_chunk`: the path is per-frame), each writing its chunk
to ``stage1-parts/`` (write-then-rename, a sidecar with the settings fingerprint and the
checksum); the recording's task waits for them, adopts the parts into its store and runs
stage 2 once. A chunk task that dies or fails only leaves its chunk for the recording's task
to compute. The SIFT tracker carries state from frame to frame: its recordings stay one task.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

from .runner import (RecordingResult, chunks_by_task, compute_chunk, prepare_recording,
                     process_recording)
from .store import ChunkStore

__all__ = ["run_on_dask"]


def _task(source: str, out: str, kw: dict[str, Any], name: str, video: bool, force: bool,
          batch_config, chunk_rows: list | None = None) -> RecordingResult:
    # chunk_rows: the chunk tasks' results; Dask starts this task once they are all done
    return process_recording(source, out, kw, name=name, video=video, force=force,
                             batch_config=batch_config)


def _chunk_jobs(src: str, out: str, kw: dict[str, Any], force: bool,
                batch_config) -> tuple[str, dict, list[int]] | None:
    """(dive folder, settings, chunks to compute) when the recording's stage 1 can run as one
    task per chunk, else None (one task for the recording; also when it cannot even be
    opened: that task reports why)."""
    try:
        prep = prepare_recording(src, out, kw, batch_config)
        if not chunks_by_task(prep, kw):
            return None
        # the store's checks now, before any task: other settings are refused (or, with
        # force, replaced) here, and the chunks already finished are not given out again
        store = ChunkStore(out, prep.settings, force=force)
        if store.manifest["stage1"].get("complete"):
            return None
        done = store.done_chunks()
        todo = [i for i in range(prep.n_chunks) if i not in done]
        return str(prep.dive_folder), prep.settings, todo
    except Exception:  # noqa: BLE001 - the recording's own task says what is wrong
        return None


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
            chunk_futures = []
            plan = _chunk_jobs(src, out, kw, force, batch_config)
            if plan is not None:  # stage 1 spread over the cluster, one task per chunk
                folder, settings, todo = plan
                chunk_futures = [client.submit(compute_chunk, folder, out, kw, settings, i,
                                               batch_config, key=f"fishtrack-chunk-{name}-{i}",
                                               pure=False) for i in todo]
            fut = client.submit(_task, src, out, kw, name, video, force, batch_config,
                                chunk_futures, key=f"fishtrack-run-{name}", pure=False)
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

