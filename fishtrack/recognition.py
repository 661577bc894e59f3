"""SIFT fish recognition with a continuously refreshed model (thesis §3.3–§3.5).

The thesis's "dynamic recognition" (§3.5): no single model of a non-rigid, swimming
fish holds for a whole video, but between two consecutive frames the fish is nearly
rigid, so the fish found in frame f_i is the model for frame f_{i+1}:

1. start from a model (keypoints and descriptors of the target inside a box);
2. match the frame's SIFT keypoints with the model (§3.3: nearest neighbour, ratio test);
3. cluster the matches in pose space (§3.4: 4-D Hough, ≥ 3 agreeing), verify them with
   a least-squares affine, and locate the fish: the centroid of the matched keypoints
   (eq. 5.1–5.4 with I = 1 at the matched keypoints) and the model box mapped through
   the affine;
4. take the keypoints inside the new box as the next model (step 5 of §3.5).

Safeguards beyond the thesis, against losing the fish and against drift: a failed or
implausible verification (reflection, strong shear, scale jump, centre jump) keeps the
old model; up to ``max_clusters`` pose clusters are verified (Lowe), not only the
largest; the box moves with the inliers' least-squares similarity and takes only part
of each measured scale change; the model is taken from the ellipse inscribed in the box
(a fish's box corners are background); keypoints that move with the background rather
than with the fish are dropped from matching and from the model; the search is limited
to a window around the last box while tracking (the thesis's step 4) and widened to the
whole frame when lost; the initial model is kept as a fallback for re-detection.

Everything here takes keypoints as any structure with the fields of
``fishtrack_jax.sift.Keypoints`` for one frame — ``xy`` (K, 2), ``scale`` (K,),
``angle`` (K,), ``descriptors`` (K, D), ``valid`` (K,) (``response`` optional) — as numpy,
JAX or torch arrays, whatever produced them. Angles must be measured in pixel
coordinates (x right, y down), as OpenCV's ``KeyPoint.angle`` is.

The per-frame ops (matching, Hough, affine) run on the chosen backend: ``"jax"`` (one
jit-compiled call per frame) or ``"torch"`` (imported only when chosen; this module never
imports torch at top level). The model bookkeeping is numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "FishModel",
    "Recognition",
    "RecognitionConfig",
    "Recogniser",
    "fit_similarity",
    "keypoints_in_box",
    "keypoints_in_ellipse",
    "to_numpy",
]


@dataclass(frozen=True)
class RecognitionConfig:
    """Settings of SIFT recognition and the dynamic model (thesis §3.3–§3.5).

    Frozen and hashable. Integer fields fix array shapes or loop bounds.
    """

    #: Lowe's ratio test threshold d1/d2 (§3.3; DESIGN.md §4: 0.8).
    ratio: float = 0.8
    #: Also require the match to be mutual (not in the thesis; off by default).
    mutual: bool = False
    #: Orientation bins over 2π: 12 ↔ 30° (§3.4).
    orientation_bins: int = 12
    #: Scale bin width in octaves: 1 ↔ a factor 2 (§3.4).
    scale_bin_octaves: float = 1.0
    #: Location bin width as a fraction of the max model dimension at the predicted
    #: scale (§3.4: 0.25).
    location_bin_fraction: float = 0.25
    #: Clusters with fewer votes are rejected (§3.4: 3).
    min_votes: int = 3
    #: Pose clusters verified per frame, largest first (disjoint); the verified one with
    #: the most inliers wins (Lowe 2004 §7.4 verifies every cluster, not only the top).
    max_clusters: int = 3
    #: Matches that must agree with the affine to accept the pose (§3.4: 3).
    min_inliers: int = 3
    #: Affine residual bound in pixels (Lowe 2004 §7.4 uses half the Hough location bin;
    #: a fixed bound, raised by ``residual_tol_fraction``, suits small fish better).
    residual_tol_px: float = 3.0
    #: ... or this fraction of the model's larger box side, whichever is larger.
    residual_tol_fraction: float = 0.05
    #: Bound on the affine outlier-removal iterations.
    max_iter: int = 8
    #: Model capacity: the model keeps at most this many keypoints (largest response).
    model_capacity: int = 256
    #: Refresh the model only when at least this many matches verify the pose (§3.5,
    #: with a margin over ``min_inliers`` so a marginal detection cannot replace it).
    refresh_min_inliers: int = 4
    #: Largest accepted scale change of the fish between two frames (factor).
    max_scale_step: float = 1.5
    #: Largest accepted ratio of the affine's singular values (shear/stretch bound).
    max_anisotropy: float = 2.0
    #: Largest accepted centre jump while tracking, in units of the box's larger side.
    max_jump: float = 1.5
    #: Search window while tracking: the last box grown by this factor (§3.5 step 4);
    #: when lost, the whole frame is searched.
    search_window: float = 3.0
    #: Try the initial model when the current one fails (re-detection after a loss).
    keep_initial_model: bool = True
    #: Which keypoints of a box form the model: "ellipse" (inside the ellipse inscribed
    #: in the box: a fish's bounding box corners are background, and background
    #: keypoints in the model drag the box) or "box" (all inside the box).
    model_region: str = "ellipse"
    #: Drop keypoints that move with the background rather than with the fish (matched
    #: to the previous frame, their displacement is nearer the background's — the median
    #: displacement of keypoints outside the box — than the fish's last velocity). Static
    #: water texture inside the box otherwise drags the box behind a swimming fish.
    reject_background: bool = True
    #: ... only when the fish's velocity differs from the background's by this much
    #: (pixels per frame); below it the two cannot be told apart, and need not be.
    background_separation_px: float = 1.0
    #: ... and only when at least this many keypoints outside the box are matched.
    min_background_matches: int = 5
    #: Smallest box side in pixels (a box never collapses below it).
    min_box_px: float = 8.0
    #: Which fit moves the box: "similarity" (least squares over the verified inliers;
    #: default, steadier with few matches on one part of the fish) or "affine" (the
    #: verified affine itself, as Lowe maps the model outline).
    box_transform: str = "similarity"
    #: How much of each frame's measured scale change the box takes (box side ×
    #: s^gain). A few matches on one part of the fish measure scale poorly, and the box
    #: is a product of all past steps; 1 takes the measurement as it is.
    scale_gain: float = 0.5
    #: Contrast stretch of each frame before SIFT: these percentiles → [0, 1] (eq. 2.3;
    #: the thesis's 5/95 clips a small bright fish in open water, so 1/99 by default;
    #: §3.6: SIFT ran on pre-processed frames). None: no stretch.
    contrast_percentiles: tuple[float, float] | None = (1.0, 99.0)

    def __post_init__(self) -> None:
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 3 or self.min_votes < 1 or self.max_clusters < 1:
            raise ValueError("min_inliers must be >= 3, min_votes >= 1 and max_clusters >= 1")
        if self.model_capacity < 3:
            raise ValueError(f"model_capacity must be >= 3, got {self.model_capacity}")
        if self.max_scale_step < 1.0 or self.max_anisotropy < 1.0 or self.search_window <= 0:
            raise ValueError("max_scale_step and max_anisotropy must be >= 1, search_window > 0")
        if self.model_region not in ("ellipse", "box"):
            raise ValueError(f"model_region must be 'ellipse' or 'box', got {self.model_region!r}")
        if self.box_transform not in ("similarity", "affine"):
            raise ValueError(f"box_transform must be 'similarity' or 'affine', got {self.box_transform!r}")
        if not 0.0 <= self.scale_gain <= 1.0:
            raise ValueError(f"scale_gain must be in [0, 1], got {self.scale_gain}")
        if self.contrast_percentiles is not None:
            lo, hi = self.contrast_percentiles
            if not 0.0 <= lo < hi <= 100.0:
                raise ValueError(f"contrast_percentiles must satisfy 0 <= lo < hi <= 100, got {self.contrast_percentiles}")


def to_numpy(x: Any) -> np.ndarray:
    """numpy view of a numpy / JAX / torch array (torch via ``detach().cpu()``)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu()
    return np.asarray(x)


