"""The EKF and RTS smoother over a long stream in fixed-size chunks, the forward pass kept in
a chunk store (on disk in a batch run) rather than in memory (issue 14).

``ekf_filter`` is one ``lax.scan`` over the whole stream: its output (≈ 180 floats a row:
the transition, the predicted and filtered states and covariances) grows with the
recording. Here the same scan runs chunk by chunk of ``chunk_rows`` rows, each started from
the ``FilterCarry`` the previous one ended with (one compiled shape for every chunk: the last
is padded with ``pad_stream``'s no-op rows, which come after every real row and change
nothing before them). Each chunk's forward pass goes to a ``ChunkStorage`` as soon as it is
made, with the carry after it, so a run stopped in the forward pass resumes from the last
stored chunk. The smoother then runs once, backwards, chunk by chunk, reading each chunk
back: ``rts_smooth`` over the chunk plus the next chunk's first row, whose filtered state is
replaced by its smoothed one (the recursion's carry). The per-frame read-out
(``frame_estimates``) is taken chunk by chunk from the same pass.

Only the per-row scalars (times, flags, NIS, acceptance: what the diagnostics read) and the
per-frame read-out are kept in memory. The result equals ``run_ekf``'s bit for bit on a CPU
(the same scan body on the same rows; ``tests/test_batch_stage2_chunks.py``): the chunk
boundary changes where a scan starts, not any operation.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import jax.numpy as jnp
import numpy as np

from .. import executables
from .ekf import (SENSOR_SONAR, FilterCarry, FilterOutput, FrameEstimate, SmootherOutput, ekf_filter,
                  filter_options, frame_estimates, initial_carry, initial_state, require_finite_estimates,
                  resolve_fusion_params, rts_smooth, with_time_origin)
from .measurements import MeasurementStream, pad_stream
from .params import FusionParams
from .sensor_models import KIND_SONAR

__all__ = ["ChunkStorage", "MemoryChunkStorage", "FORWARD_FIELDS", "ROW_FIELDS", "chunked_filter",
           "chunked_smooth", "chunked_frame_estimates", "run_ekf_chunked", "stream_fingerprint",
           "filter_options"]  # filter_options: ekf's, re-exported (the chunked pass's keywords)

#: The per-row fields of ``FilterOutput`` the smoother and read-out need: stored, not kept.
FORWARD_FIELDS = ("x", "P", "x_pred", "P_pred", "F")
#: The per-row scalars kept in memory (the diagnostics' and the NIS columns' inputs).
ROW_FIELDS = ("times", "dt", "nis", "dof", "kind", "accepted", "flags", "loglik")


# The chunked pass's three programs, kept in the compiled-program cache when it is on (the
# command line; :mod:`fishtrack_jax.executables`: a warm process loads each binary instead of
# tracing and lowering it again; the same binaries, so the same numbers); with it off these
# are calls of the jitted functions.
_ekf_filter = executables.persistent(ekf_filter, "ekf_filter")
_rts_smooth = executables.persistent(rts_smooth, "rts_smooth")
_frame_estimates = executables.persistent(frame_estimates, "frame_estimates")


@runtime_checkable  # so that a runtime type check (beartype) can test an argument against it
class ChunkStorage(Protocol):
    """Where the forward pass goes: ``begin(fingerprint)`` before the first chunk (a store
    holding chunks of another fingerprint drops them: ``stream_fingerprint``),
    ``save(i, arrays)`` chunk i's arrays (str → numpy) once it is finished, ``load(i)`` them
    back or None when chunk i is not (or no longer validly) stored."""

    def begin(self, fingerprint: str) -> None: ...

    def save(self, index: int, arrays: dict[str, np.ndarray]) -> None: ...

    def load(self, index: int) -> dict[str, np.ndarray] | None: ...


class MemoryChunkStorage:
    """A ``ChunkStorage`` in a dict (tests, and runs without a folder)."""

    def __init__(self) -> None:
        self.chunks: dict[int, dict[str, np.ndarray]] = {}
        self.fingerprint: str | None = None

    def begin(self, fingerprint: str) -> None:
        if fingerprint != self.fingerprint:
            self.chunks.clear()
        self.fingerprint = fingerprint

    def save(self, index: int, arrays: dict[str, np.ndarray]) -> None:
        self.chunks[index] = {k: np.array(v) for k, v in arrays.items()}

    def load(self, index: int) -> dict[str, np.ndarray] | None:
        return self.chunks.get(index)


def _n_chunks(n: int, chunk_rows: int) -> int:
    return -(-n // chunk_rows)


def _chunk_stream(stream: MeasurementStream, a: int, b: int) -> MeasurementStream:
    # rows [a, b) of a stream whose length is a whole number of chunks (numpy slices, one
    # transfer each when the filter is called)
    def cut(v):
        return None if v is None else np.asarray(v)[a:b]
    return stream._replace(times=cut(stream.times), kind=cut(stream.kind), z=cut(stream.z), R=cut(stream.R),
                           valid=cut(stream.valid), frame=cut(stream.frame), contact=cut(stream.contact),
                           confidence=cut(stream.confidence))


def stream_fingerprint(stream: MeasurementStream, params: FusionParams, x0, P0, chunk_rows: int,
                       options: dict) -> str:
    """SHA-256 of everything a stored forward pass depends on: the stream's rows, the
    parameters, the prior, the chunk length and the filter's options. A store holding
    chunks under another fingerprint holds another filter's chunks."""
    h = hashlib.sha256()
    h.update(repr((int(chunk_rows), sorted((k, repr(v)) for k, v in options.items()))).encode())
    for v in (stream.times, stream.kind, stream.z, stream.R, stream.valid, stream.frame, stream.contact,
              stream.confidence, *params, x0, P0):
        a = np.ascontiguousarray(np.asarray(v)) if v is not None else np.zeros(0)
        h.update(repr((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def chunked_filter(stream: MeasurementStream, geometry, params: FusionParams, x0, P0, *, chunk_rows: int,
                   storage: ChunkStorage, on_chunk: Callable[[int, int, bool], None] | None = None,
                   **options) -> tuple[FilterOutput, int, int]:
    """``ekf_filter`` over the stream in chunks of ``chunk_rows`` rows, each chunk's forward
    pass saved to ``storage`` (with the carry after it) as soon as it is computed.

    Chunks already in ``storage`` are not computed again: the pass resumes after the last
    stored one, from its carry. ``options``: ``ekf_filter``'s static keywords.
    ``on_chunk(i, n_chunks, reused)`` is called after each chunk.

    Returns:
        (a ``FilterOutput`` of the per-row scalars ``ROW_FIELDS`` over the whole padded stream
        — the other fields empty, (0, …): they are in ``storage`` —, the number of chunks,
        the chunk length: ``chunk_rows``, or the stream's length when that is shorter).

    Raises:
        ValueError: ``chunk_rows`` < 1 or an empty stream.
    """
    n = int(np.asarray(stream.times).shape[0])
    if chunk_rows < 1:
        raise ValueError(f"chunked_filter: chunk_rows must be ≥ 1, got {chunk_rows}")
    if n == 0:
        raise ValueError("chunked_filter: the measurement stream is empty")
    chunk_rows = min(int(chunk_rows), n)  # a stream shorter than a chunk is one chunk
    n_chunks = _n_chunks(n, chunk_rows)
    stream = pad_stream(stream, n_chunks * chunk_rows)  # the last chunk: no-op rows, one shape
    storage.begin(stream_fingerprint(stream, params, x0, P0, chunk_rows, options))
    layout_kw = {k: options[k] for k in ("model", "pixel_bias", "mono_bias") if k in options}
    carry = initial_carry(np.asarray(stream.times)[0], x0, P0, params, **layout_kw)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ROW_FIELDS}
    for i in range(n_chunks):
        got = storage.load(i)
        reused = got is not None
        if got is None:
            chunk = _chunk_stream(stream, i * chunk_rows, (i + 1) * chunk_rows)
            out, carry = _ekf_filter(chunk, geometry, params, x0, P0, carry=carry, **options)
            got = {k: np.asarray(getattr(out, k)) for k in FORWARD_FIELDS + ROW_FIELDS}
            got.update({f"carry_{k}": np.asarray(v) for k, v in carry._asdict().items()})
            storage.save(i, got)
        else:
            carry = FilterCarry(*(jnp.asarray(got[f"carry_{k}"]) for k in FilterCarry._fields))
        for k in ROW_FIELDS:
            rows[k].append(got[k])
        del got
        if on_chunk is not None:
            on_chunk(i, n_chunks, reused)
    dtype = np.asarray(x0).dtype
    n_x = int(np.asarray(x0).shape[0])
    empty = {"x": (0, n_x), "P": (0, n_x, n_x), "x_pred": (0, n_x), "P_pred": (0, n_x, n_x),
             "F": (0, n_x, n_x), "innovation": (0, 3), "S": (0, 3, 3)}
    fields = {k: np.concatenate(v) for k, v in rows.items()}
    fields.update({k: np.zeros(s, dtype) for k, s in empty.items()})
    return FilterOutput(**fields), n_chunks, chunk_rows


def chunked_smooth(storage: ChunkStorage, n_chunks: int, n_rows: int):
    """The RTS smoother backwards over a stored forward pass, one chunk at a time.

    Yields (i, the chunk's stored arrays, its ``SmootherOutput`` as numpy) for
    i = n_chunks − 1 … 0. ``n_rows``: the real rows (row ``n_rows − 1`` starts the recursion,
    as in ``rts_smooth``; the rows after it keep their filtered state). Each chunk is smoothed
    with one row appended: the next chunk's first row with its filtered state replaced by the
    smoothed one the recursion carries back (after the last chunk, an identity row that the
    restart at row ``n_rows − 1`` never reads), so every chunk has one shape.

    Raises:
        ValueError: a chunk is missing from ``storage``.
    """
    nxt = None  # the next chunk's first row: its x_pred, P_pred, F and smoothed x, P
    for i in reversed(range(n_chunks)):
        got = storage.load(i)
        if got is None:
            raise ValueError(f"chunked_smooth: chunk {i} of {n_chunks} is not in the store")
        m = got["x"].shape[0]
        if nxt is None:
            eye = np.eye(got["x"].shape[1], dtype=got["x"].dtype)
            nxt = {"x": got["x"][-1], "P": got["P"][-1], "x_pred": np.zeros_like(got["x"][-1]),
                   "P_pred": eye, "F": eye}
        ext = {k: np.concatenate([got[k], nxt[k][None]]) for k in FORWARD_FIELDS}
        sm = _rts_smooth(_forward_only(ext), n_rows - i * m)
        xs, Ps = np.asarray(sm.x)[:m], np.asarray(sm.P)[:m]
        nxt = {"x": xs[0], "P": Ps[0], "x_pred": got["x_pred"][0], "P_pred": got["P_pred"][0],
               "F": got["F"][0]}
        yield i, got, SmootherOutput(xs, Ps)


def _forward_only(arrays: dict[str, np.ndarray], accepted=None) -> FilterOutput:
    # a FilterOutput with the fields rts_smooth / frame_estimates read (the others unread)
    n = arrays["x"].shape[0]
    z = np.zeros(n, arrays["x"].dtype)
    zi = np.zeros(n, np.int32)
    acc = np.zeros(n, bool) if accepted is None else accepted
    return FilterOutput(z, z, arrays["F"], arrays["x_pred"], arrays["P_pred"], arrays["x"], arrays["P"],
                        np.zeros((n, 3), z.dtype), np.zeros((n, 3, 3), z.dtype), z, zi, zi, acc, zi, z)


def chunked_frame_estimates(stream: MeasurementStream, storage: ChunkStorage, geometry, *, n_chunks: int,
                            chunk_rows: int, n_rows: int, n_frames: int, smooth: bool,
                            max_valid_sd: float, model: str) -> FrameEstimate:
    """``frame_estimates`` of a stored forward pass (smoothed with ``smooth``), read chunk by
    chunk: each frame is read out from its row's chunk, and the sonar bit of ``sensors`` (sonar
    rows accepted since the previous frame's row, which may lie in another chunk) from the
    per-row scalars of the whole stream. ``stream``: the stream the pass filtered (padded or
    not: its first ``n_chunks · chunk_rows`` rows are used). Returns numpy arrays, times
    relative to the stream's origin (as ``frame_estimates``)."""
    n = n_chunks * chunk_rows
    stream = pad_stream(stream, n) if int(np.asarray(stream.times).shape[0]) < n else stream
    frame = np.asarray(stream.frame)[:n]
    kind = np.asarray(stream.kind)[:n]
    target = np.where(frame >= 0, frame, n_frames)
    ok = target < n_frames
    rows = np.full(n_frames, -1, np.int64)
    rows[target[ok]] = np.flatnonzero(ok)
    out: dict[str, np.ndarray] | None = None
    accepted = np.zeros(n, bool)

    def read(i: int, got: dict[str, np.ndarray], state: SmootherOutput | None) -> None:
        nonlocal out
        a = i * chunk_rows
        sel = np.flatnonzero((rows >= a) & (rows < a + chunk_rows))
        accepted[a:a + chunk_rows] = got["accepted"]
        if not sel.size:
            return
        local = np.full(chunk_rows, -1, np.int32)
        local[rows[sel] - a] = np.arange(sel.size, dtype=np.int32)
        part = _chunk_stream(stream, a, a + chunk_rows)._replace(frame=local)
        est = _frame_estimates(part, _forward_only(got, got["accepted"]), geometry, state, n_frames=chunk_rows,
                              max_valid_sd=max_valid_sd, model=model)
        if out is None:  # the frames without a row: as frame_estimates leaves them
            out = {k: np.zeros((n_frames,) + np.shape(v)[1:], np.asarray(v).dtype)
                   for k, v in est._asdict().items()}
            out["time"][:] = np.nan
        for k, v in est._asdict().items():
            out[k][sel] = np.asarray(v)[:sel.size]

    if smooth:
        for i, got, sm in chunked_smooth(storage, n_chunks, n_rows):
            read(i, got, sm)
    else:
        for i in range(n_chunks):
            got = storage.load(i)
            if got is None:
                raise ValueError(f"chunked_frame_estimates: chunk {i} of {n_chunks} is not in the store")
            read(i, got, None)
    if out is None:
        raise ValueError("chunked_frame_estimates: no row of the stream belongs to a frame")
    # the sonar bit across chunk boundaries, as frame_estimates computes it over one stream
    sonar_acc = np.cumsum(accepted & (kind == KIND_SONAR))
    r = np.maximum(rows, 0)
    prev = np.concatenate([[0], sonar_acc[r][:-1]])
    sonar_new = (sonar_acc[r] - prev) > 0
    sensors = (out["sensors"] & ~SENSOR_SONAR) | np.where(sonar_new, SENSOR_SONAR, 0)
    out["sensors"] = np.where(rows >= 0, sensors, 0).astype(out["sensors"].dtype)
    return FrameEstimate(**out)


def run_ekf_chunked(stream: MeasurementStream, geometry, config=None, *, n_frames: int, smooth: bool,
                    storage: ChunkStorage, chunk_rows: int, params: FusionParams | None = None,
                    n_rows: int | None = None,
                    on_chunk: Callable[[int, int, bool], None] | None = None) -> tuple[FrameEstimate, FilterOutput]:
    """``run_ekf`` with the forward pass in chunks in ``storage`` (see the module).

    Arguments as ``run_ekf``'s, plus ``storage`` and ``chunk_rows``; chunks already in
    ``storage`` are reused (a resumed run). Returns (``FrameEstimate`` as numpy, times on the
    caller's clock; the per-row scalars as ``chunked_filter`` returns them, over the real
    rows). Equal to ``run_ekf``'s per-frame estimates and per-row scalars.

    Raises:
        ValueError: as ``run_ekf`` (an all-NaN result names where the state first became NaN).
    """
    config, params, stream = resolve_fusion_params(stream, geometry, config, params)
    x0, P0 = initial_state(geometry, config)
    n_total = int(np.asarray(stream.times).shape[0])
    n_rows = n_total if n_rows is None else int(n_rows)
    options = filter_options(config)
    rows, n_chunks, chunk_rows = chunked_filter(stream, geometry, params, x0, P0, chunk_rows=chunk_rows,
                                                storage=storage, on_chunk=on_chunk, **options)
    est = chunked_frame_estimates(stream, storage, geometry, n_chunks=n_chunks, chunk_rows=chunk_rows,
                                  n_rows=n_rows, n_frames=n_frames, smooth=smooth,
                                  max_valid_sd=config.max_valid_position_sd_m, model=config.motion_model)
    est = with_time_origin(est, stream.time_origin_s)
    rows = rows._replace(**{k: getattr(rows, k)[:n_total] for k in ROW_FIELDS})

    def cause() -> str:
        x_rows = np.concatenate([storage.load(i)["x"] for i in range(n_chunks)])[:n_rows]
        bad = ~np.isfinite(x_rows).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            return (f"the filtered state first became NaN at row {k} (time "
                    f"{float(rows.times[k]) + stream.time_origin_s:.6g} s, after a prediction over "
                    f"{float(rows.dt[k]):.6g} s)")
        return "the filter stayed finite but the RTS smoother did not" if smooth else \
            "no cause found in the stream (check the geometry and the config)"
    require_finite_estimates(est, "run_ekf_chunked", cause)
    return est, rows
