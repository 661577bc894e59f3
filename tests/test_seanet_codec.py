"""SeaNet codec and parser: literal packets, round trips of every message, unit conversions,
and hypothesis fuzzing of the parser with corruption, insertion and truncation."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from fishtrack.core.config.sonar import SonarSettings
from fishtrack.sonar import codec
from fishtrack.sonar.codec import Packet
from fishtrack.sonar.parser import SeaNetParser, parse_stream

# --- literal packets, written out by hand from the SeaNet layout ----------------------------
# mtSendData: length 12 (0x000C), tx 255, rx 2, byte count 7 (= 18 − 11), type 25, seq 0x80,
# node 2, time 0x04030201, LF.
SEND_DATA = b"@000C\x0c\x00\xff\x02\x07\x19\x80\x02\x01\x02\x03\x04\n"
# mtReBoot: length 8, byte count 3.
REBOOT = b"@0008\x08\x00\xff\x02\x03\x10\x80\x02\n"


def test_literal_send_data_and_reboot():
    (p,), skipped = parse_stream(SEND_DATA)
    assert skipped == []
    assert (p.tx_node, p.rx_node, p.type, p.seq, p.node, p.byte_count) == (255, 2, 25, 0x80, 2, 7)
    assert codec.decode_send_data(p) == 0x04030201
    assert codec.encode_packet(codec.encode_send_data(0x04030201)) == SEND_DATA
    assert codec.encode_packet(codec.encode_simple(codec.mtReBoot)) == REBOOT
    assert codec.decode_packet(REBOOT).type == codec.mtReBoot


def test_decode_packet_errors_name_offset():
    bad = bytearray(REBOOT)
    bad[-1] = 0x00
    with pytest.raises(ValueError, match="offset 1234.*line feed"):
        codec.decode_packet(bytes(bad), offset=1234)
    bad = bytearray(REBOOT)
    bad[2] = ord("1")  # hex digits no longer match the binary length
    with pytest.raises(ValueError, match="disagree"):
        codec.decode_packet(bytes(bad), offset=7)
    with pytest.raises(ValueError, match="shorter"):
        codec.decode_packet(b"@00", offset=0)


# --- round trips -------------------------------------------------------------------------
def _roundtrip(pkt: Packet) -> Packet:
    wire = codec.encode_packet(pkt)
    (got,), skipped = parse_stream(b"xx" + wire + b"yy")
    assert [s.offset for s in skipped] == [0, 2 + len(wire)]
    assert got.offset == 2
    assert codec.encode_packet(got) == wire
    return got


def test_roundtrip_every_message_type():
    rng = np.random.default_rng(1)
    v = codec.VersionData(0x21, 0x05, 4242, 123456, 0xBEEF, 2)
    assert codec.decode_version(_roundtrip(codec.encode_version(v))) == v
    a = codec.Alive(0, 12345678, 3150, codec.AliveInfo.NO_PARAMS | codec.AliveInfo.MOTOR_ON)
    ga = codec.decode_alive(_roundtrip(codec.encode_alive(a)))
    assert ga == a and ga.no_params and ga.motor_on and not ga.sent_cfg and not ga.in_scan
    bb = codec.BBUserData(rng.integers(0, 256, 250, dtype=np.uint8).tobytes())
    assert codec.decode_bbuser(_roundtrip(codec.encode_bbuser(bb))) == bb
    for mt in (codec.mtReBoot, codec.mtSendVersion, codec.mtSendBBUser, codec.mtStopAlives):
        g = _roundtrip(codec.encode_simple(mt))
        assert g.type == mt and g.payload == b"" and g.size == 14
    assert codec.decode_send_data(_roundtrip(codec.encode_send_data(86_399_999))) == 86_399_999
    cmd = codec.head_command_from_settings(SonarSettings())
    assert codec.decode_head_command(_roundtrip(codec.encode_head_command(cmd))) == cmd
    ext = cmd._replace(v3b=codec.V3B_EXTENDED, v3b_extra=bytes(range(16)))
    g = _roundtrip(codec.encode_head_command(ext))
    assert g.size == 14 + 52 + 16 and codec.decode_head_command(g) == ext
    for mt in (codec.mtFpgaVersionData, codec.mtFpgaCalData):  # opaque payloads
        payload = rng.integers(0, 256, 40, dtype=np.uint8).tobytes()
        g = _roundtrip(codec.make_packet(mt, payload, tx_node=2, rx_node=255))
        assert g.type == mt and g.payload == payload


@pytest.mark.parametrize("eight_bit", [True, False])
def test_head_data_roundtrip(eight_bit):
    rng = np.random.default_rng(2)
    n = 201
    bins = rng.integers(0, 256, n).astype(np.uint8)
    if not eight_bit:
        bins = (bins // 17 * 17).astype(np.uint8)
    pkt = codec.encode_head_data(bins=bins, bearing=3118, eight_bit=eight_bit, ad_interval=133,
                                 range_scale=500, left_limit=1778, right_limit=4622, step=32, gain=58)
    g = _roundtrip(pkt)
    hd = codec.decode_head_data(g)
    nb = n if eight_bit else (n + 1) // 2
    assert hd.data_bytes == nb and g.size == 45 + nb and hd.packed_size == g.size - 14
    assert hd.eight_bit == eight_bit
    want = bins if eight_bit else np.concatenate([bins, [0]])
    np.testing.assert_array_equal(hd.bins, want)
    ping = codec.head_data_to_ping(g, 12.5)
    assert ping.time_s == 12.5 and ping.offset == 2
    assert ping.bearing_rad == pytest.approx(-82 * 2 * math.pi / 6400)
    assert ping.bin_spacing_m == pytest.approx(133 * 640e-9 * 750)


def test_four_bit_nibble_order():
    # low nibble first, each ×17 to 0–255
    np.testing.assert_array_equal(codec.unpack_bins(b"\x21\xf0", eight_bit=False), [17, 34, 0, 255])
    assert codec.pack_bins(np.array([17, 34, 0, 255]), eight_bit=False) == b"\x21\xf0"


def test_head_data_inconsistent_raises():
    pkt = codec.encode_head_data(bins=np.zeros(10, np.uint8), bearing=3200)
    p = bytearray(pkt.payload)
    p[29] = 11  # data-bytes field (offset 42 − 13)
    with pytest.raises(ValueError, match="data-bytes"):
        codec.decode_head_data(pkt._replace(payload=bytes(p), offset=99))
    p = bytearray(pkt.payload)
    p[20:22] = b"\0\0"  # ADInterval (offset 33 − 13): zero bin spacing
    with pytest.raises(ValueError, match="byte offset 77.*ADInterval"):
        codec.head_data_to_ping(pkt._replace(payload=bytes(p), offset=77), 0.0)


# --- units -------------------------------------------------------------------------------
def test_bearing_conversion():
    assert codec.bearing_to_rad(3200) == 0.0
    assert codec.bearing_to_rad(4800) == pytest.approx(math.pi / 2)  # starboard
    assert codec.bearing_to_rad(1600) == pytest.approx(-math.pi / 2)  # port
    assert codec.bearing_to_rad(0) == pytest.approx(-math.pi)
    codes = np.arange(6400)
    back = codec.rad_to_bearing(codec.bearing_to_rad(codes))
    np.testing.assert_array_equal(back, codes)
    assert codec.rad_to_bearing(math.radians(45)) == 4000
    assert codec.rad_to_bearing(-math.radians(45)) == 2400
    # gradians: 400 a turn, 16 sub-units each
    assert codec.bearing_to_rad(3200 + 16) == pytest.approx(2 * math.pi / 400)


def test_bin_spacing_and_range_scale():
    assert codec.ad_interval_to_bin_spacing(133) == pytest.approx(0.06384)
    assert codec.ad_interval_to_bin_spacing(133, 1450.0) == pytest.approx(133 * 640e-9 * 725)
    assert codec.ad_interval_for(5.0, 200) == 52  # 2 · 5 / 1500 / 200 / 640 ns = 52.08
    assert codec.range_scale_to_m(500) == 50.0
    assert codec.range_scale_to_m((1 << 14) | 100) == pytest.approx(10 * 0.3048)  # feet
    assert codec.m_to_range_scale(5.0) == 50
    assert codec.bin_spacing_from_range_scale(5.0, 200) == 0.025


def test_head_command_from_thesis_settings():
    s = SonarSettings()
    c = codec.head_command_from_settings(s)
    assert (c.left_limit, c.right_limit, c.step, c.n_bins, c.ad_interval, c.range_scale) == (
        2400, 4000, 16, 200, 52, 50)
    assert c.eight_bit and not c.continuous
    assert c.gain_ch1 == round(0.4 * 210)
    c4 = codec.head_command_from_settings(SonarSettings(eight_bit=False, continuous=True, n_bins=300,
                                                        ad_interval=40))
    assert not c4.eight_bit and c4.continuous and c4.ad_interval == 40 and c4.n_bins == 300
    with pytest.raises(ValueError, match="step"):
        codec.head_command_from_settings(SonarSettings(step_rad=2 * math.pi * 300 / 6400))


# --- parser fuzzing ----------------------------------------------------------------------
_TYPES = ["head", "alive", "version", "bbuser", "senddata", "reboot", "headcmd", "fpga"]


def _make(kind: str, rnd: np.random.Generator) -> Packet:
    if kind == "head":
        n = int(rnd.integers(1, 60))
        return codec.encode_head_data(bins=rnd.integers(0, 256, n), bearing=int(rnd.integers(0, 6400)),
                                      eight_bit=bool(rnd.integers(0, 2)))
    if kind == "alive":
        return codec.encode_alive(codec.Alive(0, int(rnd.integers(0, 2**32)), int(rnd.integers(0, 6400)),
                                              int(rnd.integers(0, 256))))
    if kind == "version":
        return codec.encode_version(codec.VersionData(1, 2, 3, 4, 5, 2))
    if kind == "bbuser":
        return codec.encode_bbuser(codec.BBUserData(rnd.integers(0, 256, 250, dtype=np.uint8).tobytes()))
    if kind == "senddata":
        return codec.encode_send_data(int(rnd.integers(0, 2**32)))
    if kind == "reboot":
        return codec.encode_simple(codec.mtReBoot)
    if kind == "headcmd":
        return codec.encode_head_command(codec.HeadCommand(n_bins=int(rnd.integers(1, 1500))))
    return codec.make_packet(codec.mtFpgaCalData, rnd.integers(0, 256, int(rnd.integers(0, 30)),
                                                               dtype=np.uint8).tobytes(),
                             tx_node=2, rx_node=255)


damage = st.tuples(st.sampled_from(["flip", "insert", "delete"]), st.floats(0, 1),
                   st.binary(min_size=1, max_size=40), st.integers(1, 30))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kinds=st.lists(st.sampled_from(_TYPES), min_size=1, max_size=25), seed=st.integers(0, 2**31),
       damages=st.lists(damage, max_size=6), truncate=st.floats(0.5, 1.0),
       chunk=st.integers(1, 700))
def test_parser_fuzz_recovers_untouched_packets(kinds, seed, damages, truncate, chunk):
    rnd = np.random.default_rng(seed)
    wires = [codec.encode_packet(_make(k, rnd)) for k in kinds]
    # Original stream with each packet's [start, end) span.
    spans, pos = [], 0
    for w in wires:
        spans.append((pos, pos + len(w)))
        pos += len(w)
    stream = bytearray(b"".join(wires))
    # Apply damage; ``origin[j]`` maps each byte of the damaged stream to its original index
    # (-1 for inserted bytes); ``touched`` collects damaged original packets.
    origin = list(range(len(stream)))
    touched_pos: set[int] = set()

    def span_of(o):
        return next(k for k, (a, b) in enumerate(spans) if a <= o < b)

    for op, where, blob, n in damages:
        if not stream:
            break
        j = min(int(where * len(stream)), len(stream) - 1)
        if op == "flip":
            stream[j] ^= blob[0] or 0xFF
            touched_pos.add(origin[j])
        elif op == "insert":
            stream[j:j] = blob
            origin[j:j] = [-1] * len(blob)
            # insertion inside a packet damages it; between packets it damages none
            if 0 < j and origin[j - 1] >= 0 and j + len(blob) < len(origin) and origin[j + len(blob)] >= 0:
                a, b = origin[j - 1], origin[j + len(blob)]
                if span_of(a) == span_of(b):
                    touched_pos.update((a, b))
        else:
            gone = origin[j:j + n]
            del stream[j:j + n]
            del origin[j:j + n]
            touched_pos.update(g for g in gone if g >= 0)
            # deleting the bytes next to a boundary can splice two packets: mark neighbours
            if j > 0 and origin[j - 1] >= 0:
                touched_pos.add(origin[j - 1])
            if j < len(origin) and origin[j] >= 0:
                touched_pos.add(origin[j])
    cut = int(truncate * len(stream))
    if cut < len(stream):
        touched_pos.update(o for o in origin[cut:] if o >= 0)
        del stream[cut:]
        del origin[cut:]

    def is_touched(a, b):
        return any(a <= t < b for t in touched_pos)

    parser = SeaNetParser()
    got = []
    data = bytes(stream)
    for k in range(0, len(data), chunk):
        got += parser.feed(data[k:k + chunk])
    got += parser.flush()

    got_wires = [codec.encode_packet(p) for p in got]
    originals = set(wires)
    # "False" packets: accepted by the parser but not among the originals (damage that
    # happens to frame). SeaNet has no checksum, so one of them may swallow the start of an
    # intact packet; that is the only way an untouched packet may go missing.
    false_spans = [(p.offset, p.offset + p.size) for p, gw in zip(got, got_wires) if gw not in originals]
    for (a, b), w in zip(spans, wires):
        if is_touched(a, b):
            continue
        start = origin.index(a)
        # an untouched packet is recovered, at the position it now has in the damaged stream
        ok = any(p.offset == start and gw == w for p, gw in zip(got, got_wires))
        if not ok:
            assert any(fa < start + len(w) and start < fb for fa, fb in false_spans), (
                f"lost untouched packet at original offset {a}")
    # accounting: every byte is in exactly one packet or one skipped run
    covered = sum(p.size for p in got) + parser.skipped_bytes
    assert covered == len(data) == parser.offset


def test_parser_rejects_packet_claiming_too_much():
    # A damaged header claiming a huge length must not hold up later packets for ever.
    wire = codec.encode_packet(codec.encode_simple(codec.mtReBoot))
    bogus = b"@FFFF\xff\xff" + b"\x00" * 6
    pkts, skipped = parse_stream(bogus + wire)
    assert [codec.encode_packet(p) for p in pkts] == [wire]
    assert skipped[0].reason == "length out of range"


def test_damaged_head_data_ending_on_line_feed_does_not_swallow_next():
    # Remove bytes from an mtHeadData so that its claimed end falls on a 0x0A inside the next
    # packet: the framing alone would accept it; the inner size fields reject it.
    bins = np.full(40, 7, np.uint8)
    hd = codec.encode_packet(codec.encode_head_data(bins=bins, bearing=3200))
    nxt = codec.encode_packet(codec.encode_head_data(bins=np.full(40, 0x0A, np.uint8), bearing=3216))
    damaged = hd[:20] + hd[70:]  # 50 bytes lost; the claimed end now lies in ``nxt``'s bins
    assert (damaged + nxt)[len(hd) - 1] == 0x0A
    pkts, _ = parse_stream(damaged + nxt)
    assert [codec.encode_packet(p) for p in pkts] == [nxt]
    pkts_loose, _ = parse_stream(damaged + nxt, check_types=False)
    # without the type checks the inner-packet rule still keeps ``nxt``
    assert [codec.encode_packet(p) for p in pkts_loose] == [nxt]


@pytest.mark.parametrize("kind", ["senddata", "reboot", "alive", "version", "head"])
def test_every_single_byte_damage_spares_the_next_packet(kind):
    # Exhaustive over positions: flip, delete or duplicate each byte of packet A; packet B
    # right after it is always recovered (a parser that skips more than one byte after a
    # bad '@', or splits on line feeds, fails this).
    rnd = np.random.default_rng(5)
    a = codec.encode_packet(_make(kind, rnd))
    b = codec.encode_packet(codec.encode_head_data(bins=np.array([0x40, 0x0A] * 20, np.uint8), bearing=3300))
    for k in range(len(a)):
        for damaged in (a[:k] + bytes([a[k] ^ 0x5A]) + a[k + 1:], a[:k] + a[k + 1:], a[:k + 1] + a[k:]):
            pkts, _ = parse_stream(damaged + b)
            assert codec.encode_packet(pkts[-1]) == b and pkts[-1].offset == len(damaged), (kind, k)


@pytest.mark.parametrize("bad", [dict(range_m=0.0), dict(n_bins=0), dict(n_bins=2000), dict(gain=1.5),
                                 dict(step_rad=0.0), dict(ad_interval=0), dict(sound_speed_mps=-1.0)])
def test_settings_validation(bad):
    with pytest.raises(ValueError, match="SonarSettings"):
        SonarSettings(**bad)


def test_public_protocol_names():
    # The names the README and the other sonar modules rely on.
    import fishtrack.sonar as sonar

    for name in ["SonarPing", "SeaNetParser", "Packet", "read_v4log", "write_v4log", "read_capture",
                 "CaptureWriter", "read_udphub_csv", "open_pings", "MicronDriver", "MicronEmulator",
                 "head_data_to_ping", "PingList"]:
        assert hasattr(sonar, name), name
    assert sonar.SeaNetParser().feed(b"") == []
    import inspect

    assert list(inspect.signature(codec.head_data_to_ping).parameters) == ["packet", "time_s", "sound_speed"]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=60), st.sampled_from([b"@", b"@0008", b"\x08\x00", b"\n",
                                                                  b"@000C\x0c\x00\xff\x02\x07"])),
                max_size=60),
       st.integers(1, 50))
def test_parser_never_raises_on_garbage(parts, chunk):
    data = b"".join(parts)
    p = SeaNetParser()
    got = []
    for k in range(0, len(data), chunk):
        got += p.feed(data[k:k + chunk])
    got += p.flush()
    assert sum(q.size for q in got) + p.skipped_bytes == len(data)
    for q in got:  # whatever it accepts is a well-formed packet at the offset it reports
        assert codec.decode_packet(data[q.offset:q.offset + q.size]) == q._replace(offset=-1)


def test_parser_header_rules_are_the_codecs(monkeypatch):
    # One definition of the header rules: the parser must apply codec.header_problem, so a
    # rule added there (here: tx node 0x99 is refused) takes effect in the parser too. An
    # inline copy in the parser would accept the packet.
    wire = codec.encode_packet(codec.make_packet(codec.mtReBoot, tx_node=0x99, rx_node=2))
    assert parse_stream(wire)[0] != []
    original = codec.header_problem

    def stricter(buf, i, max_length=0xFFFF):
        if buf[i + 7] == 0x99:
            return 0, "test rule: tx node 0x99"
        return original(buf, i, max_length)

    monkeypatch.setattr(codec, "header_problem", stricter)
    pkts, skipped = parse_stream(wire)
    assert pkts == [] and skipped[0].reason == "test rule: tx node 0x99"
    with pytest.raises(ValueError, match="test rule"):
        codec.decode_packet(wire)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 12), st.integers(0, 255))
def test_parser_and_decode_packet_agree_on_headers(k, value):
    # A header with one byte set to anything (and the '@' kept): the parser's reason for
    # rejecting it is decode_packet's, word for word; a header both accept gives one packet.
    good = bytearray(codec.encode_packet(codec.encode_send_data(0x01020304)))
    good[k] = value
    good[0] = 0x40
    wire = bytes(good)
    pkts, skipped = parse_stream(wire, check_types=False)
    try:
        want = codec.decode_packet(wire, offset=0)
    except ValueError as err:
        assert pkts == [] and skipped and str(err).endswith(skipped[0].reason)
    else:
        # (compared as packets: lower-case length digits are accepted, re-encoding writes
        # upper case)
        assert pkts == [want]


@pytest.mark.parametrize("tail", [b"@", b"@0", b"@00", b"@0000", b"@@@@@@@@@@@@", b"@1", b"@3"])
def test_packet_is_delivered_at_once_whatever_its_last_bytes(tail):
    # A live line is request/response: a reply must come out of feed() as soon as its line
    # feed arrives, even with '@' bytes near its end (a parser that waits to see whether an
    # inner packet starts there would hold it until the next reply).
    bins = np.frombuffer((b"\x05" * 30 + tail)[-30:], np.uint8)
    wire = codec.encode_packet(codec.encode_head_data(bins=bins, bearing=3200))
    p = SeaNetParser()
    assert [codec.encode_packet(q) for q in p.feed(wire)] == [wire]


def test_protocol_modules_have_no_import_cycle():
    # Every import between the protocol modules, lazy ones inside functions included (a lazy
    # import hides a cycle from the interpreter, not from the design).
    import ast
    import pathlib

    pkg = pathlib.Path(codec.__file__).parent
    mine = {"codec", "parser", "ping", "pinglist", "capture", "v4log", "driver", "emulator"}  # the CLI is fishtrack.cli.sonar now (tests/test_import_graph.py)
    graph = {}
    for name in mine:
        deps = set()
        for node in ast.walk(ast.parse((pkg / f"{name}.py").read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    deps.add(node.module.split(".")[0])
                else:
                    deps.update(a.name for a in node.names)
        graph[name] = deps & mine
    assert "capture" in graph["v4log"] or "pinglist" in graph["v4log"]  # the parse sees imports

    def cycle_from(start, node, path):
        for nxt in graph[node]:
            if nxt == start:
                return path + [nxt]
            if nxt not in path:
                found = cycle_from(start, nxt, path + [nxt])
                if found:
                    return found
        return None

    for name in sorted(mine):
        cyc = cycle_from(name, name, [name])
        assert cyc is None, " -> ".join(cyc)