def keypoints_in_box(xy: np.ndarray, valid: np.ndarray, box) -> np.ndarray:
    """(K,) bool: valid keypoints whose centre lies inside box (x, y, w, h) (pixels)."""
    x, y, w, h = (float(v) for v in box)
    # Pixel centres at integers: a box (x, y, w, h) covers [x - 0.5, x + w - 0.5).
    return (
        valid
        & (xy[:, 0] >= x - 0.5) & (xy[:, 0] < x + w - 0.5)
        & (xy[:, 1] >= y - 0.5) & (xy[:, 1] < y + h - 0.5)
    )


def keypoints_in_ellipse(xy: np.ndarray, valid: np.ndarray, box) -> np.ndarray:
    """(K,) bool: valid keypoints inside the ellipse inscribed in box (x, y, w, h)."""
    x, y, w, h = (float(v) for v in box)
    cx, cy = x + w / 2 - 0.5, y + h / 2 - 0.5
    u = (xy[:, 0] - cx) / max(w / 2, 1e-6)
    v = (xy[:, 1] - cy) / max(h / 2, 1e-6)
    return valid & (u * u + v * v <= 1.0)


class FishModel(NamedTuple):
    """The target's keypoints and box: the model of dynamic recognition (§3.5).

    Attributes:
        xy: (C, 2) float32 keypoint positions in the frame it came from, pixels.
        scale: (C,) float32 keypoint σ, pixels.
        angle: (C,) float32 orientation, radians (pixel coordinates).
        descriptors: (C, D) float32.
        valid: (C,) bool; C = ``RecognitionConfig.model_capacity``.
        box: (4,) float64 (x, y, w, h) of the fish in that frame, pixels.
    """

    xy: np.ndarray
    scale: np.ndarray
    angle: np.ndarray
    descriptors: np.ndarray
    valid: np.ndarray
    box: np.ndarray

    @property
    def size(self) -> int:
        """Number of valid keypoints."""
        return int(self.valid.sum())

    @property
    def centre(self) -> np.ndarray:
        """(2,) box centre (x, y), pixels."""
        x, y, w, h = self.box
        return np.array([x + w / 2 - 0.5, y + h / 2 - 0.5])

    @classmethod
    def from_keypoints(cls, keypoints: Any, box, capacity: int = 256, region: str = "box",
                       exclude: np.ndarray | None = None) -> "FishModel":
        """Model from one frame's keypoints inside ``box`` (the strongest ``capacity``).

        Args:
            keypoints: one frame's keypoints (fields ``xy`` (K, 2), ``scale``, ``angle``,
                ``descriptors`` (K, D), ``valid``, optional ``response``).
            box: (x, y, w, h) of the fish, pixels.
            capacity: fixed number of model slots (padding has ``valid`` False).
            region: "box" (all keypoints inside the box) or "ellipse" (inside the
                ellipse inscribed in it).
            exclude: optional (K,) bool, keypoints never to take (e.g. background).

        Returns:
            The model; it may hold no valid keypoint (check :attr:`size`).
        """
        xy = to_numpy(keypoints.xy).astype(np.float32)
        valid = to_numpy(keypoints.valid).astype(bool)
        desc = to_numpy(keypoints.descriptors).astype(np.float32)
        if xy.ndim != 2 or desc.ndim != 2:
            raise ValueError(f"expected one frame's keypoints (K, 2) / (K, D), got {xy.shape} / {desc.shape}")
        if exclude is not None:
            valid = valid & ~np.asarray(exclude, bool)
        if region == "ellipse":
            inside = keypoints_in_ellipse(xy, valid, box)
        elif region == "box":
            inside = keypoints_in_box(xy, valid, box)
        else:
            raise ValueError(f"region must be 'box' or 'ellipse', got {region!r}")
        resp = getattr(keypoints, "response", None)
        resp = np.abs(to_numpy(resp).astype(np.float64)) if resp is not None else np.zeros(len(xy))
        order = np.flatnonzero(inside)
        order = order[np.argsort(-resp[order], kind="stable")][:capacity]
        n = len(order)

        def pad(a, fill=0.0):
            out = np.full((capacity,) + a.shape[1:], fill, np.float32)
            out[:n] = a[order]
            return out

        v = np.zeros(capacity, bool)
        v[:n] = True
        return cls(
            xy=pad(xy),
            scale=pad(to_numpy(keypoints.scale).astype(np.float32), 1.0),
            angle=pad(to_numpy(keypoints.angle).astype(np.float32)),
            descriptors=pad(desc),
            valid=v,
            box=np.asarray(box, np.float64).reshape(4),
        )


