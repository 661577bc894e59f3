"""``fishtrack run``'s stage 1 over one JAX CPU device per core, its default (issue 14).

Two CLI processes on the same 1 s dive (``jax_num_cpu_devices`` is fixed when JAX starts, so
each count needs a process of its own): the default (``$JAX_NUM_CPU_DEVICES`` unset, as a
user's shell has it; the test run's conftest pins 1) and ``--cpu-devices 1``. With two devices
stage 1 runs its batches as lanes (each batch of 3 frames whole on device k mod 2, several in
flight; ``fishtrack.tracker.gabor_observations``). Reference: the one-device run; every
stage-1 chunk and output file
must be byte-identical, and ``summary.json`` must record the devices (not in the settings:
the outputs do not depend on them). On a 1-core host the default is 1 device, so the split
run asks for 2 explicitly.
"""

import json
import os
import subprocess
import sys

import fishtrack
from fishtrack.batch.devices import ENV, default_cpu_devices

ARGS = ["--batch-size", "3", "--no-sonar", "--estimator", "none", "--no-video", "--quiet"]


def _run(dive, out, extra, env):
    r = subprocess.run([sys.executable, "-m", "fishtrack.cli", "run", str(dive), "--out",
                        str(out), *ARGS, *extra], capture_output=True, text=True, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def test_default_cpu_devices_give_the_one_device_outputs_byte_for_byte(tmp_path):
    dive = fishtrack.make_dive(tmp_path / "d", seconds=1.0, seed=3, size=(160, 120), sonar=False)
    env = {k: v for k, v in os.environ.items() if k != ENV}
    split_extra = [] if default_cpu_devices() >= 2 else ["--cpu-devices", "2"]
    split = _run(dive, tmp_path / "split", split_extra, env)
    one = _run(dive, tmp_path / "one", ["--cpu-devices", "1"], env)

    assert split["run"]["stage1_devices"] == {"platform": "cpu",
                                              "count": max(2, default_cpu_devices())}
    assert one["run"]["stage1_devices"] == {"platform": "cpu", "count": 1}
    assert split["settings"] == one["settings"]  # not a setting: same resume fingerprint
    files = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*")
                   if p.is_file() and p.suffix in (".parquet", ".csv"))
    assert any(str(f).startswith("stage1") for f in files) and len(files) >= 3, files
    for f in files:
        assert (tmp_path / "split" / f).read_bytes() == (tmp_path / "one" / f).read_bytes(), f
    assert split["frames"] == one["frames"] == 30
