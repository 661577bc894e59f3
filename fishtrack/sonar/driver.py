"""Tritech Micron driver over pyserial: handshake, configuration, ping loop, recording.

``MicronDriver(port_url, settings)`` opens anything ``serial.serial_for_url`` does (a device
such as ``/dev/ttyUSB0``, a pty path, ``socket://host:port``, ``loop://``) at 115200 8N1 by
default and speaks the surface side of SeaNet (packets: :mod:`fishtrack.sonar.codec`):

handshake
    wait for an mtAlive → mtReBoot (and wait for the rebooted head's mtAlive) →
    mtSendVersion / mtVersionData → mtSendBBUser / mtBBUserData → mtHeadCommand → wait for
    an mtAlive without the "no params" flag.
ping loop
    mtSendData → mtHeadData. A silent head gets the request again after
    ``reply_timeout_s``; after ``resend_params_after`` consecutive timeouts the head command
    is sent again, after ``rehandshake_after`` the whole handshake is redone. An mtHeadData
    with the MotErr flag makes the driver re-send the parameters (its bearing is not trusted
    and the ping is not yielded; capture readers apply the same rule,
    ``codec.head_data_rejection``, and list it in ``PingList.rejected``); an mtAlive with
    "no params" during the loop (the head rebooted) or a HdPwrLoss flag makes it redo the
    handshake.
silence
    a head that stays silent through a whole failed handshake (a cable fault, a power cut)
    does not end the session: the handshake is tried again after ``reconnect_backoff_s``,
    doubling up to ``reconnect_backoff_max_s``, reading (and recording) all the while, until
    the head answers, the caller's ``duration_s`` is over, or the head has been silent for
    ``give_up_after_s`` (then :class:`SonarError` says so). A port that fails (a pulled USB
    adapter) is an immediate :class:`SonarError`.
recording
    every read from the port and every write to it goes to a :class:`CaptureWriter` record
    with its time, flushed at once, so nothing already received is lost if the cable is
    pulled or the process killed.
shutdown
    :meth:`close` sends mtStopAlives (the head then stops chattering on the line), flushes
    the recording and closes the port.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from typing import Callable, Iterator

import serial

from ..core.config.sonar import SonarSettings
from . import codec
from .capture import RX, TX, CaptureWriter
from .codec import HeadStatus, Packet
from .parser import SeaNetParser
from .ping import SonarPing

__all__ = ["MicronDriver", "DriverStats", "SonarError", "HeadSilent"]

#: How long one read from the port blocks at most (seconds); short, so timeouts are precise.
_READ_SLICE_S = 0.02


class SonarError(RuntimeError):
    """The head did not answer as the protocol requires (after the configured retries)."""


class HeadSilent(SonarError):
    """A handshake got no answer from the head (the line may come back: see ``pings``)."""


@dataclasses.dataclass
class DriverStats:
    """Counters of a driver session."""

    pings: int = 0  # mtHeadData pings delivered
    requests: int = 0  # mtSendData sent
    timeouts: int = 0  # mtSendData that got no reply in time
    resends: int = 0  # mtSendData sent again after a timeout
    param_resends: int = 0  # mtHeadCommand sent again (timeouts or MotErr)
    handshakes: int = 0  # handshakes completed
    handshake_failures: int = 0  # handshakes that got no answer (retried with backoff)
    reboots: int = 0  # head reboots noticed mid-scan
    moterr: int = 0  # mtHeadData with MotErr
    packets: int = 0  # packets received
    bytes_rx: int = 0
    bytes_tx: int = 0
    bytes_skipped: int = 0  # received bytes that belonged to no valid packet (running count)
    skipped: list = dataclasses.field(default_factory=list)  # the parser's Skip runs (its list)


class MicronDriver:
    """Surface-side driver of a Tritech Micron.

    Args:
        port_url: a serial device, pty path or pyserial URL (``socket://``, ``loop://`` …).
        settings: :class:`SonarSettings` (thesis defaults).
        capture_path: if given, a ``.ftsonar`` recording of everything read and written.
        capture_existing: what to do when *capture_path* exists: "overwrite", "fail" or
            "append" (see :class:`~fishtrack.sonar.capture.CaptureWriter`).
        on_ping: called with each :class:`SonarPing` as it arrives.
        log: called with one-line status messages (default: silent).

    Example::

        with MicronDriver("/dev/ttyUSB0", capture_path="dive.ftsonar") as drv:
            for ping in drv.pings(duration_s=60):
                ...
    """

    def __init__(self, port_url: str, settings: SonarSettings | None = None, *,
                 capture_path=None, capture_meta: dict | None = None,
                 capture_existing: str = "overwrite",
                 on_ping: Callable[[SonarPing], None] | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self.port_url = str(port_url)
        self.settings = settings if settings is not None else SonarSettings()
        self.command = codec.head_command_from_settings(self.settings)
        self.capture_path = capture_path
        self._capture_meta = capture_meta or {}
        self._capture_existing = capture_existing
        self.on_ping = on_ping
        self._log = log or (lambda msg: None)
        self.stats = DriverStats()
        self.version: codec.VersionData | None = None
        self.bbuser: codec.BBUserData | None = None
        self.last_alive: codec.Alive | None = None
        self._ser = None
        self._writer: CaptureWriter | None = None
        self._parser = SeaNetParser()
        self._inbox: collections.deque[tuple[float, Packet]] = collections.deque()
        self._reboot_seen = False
        self._consecutive_timeouts = 0
        self._last_heard = time.monotonic()  # when a packet last arrived
        self._deadline: float | None = None  # end of the current ``pings`` run (monotonic)

    # ------------------------------------------------------------------ port
    def open(self) -> "MicronDriver":
        """Open the port (115200 8N1 by default) and the recording."""
        s = self.settings
        try:
            self._ser = serial.serial_for_url(self.port_url, baudrate=s.baudrate, bytesize=8,
                                              parity="N", stopbits=1, timeout=_READ_SLICE_S,
                                              write_timeout=2.0)
        except (serial.SerialException, ValueError) as e:
            raise SonarError(f"cannot open sonar port {self.port_url!r}: {e}") from e
        if self.capture_path is not None:
            meta = {"source": self.port_url, "settings": dataclasses.asdict(s),
                    "head_command": self.command._asdict()}
            meta["head_command"]["v3b_extra"] = meta["head_command"]["v3b_extra"].hex()
            meta.update(self._capture_meta)
            try:
                self._writer = CaptureWriter(self.capture_path, meta, existing=self._capture_existing)
            except BaseException:
                self._ser.close()
                self._ser = None
                raise
        self._last_heard = time.monotonic()
        return self

    def close(self, *, stop_alives: bool = True) -> None:
        """Clean shutdown: mtStopAlives (optional), flush and close the recording and port."""
        try:
            if self._ser is not None and stop_alives:
                try:
                    self._send(codec.encode_simple(codec.mtStopAlives, rx_node=self.settings.head_node,
                                                   tx_node=self.settings.host_node))
                    self._ser.flush()
                    self._drain()  # keep what is still in flight in the recording
                except (SonarError, serial.SerialException, OSError):
                    pass  # the line is gone: nothing more to say or to record
        finally:
            if self._ser is not None:
                try:
                    self._ser.close()
                except (serial.SerialException, OSError):
                    pass
                self._ser = None
            if self._writer is not None:
                self._writer.close()
                self._writer = None

    def __enter__(self) -> "MicronDriver":
        if self._ser is None:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ I/O
    def _send(self, pkt: Packet) -> None:
        data = codec.encode_packet(pkt)
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as e:
            raise SonarError(f"sonar line on {self.port_url} lost while writing: {e}") from e
        self.stats.bytes_tx += len(data)
        if self._writer is not None:
            self._writer.write(time.time(), TX, data)

    def _pump(self, timeout: float) -> int:
        """Read what arrives within *timeout* s (returns after the first read that got bytes)."""
        end = time.monotonic() + timeout
        got = 0
        while True:
            try:
                n = self._ser.in_waiting
                data = self._ser.read(n if n > 0 else 1)
            except (serial.SerialException, OSError) as e:
                # A pulled cable: everything read so far is already in the recording.
                raise SonarError(f"sonar line on {self.port_url} lost: {e}") from e
            if data:
                t = time.time()
                if self._writer is not None:
                    self._writer.write(t, RX, data)
                self.stats.bytes_rx += len(data)
                got += len(data)
                for p in self._parser.feed(data):
                    self.stats.packets += 1
                    self._inbox.append((t, p))
                    self._last_heard = time.monotonic()
                # O(1): the parser's own list and running count, nothing re-summed
                self.stats.skipped = self._parser.skipped
                self.stats.bytes_skipped = self._parser.skipped_bytes
                return got
            if time.monotonic() >= end:
                return got

    def _drain(self, quiet_s: float = 0.2, max_s: float = 1.0) -> None:
        """Read until the line has been quiet for *quiet_s* (at most *max_s* in all)."""
        end = time.monotonic() + max_s
        while time.monotonic() < end and self._pump(quiet_s):
            pass

    def _note(self, t: float, p: Packet) -> None:
        """Bookkeeping for any received packet (mtAlive state, reboots)."""
        if p.type == codec.mtAlive:
            try:
                self.last_alive = codec.decode_alive(p)
            except ValueError:
                return

    def _wait_for(self, want: Callable[[Packet], bool], timeout: float,
                  watch_reboot: bool = False) -> tuple[float, Packet] | None:
        """Pump until a packet with ``want(p)`` arrives (returned) or *timeout* s pass (None).

        With ``watch_reboot``, an mtAlive saying "no params" stops the wait (the head rebooted;
        ``self._reboot_seen`` is set and None returned).
        """
        end = time.monotonic() + timeout
        while True:
            while self._inbox:
                t, p = self._inbox.popleft()
                self._note(t, p)
                if want(p):
                    return t, p
                if watch_reboot and p.type == codec.mtAlive and self.last_alive is not None \
                        and self.last_alive.no_params:
                    self._reboot_seen = True
                    return None
            left = end - time.monotonic()
            if left <= 0:
                return None
            self._pump(min(left, _READ_SLICE_S * 5))

    @staticmethod
    def _alive_flags(p: Packet) -> codec.Alive | None:
        if p.type != codec.mtAlive:
            return None
        try:
            return codec.decode_alive(p)
        except ValueError:
            return None

    @staticmethod
    def _is(mt: int) -> Callable[[Packet], bool]:
        return lambda p: p.type == mt

    # ------------------------------------------------------------------ handshake
    def _cmd(self, mt: int) -> Packet:
        return codec.encode_simple(mt, tx_node=self.settings.host_node, rx_node=self.settings.head_node)

    def _request(self, mt_send: int, mt_reply: int, timeout: float, tries: int = 2) -> Packet | None:
        for _ in range(tries):
            self._send(self._cmd(mt_send))
            r = self._wait_for(self._is(mt_reply), timeout)
            if r is not None:
                return r[1]
        return None

    def handshake(self, *, reboot: bool = True) -> None:
        """Bring the head from power-up (or any state) to configured and ready to ping.

        Raises:
            HeadSilent: (a :class:`SonarError`) the head did not answer after
                ``settings.handshake_retries`` tries. ``pings`` retries it with backoff.
        """
        if self._ser is None:
            self.open()
        s = self.settings
        why = "no attempt"
        for attempt in range(1, s.handshake_retries + 1):
            self._log(f"handshake attempt {attempt}")
            alive = self._wait_for(self._is(codec.mtAlive), s.alive_timeout_s)
            if alive is None:
                why = f"no mtAlive within {s.alive_timeout_s} s"
                # The head may have had its alives stopped: reboot it anyway.
            if reboot or alive is None:
                self._send(self._cmd(codec.mtReBoot))
                self._inbox.clear()
                # The rebooted head announces itself with "no params".
                fresh = self._wait_for(lambda p: getattr(self._alive_flags(p), "no_params", False),
                                       s.alive_timeout_s)
                if fresh is None:
                    why = f"no mtAlive within {s.alive_timeout_s} s after mtReBoot"
                    continue
            ver = self._request(codec.mtSendVersion, codec.mtVersionData, s.handshake_timeout_s)
            if ver is None:
                why = "no mtVersionData"
                continue
            self.version = codec.decode_version(ver)
            bb = self._request(codec.mtSendBBUser, codec.mtBBUserData, s.handshake_timeout_s)
            if bb is None:
                why = "no mtBBUserData"
                continue
            self.bbuser = codec.decode_bbuser(bb)
            if not self.configure():
                why = "the head still reports 'no params' after mtHeadCommand"
                continue
            self.stats.handshakes += 1
            self._log("handshake complete")
            return
        raise HeadSilent(f"Micron on {self.port_url}: handshake failed after {s.handshake_retries} "
                         f"tries ({why})")

    def _handshake_until_answer(self, *, reboot: bool = True) -> bool:
        """Handshake, retried with backoff while the head is silent (module docstring).

        Returns True when the head is configured, False when the current ``pings`` run's
        duration ended first.

        Raises:
            SonarError: silent for ``settings.give_up_after_s``, or the port failed.
        """
        s = self.settings
        wait = s.reconnect_backoff_s
        while True:
            try:
                self.handshake(reboot=reboot)
                return True
            except HeadSilent as e:
                self.stats.handshake_failures += 1
                now = time.monotonic()
                silent = now - self._last_heard
                if s.give_up_after_s is not None and silent >= s.give_up_after_s:
                    raise SonarError(f"Micron on {self.port_url}: no answer from the head for {silent:.1f} s, "
                                     f"giving up (give_up_after_s = {s.give_up_after_s:g}); last: {e}") from e
                if self._deadline is not None and now >= self._deadline:
                    self._log(f"head silent for {silent:.1f} s when the run's duration ended")
                    return False
                pause = wait
                if self._deadline is not None:
                    pause = min(pause, self._deadline - now)
                if s.give_up_after_s is not None:
                    pause = min(pause, s.give_up_after_s - silent)
                self._log(f"head silent for {silent:.1f} s ({e}); handshaking again in {pause:.1f} s")
                # Keep reading (and recording); any packet means the head is back: go at once.
                self._wait_for(lambda p: True, max(pause, 0.0))
                wait = min(wait * 2, s.reconnect_backoff_max_s)
                reboot = True

    def configure(self, settings: SonarSettings | None = None) -> bool:
        """Send the mtHeadCommand (for *settings*, or the current ones) and wait for an mtAlive
        without "no params". Returns whether it came within the handshake timeout."""
        if settings is not None:
            self.settings = settings
            self.command = codec.head_command_from_settings(settings)
        self._send(codec.encode_head_command(self.command, tx_node=self.settings.host_node,
                                             rx_node=self.settings.head_node))
        ok = self._wait_for(lambda p: getattr(self._alive_flags(p), "no_params", True) is False,
                            self.settings.handshake_timeout_s)
        return ok is not None

    # ------------------------------------------------------------------ pings
    def _resend_params(self) -> None:
        self.stats.param_resends += 1
        self._log("re-sending head parameters")
        self.configure()

    def ping(self) -> SonarPing | None:
        """Request one ping and wait for it; handles one timeout / MotErr / reboot event.

        Returns the ping, or None when this request produced none (the caller loops).
        """
        s = self.settings
        self._send(codec.encode_send_data(int((time.time() % 86400) * 1000),
                                          tx_node=s.host_node, rx_node=s.head_node))
        self.stats.requests += 1
        self._reboot_seen = False
        head = s.head_node
        r = self._wait_for(lambda p: p.type == codec.mtHeadData and p.tx_node == head,
                           s.reply_timeout_s, watch_reboot=True)
        if self._reboot_seen:
            self.stats.reboots += 1
            self._consecutive_timeouts = 0
            self._log("head rebooted mid-scan: handshaking again")
            self._handshake_until_answer(reboot=False)
            return None
        if r is None:
            self.stats.timeouts += 1
            self._consecutive_timeouts += 1
            n = self._consecutive_timeouts
            if n >= s.rehandshake_after:
                self._log(f"{n} timeouts in a row: handshaking again")
                self._consecutive_timeouts = 0
                self._handshake_until_answer()
            elif n % s.resend_params_after == 0:
                self._resend_params()
            self.stats.resends += 1
            return None
        self._consecutive_timeouts = 0
        t, p = r
        try:
            hd = codec.decode_head_data(p)
        except ValueError as e:
            self._log(f"bad mtHeadData: {e}")
            return None
        why = codec.head_data_rejection(hd)  # the rule the capture readers apply too
        if why is not None and hd.head_status & HeadStatus.MOTERR:
            self.stats.moterr += 1
            self._resend_params()
            return None
        if why is not None:  # HdPwrLoss: the head is in its reset state
            self.stats.reboots += 1
            self._handshake_until_answer()
            return None
        ping = codec.head_data_to_ping(hd, t, s.sound_speed_mps)._replace(offset=p.offset)
        self.stats.pings += 1
        if self.on_ping is not None:
            self.on_ping(ping)
        return ping

    def pings(self, *, duration_s: float | None = None, max_pings: int | None = None,
              handshake: bool = True) -> Iterator[SonarPing]:
        """Handshake (unless told not to), then yield pings until *duration_s* seconds have
        passed or *max_pings* pings were delivered (forever if neither is given).

        A silent head is retried with backoff (module docstring) within the duration.

        Raises:
            SonarError: the port failed, or the head was silent for ``give_up_after_s``.
        """
        if self._ser is None:
            self.open()
        end = None if duration_s is None else time.monotonic() + duration_s
        self._deadline = end
        try:
            if handshake and not self._handshake_until_answer():
                return
            self._consecutive_timeouts = 0
            n = 0
            while (end is None or time.monotonic() < end) and (max_pings is None or n < max_pings):
                p = self.ping()
                if p is not None:
                    n += 1
                    yield p
        finally:
            self._deadline = None

    def run(self, *, duration_s: float | None = None, max_pings: int | None = None) -> int:
        """Like :meth:`pings`, discarding them (``on_ping`` and the recording still get them);
        returns the number of pings."""
        return sum(1 for _ in self.pings(duration_s=duration_s, max_pings=max_pings))
