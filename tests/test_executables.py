"""The compiled-program cache (fishtrack_jax.executables): a hit runs the very binary a fresh
compile gives; a stale, foreign or corrupt artefact is refused with a log line and
recompiled; the folder can be turned off and is kept within its size bound."""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishtrack_jax import executables as ex

REPO = pathlib.Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class _Cfg:
    scale: float = 2.0
    power: int = 3


@functools.partial(jax.jit, static_argnames=("cfg",))
def _prog(x, y, cfg: _Cfg = _Cfg()):
    return {"a": jnp.sin(x) * cfg.scale + y ** cfg.power, "b": jnp.cumsum(x, axis=-1)}


X = np.linspace(-1.0, 1.0, 24, dtype=np.float32).reshape(2, 12)
Y = np.float32(0.5)


@pytest.fixture
def folder(tmp_path, monkeypatch):
    d = tmp_path / "exec"
    monkeypatch.setenv(ex.ENV_DIR, str(d))
    monkeypatch.delenv("FISHTRACK_EXECUTABLE_CACHE", raising=False)
    monkeypatch.delenv(ex.ENV_MAX_MB, raising=False)
    return d


def _fresh():
    """A new wrapper: an empty in-memory table, as in a second process."""
    return ex.persistent(_prog, "test_prog", ("cfg",))


def _equal(a, b):
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in ("a", "b"))


def test_a_hit_runs_the_same_binary_as_a_fresh_compile(folder):
    want = _prog(X, Y, cfg=_Cfg())
    before = ex.stats()
    first = _fresh()(X, Y, cfg=_Cfg())          # compiled, verified, written
    files = list(folder.glob("*.ftexec"))
    assert len(files) == 1 and files[0].name.startswith("test_prog-")
    second = _fresh()(X, y=Y, cfg=_Cfg())       # loaded from disk (an argument given by name)
    third = _fresh()(X, Y, _Cfg())              # and the static by position
    after = ex.stats()
    assert after["compiled"] - before["compiled"] == 1
    assert after["loaded"] - before["loaded"] == 2
    assert _equal(first, want) and _equal(second, want) and _equal(third, want)
    # Another static value or shape is another program, not the stored one.
    other = _fresh()(X, Y, cfg=_Cfg(scale=3.0))
    assert _equal(other, _prog(X, Y, cfg=_Cfg(scale=3.0)))
    assert len(list(folder.glob("*.ftexec"))) == 2


def _stored(folder) -> pathlib.Path:
    _fresh()(X, Y, cfg=_Cfg())
    (path,) = folder.glob("*.ftexec")
    return path


def _refused_then_recompiled(path, caplog, why):
    before = ex.stats()
    with caplog.at_level(logging.WARNING, logger="fishtrack.executables"):
        out = _fresh()(X, Y, cfg=_Cfg())
    after = ex.stats()
    assert _equal(out, _prog(X, Y, cfg=_Cfg()))
    assert after["refused"] - before["refused"] == 1 and after["compiled"] - before["compiled"] == 1
    msgs = [r.getMessage() for r in caplog.records if r.name == "fishtrack.executables"]
    assert any(str(path) in m and why in m and "compiling afresh" in m for m in msgs), msgs
    # The file was rewritten whole: the next process loads it.
    before = ex.stats()
    _fresh()(X, Y, cfg=_Cfg())
    assert ex.stats()["loaded"] - before["loaded"] == 1


def test_flipped_payload_bytes_are_refused_and_recompiled(folder, caplog):
    path = _stored(folder)
    blob = bytearray(path.read_bytes())
    for i in range(len(blob) - 40, len(blob) - 20):
        blob[i] ^= 0xFF
    path.write_bytes(bytes(blob))
    _refused_then_recompiled(path, caplog, "checksum mismatch")


def test_a_file_that_is_not_ours_is_refused(folder, caplog):
    path = _stored(folder)
    path.write_bytes(b"not an executable at all")
    _refused_then_recompiled(path, caplog, "bad magic")


def test_an_artefact_stored_for_another_version_is_refused(folder, caplog):
    path = _stored(folder)
    blob = path.read_bytes()
    magic = len(ex._MAGIC)
    n = int.from_bytes(blob[magic:magic + 4], "little")
    header = json.loads(blob[magic + 4:magic + 4 + n])
    key = json.loads(header["key"])
    key["jaxlib"] = "0.0.1"  # as if another jaxlib had written this file under this name
    header["key"] = json.dumps(key, sort_keys=True)
    new = json.dumps(header).encode()
    path.write_bytes(ex._MAGIC + len(new).to_bytes(4, "little") + new + blob[magic + 4 + n:])
    _refused_then_recompiled(path, caplog, "stale")


