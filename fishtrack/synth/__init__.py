"""Synthetic video with exact truth.

- Dives: a largemouth-bass-like fish rendered through murky water. `make_dive` writes a dive
  folder (see `fishtrack.dive`) for one of the scenario presets in `SCENARIOS`;
  `FishTrajectory` is the seeded smooth 3-D trajectory the fish follows, which the sonar
  simulator also uses.
- Tracking sequences that look like real footage (textured natural backgrounds, camera pan
  and shake, similar fish crossing, motion blur): `tracking_sequence` streams the frames of
  one of `TRACKING_PRESETS` with its `SequenceTruth`; `write_tracking_sequence` writes one.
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
from ..core.config.synthetic_dive import DEFAULT_DIVE_CONFIG as DEFAULT_DIVE_CONFIG
from ..core.config.synthetic_dive import DiveConfig as DiveConfig
from .presets import TRACKING_PRESETS as TRACKING_PRESETS
from .presets import TrackingPreset as TrackingPreset
from .presets import get_tracking_preset as get_tracking_preset
from .sequence import SequenceTruth as SequenceTruth
from .sequence import TrackingScene as TrackingScene
from .sequence import tracking_sequence as tracking_sequence
from .sequence import write_tracking_sequence as write_tracking_sequence

__all__ = [
    "make_dive", "load_truth_masks", "default_fps", "TRUTH_COLUMNS", "TRUTH_NAME",
    "MASKS_NAME", "DiveRenderer", "FishGeometry", "SCENARIOS", "Scenario", "WaterParams",
    "get_scenario", "FishState", "FishTrajectory", "DiveConfig", "DEFAULT_DIVE_CONFIG",
    "TRACKING_PRESETS", "TrackingPreset", "get_tracking_preset", "SequenceTruth",
    "TrackingScene", "tracking_sequence", "write_tracking_sequence",
]
