"""fishtrack's perception ops in PyTorch (kornia where it fits): the twin of fishtrack_jax.

Images are float32 tensors in [0, 1] shaped (B, 1, H, W) (kornia's convention); colour
images (B, 3, H, W) RGB. Needs the optional extra: ``pip install fishtrack[torch]``.
"""
