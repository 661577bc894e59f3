"""SeaNet .V4LOG reader and writer: a header and records built by hand from the layout in
the SeaNet V4 layout, round trips through our writer, truncation and bad files."""

import struct

import numpy as np
import pytest

from fishtrack.sonar import codec, open_pings, read_v4log, write_v4log
from fishtrack.sonar.v4log import OLE_EPOCH_UNIX, read_v4log_packets

# 2017-11-02 09:00:00 UTC as an OLE date: days since 1899-12-30.
T0_UNIX = 1509613200.0
T0_OLE = (T0_UNIX - OLE_EPOCH_UNIX) / 86400.0


def test_ole_epoch():
    import datetime

    epoch = datetime.datetime(1899, 12, 30, tzinfo=datetime.timezone.utc).timestamp()
    assert OLE_EPOCH_UNIX == epoch
    assert T0_OLE == pytest.approx(43041.375)  # 2017-11-02 09:00 in Excel/OLE days


def _hand_built_file(tmp_path, n_bins=12):
    """A V4LOG written with struct, straight from the spec (not with write_v4log)."""
    bins = (np.arange(n_bins) * 20).astype(np.uint8)
    # mtHeadData body from offset 7 on, minus the byte-count byte and the line feed:
    # tx 2, rx 255, type 2, seq 0x80, node 2, then the parameter block (offsets 13–43).
    size = 45 + n_bins
    params = struct.pack("<HBBBHHIBHBBHHHHBHH", size - 14, 0x11, 0x10, 0, 0x238D, 50, 0, 84, 115,
                         38, 8, 0, 52, 2400, 4000, 16, 3216, n_bins)
    content = bytes([2, 255, 2, 0x80, 2]) + params + bins.tobytes()
    alive = bytes([2, 255, 4, 0x80, 2]) + struct.pack("<BIHB", 0, 1000, 3200, 0x48)
    recs = b""
    for k, c in enumerate([alive, content, content]):
        recs += struct.pack("<Hd", len(c), T0_OLE + k * 0.5 / 86400) + c
    header = b"SeaNetV4 Log File V1".ljust(32, b"\0") + struct.pack(
        "<8I2d", 1, 0, 80, 3, 0, 0, 0, 0, T0_OLE, T0_OLE + 1 / 86400)
    assert len(header) == 80
    path = tmp_path / "hand.V4LOG"
    path.write_bytes(header + recs)
    return path, bins


def test_hand_built_file(tmp_path):
    path, bins = _hand_built_file(tmp_path)
    pings = read_v4log(path)
    assert len(pings) == 2 and pings.truncated_at is None
    p = pings[0]
    np.testing.assert_array_equal(p.bins, bins)
    assert p.time_s == pytest.approx(T0_UNIX + 0.5, abs=1e-4)
    assert p.bearing_rad == pytest.approx(16 * 2 * np.pi / 6400)
    assert p.bin_spacing_m == pytest.approx(52 * 640e-9 * 750)
    assert p.range_scale_m == 5.0
    assert pings.meta["n_records"] == 3
    assert pings.meta["open_time_unix"] == pytest.approx(T0_UNIX, abs=1e-4)
    # the alive record is kept among the packets
    assert [pk.type for _, pk in pings.packets] == [codec.mtAlive, codec.mtHeadData, codec.mtHeadData]
    assert codec.decode_alive(pings.packets[0][1]).no_params
    assert len(open_pings(path)) == 2  # dispatch by signature


def test_roundtrip_through_writer(tmp_path):
    rng = np.random.default_rng(0)
    pkts = []
    for k in range(20):
        pkts.append((T0_UNIX + 0.04 * k, codec.encode_head_data(
            bins=rng.integers(0, 256, 100), bearing=2400 + 16 * k, eight_bit=bool(k % 2 == 0))))
    pkts.insert(3, (T0_UNIX + 0.1, codec.encode_alive(codec.Alive(0, 5, 3200, 0x80))))
    path = tmp_path / "rt.V4LOG"
    assert write_v4log(path, pkts) == 21
    header, got, trunc = read_v4log_packets(path)
    assert trunc is None and len(got) == 21
    for (t, p), (t2, p2) in zip(pkts, got):
        assert t2 == pytest.approx(t, abs=1e-5)
        assert (p2.type, p2.tx_node, p2.rx_node, p2.payload) == (p.type, p.tx_node, p.rx_node, p.payload)
    pings = read_v4log(path)
    assert len(pings) == 20
    want = [codec.decode_head_data(p).bins for _, p in pkts if p.type == codec.mtHeadData]
    for a, b in zip(pings, want):
        np.testing.assert_array_equal(a.bins, b)


def test_truncated_file_keeps_complete_records(tmp_path):
    path, _ = _hand_built_file(tmp_path)
    raw = path.read_bytes()
    cut = tmp_path / "cut.V4LOG"
    cut.write_bytes(raw[:-5])
    pings = read_v4log(cut)
    assert len(pings) == 1
    # header 80 + alive record (10 + 13) + head-data record (10 + 5 + 31 + 12): third record
    assert pings.truncated_at == 80 + 23 + 58


def test_bad_files(tmp_path):
    p = tmp_path / "x.V4LOG"
    p.write_bytes(b"NotSeaNet".ljust(80, b"\0"))
    with pytest.raises(ValueError, match=r"x\.V4LOG.*signature.*offset 0"):
        read_v4log(p)
    p.write_bytes(b"SeaNetV4")
    with pytest.raises(ValueError, match="shorter than the 80-byte"):
        read_v4log(p)
    path, _ = _hand_built_file(tmp_path)
    raw = bytearray(path.read_bytes())
    raw[80:82] = struct.pack("<H", 2)  # first record claims 2 packet bytes
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="record at byte offset 80"):
        read_v4log(path)


def test_unfinalised_header_reads_all_records(tmp_path):
    path, _ = _hand_built_file(tmp_path)
    raw = bytearray(path.read_bytes())
    raw[44:48] = struct.pack("<I", 0)  # number of records never written
    path.write_bytes(bytes(raw))
    pings = read_v4log(path)
    assert len(pings) == 2 and pings.truncated_at is None
