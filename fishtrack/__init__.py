"""fishtrack: find and follow a fish in underwater video, helped by a scanning sonar.

Backend-neutral core: configuration, recordings ("dives"), video I/O, the SeaNet sonar
protocol and driver, synthetic dives, the tracker that runs a recording, and the CLI.
The perception ops live in :mod:`fishtrack_jax` (core) and :mod:`fishtrack_torch`
(optional twin). This package never imports torch.
"""

__version__ = "0.1.0"
