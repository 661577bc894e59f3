"""``fishtrack sonar record|emulate|show|track``: the sonar's subcommands under one parser.

``add_parser(sub)`` adds the ``sonar`` command; ``add_parsers(subparsers)`` adds ``record`` and
``emulate`` to its subparsers (``show`` and ``track`` run :func:`fishtrack.sonar.show.show_capture` and
:func:`fishtrack.sonar.track.track_capture`). Each sets ``func`` to a handler taking the parsed arguments and
returning an exit code.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import signal
import sys
import threading
import time

__all__ = ["add_parser", "add_parsers", "record_main", "emulate_main", "parse_fault"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``fishtrack sonar`` and its subcommands."""
    p = sub.add_parser("sonar", help="Tritech Micron sonar: record, emulate, show, track",
                       description="Record a Micron over a serial port (anything pyserial's "
                                   "serial_for_url accepts), emulate one on a pseudo-terminal "
                                   "or socket, render a capture as PNGs, or find the target in it.")
    sonar_sub = p.add_subparsers(dest="sonar_command", metavar="SONAR_COMMAND")
    sonar_sub.required = True
    add_parsers(sonar_sub)
    _add_show_parser(sonar_sub)
    _add_track_parser(sonar_sub)


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    """Register ``record`` and ``emulate`` under the ``sonar`` command."""
    from ..core.config.sonar import SonarSettings

    d = SonarSettings()
    r = subparsers.add_parser(
        "record", help="record a Micron over a serial port to a .ftsonar capture",
        description="Handshake with a Tritech Micron, configure it and record every byte it "
                    "sends (with receive times) to a .ftsonar file, written as it arrives. "
                    "--port takes anything pyserial's serial_for_url accepts: /dev/ttyUSB0, "
                    "a pty path, socket://host:port, loop://. Stop with Ctrl-C or --duration. "
                    "An existing --out file is refused (before the port is opened) unless "
                    "--overwrite or --append is given. A head that falls silent is handshaken "
                    "again with backoff until it answers, --give-up-after seconds pass, or you stop.")
    r.add_argument("--port", required=True, help="serial device or pyserial URL")
    r.add_argument("--out", required=True, help="capture file to write (.ftsonar)")
    ex = r.add_mutually_exclusive_group()
    ex.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    ex.add_argument("--append", action="store_true",
                    help="add to an existing .ftsonar --out file (its header is kept; an "
                         "incomplete last record left by a killed recorder is cut first)")
    r.add_argument("--give-up-after", type=float, default=d.give_up_after_s, metavar="SECONDS",
                   help="stop with an error after this long without a word from the head "
                        "(default: keep trying until stopped)")
    r.add_argument("--range", type=float, default=d.range_m, help="range scale in metres (default %(default)s, §4.4)")
    r.add_argument("--sector", type=float, default=math.degrees(d.right_limit_rad - d.left_limit_rad),
                   help="sector width in degrees, centred ahead (default %(default)s); 360 = continuous")
    r.add_argument("--step", type=float, default=math.degrees(d.step_rad),
                   help="mechanical step in degrees (default %(default).2f: 16/6400 of a turn)")
    r.add_argument("--bins", type=int, default=d.n_bins, help="bins per ping (default %(default)s)")
    r.add_argument("--gain", type=float, default=d.gain, help="initial gain 0–1 (default %(default)s)")
    r.add_argument("--4bit", dest="four_bit", action="store_true", help="4-bit bins (default 8-bit)")
    r.add_argument("--baud", type=int, default=d.baudrate, help="baud rate (default %(default)s, 8N1)")
    r.add_argument("--sound-speed", type=float, default=d.sound_speed_mps, help="m/s (default %(default)s)")
    r.add_argument("--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)")
    r.add_argument("--max-pings", type=int, default=None, help="stop after this many pings")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.set_defaults(func=record_main)

    e = subparsers.add_parser(
        "emulate", help="emulate a Micron on a pseudo-terminal or TCP socket",
        description="Speak the head's side of the SeaNet protocol, driven by a small synthetic "
                    "scene. Prints the port to connect to, then runs until Ctrl-C or --duration.")
    g = e.add_mutually_exclusive_group()
    g.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal (default)")
    g.add_argument("--socket", type=int, metavar="PORT", default=None,
                   help="serve socket://127.0.0.1:PORT instead (0 picks a free port)")
    e.add_argument("--time-scale", type=float, default=1.0, help="speed-up of all timings (default 1)")
    e.add_argument("--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C)")
    e.add_argument("--fault", action="append", default=[], metavar="KIND@PING",
                   help="inject a fault at the given ping: garbage, drop, split, reboot, silence, "
                        "moterr (e.g. --fault reboot@200); repeatable")
    e.add_argument("--seed", type=int, default=0, help="scene and garbage seed")
    e.set_defaults(func=emulate_main)


