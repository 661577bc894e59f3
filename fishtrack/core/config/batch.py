"""Settings of ``fishtrack run`` over many recordings: chunked output, streaming, progress.

None of these change a tracked number (a chunk boundary always falls on a batch boundary,
so the batches, and hence every result, are the same whatever the chunk size); they decide
how often work is saved, how much decoded video waits in memory, and how often progress is
reported.
"""

from __future__ import annotations

import dataclasses

__all__ = ["BatchConfig"]


@dataclasses.dataclass(frozen=True)
class BatchConfig:
    """Chunking, streaming and progress settings of the batch runner (fishtrack.batch)."""

    #: Frames of stage-1 output per Parquet chunk: 1920 = 64 s at 30 Hz, a multiple of every
    #: power-of-two batch size up to 128, so a killed run loses at most about a minute of
    #: perception; rounded up to a multiple of the batch size when it is not one.
    chunk_frames: int = 1920
    #: Decoded frame batches that may wait for the perception stage: two keep the decoder a
    #: batch ahead (decode overlaps compute) while memory stays bounded by three batches
    #: (two queued, one in compute) whatever the recording's length.
    prefetch_batches: int = 2
    #: Seconds between two progress reports of one recording (bars and JSON lines): often
    #: enough to look live, rare enough that a 100-hour season does not flood a log.
    progress_interval_s: float = 0.5
    #: Exit status cap: a shell reads statuses above 125 as "killed by a signal" or
    #: "command not found", so the count of failed recordings stops there.
    max_exit_status: int = 125

    def __post_init__(self) -> None:
        if self.chunk_frames < 1:
            raise ValueError(f"chunk_frames must be >= 1, got {self.chunk_frames}")
        if self.prefetch_batches < 1:
            raise ValueError(f"prefetch_batches must be >= 1, got {self.prefetch_batches}")
