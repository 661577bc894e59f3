"""The result of tracking a recording: one row per video frame, written as CSV.

Columns begin ``frame,time_s,valid,x_px,y_px`` (the fish's image position). When a fused
state exists they go on with ``range_m,bearing_rad,depth_m,x_b_m,y_b_m,z_b_m`` and a
``_sd`` standard deviation for each (the README's track columns). ``range_m``, ``bearing_rad`` and
``depth_m`` are relative to the camera (as in a synthetic dive's ``truth.csv``: Euclidean
range, bearing atan2(Y, X) positive to starboard, depth Z positive down); ``x_b_m``,
``y_b_m``, ``z_b_m`` are the fish's position in the vehicle's body frame (X forward,
Y starboard, Z down, eq. 5.14). Further columns (orientation, feature sizes, monocular
range, velocity, which sensors contributed) follow.

Integrity: `Track.to_csv` writes the file atomically (write-then-rename, `fishtrack.atomic`)
and beside it a sidecar ``<name>.meta.json``::

    {"format": "fishtrack-track", "version": 1, "rows": 1800, "sha256": "<hex of the CSV>",
     "columns": ["frame", "time_s", ...]}

so that a CSV cut short (a copy interrupted, a disk full, a writer killed by older code) or
altered is refused by `Track.read_csv` rather than read as a shorter track. The CSV itself
stays plain (header line, one row per frame) for any CSV reader. A CSV without a sidecar
(older, or hand-made) still reads, and ``track.info["integrity"]`` says it was not verified.
"""

from __future__ import annotations

import csv
import hashlib
import io
import pathlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .atomic import atomic_write_bytes, atomic_write_text

BASE_COLUMNS = ("frame", "time_s", "valid", "x_px", "y_px")
FUSED_COLUMNS = ("range_m", "bearing_rad", "depth_m", "x_b_m", "y_b_m", "z_b_m")

#: Appended to a track CSV's file name to name its sidecar (rows, checksum, columns).
SIDECAR_SUFFIX = ".meta.json"
TRACK_FORMAT = "fishtrack-track"
TRACK_FORMAT_VERSION = 1

#: ``Track.info["integrity"]`` of a file whose sidecar matched (rows and sha256).
INTEGRITY_VERIFIED = "verified: row count and sha256 match the sidecar"
#: ... of a file without a sidecar (older writer, hand-made): read as it is.
INTEGRITY_UNVERIFIED = ("unverified: no sidecar <name>.meta.json (older or hand-made file); "
                        "a truncation could not be detected")


def sidecar_path(path: str | pathlib.Path) -> pathlib.Path:
    """The sidecar of a track CSV: ``track.csv`` → ``track.csv.meta.json``."""
    path = pathlib.Path(path)
    return path.with_name(path.name + SIDECAR_SUFFIX)


class TrackFileError(ValueError):
    """A track CSV is truncated, altered or malformed; the message names the file and says
    how many rows were found against how many were declared."""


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
        """Write the track as CSV (header line, one row per frame) and its sidecar
        ``<name>.meta.json`` (rows, SHA-256, columns), each atomically: a kill during the
        write leaves the older pair, or a complete CSV without sidecar (read unverified),
        never a half-written CSV that reads as a track.

        Returns the CSV's path.
        """
        path = pathlib.Path(path)
        names = self.ordered_names()
        cols = [self.columns[n] for n in names]
        buf = io.StringIO(newline="")
        w = csv.writer(buf, lineterminator="\r\n")  # csv's default, as before
        w.writerow(names)
        for i in range(len(self)):
            w.writerow([_fmt(c[i]) for c in cols])
        data = buf.getvalue().encode("utf-8")
        meta = sidecar_path(path)
        # The old sidecar goes first: a kill before the new one is written must not leave it
        # describing the new CSV.
        meta.unlink(missing_ok=True)
        atomic_write_bytes(path, data)
        atomic_write_text(meta, json.dumps(
            {"format": TRACK_FORMAT, "version": TRACK_FORMAT_VERSION, "rows": len(self),
             "sha256": hashlib.sha256(data).hexdigest(), "columns": names}, indent=1) + "\n")
        return path

    @classmethod
    def read_csv(cls, path: str | pathlib.Path) -> "Track":
        """Read a track written by :meth:`to_csv` (numeric columns as float, flags as bool).

        With a sidecar ``<name>.meta.json`` the CSV must hold its row count and match its
        checksum; without one the file is read as it is. ``info["integrity"]`` says which.

        Raises:
            TrackFileError: empty file, a row count or checksum that does not match the
                sidecar (the message names the file and the rows found vs declared), an
                unreadable sidecar, a row with the wrong number of fields.
        """
        path = pathlib.Path(path)
        data = path.read_bytes()
        if not data:
            raise TrackFileError(f"{path}: empty track file")
        lines = data.splitlines(keepends=True)
        integrity = INTEGRITY_UNVERIFIED
        meta_path = sidecar_path(path)
        if meta_path.is_file():
            try:
                meta = json.loads(meta_path.read_text(encoding="utf-8"))
                declared, digest = int(meta["rows"]), str(meta["sha256"])
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise TrackFileError(f"{meta_path}: unreadable track sidecar: {exc}") from exc
            n_body = sum(1 for ln in lines[1:] if ln.strip())
            if n_body != declared:
                cut = " (truncated: the write was cut short)" if n_body < declared else ""
                raise TrackFileError(f"{path}: {n_body} rows found, {declared} declared by "
                                     f"{meta_path.name}{cut}")
            if hashlib.sha256(data).hexdigest() != digest:
                raise TrackFileError(f"{path}: checksum mismatch against {meta_path.name}: "
                                     f"the file was altered after it was written "
                                     f"({n_body} rows, as declared)")
            integrity = INTEGRITY_VERIFIED
        text = b"".join(lines).decode("utf-8")
        rows = [r for r in csv.reader(io.StringIO(text, newline="")) if r]
        if not rows:
            raise TrackFileError(f"{path}: no header line")
        header, body_rows = rows[0], rows[1:]
        for line, row in enumerate(body_rows, start=2):
            if len(row) != len(header):
                raise TrackFileError(f"{path}: line {line}: {len(row)} fields, header has "
                                     f"{len(header)}")
        columns: dict[str, np.ndarray] = {}
        for j, name in enumerate(header):
            raw = [r[j] for r in body_rows]
            if name in ("frame",):
                columns[name] = np.array([int(v) for v in raw], dtype=np.int64)
            elif name == "valid" or name.endswith("_valid"):
                columns[name] = np.array([v in ("1", "True", "true") for v in raw], dtype=bool)
            else:
                try:
                    columns[name] = np.array([float(v) if v != "" else np.nan for v in raw])
                except ValueError:
                    columns[name] = np.array(raw, dtype=object)
        return cls(columns=columns, info={"integrity": integrity})


def _fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else f"{float(v):.6g}"
    return str(v)