def parse_fault(text: str):
    """``"kind@ping"`` → :class:`~fishtrack.sonar.emulator.Fault`."""
    from ..sonar.emulator import FAULT_KINDS, Fault

    kind, _, at = text.partition("@")
    if kind not in FAULT_KINDS or not at.isdigit():
        raise ValueError(f"bad --fault {text!r}: expected KIND@PING with KIND one of {', '.join(FAULT_KINDS)}")
    return Fault(kind, int(at))


def _settings_from_args(a):
    from ..core.config.sonar import SonarSettings

    if not 0 < a.sector <= 360:
        raise ValueError(f"--sector must be in (0, 360] degrees, got {a.sector}")
    half = math.radians(a.sector) / 2
    continuous = a.sector >= 360
    return SonarSettings(give_up_after_s=a.give_up_after,
                         range_m=a.range, left_limit_rad=-half if not continuous else -math.pi,
                         right_limit_rad=half if not continuous else math.pi - 1e-9,
                         step_rad=math.radians(a.step), n_bins=a.bins, gain=a.gain,
                         eight_bit=not a.four_bit, continuous=continuous, baudrate=a.baud,
                         sound_speed_mps=a.sound_speed)


def record_main(a: argparse.Namespace) -> int:
    """Handler of ``fishtrack sonar record``."""
    import pathlib

    from ..sonar.capture import read_capture_records
    from ..sonar.driver import MicronDriver

    s = _settings_from_args(a)
    out = pathlib.Path(a.out)
    # Checked before the port is opened and the head handshaken: a capture is never
    # truncated by accident.
    if out.exists() and not (a.overwrite or a.append):
        print(f"fishtrack sonar record: {out} exists; pass --overwrite to replace it or --append "
              "to add to it", file=sys.stderr)
        return 2
    if a.append and out.exists():
        try:
            read_capture_records(out, warn=False)
        except (ValueError, OSError) as e:
            print(f"fishtrack sonar record: cannot append: {e}", file=sys.stderr)
            return 2
    existing = "append" if a.append else "overwrite"
    say = (lambda m: None) if a.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    t0 = time.monotonic()
    n = 0
    drv = MicronDriver(a.port, s, capture_path=a.out, capture_existing=existing,
                       log=lambda m: say(f"sonar: {m}"))
    try:
        with drv:
            for _ in drv.pings(duration_s=a.duration, max_pings=a.max_pings):
                n += 1
                if n % 100 == 0:
                    say(f"sonar: {n} pings, {drv.stats.timeouts} timeouts, "
                        f"{drv.stats.bytes_skipped} bytes skipped, {time.monotonic() - t0:.0f} s")
    except KeyboardInterrupt:
        say("sonar: stopped")
    except Exception:
        _summary(drv, n, a.out)  # what is on disk, before the one-line error
        raise
    _summary(drv, n, a.out)
    return 0


def _summary(drv, n: int, out) -> None:
    st = dataclasses.asdict(drv.stats)
    st.pop("skipped")
    print(f"recorded {n} pings to {out} ({', '.join(f'{k} {v}' for k, v in st.items())})", flush=True)


