"""The torch backend at the numpy seam: :data:`backend`, a :class:`TorchBackend`.

Implements :class:`fishtrack.backends.protocol.Backend` by wrapping this package's ops:
numpy in, the NamedTuples of :mod:`fishtrack.core.types` holding numpy arrays out, in the JAX
layout and dtypes (images (B, H, W), integers int32), so that the two backends are
interchangeable at the seam. Tensors are made on ``device`` and read back once per call,
under ``torch.no_grad()``. Obtain it with ``fishtrack.backends.get("torch", device="cuda")``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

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
    ProjectionResult,
    Regions,
    Target,
)

__all__ = ["TorchBackend", "backend", "make"]


def _np(x) -> np.ndarray:
    """A tensor → numpy on the host, int64 → int32 (the seam's dtypes, as JAX's)."""
    a = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    return a.astype(np.int32) if a.dtype == np.int64 else a


def _tuple_np(t, cls=None):
    cls = cls or type(t)
    return cls(*(_np(a) for a in t))


def _squeeze_channel(a: np.ndarray) -> np.ndarray:
    """(B, 1, H, W) → (B, H, W) (torch's image layout → the seam's)."""
    return a[:, 0] if a.ndim == 4 and a.shape[1] == 1 else a


def _projection_np(p) -> ProjectionResult:
    out = _tuple_np(p, ProjectionResult)
    return out._replace(tail_mask=_squeeze_channel(out.tail_mask),
                        body_mask=_squeeze_channel(out.body_mask))


class TorchBackend:
    """Perception ops in torch (kornia where it fits), numpy at the edge.

    Args:
        device: where the tensors are made and the ops run ("cpu", "cuda", "cuda:1", a
            ``torch.device``); None is the CPU.
    """

    name = "torch"

    def __init__(self, device: Any = None):
        self.device = torch.device(device or "cpu")

    def __repr__(self) -> str:
        return f"TorchBackend(device={str(self.device)!r})"

    def accelerators(self) -> list[dict[str, Any]]:
        """The CUDA devices torch sees: library, platform, name and memory (bytes)."""
        if not torch.cuda.is_available():
            return []
        return [{"library": "torch", "platform": "cuda", "name": torch.cuda.get_device_properties(i).name,
                 "memory_bytes": int(torch.cuda.get_device_properties(i).total_memory)}
                for i in range(torch.cuda.device_count())]

    def _t(self, x, dtype=None) -> torch.Tensor:
        if isinstance(x, torch.Tensor):
            return x.to(self.device, dtype) if dtype is not None else x.to(self.device)
        # a read-only array (e.g. a JAX result) is copied: torch wants writable memory
        a = np.require(np.asarray(x), requirements=("C", "W"))
        return torch.as_tensor(a, dtype=dtype, device=self.device)

    def _images(self, images) -> torch.Tensor:
        """(B, H, W) gray or (B, H, W, 3) RGB numpy → (B, 1|3, H, W), dtype kept."""
        x = self._t(images)
        if x.ndim == 4 and x.shape[-1] == 3:
            return x.permute(0, 3, 1, 2)
        if x.ndim == 3:
            return x[:, None]
        return x  # wrong shapes reach the op, which names what it expected

    # --- Gabor feature path ---------------------------------------------------------------

    @torch.no_grad()
    def extract_features(self, images, config: FeatureConfig | None = None) -> FishObservation:
        from . import features

        return _tuple_np(features.extract_features(self._images(images), config),
                         FishObservation)

    def submit_features(self, images, config: FeatureConfig | None = None,
                        *, lane: int | None = None) -> Callable[[], FishObservation]:
        """:meth:`extract_features`, computed now (torch runs eagerly): the function returned
        gives its result (the JAX twin's returns before the batch is computed). ``lane`` is
        accepted and changes nothing: torch has one lane (its ops spread over its threads)."""
        if lane is not None and lane != 0:
            raise ValueError(f"lane {lane}: the torch backend has one feature lane (0)")
        obs = self.extract_features(images, config)
        return lambda: obs

    def feature_lanes(self) -> int:
        """1: torch computes eagerly, one batch at a time, over its own threads."""
        return 1

    @torch.no_grad()
    def feature_maps(self, images, config: FeatureConfig | None = None
                     ) -> tuple[FishObservation, FeatureMaps]:
        from . import features

        obs, maps = features.feature_maps(self._images(images), config)
        m = FeatureMaps(*(_squeeze_channel(_np(a)) for a in maps[:4]),
                        projection=_projection_np(maps.projection))
        return _tuple_np(obs, FishObservation), m

    @torch.no_grad()
    def preprocess(self, images, config: PreprocessConfig | None = None):
        from . import preprocess

        enhanced, spread = preprocess.preprocess(self._images(np.asarray(images, np.float32)),
                                                 config)
        return _squeeze_channel(_np(enhanced)), _np(spread)

    @torch.no_grad()
    def gabor_bank(self, config: GaborConfig | None = None) -> np.ndarray:
        from . import gabor

        return _np(gabor.gabor_bank(config or GaborConfig()))

    @torch.no_grad()
    def gabor_response(self, enhanced, config: GaborConfig | None = None):
        from . import gabor

        resp = gabor.gabor_filter(self._images(np.asarray(enhanced, np.float32)), config)
        norm, span = gabor.normalize_response(resp)
        return _squeeze_channel(_np(norm)), _np(span)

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

        return loss_and_grad(theta, enhanced, label_mask, centre, scale, positive,
                             feature_config, tune_config, temperature, bands)

    # --- SIFT recognition ------------------------------------------------------------------

    @torch.no_grad()
    def detect_and_compute(self, images, config: SiftConfig | None = None,
                           max_keypoints: int | None = None) -> Keypoints:
        from .sift import detect_and_compute

        x = self._t(images, torch.float32)[:, None]
        return _tuple_np(detect_and_compute(x, config, max_keypoints=max_keypoints), Keypoints)

    @torch.no_grad()
    def compute_descriptors(self, images, keypoints: Keypoints,
                            config: SiftConfig | None = None) -> np.ndarray:
        from .sift import compute_descriptors

        kp = Keypoints(*(self._t(a) for a in keypoints))
        return _np(compute_descriptors(self._t(images, torch.float32)[:, None], kp, config))

    @torch.no_grad()
    def match_descriptors(self, desc_a, valid_a, desc_b, valid_b, ratio: float, *,
                          mutual: bool = False) -> Matches:
        from .matching import match_descriptors

        t = self._t
        return _tuple_np(match_descriptors(t(desc_a, torch.float32), t(valid_a, torch.bool),
                                           t(desc_b, torch.float32), t(valid_b, torch.bool),
                                           float(ratio), mutual=mutual), Matches)

    @torch.no_grad()
    def hough_clusters(self, model_xy, model_scale, model_angle, frame_xy, frame_scale,
                       frame_angle, valid, model_centre, model_size, *, n_clusters: int,
                       orientation_bins: int, scale_bin_octaves: float,
                       location_bin_fraction: float, min_votes: int) -> HoughCluster:
        from .hough import hough_clusters

        f = lambda a: self._t(a, torch.float32)  # noqa: E731
        return _tuple_np(hough_clusters(
            f(model_xy), f(model_scale), f(model_angle), f(frame_xy), f(frame_scale),
            f(frame_angle), self._t(valid, torch.bool), f(model_centre), float(model_size),
            n_clusters=n_clusters, orientation_bins=orientation_bins,
            scale_bin_octaves=float(scale_bin_octaves),
            location_bin_fraction=float(location_bin_fraction), min_votes=min_votes),
            HoughCluster)

    @torch.no_grad()
    def fit_affine(self, src, dst, seed, candidates=None, residual_tol: float = 3.0, *,
                   max_iter: int | None = None, min_inliers: int | None = None) -> AffineFit:
        from .affine import fit_affine

        kw = {k: v for k, v in (("max_iter", max_iter), ("min_inliers", min_inliers))
              if v is not None}
        cand = None if candidates is None else self._t(candidates, torch.bool)
        return _tuple_np(fit_affine(self._t(src, torch.float32), self._t(dst, torch.float32),
                                    self._t(seed, torch.bool), cand, float(residual_tol), **kw),
                         AffineFit)

    @torch.no_grad()
    def pose_candidates(self, model, frame, model_centre, model_size: float,
                        residual_tol: float, settings) -> PoseCandidates:
        from .pose import pose_candidates

        f = lambda a: self._t(a, torch.float32)  # noqa: E731
        b = lambda a: self._t(a, torch.bool)  # noqa: E731
        s = settings
        out = _tuple_np(pose_candidates(
            f(model.xy), f(model.scale), f(model.angle), f(model.descriptors), b(model.valid),
            f(frame.xy), f(frame.scale), f(frame.angle), f(frame.descriptors), b(frame.valid),
            f(np.asarray(model_centre, np.float32)), float(model_size), float(residual_tol),
            float(s.ratio), float(s.scale_bin_octaves), float(s.location_bin_fraction),
            mutual=bool(s.mutual), orientation_bins=int(s.orientation_bins),
            min_votes=int(s.min_votes), max_iter=int(s.max_iter),
            min_inliers=int(s.min_inliers), n_clusters=int(s.max_clusters)), PoseCandidates)
        return out._replace(matrix=out.matrix.astype(np.float64))

    # --- sonar ---------------------------------------------------------------------------

    @torch.no_grad()
    def process_scans(self, polar, valid, bin_spacing_m, bearing0_rad, bearing_step_rad,
                      config: SonarProcessingConfig | None = None, *, gate_range_m=None,
                      gate_bearing_rad=None, gate_valid=None) -> ProcessedScans:
        from . import sonar

        t = self._t
        g = lambda a, dt: None if a is None else t(a, dt)  # noqa: E731
        out = sonar.process_scans(
            t(polar, torch.float32)[:, None], t(valid, torch.bool)[:, None],
            t(bin_spacing_m, torch.float32), t(bearing0_rad, torch.float32),
            t(bearing_step_rad, torch.float32), config,
            gate_range_m=g(gate_range_m, torch.float32),
            gate_bearing_rad=g(gate_bearing_rad, torch.float32),
            gate_valid=g(gate_valid, torch.bool))
        regions = _tuple_np(out.regions, Regions)
        regions = regions._replace(labels=_squeeze_channel(regions.labels))
        return ProcessedScans(_tuple_np(out.target, Target), regions,
                              _squeeze_channel(_np(out.filtered)),
                              _squeeze_channel(_np(out.opened)))

    @torch.no_grad()
    def identify_target(self, regions: Regions, bin_spacing_m, bearing0_rad, bearing_step_rad,
                        gate_range_m=None, gate_bearing_rad=None, gate_valid=None,
                        config: SonarProcessingConfig | None = None, *,
                        gate_radius_m=None) -> Target:
        from . import sonar

        cfg = config or SonarProcessingConfig()
        t = self._t
        regs = sonar.Regions(*(t(a) for a in regions))
        if regs.labels.ndim == 3:
            regs = regs._replace(labels=regs.labels[:, None])  # torch's image layout
        radius = cfg.gate_radius_m if gate_radius_m is None else gate_radius_m
        g = lambda a, dt: None if a is None else t(a, dt)  # noqa: E731
        out = sonar.identify_target(
            regs, t(bin_spacing_m, torch.float32), t(bearing0_rad, torch.float32),
            t(bearing_step_rad, torch.float32), g(gate_range_m, torch.float32),
            g(gate_bearing_rad, torch.float32), g(gate_valid, torch.bool),
            gate_radius_m=t(radius, torch.float32),
            echo_bearing_tol_rad=float(cfg.echo_bearing_tol_rad),
            echo_range_tol_m=float(cfg.echo_range_tol_m),
            echo_source_fraction=float(cfg.echo_source_fraction),
            min_region_px=int(cfg.min_region_px))
        return _tuple_np(out, Target)


def make(**options) -> TorchBackend:
    """A torch backend with options (``device=``); :data:`backend` is the CPU one."""
    return TorchBackend(**options)


#: The default torch backend (CPU).
backend = TorchBackend()
