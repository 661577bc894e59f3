"""The ``fishtrack`` console script.

Subcommands: ``demo``, ``synth``, ``run``, ``sonar record|emulate|show``, ``tune-gabor``,
``fit-fusion``, ``bench``. Each has ``--help``; a failure exits non-zero with a one-line
reason on stderr (``--traceback`` shows the whole trace).
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

# Each entry adds one subcommand; the modules are imported only when the parser is
# built, and heavy libraries (jax, torch) only when a handler runs.
_REGISTRARS: list[tuple[str, str]] = [
    ("fishtrack.demo", "add_parser"),
    ("fishtrack.synth.cli", "add_parser"),
    ("fishtrack.tracker_cli", "add_parser"),
    ("fishtrack.sonar_cli", "add_parser"),
    ("fishtrack.tune_gabor", "add_parser"),
    ("fishtrack.estimation_cli", "add_fit_fusion_parser"),
    ("fishtrack.bench.cli", "add_parser"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fishtrack",
        description="Find and follow a fish in underwater video, helped by a scanning sonar.",
    )
    parser.add_argument("--traceback", action="store_true",
                        help="show the full Python traceback on failure")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    import importlib

    for module_name, func_name in _REGISTRARS:
        module = importlib.import_module(module_name)
        getattr(module, func_name)(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int | None] | None = getattr(args, "func", None)
    if handler is None:  # pragma: no cover - argparse enforces a subcommand
        parser.print_help()
        return 2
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
