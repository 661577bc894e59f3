"""Our .ftsonar capture files: write-as-you-go, re-parsing, truncation, corruption, dispatch."""

import struct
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
    assert c.meta["format"] == 1 and c.records[0].direction == TX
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


def test_corrupt_files_name_offset(tmp_path):
    path = tmp_path / "c.ftsonar"
    with CaptureWriter(path) as w:
        w.write(0.0, RX, b"hello")
        w.write(0.0, RX, b"world")
    raw = bytearray(path.read_bytes())
    second = len(raw) - 17 - 5
    bad = raw.copy()
    bad[-1] ^= 0xFF
    (tmp_path / "crc.ftsonar").write_bytes(bytes(bad))
    with pytest.raises(ValueError, match=rf"crc\.ftsonar.*offset {second}.*CRC"):
        read_capture(tmp_path / "crc.ftsonar")
    bad = raw.copy()
    bad[second + 8] = 7  # direction byte
    (tmp_path / "dir.ftsonar").write_bytes(bytes(bad))
    with pytest.raises(ValueError, match=rf"offset {second}.*direction 7"):
        read_capture(tmp_path / "dir.ftsonar")
    (tmp_path / "magic.ftsonar").write_bytes(b"NOTSONAR" + bytes(raw[8:]))
    with pytest.raises(ValueError, match="not a .ftsonar"):
        read_capture(tmp_path / "magic.ftsonar")
    (tmp_path / "head.ftsonar").write_bytes(FTSONAR_MAGIC + struct.pack("<I", 1000) + b"{}")
    with pytest.raises(ValueError, match="header JSON"):
        read_capture(tmp_path / "head.ftsonar")


def test_record_layout_by_hand(tmp_path):
    # A file assembled with struct from the documented layout reads back.
    wire = _packets(1)[0]
    js = b'{"format": 1}'
    raw = FTSONAR_MAGIC + struct.pack("<I", len(js)) + js + struct.pack("<dBII", 5.5, RX, len(wire),
                                                                          zlib.crc32(wire)) + wire
    (tmp_path / "h.ftsonar").write_bytes(raw)
    pings = read_capture(tmp_path / "h.ftsonar")
    assert len(pings) == 1 and pings[0].time_s == 5.5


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
