"""``fishtrack bench``: time fishtrack beside its peers on this machine, in an installed package."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys


def _sizes(text: str) -> tuple[tuple[int, int], ...]:
    try:
        out = tuple(tuple(int(v) for v in s.lower().split("x")) for s in text.split(",") if s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"sizes must look like 320x240,640x480, got {text!r}") from None
    if not out or any(len(s) != 2 for s in out):
        raise argparse.ArgumentTypeError(f"sizes must look like 320x240,640x480, got {text!r}")
    return out  # type: ignore[return-value]


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench", help="time fishtrack beside OpenCV/kornia/filterpy on this machine",
        description="Run benchmarks of the installed package: each backend on each device, and the "
                    "peers a user would pick instead (OpenCV, kornia, filterpy) on the same input in "
                    "the same run. Prints a table; --json writes every figure with the machine and "
                    "versions (validated against the package's schema), --plot a PNG.")
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all); --list shows them")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--device", choices=("cpu", "gpu", "all"), default="cpu",
                   help="where fishtrack's backends run (peers run where they run); default cpu")
    p.add_argument("--sizes", type=_sizes, default=None, help="frame sizes WxH, comma-separated (default 320x240,640x480)")
    p.add_argument("--batch", type=_ints, default=None, help="batch sizes, comma-separated (default 1,16)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per measurement (default 3)")
    p.add_argument("--quick", action="store_true", help="a smoke test (what CI runs): tiny inputs, batch 1, one repeat, XLA at "
                        "optimisation level 0, 'features', 'sift' and 'tracker' on one backend "
                        "(torch where installed: no compiles); its figures are not for comparing")
    p.add_argument("--json", type=pathlib.Path, default=None, help="write the result document here")
    p.add_argument("--plot", type=pathlib.Path, default=None, help="write a PNG of throughput against batch")
    p.add_argument("--markdown", type=pathlib.Path, default=None,
                   help="write the result as a Markdown table, with the command that measures each "
                        "row again (the README's benchmark table)")
    p.add_argument("--from-json", type=pathlib.Path, default=None, metavar="FILE",
                   help="run nothing: report (table, --markdown, --plot) a result written earlier "
                        "by --json")
    p.set_defaults(func=run)


#: The XLA flag ``--quick`` compiles with: LLVM's code generation at level 0 (XLA's graph
#: passes still run), ≈ 40 % less compile time; its figures are a smoke test's anyway.
QUICK_XLA_FLAG = "--xla_backend_optimization_level=0"


def _quick_compiles() -> None:
    """Under --quick, XLA's back end at level 0 — set before JAX starts its backend, unless the
    user's ``XLA_FLAGS`` already choose a level (the result records the flags either way) —
    and one OpenMP thread (torch's intra-op pool), unless ``OMP_NUM_THREADS`` is set: on the
    loaded 2-core machine torch's SIFT at 128×96 took 4.7 s for its first call with two
    threads and 0.7 s with one (10.9 → 6.3 CPU-s for ``sift tracker --quick``, load 11.5)."""
    import os

    if "torch" not in sys.modules:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" in flags:
        return
    if "jax" in sys.modules:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():  # too late to change: compiled at the default
            return
    os.environ["XLA_FLAGS"] = f"{flags} {QUICK_XLA_FLAG}".strip()


def run(args: argparse.Namespace) -> int:
    if args.quick:
        _quick_compiles()
    from ..bench import report
    from ..bench.cases import CASES
    from ..bench.recorder import Settings
    from ..bench.runner import run as run_suite, validate

    if args.list:
        for name, fn in CASES.items():
            print(f"{name:10s} {fn.__doc__.strip().splitlines()[0]}")
        return 0
    if args.from_json is not None:
        doc = _read_result(args.from_json, validate)
        print(report.table(doc))
        _write_reports(args, doc, report)
        return 0
    names = tuple(args.names) or tuple(CASES)
    base = Settings.quick_settings(names, args.device) if args.quick else Settings(names=names, device=args.device)
    settings = Settings(names=names, device=args.device, sizes=args.sizes or base.sizes,
                        batches=args.batch or base.batches, quick=base.quick,
                        repeats=args.repeats or base.repeats)
    doc = run_suite(settings)
    print(report.table(doc))
    if args.json:
        try:
            validate(doc)
        except ImportError:
            print("fishtrack bench: jsonschema not installed; result not validated", file=sys.stderr)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.json}")
    _write_reports(args, doc, report)
    return 0


def _read_result(path: pathlib.Path, validate) -> dict:
    """A result document written by ``--json``, checked against the schema."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise SystemExit(f"fishtrack bench: --from-json: {path}: no such file") from None
    except json.JSONDecodeError as e:
        raise SystemExit(f"fishtrack bench: --from-json: {path}: not JSON ({e})") from None
    try:
        validate(doc)
    except ImportError:
        print("fishtrack bench: jsonschema not installed; result not validated", file=sys.stderr)
    except Exception as e:  # jsonschema.ValidationError: say which file and what
        msg = str(e).splitlines()[0]
        raise SystemExit(f"fishtrack bench: --from-json: {path}: not a fishtrack bench result "
                         f"({msg})") from None
    return doc


def _write_reports(args: argparse.Namespace, doc: dict, report) -> None:
    if args.plot:
        print(f"wrote {report.plot(doc, args.plot)}")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(report.markdown(doc))
        print(f"wrote {args.markdown}")
