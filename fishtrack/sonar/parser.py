"""Streaming SeaNet packet parser: feed it byte chunks of any size, get complete packets.

The stream is scanned with ``bytes.find`` for the next ``@`` and each candidate is validated
as a whole: the four ASCII hex length digits, the uint16 length equal to them, the length
bounds, the byte count, the node copy (all by :func:`codec.header_problem`, the rules'
single definition) and the line feed at the end (:mod:`fishtrack.sonar.codec`). A failed
candidate costs exactly one byte: the parser drops the ``@`` and searches again, so a packet
that starts inside rejected bytes is still found. SeaNet has no checksum, so a torn packet (its
tail lost on the line) whose claimed end happens to land on a 0x0A passes all of these; a
candidate is therefore accepted only when no valid packet starts inside it, else it is
rejected like any other and the intact inner packet is found next. It never splits on line
feeds (0x0A and 0x40 are ordinary values inside bin data). Decisions only ever depend on the bytes of the stream,
never on where chunks begin or end, so any chunking yields the same packets.
"""

from __future__ import annotations

from typing import NamedTuple

from . import codec
from .codec import MIN_PACKET_SIZE, PACKET_END, Packet

__all__ = ["SeaNetParser", "Skip", "parse_stream", "DEFAULT_MAX_LENGTH", "FIXED_SIZES"]

#: Largest length field accepted (bytes after offset 6). A Micron's largest packet is an
#: mtHeadData of 1500 8-bit bins (≈1545 bytes); 8 KiB leaves room for other SeaNet heads
#: while bounding how long a corrupt header that claims a huge length can hold up the stream.
DEFAULT_MAX_LENGTH = 8192

_AT = b"@"
_HEX_UPPER = frozenset(b"0123456789ABCDEF")
_HEX_LOWER = frozenset(b"0123456789abcdef")

#: Wire sizes of the fixed-size messages (as seen from Micron heads); with ``check_types`` a
#: packet of one of these types and another size is rejected. SeaNet has no checksum, so
#: these cross-checks (and mtHeadData's two inner size fields) are what keeps a damaged
#: packet whose length happens to end on a 0x0A from swallowing the packet after it.
FIXED_SIZES = {
    codec.mtAlive: 22, codec.mtReBoot: 14, codec.mtSendVersion: 14, codec.mtSendBBUser: 14,
    codec.mtStopAlives: 14, codec.mtSendData: 18, codec.mtVersionData: 25,
}


class Skip(NamedTuple):
    """A run of stream bytes that belonged to no valid packet."""

    offset: int  # stream offset of the first skipped byte
    n_bytes: int
    reason: str  # why the first byte of the run was rejected


def _could_be_header(buf, j: int, n: int, max_length: int) -> bool:
    """Whether the incomplete header at ``buf[j:n]`` (fewer than 13 bytes) can still become
    a valid one: four hex digits of one case giving a length in bounds, and the binary
    length's bytes that are here equal to it."""
    digits = bytes(buf[j + 1:min(j + 5, n)])
    if not (all(c in _HEX_UPPER for c in digits) or all(c in _HEX_LOWER for c in digits)):
        return False
    if len(digits) < 4:
        return True
    length = int(digits, 16)
    if not MIN_PACKET_SIZE - 6 <= length <= max_length:
        return False
    if n - j >= 6 and buf[j + 5] != length & 0xFF:
        return False
    return n - j < 7 or buf[j + 6] == length >> 8


