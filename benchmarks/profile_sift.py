"""Where the JAX SIFT detector's time goes: XLA op time per pipeline module, per frame.

Runs ``fishtrack_jax.sift.detect_and_compute`` (``SiftConfig.opencv_matched()``, K = 2048)
on the frames of ``bench_sift`` under ``jax.profiler``, and attributes every executed XLA op
to the SIFT module whose source line produced it, from the compiled HLO's stack frames:

* ``_scale_space`` — upsampling and the Gaussian levels;
* ``_extrema`` — the 26-neighbour search and the slot compaction;
* ``_refine`` — Taylor refinement, rejection and duplicate removal;
* ``_orientation`` / ``_descriptor`` — the keypoint stages;
* ``_detect`` — the glue: DoG and level buffers, top-K selections, chunk loops.

Gather helpers (``_flat``) and ``_math`` are charged to their caller where the HLO records
one; gathers whose caller it dropped are listed as ``_flat (caller not recorded)``. A loop's
own event (it spans the ops it runs) is not counted. Op times are summed over XLA's threads,
so their total can exceed the wall time; the wall time per frame and
OpenCV's, on the same frames in the same run, are reported beside them. Use it to see which
stage a change moved: wall times on a shared 2-core machine drift by ±5 %.

Beside the modules, every op is charged to a pipeline stage (``op_time_per_frame_s_by_stage``:
the innermost SIFT function on its stack, the Gaussian levels split by octave from the op's
shape; ``top_ops_by_stage`` lists each stage's costliest ops).

Run: ``python -m benchmarks.profile_sift [--size 640x480] [--batch 16] [--out NAME|PATH]`` →
``benchmarks/results/sift_profile.json``. Another tree's package with this script:
``PYTHONPATH=/other/tree python benchmarks/profile_sift.py --out /tmp/x.json`` (a path, so
nothing is written into that tree).
"""

from __future__ import annotations

import argparse
import collections
import functools
import glob
import gzip
import json
import pathlib
import re
import tempfile
import time

import numpy as np

from benchmarks._common import write_result
from benchmarks.bench_sift import K, SIZES, make_frames

_CHARGE_TO_CALLER = ("_flat.py", "_math.py")
_CONTAINER = re.compile(r"^(while|conditional|call)(\.\d+)?$")


def _op_modules(hlo: str) -> dict[str, str]:
    """HLO instruction name → SIFT module (file stem) of the innermost frame that is not a
    helper, from the compiled module's ``FileNames``/``FileLocations``/``StackFrames``."""
    def table(title: str) -> dict[int, str]:
        m = re.search(rf"^{title}\n(.*?)(?:\n\n|\n(?=[A-Z]\w+\n))", hlo, re.S | re.M)
        rows = {}
        for line in (m.group(1).splitlines() if m else []):
            k, _, v = line.partition(" ")
            if k.isdigit():
                rows[int(k)] = v
        return rows

    files = {k: v.strip('"') for k, v in table("FileNames").items()}
    locs = {k: int(re.search(r"file_name_id=(\d+)", v).group(1))
            for k, v in table("FileLocations").items()}
    frames = {k: (int(re.search(r"file_location_id=(\d+)", v).group(1)),
                  int(re.search(r"parent_frame_id=(\d+)", v).group(1)))
              for k, v in table("StackFrames").items()}

    def module(frame: int) -> str:
        seen = set()
        helper = None
        while frame in frames and frame not in seen:
            seen.add(frame)
            loc, parent = frames[frame]
            path = files.get(locs.get(loc, -1), "")
            if "fishtrack_jax/sift/" in path:
                stem = path.rsplit("/", 1)[-1].removesuffix(".py")
                if not path.endswith(_CHARGE_TO_CALLER):
                    return stem
                helper = helper or stem
            frame = parent
        # XLA keeps no caller for some helper frames: their gathers get a bucket of their own.
        return f"{helper} (caller not recorded)" if helper else "other"

    out = {}
    for m in re.finditer(r"%([\w.\-]+) = .*?stack_frame_id=(\d+)", hlo):
        out[m.group(1)] = module(int(m.group(2)))
    return out


