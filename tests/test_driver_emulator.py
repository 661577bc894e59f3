"""The Micron driver against the emulator over a real pseudo-terminal (the code path used with
hardware), plus a socket:// run: handshake, configuration, a full sweep at the thesis's
settings, and every injected fault survived with nothing lost from the recording."""

import math
import os
import time

import numpy as np
import pytest

from fishtrack.core.config.sonar import SonarSettings
from fishtrack.sonar import MicronDriver, MicronEmulator, SonarError, codec, read_capture, read_capture_records
from fishtrack.sonar.capture import RX
from fishtrack.sonar.emulator import BlobScene, Fault, ping_duration_s

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")

# Protocol timeouts for an emulator running 10× faster than real time, with slack for a
# loaded test machine (a ping takes ≈ 4 ms here; a timeout is only expected where a fault
# withholds a reply).
FAST = dict(reply_timeout_s=0.6, alive_timeout_s=2.0, handshake_timeout_s=1.0)
TS = 10.0


def _recorded_packets(path):
    return [codec.encode_packet(p) for _, p in read_capture(path).packets]


def _check_nothing_lost(em, path, t_opened):
    """Every packet the head sent while the driver had the port open is in the recording, in
    order. (Opening a port flushes its input, so what came before is not the driver's; on
    closing, the driver stops the head's alives and reads until the line is quiet.)"""
    rec = _recorded_packets(path)
    sent = [w for _, w in em.sent]
    k = sent.index(rec[0])
    assert all(t < t_opened for t, _ in em.sent[:k])
    assert rec == sent[k:]


def test_handshake_and_configuration(tmp_path):
    s = SonarSettings(range_m=5.0, left_limit_rad=-math.radians(30), right_limit_rad=math.radians(60),
                      step_rad=8 * 2 * math.pi / 6400, n_bins=150, gain=0.5, **FAST)
    with MicronEmulator(time_scale=TS) as em:
        port = em.open_pty()
        assert port.startswith("/dev/")
        with MicronDriver(port, s, capture_path=tmp_path / "h.ftsonar") as drv:
            pings = list(drv.pings(max_pings=30))
        # the protocol's order of commands
        types = [p.type for p in em.received]
        order = [types.index(mt) for mt in (codec.mtReBoot, codec.mtSendVersion, codec.mtSendBBUser,
                                            codec.mtHeadCommand, codec.mtSendData)]
        assert order == sorted(order)
        assert types[-1] == codec.mtStopAlives
        # the head got exactly the settings
        assert em.command == codec.head_command_from_settings(s)
        assert (em.command.left_limit, em.command.right_limit, em.command.step) == (2667, 4267, 8)  # 3200 ∓ 30°·6400/360, step 8
    assert drv.version is not None and drv.version.node_id == 2
    assert drv.bbuser is not None and len(drv.bbuser.data) == 250
    assert len(pings) == 30 and drv.stats.handshakes == 1
    for p in pings:
        assert p.bins.shape == (150,) and p.bins.dtype == np.uint8
        assert p.bin_spacing_m == pytest.approx(codec.ad_interval_for(5.0, 150) * 640e-9 * 750)
        assert p.range_scale_m == 5.0
        assert -math.radians(30) - 1e-9 <= p.bearing_rad <= math.radians(60) + 1e-9
        assert p.left_limit_rad == pytest.approx(-math.radians(30), abs=1e-3)
        assert p.step_rad == pytest.approx(math.radians(0.45))
    # the recording re-read gives the very pings the driver delivered, with the same times
    again = read_capture(tmp_path / "h.ftsonar")
    assert [(p.time_s, p.bearing_rad, p.offset) for p in again] == [(p.time_s, p.bearing_rad, p.offset) for p in pings]
    assert all(np.array_equal(a.bins, b.bins) for a, b in zip(again, pings))
    steps = np.abs(np.diff([p.bearing_rad for p in pings]))
    assert np.allclose(steps[steps > 0], math.radians(0.45), atol=1e-6)
    # the head stopped its alives on the clean shutdown
    assert not em._alives


