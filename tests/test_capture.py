"""Our .ftsonar capture files: write-as-you-go, re-parsing, truncation, corruption, dispatch."""

import struct
import warnings
import zlib

import numpy as np
import pytest

from fishtrack.sonar import CaptureWriter, codec, open_pings, read_capture, read_capture_records
from fishtrack.sonar.capture import FTSONAR_MAGIC, RX, TX, read_udphub_csv


def _packets(n=10, n_bins=50):
    rng = np.random.default_rng(3)
    return [codec.encode_packet(codec.encode_head_data(bins=rng.integers(0, 256, n_bins),
                                                       bearing=2400 + 16 * k)) for k in range(n)]


def _write(path, wires, chunk=37):
    stream = b"".join(wires)
    with CaptureWriter(path, {"settings": {"sound_speed_mps": 1480.0}}) as w:
        w.write(100.0, TX, codec.encode_packet(codec.encode_send_data(0)))
        for k in range(0, len(stream), chunk):
            w.write(100.0 + k / 1000.0, RX, stream[k:k + chunk])
    return stream


def test_write_and_read(tmp_path):
    wires = _packets()
    path = tmp_path / "a.ftsonar"
    stream = _write(path, wires)
    pings = read_capture(path)
    assert len(pings) == 10 and pings.truncated_at is None
    assert [codec.encode_packet(p) for _, p in pings.packets] == wires
    # each packet is timed by the read that completed it
    for (t, p) in pings.packets:
        end = p.offset + p.size  # stream offset one past its last byte
        k = (end - 1) // 37 * 37
        assert t == pytest.approx(100.0 + k / 1000.0)
    # the sound speed stored with the settings sets the bin spacing
    assert pings[0].bin_spacing_m == pytest.approx(52 * 640e-9 * 1480.0 / 2)
    c = read_capture_records(path)
    assert c.meta["format"] == 2 and c.records[0].direction == TX
    assert b"".join(r.data for r in c.records if r.direction == RX) == stream
    assert len(open_pings(path)) == 10


def test_records_are_on_disk_before_close(tmp_path):
    # Nothing is held in a buffer: a reader sees each record as soon as write() returns.
    path = tmp_path / "live.ftsonar"
    w = CaptureWriter(path)
    wire = _packets(1)[0]
    w.write(1.0, RX, wire)
    assert len(read_capture(path)) == 1
    w.write(2.0, RX, wire)
    assert len(read_capture(path)) == 2
    w.close()


@pytest.mark.parametrize("cut_back", [1, 5, 17, 18, 30])
def test_truncated_file_keeps_complete_records(tmp_path, cut_back):
    wires = _packets(4)
    path = tmp_path / "t.ftsonar"
    with CaptureWriter(path) as w:
        for k, wire in enumerate(wires):
            w.write(float(k), RX, wire)
    raw = path.read_bytes()
    last = len(raw) - (17 + len(wires[-1]))  # offset of the last record
    (tmp_path / "cut.ftsonar").write_bytes(raw[:-cut_back])
    pings = read_capture(tmp_path / "cut.ftsonar")
    assert len(pings) == 3
    assert pings.truncated_at == last
    assert [codec.encode_packet(p) for _, p in pings.packets] == wires[:3]


def test_packet_cut_by_a_pulled_cable(tmp_path):
    # The line died in the middle of a packet: the file is complete, the stream is not.
    wires = _packets(3)
    path = tmp_path / "p.ftsonar"
    with CaptureWriter(path) as w:
        w.write(0.0, RX, wires[0] + wires[1] + wires[2][:20])
    pings = read_capture(path)
    assert len(pings) == 2 and pings.truncated_at is None
    assert pings.skipped[-1].reason == "truncated"


def _two_records(tmp_path):
    path = tmp_path / "c.ftsonar"
    with CaptureWriter(path) as w:
        w.write(0.0, RX, b"hello")
        w.write(0.0, RX, b"world")
    raw = bytearray(path.read_bytes())
    return raw, len(raw) - 17 - 5  # the file, the second record's offset


def test_bad_crc_or_direction_costs_only_that_record(tmp_path):
    raw, second = _two_records(tmp_path)
    bad = raw.copy()
    bad[-1] ^= 0xFF
    (tmp_path / "crc.ftsonar").write_bytes(bytes(bad))
    with pytest.warns(UserWarning, match=rf"crc\.ftsonar.*offset {second}.*CRC mismatch.*1 good records kept"):
        c = read_capture_records(tmp_path / "crc.ftsonar")
    assert [r.data for r in c.records] == [b"hello"]
    assert c.problems == [(second, 22, "CRC mismatch")]
    bad = raw.copy()
    bad[second + 8] = 7  # direction byte
    (tmp_path / "dir.ftsonar").write_bytes(bytes(bad))
    with pytest.warns(UserWarning, match=rf"offset {second}.*direction 7"):
        c = read_capture_records(tmp_path / "dir.ftsonar")
    assert [r.data for r in c.records] == [b"hello"]


