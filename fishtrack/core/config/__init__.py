"""Frozen configuration dataclasses, one module per area, defaults from the thesis.

Every tunable number of fishtrack lives in one of these dataclasses; each field's
docstring (the comment above it) names the equation or section of the thesis it comes
from. Configs are frozen and hashable, so they can be passed as static arguments to
``jax.jit``.
"""

from .batch import *  # noqa: F401,F403
from .camera import *  # noqa: F401,F403
from .dive_checks import *  # noqa: F401,F403
from .features import *  # noqa: F401,F403
from .fusion import *  # noqa: F401,F403
from .recognition import *  # noqa: F401,F403
from .sift import *  # noqa: F401,F403
from .sonar import *  # noqa: F401,F403
from .tuning import *  # noqa: F401,F403
from . import batch as _batch, camera as _camera, dive_checks as _dive_checks, features as _features, fusion as _fusion, recognition as _recognition
from . import sift as _sift, sonar as _sonar, tuning as _tuning

__all__ = [*_batch.__all__, *_camera.__all__, *_dive_checks.__all__, *_features.__all__, *_fusion.__all__, *_recognition.__all__, *_sift.__all__,
           *_sonar.__all__, *_tuning.__all__]
