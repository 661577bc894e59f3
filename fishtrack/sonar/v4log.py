"""SeaNet ``.V4LOG`` log files (Tritech's own logger): reader, and a writer for round trips.

Layout (Tritech SeaNet V4 logs; checked on the real log in ``shared/data/seanet``), little-endian::

    0    32 s  signature "SeaNetV4 Log File V1", space-padded, ending 0x1A (NUL-padded accepted)
    32   u32   version (16 in the real log)
    36   u32   registry-text offset (80)
    40   u32   data offset (first record)
    44   u32   number of records
    48   u32   config offset       \\
    52   u32   extra offset         | sections after the records
    56   u32   index offset         |
    60   u32   check offset        /
    64   f64   open time, days since 1899-12-30 (an OLE date, the logging PC's clock)
    72   f64   close time, same unit
    80   …     registry text (``REGEDIT4``, SeaNet's settings) up to the data offset
    records at the data offset, each:
         u16   L: the length of the WHOLE record, these 10 bytes of prefix included
         f64   time stamp, days since 1899-12-30
         L−10  the packet from its byte 7 on (tx node, rx node, type, sequence, node copy,
               payload) without the byte-count byte and without the line feed
    the next record starts at its offset + L.

The packet is rebuilt (``@``, both length fields, byte count, line feed) and decoded as if
read from the line. OLE dates carry no time zone: the header's times are returned as naive
datetimes (what the PC's clock said) and, like the records' time stamps, as POSIX seconds
reading that clock as UTC.

Damaged and short files: a log copied while the logger still ran holds fewer records than its
header announces. The reader keeps every complete record, sets ``truncated_at`` (file offset
where the records stop) and ``records_expected`` and warns; it never raises for that. A record
that cannot be a packet (a damaged length or header) is reported in ``problems`` by its file
offset and the reader resynchronises on the next offset where a valid record starts.
"""

from __future__ import annotations

import datetime
import pathlib
import struct
import warnings
from typing import Iterable, NamedTuple

from . import codec
from .codec import Packet
from .pinglist import PingList, pings_from_packets

__all__ = ["V4LOG_SIGNATURE", "OLE_EPOCH_UNIX", "V4LogHeader", "V4LogRecord", "V4LogContents",
           "read_v4log", "read_v4log_file", "read_v4log_packets", "write_v4log",
           "ole_days_to_unix", "unix_to_ole_days", "ole_days_to_datetime"]

V4LOG_SIGNATURE = b"SeaNetV4 Log File V1"
#: The signature field as SeaNet writes it: space-padded to 31 bytes, then 0x1A.
_SIGNATURE_FIELD = V4LOG_SIGNATURE.ljust(31, b" ") + b"\x1a"
_HEADER = struct.Struct("<32s8I2d")
assert _HEADER.size == 80
_REC = struct.Struct("<Hd")
#: Bytes of a record before its packet: the u16 length and the f64 time stamp.
RECORD_PREFIX = _REC.size
assert RECORD_PREFIX == 10
#: The smallest packet a record can hold: tx, rx, type, sequence, node copy.
_MIN_CONTENT = 5
#: Version number the real log carries (written by ``write_v4log``).
V4LOG_VERSION = 16
#: 1899-12-30 00:00 UTC in POSIX seconds (the OLE automation date epoch).
OLE_EPOCH_UNIX = -2209161600.0
_OLE_EPOCH = datetime.datetime(1899, 12, 30)
_DAY_S = 86400.0
_SECTIONS = ("config_offset", "extra_offset", "index_offset", "check_offset")


def ole_days_to_unix(days: float) -> float:
    return OLE_EPOCH_UNIX + days * _DAY_S


def unix_to_ole_days(t: float) -> float:
    return (t - OLE_EPOCH_UNIX) / _DAY_S


def ole_days_to_datetime(days: float) -> datetime.datetime:
    """OLE date (days since 1899-12-30) → naive datetime (the clock's own reading)."""
    return _OLE_EPOCH + datetime.timedelta(days=float(days))


class V4LogHeader(NamedTuple):
    """The 80-byte header of a ``.V4LOG`` (offsets are file offsets)."""

    signature: str
    version: int
    registry_offset: int
    data_offset: int
    n_records: int  # records the header announces (0: never finalised)
    config_offset: int
    extra_offset: int
    index_offset: int
    check_offset: int
    open_time: datetime.datetime  # naive: the logging PC's clock
    close_time: datetime.datetime
    open_time_days: float  # OLE days as stored
    close_time_days: float

    @property
    def open_time_unix(self) -> float:
        return ole_days_to_unix(self.open_time_days)

    @property
    def close_time_unix(self) -> float:
        return ole_days_to_unix(self.close_time_days)

    def as_dict(self) -> dict:
        d = self._asdict()
        d["open_time_unix"] = self.open_time_unix
        d["close_time_unix"] = self.close_time_unix
        return d