class SeaNetParser:
    """Incremental SeaNet parser.

    Args:
        max_length: largest length field accepted (see :data:`DEFAULT_MAX_LENGTH`).
        check_types: also check the sizes of fixed-size messages and mtHeadData's inner
            size fields (:data:`FIXED_SIZES`); turn off for buses with non-Micron devices.

    Attributes:
        offset: total number of bytes fed so far.
        skipped: list of :class:`Skip` runs (adjacent rejections merged into one run).
        n_packets: packets returned so far.

    Example:
        >>> p = SeaNetParser()
        >>> pkts = p.feed(b"junk@000C\\x0c\\x00\\xff\\x02\\x07\\x19\\x80\\x02\\x00\\x00\\x00\\x00\\n")
        >>> [(k.type, k.offset) for k in pkts], p.skipped_bytes
        ([(25, 4)], 4)
    """

    def __init__(self, max_length: int = DEFAULT_MAX_LENGTH, *, check_types: bool = True) -> None:
        if not MIN_PACKET_SIZE - 6 <= max_length <= 0xFFFF:
            raise ValueError(f"max_length must be in [{MIN_PACKET_SIZE - 6}, 65535], got {max_length}")
        self.max_length = max_length
        self.check_types = check_types
        self._buf = bytearray()
        self._base = 0  # stream offset of self._buf[0]
        self.offset = 0
        self.skipped: list[Skip] = []
        self._skipped_bytes = 0  # running total of self.skipped (O(1) to read)
        self.n_packets = 0
        self._need = 0  # buffer length below which a rescan cannot complete anything

    # ------------------------------------------------------------------ public
    @property
    def skipped_bytes(self) -> int:
        """Total bytes skipped so far (a running count, not a sum over ``skipped``)."""
        return self._skipped_bytes

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, chunk) -> list[Packet]:
        """Add *chunk* (bytes-like) and return the packets completed by it, in stream order."""
        if chunk:
            self._buf += chunk
            self.offset += len(chunk)
        if len(self._buf) < self._need:
            return []  # still inside the packet we are waiting for: nothing to rescan
        return self._scan(final=False)

    def flush(self) -> list[Packet]:
        """End of stream: resolve the held-back bytes (a partial packet counts as skipped,
        reason ``"truncated"``, after any complete packet inside it has been recovered)."""
        return self._scan(final=True)

    # ------------------------------------------------------------------ internals
    def _skip(self, start: int, n: int, reason: str) -> None:
        self._skipped_bytes += n
        off = self._base + start
        if self.skipped:
            last = self.skipped[-1]
            if last.offset + last.n_bytes == off:
                self.skipped[-1] = Skip(last.offset, last.n_bytes + n, last.reason)
                return
        self.skipped.append(Skip(off, n, reason))

    def _check(self, buf, i: int, n: int) -> tuple[int, str | None]:
        """Validate the candidate at ``buf[i]`` (an ``@``) → (wire size, reason or None).

        Reason ``"wait"``: the header or the body is not all in the buffer yet (``size`` is
        then the buffer length needed, relative to ``i``); ``"truncated"`` is for the caller
        to decide at the end of the stream.
        """
        if n - i < 13:
            return 13, "wait"
        # --- header checks (all on the first 13 bytes): the codec's, the one definition
        size, why = codec.header_problem(buf, i, self.max_length)
        if why is not None:
            return size, why
        end = i + size
        if end > n:
            return size, "wait"
        if buf[end - 1] != PACKET_END:
            return size, "no line feed at the end"
        if self.check_types:
            mt = buf[i + 10]
            want = FIXED_SIZES.get(mt)
            if want is not None and size != want:
                return size, "wrong size for its type"
            if mt == codec.mtHeadData and (
                    size < 45 or (buf[i + 42] | (buf[i + 43] << 8)) != size - 45
                    or (buf[i + 13] | (buf[i + 14] << 8)) != size - 14):
                return size, "mtHeadData size fields disagree"
        return size, None

    def _inner_packet(self, buf, i: int, end: int, n: int, final: bool) -> tuple[int, str | None]:
        """Look for an intact packet starting inside the candidate ``buf[i:end]``.

        A torn packet (its tail lost) whose claimed end happens to land on a 0x0A byte passes
        every framing check, and would swallow the intact packet that follows the tear. So a
        candidate is only accepted when no valid packet starts inside it. Returns (j, None)
        for the first inner packet found, (need, "wait") when an inner candidate could still
        be one but needs bytes not yet fed (at the end of the stream it simply is not one),
        (-1, None) when there is none.

        Waiting is rare, so a reply is not held back on a live line: an inner packet must put
        a byte that can be 0x0A (offset ≥ 5, past the ``@`` and the 4 hex digits) at the
        candidate's end, so the inner ``@`` lies at least 6 bytes before that end, its four
        length digits are already here, and ASCII hex digits after an ``@`` are rare in data.
        """
        find = buf.find
        j = find(_AT, i + 1, end - 5)
        while j >= 0:
            if n - j >= 13:
                size, why = self._check(buf, j, n)
                if why is None:
                    return j, None
                if why == "wait" and not final:
                    return j + size, "wait"
            elif not final and _could_be_header(buf, j, n, self.max_length):
                return j + 13, "wait"
            j = find(_AT, j + 1, end - 5)
        return -1, None

    def _scan(self, final: bool) -> list[Packet]:
        buf = self._buf
        n = len(buf)
        out: list[Packet] = []
        need = 0
        pos = 0
        find = buf.find
        base = self._base
        while pos < n:
            i = find(_AT, pos)
            if i < 0:
                self._skip(pos, n - pos, "no '@'")
                pos = n
                break
            if i > pos:
                self._skip(pos, i - pos, "no '@'")
                pos = i
            size, why = self._check(buf, i, n)
            if why == "wait":
                if not final:
                    need = i + size
                    break  # wait for the header or the body
                why = "truncated"
            end = i + size
            if why is None:
                j, inner = self._inner_packet(buf, i, end, n, final)
                if inner == "wait":
                    if not final:
                        need = j
                        break  # an inner candidate decides: wait for its end
                elif j >= 0:
                    why = "an intact packet starts inside it"
            if why is not None:
                self._skip(i, 1, why)
                pos = i + 1
                continue
            out.append(Packet(buf[i + 7], buf[i + 8], buf[i + 10], buf[i + 11], buf[i + 12],
                              bytes(buf[i + 13:end - 1]), base + i, buf[i + 9]))
            pos = end
        self._need = need - pos if need else 0
        if pos:
            del buf[:pos]
            self._base += pos
        self.n_packets += len(out)
        return out


def parse_stream(data, max_length: int = DEFAULT_MAX_LENGTH, *,
                 check_types: bool = True) -> tuple[list[Packet], list[Skip]]:
    """Parse a complete byte stream: (packets, skipped runs) — ``feed`` then ``flush``."""
    p = SeaNetParser(max_length, check_types=check_types)
    pkts = p.feed(data)
    pkts += p.flush()
    return pkts, p.skipped
