"""SIFT fish recognition: the recogniser with a continuously refreshed model (thesis §3.3–§3.5).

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
largest, and a cluster whose affine is degenerate (a fish's few keypoints lie near one
line) is verified as a similarity instead; the box moves with the inliers' least-squares
similarity, its size through a Kalman filter of the log scale with a rate state (the
fish approaches or retreats steadily; each measurement weighted by the inliers' spread);
the model is taken from the ellipse inscribed in the box (a fish's box corners are
background); keypoints that move with the background rather than with the fish are
dropped from matching and from the model; the search is limited to a window around the
position and size predicted from the fish's motion while tracking (the thesis's step 4)
and widened to the whole frame when lost; the initial model is kept as an anchor,
matched in every frame (a pose found through it does not carry the refreshed model's
accumulated drift) and used to re-detect the fish after a loss. The tracker reports a
reference point (default the box centre; better the fish's body centre, given at init)
carried with the pose.

Everything here takes keypoints as any structure with the fields of
``fishtrack.core.types.Keypoints`` for one frame — ``xy`` (K, 2), ``scale`` (K,),
``angle`` (K,), ``descriptors`` (K, D), ``valid`` (K,) (``response`` optional) — as numpy,
JAX or torch arrays, whatever produced them. Angles must be measured in pixel
coordinates (x right, y down), as OpenCV's ``KeyPoint.angle`` is.

The per-frame ops (matching, Hough, affine) run on the chosen backend: ``"jax"`` (one
jit-compiled call per frame) or ``"torch"`` (imported only when chosen; this module never
imports torch at top level). The model bookkeeping is numpy.

The model is :mod:`fishtrack.tracking.fish_model`, the similarity fits
:mod:`fishtrack.tracking.similarity`, the settings :mod:`fishtrack.core.config.recognition`.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from fishtrack.core.config.recognition import RecognitionConfig
from fishtrack.tracking.fish_model import FishModel, keypoints_in_box, to_numpy
from fishtrack.tracking.similarity import fit_similarity, verify_similarity

__all__ = ["Recognition", "Recogniser"]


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
        point: (2,) the model's reference point mapped like the centre (the fish
            position the tracker reports); NaN when not ok.
        scale: measured model → frame scale of the verified pose (NaN when not ok).
        log_scale_var: variance of log(scale) from the inliers' spread (NaN when not ok).
        affine: (2, 3) model → frame affine (the similarity when ``pose`` is
            "similarity"); zeros when not verified.
        pose: "affine" or "similarity": which verification accepted the pose ("" if none).
        source: which model was recognised: "model" (the refreshed one, from the last
            refresh's frame) or "initial" (the anchor, from the init frame).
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
    point: np.ndarray
    scale: float
    log_scale_var: float
    affine: np.ndarray
    pose: str
    source: str
    n_matches: int
    n_votes: int
    n_inliers: int
    inliers: np.ndarray
    match_index: np.ndarray
    reason: str


class _FrameView(NamedTuple):
    """The frame's keypoint fields the pose op reads, ``valid`` narrowed to the candidates."""

    xy: np.ndarray
    scale: np.ndarray
    angle: np.ndarray
    descriptors: np.ndarray
    valid: np.ndarray


