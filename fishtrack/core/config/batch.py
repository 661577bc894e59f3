"""Settings of ``fishtrack run`` over many recordings: chunked output, streaming, progress.

None of these change a tracked number (a chunk boundary always falls on a batch boundary,
so the batches, and hence every result, are the same whatever the chunk size); they decide
how often work is saved, how much decoded video waits in memory, and how often progress is
reported.
"""

from __future__ import annotations

import dataclasses

__all__ = ["BatchConfig", "StreamPaddingConfig", "PlotConfig"]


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
    #: Rows of the EKF's measurement stream per stored forward-pass chunk (stage 2 on disk,
    #: ``fishtrack_jax.estimation.chunked``): 4096 rows ≈ 2.2 min of 30 Hz video with its
    #: sonar contacts, ≈ 2.9 MB of states and covariances a chunk — long enough that the
    #: per-chunk dispatch and fsync cost little, short enough that a long dive's forward pass
    #: never sits in memory and a killed stage 2 loses at most one chunk.
    stage2_chunk_rows: int = 4096
    #: glibc malloc's mmap (and trim) threshold for the run's process, bytes; 0 leaves malloc
    #: alone. Fixed, so that it stops moving with what was last freed; at 32 MiB (glibc's
    #: largest) XLA's per-call buffers (1–5 MiB at 320×240) are reused from the arenas instead
    #: of being mmapped, page-faulted and unmapped on every call: at 128 KiB (glibc's
    #: starting value, rounds 10–17) that cost ≈ 1,350 page faults and 2.3–2.6 CPU-ms of
    #: kernel time a 320×240 frame, ≈ 40 % of the feature program's CPU (docs/batch.md,
    #: round 18). The frame batches, whose cross-thread churn in the arenas once raised the
    #: peak RSS in steps (+11 % after stage 1 from a 1- to a 10-minute dive at 160×120), get
    #: a mapping of their own (``fishtrack.dive._stack_mapped``) whatever this is: peak RSS
    #: 851 MiB for both a 1- and a 10-minute 320×240 dive (``tests/test_batch_memory.py``).
    malloc_mmap_threshold_bytes: int = 32 * 1024 * 1024
    #: Run the sonar stage (capture → contacts) in a thread of its own from the start of
    #: stage 1, collected in stage 2: its compile and host labelling overlap the video's
    #: decoding and the feature path (the same contacts and problem lines as in stage 2).
    #: Off: it saves no CPU (0.4–1.7 CPU-s of sonar per recording either way) and on the two
    #: loaded cores no wall time could be shown (docs/batch.md, round 13; round 12 likewise).
    sonar_in_background: bool = False
    #: Import what stage 2 and the plots import (the estimation package with its solvers,
    #: the sonar's foreground and labelling, matplotlib, pyarrow's dataset reader: ≈ 1.2
    #: CPU-s under load, ≈ 0.5–1 s of a short run's wall time) in a background thread while
    #: stage 1 runs, joined before stage 2 starts (``fishtrack.batch.warmup``). Imports
    #: only: no number changes. Off: on the 2-core machine it moved the cost rather than
    #: removed it — stage 2 + plots 0.5–1.3 s faster, stage 1 0.4–0.6 s slower on a 10 s dive,
    #: and on a 60 s dive 3 of 4 interleaved pairs slower end to end (docs/batch.md, round 15).
    warm_up_stage2: bool = False
    #: JAX CPU devices for stage 1 (``fishtrack run --cpu-devices``): None = for the gabor
    #: method one per core the process may use (shared among ``--workers`` local Dask
    #: workers), unless ``$JAX_NUM_CPU_DEVICES`` says otherwise; for sift JAX's one (its
    #: tracker gained nothing from two: 10 s dive, same outputs, 24.1 → 27.5 CPU-s). Each perception batch is split over them along
    #: its frames; the outputs are the one-device run's bit for bit, so this is not part of a
    #: run's settings fingerprint (``fishtrack.batch.devices``). Takes effect only when set
    #: before the process's first JAX operation; ignored where GPUs are JAX's devices.
    cpu_devices: int | None = None

    def __post_init__(self) -> None:
        if self.cpu_devices is not None and self.cpu_devices < 1:
            raise ValueError(f"cpu_devices must be >= 1 (or None: one per core), got {self.cpu_devices}")
        if self.chunk_frames < 1:
            raise ValueError(f"chunk_frames must be >= 1, got {self.chunk_frames}")
        if self.stage2_chunk_rows < 1:
            raise ValueError(f"stage2_chunk_rows must be >= 1, got {self.stage2_chunk_rows}")
        # glibc's mallopt refuses a mmap threshold above HEAP_MAX_SIZE / 2 (32 MiB on 64-bit),
        # and silently: so a value it would refuse is an error here, not a setting ignored
        if not 0 <= self.malloc_mmap_threshold_bytes <= 32 * 1024 * 1024:
            raise ValueError("malloc_mmap_threshold_bytes must be 0 (leave malloc alone) or at most "
                             f"33554432 (32 MiB, glibc's limit), got {self.malloc_mmap_threshold_bytes}")
        if self.prefetch_batches < 1:
            raise ValueError(f"prefetch_batches must be >= 1, got {self.prefetch_batches}")


