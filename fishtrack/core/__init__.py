"""The bottom layer of fishtrack: configuration, shared result types, constants and static plans.

Everything above it (the backends :mod:`fishtrack_jax` and :mod:`fishtrack_torch`, and the
application layer in :mod:`fishtrack`) may import from here; this package imports no backend
and nothing from the rest of :mod:`fishtrack`.

* :mod:`fishtrack.core.config` — frozen, validated configuration dataclasses (thesis defaults).
* :mod:`fishtrack.core.types` — the result NamedTuples every backend returns (one definition
  each, array-library neutral).
* :mod:`fishtrack.core.plans` — static plans both backends build from (SIFT octave shapes and
  blur schedule, flat octave layout, descriptor weights, disk footprint, Hough key layout).
* :mod:`fishtrack.core.knn_product` — nearest-neighbour descriptor matching on the host by one
  float32 product with a rounding bound (the figure/ground matcher, the pose op's host match).
"""