class V4LogRecord(NamedTuple):
    offset: int  # file offset of the record's length field
    length: int  # the record's length field (whole record)
    time_days: float  # time stamp as stored (OLE days)
    time_s: float  # the same as POSIX seconds
    packet: Packet  # offset = the record's file offset


class V4LogContents(NamedTuple):
    """Everything in a ``.V4LOG`` file."""

    header: V4LogHeader
    registry_text: str  # the REGEDIT4 block ("" when the file has none)
    records: list[V4LogRecord]
    truncated_at: int | None  # where records stop short of the header's count / a cut record
    problems: list[tuple[int, int, str]]  # (file offset, bytes dropped, reason)

    @property
    def records_expected(self) -> int | None:
        return self.header.n_records or None

    @property
    def truncated(self) -> bool:
        return self.truncated_at is not None


def _rebuild(content: bytes) -> bytes:
    """Record content (packet from byte 7, minus byte count and LF) → wire packet."""
    tx, rx, mt = content[0], content[1], content[2]
    size = len(content) + 9  # '@', 4 hex, u16, byte count, line feed
    length = size - 6
    bc = 0 if mt == codec.mtHeadData or size - 11 > 255 else size - 11
    return b"@%04X" % length + struct.pack("<HBBB", length, tx, rx, bc) + content[2:] + b"\n"


def _record_at(raw: bytes, pos: int, stop: int) -> tuple[V4LogRecord | None, str]:
    """Decode the record at *pos* → (record, "") or (None, why). why == "cut": runs past stop."""
    if pos + RECORD_PREFIX > stop:
        return None, "cut"
    n, days = _REC.unpack_from(raw, pos)
    if n < RECORD_PREFIX + _MIN_CONTENT:
        return None, f"record length {n} is shorter than a prefix and an empty packet"
    if pos + n > stop:
        return None, "cut"
    try:
        pkt = codec.decode_packet(_rebuild(raw[pos + RECORD_PREFIX:pos + n]), offset=pos)
    except ValueError as e:
        return None, str(e)
    if pkt.type == codec.mtHeadData:
        try:
            codec.decode_head_data(pkt)
        except ValueError as e:
            return None, str(e)
    return V4LogRecord(pos, n, days, ole_days_to_unix(days), pkt), ""


def read_v4log_file(path, *, warn: bool = True) -> V4LogContents:
    """Read a ``.V4LOG``'s header, registry text and records.

    A file with fewer records than its header announces keeps them all and gives
    ``truncated_at`` (with a warning when *warn*). A damaged record is skipped, reported in
    ``problems`` by file offset, and reading resumes at the next valid record.

    Raises:
        ValueError: not a V4LOG file or an impossible header, naming the file and offset.
    """
    path = pathlib.Path(path)
    raw = path.read_bytes()
    if len(raw) < _HEADER.size:
        raise ValueError(f"{path}: {len(raw)} bytes, shorter than the 80-byte V4LOG header")
    f = _HEADER.unpack_from(raw, 0)
    sig = f[0].rstrip(b"\0 \x1a")
    if not sig.startswith(V4LOG_SIGNATURE):
        raise ValueError(f"{path}: not a SeaNet V4LOG file (signature {f[0][:20]!r} at byte offset 0)")
    header = V4LogHeader(sig.decode("latin-1"), *f[1:9], ole_days_to_datetime(f[9]),
                         ole_days_to_datetime(f[10]), f[9], f[10])
    pos = header.data_offset
    if not _HEADER.size <= pos <= len(raw):
        raise ValueError(f"{path}: data offset {pos} (header byte offset 40) lies outside the file "
                         f"of {len(raw)} bytes")
    reg = header.registry_offset
    # Latin-1 keeps every byte (the export is Windows-ANSI text).
    registry = raw[reg:pos].decode("latin-1") if _HEADER.size <= reg < pos else ""
    # Records end at the next section that follows the data, or at the end of the file.
    ends = [getattr(header, k) for k in _SECTIONS if getattr(header, k) > pos]
    stop = min(ends + [len(raw)])
    records: list[V4LogRecord] = []
    problems: list[tuple[int, int, str]] = []
    truncated_at = None
    # A log whose header was never finalised (logger killed) may say 0 records: read them all.
    n_want = header.n_records or None
    while pos < stop and (n_want is None or len(records) < n_want):
        rec, why = _record_at(raw, pos, stop)
        if rec is not None:
            records.append(rec)
            pos += rec.length
            continue
        nxt = _resync(raw, pos + 1, stop)
        if nxt is None:
            if why == "cut":
                truncated_at = pos  # a record cut by the end of the file
            else:
                problems.append((pos, stop - pos, why))
            break
        problems.append((pos, nxt - pos, why if why != "cut" else "record length runs past the data"))
        pos = nxt
    if truncated_at is None and n_want is not None and len(records) < n_want:
        truncated_at = pos
    if warn and truncated_at is not None:
        warnings.warn(f"{path}: truncated: the header announces {header.n_records} records, the file "
                      f"holds {len(records)} complete ones (they end at byte offset {truncated_at})",
                      stacklevel=2)
    if warn and problems:
        warnings.warn(f"{path}: {len(problems)} damaged record(s) skipped, first at byte offset "
                      f"{problems[0][0]} ({problems[0][2]})", stacklevel=2)
    return V4LogContents(header, registry, records, truncated_at, problems)