def test_full_sweep_at_thesis_settings(tmp_path):
    s = SonarSettings(**FAST)  # 5 m, ±45°, 0.9° steps, 200 bins
    cmd = codec.head_command_from_settings(s)
    modelled = 100 * ping_duration_s(cmd)  # 1600 / 16 steps a sweep
    assert 3.6 < modelled < 4.4  # "about 4 s" a sweep (§1.6.3)
    scene = BlobScene(target_range_m=1.5, target_bearing_rad=0.2, seed=1)
    ts = 4.0
    with MicronEmulator(scene, time_scale=ts) as em:
        port = em.open_pty()
        with MicronDriver(port, s, capture_path=tmp_path / "s.ftsonar") as drv:
            pings = list(drv.pings(max_pings=160))
    b = np.array([codec.rad_to_bearing(p.bearing_rad) for p in pings])
    t = np.array([p.time_s for p in pings])
    at_limit = np.flatnonzero((b == 2400) | (b == 4000))
    assert len(at_limit) >= 2, "no complete sweep"
    i, j = at_limit[0], at_limit[1]
    assert j - i == 100 and {b[i], b[j]} == {2400, 4000}  # one full sweep, limit to limit
    sweep_s = (t[j] - t[i]) * ts
    # never faster than a real head; the upper bound leaves room for a loaded test machine
    assert 0.9 * modelled < sweep_s < 3.0 * modelled
    # the scene flowed through: the strongest echo is the target, at its range and bearing
    k = int(np.argmax([p.bins.max() for p in pings]))
    r = (np.argmax(pings[k].bins) + 0.5) * pings[k].bin_spacing_m
    assert abs(r - 1.5) < 0.1 and abs(pings[k].bearing_rad - 0.2) < math.radians(3)


FAULTS = [
    Fault("garbage", at_ping=10, n_bytes=64),
    Fault("drop", at_ping=10),
    Fault("split", at_ping=10, delay_s=1.0),
    Fault("reboot", at_ping=10),
    Fault("silence", at_ping=10, duration_s=4.0),
    Fault("moterr", at_ping=10),
]


@pytest.mark.parametrize("fault", FAULTS, ids=[f.kind for f in FAULTS])
def test_fault_survived_nothing_lost(tmp_path, fault):
    s = SonarSettings(**FAST)
    path = tmp_path / f"{fault.kind}.ftsonar"
    with MicronEmulator(time_scale=TS, faults=[fault], seed=4) as em:
        port = em.open_pty()
        drv = MicronDriver(port, s, capture_path=path).open()
        t_opened = time.time()
        with drv:
            pings = list(drv.pings(max_pings=40))
    st = drv.stats
    assert len(pings) == 40
    _check_nothing_lost(em, path, t_opened)
    # each ping is one step (0.9° = 16) from the one before, or two where a reply was dropped
    # or withheld (drop, MotErr); a reboot restarts the head at the centre
    codes = np.array([codec.rad_to_bearing(p.bearing_rad) for p in pings])
    assert np.all(np.isin(np.abs(np.diff(codes)), [16, 32]) | (fault.kind == "reboot"))
    if fault.kind == "garbage":
        assert st.bytes_skipped == 64 and len(st.skipped) == 1
        (sk,) = st.skipped
        rx = b"".join(r.data for r in read_capture_records(path).records if r.direction == RX)
        assert rx[sk.offset:sk.offset + 64] == em.garbage[0][1]
    elif fault.kind == "drop":
        assert st.timeouts >= 1 and st.resends >= 1
    elif fault.kind == "split":
        assert st.bytes_skipped == 0  # the halves were joined across the delay
    elif fault.kind == "reboot":
        assert st.reboots == 1 and st.handshakes == 2
    elif fault.kind == "silence":
        assert st.timeouts >= 1 and st.resends >= 1
    elif fault.kind == "moterr":
        assert st.moterr == 1 and st.param_resends >= 1
        assert em.n_pings == 41  # the MotErr ping was recorded but not yielded
    # the recording re-read gives exactly the pings the driver delivered; the MotErr one is
    # flagged, not passed off as a normal ping
    again = read_capture(path)
    assert [(p.time_s, p.offset) for p in again] == [(p.time_s, p.offset) for p in pings]
    assert len(again.rejected) == (1 if fault.kind == "moterr" else 0)
    if fault.kind == "moterr":
        assert again.rejected[0][1].startswith("MotErr")