class Recogniser:
    """Dynamic recognition (§3.5): recognise the model in each frame, then refresh it.

    Stateful only in the models it holds (current and initial), the fish's last position,
    velocity and rate of scale change (the prediction of where, and how large, the fish
    is in the next frame), and whether the last frame was a success; the per-frame ops
    are pure backend functions.

    Args:
        backend: ``"jax"`` or ``"torch"`` for the matching, Hough and affine ops.
        config: :class:`RecognitionConfig` (defaults: the thesis's values).
        device: torch device for ``backend="torch"`` (default CPU).

    Raises:
        ValueError: an unknown backend.
    """

    def __init__(self, backend: str = "jax", config: RecognitionConfig | None = None, *,
                 device: str | None = None):
        from fishtrack.backends import get as get_backend

        self.config = config or RecognitionConfig()
        if backend not in ("jax", "torch"):
            raise ValueError(f"backend must be 'jax' or 'torch', got {backend!r}")
        # Every op (matching → Hough → affine, one device call per frame) through the seam.
        self.ops = get_backend(backend, **({"device": device} if device else {}))
        self.backend = backend
        self.model: FishModel | None = None
        self.initial_model: FishModel | None = None
        #: Last known box (x, y, w, h) of the fish (the model's own box may be older).
        self.box: np.ndarray | None = None
        #: Last known reference point (x, y) of the fish, pixels.
        self.point: np.ndarray | None = None
        self.tracking = False
        # Previous frame's keypoints and box, and the fish's velocity over the last frame
        # (pixels per frame; None after a failure), for the background rejection.
        self._prev: tuple[Any, np.ndarray] | None = None
        self._velocity: np.ndarray | None = None
        #: Keypoint counts the pose op's frame side is padded up to (the smallest one that
        #: holds a frame's keypoints; empty: no padding): fixed shapes for a compiled
        #: backend (``SiftTracker`` sets them from its search windows).
        self.frame_capacities: tuple[int, ...] = ()
        self._reset_motion()

    def _padded(self, frame: _FrameView) -> _FrameView:
        """``frame`` padded with invalid keypoints up to the first of :attr:`frame_capacities`
        that holds it. No result changes: the matcher's distances to invalid keypoints are
        +inf before its arg-min, and a match's index points into the real keypoints."""
        k = len(frame.valid)
        cap = next((c for c in self.frame_capacities if c >= k), k)
        if cap == k:
            return frame
        n = cap - k
        return _FrameView(np.concatenate([frame.xy, np.zeros((n, 2), np.float32)]),
                          np.concatenate([frame.scale, np.ones(n, np.float32)]),
                          np.concatenate([frame.angle, np.zeros(n, np.float32)]),
                          np.concatenate([frame.descriptors, np.zeros((n, frame.descriptors.shape[1]), np.float32)]),
                          np.concatenate([frame.valid, np.zeros(n, bool)]))

    def precompile(self, model_capacities, frame_capacities, descriptor_length: int = 128) -> int:
        """Run the pose op once on empty keypoints of every (model capacity, frame capacity)
        pair, so that a compiled backend (JAX) compiles them here and no later frame does;
        once per process and setting (a second tracker's call costs nothing). A backend that
        does not compile (torch) runs nothing. Returns the number of pairs run now."""
        if self.backend != "jax":
            return 0
        cfg, n = self.config, 0
        for c in model_capacities:
            model = FishModel(np.zeros((c, 2), np.float32), np.ones(c, np.float32), np.zeros(c, np.float32),
                              np.zeros((c, descriptor_length), np.float32), np.zeros(c, bool),
                              np.array([0.0, 0.0, 1.0, 1.0]), np.zeros(2))
            for k in frame_capacities:
                key = (id(self.ops), cfg, int(c), int(k), int(descriptor_length))
                if key in _PRECOMPILED:
                    continue
                frame = _FrameView(np.zeros((k, 2), np.float32), np.ones(k, np.float32), np.zeros(k, np.float32),
                                   np.zeros((k, descriptor_length), np.float32), np.zeros(k, bool))
                self.ops.pose_candidates(model, frame, np.zeros(2, np.float32), 1.0, 1.0, cfg)
                _PRECOMPILED.add(key)
                n += 1
        return n

    def _reset_motion(self) -> None:
        # Frame counter since init, the frame of the last success, the reference point's
        # velocity (px/frame, kept through short losses) and the scale filter (state: log
        # box width and its rate per frame; covariance): the prediction for the next frame.
        self._frame = 0
        self._last_ok_frame = 0
        self._motion: np.ndarray | None = None
        w = float(self.box[2]) if self.box is not None else 1.0
        self._scale_x = np.array([math.log(w), 0.0])
        self._scale_p = np.diag([0.0, _INITIAL_LOG_RATE_SD**2])

    @property
    def log_scale_var(self) -> float:
        """Variance of the scale filter's log box width: its posterior after the last update,
        its prediction after a failure; 0 right after :meth:`init` (the box taken as exact)."""
        return float(self._scale_p[0, 0])

    def _predict_scale(self) -> None:
        """One frame of the scale filter's constant-rate prediction."""
        q = self.config.scale_rate_sd ** 2
        f = np.array([[1.0, 1.0], [0.0, 1.0]])
        self._scale_x = f @ self._scale_x
        self._scale_p = f @ self._scale_p @ f.T + q * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])

    def _update_scale(self, model: FishModel, res: Recognition) -> None:
        """Kalman update of the scale filter with the measured log width log w_model + log s."""
        z = math.log(float(model.box[2])) + math.log(res.scale)
        p = self._scale_p
        s = p[0, 0] + res.log_scale_var
        k = p[:, 0] / s
        self._scale_x = self._scale_x + k * (z - self._scale_x[0])
        self._scale_p = p - np.outer(k, k) * s

    # ------------------------------------------------------------------ model
    def init(self, keypoints: Any, box, point=None) -> bool:
        """Set the model from one frame's keypoints inside ``box``; False if < 3 keypoints.

        Args:
            keypoints: the frame's keypoints (one frame).
            box: (x, y, w, h) of the fish, pixels.
            point: optional (x, y) reference point to report (e.g. the fish's body
                centre); default the box centre. It moves with the fish's pose.
        """
        box = _check_box(box)
        if point is not None:
            point = np.asarray(point, np.float64).reshape(-1)
            if point.shape != (2,) or not np.all(np.isfinite(point)):
                raise ValueError(f"point must be a finite (x, y), got {point!r}")
        model = FishModel.from_keypoints(keypoints, box, self.config.model_capacity, self.config.model_region,
                                         point=point)
        self.model = self.initial_model = model
        self.box = box
        self.point = model.point.copy()
        self.tracking = model.size >= 3
        self._prev = (_numpy_keypoints(keypoints), box)
        self._velocity = None
        self._reset_motion()
        return self.tracking

    # ------------------------------------------------------------------ step
    def recognise(self, model: FishModel, keypoints: Any, window=None, exclude=None, *,
                  log_scale_prior: float = 0.0, log_scale_prior_var: float | None = None,
                  max_scale: float | None = None, near=None, near_radius: float = math.inf) -> Recognition:
        """Recognise ``model`` in one frame's keypoints (no state change).

        Args:
            model: the model.
            keypoints: the frame's keypoints (one frame).
            window: optional (x, y, w, h): only frame keypoints inside it are searched.
            exclude: optional (K,) bool: frame keypoints not to use.
            log_scale_prior: predicted log scale model → frame (the scale filter's p).
            log_scale_prior_var: its variance P: the box takes p + P / (P + R) (log s
                − p), R the measurement's variance; None: the fixed gain
                ``config.scale_gain`` (inf: the measurement as it is).
            max_scale: bound on the measured scale and its inverse (default
                ``config.max_scale_step``).
            near: optional predicted (x, y) centre of the fish; with ``near_radius``
                (pixels) only pose clusters whose model centre maps within that radius of
                it are verified and compared (motion continuity decides among poses: a
                similar fish crossing, matched by more keypoints, does not take the
                track from the fish where it is expected).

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
            point=np.full(2, np.nan), scale=float("nan"), log_scale_var=float("nan"), affine=np.zeros((2, 3)), pose="", source="model",
            n_matches=kw.get("n_matches", 0), n_votes=kw.get("n_votes", 0),
            n_inliers=kw.get("n_inliers", 0), inliers=np.zeros(c, bool),
            match_index=kw.get("match_index", np.full(c, -1)), reason=why)
        if model.size < 3:
            return fail("model has fewer than 3 keypoints")
        if f_valid.sum() < 2:
            return fail("fewer than 2 keypoints in the frame")
        size = float(max(model.box[2], model.box[3]))
        tol = max(cfg.residual_tol_px, cfg.residual_tol_fraction * size)
        frame = _FrameView(f_xy, to_numpy(keypoints.scale).astype(np.float32),
                           to_numpy(keypoints.angle).astype(np.float32),
                           to_numpy(keypoints.descriptors).astype(np.float32), f_valid)
        cand = self.ops.pose_candidates(model, self._padded(frame), model.centre.astype(np.float32), float(size),
                                        float(tol), cfg)
        fx = f_xy[np.clip(cand.index, 0, None)].astype(np.float64)
        near = None if near is None else np.asarray(near, np.float64).reshape(2)
        chosen, why, k = self._select_pose(model, fx, cand, tol, near, float(near_radius))
        info = dict(n_matches=int(cand.match_valid.sum()), match_index=cand.index,
                    n_votes=int(cand.votes[k]), n_inliers=int(chosen[2].sum()) if chosen else 0)
        if not cand.match_valid.any():
            return fail("no match passed the ratio test", **info)
        if not cand.cluster_ok[0]:
            return fail(f"largest pose cluster has {int(cand.votes[0])} < {cfg.min_votes} votes", **info)
        if chosen is None:
            return fail(why, **info)
        pose, matrix, inliers = chosen
        # The box follows the least-squares similarity of the verified inliers: with few
        # matches on one part of the fish, the affine's extra freedom (shear, stretch)
        # extrapolates badly to the box; rotation + scale + shift does not.
        if cfg.box_transform == "affine" and pose == "affine":
            move, scale = matrix, math.sqrt(float(np.linalg.det(matrix[:, :2])))
        else:
            move, scale = fit_similarity(model.xy[inliers], fx[inliers])
        bound = cfg.max_scale_step if max_scale is None else max_scale
        if not (1.0 / bound <= scale <= bound):
            return fail(f"scale step {scale:.2f} out of bounds", **info)
        # Scale filter: the prediction p plus a gain times the measurement's difference
        # from it; the measurement's variance from least squares: σ² / Σ|x − x̄|².
        src = model.xy[inliers].astype(np.float64)
        spread = float(np.sum((src - src.mean(axis=0)) ** 2))
        rms = float(np.sqrt(np.mean(np.sum((src @ move[:, :2].T + move[:, 2] - fx[inliers]) ** 2, axis=1))))
        sd = max(cfg.keypoint_sd_px, rms)
        log_var = sd * sd / max(spread, 1e-6) / (scale * scale)  # var of log s ≈ var(s) / s²
        if log_scale_prior_var is None:
            gain = cfg.scale_gain
        else:
            gain = 1.0 if not math.isfinite(log_scale_prior_var) else log_scale_prior_var / (log_scale_prior_var + log_var)
        grow = math.exp(log_scale_prior + gain * (math.log(scale) - log_scale_prior))
        centre = move[:, :2] @ model.centre + move[:, 2]
        # The reference point moves with the box: the pose's rotation, the box's scale.
        lin = move[:, :2] * (grow / scale)
        point = centre + lin @ (model.point - model.centre)
        w = max(model.box[2] * grow, cfg.min_box_px)
        h = max(model.box[3] * grow, cfg.min_box_px)
        box = np.array([centre[0] - w / 2 + 0.5, centre[1] - h / 2 + 0.5, w, h])
        centroid = fx[inliers].mean(axis=0)
        return Recognition(ok=True, box=box, centre=centre, centroid=centroid, point=point, scale=float(scale),
                           log_scale_var=log_var,
                           affine=np.asarray(matrix, np.float64), pose=pose, source="model", reason="", inliers=inliers, **info)

    def _select_pose(self, model: FishModel, fx: np.ndarray, cand, tol: float, near=None,
                     near_radius: float = math.inf):
        """The verified pose with the most inliers over the clusters (Lowe 2004 §7.4).

        Each cluster's affine is accepted when it verified, keeps orientation and is not
        too anisotropic; else (``similarity_fallback``) a similarity is verified on the
        cluster. With ``near``, a verified pose whose model centre maps farther than
        ``near_radius`` from it is not taken. Returns ((pose, (2, 3) matrix, (C,)
        inliers) or None, why not, the chosen cluster's index (0 when none)).
        """
        cfg = self.config
        best, best_k, why = None, 0, "affine verification failed"
        far = 0
        for k in range(len(cand.votes)):
            if not cand.cluster_ok[k]:
                continue
            found = None
            if cand.fit_ok[k]:
                a = cand.matrix[k, :, :2]
                det = float(np.linalg.det(a))
                sv = np.linalg.svd(a, compute_uv=False)
                if det <= 0 or not np.all(np.isfinite(sv)) or sv[1] <= 0:
                    why = "affine reflects or collapses the model"
                elif sv[0] / sv[1] > cfg.max_anisotropy:
                    why = f"affine too anisotropic ({sv[0] / sv[1]:.2f})"
                else:
                    found = ("affine", cand.matrix[k], cand.inliers[k].astype(bool))
            if found is None and cfg.similarity_fallback:
                sim = verify_similarity(model.xy, fx, cand.members[k], cand.match_valid, tol,
                                        max_iter=cfg.max_iter, min_inliers=cfg.min_inliers)
                if sim is not None:
                    found = ("similarity", sim[0], sim[1])
                else:
                    why += "; similarity verification failed"
            if found is not None and near is not None:
                m = np.asarray(found[1], np.float64)
                if np.linalg.norm(m[:, :2] @ model.centre + m[:, 2] - near) > near_radius:
                    found, far = None, far + 1
            if found is not None and (best is None or found[2].sum() > best[2].sum()):
                best, best_k = found, k
        if best is None and far:
            why = f"{far} verified pose(s) farther than {near_radius:.0f} px from the prediction"
        return best, why, best_k

    def update(self, keypoints: Any) -> Recognition:
        """One step of dynamic recognition: predict, recognise, check, refresh (§3.5).

        The search window is centred where the fish's last velocity puts it and sized
        with its predicted scale; the box's scale is filtered (``scale_gain``,
        ``scale_rate_gain``). When the current model fails, the initial model is tried
        over the whole frame (re-detection, with ``redetect_max_scale``).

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
        self._frame += 1
        self._predict_scale()
        if keypoints is None:
            self.tracking = False
            self._prev, self._velocity = None, None
            return self.recognise(self.model, _NO_KEYPOINTS, None)
        keypoints = _numpy_keypoints(keypoints)
        background = self.background_keypoints(keypoints)
        gap = self._frame - self._last_ok_frame
        x, y, w, h = self.box
        last_centre = np.array([x + w / 2 - 0.5, y + h / 2 - 0.5])
        shift = np.zeros(2)
        if cfg.predict_motion and self._motion is not None and gap <= _MAX_PREDICT_FRAMES:
            shift = self._motion * gap
        grow = math.exp(self._scale_x[0] - math.log(w)) if cfg.predict_motion else 1.0
        predicted = last_centre + shift
        window = None
        if self.tracking:
            g = cfg.search_window * grow
            window = (predicted[0] - g * w / 2 + 0.5, predicted[1] - g * h / 2 + 0.5, g * w, g * h)
        def prior(model):  # the scale filter's prediction relative to the model's box
            return dict(log_scale_prior=float(self._scale_x[0] - math.log(model.box[2])),
                        log_scale_prior_var=float(self._scale_p[0, 0]))

        res = self.recognise(self.model, keypoints, window, background, **prior(self.model))
        if res.ok and self.tracking:
            jump = np.linalg.norm(res.centre - predicted) / max(w, h)
            if jump > cfg.max_jump:
                res = res._replace(ok=False, reason=f"centre jump {jump:.2f} box sizes")
        from_initial = False
        if (cfg.anchor_min_inliers > 0 and self.tracking and self.initial_model is not self.model):
            anchor = self.recognise(self.initial_model, keypoints, window, background,
                                    max_scale=cfg.redetect_max_scale, **prior(self.initial_model))
            if (anchor.ok and anchor.n_inliers >= cfg.anchor_min_inliers
                    and np.linalg.norm(anchor.centre - predicted) / max(w, h) <= cfg.max_jump):
                res, from_initial = anchor._replace(source="initial"), True
        if not res.ok and cfg.keep_initial_model and self.initial_model is not self.model:
            alt = self.recognise(self.initial_model, keypoints, None, max_scale=cfg.redetect_max_scale,
                                 **prior(self.initial_model))
            if alt.ok:
                res, from_initial = alt._replace(source="initial"), True
        if res.ok:
            self._velocity = (res.point - self.point) if self.tracking else None
            if gap <= _MAX_PREDICT_FRAMES and not from_initial:
                self._motion = (res.point - self.point) / gap
            else:
                self._motion = None
            self._update_scale(self.initial_model if from_initial else self.model, res)
            self.box, self.point = res.box, res.point
            self._last_ok_frame = self._frame
            # Refresh only on a confident match; otherwise keep the model (its keypoints
            # and box stay together, from the frame they came from).
            if res.n_inliers >= cfg.refresh_min_inliers:
                new = FishModel.from_keypoints(keypoints, res.box, cfg.model_capacity, cfg.model_region,
                                               exclude=background, point=res.point)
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
        m = self.ops.match_descriptors(to_numpy(keypoints.descriptors), cur_valid, to_numpy(prev.descriptors),
                                       to_numpy(prev.valid).astype(bool), cfg.ratio, mutual=cfg.mutual)
        index, ok = np.asarray(m.index), np.asarray(m.valid)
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


#: (backend object, config, model capacity, frame capacity, descriptor length) of every pose
#: op shape :meth:`Recogniser.precompile` has run in this process.
_PRECOMPILED: set[tuple] = set()

#: Background keypoints are those outside the previous box grown by this fraction of its
#: size on each side (so the fish's own edge keypoints do not count as background).
_BACKGROUND_MARGIN = 0.1
#: The motion prediction is used for at most this many frames after the last success
#: (beyond it the fish's velocity says little about where it is).
_MAX_PREDICT_FRAMES = 5
#: Initial standard deviation of the scale filter's log-scale rate per frame (1 %/frame:
#: a fish doubling its image size in ~2 s).
_INITIAL_LOG_RATE_SD = 0.01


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


def _check_box(box) -> np.ndarray:
    b = np.asarray(box, np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= 0 or b[3] <= 0:
        raise ValueError(f"box must be (x, y, w, h) with w, h > 0, got {box!r}")
    return b