def emulate_main(a: argparse.Namespace) -> int:
    """Handler of ``fishtrack sonar emulate``."""
    from ..sonar.emulator import MicronEmulator

    faults = [parse_fault(f) for f in a.fault]
    # It runs until SIGINT: take SIGINT back where the launching shell left it ignored (a
    # background job of a shell without job control), else it could only be killed.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    em = MicronEmulator(time_scale=a.time_scale, faults=faults, seed=a.seed)
    port = em.serve_socket(a.socket) if a.socket is not None else em.open_pty()
    print(port, flush=True)
    try:
        end = None if a.duration is None else time.monotonic() + a.duration
        while end is None or time.monotonic() < end:
            time.sleep(0.1 if end is None else max(0.0, min(0.1, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        em.close()
    print(f"emulator: answered {em.n_pings} pings, sent {len(em.sent)} packets", file=sys.stderr)
    return 0


def _add_show_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``show`` to a ``fishtrack sonar`` sub-parser set; the handler is :func:`run_show`."""
    p = subparsers.add_parser("show", help="write PNG views (fans, waterfall, detections) of a sonar capture",
                              description="Write PNGs of a sonar capture: a grid of fan images with the "
                                          "contacts found, a waterfall, and the processing stages of the "
                                          "first scans; plus contacts.csv.")
    p.add_argument("capture", help="capture file (.ftsonar, SeaNet .V4LOG, UDP-hub CSV)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--backend", choices=("jax", "torch"), default="jax")
    p.add_argument("--max-range", type=float, default=None, help="range shown in the fans (m)")
    p.set_defaults(func=run_show)
    return p


def run_show(args: argparse.Namespace) -> int:
    """Handler for ``fishtrack sonar show``; returns the exit code (prints a one-line reason)."""
    path = pathlib.Path(args.capture)
    if not path.exists():
        print(f"fishtrack sonar show: no such capture: {path}", file=sys.stderr)
        return 2
    from ..sonar.show import show_capture

    try:
        written = show_capture(path, args.out, backend=args.backend, max_range_m=args.max_range)
    except (ValueError, OSError) as e:
        print(f"fishtrack sonar show: {e}", file=sys.stderr)
        return 1
    print(f"wrote {len(written)} files to {args.out}")
    return 0


def _sweep_progress(stream):
    """A one-line text bar of sweeps done, for ``track_capture(progress=...)``."""
    def show(done: int, total: int) -> None:
        width = 30
        n = int(width * done / max(total, 1))
        stream.write(f"\rsonar track [{'#' * n}{'.' * (width - n)}] {done}/{total} sweeps")
        if done >= total:
            stream.write("\n")
        stream.flush()
    return show


def _add_track_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``track`` to a ``fishtrack sonar`` sub-parser set; the handler is :func:`run_track`."""
    p = subparsers.add_parser("track", help="sonar-only tracking: contacts CSV, fan per sweep, track plot",
                              description="Find the target in every sweep of a sonar capture (relative "
                                          "thresholds, background model, whole range) and write "
                                          "contacts.csv (one row per sweep, 'target' or 'no target'), "
                                          "fans/fan_NNNN.png and track.png into --out.")
    p.add_argument("capture", help="capture file (.ftsonar, SeaNet .V4LOG, UDP-hub CSV)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--backend", choices=("jax", "torch"), default="jax")
    p.add_argument("--thesis", action="store_true", help="the thesis's chain (SonarProcessingConfig.thesis())")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_track)
    return p


def run_track(args: argparse.Namespace) -> int:
    """Handler for ``fishtrack sonar track``; returns the exit code (prints a one-line reason)."""
    from ..core.config.sonar import SonarProcessingConfig
    from ..sonar.track import track_capture

    path = pathlib.Path(args.capture)
    if not path.exists():
        print(f"fishtrack sonar track: no such capture: {path}", file=sys.stderr)
        return 2
    cfg = SonarProcessingConfig.thesis() if args.thesis else SonarProcessingConfig()
    try:
        res = track_capture(path, args.out, config=cfg, backend=args.backend,
                            progress=None if args.quiet else _sweep_progress(sys.stderr))
    except (ValueError, OSError) as e:
        print(f"fishtrack sonar track: {e}", file=sys.stderr)
        return 1
    print(f"{res['targets']} of {res['sweeps']} sweeps with a target; wrote {len(res['written'])} files to {args.out}")
    return 0


def main(argv=None) -> int:
    """Stand-alone entry (``python -m fishtrack.cli.sonar record|emulate …``); the console
    script ``fishtrack sonar …`` reaches the same handlers."""
    p = argparse.ArgumentParser(prog="fishtrack sonar")
    sub = p.add_subparsers(dest="sonar_command", metavar="SONAR_COMMAND")
    sub.required = True
    add_parsers(sub)
    a = p.parse_args(argv)
    return int(a.func(a) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
