"""SeaNet (Tritech Micron) message codec: packet framing, message layouts, unit conversions.

A SeaNet packet (Tritech's protocol, as the Micron speaks it) is::

    offset  size  field
    0       1     '@' (0x40)
    1       4     length as 4 upper-case ASCII hex digits ("0341")
    5       2     the same length as uint16 little-endian
    7       1     tx node (the Micron is node 2, the surface computer 255)
    8       1     rx node
    9       1     byte count: bytes from offset 10 up to (not including) the line feed,
                  or 0 when that does not fit a byte (every real mtHeadData)
    10      1     message type (mt*)
    11      1     sequence (0x80: single / last packet of a message)
    12      1     node copy (the sonar's node: tx for replies, rx for commands)
    13      ...   payload
    L+5     1     line feed 0x0A

where the length L counts the bytes from offset 6 to the end, so a packet is L + 6 bytes long.

The message layouts below follow the public SeaNet descriptions used by open-source Micron
drivers (offsets are from the packet's ``@``); this module is our own implementation. Angles
are converted at this boundary: the head counts 1/16 gradian (6400 a turn) with 3200 straight
ahead; the library uses radians, 0 ahead, positive to starboard.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from ..core.config.sonar import SonarSettings
from .ping import SonarPing

__all__ = [
    "mtVersionData", "mtHeadData", "mtAlive", "mtBBUserData", "mtReBoot", "mtHeadCommand",
    "mtSendVersion", "mtSendBBUser", "mtSendData", "mtFpgaVersionData", "mtFpgaCalData",
    "mtStopAlives", "MESSAGE_NAMES",
    "PACKET_START", "PACKET_END", "MIN_PACKET_SIZE", "HEADER_SIZE", "SEQ_SINGLE",
    "NODE_SONAR", "NODE_SURFACE",
    "Packet", "encode_packet", "decode_packet", "packet_size", "make_packet", "message_name",
    "HdCtrl", "HeadStatus", "AliveInfo",
    "HeadData", "decode_head_data", "encode_head_data", "unpack_bins", "pack_bins",
    "Alive", "decode_alive", "encode_alive",
    "VersionData", "decode_version", "encode_version",
    "BBUserData", "decode_bbuser", "encode_bbuser",
    "HeadCommand", "decode_head_command", "encode_head_command", "head_command_from_settings",
    "encode_send_data", "decode_send_data", "encode_simple",
    "bearing_to_rad", "rad_to_bearing", "GRAD16_PER_TURN", "BEARING_AHEAD",
    "ad_interval_to_bin_spacing", "bin_spacing_to_ad_interval", "ad_interval_for",
    "range_scale_to_m", "m_to_range_scale", "bin_spacing_from_range_scale",
    "head_data_to_ping", "head_data_rejection", "AD_INTERVAL_UNIT_S", "DEFAULT_SOUND_SPEED", "header_problem",
    "V3B_NORMAL", "V3B_EXTENDED", "GAIN_FULL_SCALE",
]

# --- message types (SeaNet) ---------------------------------------------------------------
mtVersionData = 1
mtHeadData = 2
mtAlive = 4
mtBBUserData = 6
mtReBoot = 16
mtHeadCommand = 19
mtSendVersion = 23
mtSendBBUser = 24
mtSendData = 25
mtFpgaVersionData = 57
mtFpgaCalData = 63
mtStopAlives = 66

MESSAGE_NAMES: dict[int, str] = {
    mtVersionData: "mtVersionData", mtHeadData: "mtHeadData", mtAlive: "mtAlive",
    mtBBUserData: "mtBBUserData", mtReBoot: "mtReBoot", mtHeadCommand: "mtHeadCommand",
    mtSendVersion: "mtSendVersion", mtSendBBUser: "mtSendBBUser", mtSendData: "mtSendData",
    mtFpgaVersionData: "mtFpgaVersionData", mtFpgaCalData: "mtFpgaCalData",
    mtStopAlives: "mtStopAlives",
}

# --- framing constants ------------------------------------------------------------------
PACKET_START = 0x40  # '@'
PACKET_END = 0x0A  # line feed
HEADER_SIZE = 13  # '@' + 4 hex + u16 + tx + rx + count + type + seq + node
MIN_PACKET_SIZE = HEADER_SIZE + 1  # a packet with an empty payload: 14 bytes (length 8)
SEQ_SINGLE = 0x80  # sequence byte of a single (or last) packet of a message
NODE_SONAR = 2  # the Micron's SeaNet node
NODE_SURFACE = 255  # the surface computer's node

# --- units ------------------------------------------------------------------------------
GRAD16_PER_TURN = 6400  # the head's bearing unit: 1/16 gradian
BEARING_AHEAD = 3200  # bearing code of "straight ahead" (README, Conventions)
AD_INTERVAL_UNIT_S = 640e-9  # ADInterval counts 640 ns (thesis eq. 5.6)
DEFAULT_SOUND_SPEED = 1500.0  # m/s, thesis §4.2.1
# Range-scale unit codes (top 2 bits of the range-scale word) → metres per unit.
_RANGE_UNITS_M = (1.0, 0.3048, 1.8288, 0.9144)  # metres, feet, fathoms, yards

_HEX_UPPER = b"0123456789ABCDEF"


def message_name(mt: int) -> str:
    """Human-readable name of a message type (``"mt?(N)"`` when unknown)."""
    return MESSAGE_NAMES.get(mt, f"mt?({mt})")


# =========================================================================================
# Packets
# =========================================================================================
class Packet(NamedTuple):
    """One SeaNet packet, framing decoded, payload kept as bytes.

    Attributes:
        tx_node: sender's node id (0–255).
        rx_node: receiver's node id (0–255).
        type: message type (``mt*`` constant).
        seq: sequence byte (0x80 = single / last packet).
        node: node copy byte (offset 12).
        payload: the bytes from offset 13 up to (not including) the line feed.
        offset: byte offset of the ``@`` in the stream it was parsed from (-1 when built).
        byte_count: the byte-count byte as received, or -1 to derive it on encoding
            (``size - 11`` when that fits a byte, else 0).
    """

    tx_node: int
    rx_node: int
    type: int
    seq: int
    node: int
    payload: bytes
    offset: int = -1
    byte_count: int = -1

    @property
    def size(self) -> int:
        """Total size of the packet on the wire, bytes."""
        return len(self.payload) + MIN_PACKET_SIZE

    @property
    def name(self) -> str:
        return message_name(self.type)


def packet_size(payload_len: int) -> int:
    """Wire size of a packet whose payload has *payload_len* bytes."""
    return payload_len + MIN_PACKET_SIZE


def _default_byte_count(size: int) -> int:
    n = size - 11
    return n if n <= 255 else 0


def encode_packet(packet: Packet) -> bytes:
    """Serialise a :class:`Packet` to its wire bytes (``@`` … line feed).

    Raises:
        ValueError: payload too long for the 16-bit length, or a field out of byte range.
    """
    size = packet.size
    length = size - 6
    if length > 0xFFFF:
        raise ValueError(f"SeaNet payload of {len(packet.payload)} bytes is too long for one packet")
    for name in ("tx_node", "rx_node", "type", "seq", "node"):
        v = getattr(packet, name)
        if not 0 <= v <= 255:
            raise ValueError(f"Packet.{name} must be a byte (0–255), got {v}")
    bc = packet.byte_count if packet.byte_count >= 0 else _default_byte_count(size)
    head = b"@%04X" % length + struct.pack(
        "<HBBBBBB", length, packet.tx_node, packet.rx_node, bc, packet.type, packet.seq, packet.node
    )
    return head + bytes(packet.payload) + b"\n"


def make_packet(mt: int, payload: bytes = b"", *, tx_node: int = NODE_SURFACE,
                rx_node: int = NODE_SONAR, node: int | None = None, seq: int = SEQ_SINGLE,
                byte_count: int = -1) -> Packet:
    """Build a :class:`Packet`. ``node`` defaults to the sonar's node (the rx node for a
    command from the surface, the tx node for a reply from the head), as SeaNet drivers do."""
    if node is None:
        node = rx_node if tx_node == NODE_SURFACE else tx_node
    return Packet(tx_node, rx_node, mt, seq, node, bytes(payload), -1, byte_count)


def header_problem(buf, i: int, max_length: int = 0xFFFF) -> tuple[int, str | None]:
    """Validate the 13-byte header at ``buf[i:]``; return (wire size, reason or None).

    Checks the ``@``, the four ASCII hex digits, that the binary length equals them, the
    length bounds, the byte count (0 or size − 11) and that the node copy equals the tx or
    rx node. ``buf`` must hold at least 13 bytes from ``i``. The streaming parser calls
    this for every ``@`` candidate, so it is the one definition of the header rules; keep
    it free of copies and allocations (it sets the parser's throughput).
    """
    if buf[i] != PACKET_START:
        return 0, "no '@'"
    length = buf[i + 5] | (buf[i + 6] << 8)
    hexd = buf[i + 1:i + 5]  # a bytes-like slice compares equal to bytes: no copy
    if hexd != b"%04X" % length and hexd != b"%04x" % length:
        return 0, "length fields disagree"
    if length < MIN_PACKET_SIZE - 6 or length > max_length:
        return 0, "length out of range"
    size = length + 6
    bc = buf[i + 9]
    if bc != 0 and bc != size - 11:
        return 0, "bad byte count"
    node = buf[i + 12]
    if node != buf[i + 7] and node != buf[i + 8]:
        return 0, "bad node copy"
    return size, None


def decode_packet(data: bytes, offset: int = -1) -> Packet:
    """Decode exactly one complete packet from *data* (validating all framing).

    Raises:
        ValueError: naming the byte offset and what is wrong.
    """
    data = bytes(data)
    where = f"at byte offset {offset}" if offset >= 0 else "in packet"
    if len(data) < MIN_PACKET_SIZE:
        raise ValueError(f"SeaNet packet {where}: {len(data)} bytes, shorter than {MIN_PACKET_SIZE}")
    size, why = header_problem(data, 0)
    if why is not None:
        raise ValueError(f"SeaNet packet {where}: {why}")
    if size != len(data):
        raise ValueError(f"SeaNet packet {where}: length field says {size} bytes, got {len(data)}")
    if data[-1] != PACKET_END:
        raise ValueError(f"SeaNet packet {where}: no line feed at its end")
    return Packet(data[7], data[8], data[10], data[11], data[12], data[13:-1], offset, data[9])


# =========================================================================================
# Bit fields
# =========================================================================================
class HdCtrl:
    """Bits of the 16-bit HdCtrl word (mtHeadCommand, echoed in mtHeadData)."""

    ADC8ON = 1 << 0  # 8-bit bins (else 4-bit)
    CONT = 1 << 1  # continuous rotation (else sector scan)
    SCANRIGHT = 1 << 2  # scanning to starboard (clockwise); the head reports its direction
    INVERT = 1 << 3  # head mounted upside down
    MOTOFF = 1 << 4
    TXOFF = 1 << 5
    SPARE = 1 << 6
    CHAN2 = 1 << 7
    RAW = 1 << 8
    HASMOT = 1 << 9
    APPLYOFFSET = 1 << 10
    PINGPONG = 1 << 11
    STARELLIM = 1 << 12
    REPLYASL = 1 << 13
    REPLYTHR = 1 << 14
    IGNORESENSOR = 1 << 15
    #: What our driver sends besides the mode bits: the set seen on real DST heads
    #: (0x238D in the field capture: ADC8ON, SCANRIGHT, INVERT, CHAN2, RAW, HASMOT, REPLYASL).
    DEFAULT = CHAN2 | RAW | HASMOT | REPLYASL


class HeadStatus:
    """Bits of mtHeadData's head-status byte (offset 16)."""

    HDPWRLOSS = 1 << 0  # head is in its reset condition
    MOTERR = 1 << 1  # motor lost sync: re-send the parameters
    PRFSYNCERR = 1 << 2
    PRFPINGERR = 1 << 3
    ADC8ON = 1 << 4  # 8-bit bins
    MSGAPPENDED = 1 << 7


class AliveInfo:
    """Bits of mtAlive's head-info byte (offset 20)."""

    IN_CENTRE = 1 << 0  # re-centring the transducer
    CENTRED = 1 << 1
    MOTORING = 1 << 2
    MOTOR_ON = 1 << 3
    DIR = 1 << 4  # scanning to starboard
    IN_SCAN = 1 << 5
    NO_PARAMS = 1 << 6  # the head needs an mtHeadCommand before it can scan
    SENT_CFG = 1 << 7  # the head has sent its configuration (mtBBUserData)


# =========================================================================================
# Unit conversions
# =========================================================================================
def bearing_to_rad(code):
    """Head bearing (1/16 gradian, 0–6399, 3200 ahead) → radians, 0 ahead, + starboard,
    wrapped to [-π, π). Works on scalars and numpy arrays.

    >>> bearing_to_rad(3200), bearing_to_rad(4800)
    (0.0, 1.5707963267948966)
    """
    turn = np.mod(np.asarray(code, dtype=np.float64) - BEARING_AHEAD + GRAD16_PER_TURN / 2,
                  GRAD16_PER_TURN) - GRAD16_PER_TURN / 2
    out = turn * (2.0 * math.pi) / GRAD16_PER_TURN
    return float(out) if np.ndim(out) == 0 else out


def rad_to_bearing(rad) -> int | np.ndarray:
    """Radians (0 ahead, + starboard) → head bearing code 0–6399 (nearest integer)."""
    code = np.rint(np.asarray(rad, dtype=np.float64) * (GRAD16_PER_TURN / (2.0 * math.pi)))
    code = np.mod(code + BEARING_AHEAD, GRAD16_PER_TURN).astype(np.int64)
    return int(code) if np.ndim(code) == 0 else code


def ad_interval_to_bin_spacing(ad_interval: int, sound_speed: float = DEFAULT_SOUND_SPEED) -> float:
    """Bin spacing in metres: ADInterval × 640 ns × c / 2 (the better form of thesis
    eq. 5.6).

    >>> round(ad_interval_to_bin_spacing(133), 5)  # the field capture's setting
    0.06384
    """
    return ad_interval * AD_INTERVAL_UNIT_S * sound_speed / 2.0


def bin_spacing_to_ad_interval(spacing_m: float, sound_speed: float = DEFAULT_SOUND_SPEED) -> int:
    """Nearest ADInterval (≥ 1) for a wanted bin spacing."""
    return max(1, int(round(2.0 * spacing_m / sound_speed / AD_INTERVAL_UNIT_S)))


def ad_interval_for(range_m: float, n_bins: int, sound_speed: float = DEFAULT_SOUND_SPEED) -> int:
    """ADInterval that spreads *n_bins* bins over *range_m* metres."""
    return bin_spacing_to_ad_interval(range_m / n_bins, sound_speed)


def range_scale_to_m(word: int) -> float:
    """Range-scale word → metres (low 14 bits = range × 10, top 2 bits the unit)."""
    return (word & 0x3FFF) / 10.0 * _RANGE_UNITS_M[(word >> 14) & 3]


def m_to_range_scale(range_m: float) -> int:
    """Metres → range-scale word (unit code 0 = metres)."""
    v = int(round(range_m * 10.0))
    if not 0 <= v <= 0x3FFF:
        raise ValueError(f"range {range_m} m does not fit the 14-bit range scale")
    return v


def bin_spacing_from_range_scale(range_m: float, n_bins: int) -> float:
    """The thesis's bin spacing ρ per bin = S_r / N_b (eq. 5.6), for comparison."""
    return range_m / n_bins


# =========================================================================================
# mtHeadData
# =========================================================================================
_HD_FMT = "<HBBBHHIBHBBHHHHBHH"  # offsets 13 … 43 (31 bytes)
_HD_LEN = struct.calcsize(_HD_FMT)  # 31
assert _HD_LEN == 31


class HeadData(NamedTuple):
    """mtHeadData fields (offsets from ``@``, as in this module's docstring) and the bins.

    ``bins`` is uint8 (n_bins,): 8-bit data one bin a byte; 4-bit data two bins a byte,
    low nibble first, each expanded ×17 to 0–255. ``data`` keeps the raw data bytes.
    """

    packed_size: int  # 13 u16: bytes after offset 13 … (size − 14)
    device_type: int  # 15 (0x11 = Micron DST)
    head_status: int  # 16 (HeadStatus bits)
    sweep_code: int  # 17 (0 scanning, 1 at left limit, 2 at right limit, 5 centre)
    hd_ctrl: int  # 18 u16 (HdCtrl bits)
    range_scale: int  # 20 u16
    txn: int  # 22 u32
    gain: int  # 26
    slope: int  # 27 u16
    ad_span: int  # 29
    ad_low: int  # 30
    heading_offset: int  # 31 u16
    ad_interval: int  # 33 u16, 640 ns units
    left_limit: int  # 35 u16, 1/16 gradian
    right_limit: int  # 37 u16
    step: int  # 39, 1/16 gradian
    bearing: int  # 40 u16, 0–6399
    data_bytes: int  # 42 u16
    data: bytes
    bins: np.ndarray

    @property
    def eight_bit(self) -> bool:
        return bool(self.head_status & HeadStatus.ADC8ON)

    @property
    def range_m(self) -> float:
        return range_scale_to_m(self.range_scale)


def unpack_bins(data: bytes, eight_bit: bool) -> np.ndarray:
    """Data bytes → uint8 bins (4-bit: two bins a byte, low nibble first, ×17 to 0–255)."""
    raw = np.frombuffer(bytes(data), dtype=np.uint8)
    if eight_bit:
        return raw.copy()
    out = np.empty(raw.size * 2, dtype=np.uint8)
    out[0::2] = (raw & 0x0F) * 17
    out[1::2] = (raw >> 4) * 17
    return out


def pack_bins(bins, eight_bit: bool) -> bytes:
    """uint8 bins → data bytes (4-bit: rounds v/17 to a nibble; odd counts padded with 0)."""
    b = np.asarray(bins)
    if b.ndim != 1:
        raise ValueError(f"bins must be 1-D, got shape {b.shape}")
    if eight_bit:
        return np.clip(b, 0, 255).astype(np.uint8).tobytes()
    nib = np.clip(np.rint(b.astype(np.float64) / 17.0), 0, 15).astype(np.uint8)
    if nib.size % 2:
        nib = np.concatenate([nib, np.zeros(1, np.uint8)])
    return (nib[0::2] | (nib[1::2] << 4)).astype(np.uint8).tobytes()


def decode_head_data(packet: Packet) -> HeadData:
    """Decode an mtHeadData packet.

    Raises:
        ValueError: wrong type, payload too short, data-byte count inconsistent with the
            packet length, or an ADInterval of 0 (naming the packet's stream offset).
    """
    where = f"mtHeadData at byte offset {packet.offset}"
    if packet.type != mtHeadData:
        raise ValueError(f"{where}: packet is {packet.name}, not mtHeadData")
    p = packet.payload
    if len(p) < _HD_LEN:
        raise ValueError(f"{where}: payload of {len(p)} bytes, shorter than the {_HD_LEN}-byte header")
    f = struct.unpack_from(_HD_FMT, p, 0)
    data_bytes = f[17]
    data = bytes(p[_HD_LEN:])
    if data_bytes != len(data):
        raise ValueError(f"{where}: data-bytes field says {data_bytes}, packet carries {len(data)}")
    eight = bool(f[2] & HeadStatus.ADC8ON)
    hd = HeadData(*f, data, unpack_bins(data, eight))
    if hd.ad_interval == 0:  # would give every bin range 0 (and a division by zero later)
        raise ValueError(f"{where}: ADInterval field (packet byte 33) is 0, so the bin spacing would be 0")
    return hd


def encode_head_data(*, bins, bearing: int, eight_bit: bool = True, ad_interval: int = 52,
                     range_scale: int = 50, left_limit: int = 2400, right_limit: int = 4000,
                     step: int = 16, gain: int = 84, hd_ctrl: int | None = None,
                     head_status: int | None = None, sweep_code: int = 0,
                     device_type: int = 0x11, txn: int = 0, slope: int = 115,
                     ad_span: int = 38, ad_low: int = 8, heading_offset: int = 0,
                     tx_node: int = NODE_SONAR, rx_node: int = NODE_SURFACE,
                     byte_count: int = 0) -> Packet:
    """Build an mtHeadData packet as a Micron sends it (used by the emulator, synthetic dives
    and tests). ``bins`` uint8 (n,); codes in the head's units; ``byte_count`` 0 as real
    heads send it. Defaults are the thesis's settings (5 m, ±45°, step 16, ADInterval 52)."""
    data = pack_bins(bins, eight_bit)
    if hd_ctrl is None:
        hd_ctrl = HdCtrl.DEFAULT | (HdCtrl.ADC8ON if eight_bit else 0)
    if head_status is None:
        head_status = HeadStatus.ADC8ON if eight_bit else 0
    size = packet_size(_HD_LEN + len(data))
    head = struct.pack(_HD_FMT, size - 14, device_type, head_status, sweep_code, hd_ctrl,
                       range_scale, txn, gain, slope, ad_span, ad_low, heading_offset,
                       ad_interval, left_limit, right_limit, step, bearing, len(data))
    return make_packet(mtHeadData, head + data, tx_node=tx_node, rx_node=rx_node,
                       byte_count=byte_count)


def head_data_to_ping(packet: Packet | HeadData, time_s: float,
                      sound_speed: float = DEFAULT_SOUND_SPEED) -> SonarPing:
    """An mtHeadData packet (or its decoded :class:`HeadData`) → :class:`SonarPing` in SI units.

    Bin spacing from ADInterval × 640 ns × c / 2; bearing and limits in radians (0 ahead,
    + starboard).
    """
    offset = -1
    if isinstance(packet, Packet):
        offset = packet.offset
        hd = decode_head_data(packet)
    else:
        hd = packet
    return SonarPing(
        time_s=float(time_s),
        bearing_rad=bearing_to_rad(hd.bearing),
        bins=hd.bins,
        bin_spacing_m=ad_interval_to_bin_spacing(hd.ad_interval, sound_speed),
        range_scale_m=hd.range_m,
        left_limit_rad=bearing_to_rad(hd.left_limit),
        right_limit_rad=bearing_to_rad(hd.right_limit),
        step_rad=hd.step * 2.0 * math.pi / GRAD16_PER_TURN,
        gain=hd.gain,
        hd_ctrl=hd.hd_ctrl,
        offset=offset,
    )


def head_data_rejection(hd: HeadData) -> str | None:
    """Why a ping is not to be used, from its head-status byte, or None when it is good.

    MotErr: the motor lost sync, so the bearing is not to be trusted (the driver re-sends the
    parameters); HdPwrLoss: the head is in its reset state (the driver handshakes again).
    The single definition used by the driver and by every capture reader.
    """
    if hd.head_status & HeadStatus.MOTERR:
        return "MotErr: the head's motor lost sync, bearing not trusted"
    if hd.head_status & HeadStatus.HDPWRLOSS:
        return "HdPwrLoss: the head is in its reset state"
    return None


# =========================================================================================
# mtAlive
# =========================================================================================
_ALIVE_FMT = "<BIHB"  # 13 op, 14 head time (ms, u32), 18 motor position (u16), 20 head info


class Alive(NamedTuple):
    """mtAlive: sent by the head about once a second."""

    op: int  # 13
    head_time_ms: int  # 14 u32
    motor_pos: int  # 18 u16, 1/16 gradian
    head_info: int  # 20 (AliveInfo bits)

    @property
    def in_centre(self) -> bool:
        return bool(self.head_info & AliveInfo.IN_CENTRE)

    @property
    def centred(self) -> bool:
        return bool(self.head_info & AliveInfo.CENTRED)

    @property
    def motoring(self) -> bool:
        return bool(self.head_info & AliveInfo.MOTORING)

    @property
    def motor_on(self) -> bool:
        return bool(self.head_info & AliveInfo.MOTOR_ON)

    @property
    def scan_right(self) -> bool:
        return bool(self.head_info & AliveInfo.DIR)

    @property
    def in_scan(self) -> bool:
        return bool(self.head_info & AliveInfo.IN_SCAN)

    @property
    def no_params(self) -> bool:
        return bool(self.head_info & AliveInfo.NO_PARAMS)

    @property
    def sent_cfg(self) -> bool:
        return bool(self.head_info & AliveInfo.SENT_CFG)


def decode_alive(packet: Packet) -> Alive:
    """mtAlive packet → :class:`Alive`.

    Raises:
        ValueError: wrong type or short payload (naming the stream offset).
    """
    if packet.type != mtAlive:
        raise ValueError(f"packet at byte offset {packet.offset} is {packet.name}, not mtAlive")
    if len(packet.payload) < 8:
        raise ValueError(f"mtAlive at byte offset {packet.offset}: payload of {len(packet.payload)} bytes, need 8")
    return Alive(*struct.unpack_from(_ALIVE_FMT, packet.payload, 0))


def encode_alive(alive: Alive, *, tx_node: int = NODE_SONAR, rx_node: int = NODE_SURFACE) -> Packet:
    """:class:`Alive` → mtAlive packet (22 bytes on the wire), as the head sends it."""
    return make_packet(mtAlive, struct.pack(_ALIVE_FMT, *alive), tx_node=tx_node, rx_node=rx_node)


# =========================================================================================
# mtVersionData
# =========================================================================================
_VER_FMT = "<BBHIHB"  # 13 software version, 14 info bits, 15 serial, 17 program length,
# 21 checksum, 23 node id


class VersionData(NamedTuple):
    software_version: int
    info_bits: int
    serial: int
    program_length: int
    checksum: int
    node_id: int


def decode_version(packet: Packet) -> VersionData:
    """mtVersionData packet → :class:`VersionData`.

    Raises:
        ValueError: wrong type or short payload.
    """
    if packet.type != mtVersionData:
        raise ValueError(f"packet at byte offset {packet.offset} is {packet.name}, not mtVersionData")
    if len(packet.payload) < 11:
        raise ValueError(f"mtVersionData at byte offset {packet.offset}: payload too short")
    return VersionData(*struct.unpack_from(_VER_FMT, packet.payload, 0))


def encode_version(v: VersionData, *, tx_node: int = NODE_SONAR, rx_node: int = NODE_SURFACE) -> Packet:
    """:class:`VersionData` → mtVersionData packet (25 bytes on the wire)."""
    return make_packet(mtVersionData, struct.pack(_VER_FMT, *v), tx_node=tx_node, rx_node=rx_node)


# =========================================================================================
# mtBBUserData (opaque apart from its length)
# =========================================================================================
class BBUserData(NamedTuple):
    """mtBBUserData: the head's user settings block, kept opaque (250 bytes on DST heads)."""

    data: bytes


def decode_bbuser(packet: Packet) -> BBUserData:
    """mtBBUserData packet → :class:`BBUserData` (the payload, opaque).

    Raises:
        ValueError: wrong type.
    """
    if packet.type != mtBBUserData:
        raise ValueError(f"packet at byte offset {packet.offset} is {packet.name}, not mtBBUserData")
    return BBUserData(bytes(packet.payload))


def encode_bbuser(b: BBUserData, *, tx_node: int = NODE_SONAR, rx_node: int = NODE_SURFACE) -> Packet:
    """:class:`BBUserData` → mtBBUserData packet."""
    return make_packet(mtBBUserData, b.data, tx_node=tx_node, rx_node=rx_node)


# =========================================================================================
# mtHeadCommand
# =========================================================================================
# Offsets 13 … 64 (52 bytes): V3B flag, HdCtrl, head type, TxN ch1/ch2, RxN ch1/ch2, pulse
# length, range scale, left/right limit, ADSpan, ADLow, initial gain ch1/ch2, slope ch1/ch2,
# motor step delay, step, ADInterval, bins, MaxADBuf, lockout, minor axis, major axis, Ctl2,
# ScanZ. With V3B flag 0x1D, 16 more bytes of per-channel gain parameters follow.
_HC_FMT = "<BHBIIIIHHHHBBBBHHBBHHHHHBBH"
_HC_LEN = struct.calcsize(_HC_FMT)
assert _HC_LEN == 52
_V3B_FMT = "<BBBBBBBBHHHH"
_V3B_LEN = struct.calcsize(_V3B_FMT)
assert _V3B_LEN == 16
V3B_NORMAL = 0x01
V3B_EXTENDED = 0x1D
GAIN_FULL_SCALE = 210  # initial gain byte of a gain fraction 1.0


class HeadCommand(NamedTuple):
    """mtHeadCommand parameter block (offsets 13–64; defaults = the thesis's settings).

    Limits and step in 1/16 gradian, ADInterval in 640 ns units, gains 0–210, the range
    scale a label (the bins' spacing is set by ADInterval). ``v3b`` 0x01 is the normal block;
    0x1D appends ``v3b_extra`` (16 bytes of per-channel gain parameters, kept opaque).
    """

    v3b: int = V3B_NORMAL
    hd_ctrl: int = HdCtrl.DEFAULT | HdCtrl.ADC8ON
    head_type: int = 0x11
    txn_ch1: int = 0
    txn_ch2: int = 0
    rxn_ch1: int = 0
    rxn_ch2: int = 0
    pulse_length: int = 0
    range_scale: int = 50
    left_limit: int = 2400
    right_limit: int = 4000
    ad_span: int = 38
    ad_low: int = 8
    gain_ch1: int = 84
    gain_ch2: int = 84
    slope_ch1: int = 115
    slope_ch2: int = 115
    motor_step_delay: int = 25
    step: int = 16
    ad_interval: int = 52
    n_bins: int = 200
    max_ad_buf: int = 1000
    lockout: int = 100
    minor_axis: int = 1600
    major_axis: int = 1
    ctl2: int = 0
    scan_z: int = 0
    v3b_extra: bytes = b""

    @property
    def eight_bit(self) -> bool:
        return bool(self.hd_ctrl & HdCtrl.ADC8ON)

    @property
    def continuous(self) -> bool:
        return bool(self.hd_ctrl & HdCtrl.CONT)

    @property
    def range_m(self) -> float:
        return range_scale_to_m(self.range_scale)


def encode_head_command(cmd: HeadCommand, *, tx_node: int = NODE_SURFACE,
                        rx_node: int = NODE_SONAR) -> Packet:
    """:class:`HeadCommand` → mtHeadCommand packet (66 bytes, or 82 with the V3B block).

    Raises:
        ValueError: a field out of its range, or a V3B block of the wrong size.
    """
    fields = tuple(cmd)[:-1]
    payload = struct.pack(_HC_FMT, *fields)
    if cmd.v3b == V3B_EXTENDED:
        extra = cmd.v3b_extra or bytes(_V3B_LEN)
        if len(extra) != _V3B_LEN:
            raise ValueError(f"HeadCommand.v3b_extra must be {_V3B_LEN} bytes, got {len(extra)}")
        payload += extra
    return make_packet(mtHeadCommand, payload, tx_node=tx_node, rx_node=rx_node)


def decode_head_command(packet: Packet) -> HeadCommand:
    """mtHeadCommand packet → :class:`HeadCommand` (the V3B block kept as bytes).

    Raises:
        ValueError: wrong type or a payload shorter than the 52-byte block.
    """
    if packet.type != mtHeadCommand:
        raise ValueError(f"packet at byte offset {packet.offset} is {packet.name}, not mtHeadCommand")
    p = packet.payload
    if len(p) < _HC_LEN:
        raise ValueError(f"mtHeadCommand at byte offset {packet.offset}: payload of {len(p)} bytes, need {_HC_LEN}")
    fields = struct.unpack_from(_HC_FMT, p, 0)
    extra = bytes(p[_HC_LEN:_HC_LEN + _V3B_LEN]) if fields[0] == V3B_EXTENDED else b""
    return HeadCommand(*fields, extra)


def head_command_from_settings(s: SonarSettings) -> HeadCommand:
    """The mtHeadCommand parameter block for a :class:`SonarSettings`.

    ADInterval comes from ``s.ad_interval`` or from the range and bin count (range / n_bins
    per bin at ``s.sound_speed_mps``); the range scale word only labels the range.

    Raises:
        ValueError: a step that does not fit a byte.
    """
    step = int(round(s.step_rad * GRAD16_PER_TURN / (2.0 * math.pi)))
    if not 1 <= step <= 255:
        raise ValueError(f"step_rad {s.step_rad} is {step}/6400 of a turn; must be 1–255")
    ad = s.ad_interval if s.ad_interval is not None else ad_interval_for(s.range_m, s.n_bins, s.sound_speed_mps)
    hd = HdCtrl.DEFAULT | HdCtrl.SCANRIGHT
    if s.eight_bit:
        hd |= HdCtrl.ADC8ON
    if s.continuous:
        hd |= HdCtrl.CONT
    gain = int(round(s.gain * GAIN_FULL_SCALE))
    return HeadCommand(
        hd_ctrl=hd,
        range_scale=m_to_range_scale(s.range_m),
        left_limit=int(rad_to_bearing(s.left_limit_rad)),
        right_limit=int(rad_to_bearing(s.right_limit_rad)),
        ad_span=s.ad_span, ad_low=s.ad_low,
        gain_ch1=gain, gain_ch2=gain,
        slope_ch1=s.slope, slope_ch2=s.slope,
        step=step, ad_interval=ad, n_bins=s.n_bins,
    )


# =========================================================================================
# simple commands
# =========================================================================================
def encode_simple(mt: int, *, tx_node: int = NODE_SURFACE, rx_node: int = NODE_SONAR) -> Packet:
    """A command with no payload: mtReBoot, mtSendVersion, mtSendBBUser, mtStopAlives."""
    return make_packet(mt, b"", tx_node=tx_node, rx_node=rx_node)


def encode_send_data(time_ms: int, *, tx_node: int = NODE_SURFACE, rx_node: int = NODE_SONAR) -> Packet:
    """mtSendData: ask for one ping; the payload is the surface's time of day in ms (u32)."""
    return make_packet(mtSendData, struct.pack("<I", int(time_ms) & 0xFFFFFFFF),
                       tx_node=tx_node, rx_node=rx_node)


def decode_send_data(packet: Packet) -> int:
    """mtSendData packet → the surface time of day it carries (ms).

    Raises:
        ValueError: wrong type or short payload.
    """
    if packet.type != mtSendData or len(packet.payload) < 4:
        raise ValueError(f"packet at byte offset {packet.offset} is not a valid mtSendData")
    return struct.unpack_from("<I", packet.payload, 0)[0]
