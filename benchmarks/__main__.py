"""``python -m benchmarks``: run the detailed benchmark scripts of a source checkout.

These are the per-topic studies (``benchmarks/bench_<name>.py``, each writing
``benchmarks/results/<name>.json``); the suite a user runs on an installed package is
``fishtrack bench`` (:mod:`fishtrack.bench`). ``make bench-scripts`` runs this.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys

#: Extra arguments of a quick run, for the benchmarks that take their own repeat counts and
#: sizes (the others read ``FISHTRACK_BENCH_QUICK`` through ``benchmarks._common``).
QUICK_ARGS = {"sift": ["--repeats", "1", "--sizes", "320x240"],
              "sift_torch": ["--repeats", "1", "--sizes", "320x240", "--threads", "1"]}


def _bench_dir() -> pathlib.Path:
    return pathlib.Path(__file__).resolve().parent


def available() -> list[str]:
    return sorted(p.stem[len("bench_"):] for p in _bench_dir().glob("bench_*.py"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks",
                       description="Run benchmarks/bench_<NAME>.py; each writes "
                                   "benchmarks/results/<NAME>.json with the machine, versions "
                                   "and ratios against a peer measured in the same run.")
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all); --list shows them")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--quick", action="store_true",
                   help="one repeat and the small sizes, results under benchmarks/results/quick/ "
                        "(checks that every benchmark runs; the figures are not for reporting)")
    return p


def run(args: argparse.Namespace) -> int:
    names = available()
    if args.list:
        print("\n".join(names))
        return 0
    chosen = args.names or names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; available: {names}")
    root = _bench_dir().parent
    quick = getattr(args, "quick", False)
    env = dict(os.environ, FISHTRACK_BENCH_QUICK="1" if quick else "0")
    results = root / "benchmarks" / "results" / ("quick" if quick else "")
    failed = []
    for name in chosen:
        print(f"== bench {name}", flush=True)
        extra = QUICK_ARGS.get(name, []) if quick else []
        rc = subprocess.call([sys.executable, "-m", f"benchmarks.bench_{name}", *extra], cwd=root,
                             env=env)
        if rc != 0:
            failed.append(name)
    if failed:
        raise RuntimeError(f"benchmark(s) failed: {failed}")
    for name in chosen:
        res = results / f"{name}.json"
        if res.exists():
            print(f"{name}: {res}")
    return 0


if __name__ == "__main__":
    sys.exit(run(build_parser().parse_args()))
