"""Where a frame of the Gabor feature path goes: XLA's per-op times, by stage and by source line.

Run: ``python -m benchmarks.profile_features [--size 320x240] [--batch 16] [--repeats 3]``.
Writes ``benchmarks/results/profile_features.json`` (``profile_features_<size>.json`` for other
sizes).

What ``fishtrack run --method gabor`` runs per batch: ``extract_features`` on RGB uint8 frames
with ``FeatureConfig.tuned()`` (the run's default), batch 16. Frames: a synthetic clear dive
(``fishtrack.synth.make_dive``, seed 0), rendered once into a temporary folder.

Three views of the same call:

* CPU time of the process per frame (``time.process_time``, median of ``--repeats``) and wall
  time, after a warm-up call (compile excluded).
* A ``jax.profiler`` trace of ``--repeats`` calls: every XLA:CPU thunk's **self** time (its
  duration less that of the thunks nested in it, e.g. a ``while`` less its body), mapped
  through the compiled HLO's metadata to its Python source: the stage (the line of
  ``fishtrack_jax/features.py`` that called it: preprocess, Gabor bank, normalisation,
  projection search, Canny, lines, body width, evidence …) and the innermost line of a
  ``fishtrack_jax`` module. Microseconds per frame.
* XLA's cost analysis of the compiled program (flops, bytes accessed) per frame.

Nothing here is a peer comparison: it is a profile for finding the next bottleneck; the
benchmark with peers is ``benchmarks.bench_features``.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import pathlib
import re
import statistics
import tempfile
import time

import jax
import numpy as np

from benchmarks._common import write_result
from fishtrack.core.config.features import FeatureConfig
from fishtrack.dive import open_dive
from fishtrack.synth import make_dive
from fishtrack_jax import features

#: The named scopes of ``features._pipeline`` (innermost wins), in the order they run.
_STAGES = ("preprocess", "gabor_bank", "normalise_threshold", "projection_search", "canny",
           "lines_measurements", "body_width", "evidence")


def _frames(size: tuple[int, int], n: int) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        path = make_dive(pathlib.Path(tmp) / "d", "clear", seconds=n / 30.0 + 0.1, seed=0,
                         size=size, fps=30.0, sonar=False)
        out = [np.asarray(b.frames) for b in open_dive(path).frames(32)]
    return np.concatenate(out)[:n]


def _source_map(hlo_text: str) -> dict[str, tuple[str, str]]:
    """HLO instruction name → (stage, innermost source line): the stage from the named scope
    in the op's ``op_name`` metadata, the line from its stack frame (the compiled module's
    FileNames / FunctionNames / FileLocations / StackFrames tables)."""
    tables: dict[str, dict[int, str]] = {k: {} for k in
                                         ("FileNames", "FunctionNames", "FileLocations", "StackFrames")}
    section = None
    for line in hlo_text.splitlines():
        s = line.strip()
        if s in tables:
            section = s
            continue
        m = re.match(r"(\d+) (.*)", s)
        if section is None or not m:
            section = None if s else section
            continue
        tables[section][int(m.group(1))] = m.group(2)

    def where(frame_id: int) -> str:
        fm = re.search(r"file_location_id=(\d+)", tables["StackFrames"].get(frame_id, ""))
        loc = tables["FileLocations"].get(int(fm.group(1)), "") if fm else ""
        lm = re.search(r"file_name_id=(\d+) function_name_id=(\d+) line=(\d+)", loc)
        if not lm:
            return "?"
        file = os.path.basename(tables["FileNames"].get(int(lm.group(1)), "?").strip('"'))
        func = tables["FunctionNames"].get(int(lm.group(2)), "?").strip('"')
        return f"{file}:{lm.group(3)} {func}"

    out: dict[str, tuple[str, str]] = {}
    for line in hlo_text.splitlines():
        m = re.match(r'\s*(?:ROOT )?%?([\w.\-]+) = .*op_name="([^"]*)".*stack_frame_id=(\d+)', line)
        if not m:
            continue
        parts = m.group(2).split("/")
        stage = next((p for p in reversed(parts) if p in _STAGES), "other")
        out[m.group(1)] = (stage, where(int(m.group(3))))
    return out


def _self_times(trace_events: list[dict]) -> dict[str, list[float]]:
    """Self times (µs) of each event, by name: duration less the events nested in it on its
    thread."""
    by_thread: dict[tuple, list[dict]] = collections.defaultdict(list)
    for e in trace_events:
        if e.get("ph") == "X" and "dur" in e:
            by_thread[(e.get("pid"), e.get("tid"))].append(e)
    self_t: dict[str, list[float]] = collections.defaultdict(list)
    for evs in by_thread.values():
        evs.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack: list[list] = []  # [end, name, duration, time of nested events]
        for e in evs:
            while stack and e["ts"] >= stack[-1][0]:
                _, name, dur, child = stack.pop()
                self_t[name].append(dur - child)
            if stack:
                stack[-1][3] += e["dur"]
            stack.append([e["ts"] + e["dur"], e["name"], e["dur"], 0.0])
        for _, name, dur, child in stack:
            self_t[name].append(dur - child)
    return self_t


def main(size=(320, 240), batch: int = 16, repeats: int = 3) -> dict:
    cfg = FeatureConfig.tuned()
    x = jax.device_put(_frames(size, batch))
    jax.block_until_ready(features.extract_features(x, cfg))  # compile
    cpu, wall = [], []
    for _ in range(max(repeats, 3)):
        c0, w0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(features.extract_features(x, cfg))
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    compiled = features._extract_jit.lower(x, cfg).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else (cost or {})
    src = _source_map(compiled.as_text())

    with tempfile.TemporaryDirectory() as tdir:
        jax.profiler.start_trace(tdir, create_perfetto_trace=True)
        for _ in range(repeats):
            jax.block_until_ready(features.extract_features(x, cfg))
        jax.profiler.stop_trace()
        path = sorted(glob.glob(f"{tdir}/**/*.trace.json.gz", recursive=True))[-1]
        with gzip.open(path) as fh:
            data = json.load(fh)
    events = data["traceEvents"] if isinstance(data, dict) else data
    selft = _self_times(events)
    # Two estimates per op: the sum of its self times (what this run paid, load included) and
    # its fastest occurrence times its count (a machine shared with other jobs stretches
    # single thunks at random; the minimum is the nearer to an idle machine's figure).
    per = 1.0 / (repeats * batch)
    by_stage: collections.Counter = collections.Counter()
    by_stage_min: collections.Counter = collections.Counter()
    by_line: collections.Counter = collections.Counter()
    by_op: list[tuple[float, float, str, str, str]] = []
    unmapped = 0.0
    for name, times in selft.items():
        us, us_min = sum(times) * per, min(times) * len(times) * per
        if name in src:
            stage, line = src[name]
            by_stage[stage] += us
            by_stage_min[stage] += us_min
            by_line[line] += us_min
            by_op.append((us_min, us, name, stage, line))
        elif not name.startswith(("$", "PjitFunction", "ThunkExecutor")):
            unmapped += us
    mapped = sum(by_stage.values())
    by_op.sort(reverse=True)
    result = {
        "what": "the Gabor feature path per frame: CPU time, and XLA thunks' self time by stage",
        "size": list(size), "batch": batch, "config": "FeatureConfig.tuned()",
        "cpu_ms_per_frame": 1e3 * statistics.median(cpu) / batch,
        "wall_ms_per_frame": 1e3 * statistics.median(wall) / batch,
        "traced_thunk_us_per_frame": mapped,
        "unmapped_thunk_us_per_frame": unmapped,
        "flops_per_frame": float(cost.get("flops", 0.0)) / batch,
        "bytes_accessed_per_frame": float(cost.get("bytes accessed", 0.0)) / batch,
        "by_stage_us_per_frame": dict(by_stage.most_common()),
        "by_stage_fastest_us_per_frame": dict(by_stage_min.most_common()),
        "by_source_line_fastest_us_per_frame": dict(by_line.most_common(30)),
        "top_ops": [{"fastest_us_per_frame": t, "us_per_frame": u, "op": n, "stage": s,
                     "source": ln} for t, u, n, s, ln in by_op[:30]],
        "load_average": list(os.getloadavg()),
    }
    print(f"{size[0]}x{size[1]} batch {batch}: CPU {result['cpu_ms_per_frame']:.2f} ms/frame, "
          f"wall {result['wall_ms_per_frame']:.2f}; thunks {mapped / 1e3:.2f} ms/frame "
          f"(unmapped {unmapped / 1e3:.2f}); load {os.getloadavg()[0]:.1f}")
    print("by stage, us per frame: fastest occurrence x count / sum of self times")
    for stage, us in by_stage_min.most_common():
        print(f"  {us:8.0f} {by_stage[stage]:8.0f}  {stage}")
    print("top ops (fastest x count / sum):")
    for t, u, n, s, ln in by_op[:25]:
        print(f"  {t:8.0f} {u:8.0f}  {n:40s} {s:20s} {ln}")
    name = "profile_features" if tuple(size) == (320, 240) else f"profile_features_{size[0]}x{size[1]}"
    write_result(name, result)
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="320x240", help="frame size WxH")
    parser.add_argument("--batch", type=int, default=16, help="frames per call (fishtrack run: 16)")
    parser.add_argument("--repeats", type=int, default=3, help="timed and traced calls")
    args = parser.parse_args()
    main(tuple(int(v) for v in args.size.split("x")), args.batch, args.repeats)
