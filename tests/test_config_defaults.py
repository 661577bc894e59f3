"""One home per number: no public function copies a config default.

Every tunable number lives in a frozen config dataclass (``fishtrack.core.config``, and
``RecognitionConfig``). A public function of ``fishtrack``, ``fishtrack_jax`` or
``fishtrack_torch`` whose parameter has the name of a config field must not repeat that
field's default as a literal: it takes the config's object (``SonarProcessingConfig.gate_radius_m``
or the constant the config itself uses) or has no default. Equality with a different object is
the copy this test catches. Small ints, bools and short strings are shared objects in CPython,
so for them a copy cannot be told from a reference; floats and tuples, the usual copies, can.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import pkgutil

import pytest

from _optional import HAS_TORCH

PACKAGES = ["fishtrack", "fishtrack_jax"] + (["fishtrack_torch"] if HAS_TORCH else [])


def _config_classes() -> list[type]:
    import fishtrack.core.config as cfg

    classes = [getattr(cfg, n) for n in cfg.__all__ if dataclasses.is_dataclass(getattr(cfg, n))]
    try:
        from fishtrack.core.config import RecognitionConfig  # its home after issue 11
    except ImportError:
        from fishtrack.recognition import RecognitionConfig
    if RecognitionConfig not in classes:
        classes.append(RecognitionConfig)
    return classes


def config_defaults() -> dict[str, list[tuple[str, object]]]:
    """Field name → [(Config.field, default object)] over every config dataclass."""
    out: dict[str, list[tuple[str, object]]] = {}
    for cls in _config_classes():
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING:
                out.setdefault(f.name, []).append((f"{cls.__name__}.{f.name}", f.default))
    return out


def _modules(package: str) -> list:
    pkg = importlib.import_module(package)
    names = [package] + [m.name for m in pkgutil.walk_packages(pkg.__path__, package + ".")]
    return [importlib.import_module(n) for n in names if not n.endswith("__main__")]


def public_callables(package: str):
    """(qualified name, function) for every public function and public method defined in the
    package's modules."""
    seen = set()
    for mod in _modules(package):
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            targets = [(name, obj)]
            if inspect.isclass(obj):
                targets = [(f"{name}.{m}", v.__func__ if isinstance(v, (classmethod, staticmethod)) else v)
                           for m, v in vars(obj).items() if (not m.startswith("_") or m == "__init__")]
            for qual, fn in targets:
                fn = inspect.unwrap(fn) if callable(fn) else fn
                if not inspect.isfunction(fn) or id(fn) in seen:
                    continue
                seen.add(id(fn))
                yield f"{mod.__name__}.{qual}", fn


def _same_value(a, b) -> bool:
    """Equal, or a float rounded from the config's (0.0524 for radians(3.0) = 0.05236)."""
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-3)
    return type(a) is type(b) and a == b


def copied_defaults(package: str) -> list[str]:
    fields = config_defaults()
    bad = []
    for qual, fn in public_callables(package):
        for p in inspect.signature(fn).parameters.values():
            if p.default is inspect.Parameter.empty or p.name not in fields:
                continue
            for field, default in fields[p.name]:
                if p.default is default:
                    break
            else:
                same = [field for field, default in fields[p.name] if _same_value(p.default, default)]
                if same:
                    bad.append(f"{qual}({p.name}={p.default!r}) copies {', '.join(same)}")
    return bad


@pytest.mark.parametrize("package", PACKAGES)
def test_no_function_default_copies_a_config_default(package):
    bad = copied_defaults(package)
    assert not bad, "take these defaults from the config (or drop them):\n" + "\n".join(bad)


def test_the_check_catches_a_copy():
    """A copied float default is reported; the config's own object is not."""
    from fishtrack.core.config import SonarProcessingConfig

    fields = config_defaults()
    assert any(d is SonarProcessingConfig.gate_radius_m for _, d in fields["gate_radius_m"])
    import types

    copy = float(str(SonarProcessingConfig.gate_radius_m))  # equal value, another object
    assert copy is not SonarProcessingConfig.gate_radius_m

    def copies(x, *, gate_radius_m=copy, echo_bearing_tol_rad=0.0524):
        return x

    def takes(x, *, gate_radius_m=SonarProcessingConfig.gate_radius_m):
        return x

    mod = types.ModuleType("fake_pkg")
    for fn in (copies, takes):
        fn.__module__ = "fake_pkg"
        setattr(mod, fn.__name__, fn)
    import sys

    sys.modules["fake_pkg"] = mod
    mod.__path__ = []  # a package with no submodules
    try:
        bad = copied_defaults("fake_pkg")
    finally:
        del sys.modules["fake_pkg"]
    assert sorted(b.split("(")[0] for b in bad) == ["fake_pkg.copies", "fake_pkg.copies"], bad
