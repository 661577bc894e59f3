"""Sonar capture files: our own ``.ftsonar`` recording format and the UDP-hub CSV of the field
capture; ``open_pings`` reads any supported capture (also SeaNet ``.V4LOG``).

``.ftsonar`` layout (little-endian)::

    header   8 s   magic b"FTSONAR\\x01"
             u32   header JSON length J
             J     UTF-8 JSON: {"format": 1, "created_unix": …, "source": …, "settings": {…}}
    records  f64   receive time (POSIX seconds)
             u8    direction: 0 = bytes received from the head, 1 = bytes sent to it
             u32   n, the number of raw bytes
             u32   CRC-32 of the raw bytes
             n     the raw bytes exactly as read from / written to the port

Records hold raw port bytes (whole reads, garbage included), not decoded packets, so a
recording keeps everything the line carried and re-parsing it reproduces what the driver saw;
a packet's receive time is the time of the read that completed it. :class:`CaptureWriter`
flushes every record as it is written, so a pulled cable or a killed process loses nothing
already received. A truncated file keeps every complete record and reports where it ends.
"""

from __future__ import annotations

import calendar
import json
import os
import pathlib
import struct
import time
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


# =========================================================================================
# writer
# =========================================================================================
class CaptureWriter:
    """Append-only ``.ftsonar`` writer that flushes every record.

    Args:
        path: file to create (overwritten).
        meta: JSON-serialisable metadata stored in the header (settings, port, …).
        fsync: also ``os.fsync`` after each record (survives power loss, costs a disk sync).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path, meta: dict | None = None, *, fsync: bool = False) -> None:
        self.path = pathlib.Path(path)
        self._fsync = fsync
        head = {"format": 1, "created_unix": time.time()}
        head.update(meta or {})
        js = json.dumps(head, default=str).encode("utf-8")
        self._f = open(self.path, "wb")
        self._f.write(FTSONAR_MAGIC + struct.pack("<I", len(js)) + js)
        self._sync()
        self.n_records = 0
        self.n_bytes = {RX: 0, TX: 0}

    def _sync(self) -> None:
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())

    def write(self, time_s: float, direction: int, data: bytes) -> None:
        """Append one record (raw bytes read from or written to the port) and flush it."""
        if direction not in (RX, TX):
            raise ValueError(f"direction must be RX (0) or TX (1), got {direction}")
        data = bytes(data)
        self._f.write(_REC.pack(float(time_s), direction, len(data), zlib.crc32(data)) + data)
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
def read_capture_records(path) -> CaptureContents:
    """Read a ``.ftsonar`` file's header and records.

    A file cut short (an incomplete final record) keeps all complete records and gives
    ``truncated_at``, the file offset of the incomplete one.

    Raises:
        ValueError: not a ``.ftsonar`` file, a bad header, a record with an impossible
            direction or a CRC mismatch — naming the file and byte offset.
    """
    path = pathlib.Path(path)
    raw = path.read_bytes()
    if raw[:8] != FTSONAR_MAGIC:
        raise ValueError(f"{path}: not a .ftsonar capture (bad signature at byte offset 0)")
    if len(raw) < 12:
        raise ValueError(f"{path}: header truncated at byte offset {len(raw)}")
    (jl,) = struct.unpack_from("<I", raw, 8)
    if 12 + jl > len(raw):
        raise ValueError(f"{path}: header JSON of {jl} bytes runs past the end of the file "
                         f"(byte offset 12, file has {len(raw)} bytes)")
    try:
        meta = json.loads(raw[12:12 + jl].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: bad header JSON at byte offset 12: {e}") from None
    pos = 12 + jl
    records: list[CaptureRecord] = []
    truncated_at = None
    n = len(raw)
    while pos < n:
        if pos + _REC.size > n:
            truncated_at = pos
            break
        t, d, ln, crc = _REC.unpack_from(raw, pos)
        if d not in (RX, TX):
            raise ValueError(f"{path}: record at byte offset {pos} has direction {d} (not 0 or 1): "
                             "file is corrupt")
        body = pos + _REC.size
        if body + ln > n:
            truncated_at = pos
            break
        data = raw[body:body + ln]
        if zlib.crc32(data) != crc:
            raise ValueError(f"{path}: record at byte offset {pos}: CRC mismatch, file is corrupt")
        records.append(CaptureRecord(t, d, data, pos))
        pos = body + ln
    return CaptureContents(meta, records, truncated_at)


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
    is complete). ``sound_speed`` defaults to the one stored in the capture's settings.
    """
    contents = read_capture_records(path)
    if sound_speed is None:
        sound_speed = float(contents.meta.get("settings", {}).get("sound_speed_mps", codec.DEFAULT_SOUND_SPEED))
    pl = pings_from_chunks(((r.time_s, r.data) for r in contents.records if r.direction == RX),
                           sound_speed=sound_speed, source=str(path))
    pl.truncated_at = contents.truncated_at
    pl.meta = contents.meta
    return pl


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
