"""Sonar capture files: our own ``.ftsonar`` recording format and the UDP-hub CSV of the field
capture; ``open_pings`` reads any supported capture (also SeaNet ``.V4LOG``).

``.ftsonar`` layout (little-endian)::

    header   8 s   magic b"FTSONAR\\x01"
             u32   header JSON length J
             J     UTF-8 JSON: {"format": 2, "created_unix": …, "source": …, "settings": {…}}
    records  f64   receive time (POSIX seconds)
             u8    direction: 0 = bytes received from the head, 1 = bytes sent to it
             u32   n, the number of raw bytes
             u32   CRC-32 (zlib's) of the 13 bytes before it and the raw bytes (format 2);
                   of the raw bytes only in format 1 files
             n     the raw bytes exactly as read from / written to the port

Records hold raw port bytes (whole reads, garbage included), not decoded packets, so a
recording keeps everything the line carried and re-parsing it reproduces what the driver saw;
a packet's receive time is the time of the read that completed it. :class:`CaptureWriter`
flushes every record as it is written, so a pulled cable or a killed process loses nothing
already received.

Damaged files: every record carries its own CRC, so damage costs only the records it hits. The
reader keeps every good record; a record with a bad CRC, an impossible direction or time, or
bytes between records that form none (garbage appended to the file, a damaged length) are
reported in ``problems`` as (file offset, bytes dropped, reason) with a warning, and reading
resumes at the next offset where a valid record starts (its CRC checked). A file cut short
(an incomplete final record) keeps all complete records and gives ``truncated_at``. A damaged
header JSON costs only the metadata (``meta`` is then ``{}``, a problem says why).
"""

from __future__ import annotations

import calendar
import json
import math
import os
import pathlib
import struct
import time
import warnings
import zlib
from typing import Iterable, NamedTuple

import numpy as np

from . import codec
from .codec import Packet
from .parser import DEFAULT_MAX_LENGTH, SeaNetParser
from .pinglist import PingList, pings_from_packets
from .v4log import V4LOG_SIGNATURE, read_v4log

__all__ = [
    "FTSONAR_MAGIC", "RX", "TX", "CaptureRecord", "CaptureContents", "CaptureWriter",
    "read_capture_records", "read_capture", "PingList", "pings_from_chunks",
    "UdpHubStream", "read_udphub_csv", "read_udphub_pings", "open_pings",
]

FTSONAR_MAGIC = b"FTSONAR\x01"
RX = 0  # bytes received from the head
TX = 1  # bytes sent to the head
_REC = struct.Struct("<dBII")


class CaptureRecord(NamedTuple):
    time_s: float
    direction: int  # RX or TX
    data: bytes
    offset: int  # file offset of the record


class CaptureContents(NamedTuple):
    """Everything in a ``.ftsonar`` file."""

    meta: dict
    records: list[CaptureRecord]
    truncated_at: int | None  # file offset of an incomplete final record, None if complete
    problems: list[tuple[int, int, str]] = []  # (file offset, bytes dropped, reason)


# =========================================================================================
# writer
# =========================================================================================
#: Format written by :class:`CaptureWriter`: 2 = the CRC covers the record's header too.
FTSONAR_FORMAT = 2
_HEAD13 = struct.Struct("<dBI")  # time, direction, length: what format 2's CRC covers first
#: What :class:`CaptureWriter` does with an existing file.
EXISTING_FILE_MODES = ("fail", "overwrite", "append")


def _record_crc(fmt: int, head13: bytes, data: bytes) -> int:
    return zlib.crc32(data, zlib.crc32(head13)) if fmt >= 2 else zlib.crc32(data)