class Recognition(NamedTuple):
    """Result of recognising the model in one frame.

    Attributes:
        ok: the fish was found and the pose passed verification and the safeguards.
        box: (4,) (x, y, w, h): the model box moved with the inliers' least-squares
            similarity or the affine (``box_transform``; centre mapped, sides scaled by
            its scale to the power ``scale_gain``); the model's own box when not ok.
        centre: (2,) mapped box centre (x, y), pixels; NaN when not ok.
        centroid: (2,) centroid of the inlier frame keypoints (eq. 5.1–5.4); NaN when
            not ok.
        affine: (2, 3) model → frame affine; zeros when not verified.
        n_matches: matches that passed the ratio test.
        n_votes: votes in the chosen pose cluster (the verified one with the most
            inliers; the largest when none verifies).
        n_inliers: matches agreeing with the affine.
        inliers: (C,) bool over the model slots.
        match_index: (C,) int index of each model keypoint's match in the frame, -1 none.
        reason: "" when ok, else why not (for logs).
    """

    ok: bool
    box: np.ndarray
    centre: np.ndarray
    centroid: np.ndarray
    affine: np.ndarray
    n_matches: int
    n_votes: int
    n_inliers: int
    inliers: np.ndarray
    match_index: np.ndarray
    reason: str


@functools.cache
def _jax_step():
    """The per-frame ops as one jit-compiled JAX function (built on first use, so that
    importing this module does not import JAX's op modules); ``static`` is static, so one
    compilation serves every recogniser with the same integer settings and capacities."""
    import jax
    import jax.numpy as jnp

    from fishtrack_jax.affine import fit_affine
    from fishtrack_jax.hough import hough_clusters
    from fishtrack_jax.matching import match_descriptors

    def step(static, m_xy, m_scale, m_angle, m_desc, m_valid, f_xy, f_scale, f_angle, f_desc, f_valid,
             centre, size, tol, ratio, scale_bin_octaves, location_bin_fraction):
        mutual, orientation_bins, min_votes, max_iter, min_inliers, n_clusters = static
        matches = match_descriptors(m_desc, m_valid, f_desc, f_valid, ratio, mutual=mutual)
        idx = jnp.clip(matches.index, 0, None)
        g_xy, g_scale, g_angle = f_xy[idx], f_scale[idx], f_angle[idx]
        clusters = hough_clusters(
            m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, matches.valid, centre, size,
            n_clusters=n_clusters, orientation_bins=orientation_bins, scale_bin_octaves=scale_bin_octaves,
            location_bin_fraction=location_bin_fraction, min_votes=min_votes,
        )
        fits = jax.vmap(lambda seed: fit_affine(m_xy, g_xy, seed, matches.valid, tol,
                                                max_iter=max_iter, min_inliers=min_inliers))(clusters.members)
        # The verified cluster with the most inliers (ties: the larger cluster).
        best = jnp.argmax(jnp.where(fits.ok & clusters.ok, fits.n_inliers, -1))
        fit = jax.tree_util.tree_map(lambda x: x[best], fits)
        return matches.index, matches.valid, clusters.votes[best], clusters.ok[0], fit

    return jax.jit(step, static_argnums=0)


