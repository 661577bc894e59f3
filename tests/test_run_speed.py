"""Start-up work of ``fishtrack run`` moved off the critical path (round 15, issue 14): the
input files' checksums computed ahead in a background thread, taken only for an unchanged
file."""

from __future__ import annotations

import hashlib
import json
import os
import time

from fishtrack import atomic
from fishtrack.cli.run import checksums_ahead


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def test_a_checksum_computed_ahead_is_the_files_and_a_changed_file_is_read_again(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(os.urandom(3 << 20))  # several of sha256_file's 1 MiB pieces
    b.write_bytes(b"before")
    assert atomic.prefetch_sha256([a, b, tmp_path / "missing", tmp_path]) == 2
    assert atomic.prefetch_sha256([a]) == 0  # queued once
    assert atomic.sha256_file(a) == _sha(a.read_bytes())
    # b changed after its checksum was taken ahead (other bytes, a later mtime): read again
    time.sleep(0.01)
    b.write_bytes(b"after, longer")
    os.utime(b, ns=(time.time_ns(), time.time_ns() + 10**9))
    assert atomic.sha256_file(b) == _sha(b"after, longer")
    # taken once: a later call reads the file (here changed in place, same size and mtime)
    st = a.stat()
    data = bytearray(a.read_bytes())
    data[0] ^= 0xFF
    a.write_bytes(bytes(data))
    os.utime(a, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert atomic.sha256_file(a) == _sha(bytes(data))


def test_the_command_line_queues_a_dive_folders_input_files(tmp_path):
    dive = tmp_path / "dive"
    dive.mkdir()
    for name in ("video.mkv", "capture.bin", "truth.csv"):
        (dive / name).write_bytes(name.encode() * 100)
    (dive / "metadata.json").write_text(json.dumps(
        {"video": "video.mkv", "sonar": {"capture": "capture.bin"}, "truth": "truth.csv",
         "sonar_truth": "gone.csv"}))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.json").write_text("{not json")
    # metadata.json, video, capture, truth (the missing sonar truth and the unreadable
    # metadata are left to the runner, which reports them)
    assert checksums_ahead([dive, broken, tmp_path / "nothing"]) == 4
    for name in ("metadata.json", "video.mkv", "capture.bin", "truth.csv"):
        assert atomic.sha256_file(dive / name) == _sha((dive / name).read_bytes())


def test_the_stage2_warm_up_imports_in_a_thread_and_records_failures():
    from fishtrack.batch.warmup import STAGE2_MODULES, Warmup

    idle = Warmup(("json",), start=False)
    idle.join()  # not started: returns at once
    assert not idle.started and idle.imported == []
    w = Warmup(("json", "fishtrack_no_such_module", "fishtrack.figures"))
    w.join()
    assert w.imported == ["json", "fishtrack.figures"]
    assert list(w.failed) == ["fishtrack_no_such_module"]
    assert w.failed["fishtrack_no_such_module"].startswith("ModuleNotFoundError")
    assert "fishtrack.figures" in STAGE2_MODULES and "fishtrack_jax.estimation" in STAGE2_MODULES
