"""The ``fishtrack`` console script.

Subcommands: ``demo``, ``synth``, ``run``, ``sonar record|emulate|show``, ``tune-gabor``, ``label``,
``fit-fusion``, ``bench``. Each has ``--help``; a failure exits non-zero with a one-line
reason on stderr (``--traceback`` shows the whole trace).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
from typing import Callable, Sequence

# Each entry adds one subcommand; the modules are imported only when the parser is
# built, and heavy libraries (jax, torch) only when a handler runs.
_REGISTRARS: list[tuple[str, str]] = [
    ("fishtrack.cli.demo", "add_parser"),
    ("fishtrack.cli.synth", "add_parser"),
    ("fishtrack.cli.run", "add_parser"),
    ("fishtrack.cli.track", "add_parser"),
    ("fishtrack.cli.sonar", "add_parser"),
    ("fishtrack.cli.tune_gabor", "add_parser"),
    ("fishtrack.cli.label", "add_parser"),
    ("fishtrack.cli.fit_fusion", "add_fit_fusion_parser"),
    ("fishtrack.cli.bench", "add_parser"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fishtrack",
        description="Find and follow a fish in underwater video, helped by a scanning sonar.",
    )
    parser.add_argument("--traceback", action="store_true",
                        help="show the full Python traceback on failure")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not keep compiled JAX programs in ~/.cache/fishtrack/jax and "
                             "~/.cache/fishtrack/executables (also FISHTRACK_COMPILE_CACHE=0)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    import importlib

    for module_name, func_name in _REGISTRARS:
        module = importlib.import_module(module_name)
        getattr(module, func_name)(sub)
    return parser


#: Where compiled XLA programs are kept between runs (``$XDG_CACHE_HOME/fishtrack/jax``).
def compile_cache_dir() -> pathlib.Path:
    """The persistent JAX compilation cache folder the command line uses."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "fishtrack" / "jax"


def _use_compile_cache(enabled: bool) -> None:
    """Keep jit-compiled programs on disk so a second run (or recording) starts at once.

    Set through JAX's environment variables before JAX is first imported, and only by the
    command line — the library itself never flips a process-wide switch. A user's own
    ``JAX_COMPILATION_CACHE_DIR`` wins; ``--no-compile-cache`` or ``FISHTRACK_COMPILE_CACHE=0``
    turns it off."""
    if not enabled or os.environ.get("FISHTRACK_COMPILE_CACHE", "1") == "0":
        os.environ["FISHTRACK_EXECUTABLE_CACHE"] = "0"  # an inherited folder is not used either
        return
    own_jax_dir = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(compile_cache_dir()))
    # Cache every program: stage 2 (monocular ranges, sonar contacts, EKF read-outs) is ~60
    # small programs of 0.1-0.3 s each, never cached above a 0.5 s threshold, so each run
    # compiled them again (12 s on the loaded 2-core machine); loading all 58 takes 1 s.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    # The stage-1 programs' compiled executables themselves (fishtrack_jax.executables): a
    # warm process then skips their tracing and lowering too (SIFT ≈ 2 CPU-s, Gabor ≈ 0.5).
    # FISHTRACK_EXECUTABLE_CACHE=0 turns only this off; beside a user's own JAX cache folder
    # it goes inside it (so a throw-away cache folder takes it along).
    os.environ.setdefault("FISHTRACK_EXECUTABLE_CACHE_DIR",
                          os.path.join(own_jax_dir, "fishtrack-executables") if own_jax_dir
                          else str(compile_cache_dir().parent / "executables"))


def _fast_exit_wanted(as_program: bool, args: argparse.Namespace) -> bool:
    """Whether ``fishtrack run`` ends its process with :func:`_fast_exit`: only when ``main``
    is the program (the console script, ``python -m fishtrack``; ``argv`` not given), for a
    run in this process (no ``--scheduler``/``--workers``: a Dask client and cluster are
    left to their own shutdown), and unless ``FISHTRACK_FAST_EXIT=0``."""
    return (as_program and getattr(args, "command", None) == "run"
            and getattr(args, "scheduler", None) is None and not getattr(args, "workers", None)
            and os.environ.get("FISHTRACK_FAST_EXIT", "1") != "0")


def _fast_exit(rc: int) -> None:
    """End the process now with status *rc*, without the interpreter's teardown.

    After a run every output is already written, checksummed and renamed into place
    (write-then-rename, fsynced: :mod:`fishtrack.atomic`) and no thread of the run is left;
    what the teardown would still do is free memory object by object, run the atexit
    handlers (JAX's backend clean-up among them) and destroy XLA's clients: 1.1–2.2 s of
    a 10 s dive's 18 s at load 15 (docs/batch.md, round 18). The standard streams and the
    logging handlers are flushed first, so nothing printed is lost."""
    import logging

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or broken (a pipe whose reader went)
            pass
    logging.shutdown()
    os._exit(rc)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; ``argv`` None: this process's own (``sys.argv[1:]``), and then a
    ``fishtrack run`` ends the process itself when done (:func:`_fast_exit_wanted`)."""
    as_program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    # Before the parser imports the subcommands' modules: JAX reads these at its import.
    _use_compile_cache("--no-compile-cache" not in argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int | None] | None = getattr(args, "func", None)
    if handler is None:  # pragma: no cover - argparse enforces a subcommand
        parser.print_help()
        return 2
    rc = _run_handler(handler, args)
    if _fast_exit_wanted(as_program, args):
        _fast_exit(rc)
    return rc


def _run_handler(handler: Callable[[argparse.Namespace], int | None],
                 args: argparse.Namespace) -> int:
    try:
        rc = handler(args)
    except KeyboardInterrupt:
        print("fishtrack: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI's contract: one line, non-zero
        if args.traceback:
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"fishtrack {args.command}: error: {msg}", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
