"""Synthetic dive rendering speed (frames/s), against the renderer as it was before its speed-up.

Run: ``python -m benchmarks.bench_render``. Writes ``benchmarks/results/render.json``.

The peer is the same renderer at ``--reference-rev`` (default: the commit before the round-12
speed-up), unpacked with ``git archive`` into a temporary folder. Each case (scenario × size)
renders the same frames of a dive in a child process (``DiveRenderer.render``: the fish
ray-cast, water, kelp, snow, blur, noise and the truth row; no encoding), the reference and
the current code interleaved (A, B, A, B …) and timed by the child's **CPU time**
(``time.process_time``), so that the load of a shared machine moves both alike; medians are
reported with the load average. ``--stages`` adds what the rest of `make_dive` costs per
frame (the FFV1 encoder with its CRC-32, the masks, the sonar), measured once on the current
code.

``--check`` compares instead of timing: every rendered frame's pixels, its truth row and
its mask, for each scenario, size and seed given, must equal the reference's byte for byte;
``--check-dives`` also writes whole dives with `make_dive` in both and compares their files
(truth.csv, video_crc32.txt, the decoded frames, the masks, the sonar capture's records
and its truth; the video and capture files themselves hold their creation time and a
random container id, so their bytes differ between any two runs). Without git (an installed package) there is no reference and only the current
renderer is timed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
SCENARIO_NAMES = ("clear", "murky", "seaweed", "two_fish", "occluded", "head_on")
#: The commit before the round-12 speed-up (main at the start of the round).
REFERENCE_REV = "52b302d"
#: Frames rendered per timed child: every `FRAME_STEP`-th frame of a `DIVE_S`-second dive,
#: so a case sees the fish near and far as a whole dive does.
DIVE_S = 10.0
FRAME_STEP = 3


# ---------------------------------------------------------------------- child process
def _child(spec: dict) -> dict:
    """Render (and time or hash) frames with whatever `fishtrack` is on the path."""
    import numpy as np

    from fishtrack.core.config.camera import CameraIntrinsics, FishPrior
    from fishtrack.synth import DiveRenderer, get_scenario

    width, height = spec["size"]
    fps = spec["fps"]
    renderer = DiveRenderer(get_scenario(spec["scenario"]), CameraIntrinsics.default(width, height),
                            FishPrior(), spec["seed"], spec["seconds"], fps,
                            target_fish=spec.get("target_fish", True))
    frames = spec["frames"]
    out: dict = {"n_frames": len(frames)}
    if spec["mode"] == "time":
        renderer.render(frames[0])                      # first-call costs (imports, caches)
        t0 = time.process_time()
        for k in frames:
            renderer.render(k)
        out["cpu_s_per_frame"] = (time.process_time() - t0) / len(frames)
        return out
    digests = []
    for k in frames:
        image, truth = renderer.render(k)
        h = hashlib.sha256(image.tobytes())
        h.update(np.packbits(truth.mask).tobytes())
        h.update(repr(sorted((c, repr(v)) for c, v in truth.row.items())).encode())
        digests.append(h.hexdigest()[:16])
    out["digests"] = digests
    if spec.get("dive_dir"):
        from fishtrack.synth import make_dive

        extra = {"workers": spec["workers"]} if spec.get("workers", 1) != 1 else {}
        make_dive(spec["dive_dir"], spec["scenario"], spec["seconds"], spec["seed"],
                  (width, height), target_fish=spec.get("target_fish", True), **extra)
    return out


def _run_child(root: pathlib.Path, spec: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(root))
    res = subprocess.run([sys.executable, str(pathlib.Path(__file__).resolve()), "--child",
                          json.dumps(spec)], env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"child on {root} failed ({spec['scenario']} {spec['size']}): "
                           f"{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _reference_tree(rev: str, into: pathlib.Path) -> pathlib.Path | None:
    """Unpack ``fishtrack/`` at *rev* into *into*; None without git or the revision."""
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "fishtrack"],
                                 capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


# ---------------------------------------------------------------------- cases
def _fps(size: tuple[int, int]) -> float:
    return 20.0 if tuple(size) == (640, 480) else 30.0


def _spec(scenario: str, size: tuple[int, int], seed: int, seconds: float, step: int,
          mode: str) -> dict:
    fps = _fps(size)
    frames = list(range(0, max(1, int(round(seconds * fps))), step))
    return {"scenario": scenario, "size": list(size), "seed": seed, "seconds": seconds,
            "fps": fps, "frames": frames, "mode": mode}


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def time_cases(ref: pathlib.Path | None, scenarios, sizes, repeats: int, seed: int) -> list[dict]:
    """Interleaved A/B CPU time per frame for every case."""
    rows = []
    for size in sizes:
        for name in scenarios:
            spec = _spec(name, size, seed, DIVE_S, FRAME_STEP, "time")
            samples: dict[str, list[float]] = {"reference": [], "current": []}
            loads = []
            for _ in range(repeats):
                if ref is not None:
                    samples["reference"].append(_run_child(ref, spec)["cpu_s_per_frame"])
                samples["current"].append(_run_child(REPO, spec)["cpu_s_per_frame"])
                loads.append(_load()[0])
            row = {"scenario": name, "size": f"{size[0]}x{size[1]}", "seed": seed,
                   "frames": len(spec["frames"]), "load_1min": loads}
            for key, vals in samples.items():
                if vals:
                    med = statistics.median(vals)
                    row[key] = {"cpu_ms_per_frame": round(1e3 * med, 2),
                                "frames_per_cpu_s": round(1.0 / med, 1),
                                "samples_ms": [round(1e3 * v, 2) for v in vals]}
            if ref is not None:
                row["speedup"] = round(row["reference"]["cpu_ms_per_frame"]
                                       / row["current"]["cpu_ms_per_frame"], 2)
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


def stage_costs(scenarios, sizes, seed: int, seconds: float) -> list[dict]:
    """CPU ms per frame of `make_dive`'s stages besides rendering (current code only)."""
    import cProfile
    import pstats

    from fishtrack.synth import make_dive

    rows = []
    for size in sizes:
        for name in scenarios:
            with tempfile.TemporaryDirectory() as tmp:
                prof = cProfile.Profile()
                t0 = time.process_time()
                prof.runcall(make_dive, pathlib.Path(tmp) / "d", name, seconds, seed, size)
                total = time.process_time() - t0
            stats = pstats.Stats(prof).stats
            n = max(1, int(round(seconds * _fps(size))))

            def cum(pred) -> float:
                return sum(v[3] for k, v in stats.items() if pred(k))

            row = {"scenario": name, "size": f"{size[0]}x{size[1]}", "frames": n,
                   "make_dive_cpu_ms_per_frame": round(1e3 * total / n, 2),
                   "render_ms": round(1e3 * cum(lambda k: k[2] == "render"
                                                and k[0].endswith("render.py")) / n, 2),
                   "encode_ms": round(1e3 * cum(lambda k: "VideoWriter" in k[2]
                                                or k[2] == "<method 'write' of 'cv2.VideoWriter'"
                                                " objects>") / n, 2),
                   "crc_ms": round(1e3 * cum(lambda k: k[2] == "frame_crc32") / n, 2),
                   "sonar_ms": round(1e3 * cum(lambda k: k[2] == "write_dive_sonar") / n, 2),
                   "load_1min": _load()[0]}
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


