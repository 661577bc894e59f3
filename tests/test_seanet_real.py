"""The real Micron DST field capture (shared/data/seanet) through the UDP-hub reader and the
streaming parser; the expected figures are those of the independent decoder in its README."""

from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fishtrack.sonar import codec, read_udphub_csv, read_udphub_pings, open_pings, SeaNetParser
from fishtrack.sonar.parser import parse_stream


@pytest.fixture(scope="module")
def stream(seanet_capture_path):
    return read_udphub_csv(seanet_capture_path)


@pytest.fixture(scope="module")
def parsed(stream):
    return parse_stream(stream.data)


def test_stream_size_and_leading_bytes(stream, parsed):
    packets, skipped = parsed
    assert len(stream.data) == 641_888
    assert packets[0].offset == 24  # 24 bytes before the first complete packet
    assert skipped[0].offset == 0 and skipped[0].n_bytes == 24
    # Nothing else skipped except the incomplete packet the recording ends in.
    assert [s.reason for s in skipped[1:]] == ["truncated"]
    assert skipped[1].offset + skipped[1].n_bytes == len(stream.data)


def test_765_head_data_packets(parsed):
    packets, _ = parsed
    assert len(packets) == 765
    assert {p.type for p in packets} == {codec.mtHeadData}
    assert {(p.tx_node, p.rx_node, p.seq, p.byte_count) for p in packets} == {(2, 255, 0x80, 0)}
    # The packets tile the stream between the first and the truncated tail.
    for a, b in zip(packets, packets[1:]):
        assert a.offset + a.size == b.offset


def test_field_values(parsed):
    packets, _ = parsed
    hd = [codec.decode_head_data(p) for p in packets]
    assert Counter(h.hd_ctrl for h in hd) == {0x238D: 403, 0x2389: 362}
    for name, want in [("device_type", 0x11), ("head_status", 0x10), ("range_scale", 500),
                       ("gain", 58), ("slope", 115), ("ad_span", 135), ("ad_low", 34),
                       ("ad_interval", 133), ("left_limit", 1778), ("right_limit", 4622),
                       ("step", 32), ("data_bytes", 794)]:
        assert {getattr(h, name) for h in hd} == {want}, name
    assert [h.bearing for h in hd[:3]] == [3118, 3150, 3182]
    assert all(h.eight_bit and h.bins.shape == (794,) for h in hd)
    assert hd[0].range_m == 50.0
    # The direction bit flips exactly where the bearing sequence turns round.
    b = np.array([h.bearing for h in hd])
    right = np.array([bool(h.hd_ctrl & codec.HdCtrl.SCANRIGHT) for h in hd])
    moving_right = np.diff(b) > 0
    assert np.mean(moving_right == right[1:]) > 0.98


def test_pings_in_si_units(seanet_capture_path):
    pings = read_udphub_pings(seanet_capture_path)
    assert len(pings) == 765
    p = pings[0]
    assert p.bin_spacing_m == pytest.approx(133 * 640e-9 * 1500 / 2)  # ≈ 6.38 cm
    assert p.bin_spacing_m == pytest.approx(0.0638, abs=1e-4)
    assert p.range_scale_m == 50.0
    assert p.bearing_rad == pytest.approx((3118 - 3200) * 2 * np.pi / 6400)
    assert p.left_limit_rad == pytest.approx((1778 - 3200) * 2 * np.pi / 6400)
    assert p.step_rad == pytest.approx(32 * 2 * np.pi / 6400)
    # eq. 5.6's spacing from the range scale agrees to within the bins' slack
    assert codec.bin_spacing_from_range_scale(50.0, 794) == pytest.approx(p.bin_spacing_m, rel=0.02)
    times = np.array([q.time_s for q in pings])
    assert np.all(np.diff(times) >= 0) and 50 < times[-1] - times[0] < 70
    assert pings[0].offset == 24
    assert len(open_pings(seanet_capture_path)) == 765


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=5000), min_size=1, max_size=400))
def test_any_chunking_gives_the_same_packets(parsed, stream, sizes):
    want = parsed[0]
    data = stream.data
    p = SeaNetParser()
    got = []
    pos = 0
    k = 0
    while pos < len(data):
        n = sizes[k % len(sizes)]
        got += p.feed(data[pos:pos + n])
        pos += n
        k += 1
    got += p.flush()
    assert got == want
    assert p.skipped == parsed[1]
    assert p.offset == len(data)


def test_byte_at_a_time_start(stream, parsed):
    # The first few packets, fed one byte per call (the worst chunking).
    data = stream.data[:5000]
    p = SeaNetParser()
    got = []
    for i in range(len(data)):
        got += p.feed(data[i:i + 1])
    want = [q for q in parsed[0] if q.offset + q.size <= 5000]
    assert got == want
