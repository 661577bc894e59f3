"""Progress reporting for long work: frames done, frames per second, ETA (on stderr).

:func:`progress` is one tqdm bar. :class:`RunProgress` is what ``fishtrack run`` shows over
many recordings: a bar per recording and one over all (frames, frames/s, ETA) on stderr, or,
with ``--json-progress``, one JSON object per line on stdout (see :class:`RunProgress` for
the fields), or nothing (``--quiet``).
"""

from __future__ import annotations

import json
import sys
import time
from typing import IO, Any

from tqdm.auto import tqdm

__all__ = ["progress", "RunProgress"]


def progress(total: int | None, desc: str, *, unit: str = "frame", enabled: bool = True) -> Any:
    """A tqdm bar on stderr showing count, rate (``unit``/s) and ETA; disabled when quiet.

    Disabled bars still accept ``update``/``set_postfix``/``close``, so callers never branch.
    """
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, smoothing=0.1)


class RunProgress:
    """Progress of a batch of recordings, as bars, JSON lines, or nothing.

    Feed it the runner's events (``fishtrack.batch.runner.process_recording``'s
    ``on_event``): ``start`` (name, total frames), ``frames`` (name, done, total),
    ``stage`` (name, stage), ``done`` (name, ok, message).

    JSON mode writes one object per line to *stream* (stdout for ``--json-progress``)::

        {"event": "frames", "recording": "dive1", "frames_done": 480, "frames_total": 1800,
         "fps": 61.2, "eta_s": 21.6, "all_frames_done": 2280, "all_frames_total": 9000,
         "all_eta_s": 109.8, "t_s": 12.3}

    ``event`` is one of ``start``, ``frames``, ``stage`` (with ``stage``: "perception" or
    "estimation"), ``done`` (with ``ok`` and ``message``) and, once at the end, ``end``
    (with ``recordings``, ``failed``). ``fps`` counts frames computed in this run (a resumed
    recording's reused chunks do not inflate it); ``eta_s`` is null until a rate is known.
    ``frames`` events come at most every *interval_s* per recording, and at its last frame.

    Args:
        mode: "bars", "json" or "quiet".
        all_frames_total: frames of all recordings (for the overall bar and ETA).
        stream: where JSON lines go (default stdout); bars always go to stderr.
        interval_s: least time between two ``frames`` reports of one recording.
        overall: show the bar over all recordings (off for a single recording).
    """

    def __init__(self, mode: str, all_frames_total: int, *, stream: IO[str] | None = None,
                 interval_s: float = 0.5, overall: bool = True):
        if mode not in ("bars", "json", "quiet"):
            raise ValueError(f"mode must be 'bars', 'json' or 'quiet', got {mode!r}")
        self.mode = mode
        self.stream = stream if stream is not None else sys.stdout
        self.interval_s = float(interval_s)
        self.all_total = int(all_frames_total)
        self.t0 = time.perf_counter()
        self._done: dict[str, int] = {}
        self._first: dict[str, tuple[float, int]] = {}  # (time, frames) of the first report
        self._last_emit: dict[str, float] = {}
        self._bars: dict[str, Any] = {}
        self._all_bar = None
        self._all_first: tuple[float, int] | None = None
        if mode == "bars" and overall:
            self._all_bar = tqdm(total=self.all_total, desc="all recordings", unit="frame",
                                 file=sys.stderr, dynamic_ncols=True, smoothing=0.1,
                                 position=0)

    # ------------------------------------------------------------------ helpers
    def _all_done(self) -> int:
        return sum(self._done.values())

    @staticmethod
    def _rate(first: tuple[float, int] | None, now: float, done: int) -> float | None:
        if first is None or now - first[0] <= 0 or done <= first[1]:
            return None
        return (done - first[1]) / (now - first[0])

    def _json(self, event: str, **fields) -> None:
        obj = {"event": event, **fields, "t_s": round(time.perf_counter() - self.t0, 3)}
        self.stream.write(json.dumps(obj) + "\n")
        self.stream.flush()

    # ------------------------------------------------------------------ events
    def __call__(self, kind: str, *, name: str, **fields) -> None:
        now = time.perf_counter()
        if kind == "start":
            self._done.setdefault(name, 0)
            if self.mode == "bars":
                self._bars[name] = tqdm(total=fields.get("total"), desc=name, unit="frame",
                                        file=sys.stderr, dynamic_ncols=True, smoothing=0.1,
                                        leave=False,
                                        position=(1 if self._all_bar is not None else 0)
                                        + len(self._bars) % 8)
            elif self.mode == "json":
                self._json("start", recording=name, frames_total=fields.get("total"),
                           out=fields.get("out"))
        elif kind == "frames":
            done, total = int(fields["done"]), fields.get("total")
            prev = self._done.get(name, 0)
            self._done[name] = done
            if name not in self._first:
                self._first[name] = (now, done)
            if self._all_first is None:
                self._all_first = (now, self._all_done())
            if self.mode == "bars":
                bar = self._bars.get(name)
                if bar is not None:
                    bar.update(done - bar.n)
                if self._all_bar is not None:
                    self._all_bar.update(done - prev)
            elif self.mode == "json":
                finished_chunk = total is not None and done >= total
                if now - self._last_emit.get(name, -1e9) < self.interval_s and not finished_chunk:
                    return
                self._last_emit[name] = now
                fps = self._rate(self._first.get(name), now, done)
                all_done = self._all_done()
                all_fps = self._rate(self._all_first, now, all_done)
                self._json("frames", recording=name, frames_done=done, frames_total=total,
                           fps=None if fps is None else round(fps, 2),
                           eta_s=(None if not fps or total is None
                                  else round((total - done) / fps, 1)),
                           all_frames_done=all_done, all_frames_total=self.all_total,
                           all_eta_s=(None if not all_fps
                                      else round((self.all_total - all_done) / all_fps, 1)))
        elif kind == "stage":
            if self.mode == "bars" and name in self._bars:
                self._bars[name].set_postfix_str(fields.get("stage", ""))
            elif self.mode == "json":
                self._json("stage", recording=name, stage=fields.get("stage"))
        elif kind == "done":
            if self.mode == "bars":
                bar = self._bars.pop(name, None)
                if bar is not None:
                    bar.close()
            elif self.mode == "json":
                self._json("done", recording=name, ok=bool(fields.get("ok")),
                           message=fields.get("message", ""),
                           **({"skipped": fields["skipped"]} if "skipped" in fields else {}))

    def close(self, n_recordings: int, n_failed: int) -> None:
        """The end of the batch: close the bars, or the ``end`` JSON line."""
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()
        if self._all_bar is not None:
            self._all_bar.close()
        if self.mode == "json":
            self._json("end", recordings=n_recordings, failed=n_failed)
