"""Compiled programs kept on disk between processes, so a warm process starts at once.

JAX's persistent compilation cache skips XLA's compile, but each process still traces and
lowers every jitted function to compute that cache's key (≈ 2–3 CPU-s for the SIFT detector
on the 2-core CPU, ≈ 1 s for the Gabor feature path: docs/batch.md "Start-up"). This module
keeps the *compiled executable itself* (``jax.experimental.serialize_executable``) under a
key made of everything that decides the binary, so a second process loads it and calls it
without tracing, lowering or compiling:

- the function (module and name), the shapes, dtypes, weak types and shardings of its array
  arguments, the argument tree, and the ``repr`` of each static argument (the frozen configs);
- the SHA-256 of every ``.py`` file of ``fishtrack_jax`` and ``fishtrack.core`` — all the code
  a backend may import, so any edit of it is another key —, the versions of fishtrack, JAX
  and jaxlib;
- the platform and its version, the devices, the CPU (model and instruction-set flags),
  ``XLA_FLAGS`` and the JAX settings that change a lowering (x64, matmul precision).

A file whose bytes do not match its stored SHA-256, whose stored key is not the key asked
for, or that JAX cannot load is never run: it is logged (``fishtrack.executables``, one line
naming the file and why), compiled afresh and overwritten. Files are written to a temporary
name and renamed; the folder is kept under a size (oldest-used files removed first).

Off unless ``FISHTRACK_EXECUTABLE_CACHE_DIR`` names a folder — the command line sets it to
``$XDG_CACHE_HOME/fishtrack/executables`` (``--no-compile-cache``,
``FISHTRACK_COMPILE_CACHE=0`` or ``FISHTRACK_EXECUTABLE_CACHE=0`` turn it off);
``FISHTRACK_EXECUTABLE_CACHE_MAX_MB`` bounds its size (default 512). A library user opts in
by setting the variable; nothing here flips a process-wide JAX switch.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import io
import json
import logging
import os
import pathlib
import pickle
import struct
import tempfile
import threading
from collections.abc import Callable
from typing import Any

import jax

__all__ = ["ENV_DIR", "ENV_MAX_MB", "cache_dir", "persistent", "stats"]

log = logging.getLogger("fishtrack.executables")

#: The folder (unset or empty: off).
ENV_DIR = "FISHTRACK_EXECUTABLE_CACHE_DIR"
#: The folder's size bound in MiB.
ENV_MAX_MB = "FISHTRACK_EXECUTABLE_CACHE_MAX_MB"
_MAGIC = b"FTEXEC1\n"
_SUFFIX = ".ftexec"

#: Counts of this process: loaded from disk, compiled (and written), refused artefacts.
_STATS = {"loaded": 0, "compiled": 0, "refused": 0, "evicted": 0}
_LOCK = threading.RLock()


def stats() -> dict[str, int]:
    """This process's counts: programs loaded from disk, compiled, refused, evicted."""
    return dict(_STATS)


def cache_dir() -> pathlib.Path | None:
    """The folder in use, or None when the cache is off."""
    if os.environ.get("FISHTRACK_EXECUTABLE_CACHE", "1") == "0":
        return None
    d = os.environ.get(ENV_DIR, "")
    return pathlib.Path(d) if d else None


def _max_bytes() -> int:
    try:
        return int(float(os.environ.get(ENV_MAX_MB, "512")) * 2**20)
    except ValueError:
        raise ValueError(f"{ENV_MAX_MB} must be a number of MiB, got "
                         f"{os.environ.get(ENV_MAX_MB)!r}") from None


