"""The result of tracking a recording: one row per video frame, written as CSV.

Columns begin ``frame,time_s,valid,x_px,y_px`` (the fish's image position). When a fused
state exists they go on with ``range_m,bearing_rad,depth_m,x_b_m,y_b_m,z_b_m`` and a
``_sd`` standard deviation for each (the README's track columns). ``range_m``, ``bearing_rad`` and
``depth_m`` are relative to the camera (as in a synthetic dive's ``truth.csv``: Euclidean
range, bearing atan2(Y, X) positive to starboard, depth Z positive down); ``x_b_m``,
``y_b_m``, ``z_b_m`` are the fish's position in the vehicle's body frame (X forward,
Y starboard, Z down, eq. 5.14). Further columns (orientation, feature sizes, monocular
range, velocity, which sensors contributed) follow.
"""

from __future__ import annotations

import csv
import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

BASE_COLUMNS = ("frame", "time_s", "valid", "x_px", "y_px")
FUSED_COLUMNS = ("range_m", "bearing_rad", "depth_m", "x_b_m", "y_b_m", "z_b_m")


@dataclass
class Track:
    """Per-frame track of one fish.

    Attributes:
        columns: ordered mapping of column name → 1-D numpy array, all the same length.
        method: "gabor" or "sift"; backend: "jax" or "torch".
        problems: what went wrong on the way (unreadable frames, sonar errors), with where.
        contacts: the sonar contacts used (may be empty).
        info: free-form run information (timings, configs).
    """

    columns: dict[str, np.ndarray]
    method: str = "gabor"
    backend: str = "jax"
    problems: list[str] = field(default_factory=list)
    contacts: list[Any] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        lengths = {k: len(v) for k, v in self.columns.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"track columns differ in length: {lengths}")
        missing = [c for c in BASE_COLUMNS if c not in self.columns]
        if missing:
            raise ValueError(f"track lacks the base columns {missing}")

    def __len__(self) -> int:
        return len(self.columns["frame"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def has_fused_state(self) -> bool:
        return all(c in self.columns for c in FUSED_COLUMNS)

    def ordered_names(self) -> list[str]:
        names = list(BASE_COLUMNS)
        if self.has_fused_state:
            names += list(FUSED_COLUMNS)
            names += [f"{c}_sd" for c in FUSED_COLUMNS if f"{c}_sd" in self.columns]
        names += [c for c in self.columns if c not in names]
        return names

    def to_csv(self, path: str | pathlib.Path) -> pathlib.Path:
        """Write the track as CSV (header line, one row per frame); returns the path."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = self.ordered_names()
        cols = [self.columns[n] for n in names]
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for i in range(len(self)):
                w.writerow([_fmt(c[i]) for c in cols])
        return path

    @classmethod
    def read_csv(cls, path: str | pathlib.Path) -> "Track":
        """Read a track written by :meth:`to_csv` (numeric columns as float, flags as bool)."""
        path = pathlib.Path(path)
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise ValueError(f"{path}: empty track file")
        header, body = rows[0], rows[1:]
        columns: dict[str, np.ndarray] = {}
        for j, name in enumerate(header):
            raw = [r[j] for r in body]
            if name in ("frame",):
                columns[name] = np.array([int(v) for v in raw], dtype=np.int64)
            elif name == "valid" or name.endswith("_valid"):
                columns[name] = np.array([v in ("1", "True", "true") for v in raw], dtype=bool)
            else:
                try:
                    columns[name] = np.array([float(v) if v != "" else np.nan for v in raw])
                except ValueError:
                    columns[name] = np.array(raw, dtype=object)
        return cls(columns=columns)


def _fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else f"{float(v):.6g}"
    return str(v)
