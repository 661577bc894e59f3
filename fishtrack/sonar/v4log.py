"""SeaNet ``.V4LOG`` log files (Tritech's own logger): reader and a writer for round trips.

Layout (Tritech SeaNet V4 logs), little-endian::

    0    32 s  signature text "SeaNetV4 Log File V1", NUL-padded
    32   u32   version
    36   u32   registry-text offset
    40   u32   data offset (first record)
    44   u32   number of records
    48   u32   config offset
    52   u32   extra offset
    56   u32   index offset
    60   u32   check offset
    64   f64   open time, days since 1899-12-30 (an OLE date)
    72   f64   close time, same unit
    records at the data offset:
         u16   n: number of packet bytes that follow the time stamp
         f64   time stamp (read here, like the header's times, as days since 1899-12-30)
         n     the packet from its byte 7 on (tx node, rx node, type, sequence, node copy,
               payload) without the byte-count byte and without the line feed

No real ``.V4LOG`` file was available when this was written: the record-length meaning and
the time-stamp unit follow the layout above and are the assumptions stated above. The
packet is rebuilt (``@``, both length fields, byte count, line feed) and decoded as if read
from the line.
"""

from __future__ import annotations

import pathlib
import struct
from typing import Iterable

from . import codec
from .capture import PingList
from .codec import Packet

__all__ = ["V4LOG_SIGNATURE", "OLE_EPOCH_UNIX", "read_v4log", "read_v4log_packets", "write_v4log",
           "ole_days_to_unix", "unix_to_ole_days"]

V4LOG_SIGNATURE = b"SeaNetV4 Log File V1"
_HEADER = struct.Struct("<32s8I2d")
assert _HEADER.size == 80
_REC = struct.Struct("<Hd")
#: 1899-12-30 00:00 UTC in POSIX seconds (the OLE automation date epoch).
OLE_EPOCH_UNIX = -2209161600.0
_DAY_S = 86400.0


def ole_days_to_unix(days: float) -> float:
    return OLE_EPOCH_UNIX + days * _DAY_S


def unix_to_ole_days(t: float) -> float:
    return (t - OLE_EPOCH_UNIX) / _DAY_S


def _rebuild(content: bytes) -> bytes:
    """Record content (packet from byte 7, minus byte count and LF) → wire packet."""
    tx, rx, mt = content[0], content[1], content[2]
    size = len(content) + 9
    length = size - 6
    bc = 0 if mt == codec.mtHeadData or size - 11 > 255 else size - 11
    return b"@%04X" % length + struct.pack("<HBBB", length, tx, rx, bc) + content[2:] + b"\n"


def read_v4log_packets(path) -> tuple[dict, list[tuple[float, Packet]], int | None]:
    """Read a ``.V4LOG`` → (header dict, [(POSIX time, Packet)], truncated_at or None).

    Packet offsets are the file offsets of their records.

    Raises:
        ValueError: bad signature or header, or a record that cannot be a packet — naming
            the file and byte offset.
    """
    path = pathlib.Path(path)
    raw = path.read_bytes()
    if len(raw) < _HEADER.size:
        raise ValueError(f"{path}: {len(raw)} bytes, shorter than the 80-byte V4LOG header")
    f = _HEADER.unpack_from(raw, 0)
    sig = f[0].rstrip(b"\0 ")
    if not sig.startswith(V4LOG_SIGNATURE):
        raise ValueError(f"{path}: not a SeaNet V4LOG file (signature {f[0][:20]!r} at byte offset 0)")
    header = dict(zip(("version", "registry_offset", "data_offset", "n_records", "config_offset",
                       "extra_offset", "index_offset", "check_offset"), f[1:9]))
    header["signature"] = sig.decode("latin-1")
    header["open_time_unix"] = ole_days_to_unix(f[9])
    header["close_time_unix"] = ole_days_to_unix(f[10])
    pos = header["data_offset"]
    if not _HEADER.size <= pos <= len(raw):
        raise ValueError(f"{path}: data offset {pos} (header byte offset 40) lies outside the file "
                         f"of {len(raw)} bytes")
    # Records end at the next section that follows the data, or at the end of the file.
    ends = [o for k, o in header.items() if k.endswith("_offset") and k != "data_offset" and o > pos]
    stop = min(ends + [len(raw)])
    out: list[tuple[float, Packet]] = []
    truncated_at = None
    # A log whose header was never finalised (logger killed) may say 0 records: read them all.
    n_want = header["n_records"] or float("inf")
    while pos < stop and len(out) < n_want:
        if pos + _REC.size > stop:
            truncated_at = pos
            break
        n, days = _REC.unpack_from(raw, pos)
        body = pos + _REC.size
        if body + n > stop:
            truncated_at = pos
            break
        if n < 5:
            raise ValueError(f"{path}: record at byte offset {pos} holds {n} packet bytes, fewer than "
                             "the 5 of an empty packet")
        try:
            pkt = codec.decode_packet(_rebuild(raw[body:body + n]), offset=pos)
        except ValueError as e:
            raise ValueError(f"{path}: record at byte offset {pos}: {e}") from None
        out.append((ole_days_to_unix(days), pkt))
        pos = body + n
    if truncated_at is None and header["n_records"] and len(out) < n_want:
        truncated_at = pos
    return header, out, truncated_at


def read_v4log(path, *, sound_speed: float = codec.DEFAULT_SOUND_SPEED) -> PingList:
    """Read a SeaNet ``.V4LOG`` → :class:`~fishtrack.sonar.capture.PingList` of its mtHeadData
    pings (time = the record's time stamp, POSIX seconds). ``truncated_at`` is the file
    offset where records stop early (None when all the header's records are there)."""
    header, packets, truncated_at = read_v4log_packets(path)
    pings, bad = [], []
    for t, p in packets:
        if p.type == codec.mtHeadData:
            try:
                pings.append(codec.head_data_to_ping(p, t, sound_speed))
            except ValueError as e:
                bad.append((p.offset, str(e)))
    return PingList(pings, source=str(path), packets=packets, truncated_at=truncated_at,
                    bad_packets=bad, meta=header)


def write_v4log(path, packets_with_times: Iterable[tuple[float, Packet]], *,
                open_time_unix: float | None = None, close_time_unix: float | None = None) -> int:
    """Write (POSIX time, :class:`Packet`) pairs as a ``.V4LOG`` file; returns the record count.

    Only the header and the data section are written (registry, config, index and check
    sections are left empty, offsets 0).
    """
    recs = []
    times = []
    for t, p in packets_with_times:
        wire = codec.encode_packet(p)
        content = wire[7:9] + wire[10:-1]
        if len(content) > 0xFFFF:
            raise ValueError(f"packet of {len(wire)} bytes is too long for a V4LOG record")
        recs.append(_REC.pack(len(content), unix_to_ole_days(t)) + content)
        times.append(t)
    t0 = open_time_unix if open_time_unix is not None else (times[0] if times else 0.0)
    t1 = close_time_unix if close_time_unix is not None else (times[-1] if times else t0)
    head = _HEADER.pack(V4LOG_SIGNATURE.ljust(32, b"\0"), 1, 0, _HEADER.size, len(recs), 0, 0, 0, 0,
                        unix_to_ole_days(t0), unix_to_ole_days(t1))
    pathlib.Path(path).write_bytes(head + b"".join(recs))
    return len(recs)