# ---------------------------------------------------------------------- identity check
def _dive_files_equal(a: pathlib.Path, b: pathlib.Path) -> dict:
    import numpy as np

    from fishtrack.dive import Dive
    from fishtrack.synth import load_truth_masks

    from fishtrack.sonar.capture import read_capture_records

    out = {}
    for name in ("truth.csv", "video_crc32.txt", "sonar_truth.csv"):
        fa, fb = a / name, b / name
        out[name] = fa.is_file() and fb.is_file() and fa.read_bytes() == fb.read_bytes()
    # The capture's header holds its creation time: compare its records and other entries.
    ca, cb = read_capture_records(a / "sonar.ftsonar"), read_capture_records(b / "sonar.ftsonar")
    out["sonar_records"] = [r[:3] for r in ca.records] == [r[:3] for r in cb.records] and \
        {k: v for k, v in ca.meta.items() if k != "created_unix"} \
        == {k: v for k, v in cb.meta.items() if k != "created_unix"}
    out["masks"] = bool(np.array_equal(load_truth_masks(a), load_truth_masks(b)))
    da, db = Dive(a), Dive(b)
    frames_equal = da.n_frames == db.n_frames
    for ba, bb in zip(da.frames(), db.frames()):
        frames_equal &= bool(np.array_equal(ba.frames, bb.frames) and ba.ok.all() and bb.ok.all())
    out["decoded_frames"] = frames_equal and not da.problems and not db.problems
    return out


