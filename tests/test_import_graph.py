"""The import graph of fishtrack, fishtrack_jax and fishtrack_torch: layered, without cycles.

Every module is parsed with ``ast`` (imports inside functions and ``try`` blocks included:
a lazy import is still a dependency) and its imports resolved to modules of the three
packages. The layers (README, "Architecture"):

    fishtrack.core  <-  fishtrack_jax, fishtrack_torch  <-  fishtrack (application, CLI)

Rules checked:

* no cycle among modules;
* no cycle among the four packages fishtrack.core, fishtrack (everything else in it),
  fishtrack_jax and fishtrack_torch;
* fishtrack.core imports nothing from the rest of fishtrack nor any backend;
* the backends import only fishtrack.core and themselves;
* nothing in fishtrack imports torch, kornia or fishtrack_torch;
* the application imports from fishtrack_jax only fishtrack_jax.estimation (stage 2 is
  JAX-only and reached directly; stage 1 goes through ``fishtrack.backends.get``).

The registry in :mod:`fishtrack.backends` loads ``fishtrack_jax.backend`` /
``fishtrack_torch.backend`` with ``importlib.import_module`` on a name from a table: a
plug-in load at run time, not an import edge, so it does not appear here (and must not: the
application does not depend on a backend, a backend is chosen for it).
"""

from __future__ import annotations

import ast
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("fishtrack", "fishtrack_jax", "fishtrack_torch")

#: Modules that still break the rules (issue 17): none — every branch that routed its modules
#: through ``fishtrack.backends.get`` has landed. Kept (empty) so that a module that has to
#: wait for its port is named here, with the reason, rather than the rule being loosened.
PENDING_MODULES: set[str] = set()
PENDING_PREFIXES: tuple[str, ...] = ()
PENDING_CYCLE_EDGES: set[tuple[str, str]] = set()
PENDING_EDGES: set[tuple[str, str]] = set()


#: Application modules allowed to import torch/kornia: the benchmarks' kornia *peer* (it
#: measures kornia itself, what a user would pick instead of fishtrack; imported only when
#: kornia is installed). Our torch backend is still reached only through fishtrack.backends.
PEER_MODULES = {"fishtrack.bench.kornia_peer"}


def _pending(module: str) -> bool:
    return module in PENDING_MODULES or module.startswith(PENDING_PREFIXES)


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            out[_module_name(p)] = p
    return out


MODULES = _modules()


def _imports(name: str, path: pathlib.Path) -> set[str]:
    """Every module (dotted name, ours or third-party) that ``name`` imports, anywhere in it."""
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            # ``from pkg import submodule`` depends on the submodule; ``from pkg import name``
            # on pkg itself (pkg/__init__.py runs in both cases, and is checked in its own
            # right: see test_the_package_roots_import_no_submodule)
            subs = {f"{mod}.{a.name}" for a in node.names}
            found.update(subs)
            if not subs <= set(MODULES):
                found.add(mod)
    return found


def _resolve(target: str) -> str | None:
    """The module of ours ``target`` names (its longest known prefix), or None (third party)."""
    parts = target.split(".")
    for i in range(len(parts), 0, -1):
        cand = ".".join(parts[:i])
        if cand in MODULES:
            return cand
    return None


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        edges = {_resolve(t) for t in _imports(name, path)}
        g[name] = {e for e in edges if e is not None and e != name}
    return g