def test_the_key_covers_versions_code_machine_and_flags(folder, monkeypatch):
    env = ex._environment()
    assert {"fishtrack", "jax", "jaxlib", "code_sha256", "cpu", "xla_flags", "platform"} <= set(env)
    _stored(folder)
    monkeypatch.setattr(ex, "_environment", lambda: {**env, "code_sha256": "0" * 64})
    before = ex.stats()
    _fresh()(X, Y, cfg=_Cfg())  # other code: another file, the old one not used
    assert ex.stats()["compiled"] - before["compiled"] == 1
    assert len(list(folder.glob("*.ftexec"))) == 2


def test_off_unless_a_folder_is_named_and_turned_off_by_the_switch(tmp_path, monkeypatch, folder):
    monkeypatch.setenv("FISHTRACK_EXECUTABLE_CACHE", "0")
    assert ex.cache_dir() is None
    _fresh()(X, Y, cfg=_Cfg())
    assert not folder.exists()
    monkeypatch.delenv("FISHTRACK_EXECUTABLE_CACHE")
    monkeypatch.delenv(ex.ENV_DIR)
    assert ex.cache_dir() is None


def test_the_folder_is_kept_within_its_size_bound(folder, monkeypatch):
    path = _stored(folder)
    size = path.stat().st_size
    os.utime(path, (1, 1))  # the oldest
    monkeypatch.setenv(ex.ENV_MAX_MB, str(1.5 * size / 2**20))
    _fresh()(X, Y, cfg=_Cfg(scale=5.0))
    names = sorted(p.name for p in folder.glob("*.ftexec"))
    assert len(names) == 1 and path.name not in names  # the older one went
    monkeypatch.setenv(ex.ENV_MAX_MB, str(0.5 * size / 2**20))  # a program over the bound
    _fresh()(X, Y, cfg=_Cfg(scale=7.0))
    assert len(list(folder.glob("*.ftexec"))) == 1
    monkeypatch.setenv(ex.ENV_MAX_MB, "lots")
    with pytest.raises(ValueError, match="FISHTRACK_EXECUTABLE_CACHE_MAX_MB must be a number"):
        ex._max_bytes()


def test_inside_another_trace_it_is_the_plain_jit(folder):
    wrapped = _fresh()
    out = jax.jit(lambda x: wrapped(x, Y, cfg=_Cfg())["a"])(X)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(_prog(X, Y, cfg=_Cfg())["a"]))
    assert not folder.exists()