class _JaxOps:
    """The per-frame ops (matching → Hough → affine) as one jit-compiled JAX call.

    Only the shape- and loop-determining settings are static; the float settings are
    traced, so changing them does not recompile."""

    def __init__(self, config: RecognitionConfig):
        c = config
        self._static = (c.mutual, c.orientation_bins, c.min_votes, c.max_iter, c.min_inliers, c.max_clusters)
        self._floats = tuple(np.float32(v) for v in (c.ratio, c.scale_bin_octaves, c.location_bin_fraction))
        self._step = _jax_step()

    def match(self, desc_a, valid_a, desc_b, valid_b, ratio):
        """Plain ratio-test matching a → b: (index, valid) numpy."""
        from fishtrack_jax.matching import match_descriptors

        m = match_descriptors(desc_a, valid_a, desc_b, valid_b, ratio, mutual=self._static[0])
        return np.asarray(m.index), np.asarray(m.valid)

    def __call__(self, *arrays):
        index, mvalid, votes, hok, fit = self._step(self._static, *arrays, *self._floats)
        return (np.asarray(index), np.asarray(mvalid), int(votes), bool(hok),
                np.asarray(fit.matrix, np.float64), np.asarray(fit.inliers), int(fit.n_inliers), bool(fit.ok))


class _TorchOps:
    """The per-frame ops in torch (eager), on ``device``."""

    def __init__(self, config: RecognitionConfig, device: str | None = None):
        import torch

        from fishtrack_torch.affine import fit_affine
        from fishtrack_torch.hough import hough_clusters
        from fishtrack_torch.matching import match_descriptors

        self._torch = torch
        self._device = torch.device(device or "cpu")
        self._fns = (match_descriptors, hough_clusters, fit_affine)
        self._cfg = config

    def match(self, desc_a, valid_a, desc_b, valid_b, ratio):
        """Plain ratio-test matching a → b: (index, valid) numpy."""
        torch = self._torch
        t = lambda a: torch.as_tensor(np.array(a), device=self._device)  # noqa: E731
        with torch.no_grad():
            m = self._fns[0](t(desc_a), t(valid_a), t(desc_b), t(valid_b), float(ratio), mutual=self._cfg.mutual)
        return m.index.cpu().numpy(), m.valid.cpu().numpy()

    def __call__(self, m_xy, m_scale, m_angle, m_desc, m_valid, f_xy, f_scale, f_angle, f_desc, f_valid,
                 centre, size, tol):
        torch, cfg = self._torch, self._cfg
        match_descriptors, hough_clusters, fit_affine = self._fns
        t = lambda a: torch.as_tensor(np.array(a), device=self._device)  # noqa: E731
        with torch.no_grad():
            m_xy, m_scale, m_angle, m_desc, m_valid = map(t, (m_xy, m_scale, m_angle, m_desc, m_valid))
            f_xy, f_scale, f_angle, f_desc, f_valid = map(t, (f_xy, f_scale, f_angle, f_desc, f_valid))
            matches = match_descriptors(m_desc, m_valid, f_desc, f_valid, cfg.ratio, mutual=cfg.mutual)
            idx = matches.index.clamp_min(0).long()
            g_xy, g_scale, g_angle = f_xy[idx], f_scale[idx], f_angle[idx]
            clusters = hough_clusters(
                m_xy, m_scale, m_angle, g_xy, g_scale, g_angle, matches.valid, t(np.float32(centre)),
                float(size), n_clusters=cfg.max_clusters, orientation_bins=cfg.orientation_bins,
                scale_bin_octaves=cfg.scale_bin_octaves, location_bin_fraction=cfg.location_bin_fraction,
                min_votes=cfg.min_votes,
            )
            fits = [fit_affine(m_xy, g_xy, seed, matches.valid, float(tol), max_iter=cfg.max_iter,
                               min_inliers=cfg.min_inliers) for seed in clusters.members]
            score = [int(f.n_inliers) if bool(f.ok) and bool(c_ok) else -1 for f, c_ok in zip(fits, clusters.ok)]
            best = int(np.argmax(score))  # first maximum, as jnp.argmax
            fit = fits[best]
            cluster_votes, cluster_ok = clusters.votes[best], clusters.ok[0]
        n = lambda x: x.cpu().numpy()  # noqa: E731
        return (n(matches.index), n(matches.valid), int(cluster_votes), bool(cluster_ok),
                n(fit.matrix).astype(np.float64), n(fit.inliers), int(fit.n_inliers), bool(fit.ok))