def test_socket_url(tmp_path):
    with MicronEmulator(time_scale=TS) as em:
        url = em.serve_socket()
        assert url.startswith("socket://127.0.0.1:")
        with MicronDriver(url, SonarSettings(n_bins=64, **FAST), capture_path=tmp_path / "k.ftsonar") as drv:
            pings = list(drv.pings(max_pings=8))
    assert len(pings) == 8 and all(p.bins.shape == (64,) for p in pings)
    assert len(read_capture(tmp_path / "k.ftsonar")) == 8


def test_no_head_raises(tmp_path):
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    try:
        s = SonarSettings(alive_timeout_s=0.1, handshake_timeout_s=0.1, handshake_retries=2)
        with MicronDriver(os.ttyname(slave), s, capture_path=tmp_path / "n.ftsonar") as drv:
            with pytest.raises(SonarError, match="handshake failed after 2 tries"):
                drv.handshake()
        # what the driver sent is in the recording
        recs = read_capture_records(tmp_path / "n.ftsonar").records
        assert any(codec.mtReBoot == r.data[10] for r in recs if r.direction == 1)
    finally:
        os.close(master)
        os.close(slave)


def test_bad_port():
    with pytest.raises(SonarError, match="cannot open sonar port"):
        MicronDriver("/dev/this-does-not-exist").open()