def test_not_a_capture_or_damaged_header(tmp_path):
    raw, _ = _two_records(tmp_path)
    (tmp_path / "magic.ftsonar").write_bytes(b"NOTSONAR" + bytes(raw[8:]))
    with pytest.raises(ValueError, match="not a .ftsonar"):
        read_capture(tmp_path / "magic.ftsonar")
    (tmp_path / "head.ftsonar").write_bytes(FTSONAR_MAGIC + struct.pack("<I", 1000) + b"{}")
    with pytest.warns(UserWarning, match="header JSON"):
        c = read_capture_records(tmp_path / "head.ftsonar")
    assert c.meta == {} and c.records == []
    # a damaged JSON length: the records are still found, and the JSON with them
    bad = raw.copy()
    bad[10] ^= 0x40
    (tmp_path / "len.ftsonar").write_bytes(bytes(bad))
    with pytest.warns(UserWarning, match="offset 8"):
        c = read_capture_records(tmp_path / "len.ftsonar")
    assert [r.data for r in c.records] == [b"hello", b"world"] and c.meta["format"] == 2


def _capture_with_packets(tmp_path, n=12):
    wires = _packets(n)
    path = tmp_path / "k.ftsonar"
    with CaptureWriter(path, {"settings": {"sound_speed_mps": 1500.0}}) as w:
        for k, wire in enumerate(wires):
            w.write(100.0 + k, RX, wire)  # one packet a record
    return path, wires


def test_every_flipped_bit_keeps_every_undamaged_record(tmp_path):
    path, wires = _capture_with_packets(tmp_path)
    raw = path.read_bytes()
    good = read_capture_records(path)
    spans = [(r.offset, r.offset + 17 + len(r.data)) for r in good.records]
    rng = np.random.default_rng(8)
    for bit in rng.choice(len(raw) * 8, 250, replace=False):
        pos = int(bit) // 8
        bad = bytearray(raw)
        bad[pos] ^= 1 << (int(bit) % 8)
        p = tmp_path / "flip.ftsonar"
        p.write_bytes(bytes(bad))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = read_capture_records(p)
            pings = read_capture(p)
        hit = [k for k, (a, b) in enumerate(spans) if a <= pos < b]
        want = [r for k, r in enumerate(good.records) if k not in hit]
        assert [(r.offset, r.data, r.time_s) for r in c.records] == [(r.offset, r.data, r.time_s) for r in want], pos
        if hit:
            assert [q[0] for q in c.problems] == [spans[hit[0]][0]], pos
        assert len(pings) == len(wires) - len(hit), pos


def test_appended_garbage_keeps_every_record(tmp_path):
    path, wires = _capture_with_packets(tmp_path)
    raw = path.read_bytes()
    rng = np.random.default_rng(9)
    for junk in (rng.integers(0, 256, 1000, dtype=np.uint8).tobytes(), b"\0" * 1000):
        p = tmp_path / "junk.ftsonar"
        p.write_bytes(raw + junk)
        with pytest.warns(UserWarning, match=rf"offset {len(raw)}"):
            pings = read_capture(p)
        assert [codec.encode_packet(q) for _, q in pings.packets] == wires
        assert pings.problems == [(len(raw), 1000, pings.problems[0][2])]


def test_format_1_files_still_read(tmp_path):
    # Format 1 (CRC of the data only), laid out with struct.
    wire = _packets(1)[0]
    js = b'{"format": 1}'
    raw = FTSONAR_MAGIC + struct.pack("<I", len(js)) + js + struct.pack("<dBII", 5.5, RX, len(wire),
                                                                          zlib.crc32(wire)) + wire
    (tmp_path / "f1.ftsonar").write_bytes(raw)
    pings = read_capture(tmp_path / "f1.ftsonar")
    assert len(pings) == 1 and pings[0].time_s == 5.5 and pings.problems == []


def test_record_layout_by_hand(tmp_path):
    # A format-2 file assembled with struct from the documented layout reads back, and the
    # writer's bytes are exactly that layout.
    wire = _packets(1)[0]
    js = b'{"format": 2}'
    head13 = struct.pack("<dBI", 5.5, RX, len(wire))
    raw = (FTSONAR_MAGIC + struct.pack("<I", len(js)) + js + head13
           + struct.pack("<I", zlib.crc32(head13 + wire)) + wire)
    (tmp_path / "h.ftsonar").write_bytes(raw)
    pings = read_capture(tmp_path / "h.ftsonar")
    assert len(pings) == 1 and pings[0].time_s == 5.5
    with CaptureWriter(tmp_path / "w.ftsonar", {}) as w:
        w.write(5.5, RX, wire)
    written = (tmp_path / "w.ftsonar").read_bytes()
    (jl,) = struct.unpack_from("<I", written, 8)
    assert written[12 + jl:] == raw[12 + len(js):]


def test_udphub_reader_errors(tmp_path):
    p = tmp_path / "u.csv"
    p.write_text("2017.11.02 08.58.46.723;10.3.0.40;4002;40 30 30\n"
                 "2017.11.02 08.58.46.800;10.3.0.40;13102;41 42\n"
                 "2017.11.02 08.58.46.900;10.3.0.40;4002;ZZ\n")
    with pytest.raises(ValueError, match=r"u\.csv: line 3 \(byte offset \d+\)"):
        read_udphub_csv(p)
    p.write_text("2017.11.02 08.58.46.723;10.3.0.40;4002;40 30 30\n"
                 "2017.11.02 08.58.46.800;10.3.0.40;13102;41 42\n")
    s = read_udphub_csv(p)
    assert s.data == b"@00" and list(s.chunk_offsets) == [0]
    assert s.chunk_times[0] == pytest.approx(1509613126.723)


def test_open_pings_rejects_unknown(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match=r"x\.bin: not a recognised sonar capture"):
        open_pings(p)
