"""``fishtrack bench``: runs from an installed package, its JSON validates, ratios come from the run."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import jsonschema
import pytest

from fishtrack.bench import SCHEMA_PATH, Settings, ratios, validate
from fishtrack.bench import report

REPO = pathlib.Path(__file__).resolve().parents[1]


def _m(bench, impl, role, size, batch, thr, device="cpu"):
    return {"benchmark": bench, "impl": impl, "role": role, "device": device, "size": list(size),
            "batch": batch, "unit": "frames/s", "throughput": thr, "first_call_s": 1.0,
            "median_s": batch / thr, "min_s": batch / thr, "repeats": 1}


def test_ratios_pair_each_of_ours_with_the_peer_of_the_same_input():
    ms = [_m("sift", "opencv", "peer", (320, 240), 1, 100.0), _m("sift", "opencv", "peer", (640, 480), 1, 25.0),
          _m("sift", "fishtrack-jax", "ours", (320, 240), 1, 50.0),
          _m("sift", "fishtrack-jax", "ours", (640, 480), 1, 50.0),
          _m("sift", "fishtrack-jax", "ours", (640, 480), 16, 80.0),  # no peer at batch 16: no ratio
          _m("gabor", "opencv", "peer", (320, 240), 1, 10.0)]
    rs = ratios(ms)
    assert [(r["size"], r["ratio"]) for r in rs] == [([320, 240], 0.5), ([640, 480], 2.0)]
    assert all(r["peer"] == "opencv" and r["benchmark"] == "sift" for r in rs)


@pytest.mark.parametrize("kwargs, message", [
    ({"device": "tpu"}, "device must be"),
    ({"sizes": ((8, 8),)}, "at least 16 px"),
    ({"batches": (0,)}, "batches must be positive"),
    ({"repeats": 0}, "repeats must be at least 1"),
])
def test_settings_reject_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Settings(names=("sift",), **kwargs)


def test_unknown_benchmark_is_named():
    from fishtrack.bench import run

    with pytest.raises(ValueError, match=r"unknown benchmark\(s\) \['nope'\]"):
        run(Settings(names=("nope",)))


def test_schema_rejects_a_document_without_the_machine():
    doc = {"schema_version": 1, "settings": {}, "measurements": [], "ratios": [], "skipped": []}
    with pytest.raises(jsonschema.ValidationError, match="machine"):
        validate(doc)


def test_gpu_device_without_an_accelerator_is_a_clear_error():
    from fishtrack.bench.cases import devices_for
    from fishtrack.bench.machine import accelerators

    if accelerators():
        pytest.skip("this machine has an accelerator")
    with pytest.raises(RuntimeError, match="neither JAX nor torch sees an accelerator"):
        devices_for("gpu")


def test_quick_suite_from_a_fresh_install_validates(tmp_path):
    """Install the package (not the source tree) into a folder, run every benchmark at a tiny
    size from elsewhere, and check the JSON and the ratios against its own measurements."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(REPO)], check=True, capture_output=True, timeout=300)
    assert (target / "fishtrack" / "bench" / "schema.json").exists(), "schema.json not shipped"
    out = tmp_path / "bench.json"
    png = tmp_path / "bench.png"
    env = {**os.environ, "PYTHONPATH": str(target)}
    proc = subprocess.run([sys.executable, "-m", "fishtrack", "bench", "--quick", "--json", str(out),
                           "--plot", str(png)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    jsonschema.validate(doc, json.loads(SCHEMA_PATH.read_text()))
    import fishtrack.bench.cases as cases

    assert set(doc["settings"]["names"]) == set(cases.CASES)
    # Every benchmark measured ours and a peer, and nothing was skipped for an error.
    errors = [s for s in doc["skipped"] if s["impl"] == "*"]
    assert not errors, errors
    for name in cases.CASES:
        roles = {m["role"] for m in doc["measurements"] if m["benchmark"] == name}
        assert roles == {"ours", "peer"}, (name, roles)
    # Each ratio is the quotient of two measurements of this very run.
    by = {(m["benchmark"], m["impl"], m["device"], tuple(m["size"]), m["batch"]): m["throughput"]
          for m in doc["measurements"]}
    for r in doc["ratios"]:
        ours = by[(r["benchmark"], r["ours"], r["device"], tuple(r["size"]), r["batch"])]
        peer = by[(r["benchmark"], r["peer"], "cpu", tuple(r["size"]), r["batch"])]
        assert r["ratio"] == pytest.approx(ours / peer, rel=1e-12)
    assert png.stat().st_size > 1000
    assert "ratio vs peer" in proc.stdout
    # It says what it is: a smoke test at XLA level 0, figures not to compare.
    assert doc["settings"]["quick"] and "xla_backend_optimization_level=0" in doc["settings"]["xla_flags"]
    assert "smoke test" in doc["settings"]["quick_note"] and doc["settings"]["omp_num_threads"]
    assert "NOTE: --quick is a smoke test" in proc.stdout
    # Only the listed compile-heavy backends are left out, each benchmark still ran ours once.
    quick_skips = [s for s in doc["skipped"] if s["reason"].startswith("--quick:")]
    assert {s["benchmark"] for s in quick_skips} <= set(cases.QUICK_ONE_BACKEND)
    assert report.table(doc).count("\n") >= len(doc["measurements"])
    # The same result reported again without running anything: the README's Markdown table.
    md = tmp_path / "bench.md"
    proc = subprocess.run([sys.executable, "-m", "fishtrack", "bench", "--from-json", str(out),
                           "--markdown", str(md)], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [line for line in md.read_text().splitlines() if line.startswith("| ") and "--quick`" in line]
    assert {r.split(" | ")[0][2:] for r in rows} == set(cases.CASES)


def test_quick_runs_the_compile_heavy_benchmarks_on_one_backend():
    from fishtrack.bench import Recorder
    from fishtrack.bench.cases import _backends, _backends_for, devices_for

    cpu = devices_for("cpu")[0]
    full = Recorder(Settings(names=("features",)), progress=lambda m: None)
    loaded = [n for n, _ in _backends(full, "features", cpu)]  # torch too, where installed
    rec = Recorder(Settings.quick_settings(("features", "sift", "tracker", "gabor")), progress=lambda m: None)
    want = ["torch"] if "torch" in loaded else ["jax"]
    for name in ("features", "sift", "tracker"):
        assert [n for n, _ in _backends_for(rec, name, cpu)] == want, name
    assert [n for n, _ in _backends_for(rec, "gabor", cpu)] == loaded  # not cut
    skipped = [s for s in rec.skipped if s["reason"].startswith("--quick:")]
    assert [s["benchmark"] for s in skipped] == (["features", "sift", "tracker"] if len(loaded) > 1 else [])
    assert [n for n, _ in _backends_for(full, "features", cpu)] == loaded  # not cut without --quick


@pytest.mark.parametrize("flags, want", [
    ("", "--xla_backend_optimization_level=0"),
    ("--xla_cpu_enable_fast_math=false", "--xla_cpu_enable_fast_math=false --xla_backend_optimization_level=0"),
    ("--xla_backend_optimization_level=2", "--xla_backend_optimization_level=2"),  # the user's level wins
])
def test_quick_compiles_at_level_0_unless_the_user_chose_a_level(flags, want):
    code = ("import os; os.environ['XLA_FLAGS'] = os.environ.get('FLAGS_IN', ''); "
            "from fishtrack.cli.bench import _quick_compiles; _quick_compiles(); "
            "print(os.environ['OMP_NUM_THREADS']); print(os.environ['XLA_FLAGS'])")
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    env.update(FLAGS_IN=flags, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines() == ["1", want]


def _doc(measurements, settings=None):
    from fishtrack.bench.machine import machine_info

    return {"schema_version": 1, "machine": machine_info(),
            "settings": settings or {"device": "cpu", "repeats": 3, "quick": False},
            "measurements": measurements, "ratios": ratios(measurements), "skipped": []}


def test_markdown_has_a_row_per_input_with_the_ratio_and_the_command_that_remeasures_it():
    doc = _doc([_m("sift", "opencv", "peer", (640, 480), 16, 20.0),
                _m("sift", "fishtrack-jax", "ours", (640, 480), 16, 10.0),
                _m("sift", "fishtrack-torch", "ours", (640, 480), 16, 5.0),
                _m("sonar", "opencv", "peer", (304, 208), 16, 400.0),
                _m("sonar", "fishtrack-jax", "ours", (304, 208), 16, 800.0),
                _m("tracker", "opencv-MIL", "peer", (640, 360), 1, 40.0),
                _m("tracker", "fishtrack-jax", "ours", (640, 360), 1, 50.0)])
    rows = [r for r in report.markdown(doc).splitlines() if r.startswith("| ") and "`" in r]
    assert len(rows) == 3
    sift, sonar, tracker = rows
    assert "| sift | 640×480 | 16 | jax 10, torch 5 frames/s | opencv 20 |" in sift
    assert "jax 0.50× opencv; torch 0.25× opencv" in sift
    assert sift.endswith("`fishtrack bench sift --sizes 640x480 --batch 16` |")
    # the sonar case's scans have a fixed size, the tracker runs at batch 1 only
    assert sonar.endswith("`fishtrack bench sonar --batch 16` |") and "2.00× opencv" in sonar
    assert tracker.endswith("`fishtrack bench tracker --sizes 640x360` |")
    assert report.markdown(doc).startswith("`fishtrack bench` on ")
    # other repeats and a GPU run say so in the command
    doc["settings"] = {"device": "all", "repeats": 5, "quick": False}
    assert report.reproduce_command(doc, "gabor", (320, 240), 8) == \
        "fishtrack bench gabor --sizes 320x240 --batch 8 --device all --repeats 5"


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("{not json", "not JSON"),
    ('{"schema_version": 1}', "not a fishtrack bench result"),
])
def test_from_json_names_the_file_and_what_is_wrong(tmp_path, content, message):
    import argparse

    from fishtrack.cli.bench import run as bench_cli

    path = tmp_path / "result.json"
    if content is not None:
        path.write_text(content)
    args = argparse.Namespace(quick=False, list=False, from_json=path, markdown=tmp_path / "t.md",
                              plot=None, json=None)
    with pytest.raises(SystemExit, match=f"--from-json: {path}: {message}"):
        bench_cli(args)
    assert not (tmp_path / "t.md").exists()