class CaptureWriter:
    """Append-only ``.ftsonar`` writer that flushes every record.

    Args:
        path: file to write.
        meta: JSON-serialisable metadata stored in the header (settings, port, …).
        fsync: also ``os.fsync`` after each record (survives power loss, costs a disk sync).
        existing: what to do when *path* exists: ``"overwrite"`` (the default, as for any
            file written by a program), ``"fail"`` (``FileExistsError``), or ``"append"``:
            the file must be a readable ``.ftsonar``; it is cut after its last complete
            record (an incomplete one left by a killed recorder would otherwise sit in the
            middle), new records follow in the file's own format, and its header (with the
            first session's metadata) is kept — *meta* is then not written.

    Use as a context manager, or call :meth:`close`.

    Raises:
        FileExistsError: ``existing="fail"`` and the file exists.
        ValueError: ``existing="append"`` on a file that is not a ``.ftsonar`` capture.
    """

    def __init__(self, path, meta: dict | None = None, *, fsync: bool = False,
                 existing: str = "overwrite") -> None:
        if existing not in EXISTING_FILE_MODES:
            raise ValueError(f"existing must be one of {EXISTING_FILE_MODES}, got {existing!r}")
        self.path = pathlib.Path(path)
        self._fsync = fsync
        self.n_records = 0
        self.n_bytes = {RX: 0, TX: 0}
        if existing == "append" and self.path.exists():
            old = read_capture_records(self.path, warn=False)
            self.format = int(old.meta.get("format", 1)) if old.meta else FTSONAR_FORMAT
            end = self.path.stat().st_size
            if old.truncated_at is not None:
                end = old.truncated_at
            self._f = open(self.path, "r+b")
            self._f.truncate(end)
            self._f.seek(end)
            return
        if existing == "fail" and self.path.exists():
            raise FileExistsError(f"{self.path}: file exists (refusing to overwrite a capture)")
        self.format = FTSONAR_FORMAT
        head = {"format": self.format, "created_unix": time.time()}
        head.update(meta or {})
        head["format"] = self.format
        js = json.dumps(head, default=str).encode("utf-8")
        self._f = open(self.path, "wb")
        self._f.write(FTSONAR_MAGIC + struct.pack("<I", len(js)) + js)
        self._sync()

    def _sync(self) -> None:
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())

    def write(self, time_s: float, direction: int, data: bytes) -> None:
        """Append one record (raw bytes read from or written to the port) and flush it."""
        if direction not in (RX, TX):
            raise ValueError(f"direction must be RX (0) or TX (1), got {direction}")
        data = bytes(data)
        head13 = _HEAD13.pack(float(time_s), direction, len(data))
        self._f.write(head13 + struct.pack("<I", _record_crc(self.format, head13, data)) + data)
        self._sync()
        self.n_records += 1
        self.n_bytes[direction] += len(data)

    def close(self) -> None:
        if not self._f.closed:
            self._sync()
            self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed

    def __enter__(self) -> "CaptureWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# =========================================================================================
# reader
# =========================================================================================
#: Bit errors tolerated in the 8-byte magic before a file is "not a .ftsonar" (one flipped
#: bit must not lose a recording; two unrelated formats differ in far more bits).
_MAGIC_MAX_BIT_ERRORS = 2
#: Bytes scanned per numpy block when looking for the next valid record.
_RESYNC_BLOCK = 1 << 20


def _record_at(raw, pos: int, n: int, fmts) -> tuple[CaptureRecord | None, str]:
    """The record at *pos* → (record, "") or (None, why); why "cut": it runs past the end."""
    if pos + _REC.size > n:
        return None, "cut"
    t, d, ln, crc = _REC.unpack_from(raw, pos)
    if d not in (RX, TX):
        return None, f"direction {d} (not 0 or 1)"
    if not math.isfinite(t):
        return None, f"time {t} is not finite"
    body = pos + _REC.size
    if body + ln > n:
        return None, "cut"
    data = raw[body:body + ln]
    head13 = raw[pos:pos + 13]
    # (an empty record's format-1 CRC is 0: any run of zero bytes would pass it)
    if all(_record_crc(f, head13, data) != crc for f in fmts if f >= 2 or ln or fmts == (1,)):
        return None, "CRC mismatch"
    return CaptureRecord(t, d, bytes(data), pos), ""


def _resync(raw, start: int, n: int, fmts) -> int | None:
    """The first offset ≥ *start* where a valid record (CRC checked) starts and is followed
    by another (or by the end of the file), or None."""
    arr = np.frombuffer(raw, np.uint8)
    last = n - _REC.size  # a record header must fit
    p0 = start
    while p0 <= last:
        p1 = min(last + 1, p0 + _RESYNC_BLOCK)
        d = arr[p0 + 8:p1 + 8]
        for q in np.flatnonzero(d <= 1) + p0:
            q = int(q)
            (ln,) = struct.unpack_from("<I", raw, q + 9)
            if q + _REC.size + ln > n:
                continue
            if _record_at(raw, q, n, fmts)[0] is None:
                continue
            # and what follows must be a record too (or the end, or a record cut by it), so
            # that a chance match inside damaged bytes is not taken for a boundary
            end = q + _REC.size + ln
            nxt, why = _record_at(raw, end, n, fmts) if end < n else (None, "cut")
            if nxt is not None or why == "cut":
                return q
        p0 = p1
    return None


