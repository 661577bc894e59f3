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


# ----------------------------------------------------------------------------- torn packets
def _cut_cases(data, packets, rng, n_random, n_targeted):
    """(a, b) byte ranges to remove: random ones, and targeted ones where the torn packet's
    claimed end lands on a 0x0A with the next intact packet starting before it (the case a
    framing-only resync gets wrong)."""
    cases = []
    for _ in range(n_random):
        a = int(rng.integers(0, len(data) - 1))
        cases.append((a, min(len(data), a + int(rng.integers(1, 2000)))))
    starts = np.array([p.offset for p in packets])
    tries = 0
    while sum(1 for c in cases if c[2:] == ("targeted",)) < n_targeted and tries < 200 * n_targeted:
        tries += 1
        k = int(rng.integers(0, len(packets) - 3))
        A = packets[k]
        a = A.offset + int(rng.integers(45, A.size - 1))  # header and size fields intact
        q = A.offset + A.size - 1  # where A's claimed line feed lands after the cut
        for b in range(a + 1, a + 3 * A.size):
            land = b + (q - a)
            if land >= len(data) or data[land] != 0x0A:
                continue
            nxt = starts[np.searchsorted(starts, b)] if np.searchsorted(starts, b) < len(starts) else None
            if nxt is not None and nxt < land:
                cases.append((a, b, "targeted"))
                break
    assert sum(1 for c in cases if c[2:] == ("targeted",)) == n_targeted
    return [c[:2] for c in cases]


def _check_cuts(data, packets, cases):
    """After removing data[a:b], every packet that did not overlap [a, b) is still decoded
    at its shifted offset. Each cut is parsed in a window of a few packets around it."""
    starts = np.array([p.offset for p in packets])
    wires = {p.offset: data[p.offset:p.offset + p.size] for p in packets}
    lost = []
    for a, b in cases:
        k0 = max(0, int(np.searchsorted(starts, a)) - 3)
        k1 = min(len(packets) - 1, int(np.searchsorted(starts, b)) + 3)
        w0 = packets[k0].offset
        w1 = packets[k1].offset + packets[k1].size
        window = data[w0:a] + data[b:w1] if a < w1 else data[w0:w1]
        got = {(p.offset, codec.encode_packet(p)) for p in parse_stream(window)[0]}
        for p in packets[k0:k1 + 1]:
            if p.offset + p.size <= a:
                new = p.offset - w0
            elif p.offset >= b:
                new = p.offset - (b - a) - w0
            else:
                continue  # touched by the cut
            if (new, wires[p.offset]) not in got:
                lost.append((a, b, p.offset))
    assert not lost, f"{len(lost)} untouched packets lost, e.g. cut {lost[0][:2]} lost the packet at {lost[0][2]}"


def test_cuts_in_the_real_capture_lose_no_untouched_packet(stream, parsed):
    packets = parsed[0]
    rng = np.random.default_rng(13)
    _check_cuts(stream.data, packets, _cut_cases(stream.data, packets, rng, 400, 30))


def test_cuts_in_the_emulator_stream_lose_no_untouched_packet():
    from fishtrack.core.config.sonar import SonarSettings
    from fishtrack.sonar import MicronEmulator

    em = MicronEmulator(seed=2)
    cmd = codec.head_command_from_settings(SonarSettings())
    em.command, em._bearing, em._dir = cmd, cmd.left_limit, 1
    wires = []
    for _ in range(200):
        wires.append(codec.encode_packet(em._head_data(cmd)))
        em._step(cmd)
    data = b"".join(wires)
    packets, skipped = parse_stream(data)
    assert [codec.encode_packet(p) for p in packets] == wires and not skipped
    rng = np.random.default_rng(14)
    _check_cuts(data, packets, _cut_cases(data, packets, rng, 400, 30))
