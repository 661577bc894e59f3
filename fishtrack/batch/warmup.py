"""Stage 2's imports done while stage 1 runs (``BatchConfig.warm_up_stage2``, off by default:
on the 2-core machine it moved the cost into stage 1 rather than removing it; docs/batch.md,
round 15).

Stage 2 and the plots import modules nothing before them needs — the estimation package
(equinox, lineax, optimistix), the sonar chain's foreground and labelling (scipy.ndimage),
pyarrow's dataset reader, matplotlib — ≈ 1.2 CPU-s under load, paid on the critical path
after the last frame. Stage 1 spends its time in XLA and in the decoder, which release the
GIL, so importing them in a background thread meanwhile costs it little. The runner starts
the thread once stage 1's first frames are done (its own imports behind it, so the two
threads do not import the same modules at once), and joins it
before stage 2 starts, so nothing is imported concurrently with stage 2's own work;
a module that fails to import here is left alone (stage 2 imports it itself and reports the
error where it always did). Imports only: no number, no output changes.
"""

from __future__ import annotations

import importlib
import threading

__all__ = ["STAGE2_MODULES", "Warmup"]

#: What stage 2 and the plots import lazily (``fishtrack run``, round 15), in import order.
STAGE2_MODULES = ("fishtrack_jax.estimation", "fishtrack.fusion", "fishtrack.monocular",
                  "fishtrack_jax.sonar", "fishtrack.sonar.foreground", "fishtrack.sonar.contacts",
                  "pyarrow.dataset", "pyarrow.parquet", "fishtrack.figures")


class Warmup:
    """Import *modules* in a daemon thread; :meth:`join` waits for it.

    Attributes:
        imported: the modules imported by the thread (already imported ones included);
        failed: ``{module: "ExceptionType: message"}`` for those that did not import.
    """

    def __init__(self, modules: tuple[str, ...] = STAGE2_MODULES, *, start: bool = True):
        self.modules = tuple(modules)
        self.imported: list[str] = []
        self.failed: dict[str, str] = {}
        self._thread = threading.Thread(target=self._run, name="fishtrack-stage2-warmup",
                                        daemon=True)
        self.started = False
        if start:
            self.start()

    def start(self) -> None:
        """Start the imports (once)."""
        if not self.started:
            self.started = True
            self._thread.start()

    def _run(self) -> None:
        for name in self.modules:
            try:
                importlib.import_module(name)
                self.imported.append(name)
            except BaseException as exc:  # noqa: BLE001 - stage 2 imports it and reports
                self.failed[name] = f"{type(exc).__name__}: {exc}"

    def join(self) -> None:
        """Wait for the imports (only those started: a Warmup not started returns at once)."""
        if self.started:
            self._thread.join()