def read_capture_records(path, *, warn: bool = True) -> CaptureContents:
    """Read a ``.ftsonar`` file's header and records, keeping every good record.

    A file cut short (an incomplete final record) keeps all complete records and gives
    ``truncated_at``, the file offset of the incomplete one. Damaged records and garbage
    are reported in ``problems`` (file offset, bytes dropped, reason) and, with *warn*, by
    a warning; reading resumes at the next valid record.

    Raises:
        ValueError: not a ``.ftsonar`` file (naming the file).
    """
    path = pathlib.Path(path)
    raw = path.read_bytes()
    n = len(raw)
    bit_errors = sum(bin(a ^ b).count("1") for a, b in zip(raw[:8].ljust(8, b"\0"), FTSONAR_MAGIC))
    if n < 12 or bit_errors > _MAGIC_MAX_BIT_ERRORS:
        raise ValueError(f"{path}: not a .ftsonar capture (bad signature at byte offset 0)")
    problems: list[tuple[int, int, str]] = []
    if bit_errors:
        problems.append((0, 8, f"signature damaged ({bit_errors} bit(s))"))
    (jl,) = struct.unpack_from("<I", raw, 8)
    meta: dict = {}
    pos = 12 + jl
    why_meta = None
    if 12 + jl > n:
        why_meta = f"header JSON of {jl} bytes runs past the end of the file"
    else:
        try:
            meta = json.loads(raw[12:12 + jl].decode("utf-8"))
            if not isinstance(meta, dict):
                raise ValueError("not a JSON object")
        except (UnicodeDecodeError, ValueError) as e:
            meta, why_meta = {}, f"bad header JSON: {e}"
    # A record passes with either CRC rule (a format-2 CRC practically never equals the CRC of
    # the data alone, so this does not weaken format 2), unless the file says format 1: a
    # damaged "format" key must not make every record fail.
    fmts = (1,) if meta.get("format") == 1 else (2, 1)
    if why_meta is not None:
        # The records do not depend on the header: find the first one after the magic and
        # length; the JSON is what lies between (readable if only its length was hit).
        first = _resync(raw, 12, n, fmts)
        pos = n if first is None else first
        try:
            meta = json.loads(raw[12:pos].decode("utf-8"))
            why_meta = None if isinstance(meta, dict) else why_meta
            problems.append((8, 4, "header JSON length damaged (JSON recovered)"))
        except (UnicodeDecodeError, ValueError):
            meta = {}
            problems.append((12, pos - 12, why_meta))
        if not isinstance(meta, dict):
            meta = {}
    records: list[CaptureRecord] = []
    truncated_at = None
    while pos < n:
        rec, why = _record_at(raw, pos, n, fmts)
        if rec is not None:
            records.append(rec)
            pos += _REC.size + len(rec.data)
            continue
        nxt = _resync(raw, pos + 1, n, fmts)
        if nxt is None:
            if why == "cut":
                truncated_at = pos
            else:
                problems.append((pos, n - pos, why))
            break
        problems.append((pos, nxt - pos, why if why != "cut" else "record length runs past the next record"))
        pos = nxt
    contents = CaptureContents(meta, records, truncated_at, problems)
    if warn:
        _warn_problems(path, contents)
    return contents

def pings_from_chunks(chunks: Iterable[tuple[float, bytes]], *, sound_speed: float = codec.DEFAULT_SOUND_SPEED,
                      source: str = "", max_length: int = DEFAULT_MAX_LENGTH) -> PingList:
    """Parse a stream given as (receive time, bytes) chunks into pings.

    Each packet gets the time of the chunk that completed it. mtHeadData packets that fail
    to decode are listed in ``bad_packets`` (not raised): one bad ping must not lose a dive.
    """
    parser = SeaNetParser(max_length)
    packets: list[tuple[float, Packet]] = []
    t_last = float("nan")
    for t, data in chunks:
        t_last = t
        for p in parser.feed(data):
            packets.append((t, p))
    for p in parser.flush():
        packets.append((t_last, p))
    pings, bad, rejected = pings_from_packets(packets, sound_speed)
    truncated = next((s.offset for s in parser.skipped if s.reason == "truncated"), None)
    return PingList(pings, source=source, packets=packets, skipped=list(parser.skipped),
                    truncated_at=truncated, bad_packets=bad, rejected=rejected)


def read_capture(path, *, sound_speed: float | None = None) -> PingList:
    """Read a ``.ftsonar`` capture → :class:`PingList` of the received mtHeadData pings.

    ``truncated_at`` is the file offset of an incomplete final record (None when the file
    is complete); ``problems`` lists the damaged stretches skipped (a warning says so).
    Pings the head flagged (MotErr, HdPwrLoss) are in ``rejected``, not in the list.
    ``sound_speed`` defaults to the one stored in the capture's settings.
    """
    contents = read_capture_records(path, warn=False)
    _warn_problems(path, contents)
    if sound_speed is None:
        sound_speed = float(contents.meta.get("settings", {}).get("sound_speed_mps", codec.DEFAULT_SOUND_SPEED))
    pl = pings_from_chunks(((r.time_s, r.data) for r in contents.records if r.direction == RX),
                           sound_speed=sound_speed, source=str(path))
    pl.truncated_at = contents.truncated_at
    pl.meta = contents.meta
    pl.problems = list(contents.problems)
    return pl


