"""Where ``fishtrack bench --quick``'s time goes: CPU and wall per measurement, XLA programs.

Each case is one child process running the command line's ``main`` in-process
(``fishtrack bench --quick --json …``), instrumented from outside the library:
``Recorder.measure`` wrapped (CPU seconds — ``time.process_time``, every thread — and wall
seconds per measurement, setup between them charged to ``<benchmark>/setup``), and
``jax.monitoring``'s events per step (programs compiled with their seconds, persistent-cache
hits, tracing and lowering seconds). "cold" = an empty compile cache folder, "warm" = the
folder that cold run filled.

    PYTHONPATH=$PWD python benchmarks/profile_bench_quick.py [--cases cold,warm] [--label NAME]
        [--checkout PATH] [--xla-flags FLAGS]

Adds its cases to ``benchmarks/results/bench_quick_profile.json`` under ``--label``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

REPO = pathlib.Path(__file__).resolve().parents[1]

CHILD = r'''
import json, os, sys, time, threading, resource
T_LAUNCH = float(os.environ["PROFILE_T_LAUNCH"])
out_json = sys.argv[1]
argv = sys.argv[2:]
# As the command line's main does before JAX's import (this child imports JAX first, for its
# monitoring hooks): every program into the persistent cache, however quick to compile.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
steps = {}
cur = ["imports"]
mark = [time.process_time(), time.perf_counter()]

def charge():
    c, w = time.process_time(), time.perf_counter()
    s = steps.setdefault(cur[0], {"cpu_s": 0.0, "wall_s": 0.0})
    s["cpu_s"] += c - mark[0]; s["wall_s"] += w - mark[1]
    mark[0], mark[1] = c, w

xla = {}
def _x():
    return xla.setdefault(cur[0], {"programs": 0, "compile_s": 0.0, "cache_hits": 0,
                                   "trace_s": 0.0, "lower_s": 0.0})
from jax import monitoring
def on_duration(event, secs, **kw):
    x = _x()
    if event == "/jax/core/compile/backend_compile_duration":
        x["programs"] += 1; x["compile_s"] += secs
    elif event == "/jax/core/compile/jaxpr_trace_duration":
        x["trace_s"] += secs
    elif event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
        x["lower_s"] += secs
def on_event(event, **kw):
    if event == "/jax/compilation_cache/cache_hits":
        _x()["cache_hits"] += 1
monitoring.register_event_duration_secs_listener(on_duration)
monitoring.register_event_listener(on_event)

import fishtrack.cli
import fishtrack.bench.recorder as recorder
charge()
orig = recorder.Recorder.measure
def measure(self, benchmark, impl, *a, **k):
    charge(); cur[0] = f"{benchmark}/{impl}"
    try:
        return orig(self, benchmark, impl, *a, **k)
    finally:
        charge(); cur[0] = f"{benchmark}/setup"
recorder.Recorder.measure = measure
cur[0] = "cli"
rc = fishtrack.cli.main(argv)
charge()
ru = resource.getrusage(resource.RUSAGE_SELF)
out = {"rc": rc, "steps": steps, "xla": xla, "total_cpu_s": time.process_time(),
       "user_s": ru.ru_utime, "sys_s": ru.ru_stime, "wall_s": time.time() - T_LAUNCH,
       "peak_rss_mib": ru.ru_maxrss / 1024}
with open(out_json, "w") as fh:
    json.dump(out, fh)
'''


def profile(cache: pathlib.Path, work: pathlib.Path, checkout: pathlib.Path, xla_flags: str | None,
            extra: list[str]) -> dict:
    prof_json = work / "profile.json"
    bench_json = work / "bench.json"
    env = {**os.environ, "PYTHONPATH": str(checkout), "JAX_COMPILATION_CACHE_DIR": str(cache),
           "PROFILE_T_LAUNCH": repr(time.time()), "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    if xla_flags:
        env["XLA_FLAGS"] = xla_flags
    load0 = os.getloadavg()[0]
    r = subprocess.run([sys.executable, "-c", CHILD, str(prof_json), "bench", "--quick", "--json",
                        str(bench_json), *extra], env=env, cwd=work, capture_output=True, text=True)
    if r.returncode != 0 or not prof_json.is_file():
        return {"rc": r.returncode, "error": r.stderr.strip().splitlines()[-8:]}
    p = json.loads(prof_json.read_text())
    p["load_average"] = f"{load0:.2f}..{os.getloadavg()[0]:.2f}"
    doc = json.loads(bench_json.read_text())
    p["bench_settings"] = doc["settings"]
    p["measurements"] = len(doc["measurements"])
    p["skipped"] = doc["skipped"]
    p["stdout_tail"] = r.stdout.strip().splitlines()[-3:]
    for s in p["steps"].values():
        s["cpu_s"], s["wall_s"] = round(s["cpu_s"], 3), round(s["wall_s"], 3)
    for x in p["xla"].values():
        for k in ("compile_s", "trace_s", "lower_s"):
            x[k] = round(x[k], 3)
    for k in ("total_cpu_s", "user_s", "sys_s", "wall_s", "peak_rss_mib"):
        p[k] = round(p[k], 2)
    p["xla_programs"] = sum(x["programs"] for x in p["xla"].values())
    p["cache_hits"] = sum(x["cache_hits"] for x in p["xla"].values())
    return p


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="cold,warm")
    ap.add_argument("--label", default="this")
    ap.add_argument("--checkout", type=pathlib.Path, default=REPO)
    ap.add_argument("--xla-flags", default=None, help="XLA_FLAGS for the child (default: none)")
    ap.add_argument("--extra", default="", help="more bench arguments, space-separated")
    ap.add_argument("--out", default="bench_quick_profile")
    args = ap.parse_args()
    results = REPO / "benchmarks" / "results" / f"{args.out}.json"
    doc = json.loads(results.read_text()) if results.is_file() else {}
    doc.setdefault("cases", {})
    work = pathlib.Path(tempfile.mkdtemp(prefix="profile_bench_quick_"))
    cache = work / "cache"
    try:
        for case in [c for c in args.cases.split(",") if c]:
            if case == "cold":
                shutil.rmtree(cache, ignore_errors=True)
            key = f"{args.label}_{case}"
            p = profile(cache, work, args.checkout, args.xla_flags, args.extra.split())
            p["conditions"] = (f"{case} compile cache, checkout {args.checkout}, XLA_FLAGS="
                               f"{args.xla_flags or '(none)'}, extra args {args.extra or '(none)'}")
            doc["cases"][key] = p
            print(key, json.dumps({k: p.get(k) for k in ("total_cpu_s", "wall_s", "xla_programs",
                                                         "cache_hits", "load_average", "error")}),
                  flush=True)
            results.write_text(json.dumps(doc, indent=2) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
