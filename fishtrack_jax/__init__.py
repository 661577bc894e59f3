"""fishtrack's perception and estimation ops as jit-compiled, batched JAX functions.

Images are float32 arrays in [0, 1] shaped (B, H, W); colour images (B, H, W, 3) RGB.
The twin package :mod:`fishtrack_torch` has the same module and function names.
"""
