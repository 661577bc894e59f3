"""Peak memory of ``fishtrack run`` does not grow with the recording's length.

A 10-minute and a 1-minute 320x240 30 Hz recording, each run in its own subprocess of the
command line; the 10-minute run's peak RSS (``getrusage``, the kernel's high-water mark)
must be within 20 % of the 1-minute run's. The recordings loop one second rendered by
``fishtrack.make_dive`` (rendering 10 minutes would take half an hour) into an MPEG-4 file
without truth or sonar; content does not change what memory the pipeline holds per batch.
Both runs compile every program (``--no-compile-cache``): with the user's cache, the shorter
run could find all its programs there while the longer compiled stage 2 at its own padded
length, and that compile's memory read as growth. Slow: the 10-minute run is 18,000 frames of perception (about 12 minutes on two loaded
cores). ``FISHTRACK_MEMTEST_SIZE=WxH`` shrinks the frames for a quicker check.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import fishtrack

pytestmark = pytest.mark.slow

SIZE = tuple(int(v) for v in os.environ.get("FISHTRACK_MEMTEST_SIZE", "320x240").split("x"))
FPS = 30.0


def _looped_recording(src, dst, seconds):
    from fishtrack.dive import DiveMetadata, open_dive
    from fishtrack.video import VideoWriter

    dive = open_dive(src)
    frames = np.concatenate([b.frames for b in dive.frames(32)])
    dst.mkdir()
    n = int(seconds * FPS)
    with VideoWriter(dst / "video.mp4", FPS, SIZE) as w:
        for i in range(n):
            w.write(frames[i % len(frames)])
    meta = dive.metadata.to_dict()
    meta.update(video="video.mp4", n_frames=n, truth=None, sonar_truth=None, video_crc32=None,
                sonar={"capture": None}, synthetic=None)
    DiveMetadata.from_dict(meta).save(dst)
    return dst


def _peak_rss_kib(dive, out):
    # --no-compile-cache: both runs compile every program, so neither's peak depends on what
    # an earlier run left in the cache (stage 2's padded length differs between the two); the
    # peak after stage 1 is printed too, to say where growth is when there is some.
    code = ("import resource, sys\n"
            "import fishtrack.batch.runner as runner\n"
            "stage1 = runner._stage1\n"
            "def _stage1(*a, **k):\n"
            "    out = stage1(*a, **k)\n"
            "    print('STAGE1', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, flush=True)\n"
            "    return out\n"
            "runner._stage1 = _stage1\n"
            "from fishtrack.cli import main\n"
            f"rc = main(['--no-compile-cache', 'run', {str(dive)!r}, '--out', {str(out)!r},"
            " '--no-video', '--quiet'])\n"
            "print('PEAK', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, rc)\n")
    # and not the test run's cache either (tests/conftest.py), which a child inherits
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=3600, env=env)
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("PEAK")][-1]
    _, kib, rc = line.split()
    assert rc == "0", r.stderr
    stage1 = [ln for ln in r.stdout.splitlines() if ln.startswith("STAGE1")][-1].split()[1]
    print(f"{dive.name}: peak RSS after stage 1 {int(stage1) / 1024:.0f} MiB, "
          f"at the end {int(kib) / 1024:.0f} MiB")
    return int(kib)


def test_peak_rss_of_ten_minutes_within_20pct_of_one_minute(tmp_path):
    src = fishtrack.make_dive(tmp_path / "src", seconds=1.0, seed=2, size=SIZE, sonar=False)
    short = _looped_recording(src, tmp_path / "one_minute", 60)
    long = _looped_recording(src, tmp_path / "ten_minutes", 600)
    rss_short = _peak_rss_kib(short, tmp_path / "o1")
    rss_long = _peak_rss_kib(long, tmp_path / "o10")
    s = json.loads((tmp_path / "o10" / "summary.json").read_text())
    assert s["frames"] == 18000
    print(f"peak RSS: 1 min {rss_short / 1024:.0f} MiB, 10 min {rss_long / 1024:.0f} MiB")
    assert rss_long <= 1.2 * rss_short, (rss_short, rss_long)
