"""Where the test suite's time goes: a pytest plugin and its summary (docs/testing.md).

Per test (setup, call and teardown together; a module fixture counts in its first test): wall
seconds, CPU seconds of the process and of its waited-for children (``resource.getrusage``),
and JAX's own compile events (``jax.monitoring``: backend compiles, their seconds, tracing and
lowering seconds, persistent-cache hits). Each xdist worker appends JSON lines to
``$FISHTRACK_TEST_PROFILE/<worker>.jsonl`` (tests/conftest.py takes the hook in when that
variable is set). Under load compare CPU seconds and counts, not wall seconds (the compile
seconds are wall seconds too)::

    FISHTRACK_TEST_PROFILE=/tmp/prof nice -n 10 .venv/bin/python -m pytest -n 2 \\
        --dist loadfile -q -m "not slow"
    .venv/bin/python tests/_cpu_profile.py /tmp/prof        # the per-file table
"""

from __future__ import annotations

import collections
import glob
import json
import os
import resource
import sys
import time

import pytest

#: The pytest process that took the hook in first (its xdist workers inherit the variable): a
#: child pytest a test starts (tests/test_annotations.py, test_torch_skip_policy.py) records
#: nothing, as its CPU-s already count in that test's children.
_OWNER = "_FISHTRACK_TEST_PROFILE_OWNER"
os.environ.setdefault(_OWNER, str(os.getpid()))


def _records_here() -> bool:
    owner = os.environ[_OWNER]
    return owner == str(os.getpid()) or (
        "PYTEST_XDIST_WORKER" in os.environ and owner == str(os.getppid()))


_ACC = {"trace": 0.0, "lower": 0.0, "backend": 0.0, "n_backend": 0, "cache_hits": 0}
_REGISTERED: list[bool] = []


def _on_duration(event: str, duration: float, **_) -> None:
    if event.endswith("jaxpr_trace_duration"):
        _ACC["trace"] += duration
    elif event.endswith("jaxpr_to_mlir_module_duration"):
        _ACC["lower"] += duration
    elif event.endswith("backend_compile_duration"):
        _ACC["backend"] += duration
        _ACC["n_backend"] += 1


def _on_event(event: str, **_) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _ACC["cache_hits"] += 1


def _register() -> None:
    if not _REGISTERED:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        jax.monitoring.register_event_listener(_on_event)
        _REGISTERED.append(True)


def _cpu() -> tuple[float, float]:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    out = os.environ.get("FISHTRACK_TEST_PROFILE")
    if not out or not _records_here():
        yield
        return
    _register()
    before = dict(_ACC)
    t0, (s0, c0) = time.time(), _cpu()
    yield
    t1, (s1, c1) = time.time(), _cpu()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    rec = {"id": item.nodeid, "file": item.nodeid.split("::")[0], "worker": worker, "t0": t0,
           "wall": t1 - t0, "cpu_self": s1 - s0, "cpu_child": c1 - c0,
           **{k: _ACC[k] - before[k] for k in _ACC}}
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"{worker}.jsonl"), "a") as fh:
        fh.write(json.dumps(rec) + "\n")


def summary(folder: str, top: int = 40) -> str:
    recs = [json.loads(line) for path in glob.glob(os.path.join(folder, "*.jsonl")) for line in open(path)]
    by: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    workers: collections.Counter = collections.Counter()
    for r in recs:
        c = by[r["file"]]
        for k in ("wall", "cpu_self", "cpu_child", "backend", "trace", "lower", "n_backend", "cache_hits"):
            c[k] += r[k]
        c["n"] += 1
        workers[r["worker"]] += r["cpu_self"] + r["cpu_child"]
    lines = [f"{'file':44s} {'tests':>5s} {'CPU-s':>7s} {'child':>6s} {'compiles':>8s} {'hits':>5s} "
             f"{'compile wall-s':>14s} {'wall-s':>7s}"]
    total: collections.Counter = collections.Counter()
    for f, c in sorted(by.items(), key=lambda kv: -(kv[1]["cpu_self"] + kv[1]["cpu_child"])):
        total.update(c)
        if len(lines) <= top:
            lines.append(f"{f.removeprefix('tests/'):44s} {c['n']:5d} {c['cpu_self'] + c['cpu_child']:7.1f} "
                         f"{c['cpu_child']:6.1f} {c['n_backend']:8d} {c['cache_hits']:5d} "
                         f"{c['backend'] + c['trace'] + c['lower']:14.1f} {c['wall']:7.1f}")
    lines.append(f"{'all':44s} {total['n']:5d} {total['cpu_self'] + total['cpu_child']:7.1f} "
                 f"{total['cpu_child']:6.1f} {total['n_backend']:8d} {total['cache_hits']:5d} "
                 f"{total['backend'] + total['trace'] + total['lower']:14.1f} {total['wall']:7.1f}")
    lines.append("CPU-s per worker: " + ", ".join(f"{w} {v:.0f}" for w, v in sorted(workers.items())))
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 40))
