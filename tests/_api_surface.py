"""The public API surface, as text: public names and their signatures per module.

Regenerate the pinned file after an intended API change (one command, from the repo root):

    PYTHONPATH=$PWD .venv/bin/python tests/_api_surface.py --write

(with the shared venv: ``/work/main/.venv/bin/python``). Torch must be installed to write the
``fishtrack_torch`` part. Review the diff of ``tests/api_surface.json`` like code.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import json
import pathlib
import pkgutil
import re
import sys

SURFACE_FILE = pathlib.Path(__file__).with_name("api_surface.json")
#: Packages pinned; each maps to the modules whose public names are recorded.
PACKAGES = ("fishtrack", "fishtrack.core.config", "fishtrack_jax", "fishtrack_torch")
_ADDRESS = re.compile(r" at 0x[0-9a-f]+")


def modules_of(package: str) -> list[str]:
    """``fishtrack`` and ``fishtrack.core.config``: the module itself (their public face);
    the backends: every public submodule (a leading underscore marks a private one)."""
    if package in ("fishtrack", "fishtrack.core.config"):
        return [package]
    pkg = importlib.import_module(package)
    names = [package] + [m.name for m in pkgutil.walk_packages(pkg.__path__, package + ".")]
    return [n for n in names if not any(part.startswith("_") for part in n.split("."))]


def _public_names(mod) -> list[str]:
    names = getattr(mod, "__all__", None)
    if names is None:
        names = [n for n, v in vars(mod).items() if not n.startswith("_") and not inspect.ismodule(v)
                 and getattr(v, "__module__", mod.__name__).startswith(mod.__name__.split(".")[0])]
    return sorted(names)


def _signature(obj) -> str:
    try:
        sig = str(inspect.signature(obj))
    except (TypeError, ValueError):
        return ""
    return _ADDRESS.sub("", sig)


def describe(obj) -> str:
    """One line per name: a function's signature; a class's constructor and its public
    methods, fields of NamedTuples and dataclasses; otherwise the type."""
    if inspect.isclass(obj):
        parts = [f"class{_signature(obj)}"]
        if hasattr(obj, "_fields"):
            parts.append("fields=" + ",".join(obj._fields))
        elif dataclasses.is_dataclass(obj):
            parts.append("fields=" + ",".join(f.name for f in dataclasses.fields(obj)))
        for name, member in sorted(vars(obj).items()):
            if name.startswith("_"):
                continue
            fn = member.__func__ if isinstance(member, (classmethod, staticmethod)) else member
            if inspect.isfunction(fn):
                parts.append(f"{name}{_signature(fn)}")
        return "; ".join(parts)
    if callable(obj):
        return f"def{_signature(obj)}"
    return f"{type(obj).__name__}"


def surface(package: str) -> dict[str, dict[str, str]]:
    out = {}
    for name in modules_of(package):
        mod = importlib.import_module(name)
        out[name] = {n: describe(getattr(mod, n)) for n in _public_names(mod) if hasattr(mod, n)}
    return out


def write() -> None:
    doc = {pkg: surface(pkg) for pkg in PACKAGES}
    SURFACE_FILE.write_text(json.dumps(doc, indent=1, sort_keys=True, ensure_ascii=False) + "\n")
    print(f"wrote {SURFACE_FILE}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    write()