def test_cli_emulate_and_record(tmp_path):
    import signal
    import subprocess
    import sys

    from fishtrack.cli.sonar import main

    # (A test run started in the background by a shell without job control hands the child
    # SIGINT ignored; `emulate` takes SIGINT back itself, so Ctrl-C / SIGINT always stops it.)
    proc = subprocess.Popen([sys.executable, "-m", "fishtrack.cli.sonar", "emulate", "--time-scale", "10",
                             "--duration", "60", "--fault", "garbage@5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/"), port
        out = tmp_path / "cli.ftsonar"
        rc = main(["record", "--port", port, "--out", str(out), "--max-pings", "20", "--bins", "64",
                   "--sector", "60", "--quiet"])
        assert rc == 0
        pings = read_capture(out)
        assert len(pings) == 20 and pings[0].bins.shape == (64,)
        assert all(abs(p.bearing_rad) <= math.radians(30) + 1e-9 for p in pings)
        assert sum(s.n_bytes for s in pings.skipped) == 64  # the garbage, reported
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "answered" in err


def test_cli_rejects_bad_arguments():
    from fishtrack.cli.sonar import main, parse_fault

    with pytest.raises(ValueError, match="bad --fault"):
        parse_fault("explode@3")
    with pytest.raises(ValueError, match="--sector"):
        main(["record", "--port", "loop://", "--out", "/dev/null", "--sector", "400"])


def test_loop_url_is_accepted(tmp_path):
    # loop:// echoes what is written: the driver opens it, hears only its own mtReBoot etc.,
    # and fails the handshake cleanly; the echoes are in the recording as received bytes.
    s = SonarSettings(alive_timeout_s=0.05, handshake_timeout_s=0.05, handshake_retries=1)
    with MicronDriver("loop://", s, capture_path=tmp_path / "l.ftsonar") as drv:
        with pytest.raises(SonarError, match="handshake failed"):
            drv.handshake()
    pkts = read_capture(tmp_path / "l.ftsonar").packets
    assert codec.mtReBoot in [p.type for _, p in pkts]


def test_four_bit_continuous_configuration(tmp_path):
    s = SonarSettings(eight_bit=False, continuous=True, n_bins=120, step_rad=32 * 2 * math.pi / 6400, **FAST)
    with MicronEmulator(time_scale=TS) as em:
        port = em.open_pty()
        with MicronDriver(port, s) as drv:
            pings = list(drv.pings(max_pings=210))
        assert not em.command.eight_bit and em.command.continuous
    assert all(p.bins.shape == (120,) for p in pings)
    assert all(np.all(p.bins % 17 == 0) for p in pings)  # 4-bit values, expanded ×17
    assert not pings[0].hd_ctrl & codec.HdCtrl.ADC8ON and pings[0].hd_ctrl & codec.HdCtrl.CONT
    codes = np.array([codec.rad_to_bearing(p.bearing_rad) for p in pings])
    assert np.all(np.diff(codes) % 6400 == 32)  # always the same way round, through 360°
    assert len(np.unique(codes)) == 200  # a whole turn of 0.9°·2 steps


def test_emulator_sector_motion():
    # Pure head model, no line: a sector through bearing 0 (astern), entered from outside.
    em = MicronEmulator()
    cmd = codec.HeadCommand(left_limit=6000, right_limit=400, step=100)
    em._bearing, em._dir = 3200, 1
    em._sector_offset(cmd)
    seq = []
    for _ in range(20):
        seq.append(em._bearing)
        em._step(cmd)
    assert seq == [400, 300, 200, 100, 0, 6300, 6200, 6100, 6000, 6100, 6200, 6300, 0, 100, 200, 300,
                   400, 300, 200, 100]
    # a step that does not divide the sector lands on the limit, then turns
    cmd = codec.HeadCommand(left_limit=3000, right_limit=3250, step=100)
    em._bearing, em._dir = 3000, 1
    seq = []
    for _ in range(7):
        seq.append(em._bearing)
        em._step(cmd)
    assert seq == [3000, 3100, 3200, 3250, 3150, 3050, 3000]


def test_pulled_cable_loses_nothing_received(tmp_path):
    # The head vanishes mid-scan (the pty's far end closes): the driver reports the lost line
    # and the recording holds every packet the head had sent.
    path = tmp_path / "cut.ftsonar"
    em = MicronEmulator(time_scale=TS)
    port = em.open_pty()
    got = []

    def on_ping(p):
        got.append(p)
        if len(got) == 15:
            em.close()

    drv = MicronDriver(port, SonarSettings(**FAST), capture_path=path, on_ping=on_ping)
    with pytest.raises(SonarError, match="lost"):
        with drv:
            for _ in drv.pings(max_pings=100):
                pass
    assert len(got) == 15
    rec = _recorded_packets(path)
    sent = [w for _, w in em.sent]
    k = sent.index(rec[0])
    assert rec == sent[k:]
    assert len(read_capture(path)) >= 15


@pytest.mark.slow
def test_real_time_sweep_takes_about_four_seconds(tmp_path):
    # Real time (time_scale 1), thesis settings: limit to limit in ≈ 4 s (§1.6.3).
    s = SonarSettings()
    with MicronEmulator(time_scale=1.0) as em:
        port = em.open_pty()
        with MicronDriver(port, s, capture_path=tmp_path / "rt.ftsonar") as drv:
            pings = list(drv.pings(max_pings=160))
    b = np.array([codec.rad_to_bearing(p.bearing_rad) for p in pings])
    t = np.array([p.time_s for p in pings])
    i, j = np.flatnonzero((b == 2400) | (b == 4000))[:2]
    assert j - i == 100
    assert 3.6 < t[j] - t[i] < 4.8


# --------------------------------------------------------------------------- silence, record
SILENT_HEAD = dict(reply_timeout_s=0.3, alive_timeout_s=0.2, handshake_timeout_s=0.2, handshake_retries=1,
                   rehandshake_after=2, reconnect_backoff_s=0.1, reconnect_backoff_max_s=0.4)


def test_long_silence_is_survived(tmp_path):
    # The head goes quiet for ≈ 3 s, far longer than one handshake's tries (≈ 0.4 s here):
    # the driver keeps handshaking with backoff and carries on when the head is back.
    fault = Fault("silence", at_ping=5, duration_s=30.0)  # 30 s of head time = 3 s at ×10
    path = tmp_path / "quiet.ftsonar"
    log = []
    with MicronEmulator(time_scale=TS, faults=[fault], seed=4) as em:
        port = em.open_pty()
        with MicronDriver(port, SonarSettings(**SILENT_HEAD), capture_path=path, log=log.append) as drv:
            t0 = time.monotonic()
            pings = list(drv.pings(max_pings=15))
            took = time.monotonic() - t0
    assert len(pings) == 15 and took > 2.5
    assert drv.stats.handshake_failures >= 2 and drv.stats.handshakes >= 2
    assert any("head silent for" in m and "handshaking again" in m for m in log)
    assert len(read_capture(path)) == 15


def _silent_port():
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave


def test_silent_head_until_duration_or_give_up(tmp_path):
    master, slave = _silent_port()
    try:
        # no give-up configured: tries until the run's duration is over, then ends quietly
        with MicronDriver(os.ttyname(slave), SonarSettings(**SILENT_HEAD)) as drv:
            t0 = time.monotonic()
            assert list(drv.pings(duration_s=1.5)) == []
            assert 1.4 < time.monotonic() - t0 < 4.0
        assert drv.stats.handshake_failures >= 3
        # a configured give-up: an error that says so
        s = SonarSettings(**SILENT_HEAD, give_up_after_s=1.0)
        with MicronDriver(os.ttyname(slave), s) as drv:
            t0 = time.monotonic()
            with pytest.raises(SonarError, match=r"no answer from the head for 1\.\d s, giving up \(give_up_after_s = 1\)"):
                list(drv.pings())
            assert time.monotonic() - t0 < 3.0
    finally:
        os.close(master)
        os.close(slave)


def test_skipped_count_is_not_resummed():
    from fishtrack.sonar import SeaNetParser

    class NoIteration(list):
        def __iter__(self):
            raise AssertionError("the skipped runs were iterated (re-summed)")

    wire = codec.encode_packet(codec.encode_simple(codec.mtReBoot))
    p = SeaNetParser()
    p.skipped = NoIteration()
    for _ in range(500):
        assert len(p.feed(b"xyz" + wire)) == 1
        assert p.skipped_bytes % 3 == 0
    assert p.skipped_bytes == 1500 and len(p.skipped) == 500


def test_record_refuses_existing_file_before_opening_the_port(tmp_path, capsys):
    from fishtrack.cli.sonar import main

    out = tmp_path / "old.ftsonar"
    out.write_bytes(b"precious recording")
    # the port does not exist: reaching it would be a SonarError, not the refusal
    rc = main(["record", "--port", "/dev/this-does-not-exist", "--out", str(out), "--quiet"])
    assert rc == 2 and "exists; pass --overwrite" in capsys.readouterr().err
    assert out.read_bytes() == b"precious recording"
    rc = main(["record", "--port", "/dev/this-does-not-exist", "--out", str(out), "--append", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot append" in err and "not a .ftsonar" in err
    assert out.read_bytes() == b"precious recording"
    with pytest.raises(SonarError, match="cannot open sonar port"):
        main(["record", "--port", "/dev/this-does-not-exist", "--out", str(out), "--overwrite", "--quiet"])


def test_append_to_a_capture(tmp_path):
    path = tmp_path / "two.ftsonar"
    got = []
    with MicronEmulator(time_scale=TS) as em:
        port = em.open_pty()
        for existing in ("fail", "append"):
            with MicronDriver(port, SonarSettings(n_bins=32, **FAST), capture_path=path,
                              capture_existing=existing) as drv:
                got += list(drv.pings(max_pings=6))
        with pytest.raises(FileExistsError, match="refusing to overwrite"):
            MicronDriver(port, SonarSettings(**FAST), capture_path=path, capture_existing="fail").open().close()
    again = read_capture(path)
    assert [(p.time_s, p.bearing_rad) for p in again] == [(p.time_s, p.bearing_rad) for p in got]
    assert len(again) == 12 and again.problems == []


def test_a_write_with_no_reader_ends_when_the_emulator_closes():
    # Nobody reads the pty: its buffer fills and a blocking os.write would never return, so
    # close() (and a SIGINT'd `fishtrack sonar emulate`) waited on a stuck thread.
    import threading

    from fishtrack.sonar.emulator import MicronEmulator

    em = MicronEmulator(time_scale=10.0)
    em.open_pty()
    writer = threading.Thread(target=em._write, args=(b"\x00" * 1_000_000,), daemon=True)
    writer.start()
    writer.join(timeout=0.5)
    assert writer.is_alive()  # waiting for room, as a blocking write would
    em.close()
    writer.join(timeout=2.0)
    assert not writer.is_alive(), "the write did not end when the emulator closed"