@functools.lru_cache(maxsize=1)
def _code_hash() -> str:
    """SHA-256 over the sources a program can be traced from (paths and bytes), once a process:
    ``fishtrack_jax`` and ``fishtrack.core``, the only code a backend may import
    (tests/test_import_graph.py), so an edit of the application or the CLI keeps the key."""
    import fishtrack.core

    h = hashlib.sha256()
    for pkg in (pathlib.Path(fishtrack.core.__file__).parent, pathlib.Path(__file__).parent):
        for path in sorted(pkg.rglob("*.py")):
            h.update(str(path.relative_to(pkg.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def _cpu() -> str:
    model, flags = "", ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name") and not model:
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = " ".join(sorted(line.split(":", 1)[1].split()))
                if model and flags:
                    break
    except OSError:
        import platform

        model = platform.processor() or platform.machine()
    return f"{model} | {flags}"


@functools.lru_cache(maxsize=1)
def _environment() -> dict[str, Any]:
    """What decides a binary besides the program: versions, code, machine, flags."""
    import importlib.metadata

    import jaxlib

    try:
        version = importlib.metadata.version("fishtrack")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    try:
        import jax.extend.backend

        platform_version = jax.extend.backend.get_backend().platform_version
    except Exception:  # noqa: BLE001 - older JAX: the versions above still key it
        platform_version = ""
    devices = jax.devices()
    return {
        "fishtrack": version, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
        "code_sha256": _code_hash(), "cpu": _cpu(),
        "platform": devices[0].platform,
        "platform_version": platform_version,
        "devices": [f"{d.platform}:{d.id}:{getattr(d, 'device_kind', '')}" for d in devices],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "x64": bool(jax.config.jax_enable_x64),
        "matmul_precision": str(jax.config.jax_default_matmul_precision),
    }


def _leaf_key(x: Any) -> tuple:
    aval = jax.typeof(x) if hasattr(jax, "typeof") else jax.core.get_aval(x)
    sharding = "uncommitted"
    if isinstance(x, jax.Array) and getattr(x, "committed", False):
        sharding = str(x.sharding)
    return (tuple(aval.shape), str(aval.dtype), bool(getattr(aval, "weak_type", False)), sharding)


def persistent(jitted: Callable, name: str, static_argnames: tuple[str, ...] | None = None) -> Callable:
    """``jitted`` (a ``jax.jit`` function) whose compiled programs are kept on disk.

    Called exactly as ``jitted``; with the cache off it *is* a call of ``jitted``. The static
    arguments must be named in ``static_argnames`` (as given to ``jax.jit``) and have a
    ``repr`` that determines them (frozen dataclasses, numbers, strings, tuples of them); a
    call whose static ``repr`` is summarised ("...") or names an object's address (a function
    or a class instance without a value ``repr``: "at 0x…") is a plain call of ``jitted``,
    never kept. The others may be positional-or-keyword or keyword-only parameters (they are
    passed to the compiled program as they are to ``jitted``: by position, or by name for the
    keyword-only ones); no ``*args`` or ``**kwargs``. ``static_argnames``: None takes them from
    the ``jax.jit`` function itself; where JAX tells them, its list is used whatever is given
    (a static argument left out of the key would let one value's program stand in for
    another's)."""
    sig = inspect.signature(inspect.unwrap(jitted))
    statics = _static_names(jitted, sig, static_argnames)
    keyword_only = {k for k, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY}
    memo: dict[Any, Any] = {}

    @functools.wraps(jitted)
    def call(*args, **kwargs):
        folder = cache_dir()
        if folder is None:
            return jitted(*args, **kwargs)
        bound = sig.bind(*args, **kwargs)
        bound.apply_defaults()
        static_vals = tuple((k, bound.arguments[k]) for k in statics)
        dynamic = _Dynamic([v for k, v in bound.arguments.items()
                            if k not in statics and k not in keyword_only],
                           {k: v for k, v in bound.arguments.items()
                            if k not in statics and k in keyword_only})
        leaves, tree = jax.tree_util.tree_flatten(dynamic.tree())
        if any(isinstance(x, jax.core.Tracer) for x in leaves):  # inside another trace
            return jitted(*args, **kwargs)
        try:
            mkey = (static_vals, tuple(_leaf_key(x) for x in leaves), tree)
            hash(mkey)
        except TypeError:  # an unhashable static: no caching, as jit would refuse it anyway
            return jitted(*args, **kwargs)
        compiled = memo.get(mkey)
        if compiled is not None:
            return dynamic.run(compiled)
        if any(_unkeyable(repr(v)) for _, v in static_vals):  # such a repr keys nothing
            return jitted(*args, **kwargs)
        compiled, path = _load_or_compile(folder, name, jitted, dynamic, static_vals, mkey)
        if path is not None:  # loaded from disk: its first run is watched
            try:
                out = dynamic.run(compiled)
            except Exception as exc:  # noqa: BLE001 - a bad artefact: refused, compiled afresh
                _refuse(path, f"its first run failed: {type(exc).__name__}: {exc}")
                path.unlink(missing_ok=True)
                compiled, _ = _load_or_compile(folder, name, jitted, dynamic, static_vals, mkey,
                                               load=False)
                out = dynamic.run(compiled)
            memo[mkey] = compiled
            return out
        memo[mkey] = compiled
        return dynamic.run(compiled)

    call.uncached = jitted  # type: ignore[attr-defined]
    for attr in ("_cache_size", "clear_cache", "lower", "eval_shape", "trace"):  # jit's own
        if hasattr(jitted, attr):
            setattr(call, attr, getattr(jitted, attr))
    return call


def _static_names(jitted, sig: inspect.Signature, given: tuple[str, ...] | None) -> tuple[str, ...]:
    info = getattr(jitted, "_jit_info", None)  # JAX's record of jit's static arguments
    names = list(given or ())
    if info is not None:
        params = list(sig.parameters)
        names = list(getattr(info, "static_argnames", ()) or ())
        names += [params[i] for i in (getattr(info, "static_argnums", ()) or ())
                  if i < len(params) and params[i] not in names]
    elif given is None:
        raise ValueError(f"persistent({jitted!r}): name its static arguments (static_argnames)")
    return tuple(n for n in sig.parameters if n in names)


def _unkeyable(text: str) -> bool:
    """Whether a static argument's ``repr`` fails to determine it: summarised, or an address."""
    return "..." in text or " at 0x" in text


class _Dynamic:
    """A call's dynamic arguments: the positional ones (in the signature's order) and the
    keyword-only ones, as the compiled program is lowered with and called with."""

    __slots__ = ("pos", "kw")

    def __init__(self, pos: list, kw: dict[str, Any]):
        self.pos, self.kw = pos, kw

    def tree(self) -> Any:
        # a call without keyword-only arguments keys as before they were allowed
        return self.pos if not self.kw else (self.pos, self.kw)

    def run(self, compiled):
        return compiled(*self.pos, **self.kw)

    def lower(self, jitted, statics: dict[str, Any]):
        return jitted.lower(*self.pos, **self.kw, **statics)


def _disk_key(name: str, mkey: tuple) -> dict[str, Any]:
    static_vals, leaves, tree = mkey
    return {"name": name, "statics": [[k, repr(v)] for k, v in static_vals],
            "args": [list(leaf) for leaf in leaves], "tree": str(tree), **_environment()}


def _load_or_compile(folder: pathlib.Path, name: str, jitted, dynamic: _Dynamic, static_vals: tuple,
                     mkey, load: bool = True):
    """(executable, the file it was loaded from or None when compiled here). It is lowered
    with the dynamic arguments by position and the static ones by name — the way it is then
    called (``compiled(*positional, **keyword_only)``), whatever the caller's mix."""
    key = _disk_key(name, mkey)
    key_json = json.dumps(key, sort_keys=True)
    digest = hashlib.sha256(key_json.encode()).hexdigest()
    path = folder / f"{name}-{digest[:32]}{_SUFFIX}"
    compiled = _read(path, key_json) if load else None
    if compiled is not None:
        with _LOCK:
            _STATS["loaded"] += 1
        return compiled, path
    compiled = _fresh_compile(dynamic.lower(jitted, dict(static_vals)))
    with _LOCK:
        _STATS["compiled"] += 1
    try:
        _write(path, key_json, compiled, dynamic)
    except Exception as exc:  # noqa: BLE001 - a cache that cannot be written costs only speed
        log.warning("fishtrack: compiled-program cache: not kept %s (%s: %s)", path,
                    type(exc).__name__, exc)
    return compiled, None


def _fresh_compile(lowered):
    """``lowered.compile()`` with JAX's own persistent cache bypassed: an executable JAX loaded
    from that cache serialises into one that fails to run ("Function … not found"), so the
    one kept here is always compiled in this process."""
    try:  # JAX internals: where they are missing, a plain compile (and _write's check decides)
        from jax._src import compilation_cache
        from jax._src import config as jax_config

        switch = jax_config.enable_compilation_cache
        reset = compilation_cache.reset_cache
    except (ImportError, AttributeError):
        return lowered.compile()
    try:
        with _LOCK, switch(False):
            reset()  # it memoises "in use" at the first compile
            return lowered.compile()
    finally:
        reset()


def _refuse(path: pathlib.Path, why: str) -> None:
    with _LOCK:
        _STATS["refused"] += 1
    log.warning("fishtrack: compiled-program cache: refused %s (%s); compiling afresh", path, why)


@functools.lru_cache(maxsize=1)
def _init_host_kernels() -> None:
    """Make ready the host kernels a stored program may call, as lowering would have: jaxlib's
    LAPACK functions (``jnp.linalg`` on a CPU: the pose fits, the EKF's solves) are bound only
    when a linear-algebra op is first lowered in the process, so a loaded program calling one
    before that calls a null function (a segfault, seen in the EKF and the pose programs)."""
    try:
        from jaxlib import lapack

        lapack._lapack.initialize()
    except (ImportError, AttributeError):  # another jaxlib: its own lowering path decides
        pass


def _read(path: pathlib.Path, key_json: str):
    """The executable stored at ``path`` if it is whole and for this very key, else None."""
    from jax.experimental import serialize_executable

    _init_host_kernels()

    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        _refuse(path, f"unreadable: {exc}")
        return None
    head = len(_MAGIC) + 4
    if len(blob) < head or not blob.startswith(_MAGIC):
        _refuse(path, "not a fishtrack executable file (bad magic)")
        return None
    (n,) = struct.unpack("<I", blob[len(_MAGIC):head])
    try:
        header = json.loads(blob[head:head + n])
        payload = blob[head + n:]
    except ValueError:
        _refuse(path, "corrupt header")
        return None
    if not isinstance(header, dict) or header.get("key") != key_json:
        _refuse(path, "stale: stored for another key (version, code, machine or flags)")
        return None
    if header.get("payload_sha256") != hashlib.sha256(payload).hexdigest():
        _refuse(path, "corrupt: payload checksum mismatch")
        return None
    try:
        serialized, in_tree, out_tree = pickle.loads(payload)
        compiled = serialize_executable.deserialize_and_load(
            serialized, in_tree, out_tree, execution_devices=_devices(header.get("devices")))
    except Exception as exc:  # noqa: BLE001 - whatever JAX says, the artefact is not run
        _refuse(path, f"JAX could not load it: {type(exc).__name__}: {exc}")
        return None
    try:
        os.utime(path)  # most recently used: evicted last
    except OSError:
        pass
    return compiled


def _write(path: pathlib.Path, key_json: str, compiled, dynamic: _Dynamic) -> None:
    """Keep ``compiled`` at ``path`` once a reload of its bytes gave the very outputs of
    ``jitted`` on this call's arguments (one extra run, on the first compile only)."""
    from jax.experimental import serialize_executable

    blob = serialize_executable.serialize(compiled)
    payload = pickle.dumps(blob, protocol=pickle.HIGHEST_PROTOCOL)
    # the devices it runs on (a one-device program in a process of several is loaded onto
    # its one: JAX's loader would otherwise spread it over all of them and refuse the call)
    ids = [int(d.id) for d in compiled.runtime_executable().local_devices()]
    reloaded = serialize_executable.deserialize_and_load(*pickle.loads(payload),
                                                         execution_devices=_devices(ids))
    if not _same(dynamic.run(compiled), dynamic.run(reloaded)):
        raise RuntimeError("the reloaded executable's outputs differ from the compiled one's")
    header = json.dumps({"key": key_json, "devices": ids,
                         "payload_sha256": hashlib.sha256(payload).hexdigest()}).encode()
    buf = io.BytesIO()
    buf.write(_MAGIC)
    buf.write(struct.pack("<I", len(header)))
    buf.write(header)
    buf.write(payload)
    data = buf.getvalue()
    limit = _max_bytes()
    if len(data) > limit:
        log.warning("fishtrack: compiled-program cache: %s is %.1f MiB, over the %.0f MiB bound; "
                    "not kept", path.name, len(data) / 2**20, limit / 2**20)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    _evict(path.parent, limit, keep=path)


def _devices(ids) -> list | None:
    """The local devices of these ids (None: JAX's default, all of them); a device that is not
    there raises (the caller refuses the file)."""
    if ids is None:
        return None
    by_id = {int(d.id): d for d in jax.local_devices()}
    missing = [i for i in ids if int(i) not in by_id]
    if missing:
        raise ValueError(f"stored for devices {ids}, this process has {sorted(by_id)}")
    return [by_id[int(i)] for i in ids]


def _same(a, b) -> bool:
    import numpy as np

    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
                            for x, y in zip(la, lb))


def _evict(folder: pathlib.Path, limit: int, keep: pathlib.Path) -> None:
    """Remove the least recently used files until the folder is within ``limit`` bytes."""
    files = []
    for p in folder.glob(f"*{_SUFFIX}"):
        if p.name.startswith(".tmp-"):  # another process's file being written
            continue
        try:
            st = p.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, p))
    total = sum(s for _, s, _ in files)
    for _, size, p in sorted(files, key=lambda t: t[0]):
        if total <= limit:
            break
        if p == keep:
            continue
        try:
            p.unlink()
            total -= size
            with _LOCK:
                _STATS["evicted"] += 1
        except OSError:
            pass
