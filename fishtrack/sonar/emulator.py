"""A Tritech Micron emulator: the head's side of the SeaNet protocol on a pseudo-terminal or a
TCP socket, driven by a scene, with fault injection.

The emulator answers mtReBoot, mtSendVersion, mtSendBBUser, mtHeadCommand, mtSendData and
mtStopAlives, sends mtAlive about once a second, honours the head command (range label,
sector limits, step, bins, ADInterval, 8/4-bit, sector ping-pong or continuous rotation) and
times each ping like a real head: the acoustic round trip (2 × range / c), a motor step, and
the bytes of the request and the reply on a 115200-baud line. At the thesis's settings (5 m,
90° sector, 0.9° step, 200 bins) that is ≈ 40 ms a ping and ≈ 4 s a sweep (§1.6.3). All
times are divided by ``time_scale`` so tests can run faster than real time.

The bins come from a *scene*: any object with
``ping(time_s, bearing_rad, n_bins, bin_spacing_m) -> np.ndarray`` (uint8, (n_bins,)).
:class:`BlobScene` is a small default (one target, a seabed, speckle).
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
import tty
from typing import NamedTuple, Sequence

import numpy as np

from ..core import equations
from ..core.config.sonar import SonarProcessingConfig, SonarSettings
from . import codec
from .codec import AliveInfo, HdCtrl, HeadCommand, HeadStatus
from .parser import SeaNetParser

__all__ = ["BlobScene", "Fault", "MicronEmulator", "FAULT_KINDS", "ping_duration_s",
           "MOTOR_STEP_S", "REBOOT_S"]

#: Seconds the motor takes for one step between pings (the rest of a ping's time is the
#: acoustic round trip and the serial transfer); chosen so that a thesis sweep takes ≈ 4 s.
MOTOR_STEP_S = 0.010
#: Seconds a rebooting head stays silent before its first mtAlive.
REBOOT_S = 1.0
#: The emulated medium's speed of sound (m/s).
EMULATOR_SOUND_SPEED = 1500.0

FAULT_KINDS = ("garbage", "drop", "split", "reboot", "silence", "moterr")


def ping_duration_s(cmd: HeadCommand, baudrate: int = SonarSettings.baudrate,
                    sound_speed: float = EMULATOR_SOUND_SPEED) -> float:
    """Real-time seconds one ping takes (before ``time_scale``): round trip to the last bin,
    one motor step, and the mtSendData request plus the mtHeadData reply on the line (10 bits
    a byte, 8N1)."""
    n_bytes = cmd.n_bins if cmd.eight_bit else (cmd.n_bins + 1) // 2
    spacing = codec.ad_interval_to_bin_spacing(cmd.ad_interval, sound_speed)
    acoustic = 2.0 * cmd.n_bins * spacing / sound_speed
    wire = (18 + codec.packet_size(31 + n_bytes)) * 10.0 / baudrate
    return acoustic + MOTOR_STEP_S + wire


class BlobScene:
    """A tiny default scene: one blob target, a flat seabed beyond some range, speckle.

    Args:
        target_range_m, target_bearing_rad: where the target sits.
        target_size_m: its radius (sets its extent in range and bearing).
        seabed_range_m: range at which the seabed return starts on every bearing.
        noise: mean speckle level (0–255 scale, Rayleigh distributed).
        seed: random seed (the speckle is deterministic for a given seed and call order).
    """

    def __init__(self, target_range_m: float = 1.5, target_bearing_rad: float = 0.1,
                 target_size_m: float = 0.12, target_strength: float = 220.0,
                 seabed_range_m: float = 4.0, seabed_strength: float = 110.0,
                 noise: float = 12.0, seed: int = 0,
                 beam_width_rad: float = SonarProcessingConfig.beam_width_rad) -> None:
        self.target_range_m = target_range_m
        self.target_bearing_rad = target_bearing_rad
        self.target_size_m = target_size_m
        self.target_strength = target_strength
        self.seabed_range_m = seabed_range_m
        self.seabed_strength = seabed_strength
        self.noise = noise
        self.beam_width_rad = beam_width_rad
        self._rng = np.random.default_rng(seed)

    def ping(self, time_s: float, bearing_rad: float, n_bins: int, bin_spacing_m: float) -> np.ndarray:
        r = equations.bin_range_m(np.arange(n_bins), bin_spacing_m)
        out = self._rng.rayleigh(self.noise / math.sqrt(math.pi / 2), n_bins)
        # Target: Gaussian in range (its radius) and in bearing (its angular size ⊕ the beam).
        ang = math.hypot(self.target_size_m / max(self.target_range_m, 1e-3), self.beam_width_rad / 2)
        db = math.remainder(bearing_rad - self.target_bearing_rad, 2 * math.pi)
        w = math.exp(-0.5 * (db / ang) ** 2)
        out += self.target_strength * w * np.exp(-0.5 * ((r - self.target_range_m) / (self.target_size_m / 2)) ** 2)
        sb = r >= self.seabed_range_m
        out[sb] += self.seabed_strength * np.exp(-(r[sb] - self.seabed_range_m) / 0.5)
        return np.clip(out, 0, 255).astype(np.uint8)


class _Out(NamedTuple):
    """A scheduled write: ``kind`` is "packet", "garbage", "part" (first half of a split
    packet) or "last" (its second half; ``whole`` is the complete packet, for the log)."""

    due: float
    data: bytes
    kind: str
    whole: bytes = b""


class Fault(NamedTuple):
    """A fault to inject when the head answers its ``at_ping``-th mtSendData (0-based).

    kind: ``"garbage"`` (``n_bytes`` random bytes before the reply), ``"drop"`` (no reply),
    ``"split"`` (the reply in two halves ``delay_s`` apart), ``"reboot"`` (the head reboots
    instead of replying), ``"silence"`` (the head says nothing and ignores everything for
    ``duration_s``), ``"moterr"`` (the reply carries the MotErr flag and the head stops
    answering mtSendData until it gets a new mtHeadCommand). Times are real-time seconds,
    divided by ``time_scale`` like everything else.
    """

    kind: str
    at_ping: int
    n_bytes: int = 64
    delay_s: float = 0.3
    duration_s: float = 2.0


class MicronEmulator:
    """Emulated Micron DST head.

    Args:
        scene: bin source (default :class:`BlobScene`).
        time_scale: speed-up of every modelled time (ping, alive period, reboot).
        faults: :class:`Fault` list.
        alive_period_s: seconds between mtAlive messages (≈ 1 s on real heads).
        baudrate: line speed used for the timing model.
        seed: seeds the garbage bytes.

    Attributes:
        sent: every packet sent, as (time its write began, wire bytes), in order.
        garbage: (time, bytes) of every garbage burst sent.
        received: every packet received (Packet).
        n_pings: mtSendData requests answered with mtHeadData.
        command: the current HeadCommand, or None when the head has no parameters.
        port: the path (pty) or URL (socket) to connect to, once started.

    Use :meth:`open_pty` or :meth:`serve_socket`, then :meth:`close` (or a ``with`` block).
    """

    def __init__(self, scene=None, *, time_scale: float = 1.0, faults: Sequence[Fault] = (),
                 alive_period_s: float = 1.0, baudrate: int = SonarSettings.baudrate, seed: int = 0,
                 node: int = codec.NODE_SONAR) -> None:
        if time_scale <= 0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        for f in faults:
            if f.kind not in FAULT_KINDS:
                raise ValueError(f"unknown fault kind {f.kind!r}; expected one of {FAULT_KINDS}")
        self.scene = scene if scene is not None else BlobScene()
        self.time_scale = float(time_scale)
        self.faults = {f.at_ping: f for f in faults}
        self.alive_period_s = alive_period_s
        self.baudrate = baudrate
        self.node = node
        self._rng = np.random.default_rng(seed)
        self.sent: list[tuple[float, bytes]] = []
        self.garbage: list[tuple[float, bytes]] = []
        self.received: list = []
        self.n_pings = 0
        self.n_requests = 0
        self.command: HeadCommand | None = None
        self.port: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fd: int | None = None  # pty master
        self._slave_fd: int | None = None
        self._lsock: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._parser = SeaNetParser()
        self._t0 = time.monotonic()
        self._reset_head()

    # ------------------------------------------------------------------ transport
    def open_pty(self) -> str:
        """Start on a new pseudo-terminal; returns the slave's path (e.g. ``/dev/pts/7``)."""
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: a plain 8-bit line
        # Writes wait for room with a timeout (``_write``), not in a blocking write: with no
        # reader the pty's buffer fills, and a thread stuck in os.write never saw ``close``
        # (its 5 s join, then a process that outlived its SIGINT).
        os.set_blocking(master, False)
        self._fd, self._slave_fd = master, slave
        self.port = os.ttyname(slave)
        self._start()
        return self.port

    def serve_socket(self, port: int = 0, host: str = "127.0.0.1") -> str:
        """Start a TCP server (one client at a time); returns a ``socket://host:port`` URL."""
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind((host, port))
        ls.listen(1)
        self._lsock = ls
        self.port = f"socket://{host}:{ls.getsockname()[1]}"
        self._start()
        return self.port

    def _start(self) -> None:
        self._t0 = time.monotonic()
        self._next_alive = self._t0
        self._thread = threading.Thread(target=self._run, name="MicronEmulator", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for fd in (self._fd, self._slave_fd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._fd = self._slave_fd = None
        for s in (self._conn, self._lsock):
            if s is not None:
                s.close()
        self._conn = self._lsock = None

    def __enter__(self) -> "MicronEmulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _read(self, timeout: float) -> bytes:
        if self._fd is not None:
            r, _, _ = select.select([self._fd], [], [], timeout)
            if r:
                try:
                    return os.read(self._fd, 4096)
                except OSError:
                    return b""
            return b""
        # socket mode
        if self._conn is None:
            r, _, _ = select.select([self._lsock], [], [], timeout)
            if r:
                self._conn, _ = self._lsock.accept()
                self._parser = SeaNetParser()
            return b""
        r, _, _ = select.select([self._conn], [], [], timeout)
        if r:
            try:
                data = self._conn.recv(4096)
            except OSError:
                data = b""
            if not data:  # client went away: wait for the next one
                self._conn.close()
                self._conn = None
            return data
        return b""

    def _write(self, data: bytes) -> None:
        if self._fd is not None:
            fd, view = self._fd, memoryview(data)
            while view:
                try:
                    n = os.write(fd, view)
                except BlockingIOError:  # the buffer is full: wait for room, or stop
                    if self._stop.is_set():
                        return
                    try:
                        select.select([], [fd], [], 0.1)
                    except (OSError, ValueError):  # closed meanwhile
                        return
                    continue
                except OSError:  # the line is gone (closed)
                    return
                view = view[n:]
        elif self._conn is not None:
            try:
                self._conn.sendall(data)
            except OSError:
                pass

    # ------------------------------------------------------------------ head state
    def _reset_head(self) -> None:
        self.command = None
        self._sent_cfg = False
        self._bearing = codec.BEARING_AHEAD
        self._dir = 1
        self._alives = True
        self._moterr = False
        self._queue: list[_Out] = []
        self._busy_until = 0.0
        self._silent_until = 0.0
        self._hold_until = 0.0

    def now_s(self) -> float:
        """Emulated head time (seconds since start, in modelled time)."""
        return (time.monotonic() - self._t0) * self.time_scale

    def _scaled(self, seconds: float) -> float:
        return seconds / self.time_scale

    def _send_packet(self, pkt: codec.Packet, due: float | None = None) -> None:
        # Never inside a split packet: a head writes one packet at a time.
        due = max(time.monotonic() if due is None else due, self._hold_until)
        self._queue.append(_Out(due, codec.encode_packet(pkt), "packet"))

    def _alive(self) -> codec.Alive:
        info = AliveInfo.MOTOR_ON
        if self.command is None:
            info |= AliveInfo.NO_PARAMS | AliveInfo.CENTRED
        else:
            info |= AliveInfo.IN_SCAN | AliveInfo.MOTORING
        if self._dir > 0:
            info |= AliveInfo.DIR
        if self._sent_cfg:
            info |= AliveInfo.SENT_CFG
        ms = int(self.now_s() * 1000) & 0xFFFFFFFF
        return codec.Alive(0, ms, self._bearing, info)

    def _version(self) -> codec.VersionData:
        return codec.VersionData(software_version=0x20, info_bits=0x11, serial=4242,
                                 program_length=123456, checksum=0xBEEF, node_id=self.node)

    def _bbuser(self) -> codec.BBUserData:
        # 250 bytes like a DST head's block; deliberately includes '@' and LF values.
        return codec.BBUserData(bytes((i * 37 + 0x40) % 256 for i in range(250)))

    def _sector_offset(self, cmd: HeadCommand) -> tuple[int, int]:
        """(offset of the transducer from the left limit, sector width), moving it onto the
        nearer limit first if it lies outside the sector (new limits)."""
        width = (cmd.right_limit - cmd.left_limit) % codec.GRAD16_PER_TURN
        off = (self._bearing - cmd.left_limit) % codec.GRAD16_PER_TURN
        if off > width:
            off = 0 if off - width > (codec.GRAD16_PER_TURN - off) else width
            self._bearing = (cmd.left_limit + off) % codec.GRAD16_PER_TURN
        return off, width

    def _step(self, cmd: HeadCommand) -> None:
        if cmd.continuous:
            self._bearing = (self._bearing + self._dir * cmd.step) % codec.GRAD16_PER_TURN
            return
        off, width = self._sector_offset(cmd)
        if (off >= width and self._dir > 0) or (off <= 0 and self._dir < 0):
            self._dir = -self._dir  # parked on a limit, facing out: turn round first
        off += self._dir * cmd.step
        if off >= width:
            off, self._dir = width, -1
        elif off <= 0:
            off, self._dir = 0, 1
        self._bearing = (cmd.left_limit + off) % codec.GRAD16_PER_TURN

    def _head_data(self, cmd: HeadCommand) -> codec.Packet:
        spacing = codec.ad_interval_to_bin_spacing(cmd.ad_interval, EMULATOR_SOUND_SPEED)
        bins = self.scene.ping(self.now_s(), codec.bearing_to_rad(self._bearing), cmd.n_bins, spacing)
        bins = np.asarray(bins, dtype=np.uint8)
        if bins.shape != (cmd.n_bins,):
            raise ValueError(f"scene returned bins of shape {bins.shape}, expected ({cmd.n_bins},)")
        if cmd.continuous:
            sweep = 0
        elif self._bearing == cmd.left_limit:
            sweep = 1
        elif self._bearing == cmd.right_limit:
            sweep = 2
        else:
            sweep = 0
        hd = (cmd.hd_ctrl & ~HdCtrl.SCANRIGHT) | (HdCtrl.SCANRIGHT if self._dir > 0 else 0)
        status = (HeadStatus.ADC8ON if cmd.eight_bit else 0) | (HeadStatus.MOTERR if self._moterr else 0)
        return codec.encode_head_data(
            bins=bins, bearing=self._bearing, eight_bit=cmd.eight_bit, ad_interval=cmd.ad_interval,
            range_scale=cmd.range_scale, left_limit=cmd.left_limit, right_limit=cmd.right_limit,
            step=cmd.step, gain=cmd.gain_ch1, hd_ctrl=hd, head_status=status, sweep_code=sweep,
            slope=cmd.slope_ch1, ad_span=cmd.ad_span, ad_low=cmd.ad_low, tx_node=self.node)

    # ------------------------------------------------------------------ protocol
    def _handle(self, pkt: codec.Packet) -> None:
        now = time.monotonic()
        self.received.append(pkt)
        if now < self._silent_until:
            return
        if pkt.rx_node != self.node:
            return
        mt = pkt.type
        if mt == codec.mtReBoot:
            self._reset_head()
            self._next_alive = now + self._scaled(REBOOT_S)
            self._silent_until = self._next_alive
        elif mt == codec.mtSendVersion:
            self._send_packet(codec.encode_version(self._version(), tx_node=self.node))
        elif mt == codec.mtSendBBUser:
            self._send_packet(codec.encode_bbuser(self._bbuser(), tx_node=self.node))
            self._sent_cfg = True
        elif mt == codec.mtHeadCommand:
            try:
                cmd = codec.decode_head_command(pkt)
            except ValueError:
                return
            if cmd.n_bins < 1 or cmd.step < 1 or cmd.ad_interval < 1:
                return
            self.command = cmd
            self._moterr = False
            self._dir = 1 if cmd.hd_ctrl & HdCtrl.SCANRIGHT else -1
            if not cmd.continuous:
                self._sector_offset(cmd)
            self._next_alive = min(self._next_alive, now + self._scaled(0.05))
        elif mt == codec.mtStopAlives:
            self._alives = False
        elif mt == codec.mtSendData:
            self.n_requests += 1
            cmd = self.command
            if cmd is None or self._moterr:
                return
            k = self.n_pings
            fault = self.faults.pop(k, None)
            start = max(now, self._busy_until)
            due = start + self._scaled(ping_duration_s(cmd, self.baudrate))
            self._busy_until = due
            if fault is not None and fault.kind == "drop":
                self.n_pings += 1
                self._step(cmd)
                return
            if fault is not None and fault.kind == "reboot":
                self._reset_head()
                self._next_alive = now + self._scaled(REBOOT_S)
                self._silent_until = self._next_alive
                return
            if fault is not None and fault.kind == "silence":
                self._silent_until = now + self._scaled(fault.duration_s)
                self._next_alive = self._silent_until
                self._queue.clear()
                return
            if fault is not None and fault.kind == "moterr":
                self._moterr = True
            reply = self._head_data(cmd)
            self.n_pings += 1
            self._step(cmd)
            if fault is not None and fault.kind == "garbage":
                junk = self._rng.integers(0, 256, fault.n_bytes, dtype=np.uint8).tobytes()
                self._queue.append(_Out(due, junk, "garbage"))
            if fault is not None and fault.kind == "split":
                wire = codec.encode_packet(reply)
                h = len(wire) // 2
                self._queue.append(_Out(due, wire[:h], "part"))
                self._queue.append(_Out(due + self._scaled(fault.delay_s), wire[h:], "last", wire))
                self._busy_until = self._hold_until = due + self._scaled(fault.delay_s)
            else:
                self._send_packet(reply, due)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            # periodic alive
            if self._alives and now >= self._next_alive and now >= self._silent_until:
                self._send_packet(codec.encode_alive(self._alive(), tx_node=self.node))
                self._next_alive = now + self._scaled(self.alive_period_s)
            # due output
            if self._queue:
                self._queue.sort(key=lambda q: q.due)  # stable: equal times keep their order
                while self._queue and self._queue[0].due <= now:
                    item = self._queue.pop(0)
                    t = time.time()  # when the write began
                    self._write(item.data)
                    if item.kind == "packet":
                        self.sent.append((t, item.data))
                    elif item.kind == "last":
                        self.sent.append((t, item.whole))
                    elif item.kind == "garbage":
                        self.garbage.append((t, item.data))
            # wait for input or the next due event
            nxt = [self._next_alive] if self._alives else []
            if self._queue:
                nxt.append(min(q.due for q in self._queue))
            timeout = max(0.0, min(nxt) - time.monotonic()) if nxt else 0.05
            data = self._read(min(timeout, 0.05))
            if data:
                for pkt in self._parser.feed(data):
                    self._handle(pkt)
