"""What every capture reader returns: :class:`PingList`, and the one rule turning packets into
pings (:func:`pings_from_packets`), shared by the ``.ftsonar``, ``.V4LOG`` and UDP-hub readers
and by the live driver, so that a re-read capture gives the pings the driver delivered.

Rejected pings: an mtHeadData whose head-status byte carries MotErr (the motor lost sync, the
bearing is not to be trusted) or HdPwrLoss (the head is in its reset state) is what the driver
refuses to deliver (:func:`fishtrack.sonar.codec.head_data_rejection`). The flag travels in
the recorded bytes themselves, so every reader applies the same rule: such pings are left out
of the list and kept, with the reason, in ``PingList.rejected``.
"""

from __future__ import annotations

from typing import Iterable

from . import codec
from .codec import Packet
from .ping import SonarPing

__all__ = ["PingList", "pings_from_packets"]


class PingList(list):
    """A list of :class:`SonarPing` with where they came from and what was wrong.

    Attributes:
        source: the file read.
        packets: (receive time, :class:`Packet`) for every packet in the received stream.
        skipped: the parser's skipped-byte runs (stream offsets into the received bytes).
        truncated_at: where the data end early, or None: for ``.ftsonar`` and ``.V4LOG`` the
            file offset of an incomplete final record (a ``.V4LOG`` whose header announces
            more records than the file holds: the end of the file); for a raw stream (UDP-hub
            CSV) the stream offset of an incomplete final packet.
        records_expected: records the file's header announces (``.V4LOG``), None if it says
            nothing.
        bad_packets: (stream offset, reason) of mtHeadData packets that did not decode.
        rejected: (SonarPing, reason) of pings the head itself flagged (MotErr, HdPwrLoss):
            not in the list, as the driver does not deliver them.
        problems: damage found in the file: (file offset, number of bytes, reason) of every
            record that was dropped (bad CRC, impossible header, garbage between records).
        meta: header metadata of the file (settings, times), {} when it has none.
    """

    def __init__(self, pings=(), *, source="", packets=None, skipped=None, truncated_at=None,
                 bad_packets=None, meta=None, rejected=None, problems=None, records_expected=None):
        super().__init__(pings)
        self.source = str(source)
        self.packets = packets if packets is not None else []
        self.skipped = skipped if skipped is not None else []
        self.truncated_at = truncated_at
        self.bad_packets = bad_packets if bad_packets is not None else []
        self.meta = meta if meta is not None else {}
        self.rejected = rejected if rejected is not None else []
        self.problems = problems if problems is not None else []
        self.records_expected = records_expected

    @property
    def truncated(self) -> bool:
        """The data end before the file (or its header) says they should."""
        return self.truncated_at is not None


def pings_from_packets(packets: Iterable[tuple[float, Packet]], sound_speed: float
                       ) -> tuple[list[SonarPing], list[tuple[int, str]], list[tuple[SonarPing, str]]]:
    """(time, Packet) pairs → (pings, bad packets, rejected pings).

    Non-mtHeadData packets are ignored; an mtHeadData that does not decode goes to *bad*
    as (offset, reason) — one bad ping must not lose a dive; one the head flagged
    (:func:`codec.head_data_rejection`) goes to *rejected* as (ping, reason).
    """
    pings: list[SonarPing] = []
    bad: list[tuple[int, str]] = []
    rejected: list[tuple[SonarPing, str]] = []
    for t, p in packets:
        if p.type != codec.mtHeadData:
            continue
        try:
            hd = codec.decode_head_data(p)
        except ValueError as e:
            bad.append((p.offset, str(e)))
            continue
        ping = codec.head_data_to_ping(hd, t, sound_speed)._replace(offset=p.offset)
        why = codec.head_data_rejection(hd)
        if why is None:
            pings.append(ping)
        else:
            rejected.append((ping, why))
    return pings, bad, rejected
