"""Stage 2's stored forward pass: the EKF's chunks in the run folder, under the manifest.

``fishtrack_jax.estimation.chunked`` filters a long measurement stream chunk by chunk and
hands each chunk's forward pass (states, covariances, predictions, the carry after it) to a
``ChunkStorage``; this is the run folder's: ``stage2/forward-NNNNN.npz``, each written
under a temporary name and renamed (:mod:`.atomic`), then listed in ``manifest.json``'s
``stage2`` section with its SHA-256, under the stream's fingerprint
(``chunked.stream_fingerprint``: the rows, parameters, prior, chunk length and options). A
run killed in stage 2 resumes the forward pass after the last listed chunk; chunks of another
stream (other stage-1 results or settings) are dropped at ``begin``; a listed chunk whose
bytes changed counts as not stored. Once the outputs are written the chunks are removed
(:meth:`ForwardPassStore.clear`): a finished recording does not need them.
"""

from __future__ import annotations

import hashlib
import io
import shutil
from typing import TYPE_CHECKING

import numpy as np

from . import atomic

if TYPE_CHECKING:
    from .store import ChunkStore

__all__ = ["ForwardPassStore", "STAGE2_DIR"]

#: The run folder's subfolder of stored forward-pass chunks.
STAGE2_DIR = "stage2"


class ForwardPassStore:
    """A ``chunked.ChunkStorage`` in a recording's run folder (see the module).

    ``reused`` / ``computed`` count the chunks loaded from / saved to the folder by this
    process (the summary's run facts)."""

    def __init__(self, store: ChunkStore) -> None:
        self.store = store
        self.folder = store.folder / STAGE2_DIR
        self._verified: set[int] = set()
        self.reused = 0
        self.computed = 0

    def _section(self) -> dict:
        return self.store.manifest.setdefault("stage2", {"fingerprint": None, "chunks": {}})

    def begin(self, fingerprint: str) -> None:
        sec = self._section()
        if sec.get("fingerprint") != fingerprint:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.store.manifest["stage2"] = {"fingerprint": fingerprint, "chunks": {}}
            self.store._save()
        self._verified.clear()

    def save(self, index: int, arrays: dict[str, np.ndarray]) -> None:
        self.folder.mkdir(exist_ok=True)
        rel = f"{STAGE2_DIR}/forward-{index:05d}.npz"
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        data = buf.getvalue()
        atomic.write_bytes(self.store.folder / rel, data)
        self._section()["chunks"][str(index)] = {"file": rel, "sha256": hashlib.sha256(data).hexdigest()}
        self.store._save()
        self._verified.add(index)
        self.computed += 1

    def load(self, index: int) -> dict[str, np.ndarray] | None:
        entry = self._section()["chunks"].get(str(index))
        if entry is None:
            return None
        path = self.store.folder / entry["file"]
        if index not in self._verified:
            if not path.is_file() or atomic.sha256_file(path) != entry["sha256"]:
                self.store.discarded.append(f"{path}: {'checksum mismatch' if path.is_file() else 'missing'}; "
                                            "forward-pass chunk computed again")
                del self._section()["chunks"][str(index)]
                self.store._save()
                return None
            self._verified.add(index)
            self.reused += 1
        with np.load(path) as z:
            return {k: z[k] for k in z.files}

    def clear(self) -> None:
        """Forget and remove the stored chunks (the outputs are written)."""
        if self.store.manifest.pop("stage2", None) is not None:
            self.store._save()
        shutil.rmtree(self.folder, ignore_errors=True)
