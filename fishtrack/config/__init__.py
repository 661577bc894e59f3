"""Public alias of :mod:`fishtrack.core.config`: ``from fishtrack.config import FusionConfig``.

The configuration's one home is :mod:`fishtrack.core.config`; this module only re-exports
its public names so that user code keeps the short import path.
"""

from fishtrack.core.config import *  # noqa: F401,F403
from fishtrack.core.config import __all__  # noqa: F401
