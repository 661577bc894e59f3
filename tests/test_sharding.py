"""Frames split across devices (``fishtrack_jax.sharding``) give the unsharded results.

Several CPU devices exist only when ``jax_num_cpu_devices`` is set before JAX starts, so
the two-device check runs in a child process; the test process itself has one device.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishtrack_jax.sharding import frame_mesh, shard_frames

_CHILD = textwrap.dedent("""
    import jax
    jax.config.update("jax_num_cpu_devices", 2)
    import cv2, numpy as np, jax.numpy as jnp, pytest, skimage.data
    from jax.sharding import NamedSharding, Mesh, PartitionSpec as P
    from fishtrack.core.config import SiftConfig
    from fishtrack_jax.sharding import shard_frames, frame_mesh
    from fishtrack_jax.sift import detect_and_compute

    assert len(jax.devices()) == 2, jax.devices()
    img = skimage.data.camera().astype(np.float32) / 255
    frames = np.stack([cv2.resize(img[r:r + 256, c:c + 256], (96, 96),
                                  interpolation=cv2.INTER_AREA)
                       for r, c in [(0, 0), (100, 150), (200, 60), (250, 250)]])
    cfg = SiftConfig.opencv_matched()
    ref = detect_and_compute(jnp.asarray(frames), cfg, 128)
    x = shard_frames(frames)
    mesh, axis = frame_mesh(x)
    assert axis == "frames" and mesh.size == 2
    out = detect_and_compute(x, cfg, 128)
    assert out.valid.sharding.spec == P("frames"), out.valid.sharding
    assert len(out.descriptors.sharding.device_set) == 2
    for name, a, b in zip(ref._fields, ref, out):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert int(ref.valid.sum()) > 20, int(ref.valid.sum())
    # The other schedule of the split (shard_map by default; with SPLIT_AS_LANES, an option
    # that is off, one single-device program per device) gives the same outputs, sharded the
    # same way: its own compile, so only in the slow test (FISHTRACK_CHECK_OTHER_SPLIT=1).
    import os
    if os.environ.get("FISHTRACK_CHECK_OTHER_SPLIT") == "1":
        import fishtrack_jax.sift._detect as sift_detect
        default = sift_detect.SPLIT_AS_LANES
        sift_detect.SPLIT_AS_LANES = not default
        try:
            out_other = detect_and_compute(x, cfg, 128)
        finally:
            sift_detect.SPLIT_AS_LANES = default
        assert out_other.valid.sharding.spec == P("frames"), out_other.valid.sharding
        assert len(out_other.descriptors.sharding.device_set) == 2
        for name, a, b in zip(ref._fields, ref, out_other):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    with pytest.raises(ValueError, match="does not split evenly over 2 devices"):
        shard_frames(frames[:3])
    rows = jax.device_put(frames, NamedSharding(mesh, P(None, "frames")))
    with pytest.raises(ValueError, match="frame axis only"):
        detect_and_compute(rows, cfg, 128)
    print("OK", int(ref.valid.sum()))
""")


def _run_child(**extra_env):
    env = dict(os.environ, JAX_PLATFORMS="cpu", **extra_env)
    run = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                         env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-4000:]
    assert run.stdout.startswith("OK"), run.stdout


def test_two_cpu_devices_match_one_device():
    _run_child()


@pytest.mark.slow
def test_the_splits_other_schedule_matches_too():
    _run_child(FISHTRACK_CHECK_OTHER_SPLIT="1")


def test_single_device_is_not_split():
    x = shard_frames(np.zeros((3, 8, 8), np.float32))
    assert x.shape == (3, 8, 8)
    assert frame_mesh(x) is None  # one device: runs as one program
    assert frame_mesh(jnp.zeros((2, 4, 4))) is None
    assert frame_mesh(np.zeros((2, 4, 4))) is None


def test_shard_frames_bad_input():
    with pytest.raises(ValueError, match="leading frame axis"):
        shard_frames(np.float32(1.0))
    with pytest.raises(ValueError, match="at least one device"):
        shard_frames(np.zeros((2, 4, 4)), devices=[])
    with pytest.raises(ValueError, match="does not split evenly over 2 devices"):
        shard_frames(np.zeros((3, 4, 4)), devices=[jax.devices()[0]] * 2)