def _warn_problems(path, contents: CaptureContents) -> None:
    if contents.problems:
        off, nb, why = contents.problems[0]
        warnings.warn(f"{path}: {len(contents.problems)} damaged stretch(es) skipped, "
                      f"{sum(p[1] for p in contents.problems)} bytes in all; first at byte offset {off} "
                      f"({nb} bytes: {why}); {len(contents.records)} good records kept", stacklevel=3)


# =========================================================================================
# UDP-hub CSV (the field capture in shared/data/seanet)
# =========================================================================================
class UdpHubStream(NamedTuple):
    """The sonar byte stream of a UDP-hub log.

    data: the concatenated port payloads; chunk_offsets (int64, (n,)): stream offset of each
    datagram's first byte; chunk_times (float64, (n,)): each datagram's time stamp (POSIX
    seconds, the log's clock read as UTC).
    """

    data: bytes
    chunk_offsets: np.ndarray
    chunk_times: np.ndarray

    def chunks(self):
        """(time, bytes) per datagram."""
        ends = list(self.chunk_offsets[1:]) + [len(self.data)]
        for t, a, b in zip(self.chunk_times, self.chunk_offsets, ends):
            yield float(t), self.data[a:b]


def _udphub_time(stamp: str) -> float:
    # "YYYY.MM.DD HH.MM.SS.mmm"
    day, clock = stamp.split(" ")
    y, mo, d = (int(x) for x in day.split("."))
    hh, mm, ss, ms = clock.split(".")
    return calendar.timegm((y, mo, d, int(hh), int(mm), int(ss), 0, 0, 0)) + int(ms) / 1000.0


def read_udphub_csv(path, port: int = 4002) -> UdpHubStream:
    """Read a UDP-hub log (``TIME;SOURCE_IP;PORT;HEX BYTES`` a line) → the byte stream of *port*.

    Lines of other ports (the vehicle's position text on 13102) are ignored.

    Raises:
        ValueError: a malformed line, naming the file, line number and byte offset.
    """
    path = pathlib.Path(path)
    parts_out: list[bytes] = []
    offs: list[int] = []
    times: list[float] = []
    total = 0
    want = str(port)
    file_off = 0
    with open(path, "rb") as f:
        for lineno, line in enumerate(f, 1):
            here = file_off
            file_off += len(line)
            s = line.strip()
            if not s:
                continue
            fields = s.split(b";")
            if len(fields) < 4:
                raise ValueError(f"{path}: line {lineno} (byte offset {here}) has {len(fields)} "
                                 "';'-separated fields, expected 4")
            if fields[2].strip().decode("ascii", "replace") != want:
                continue
            try:
                payload = bytes.fromhex(fields[3].decode("ascii"))
                t = _udphub_time(fields[0].decode("ascii"))
            except (ValueError, UnicodeDecodeError) as e:
                raise ValueError(f"{path}: line {lineno} (byte offset {here}): {e}") from None
            offs.append(total)
            times.append(t)
            parts_out.append(payload)
            total += len(payload)
    return UdpHubStream(b"".join(parts_out), np.asarray(offs, np.int64), np.asarray(times, np.float64))


def read_udphub_pings(path, *, port: int = 4002, sound_speed: float = codec.DEFAULT_SOUND_SPEED) -> PingList:
    """Pings of a UDP-hub log; each packet timed by the datagram that completed it."""
    return pings_from_chunks(read_udphub_csv(path, port).chunks(), sound_speed=sound_speed, source=str(path))


# =========================================================================================
# dispatch
# =========================================================================================
def open_pings(path, *, sound_speed: float | None = None) -> PingList:
    """Read any supported sonar capture → :class:`PingList`, by signature then extension.

    ``.ftsonar`` (our recordings), SeaNet ``.V4LOG`` logs, UDP-hub ``.csv`` logs.

    Raises:
        FileNotFoundError: no such file.
        ValueError: an unrecognised or corrupt file (naming it).
    """
    path = pathlib.Path(path)
    with open(path, "rb") as f:
        head = f.read(32)
    if head.startswith(FTSONAR_MAGIC):
        return read_capture(path, sound_speed=sound_speed)
    if head.startswith(V4LOG_SIGNATURE):
        return read_v4log(path, sound_speed=sound_speed or codec.DEFAULT_SOUND_SPEED)
    if path.suffix.lower() == ".csv":
        return read_udphub_pings(path, sound_speed=sound_speed or codec.DEFAULT_SOUND_SPEED)
    raise ValueError(f"{path}: not a recognised sonar capture (.ftsonar, SeaNet .V4LOG or UDP-hub "
                     f".csv); first bytes {head[:16]!r}")
