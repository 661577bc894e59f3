"""The run folder's stage-1 store: Parquet chunks listed in a checksummed manifest.

Layout of one recording's output folder::

    manifest.json            what is finished: settings fingerprint, chunks, outputs
    stage1/chunk-00000.parquet  per-frame perception results, frames [first, stop)
    stage1-parts/            chunks of one-task-per-chunk runs, not yet listed (write_part)
    stage2/forward-00000.npz the EKF's stored forward pass while stage 2 runs (.forward_store)
    track.parquet, track.csv (+ track.csv.meta.json), summary.json, track.png, annotated.mp4

Every file is written under a temporary name and renamed (:mod:`.atomic`); a chunk counts as
finished only once the manifest lists it with its SHA-256, so a chunk file that a kill left
unlisted, or one whose bytes no longer match, is discarded and computed again. Multi-axis
columns (``tail_line`` (F, 2, 2)) are stored flattened, one Parquet column per element
(``tail_line#0`` …), their trailing shape in the manifest.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil
from typing import Any

import numpy as np

from . import atomic

__all__ = ["RunFolderError", "ChunkStore", "MANIFEST_NAME", "PARTS_DIR", "fingerprint",
           "write_part"]

MANIFEST_NAME = "manifest.json"
#: Where one-task-per-chunk runs (Dask) leave finished chunks for the recording to adopt.
PARTS_DIR = "stage1-parts"
FORMAT = "fishtrack-run"
VERSION = 1
#: Files the runner writes into a recording's folder, removed by ``--force``.
OUTPUT_NAMES = ("track.parquet", "track.csv", "track.csv.meta.json", "summary.json", "track.png",
                "innovations.png", "annotated.mp4")


class RunFolderError(ValueError):
    """An output folder that cannot be used as it is (other settings, unreadable manifest)."""


def fingerprint(settings: dict[str, Any]) -> str:
    """SHA-256 of the settings' canonical JSON (sorted keys): equal settings, equal print."""
    text = json.dumps(settings, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two settings dicts differ (for the refusal message)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def _write_parquet(path: pathlib.Path, columns: dict[str, np.ndarray],
                   what: str) -> tuple[int, dict[str, list[int]]]:
    """Write *columns* to *path* (write-then-rename), multi-axis ones flattened; returns the
    row count and each column's trailing shape."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    flat: dict[str, np.ndarray] = {}
    shapes: dict[str, list[int]] = {}
    rows = None
    for name, arr in columns.items():
        arr = np.asarray(arr)
        rows = arr.shape[0] if rows is None else rows
        if arr.shape[0] != rows:
            raise ValueError(f"{what}: column {name} has {arr.shape[0]} rows, others {rows}")
        shapes[name] = list(arr.shape[1:])
        if arr.ndim == 1:
            flat[name] = arr
        else:
            for j, col in enumerate(arr.reshape(rows, -1).T):
                flat[f"{name}#{j}"] = np.ascontiguousarray(col)
    with atomic.atomic_path(path) as tmp:
        pq.write_table(pa.table(flat), tmp, compression="zstd")
    return int(rows or 0), shapes


def write_part(folder: str | pathlib.Path, settings_fingerprint: str, index: int, first: int,
               stop: int, columns: dict[str, np.ndarray], problems: list[str]) -> pathlib.Path:
    """Write chunk *index* computed by a separate task (one Dask task per chunk) into
    ``folder/stage1-parts/``, for the recording's own store to adopt
    (:meth:`ChunkStore.adopt_parts`). The part never touches the manifest, so tasks of one
    recording can run at once; its sidecar (written last, both write-then-rename) holds the
    settings fingerprint and the part's SHA-256, so only a whole part of this run counts."""
    parts = pathlib.Path(folder) / PARTS_DIR
    parts.mkdir(parents=True, exist_ok=True)
    name = f"chunk-{index:05d}-{settings_fingerprint[:16]}"
    path = parts / f"{name}.parquet"
    rows, shapes = _write_parquet(path, columns, f"chunk {index}")
    meta = {"index": int(index), "file": path.name, "first_frame": int(first),
            "stop_frame": int(stop), "rows": rows, "sha256": atomic.sha256_file(path),
            "problems": list(problems), "column_shapes": shapes,
            "fingerprint": settings_fingerprint}
    atomic.write_text(parts / f"{name}.json", json.dumps(meta, sort_keys=True) + "\n")
    return path


class ChunkStore:
    """One recording's run folder: verify, resume, add chunks, read them back.

    Args:
        folder: the recording's output folder (created if missing).
        settings: every setting that decides the outputs (JSON-able); its
            :func:`fingerprint` must match a manifest already in the folder.
        force: start afresh in a folder that holds a run with other settings.

    Raises:
        RunFolderError: the folder holds a run with other settings (and not *force*), or
            its manifest cannot be read (and not *force*).
    """

    def __init__(self, folder: str | pathlib.Path, settings: dict[str, Any], *,
                 force: bool = False):
        self.folder = pathlib.Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.chunk_dir = self.folder / "stage1"
        self.settings = settings
        self.fingerprint = fingerprint(settings)
        self.discarded: list[str] = []
        atomic.remove_partials(self.folder)
        self.manifest = self._load_or_start(force)
        self._verify()

    # ------------------------------------------------------------------ manifest
    @property
    def path(self) -> pathlib.Path:
        return self.folder / MANIFEST_NAME

    def _fresh(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "fingerprint": self.fingerprint,
                "settings": self.settings, "chunks": [], "column_shapes": {},
                "stage1": {"complete": False}, "outputs": {}}

    def _wipe(self) -> None:
        shutil.rmtree(self.chunk_dir, ignore_errors=True)
        shutil.rmtree(self.folder / "stage2", ignore_errors=True)  # .forward_store's
        for name in (*OUTPUT_NAMES, MANIFEST_NAME):
            (self.folder / name).unlink(missing_ok=True)

    def _load_or_start(self, force: bool) -> dict[str, Any]:
        if not self.path.exists():
            stale = [n for n in OUTPUT_NAMES if (self.folder / n).exists()]
            if stale and not force:
                raise RunFolderError(
                    f"{self.folder}: holds {', '.join(stale)} but no {MANIFEST_NAME} (an "
                    "older or foreign run); pass --force to replace them, or choose another "
                    "--out")
            self._wipe()
            manifest = self._fresh()
            self._save(manifest)
            return manifest
        try:
            manifest = json.loads(self.path.read_text(encoding="utf-8"))
            if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
                raise ValueError(f"not a {FORMAT} v{VERSION} manifest")
        except (OSError, ValueError) as exc:
            if not force:
                raise RunFolderError(f"{self.path}: unreadable manifest ({exc}); pass --force "
                                     "to start this folder afresh") from exc
            manifest = None
        if manifest is not None and manifest.get("fingerprint") != self.fingerprint:
            if not force:
                keys = _diff(manifest.get("settings", {}), self.settings)
                raise RunFolderError(
                    f"{self.folder}: holds a run with other settings (differ: "
                    f"{', '.join(keys[:6]) or 'fingerprint'}{' …' if len(keys) > 6 else ''}); "
                    "pass --force to replace it, or choose another --out")
            manifest = None
        if manifest is None:
            self._wipe()
            manifest = self._fresh()
            self._save(manifest)
        return manifest

    def _save(self, manifest: dict[str, Any] | None = None) -> None:
        manifest = self.manifest if manifest is None else manifest
        atomic.write_text(self.path, json.dumps(manifest, indent=1, sort_keys=True) + "\n")

    def _verify(self) -> None:
        """Drop listed chunks whose file is gone or altered, delete unlisted chunk files."""
        kept = []
        for c in self.manifest["chunks"]:
            p = self.folder / c["file"]
            if p.is_file() and atomic.sha256_file(p) == c["sha256"]:
                kept.append(c)
            else:
                self.discarded.append(f"{p}: {'checksum mismatch' if p.is_file() else 'missing'}"
                                      "; chunk discarded and computed again")
                p.unlink(missing_ok=True)
        # a chunk's file, and the SIFT tracker's state saved with it (.sift_chunks)
        listed = {c["file"] for c in kept} | {c["state_file"] for c in kept if "state_file" in c}
        if self.chunk_dir.is_dir():
            for p in sorted(self.chunk_dir.iterdir()):
                if p.relative_to(self.folder).as_posix() not in listed:
                    self.discarded.append(f"{p}: not in the manifest (an unfinished write); "
                                          "discarded")
                    p.unlink()
        # stage 2's stored forward pass (.forward_store): unlisted files are unfinished writes
        stage2 = self.folder / "stage2"
        if stage2.is_dir():
            listed2 = {e["file"] for e in (self.manifest.get("stage2") or {}).get("chunks", {}).values()}
            for p in sorted(stage2.iterdir()):
                if p.relative_to(self.folder).as_posix() not in listed2:
                    p.unlink()
        if len(kept) != len(self.manifest["chunks"]):
            self.manifest["stage1"] = {"complete": False}
            self.manifest["outputs"] = {}
            self.manifest["chunks"] = kept
            self._save()  # only when something changed: a finished folder stays untouched

    # ------------------------------------------------------------------ chunks
    def done_chunks(self) -> dict[int, dict[str, Any]]:
        """Finished chunks by index."""
        return {int(c["index"]): c for c in self.manifest["chunks"]}

    def write_chunk(self, index: int, first: int, stop: int, columns: dict[str, np.ndarray],
                    problems: list[str], extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write chunk *index* (frames [first, stop)) and list it in the manifest."""
        self.chunk_dir.mkdir(exist_ok=True)
        rel = f"stage1/chunk-{index:05d}.parquet"
        path = self.folder / rel
        rows, shapes = _write_parquet(path, columns, f"chunk {index}")
        self.manifest["column_shapes"].update(shapes)
        entry = {"index": int(index), "file": rel, "first_frame": int(first),
                 "stop_frame": int(stop), "rows": int(rows),
                 "sha256": atomic.sha256_file(path), "problems": list(problems),
                 **(extra or {})}
        self._list(entry)
        return entry

    def drop_state(self, index: int) -> None:
        """Forget chunk *index*'s saved tracker state (a later chunk's supersedes it)."""
        for c in self.manifest["chunks"]:
            if c["index"] == index and "state_file" in c:
                rel = c.pop("state_file")
                c.pop("state_sha256", None)
                self._save()
                (self.folder / rel).unlink(missing_ok=True)

    def _list(self, entry: dict[str, Any]) -> None:
        self.manifest["chunks"] = sorted(
            [c for c in self.manifest["chunks"] if c["index"] != entry["index"]] + [entry],
            key=lambda c: c["index"])
        self._save()

    def adopt_parts(self) -> list[int]:
        """List the chunks that separate tasks left in ``stage1-parts/`` (:func:`write_part`).

        A part counts when its sidecar names this run's settings fingerprint and its bytes
        match the sidecar's SHA-256; it is renamed into ``stage1/`` and listed, as if this
        store had written it. Anything else there (other settings, a damaged or unfinished
        part, a chunk already listed) is removed. Returns the adopted chunks' indices."""
        parts = self.folder / PARTS_DIR
        if not parts.is_dir():
            return []
        done = self.done_chunks()
        adopted = []
        for meta in sorted(parts.glob("chunk-*.json")):
            try:
                e = json.loads(meta.read_text(encoding="utf-8"))
                src = parts / e["file"]
                good = (e["fingerprint"] == self.fingerprint and int(e["index"]) not in done
                        and src.is_file() and atomic.sha256_file(src) == e["sha256"])
            except (OSError, ValueError, KeyError, TypeError):
                good, src = False, None
            if good:
                self.chunk_dir.mkdir(exist_ok=True)
                rel = f"stage1/chunk-{int(e['index']):05d}.parquet"
                os.replace(src, self.folder / rel)
                self.manifest["column_shapes"].update(e["column_shapes"])
                self._list({"index": int(e["index"]), "file": rel,
                            "first_frame": int(e["first_frame"]),
                            "stop_frame": int(e["stop_frame"]), "rows": int(e["rows"]),
                            "sha256": e["sha256"], "problems": list(e["problems"])})
                adopted.append(int(e["index"]))
            elif src is not None:
                src.unlink(missing_ok=True)
            meta.unlink(missing_ok=True)
        for p in parts.iterdir():  # orphaned parquet files (no sidecar: an unfinished task)
            p.unlink(missing_ok=True)
        parts.rmdir()
        return adopted

    def mark_stage1_complete(self, info: dict[str, Any]) -> None:
        self.manifest["stage1"] = {"complete": True, **info}
        self._save()

    def read_columns(self) -> dict[str, np.ndarray]:
        """All finished chunks' columns, concatenated in frame order, multi-axis restored."""
        import pyarrow.parquet as pq

        parts: dict[str, list[np.ndarray]] = {}
        shapes = self.manifest["column_shapes"]
        for c in sorted(self.manifest["chunks"], key=lambda c: c["first_frame"]):
            table = pq.read_table(self.folder / c["file"])
            for name, shape in shapes.items():
                if not shape:
                    arr = table.column(name).to_numpy()
                else:
                    k = int(np.prod(shape))
                    arr = np.stack([table.column(f"{name}#{j}").to_numpy() for j in range(k)],
                                   axis=1).reshape((table.num_rows, *shape))
                parts.setdefault(name, []).append(arr)
        return {k: np.concatenate(v) for k, v in parts.items()}

    def problems(self) -> list[str]:
        out: list[str] = []
        for c in self.manifest["chunks"]:
            out += [p for p in c["problems"] if p not in out]
        return out

    # ------------------------------------------------------------------ outputs
    def record_outputs(self, names: list[str]) -> None:
        self.manifest["outputs"] = {n: atomic.sha256_file(self.folder / n) for n in names}
        self._save()

    def outputs_intact(self) -> bool:
        """Whether an earlier run finished every output and none has changed since."""
        outs = self.manifest.get("outputs") or {}
        if not outs or not self.manifest["stage1"].get("complete"):
            return False
        return all((self.folder / n).is_file() and atomic.sha256_file(self.folder / n) == h
                   for n, h in outs.items())

    def clear_outputs(self) -> None:
        """Forget (and remove) the outputs: stage 2 is about to write them again."""
        self.manifest["outputs"] = {}
        self._save()
        for name in OUTPUT_NAMES:
            (self.folder / name).unlink(missing_ok=True)
