"""SeaNet .V4LOG reader and writer.

References: the real log in shared/data/seanet (figures from an independent decoder, in its
README); files laid out by hand with struct from the documented layout; the writer's output
parsed back here with struct, not with our reader."""

import datetime
import pathlib
import struct
import warnings

import numpy as np
import pytest

from fishtrack.sonar import codec, open_pings, read_v4log, write_v4log
from fishtrack.sonar.v4log import OLE_EPOCH_UNIX, read_v4log_file, read_v4log_packets

REAL_V4LOG = (pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "seanet"
              / "micron_v4log_first12.V4LOG")

# 2017-11-02 09:00:00 UTC as an OLE date: days since 1899-12-30.
T0_UNIX = 1509613200.0
T0_OLE = (T0_UNIX - OLE_EPOCH_UNIX) / 86400.0


@pytest.fixture(scope="module")
def real_path():
    if not REAL_V4LOG.exists():
        pytest.skip(f"field data not present: {REAL_V4LOG} (shared/ lies beside the clone in CI only)")
    return REAL_V4LOG


# ----------------------------------------------------------------------------- the real log
def test_real_header_and_registry(real_path):
    with pytest.warns(UserWarning, match=r"truncated.*announces 468 records.*holds 12"):
        c = read_v4log_file(real_path)
    h = c.header
    assert h.signature == "SeaNetV4 Log File V1"
    assert (h.version, h.registry_offset, h.data_offset, h.n_records) == (16, 80, 61_435, 468)
    assert (h.config_offset, h.extra_offset, h.index_offset, h.check_offset) == (383_419, 383_710, 383_710, 385_582)
    assert h.open_time_days == pytest.approx(38494.6208, abs=1e-4)
    assert h.close_time_days == pytest.approx(38494.6214, abs=1e-4)
    # "the logging PC's clock said May 2005": 38494 days after 1899-12-30 is 2005-05-22
    assert h.open_time.date() == datetime.date(2005, 5, 22) and h.open_time < h.close_time
    assert isinstance(h.open_time, datetime.datetime)
    assert c.registry_text.startswith("REGEDIT4")
    assert len(c.registry_text) == 61_435 - 80
    assert "[HKEY_LOCAL_MACHINE\\SOFTWARE\\SystemTechnologies\\SeaNet]" in c.registry_text
    assert c.truncated and c.truncated_at == 69_691 and c.records_expected == 468
    assert c.problems == []


def test_real_records(real_path):
    with pytest.warns(UserWarning, match="truncated"):
        c = read_v4log_file(real_path)
    assert len(c.records) == 12
    assert [r.offset for r in c.records] == [61_435 + 688 * k for k in range(12)]
    assert {r.length for r in c.records} == {688}
    assert c.records[0].time_days == 38494.620369097225
    assert c.records[0].time_s == pytest.approx(OLE_EPOCH_UNIX + 38494.620369097225 * 86400, abs=1e-6)
    for r in c.records:
        p = r.packet
        assert (p.tx_node, p.rx_node, p.type) == (2, 255, codec.mtHeadData)
        assert len(p.payload) + 5 == 678  # the packet bytes a record holds
    hd = [codec.decode_head_data(r.packet) for r in c.records]
    assert [h.bearing for h in hd] == [3328, 3392, 3456, 3520, 3584, 3648, 3712, 3776, 3840, 3904, 3968, 3968]
    assert [int(h.bins.max()) for h in hd] == [170, 171, 172, 170, 165, 167, 171, 168, 170, 168, 173, 173]
    assert [int(h.bins.astype(np.int64).sum()) for h in hd] == [16_553, 19_005, 21_444, 22_704, 23_169, 23_665,
                                                               25_115, 25_874, 23_999, 22_367, 21_665, 22_883]
    for h in hd:
        assert h.eight_bit and h.bins.shape == (642,)
        assert h.range_m == 10.0
        assert (h.left_limit, h.right_limit, h.step) == (2400, 4000, 64)


def test_real_pings(real_path):
    with pytest.warns(UserWarning, match="truncated"):
        pings = read_v4log(real_path)
    assert len(pings) == 12 and pings.truncated and pings.records_expected == 468
    assert pings.truncated_at == 69_691
    p = pings[0]
    assert p.bins.shape == (642,) and p.range_scale_m == 10.0
    assert p.bin_spacing_m == pytest.approx(0.01584, abs=1e-5)  # 1.584 cm at 1500 m/s
    assert p.left_limit_rad == pytest.approx(-np.pi / 4) and p.right_limit_rad == pytest.approx(np.pi / 4)
    assert p.step_rad == pytest.approx(64 * 2 * np.pi / 6400)
    assert p.bearing_rad == pytest.approx((3328 - 3200) * 2 * np.pi / 6400)
    assert pings.meta["registry"].startswith("REGEDIT4") and pings.meta["version"] == 16
    with pytest.warns(UserWarning, match="truncated"):
        assert len(open_pings(real_path)) == 12


