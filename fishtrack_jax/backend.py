"""The JAX backend at the numpy seam: :data:`backend`, a :class:`JaxBackend`.

Implements :class:`fishtrack.backends.protocol.Backend` by wrapping the jit-compiled ops of
this package: numpy (or anything ``jnp.asarray`` takes) in, the result NamedTuples of
:mod:`fishtrack.core.types` holding numpy arrays out (one ``jax.device_get`` per call).
Obtain it with ``fishtrack.backends.get("jax")``; ``get("jax", device="gpu")`` places the
inputs on that platform's first device.

Estimation (stage 2) is :mod:`fishtrack_jax.estimation`,
which the application imports directly (README, "Architecture").
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fishtrack.core.config.features import FeatureConfig, GaborConfig, PreprocessConfig
from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.config.sonar import SonarProcessingConfig
from fishtrack.core.config.tuning import TuneConfig
from fishtrack.core.types import (
    AffineFit,
    FeatureMaps,
    FishObservation,
    HoughCluster,
    Keypoints,
    Matches,
    PoseCandidates,
    ProcessedScans,
    Regions,
    Target,
)

__all__ = ["JaxBackend", "backend", "make"]


@functools.partial(jax.jit, static_argnums=1)
def _gabor_response(enhanced, config: GaborConfig):
    """Filter and normalise in one compiled call (eager dispatch of the FFT chain costs more
    than the FFTs at 320×240)."""
    from . import gabor

    return gabor.normalize_response(gabor.gabor_filter(enhanced, config))


def _split_over_devices(fn, config, x, device, dtype=None):
    """``fn(x, config)`` for a per-frame op, the batch split over the local devices, on the host
    (``_submit_split``'s result, waited for)."""
    return _submit_split(fn, config, x, device, dtype)()


def _submit_split(fn, config, x, device, dtype=None):
    """``fn(x, config)`` for a per-frame op, the batch split over the local devices, dispatched:
    returns at once a function that waits for the result and gives it on the host.

    JAX dispatches XLA programs asynchronously, so the caller can hand the next batch to the
    devices before it reads this one back (``fishtrack.tracker.gabor_observations``); the
    program and its inputs are those of the waited-for call, so the same results bit for bit.

    With several local devices (GPUs, or CPU devices from ``jax_num_cpu_devices``: one per
    core under ``fishtrack run``) and at least one frame per device, each device runs its
    share of the frames in one ``shard_map`` program (:func:`fishtrack_jax.sharding.
    shard_frames`), the frames going from the host straight to their device; a batch that
    does not split evenly is padded with black frames to a multiple of the device count and
    the padding's rows dropped. Every device runs the same one-frame-a-step program, so the
    per-frame results are the unsplit ones bit for bit (``tests/test_batch_cpu_devices.py``).
    Otherwise (one device, a backend pinned to one device, fewer frames than devices) one
    plain call. Returns the result's arrays as numpy (one transfer)."""
    devices = tuple(jax.local_devices()) if device is None else (device,)
    b = int(np.shape(x)[0]) if np.ndim(x) else 0
    if len(devices) < 2 or b < len(devices):
        if device is None:
            a = jnp.asarray(x, dtype) if dtype is not None else jnp.asarray(x)
        else:  # straight to that device, not through the default one first
            a = jax.device_put(_canonical(x, dtype), device)
        out = fn(a, config)
        return lambda: _host(out)
    from .sharding import shard_frames

    x = _canonical(x, dtype)
    pad = -b % len(devices)
    if pad:
        xp = jnp if isinstance(x, jax.Array) else np
        x = xp.concatenate([x, xp.zeros((pad,) + tuple(x.shape[1:]), x.dtype)], axis=0)
    out = _split_program(fn, config, devices)(shard_frames(x, devices))

    def result():
        host = _host(out)
        return jax.tree_util.tree_map(lambda t: t[:b], host) if pad else host

    return result


@functools.lru_cache(maxsize=32)
def _split_program(fn, config, devices):
    """``fn(x, config)`` as one ``shard_map`` program over *devices*, called as ``prog(x)``.

    Kept in the compiled-program cache (:mod:`fishtrack_jax.executables`) under the op's name,
    the config's ``repr`` and the devices' ids, so a warm process loads the binary instead of
    tracing and lowering the whole feature path inside ``shard_map`` again (≈ 0.5–0.8 s a
    process); with the cache off it is the plain jitted program (the same binary)."""
    from jax.sharding import Mesh, PartitionSpec

    from . import executables
    from .sharding import FRAME_AXIS

    spec = PartitionSpec(FRAME_AXIS)
    mesh = Mesh(np.asarray(devices), (FRAME_AXIS,))

    def split(x, config, device_ids):  # device_ids: only a key (the mesh is the closure's)
        return jax.shard_map(lambda y: fn(y, config), mesh=mesh, in_specs=spec,
                             out_specs=spec, check_vma=False)(x)

    prog = executables.persistent(jax.jit(split, static_argnames=("config", "device_ids")),
                                  f"split_{getattr(fn, '__name__', 'op')}",
                                  ("config", "device_ids"))
    ids = tuple(int(d.id) for d in devices)
    return lambda x: prog(x, config, ids)


def _canonical(x, dtype=None):
    """Host frames as numpy of JAX's canonical dtype (as ``jnp.asarray`` would make them,
    without a copy where none is needed); a jax array is kept (cast to *dtype* if given)."""
    if not isinstance(x, jax.Array):
        x = np.asarray(x)
        return x.astype(jax.dtypes.canonicalize_dtype(dtype if dtype is not None else x.dtype),
                        copy=False)
    return x.astype(dtype) if dtype is not None else x


def _host(tree):
    """A pytree of device arrays → the same structure of numpy arrays (one transfer)."""
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


class JaxBackend:
    """Perception ops in JAX, numpy at the edge (see :mod:`fishtrack.backends.protocol`).

    Args:
        device: None (JAX's default device), a platform name ("cpu", "gpu", "tpu") or a
            ``jax.Device``; inputs are placed there, so the jit-compiled ops run there.
    """

    name = "jax"

    def __init__(self, device: Any = None):
        if isinstance(device, str):
            device = jax.devices(device)[0]
        self.device = device

    def __repr__(self) -> str:
        return f"JaxBackend(device={self.device!r})"

    def accelerators(self) -> list[dict[str, Any]]:
        """JAX's non-CPU devices: library, platform, name and memory (bytes, where known)."""
        out = []
        for d in jax.devices():
            if d.platform == "cpu":
                continue
            stats = (d.memory_stats() if hasattr(d, "memory_stats") else None) or {}
            out.append({"library": "jax", "platform": d.platform, "name": str(getattr(d, "device_kind", d)),
                        "memory_bytes": stats.get("bytes_limit")})
        return out

    def _on_cpu(self) -> bool:
        """Whether the ops run on a CPU device."""
        d = self.device if self.device is not None else jax.devices()[0]
        return getattr(d, "platform", "") == "cpu"

    def _put(self, x, dtype=None):
        a = jnp.asarray(x, dtype) if dtype is not None else jnp.asarray(x)
        return a if self.device is None else jax.device_put(a, self.device)

    # --- Gabor feature path ---------------------------------------------------------------

    def extract_features(self, images, config: FeatureConfig | None = None) -> FishObservation:
        from . import features

        return _split_over_devices(features.extract_features, config, images, self.device)

    def submit_features(self, images, config: FeatureConfig | None = None,
                        *, lane: int | None = None) -> Callable[[], FishObservation]:
        """:meth:`extract_features` dispatched: returns once the batch is handed to the
        device(s), with a function that waits for it and gives the numpy result (the same
        bits as :meth:`extract_features`). Lets a caller queue the next batch while this one
        computes (``fishtrack.tracker.gabor_observations``).

        ``lane=i`` puts the whole batch on local device ``i`` (of :meth:`feature_lanes`) as
        a one-device program, instead of splitting it over the devices. XLA's CPU client
        runs a program over several devices as a collective launch, one at a time and each
        waiting for the last to finish on *every* device (its dispatch blocks meanwhile), so
        a split batch keeps no second batch in flight and the device that finishes its share
        first waits for the other; one-device programs on different devices are independent
        and queue on their device, so with a batch a lane both CPU devices stay busy. Every
        device runs the same one-frame-a-step program, so the rows are the split run's bit
        for bit (``tests/test_features_submit.py``)."""
        from . import features

        if lane is None:
            return _submit_split(features.extract_features, config, images, self.device)
        devices = self._lane_devices()
        if not 0 <= lane < len(devices):
            raise ValueError(f"lane {lane}: this backend has {len(devices)} feature lane(s) "
                             f"(0-{len(devices) - 1})")
        return _submit_split(features.extract_features, config, images, devices[lane])

    def feature_lanes(self) -> int:
        """The local devices (one lane each; 1 for a backend pinned to one device)."""
        return len(self._lane_devices())

    def _lane_devices(self) -> tuple:
        return (self.device,) if self.device is not None else tuple(jax.local_devices())

    def feature_maps(self, images, config: FeatureConfig | None = None
                     ) -> tuple[FishObservation, FeatureMaps]:
        from . import features

        obs, maps = _host(features.feature_maps(self._put(images), config))
        return obs, maps

    def preprocess(self, images, config: PreprocessConfig | None = None):
        from . import preprocess

        return _host(preprocess.preprocess(self._put(images, jnp.float32), config))

    def gabor_bank(self, config: GaborConfig | None = None) -> np.ndarray:
        from . import gabor

        cfg = config or GaborConfig()
        return np.asarray(gabor.gabor_bank(gabor.params_from_config(cfg), cfg.ksize, cfg.zero_mean))

    def gabor_response(self, enhanced, config: GaborConfig | None = None):
        return _split_over_devices(_gabor_response, config or GaborConfig(), enhanced,
                                   self.device, jnp.float32)

    def fit_gabor(self, enhanced, label_mask, centre, scale, positive,
                  feature_config: FeatureConfig, tune_config: TuneConfig | None = None, *,
                  bands=None) -> dict[str, Any]:
        from .gabor_fit import fit_gabor

        return fit_gabor(enhanced, label_mask, centre, scale, positive, feature_config,
                         tune_config, bands)

    def surrogate_loss(self, theta, enhanced, label_mask, centre, scale, positive,
                       feature_config: FeatureConfig, tune_config: TuneConfig,
                       temperature: float, *, bands=None) -> tuple[float, np.ndarray]:
        from .gabor_fit import loss_and_grad

        f = lambda a: self._put(np.asarray(a, np.float32), jnp.float32)  # noqa: E731
        loss, grad = loss_and_grad(f(theta), f(enhanced), f(label_mask), f(centre), f(scale),
                                   f(positive), feature_config, tune_config,
                                   jnp.float32(temperature), None if bands is None else f(bands))
        return float(loss), np.asarray(grad)

    # --- SIFT recognition ------------------------------------------------------------------

    def detect_and_compute(self, images, config: SiftConfig | None = None,
                           max_keypoints: int | None = None) -> Keypoints:
        from .sift import detect_and_compute

        return _host(detect_and_compute(self._put(images, jnp.float32), config,
                                        max_keypoints=max_keypoints))

    def compute_descriptors(self, images, keypoints: Keypoints,
                            config: SiftConfig | None = None) -> np.ndarray:
        from .sift import compute_descriptors

        kp = Keypoints(*(self._put(a) for a in keypoints))
        return _host(compute_descriptors(self._put(images, jnp.float32), kp, config))

    def match_descriptors(self, desc_a, valid_a, desc_b, valid_b, ratio: float, *,
                          mutual: bool = False) -> Matches:
        from .matching import match_descriptors

        p = self._put
        return _host(match_descriptors(p(desc_a, jnp.float32), p(valid_a, bool),
                                       p(desc_b, jnp.float32), p(valid_b, bool),
                                       np.float32(ratio), mutual=mutual))

    def hough_clusters(self, model_xy, model_scale, model_angle, frame_xy, frame_scale,
                       frame_angle, valid, model_centre, model_size, *, n_clusters: int,
                       orientation_bins: int, scale_bin_octaves: float,
                       location_bin_fraction: float, min_votes: int) -> HoughCluster:
        from .hough import hough_clusters

        f = lambda a: self._put(a, jnp.float32)  # noqa: E731
        return _host(hough_clusters(
            f(model_xy), f(model_scale), f(model_angle), f(frame_xy), f(frame_scale),
            f(frame_angle), self._put(valid, bool), f(model_centre), f(model_size),
            n_clusters=n_clusters, orientation_bins=orientation_bins,
            scale_bin_octaves=scale_bin_octaves, location_bin_fraction=location_bin_fraction,
            min_votes=min_votes))

    def fit_affine(self, src, dst, seed, candidates=None, residual_tol: float = 3.0, *,
                   max_iter: int | None = None, min_inliers: int | None = None) -> AffineFit:
        from .affine import fit_affine

        kw = {k: v for k, v in (("max_iter", max_iter), ("min_inliers", min_inliers))
              if v is not None}
        cand = None if candidates is None else self._put(candidates, bool)
        return _host(fit_affine(self._put(src, jnp.float32), self._put(dst, jnp.float32),
                                self._put(seed, bool), cand, np.float32(residual_tol), **kw))

    def pose_candidates(self, model, frame, model_centre, model_size: float,
                        residual_tol: float, settings) -> PoseCandidates:
        from .pose import pose_candidates, verify_matches_persistent

        f = lambda a: np.asarray(a, np.float32)  # noqa: E731
        b = lambda a: np.asarray(a, bool)  # noqa: E731
        s = settings
        # The match on the host where its answer is certainly the compiled match's
        # (``fishtrack.core.knn_product.match_on_host``: the valid keypoints alone, one
        # float32 product, no tie within its rounding bound): the program pads the frame to
        # its capacity (2,112 slots for a 384-px window holding ~300 keypoints) and the
        # model to its (256 slots, ~40 valid), so it costs up to ~10x more. Otherwise, and
        # for the mutual match and on an accelerator (whose float32 product may round more:
        # TF32), the compiled match as before.
        host = None
        if not s.mutual and self._on_cpu():
            from fishtrack.core.knn_product import match_on_host

            host = match_on_host(model.descriptors, model.valid, frame.descriptors, frame.valid, s.ratio)
        if host is not None:
            index, valid = host
            at = np.clip(index, 0, None)  # the compiled gather's: slot 0 where no match
            fxy, fsc, fan = f(frame.xy), f(frame.scale), f(frame.angle)
            args = jax.device_put((f(model.xy), f(model.scale), f(model.angle), fxy[at], fsc[at], fan[at], valid,
                                   f(model_centre)), self.device)
            ver = _host(verify_matches_persistent(
                *args, np.float32(model_size), np.float32(residual_tol), np.float32(s.scale_bin_octaves),
                np.float32(s.location_bin_fraction), orientation_bins=int(s.orientation_bins),
                min_votes=int(s.min_votes), max_iter=int(s.max_iter), min_inliers=int(s.min_inliers),
                n_clusters=int(s.max_clusters)))
            out = PoseCandidates(index, valid, *ver)
            return out._replace(matrix=out.matrix.astype(np.float64))
        # One host → device transfer call for the eleven arrays (per-array puts cost more
        # than the copies at a tracker's sizes); the same values as one put each.
        args = jax.device_put((f(model.xy), f(model.scale), f(model.angle), f(model.descriptors), b(model.valid),
                               f(frame.xy), f(frame.scale), f(frame.angle), f(frame.descriptors), b(frame.valid),
                               f(model_centre)), self.device)
        out = _host(pose_candidates(
            *args, np.float32(model_size), np.float32(residual_tol),
            np.float32(s.ratio), np.float32(s.scale_bin_octaves),
            np.float32(s.location_bin_fraction), mutual=bool(s.mutual),
            orientation_bins=int(s.orientation_bins), min_votes=int(s.min_votes),
            max_iter=int(s.max_iter), min_inliers=int(s.min_inliers),
            n_clusters=int(s.max_clusters)))
        return out._replace(matrix=out.matrix.astype(np.float64))

    # --- sonar ---------------------------------------------------------------------------

    def process_scans(self, polar, valid, bin_spacing_m, bearing0_rad, bearing_step_rad,
                      config: SonarProcessingConfig | None = None, *, gate_range_m=None,
                      gate_bearing_rad=None, gate_valid=None) -> ProcessedScans:
        from . import sonar

        p = self._put
        gates = {}
        if gate_range_m is not None or gate_bearing_rad is not None or gate_valid is not None:
            gates = dict(gate_range_m=None if gate_range_m is None else p(gate_range_m, jnp.float32),
                         gate_bearing_rad=None if gate_bearing_rad is None
                         else p(gate_bearing_rad, jnp.float32),
                         gate_valid=None if gate_valid is None else p(gate_valid, bool))
        out = _host(sonar.process_scans(
            p(polar, jnp.float32), p(valid, bool), p(bin_spacing_m, jnp.float32),
            p(bearing0_rad, jnp.float32), p(bearing_step_rad, jnp.float32), config, **gates))
        return ProcessedScans(Target(*out.target), Regions(*out.regions), out.filtered,
                              out.opened)

    def identify_target(self, regions: Regions, bin_spacing_m, bearing0_rad, bearing_step_rad,
                        gate_range_m=None, gate_bearing_rad=None, gate_valid=None,
                        config: SonarProcessingConfig | None = None, *,
                        gate_radius_m=None) -> Target:
        from . import sonar

        cfg = config or SonarProcessingConfig()
        p = self._put
        regs = sonar.Regions(*(p(a) for a in regions))
        radius = cfg.gate_radius_m if gate_radius_m is None else gate_radius_m
        g = lambda a, dt: None if a is None else p(a, dt)  # noqa: E731
        out = _host(sonar.identify_target(
            regs, p(bin_spacing_m, jnp.float32), p(bearing0_rad, jnp.float32),
            p(bearing_step_rad, jnp.float32), g(gate_range_m, jnp.float32),
            g(gate_bearing_rad, jnp.float32), g(gate_valid, bool),
            gate_radius_m=p(radius, jnp.float32),
            echo_bearing_tol_rad=np.float32(cfg.echo_bearing_tol_rad),
            echo_range_tol_m=np.float32(cfg.echo_range_tol_m),
            echo_source_fraction=np.float32(cfg.echo_source_fraction),
            min_region_px=cfg.min_region_px))
        return Target(*out)


def make(**options) -> JaxBackend:
    """A JAX backend with options (``device=``); :data:`backend` is the default one."""
    return JaxBackend(**options)


#: The default JAX backend (JAX's default device).
backend = JaxBackend()
