"""``fishtrack sonar record|emulate|show``: the sonar's subcommands under one parser."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sonar", help="Tritech Micron sonar: record, emulate, show",
                       description="Record a Micron over a serial port (anything pyserial's "
                                   "serial_for_url accepts), emulate one on a pseudo-terminal "
                                   "or socket, or render a capture as PNGs.")
    sonar_sub = p.add_subparsers(dest="sonar_command", metavar="SONAR_COMMAND")
    sonar_sub.required = True
    from .sonar import cli as sonar_cli
    from .sonar import show

    sonar_cli.add_parsers(sonar_sub)
    show.add_show_parser(sonar_sub)
    from .sonar import track

    track.add_track_parser(sonar_sub)