class Recogniser:
    """Dynamic recognition (§3.5): recognise the model in each frame, then refresh it.

    Stateful only in the models it holds (current and initial) and whether the last
    frame was a success; the per-frame ops are pure backend functions.

    Args:
        backend: ``"jax"`` or ``"torch"`` for the matching, Hough and affine ops.
        config: :class:`RecognitionConfig` (defaults: the thesis's values).
        device: torch device for ``backend="torch"`` (default CPU).

    Raises:
        ValueError: an unknown backend.
    """

    def __init__(self, backend: str = "jax", config: RecognitionConfig | None = None, *,
                 device: str | None = None):
        self.config = config or RecognitionConfig()
        if backend == "jax":
            self._ops = _JaxOps(self.config)
        elif backend == "torch":
            self._ops = _TorchOps(self.config, device)
        else:
            raise ValueError(f"backend must be 'jax' or 'torch', got {backend!r}")
        self.backend = backend
        self.model: FishModel | None = None
        self.initial_model: FishModel | None = None
        #: Last known box (x, y, w, h) of the fish (the model's own box may be older).
        self.box: np.ndarray | None = None
        self.tracking = False
        # Previous frame's keypoints and box, and the fish's last velocity (pixels per
        # frame), for the background rejection.
        self._prev: tuple[Any, np.ndarray] | None = None
        self._velocity: np.ndarray | None = None

    # ------------------------------------------------------------------ model
    def init(self, keypoints: Any, box) -> bool:
        """Set the model from one frame's keypoints inside ``box``; False if < 3 keypoints."""
        box = _check_box(box)
        model = FishModel.from_keypoints(keypoints, box, self.config.model_capacity, self.config.model_region)
        self.model = self.initial_model = model
        self.box = box
        self.tracking = model.size >= 3
        self._prev = (_numpy_keypoints(keypoints), box)
        self._velocity = None
        return self.tracking

    # ------------------------------------------------------------------ step
    def recognise(self, model: FishModel, keypoints: Any, window=None, exclude=None) -> Recognition:
        """Recognise ``model`` in one frame's keypoints (no state change).

        Args:
            model: the model.
            keypoints: the frame's keypoints (one frame).
            window: optional (x, y, w, h): only frame keypoints inside it are searched.
            exclude: optional (K,) bool: frame keypoints not to use.

        Returns:
            :class:`Recognition`.
        """
        cfg = self.config
        f_xy = to_numpy(keypoints.xy).astype(np.float32)
        f_valid = to_numpy(keypoints.valid).astype(bool)
        f_valid = f_valid & np.all(np.isfinite(f_xy), axis=1)
        if window is not None:
            f_valid = keypoints_in_box(f_xy, f_valid, window)
        if exclude is not None:
            f_valid = f_valid & ~np.asarray(exclude, bool)
        c = model.valid.shape[0]
        fail = lambda why, **kw: Recognition(  # noqa: E731
            ok=False, box=model.box.copy(), centre=np.full(2, np.nan), centroid=np.full(2, np.nan),
            affine=np.zeros((2, 3)), n_matches=kw.get("n_matches", 0), n_votes=kw.get("n_votes", 0),
            n_inliers=kw.get("n_inliers", 0), inliers=np.zeros(c, bool),
            match_index=kw.get("match_index", np.full(c, -1)), reason=why)
        if model.size < 3:
            return fail("model has fewer than 3 keypoints")
        if f_valid.sum() < 2:
            return fail("fewer than 2 keypoints in the frame")
        size = float(max(model.box[2], model.box[3]))
        tol = max(cfg.residual_tol_px, cfg.residual_tol_fraction * size)
        index, mvalid, votes, hok, matrix, inliers, n_in, fok = self._ops(
            model.xy, model.scale, model.angle, model.descriptors, model.valid,
            f_xy, to_numpy(keypoints.scale).astype(np.float32), to_numpy(keypoints.angle).astype(np.float32),
            to_numpy(keypoints.descriptors).astype(np.float32), f_valid,
            model.centre.astype(np.float32), np.float32(size), np.float32(tol),
        )
        info = dict(n_matches=int(mvalid.sum()), n_votes=votes, n_inliers=n_in, match_index=index)
        if not mvalid.any():
            return fail("no match passed the ratio test", **info)
        if not hok:
            return fail(f"largest pose cluster has {votes} < {cfg.min_votes} votes", **info)
        if not fok:
            return fail("affine verification failed", **info)
        a = matrix[:, :2]
        det = float(np.linalg.det(a))
        sv = np.linalg.svd(a, compute_uv=False)
        if det <= 0 or not np.all(np.isfinite(sv)) or sv[1] <= 0:
            return fail("affine reflects or collapses the model", **info)
        if sv[0] / sv[1] > cfg.max_anisotropy:
            return fail(f"affine too anisotropic ({sv[0] / sv[1]:.2f})", **info)
        # The box follows the least-squares similarity of the verified inliers: with few
        # matches on one part of the fish, the affine's extra freedom (shear, stretch)
        # extrapolates badly to the box; rotation + scale + shift does not.
        fx = f_xy[np.clip(index, 0, None)]
        if cfg.box_transform == "affine":
            move, scale = matrix, math.sqrt(det)
        else:
            move, scale = fit_similarity(model.xy[inliers], fx[inliers])
        if not (1.0 / cfg.max_scale_step <= scale <= cfg.max_scale_step):
            return fail(f"scale step {scale:.2f} out of bounds", **info)
        centre = move[:, :2] @ model.centre + move[:, 2]
        grow = scale**cfg.scale_gain
        w = max(model.box[2] * grow, cfg.min_box_px)
        h = max(model.box[3] * grow, cfg.min_box_px)
        box = np.array([centre[0] - w / 2 + 0.5, centre[1] - h / 2 + 0.5, w, h])
        centroid = fx[inliers].mean(axis=0).astype(np.float64)
        return Recognition(ok=True, box=box, centre=centre, centroid=centroid, affine=matrix,
                           reason="", inliers=inliers, **info)

    def update(self, keypoints: Any) -> Recognition:
        """One step of dynamic recognition: recognise, check, refresh the model (§3.5).

        Args:
            keypoints: the frame's keypoints (one frame), or None for an unusable frame.

        Returns:
            :class:`Recognition`; on failure the model is kept and ``tracking`` is False.

        Raises:
            RuntimeError: before :meth:`init`.
        """
        if self.model is None:
            raise RuntimeError("Recogniser.update called before init")
        cfg = self.config
        if keypoints is None:
            self.tracking = False
            self._prev, self._velocity = None, None
            return self.recognise(self.model, _NO_KEYPOINTS, None)
        keypoints = _numpy_keypoints(keypoints)
        background = self.background_keypoints(keypoints)
        window = None
        x, y, w, h = self.box
        last_centre = np.array([x + w / 2 - 0.5, y + h / 2 - 0.5])
        if self.tracking:
            g = cfg.search_window
            window = (x + w / 2 - g * w / 2, y + h / 2 - g * h / 2, g * w, g * h)
        res = self.recognise(self.model, keypoints, window, background)
        if res.ok and self.tracking:
            jump = np.linalg.norm(res.centre - last_centre) / max(w, h)
            if jump > cfg.max_jump:
                res = res._replace(ok=False, reason=f"centre jump {jump:.2f} box sizes")
        if not res.ok and cfg.keep_initial_model and self.initial_model is not self.model:
            alt = self.recognise(self.initial_model, keypoints, None)
            if alt.ok:
                res = alt
        if res.ok:
            self._velocity = (res.centre - last_centre) if self.tracking else None
            self.box = res.box
            # Refresh only on a confident match; otherwise keep the model (its keypoints
            # and box stay together, from the frame they came from).
            if res.n_inliers >= cfg.refresh_min_inliers:
                new = FishModel.from_keypoints(keypoints, res.box, cfg.model_capacity, cfg.model_region,
                                               exclude=background)
                if new.size >= 3:
                    self.model = new
        else:
            self._velocity = None
        self._prev = (keypoints, self.box)
        self.tracking = bool(res.ok)
        return res

    def background_keypoints(self, keypoints: Any) -> np.ndarray | None:
        """(K,) bool: keypoints moving with the background, not the fish; None if unknown.

        Each keypoint is matched to the previous frame's; the background displacement is
        the median over matches lying outside the (grown) previous box. When the fish's
        last velocity differs from it by at least ``background_separation_px``, keypoints
        whose displacement is nearer the background's are flagged.
        """
        cfg = self.config
        if not cfg.reject_background or self._prev is None or self._velocity is None:
            return None
        prev, prev_box = self._prev
        cur_xy = to_numpy(keypoints.xy).astype(np.float32)
        cur_valid = to_numpy(keypoints.valid).astype(bool)
        p_xy = to_numpy(prev.xy).astype(np.float32)
        index, ok = self._ops.match(to_numpy(keypoints.descriptors), cur_valid,
                                    to_numpy(prev.descriptors), to_numpy(prev.valid).astype(bool), cfg.ratio)
        src = p_xy[np.clip(index, 0, None)]
        disp = cur_xy - src
        x, y, w, h = prev_box
        g = _BACKGROUND_MARGIN
        grown = (x - g * w, y - g * h, (1 + 2 * g) * w, (1 + 2 * g) * h)
        outside = ok & ~keypoints_in_box(src, ok, grown)
        if outside.sum() < cfg.min_background_matches:
            return None
        bg = np.median(disp[outside], axis=0)
        sep = float(np.linalg.norm(self._velocity - bg))
        if sep < cfg.background_separation_px:
            return None
        return ok & (np.linalg.norm(disp - bg, axis=1) < sep / 2)