def _resync(raw: bytes, start: int, stop: int) -> int | None:
    """The first offset ≥ *start* where a valid record starts whose successor is valid too
    (or ends the data): a damaged length is not taken for a record boundary by chance."""
    for p in range(start, stop - RECORD_PREFIX - _MIN_CONTENT + 1):
        n = raw[p] | (raw[p + 1] << 8)
        if n < RECORD_PREFIX + _MIN_CONTENT or p + n > stop or raw[p + RECORD_PREFIX + 2] not in codec.MESSAGE_NAMES:
            continue
        rec, _ = _record_at(raw, p, stop)
        if rec is None:
            continue
        q = p + n
        if q == stop or _record_at(raw, q, stop)[0] is not None or _record_at(raw, q, stop)[1] == "cut":
            return p
    return None


def read_v4log_packets(path) -> tuple[dict, list[tuple[float, Packet]], int | None]:
    """Read a ``.V4LOG`` → (header dict, [(POSIX time, Packet)], truncated_at or None).

    Packet offsets are the file offsets of their records. (See :func:`read_v4log_file` for
    the registry text and the damaged records.)
    """
    c = read_v4log_file(path, warn=False)
    return c.header.as_dict(), [(r.time_s, r.packet) for r in c.records], c.truncated_at


def read_v4log(path, *, sound_speed: float = codec.DEFAULT_SOUND_SPEED) -> PingList:
    """Read a SeaNet ``.V4LOG`` → :class:`PingList` of its mtHeadData pings.

    Time = the record's time stamp (POSIX seconds); ``meta`` holds the header fields and the
    registry text (key ``"registry"``); ``truncated_at`` / ``records_expected`` say whether
    the file holds fewer records than its header announces (a warning says so too);
    ``problems`` lists damaged records by file offset.
    """
    c = read_v4log_file(path)
    packets = [(r.time_s, r.packet) for r in c.records]
    pings, bad, rejected = pings_from_packets(packets, sound_speed)
    meta = c.header.as_dict()
    meta["registry"] = c.registry_text
    return PingList(pings, source=str(path), packets=packets, truncated_at=c.truncated_at,
                    bad_packets=bad, meta=meta, rejected=rejected, problems=c.problems,
                    records_expected=c.records_expected)


def write_v4log(path, packets_with_times: Iterable[tuple[float, Packet]], *,
                open_time_unix: float | None = None, close_time_unix: float | None = None,
                registry_text: str = "") -> int:
    """Write (POSIX time, :class:`Packet`) pairs as a ``.V4LOG`` file; returns the record count.

    The header, the registry text (latin-1) and the records are written; the config, extra,
    index and check sections are empty (their offsets point at the end of the records).
    """
    recs = []
    times = []
    for t, p in packets_with_times:
        wire = codec.encode_packet(p)
        content = wire[7:9] + wire[10:-1]
        n = len(content) + RECORD_PREFIX
        if n > 0xFFFF:
            raise ValueError(f"packet of {len(wire)} bytes is too long for a V4LOG record")
        recs.append(_REC.pack(n, unix_to_ole_days(t)) + content)
        times.append(t)
    t0 = open_time_unix if open_time_unix is not None else (times[0] if times else 0.0)
    t1 = close_time_unix if close_time_unix is not None else (times[-1] if times else t0)
    reg = registry_text.encode("latin-1")
    data_offset = _HEADER.size + len(reg)
    end = data_offset + sum(len(r) for r in recs)
    head = _HEADER.pack(_SIGNATURE_FIELD, V4LOG_VERSION, _HEADER.size, data_offset, len(recs),
                        end, end, end, end, unix_to_ole_days(t0), unix_to_ole_days(t1))
    pathlib.Path(path).write_bytes(head + reg + b"".join(recs))
    return len(recs)
