"""Batch reprocessing: many recordings, chunked resumable output, streaming, Dask.

``fishtrack run DIVE_OR_LIST… --out DIR`` (README, "Batch reprocessing"). Modules:

- :mod:`.recordings`: the command's arguments (dive folders, list files) expanded and named;
- :mod:`.runner`: one recording, resumably (stage 1 chunks, then stage 2 once);
- :mod:`.store`: the run folder's checksummed manifest and Parquet chunks;
- :mod:`.reader`: decoding ahead in a background thread, bounded;
- :mod:`.atomic`: write-then-rename and checksums;
- :mod:`.distributed`: the same on a Dask cluster;
- :mod:`.devices`: JAX's CPU device count for stage 1 (one per core by default).
"""

from __future__ import annotations

import pathlib
from typing import Any, Callable

from ..core.config.batch import BatchConfig
from .devices import use_cpu_devices
from .recordings import Recording, expand_recordings
from .runner import RecordingResult, process_recording
from .store import ChunkStore, RunFolderError

__all__ = ["run_batch", "process_recording", "expand_recordings", "Recording",
           "RecordingResult", "ChunkStore", "RunFolderError", "BatchConfig", "use_cpu_devices"]


def run_batch(recordings: list[Recording], out: str | pathlib.Path, kw: dict[str, Any], *,
              video: bool = True, force: bool = False, batch_config: BatchConfig | None = None,
              single: bool = False, workers: int | None = None, scheduler: str | None = None,
              on_event: Callable[..., None] | None = None,
              on_result: Callable[[RecordingResult], None] | None = None
              ) -> list[RecordingResult]:
    """Run every recording into ``out/<name>/`` (``out`` itself when *single*).

    Serial in this process unless *workers* (a Dask ``LocalCluster``) or *scheduler* (a
    running Dask scheduler's address) is given. A recording that fails is a result with
    ``ok=False``; the others still run. Results come in the order given (serial) or of
    completion (Dask).

    Stage 1 gets ``batch_config.cpu_devices`` JAX CPU devices (default for the gabor method
    one per core, shared among local *workers*; sift keeps JAX's one) when this is the
    process's first JAX work
    (:func:`fishtrack.batch.use_cpu_devices`); a *scheduler*'s workers keep their own.
    """
    out = pathlib.Path(out)
    bcfg = batch_config or BatchConfig()
    if scheduler is None and (bcfg.cpu_devices is not None or kw.get("method", "gabor") == "gabor"):
        use_cpu_devices(bcfg.cpu_devices, workers=workers)
    jobs = [(str(r.path), str(out if single else out / r.name), r.name) for r in recordings]
    if workers is not None or scheduler is not None:
        from .distributed import run_on_dask

        if on_event is not None:
            for _, _, name in jobs:
                on_event("start", name=name, total=None)

        def _done(res: RecordingResult) -> None:
            if on_event is not None:
                frames = (res.summary or {}).get("frames")
                if frames is not None:
                    on_event("frames", name=res.name, done=frames, total=frames)
                on_event("done", name=res.name, ok=res.ok, message=res.message)
            if on_result is not None:
                on_result(res)

        return run_on_dask(jobs, kw, video=video, force=force, batch_config=bcfg,
                           workers=workers, scheduler=scheduler, on_result=_done)
    results = []
    for src, dst, name in jobs:
        res = process_recording(src, dst, kw, name=name, video=video, force=force,
                                batch_config=bcfg, on_event=on_event)
        results.append(res)
        if on_result is not None:
            on_result(res)
    return results