def test_the_command_line_names_the_folder(tmp_path):
    """``fishtrack`` sets the folder beside (inside) the JAX cache folder; --no-compile-cache
    turns it off."""
    code = ("import os, fishtrack.cli as c; c._use_compile_cache({on}); "
            "print(os.environ.get('FISHTRACK_EXECUTABLE_CACHE_DIR'), os.environ.get('FISHTRACK_EXECUTABLE_CACHE'))")
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHTRACK_EXECUTABLE")}
    env.update(JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jaxc"), PYTHONPATH=str(REPO))
    on = subprocess.run([sys.executable, "-c", code.format(on=True)], env=env, capture_output=True,
                        text=True, check=True).stdout.split()
    assert on == [str(tmp_path / "jaxc" / "fishtrack-executables"), "None"]
    off = subprocess.run([sys.executable, "-c", code.format(on=False)], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert off[1] == "0"


@pytest.mark.slow
def test_a_second_process_gives_the_gabor_and_sift_outputs_of_a_fresh_compile(tmp_path):
    """Three processes: cache off, cache filled, cache loaded; the features and SIFT outputs
    are the same bytes. The test run's JAX cache (conftest) holds the programs after the
    first, so the second's executables would come from JAX's cache — which re-serialise into
    ones that fail to run in another process — unless that compile bypasses it, as it must."""
    code = r'''
import sys, numpy as np
from fishtrack import backends
from fishtrack.bench import inputs
from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.config.features import FeatureConfig
from fishtrack_jax import executables as ex
be = backends.get("jax")
kp = be.detect_and_compute(inputs.gray_frames((96, 64), 2), SiftConfig.opencv_matched(), 256)
obs = be.extract_features(inputs.rgb_frames((96, 64), 2), FeatureConfig.tuned())
np.savez(sys.argv[1], d=kp.descriptors, xy=kp.xy, v=kp.valid, p=obs.position_xy, ov=obs.valid)
print(ex.stats()["compiled"], ex.stats()["loaded"])
'''
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHTRACK_EXECUTABLE")}
    env["PYTHONPATH"] = str(REPO)
    runs = {}
    for name, extra in (("off", {}), ("fill", {ex.ENV_DIR: str(tmp_path / "x")}),
                        ("load", {ex.ENV_DIR: str(tmp_path / "x")})):
        r = subprocess.run([sys.executable, "-c", code, str(tmp_path / f"{name}.npz")],
                           env={**env, **extra}, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        runs[name] = r.stdout.split()
    assert runs["off"] == ["0", "0"] and runs["fill"] == ["2", "0"] and runs["load"] == ["0", "2"]
    ref = np.load(tmp_path / "off.npz")
    for name in ("fill", "load"):
        got = np.load(tmp_path / f"{name}.npz")
        for k in ref.files:
            assert np.array_equal(ref[k], got[k]), (name, k)


@functools.partial(jax.jit, static_argnames=("steps", "fn"))
def _carry_prog(x, *, carry, steps: int = 2, fn=None):
    y = x
    for _ in range(steps):
        y = y * 0.5 + carry
    return y, carry + 1.0


def test_keyword_only_arguments_and_statics_from_jit(folder):
    """A keyword-only dynamic argument (the chunked EKF's ``carry``) is passed by name to the
    stored program; the statics come from ``jax.jit`` itself, so one left out of the call's
    names still keys the program (steps=2 and steps=3 are two files, not one reused)."""
    want = _carry_prog(X, carry=Y, steps=2)
    for steps in (2, 2, 3):
        got = ex.persistent(_carry_prog, "test_carry")(X, carry=Y, steps=steps)
        ref = _carry_prog(X, carry=Y, steps=steps)
        assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(got, ref))
    assert len(list(folder.glob("test_carry-*.ftexec"))) == 2
    assert np.array_equal(np.asarray(ex.persistent(_carry_prog, "test_carry")(X, carry=Y)[0]),
                          np.asarray(want[0]))


def test_a_static_whose_repr_is_an_address_is_never_kept(folder):
    """A function as a static argument: its repr names an address, another in every process,
    so it keys nothing: a plain jit call, no file."""
    def fn():  # repr "<function ...fn at 0x...>"
        return None

    got = ex.persistent(_carry_prog, "test_addr")(X, carry=Y, fn=fn)
    assert np.array_equal(np.asarray(got[0]), np.asarray(_carry_prog(X, carry=Y, fn=fn)[0]))
    assert not (folder.exists() and list(folder.glob("test_addr-*.ftexec")))


_CHILD = r'''
import os, sys
import jax, jax.numpy as jnp, numpy as np
from fishtrack_jax import executables as ex

@jax.jit
def solve(a, b):  # a LAPACK call on a CPU (getrf/getrs)
    return jnp.linalg.solve(a, b)

a = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]], np.float32)
b = np.array([1.0, 2.0, 3.0], np.float32)
x = np.asarray(ex.persistent(solve, "test_lapack")(a, b))
print(len(jax.devices()), ex.stats()["compiled"], ex.stats()["loaded"], x.tobytes().hex())
'''


def test_a_stored_program_that_calls_lapack_runs_in_a_fresh_process_of_two_devices(tmp_path):
    """Two processes with two CPU devices: the first compiles and stores a one-device program
    that calls LAPACK, the second loads it and runs it first thing. Before the fix the second
    crashed (JAX spread the program over both devices and refused the call; with that fixed,
    LAPACK's kernels, bound only when a linear-algebra op is lowered, were unbound: a
    segfault). The values are those of a process with the cache off."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHTRACK_EXECUTABLE")}
    env.update(PYTHONPATH=str(REPO), JAX_NUM_CPU_DEVICES="2")
    out = []
    for extra in ({}, {ex.ENV_DIR: str(tmp_path / "x")}, {ex.ENV_DIR: str(tmp_path / "x")}):
        r = subprocess.run([sys.executable, "-c", _CHILD], env={**env, **extra},
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
        out.append(r.stdout.split())
    assert [o[:3] for o in out] == [["2", "0", "0"], ["2", "1", "0"], ["2", "0", "1"]]
    assert out[0][3] == out[1][3] == out[2][3]


_ENV_AT_IMPORT = os.environ.get("FISHTRACK_EXECUTABLE_CACHE_DIR")


def test_an_in_process_cli_call_sets_the_folder_for_its_own_test(tmp_path, monkeypatch):
    """The first of a pair (pytest runs a file's tests in order): the command line's set-up
    names the folder in this process..."""
    import fishtrack.cli as cli

    monkeypatch.setenv("FISHTRACK_COMPILE_CACHE", "1")
    # The two variables are not monkeypatched: the conftest's autouse fixture must undo what
    # the CLI sets itself.
    os.environ.pop("FISHTRACK_EXECUTABLE_CACHE", None)
    cli._use_compile_cache(True)
    assert os.environ.get("FISHTRACK_EXECUTABLE_CACHE_DIR")


def test_the_next_test_does_not_inherit_the_command_lines_folder():
    """...and the conftest gives the next test the environment from before it."""
    assert os.environ.get("FISHTRACK_EXECUTABLE_CACHE_DIR") == _ENV_AT_IMPORT