#: Pipeline stage of an op: the innermost SIFT function (or ``(function, line text)``) on
#: its stack. Scale-space ops are split further by the octave their output's shape belongs to.
_STAGE_OF_FUNCTION = {
    "upsample2x": "1 upsample x2",
    "_flat_mask": "3 extrema: 26-neighbour mask + chunk counts",
    "find_extrema_flat": "3 extrema: 26-neighbour mask + chunk counts",
    "find_extrema_flat.<locals>.one": "3b extrema: slot compaction (search)",
    "refine_slots": "4 refine (Taylor, contrast, edge)",
    "remove_duplicates": "4b refine: duplicate removal (sort)",
    "_top_k_stable": "5 top-K selections",
    "_flatten_levels": "6 level buffer (levels 1..S, flat)",
    "orientation_histograms_from_levels": "7 orientation histograms",
    "_histogram": "7 orientation histograms",
    "orientation_peaks": "7b orientation peaks",
    "descriptor_histograms_from_levels": "8 descriptors: sample grid + gradients",
    "_grid": "8 descriptors: sample grid + gradients",
    "_vote": "8b descriptors: trilinear votes",
    "normalize_descriptors": "8c descriptors: normalise",
    "_sanitize": "0 sanitize input",
}


def _op_stages(hlo: str, octave_hw: list[tuple[int, int]]) -> dict[str, str]:
    """HLO instruction name → pipeline stage (see ``_STAGE_OF_FUNCTION``); the Gaussian
    blurs and the DoG are split by octave (the output's element count per frame)."""
    def table(title: str) -> dict[int, str]:
        m = re.search(rf"^{title}\n(.*?)(?:\n\n|\n(?=[A-Z]\w+\n))", hlo, re.S | re.M)
        rows = {}
        for line in (m.group(1).splitlines() if m else []):
            k, _, v = line.partition(" ")
            if k.isdigit():
                rows[int(k)] = v
        return rows

    files = {k: v.strip('"') for k, v in table("FileNames").items()}
    funcs = {k: v.strip('"') for k, v in table("FunctionNames").items()}
    locs = {k: (int(re.search(r"file_name_id=(\d+)", v).group(1)),
                int(re.search(r"function_name_id=(\d+)", v).group(1)),
                int(re.search(r"line=(\d+)", v).group(1)))
            for k, v in table("FileLocations").items()}
    frames = {k: (int(re.search(r"file_location_id=(\d+)", v).group(1)),
                  int(re.search(r"parent_frame_id=(\d+)", v).group(1)))
              for k, v in table("StackFrames").items()}

    def octave_of(shape: str) -> str:
        # The first octave (largest first) whose height or width is one of the output's
        # dimensions (the blurs' padded and blocked intermediates keep one of the two).
        dims = {int(v) for v in re.findall(r"\d+", shape.split("{")[0].split("[", 1)[-1])}
        for o, (h, w) in enumerate(octave_hw):
            if h in dims or w in dims:
                return f"octave {o}" if o < 2 else "octaves 2+"
        return "octave ?"

    def stage(frame: int, shape: str) -> str:
        seen = set()
        chain = []
        while frame in frames and frame not in seen:
            seen.add(frame)
            loc, parent = frames[frame]
            fid, fn, line = locs.get(loc, (-1, -1, -1))
            chain.append((files.get(fid, ""), funcs.get(fn, ""), line))
            frame = parent
        for path, fn, line in chain:
            if "fishtrack_jax/sift/" not in path:
                continue
            if fn in _STAGE_OF_FUNCTION:
                return _STAGE_OF_FUNCTION[fn]
            fn = fn.split(".<locals>")[0]
            if fn in ("gaussian_levels", "gaussian_blur", "_blur_axis", "_reflect_pad_minor"):
                return f"2 Gaussian levels, {octave_of(shape)}"
            if fn == "_dog_buffer" or (fn == "_pipeline" and "lv[i + 1] - lv[i]"
                                       in _source_line(path, line)):
                return "2b DoG (flat buffer)"
            if fn in _STAGE_OF_FUNCTION:
                return _STAGE_OF_FUNCTION[fn]
        return "9 glue (selection gathers, chunk loops, outputs)"

    out = {}
    for m in re.finditer(r"%([\w.\-]+) = (\S+) .*?stack_frame_id=(\d+)", hlo):
        out[m.group(1)] = stage(int(m.group(3)), m.group(2))
    return out


@functools.lru_cache(maxsize=None)
def _source_lines(path: str) -> list[str]:
    try:
        return open(path).read().splitlines()
    except OSError:
        return []


def _source_line(path: str, line: int) -> str:
    lines = _source_lines(path)
    return lines[line - 1] if 0 < line <= len(lines) else ""