def check(ref: pathlib.Path, scenarios, sizes, seeds, seconds: float, step: int,
          dives: bool, workers: int = 1, target_fish: bool = True) -> list[dict]:
    rows = []
    for size in sizes:
        for name in scenarios:
            for seed in seeds:
                spec = dict(_spec(name, size, seed, seconds, step, "hash"),
                            target_fish=target_fish)
                with tempfile.TemporaryDirectory() as tmp:
                    if dives:
                        spec_a = dict(spec, dive_dir=str(pathlib.Path(tmp) / "ref"))
                        spec_b = dict(spec, dive_dir=str(pathlib.Path(tmp) / "cur"),
                                      workers=workers)
                    else:
                        spec_a = spec_b = spec
                    ra, rb = _run_child(ref, spec_a), _run_child(REPO, spec_b)
                    diff = [k for k, x, y in zip(spec["frames"], ra["digests"], rb["digests"])
                            if x != y]
                    row = {"scenario": name, "size": f"{size[0]}x{size[1]}", "seed": seed,
                           "target_fish": target_fish, "frames": len(spec["frames"]),
                           "frames_differing": diff}
                    if dives:
                        row["dive_files_equal"] = _dive_files_equal(pathlib.Path(tmp) / "ref",
                                                                    pathlib.Path(tmp) / "cur")
                print(json.dumps(row), flush=True)
                rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--reference-rev", default=REFERENCE_REV)
    p.add_argument("--scenarios", default=",".join(SCENARIO_NAMES))
    p.add_argument("--sizes", default="320x240,640x480")
    p.add_argument("--repeats", type=int, default=2, help="A/B pairs per case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stages", action="store_true", help="also time make_dive's other stages")
    p.add_argument("--check", action="store_true", help="compare with the reference, no timing")
    p.add_argument("--check-dives", action="store_true", help="with --check: whole dives too")
    p.add_argument("--seeds", default="0,1,2", help="with --check")
    p.add_argument("--no-fish", action="store_true",
                   help="with --check: no-fish dives (make_dive(target_fish=False))")
    p.add_argument("--workers", type=int, default=1,
                   help="with --check-dives: the current code's dives rendered by N processes")
    p.add_argument("--seconds", type=float, default=4.0, help="with --check: dive length")
    p.add_argument("--step", type=int, default=1, help="with --check: every N-th frame")
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    scenarios = [s for s in args.scenarios.split(",") if s]
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",") if s]
    with tempfile.TemporaryDirectory() as tmp:
        ref = _reference_tree(args.reference_rev, pathlib.Path(tmp))
        if args.check:
            if ref is None:
                print(f"no reference at {args.reference_rev} (git archive failed)")
                return 1
            rows = check(ref, scenarios, sizes, [int(s) for s in args.seeds.split(",")],
                         args.seconds, args.step, args.check_dives, args.workers,
                         not args.no_fish)
            bad = [r for r in rows if r["frames_differing"]
                   or not all(r.get("dive_files_equal", {"-": True}).values())]
            print(f"{len(rows)} cases, {len(bad)} differing")
            return 1 if bad else 0
        from benchmarks._common import QUICK, write_result

        if QUICK:   # `python -m benchmarks --quick`: does it run, not figures to report
            scenarios, sizes, args.repeats = scenarios[:1], sizes[:1], 1
        rows = time_cases(ref, scenarios, sizes, args.repeats, args.seed)
        payload = {
            "what": "DiveRenderer.render CPU time per frame (no encoding), every "
                    f"{FRAME_STEP}rd frame of a {DIVE_S:.0f} s dive, seed {args.seed}; "
                    f"reference = the renderer at {args.reference_rev}, interleaved A/B in "
                    "child processes, medians",
            "reference_rev": args.reference_rev if ref is not None else None,
            "load_start": _load(), "cases": rows,
        }
        if args.stages:
            payload["make_dive_stages"] = stage_costs(scenarios, sizes, args.seed, 4.0)
        payload["load_end"] = _load()
        write_result("render", payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
