"""Shared test settings: strict JAX, the shared field data, small shared fixtures."""

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402

# Strict settings (STYLE.md §10): implicit rank promotion is a bug in a vectorised op.
jax.config.update("jax_numpy_rank_promotion", "raise")

REPO = pathlib.Path(__file__).resolve().parents[1]
# CI puts shared/ beside the clone; a user's fresh clone has none, and tests that read it
# skip with this reason.
SHARED = REPO.parent / "shared"
SEANET_CAPTURE = SHARED / "data" / "seanet" / "udphub_micron_dst_2017-11-02.csv"


def require_shared(path: pathlib.Path) -> pathlib.Path:
    """Return *path*, or skip the calling test with a clear reason when it is absent."""
    if not path.exists():
        pytest.skip(f"field data not present: {path} (shared/ lies beside the clone in CI only)")
    return path


@pytest.fixture(scope="session")
def seanet_capture_path() -> pathlib.Path:
    return require_shared(SEANET_CAPTURE)