GRAPH = _graph()
RAW = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> str:
    if module == "fishtrack.core" or module.startswith("fishtrack.core."):
        return "fishtrack.core"
    return module.split(".")[0]


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in sorted(g):
        if root in index:
            continue
        work = [(root, iter(sorted(g[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(g.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_the_parser_sees_lazy_imports_and_resolves_relative_ones():
    # function-level imports count (fishtrack.fusion imports the estimators inside functions)
    assert "fishtrack_jax.estimation" in GRAPH["fishtrack.fusion"]
    # relative imports resolve (fishtrack_jax.sift's package imports its _detect module)
    assert "fishtrack_jax.sift._detect" in GRAPH["fishtrack_jax.sift"]
    assert len(MODULES) > 100


def test_no_cycles_among_modules():
    g = {a: {b for b in targets if (a, b) not in PENDING_CYCLE_EDGES | PENDING_EDGES}
         for a, targets in GRAPH.items() if not _pending(a)}
    assert _cycles(g) == []


def test_a_cycle_is_found_when_there_is_one():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_cycles_among_packages():
    g: dict[str, set[str]] = {}
    for a, targets in GRAPH.items():
        if _pending(a):
            continue
        for b in targets:
            if (a, b) in PENDING_EDGES or _layer(a) == _layer(b):
                continue
            g.setdefault(_layer(a), set()).add(_layer(b))
    for layer in ("fishtrack.core", "fishtrack", "fishtrack_jax", "fishtrack_torch"):
        g.setdefault(layer, set())
    assert _cycles(g) == [], g
    assert g["fishtrack.core"] == set()
    assert g["fishtrack_jax"] <= {"fishtrack.core"} and g["fishtrack_torch"] <= {"fishtrack.core"}


def test_core_imports_nothing_above_it():
    bad = {(a, b) for a, targets in GRAPH.items() if _layer(a) == "fishtrack.core"
           for b in targets if _layer(b) != "fishtrack.core"}
    third = {(a, t) for a, ts in RAW.items() if _layer(a) == "fishtrack.core"
             for t in ts if t.split(".")[0] in ("jax", "torch", "kornia")}
    # jaxtyping (annotations only) is allowed; jax itself is a backend
    assert bad == set() and third == set()


def test_backends_import_only_core_and_themselves():
    bad = {(a, b) for a, targets in GRAPH.items() if _layer(a) in ("fishtrack_jax", "fishtrack_torch")
           for b in targets if _layer(b) not in (_layer(a), "fishtrack.core")
           and (a, b) not in PENDING_EDGES}
    assert bad == set()


def test_the_application_never_imports_torch():
    bad = {(a, t) for a, ts in RAW.items() if _layer(a) == "fishtrack" and not _pending(a)
           and a not in PEER_MODULES
           for t in ts if t.split(".")[0] in ("torch", "kornia", "fishtrack_torch")}
    assert bad == set()


def test_the_application_reaches_fishtrack_jax_only_for_estimation():
    bad = {(a, b) for a, targets in GRAPH.items() if _layer(a) == "fishtrack" and not _pending(a)
           for b in targets if _layer(b) == "fishtrack_jax"
           and not (b == "fishtrack_jax.estimation" or b.startswith("fishtrack_jax.estimation."))}
    assert bad == set()


def test_the_package_roots_import_no_submodule():
    # ``import fishtrack.core...`` from a backend runs fishtrack/__init__.py: it must stay
    # free of application imports (its public names are loaded lazily).
    assert GRAPH["fishtrack"] == set()
    assert GRAPH["fishtrack_jax"] == set()


def _in_cli(module: str) -> bool:
    return module == "fishtrack.cli" or module.startswith("fishtrack.cli.")


#: Modules outside ``fishtrack.cli`` that still build argument parsers, with the reason.
#: Empty when every subcommand lives in the CLI package.
CLI_PENDING: set[str] = {
    # ``fishtrack sonar show`` / ``sonar track``: their parsers move into fishtrack.cli.sonar
    # once the sonar branch that is rewriting these two modules has landed.
    "fishtrack.sonar.show", "fishtrack.sonar.track",
}


def test_only_the_cli_package_parses_arguments():
    # issue 17: the command-line glue lives in one package, one module per subcommand
    bad = {a for a, ts in RAW.items() if _layer(a) == "fishtrack" and not _in_cli(a)
           and a not in CLI_PENDING and "argparse" in ts}
    assert bad == set()


def test_nothing_in_the_library_imports_the_cli():
    # the library is usable without its command line: only ``python -m fishtrack`` reaches in
    bad = {(a, b) for a, targets in GRAPH.items() if not _in_cli(a) and a != "fishtrack.__main__"
           for b in targets if _in_cli(b)}
    assert bad == set()


def test_no_allowlist_entry_is_stale():
    # an entry for a module that no longer exists, or that no longer breaks the rule it was
    # let off, must be removed (one test, so that an empty allowlist is checked too)
    stale = {m for m in PENDING_MODULES | CLI_PENDING if m not in MODULES}
    stale |= {m for m in CLI_PENDING if m in MODULES and "argparse" not in RAW[m]}
    stale |= {(a, b) for a, b in PENDING_EDGES | PENDING_CYCLE_EDGES if b not in GRAPH.get(a, ())}
    assert stale == set()