def test_real_log_cut_inside_a_record(real_path, tmp_path):
    raw = real_path.read_bytes()
    cut = tmp_path / "cut.V4LOG"
    cut.write_bytes(raw[:61_435 + 688 * 5 + 300])
    with pytest.warns(UserWarning, match="truncated"):
        pings = read_v4log(cut)
    assert len(pings) == 5 and pings.truncated_at == 61_435 + 688 * 5


def test_real_log_damaged_record_resyncs(real_path, tmp_path):
    raw = bytearray(real_path.read_bytes())
    third = 61_435 + 688 * 2
    raw[third:third + 2] = struct.pack("<H", 9000)  # a damaged length field
    bad = tmp_path / "bad.V4LOG"
    bad.write_bytes(bytes(raw))
    with pytest.warns(UserWarning) as rec:
        c = read_v4log_file(bad)
    assert any("damaged record" in str(w.message) and f"offset {third}" in str(w.message) for w in rec)
    assert [r.offset for r in c.records] == [61_435 + 688 * k for k in range(12) if k != 2]
    assert c.problems == [(third, 688, "record length runs past the data")]


# ----------------------------------------------------------------------------- laid out by hand
def _head_data_content(bins_bytes, *, eight_bit=True, bearing=3216):
    """mtHeadData from its byte 7 on, minus byte count and line feed, laid out with struct."""
    size = 45 + len(bins_bytes)  # wire size: '@'…offset 44 then data, then LF
    status = 0x10 if eight_bit else 0x00  # head status bit 4: 8-bit data
    hd_ctrl = 0x238D if eight_bit else 0x238C  # HdCtrl bit 0: 8-bit data
    params = struct.pack("<HBBBHHIBHBBHHHHBHH", size - 14, 0x11, status, 0, hd_ctrl, 50, 0, 84, 115,
                         38, 8, 0, 52, 2400, 4000, 16, bearing, len(bins_bytes))
    return bytes([2, 255, 2, 0x80, 2]) + params + bytes(bins_bytes)


def _hand_built_file(tmp_path, contents, *, n_records=None, name="hand.V4LOG"):
    """A V4LOG written with struct, straight from the layout (record length = whole record)."""
    registry = b"REGEDIT4\r\n\r\n[HKEY_LOCAL_MACHINE\\SOFTWARE\\SystemTechnologies\\SeaNet]\r\n"
    recs = b""
    for k, c in enumerate(contents):
        recs += struct.pack("<Hd", len(c) + 10, T0_OLE + k * 0.5 / 86400) + c
    data_offset = 80 + len(registry)
    end = data_offset + len(recs)
    header = b"SeaNetV4 Log File V1".ljust(31, b" ") + b"\x1a" + struct.pack(
        "<8I2d", 16, 80, data_offset, len(contents) if n_records is None else n_records,
        end, end, end, end, T0_OLE, T0_OLE + 1 / 86400)
    assert len(header) == 80
    path = tmp_path / name
    path.write_bytes(header + registry + recs)
    return path, data_offset


def test_hand_built_file(tmp_path):
    bins = (np.arange(12) * 20).astype(np.uint8)
    alive = bytes([2, 255, 4, 0x80, 2]) + struct.pack("<BIHB", 0, 1000, 3200, 0x48)
    content = _head_data_content(bins.tobytes())
    path, data_offset = _hand_built_file(tmp_path, [alive, content, content])
    pings = read_v4log(path)
    assert len(pings) == 2 and not pings.truncated
    p = pings[0]
    np.testing.assert_array_equal(p.bins, bins)
    assert p.time_s == pytest.approx(T0_UNIX + 0.5, abs=1e-4)
    assert p.bearing_rad == pytest.approx(16 * 2 * np.pi / 6400)
    assert p.bin_spacing_m == pytest.approx(52 * 640e-9 * 750)
    assert p.range_scale_m == 5.0
    assert p.offset == data_offset + len(alive) + 10  # the record's file offset
    assert pings.meta["n_records"] == 3 and pings.meta["registry"].startswith("REGEDIT4")
    assert pings.meta["open_time_unix"] == pytest.approx(T0_UNIX, abs=1e-4)
    assert [pk.type for _, pk in pings.packets] == [codec.mtAlive, codec.mtHeadData, codec.mtHeadData]
    assert codec.decode_alive(pings.packets[0][1]).no_params
    assert len(open_pings(path)) == 2  # dispatch by signature


