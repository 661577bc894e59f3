"""What a run measures: its settings, and the recorder cases report their timings to."""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable

from .timing import time_call


@dataclasses.dataclass(frozen=True)
class Settings:
    """What to run: benchmark names, device ("cpu" | "gpu" | "all"), frame sizes (W, H),
    batch sizes, quick mode (tiny inputs, one repeat: seconds in all) and timed repeats."""

    names: tuple[str, ...]
    device: str = "cpu"
    sizes: tuple[tuple[int, int], ...] = ((320, 240), (640, 480))
    batches: tuple[int, ...] = (1, 16)
    quick: bool = False
    repeats: int = 3

    def __post_init__(self) -> None:
        if self.device not in ("cpu", "gpu", "all"):
            raise ValueError(f"device must be 'cpu', 'gpu' or 'all', got {self.device!r}")
        if not self.sizes or any(len(s) != 2 or min(s) < 16 for s in self.sizes):
            raise ValueError(f"sizes must be (W, H) pairs of at least 16 px, got {self.sizes}")
        if not self.batches or min(self.batches) < 1:
            raise ValueError(f"batches must be positive, got {self.batches}")
        if self.repeats < 1:
            raise ValueError(f"repeats must be at least 1, got {self.repeats}")

    @classmethod
    def quick_settings(cls, names: tuple[str, ...], device: str = "cpu") -> "Settings":
        """Tiny inputs, batch 1 and one repeat: every benchmark and peer once — a smoke test
        (what CI runs), not figures to compare.

        The command line also compiles at XLA's back-end level 0 under --quick, and the cases
        run ``features``, ``sift`` and ``tracker`` on one backend (``cases.QUICK_ONE_BACKEND``). With an
        empty compile cache its CPU time is mostly XLA compiles (docs/batch.md "fishtrack
        bench --quick" has the figures); a smaller frame than 128×96 hardly shortens them (the
        SIFT program compiles in ≈ 5 CPU-s at 64×48 and at 128×96) and makes the SIFT check
        meaningless (64×48: 41× the peer's keypoints)."""
        return cls(names=names, device=device, sizes=((128, 96),), batches=(1,), quick=True, repeats=1)


class Recorder:
    """Collects the measurements and skips of one run."""

    def __init__(self, settings: Settings, progress: Callable[[str], None] | None = None):
        self.settings = settings
        self.measurements: list[dict[str, Any]] = []
        self.skipped: list[dict[str, str]] = []
        self._progress = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))

    def measure(self, benchmark: str, impl: str, role: str, device: str, size: tuple[int, int],
                batch: int, fn: Callable[[], Any], *, items: int, unit: str,
                check: Callable[[Any], dict[str, Any]] | None = None, note: str | None = None,
                repeats: int | None = None) -> dict[str, Any]:
        """Time ``fn`` (which processes ``items`` units) and record it; ``check`` maps the
        first call's output to correctness figures stored beside the timing. The first call
        is timed alone, so a jit compile shows there and not in the median."""
        t, first_out = time_call(fn, repeats=repeats or self.settings.repeats,
                                 min_seconds=0.0 if self.settings.quick else 0.5)
        row: dict[str, Any] = {
            "benchmark": benchmark, "impl": impl, "role": role, "device": device,
            "size": [int(size[0]), int(size[1])], "batch": int(batch), "unit": unit,
            "throughput": items / t.median_s, "first_call_s": t.first_s, "median_s": t.median_s,
            "min_s": t.min_s, "repeats": t.repeats,
        }
        if check is not None:
            row["check"] = check(first_out)
        if note:
            row["note"] = note
        self.measurements.append(row)
        self._progress(f"  {benchmark:10s} {impl:16s} {device:4s} {size[0]}x{size[1]} b{batch:<3d} "
                       f"{row['throughput']:10.1f} {unit}  (first call {t.first_s:.2f} s)")
        return row

    def skip(self, benchmark: str, impl: str, reason: str) -> None:
        self.skipped.append({"benchmark": benchmark, "impl": impl, "reason": reason})
        self._progress(f"  {benchmark:10s} {impl:16s} skipped: {reason}")