#: Background keypoints are those outside the previous box grown by this fraction of its
#: size on each side (so the fish's own edge keypoints do not count as background).
_BACKGROUND_MARGIN = 0.1


class _Empty(NamedTuple):
    xy: np.ndarray
    scale: np.ndarray
    angle: np.ndarray
    descriptors: np.ndarray
    valid: np.ndarray


_NO_KEYPOINTS = _Empty(np.zeros((2, 2), np.float32), np.ones(2, np.float32), np.zeros(2, np.float32),
                       np.zeros((2, 128), np.float32), np.zeros(2, bool))


def _numpy_keypoints(keypoints: Any) -> "_Keypoints":
    """One frame's keypoint fields as numpy (the fields the recogniser uses)."""
    resp = getattr(keypoints, "response", None)
    out = _Keypoints(
        xy=to_numpy(keypoints.xy).astype(np.float32),
        scale=to_numpy(keypoints.scale).astype(np.float32),
        angle=to_numpy(keypoints.angle).astype(np.float32),
        descriptors=to_numpy(keypoints.descriptors).astype(np.float32),
        valid=to_numpy(keypoints.valid).astype(bool),
        response=None if resp is None else to_numpy(resp).astype(np.float32),
    )
    return out


class _Keypoints(NamedTuple):
    xy: np.ndarray
    scale: np.ndarray
    angle: np.ndarray
    descriptors: np.ndarray
    valid: np.ndarray
    response: np.ndarray | None


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares similarity dst ≈ s R src + t (closed form, float64).

    Args:
        src, dst: (N, 2) corresponding points, N ≥ 2.

    Returns:
        ((2, 3) matrix [sR | t], scale s); scale 0 when the points coincide.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - ms, dst - md
    den = float(np.sum(xs * xs))
    if den <= 0:
        return np.hstack([np.eye(2), (md - ms)[:, None]]), 0.0
    a = float(np.sum(xs[:, 0] * xd[:, 0] + xs[:, 1] * xd[:, 1])) / den
    b = float(np.sum(xs[:, 0] * xd[:, 1] - xs[:, 1] * xd[:, 0])) / den
    m = np.array([[a, -b], [b, a]])
    return np.hstack([m, (md - m @ ms)[:, None]]), math.hypot(a, b)


def _check_box(box) -> np.ndarray:
    b = np.asarray(box, np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= 0 or b[3] <= 0:
        raise ValueError(f"box must be (x, y, w, h) with w, h > 0, got {box!r}")
    return b