def test_four_bit_log(tmp_path):
    # 4-bit bins, two a byte, low nibble first (each value 0–15 scaled ×17 to 0–255).
    data = bytes([0x21, 0x43, 0xF0, 0x0E])
    want = np.array([1, 2, 3, 4, 0, 15, 14, 0]) * 17
    path, _ = _hand_built_file(tmp_path, [_head_data_content(data, eight_bit=False)])
    (p,) = read_v4log(path)
    np.testing.assert_array_equal(p.bins, want)
    assert not p.hd_ctrl & codec.HdCtrl.ADC8ON


def test_header_count_larger_than_file(tmp_path):
    content = _head_data_content(bytes(range(20)))
    path, data_offset = _hand_built_file(tmp_path, [content] * 3, n_records=10)
    with pytest.warns(UserWarning, match=r"announces 10 records.*holds 3"):
        pings = read_v4log(path)
    assert len(pings) == 3 and pings.records_expected == 10
    assert pings.truncated_at == data_offset + 3 * (len(content) + 10)


def test_unfinalised_header_reads_all_records(tmp_path):
    content = _head_data_content(bytes(range(20)))
    path, _ = _hand_built_file(tmp_path, [content] * 3, n_records=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pings = read_v4log(path)
    assert len(pings) == 3 and not pings.truncated and pings.records_expected is None


def test_bad_files(tmp_path):
    p = tmp_path / "x.V4LOG"
    p.write_bytes(b"NotSeaNet".ljust(80, b"\0"))
    with pytest.raises(ValueError, match=r"x\.V4LOG.*signature.*offset 0"):
        read_v4log(p)
    p.write_bytes(b"SeaNetV4")
    with pytest.raises(ValueError, match="shorter than the 80-byte"):
        read_v4log(p)


# ----------------------------------------------------------------------------- the writer
def _parse_independently(raw):
    """The layout, parsed with struct (not our reader): header fields, registry, records."""
    sig, *u32, t_open, t_close = struct.unpack_from("<32s8I2d", raw, 0)
    version, reg_off, data_off, n_rec = u32[:4]
    records = []
    pos = data_off
    for _ in range(n_rec):
        length, days = struct.unpack_from("<Hd", raw, pos)
        records.append((pos, length, days, raw[pos + 10:pos + length]))
        pos += length
    return sig, version, reg_off, data_off, n_rec, u32[4:], (t_open, t_close), raw[reg_off:data_off], records, pos


def test_writer_output_parsed_with_struct(tmp_path):
    rng = np.random.default_rng(0)
    pkts = []
    for k in range(6):
        bins = rng.integers(0, 256, 30 + k)
        pkts.append((T0_UNIX + 0.04 * k, codec.encode_head_data(bins=bins, bearing=2400 + 16 * k)))
    pkts.insert(2, (T0_UNIX + 0.05, codec.encode_alive(codec.Alive(0, 5, 3200, 0x80))))
    path = tmp_path / "w.V4LOG"
    assert write_v4log(path, pkts, registry_text="REGEDIT4\r\n") == 7
    raw = path.read_bytes()
    sig, version, reg_off, data_off, n_rec, sections, times, registry, records, end = _parse_independently(raw)
    assert sig == b"SeaNetV4 Log File V1" + b" " * 11 + b"\x1a"
    assert (version, reg_off, data_off, n_rec) == (16, 80, 90, 7)
    assert registry == b"REGEDIT4\r\n"
    assert end == len(raw) and all(s == len(raw) for s in sections)
    assert times[0] == pytest.approx(T0_OLE) and times[1] == pytest.approx(T0_OLE + 0.2 / 86400)
    for (t, p), (off, length, days, body) in zip(pkts, records):
        wire = codec.encode_packet(p)
        # the record length counts its own 10-byte prefix; the packet from byte 7 without
        # the byte-count byte and the line feed
        assert length == 10 + len(wire) - 9
        assert body == wire[7:9] + wire[10:-1]
        assert days == pytest.approx((t - OLE_EPOCH_UNIX) / 86400.0, abs=1e-10)
    # and our reader takes it back
    header, got, trunc = read_v4log_packets(path)
    assert trunc is None and [(p.type, p.payload) for _, p in got] == [(p.type, p.payload) for _, p in pkts]


def test_writer_round_trip_four_bit(tmp_path):
    rng = np.random.default_rng(1)
    pkts = [(T0_UNIX + 0.1 * k, codec.encode_head_data(bins=rng.integers(0, 16, 40) * 17, bearing=2400 + 16 * k,
                                                        eight_bit=False)) for k in range(5)]
    path = tmp_path / "rt4.V4LOG"
    write_v4log(path, pkts)
    pings = read_v4log(path)
    want = [codec.decode_head_data(p).bins for _, p in pkts]
    assert len(pings) == 5
    for a, b in zip(pings, want):
        np.testing.assert_array_equal(a.bins, b)
