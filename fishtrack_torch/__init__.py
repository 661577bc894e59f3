"""fishtrack's perception ops in PyTorch (kornia where it fits): the twin of fishtrack_jax.

Images are float32 tensors in [0, 1] shaped (B, 1, H, W) (kornia's convention); colour
images (B, 3, H, W) RGB. Needs the optional extra: ``pip install 'fishtrack[torch]'``. The
application reaches it through ``fishtrack.backends.get("torch")`` (:mod:`.backend`).
"""

#: How to install what this package needs.
EXTRA_HINT = "pip install 'fishtrack[torch]'"

try:  # every module here needs both; fail at the package, with what to install
    import kornia as _kornia  # noqa: F401
    import torch as _torch  # noqa: F401
except ImportError as _exc:
    raise ImportError(
        f"fishtrack_torch needs PyTorch and kornia, the optional extra: {EXTRA_HINT} "
        f"({_exc.name or _exc} is not installed)") from _exc