def _trace_op_times(fn, runs: int) -> dict[str, float]:
    """Summed duration (s) per op name over ``runs`` calls of ``fn`` under the profiler."""
    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(runs):
                jax.block_until_ready(fn())
        path = glob.glob(f"{d}/**/*.trace.json.gz", recursive=True)[0]
        events = json.load(gzip.open(path))["traceEvents"]
    total: collections.Counter = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            total[e["name"]] += e["dur"] * 1e-6
    return total


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=list(SIZES), default="640x480")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--out", default="sift_profile",
                    help="result name: benchmarks/results/<out>.json, or a path to write")
    args = ap.parse_args(argv)

    import cv2
    import jax
    import jax.numpy as jnp

    from fishtrack.core.config import SiftConfig
    from fishtrack_jax.sift import detect_and_compute
    from fishtrack_jax.sift._detect import _detect_and_compute

    cfg = SiftConfig.opencv_matched()
    frames = make_frames(SIZES[args.size], args.batch)
    x = jnp.asarray(frames.astype(np.float32) / 255.0)
    call = lambda: detect_and_compute(x, cfg, K)  # noqa: E731
    jax.block_until_ready(call())
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        walls.append(time.perf_counter() - t0)
    sift = cv2.SIFT_create()
    cv_walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        for f in frames:
            sift.detectAndCompute(f, None)
        cv_walls.append(time.perf_counter() - t0)

    from fishtrack.core.plans import octave_shapes

    hlo = _detect_and_compute.lower(x, cfg, K).compile().as_text()
    modules = _op_modules(hlo)
    stages = _op_stages(hlo, octave_shapes(*SIZES[args.size], cfg))
    shapes = dict(re.findall(r"%([\w.\-]+) = (\S+) ", hlo))
    times = _trace_op_times(call, args.runs)
    per_frame = args.runs * args.batch
    by_module: collections.Counter = collections.Counter()
    ops = []
    for name, t in times.items():
        # A loop's or conditional's event spans the ops it runs, which have events of their
        # own: counting it too would count those ops twice.
        if name in modules and not _CONTAINER.match(name):
            by_module[modules[name]] += t / per_frame
            ops.append((t / per_frame, name, modules[name]))
    by_stage: collections.Counter = collections.Counter()
    stage_ops: dict[str, list] = collections.defaultdict(list)
    for name, t in times.items():
        if name in stages and not _CONTAINER.match(name):
            by_stage[stages[name]] += t / per_frame
            stage_ops[stages[name]].append((t / per_frame, name))
    ops.sort(reverse=True)
    wall = min(walls) / args.batch
    cv = min(cv_walls) / args.batch
    result = {
        "size": args.size, "batch": args.batch, "max_keypoints": K,
        "wall_per_frame_s": wall, "opencv_per_frame_s": cv, "ratio_vs_opencv": wall / cv,
        "op_time_per_frame_s_by_module": dict(by_module.most_common()),
        "op_time_per_frame_s_total": sum(by_module.values()),
        "op_time_per_frame_s_by_stage": dict(sorted(by_stage.items())),
        "top_ops": [{"op": n, "module": m, "per_frame_s": t} for t, n, m in ops[:25]],
        "top_ops_by_stage": {st: [{"op": n, "shape": shapes.get(n, ""), "per_frame_s": t}
                                  for t, n in sorted(v, reverse=True)[:6]]
                             for st, v in sorted(stage_ops.items())},
        "note": "op times are summed over XLA's threads (their total exceeds the wall time)",
    }
    print(f"{args.size} batch {args.batch}: {wall * 1e3:.1f} ms/frame, OpenCV {cv * 1e3:.1f} "
          f"({wall / cv:.2f}x); op time per frame by module:")
    for mod, t in by_module.most_common():
        print(f"  {mod:30s} {t * 1e3:7.1f} ms")
    print("op time per frame by stage:")
    for st, t in sorted(by_stage.items()):
        print(f"  {st:45s} {t * 1e3:7.2f} ms")
    if "/" in args.out:  # a path: e.g. another tree's profile, kept out of that tree
        from benchmarks._common import machine_info

        pathlib.Path(args.out).write_text(json.dumps(
            {"benchmark": "sift_profile", "machine": machine_info(), **result}, indent=2) + "\n")
        print(f"wrote {args.out}")
    else:
        write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