@dataclasses.dataclass(frozen=True)
class StreamPaddingConfig:
    """Fixed lengths the stage-2 measurement stream is padded to (``fishtrack.fusion.fuse``).

    ``jax.jit`` compiles the EKF, the RTS smoother and their read-outs once per stream length
    and frame count (15–20 s on the 2-core CPU, longer than filtering a 10-minute dive), and
    the persistent cache keys on the shapes too: padding to a few lengths (trailing no-op rows,
    ``fishtrack_jax.estimation.pad_stream``) lets the second recording and the second run
    compile nothing. The outputs are those of the unpadded stream, bit for bit.
    """

    #: The shortest padded length, rows (and frames): 2048 covers a minute at 30 Hz with its
    #: sonar contacts; below it a dive pays at most 2048 no-op rows (a few milliseconds).
    min_rows: int = 2048
    #: Padded lengths per doubling above ``min_rows`` (min_rows · 2^(j / steps), rounded up to
    #: a multiple of 64): 4 wastes at most 19 % of the filter's time on padding while a season
    #: of recordings from 1 minute to 10 hours needs at most 4 · log2(600) ≈ 37 programs.
    steps_per_octave: int = 4

    def __post_init__(self) -> None:
        if self.min_rows < 1:
            raise ValueError(f"min_rows must be >= 1, got {self.min_rows}")
        if self.steps_per_octave < 1:
            raise ValueError(f"steps_per_octave must be >= 1, got {self.steps_per_octave}")

    def bucket(self, n: int) -> int:
        """The padded length for *n* rows: the smallest ``min_rows · 2^(j / steps)`` (rounded
        up to a multiple of 64) that holds them."""
        n = int(n)
        j = 0
        while True:
            size = self.min_rows * 2.0 ** (j / self.steps_per_octave)
            size = int(-(-int(-(-size // 1)) // 64) * 64) if j else self.min_rows
            if size >= n:
                return size
            j += 1


@dataclasses.dataclass(frozen=True)
class PlotConfig:
    """How the summary figures (``track.png``, ``innovations.png``) are drawn; no number of
    the track depends on these."""

    #: Most points drawn per panel's series: a long recording's series is reduced to the
    #: minimum and maximum of each of max_points / 2 equal runs of frames (so spikes and
    #: drop-outs stay visible). 3000 is ~7 points per pixel of a 400-px panel; with it (and
    #: png_compress_level) both figures of a 9,000-frame track took 6.6 s instead of 10.4 s
    #: (2-core machine under load ~13), and a longer recording costs no more.
    max_points: int = 3000
    #: zlib level of the PNGs: 1 (fastest) instead of matplotlib's 6; the files are somewhat
    #: larger (figures of lines and flat colours compress well either way).
    png_compress_level: int = 1

    def __post_init__(self) -> None:
        if self.max_points < 16:
            raise ValueError(f"PlotConfig.max_points must be >= 16, got {self.max_points}")
        if not 0 <= self.png_compress_level <= 9:
            raise ValueError("PlotConfig.png_compress_level must be in 0..9, got "
                             f"{self.png_compress_level}")
