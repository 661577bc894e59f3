"""The Gabor stage split over local devices (issue 14: every stage-1 path sharded).

In a subprocess with two CPU devices (``jax_num_cpu_devices`` must be set before JAX starts):
the JAX backend's ``extract_features`` on a batch of 4 frames runs as one ``shard_map``
program over both devices, and every per-frame output equals the unsplit op's
(``fishtrack_jax.features.extract_features`` on one device) exactly; an odd batch of 3 is padded
with a black frame to the same split program and its rows equal the even batch's. Reference:
the unsplit op. Slow: a fresh JAX process compiles the Gabor path twice (split and whole),
40 s of CPU.
"""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow

CODE = r"""
import jax
jax.config.update("jax_num_cpu_devices", 2)
import numpy as np
import fishtrack
from fishtrack.backends import get
from fishtrack.core.config.features import FeatureConfig
from fishtrack_jax import backend as jb, features

assert len(jax.local_devices()) == 2, jax.local_devices()
dive = fishtrack.make_dive(sys.argv[1], seconds=0.2, seed=4, size=(96, 72), sonar=False)
frames = np.concatenate([b.frames for b in fishtrack.open_dive(dive).frames(4)])[:5]
cfg = FeatureConfig.tuned()
split = get("jax").extract_features(frames[:4], cfg)
assert jb._split_program.cache_info().currsize == 1, "the batch was not split"
whole = features.extract_features(jax.device_put(frames[:4], jax.local_devices()[0]), cfg)
for name, a, b in zip(split._fields, split, whole):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
odd = get("jax").extract_features(frames[:3], cfg)  # 3 frames: padded to 4, the same program
assert jb._split_program.cache_info().currsize == 1
for name, a, b in zip(odd._fields, odd, split):
    np.testing.assert_array_equal(a, np.asarray(b)[:3], err_msg=name)
print("OK")
"""


def test_gabor_batch_split_over_two_cpu_devices_equals_the_unsplit_op(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import sys\n" + CODE, str(tmp_path / "d")],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-3000:]
