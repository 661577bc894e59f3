"""Synthetic dives: a largemouth-bass-like fish rendered through murky water, with exact truth.

`make_dive` writes a dive folder (see `fishtrack.dive`) for one of the scenario presets in
`SCENARIOS`; `FishTrajectory` is the seeded smooth 3-D trajectory the fish follows, which the
sonar simulator also uses.
"""

from ._make import MASKS_NAME as MASKS_NAME
from ._make import TRUTH_COLUMNS as TRUTH_COLUMNS
from ._make import TRUTH_NAME as TRUTH_NAME
from ._make import default_fps as default_fps
from ._make import load_truth_masks as load_truth_masks
from ._make import make_dive as make_dive
from .render import DiveRenderer as DiveRenderer
from .render import FishGeometry as FishGeometry
from .scenarios import SCENARIOS as SCENARIOS
from .scenarios import Scenario as Scenario
from .scenarios import WaterParams as WaterParams
from .scenarios import get_scenario as get_scenario
from .trajectory import FishState as FishState
from .trajectory import FishTrajectory as FishTrajectory

__all__ = [
    "make_dive", "load_truth_masks", "default_fps", "TRUTH_COLUMNS", "TRUTH_NAME",
    "MASKS_NAME", "DiveRenderer", "FishGeometry", "SCENARIOS", "Scenario", "WaterParams",
    "get_scenario", "FishState", "FishTrajectory",
]
