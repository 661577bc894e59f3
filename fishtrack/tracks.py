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
and frames the CSV with two comment lines, so that a file cut short (a copy interrupted, a disk
full, a writer killed by older code) is refused rather than read as a shorter track::

    # fishtrack-track rows=1800
    frame,time_s,valid,x_px,y_px,...
    0,0,1,160.2,120.4,...
    ...
    # end rows=1800 sha256=<hex SHA-256 of every byte before this line>

`Track.read_csv` checks both; a file without the first line (older, or hand-made) still reads,
and ``track.info["integrity"]`` says it was not verified. Readers such as pandas take the
file with ``comment="#"``.
"""

from __future__ import annotations

import csv
import hashlib
import io
import pathlib
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .atomic import atomic_write_bytes

BASE_COLUMNS = ("frame", "time_s", "valid", "x_px", "y_px")
FUSED_COLUMNS = ("range_m", "bearing_rad", "depth_m", "x_b_m", "y_b_m", "z_b_m")

#: First line of a track file: declares the row count (checked on read).
HEAD_PREFIX = "# fishtrack-track rows="
#: Last line of a track file: the row count again and the SHA-256 of all bytes before it.
END_PREFIX = "# end rows="
_HEAD_RE = re.compile(r"^# fishtrack-track rows=(\d+)\r?\n?$")
_END_RE = re.compile(r"^# end rows=(\d+) sha256=([0-9a-f]{64})\r?\n?$")

#: ``Track.info["integrity"]`` of a file that carried the two lines and passed both checks.
INTEGRITY_VERIFIED = "verified: row count and sha256 match"
#: ... of a file without them (older writer, hand-made): read as it is.
INTEGRITY_UNVERIFIED = ("unverified: no '# fishtrack-track rows=' line (older or hand-made "
                        "file); a truncation could not be detected")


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
        """Write the track as CSV (framed by the row-count and checksum lines of the module
        docstring), atomically: a kill during the write leaves the older file or none.

        Returns the path.
        """
        path = pathlib.Path(path)
        names = self.ordered_names()
        cols = [self.columns[n] for n in names]
        buf = io.StringIO(newline="")
        buf.write(f"{HEAD_PREFIX}{len(self)}\n")
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(names)
        for i in range(len(self)):
            w.writerow([_fmt(c[i]) for c in cols])
        body = buf.getvalue().encode("utf-8")
        end = f"{END_PREFIX}{len(self)} sha256={hashlib.sha256(body).hexdigest()}\n"
        atomic_write_bytes(path, body + end.encode("utf-8"))
        return path

    @classmethod
    def read_csv(cls, path: str | pathlib.Path) -> "Track":
        """Read a track written by :meth:`to_csv` (numeric columns as float, flags as bool).

        A file that starts with the ``# fishtrack-track rows=N`` line must end with the
        matching ``# end rows=N sha256=...`` line, hold N rows and match the checksum. A file
        without the first line is read as it is; ``info["integrity"]`` says which.

        Raises:
            TrackFileError: empty file, a declared file whose end line is missing (cut short),
                a row count or checksum that does not match, a row with the wrong number of
                fields; the message names the file and the rows found vs declared.
        """
        path = pathlib.Path(path)
        data = path.read_bytes()
        if not data:
            raise TrackFileError(f"{path}: empty track file")
        lines = data.splitlines(keepends=True)
        integrity = INTEGRITY_UNVERIFIED
        head = _HEAD_RE.match(lines[0].decode("utf-8", "replace"))
        if head is not None:
            declared = int(head.group(1))
            end = _END_RE.match(lines[-1].decode("utf-8", "replace")) if len(lines) > 1 else None
            n_body = sum(1 for ln in lines[2:] if ln.strip() and not ln.startswith(b"#"))
            if end is None:
                raise TrackFileError(
                    f"{path}: truncated track file: {n_body} rows found, {declared} declared "
                    f"by its first line, and the closing '{END_PREFIX}N sha256=...' line is "
                    "missing (the write was cut short)")
            if int(end.group(1)) != declared or n_body != declared:
                raise TrackFileError(
                    f"{path}: {n_body} rows found, {declared} declared (first line) and "
                    f"{end.group(1)} (last line)")
            body = data[:len(data) - len(lines[-1])]
            if hashlib.sha256(body).hexdigest() != end.group(2):
                raise TrackFileError(f"{path}: checksum mismatch: the file was altered after "
                                     f"it was written ({n_body} rows, as declared)")
            lines = lines[1:-1]
            integrity = INTEGRITY_VERIFIED
        text = b"".join(lines).decode("utf-8")
        rows = [r for r in csv.reader(io.StringIO(text, newline="")) if r]
        if not rows:
            raise TrackFileError(f"{path}: no header line")
        header, body_rows = rows[0], rows[1:]
        for line, row in enumerate(body_rows, start=2 + (head is not None)):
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
