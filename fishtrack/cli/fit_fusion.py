"""``fishtrack fit-fusion DIVE --out params.json``: fit the fusion variances of a recording.

The dive is tracked first (``fishtrack.track`` with ``estimator="none"``: per-frame image
positions, the monocular feature-scaling range of the Gabor path, and the sonar contacts); the
measurement noise and process noise are then fitted by maximising the EKF's innovation
likelihood (``fishtrack_jax.estimation.fit_variances``), and the fitted ``FusionConfig`` is
written with ``fishtrack.estimation_io.save_fusion_params`` for ``fishtrack run
--fusion-params params.json``.

Inputs ``fit_fusion_from_track`` needs (arrays per video frame, then per sonar contact):
video times (s), fish pixel position (u, v), a validity mask, optionally the monocular range
(m) and its per-frame variance (m²; ``scaling.MonocularRange.var_pixel_m2``: the EKF carries
the size prior's part as its log-size state); contact times (s), slant ranges (m), bearings (rad, +
starboard); the camera intrinsics and sensor mountings (a ``SensorGeometry``).
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from ..backends import BACKENDS

__all__ = ["add_fit_fusion_parser", "fit_fusion_from_track", "run_fit_fusion"]

_SONAR_PARAMS = ("sonar_range_var", "sonar_bearing_var")
_MONO_PARAMS = ("mono_var_scale", "mono_bias_var", "mono_bias_tau")


def fit_fusion_from_track(video_times, video_xy, video_valid, sonar_times=(), sonar_range=(),
                          sonar_bearing=(), *, geometry, mono_range=None, mono_range_var=None,
                          init=None, fit=None, max_steps: int = 100, sonar_bearing_sd=None,
                          width_px: float | None = None):
    """Fit the fusion variances from a track's observations and the sonar contacts.

    Args:
        video_times: (F,) s. video_xy: (F, 2) pixels (NaN where not seen). video_valid: (F,).
        sonar_times, sonar_range, sonar_bearing: (C,) contacts (may be empty).
        geometry: ``fishtrack_jax.estimation.SensorGeometry``.
        mono_range, mono_range_var: optional (F,) monocular range (m) and its per-frame
            variance (m², ``MonocularRange.var_pixel_m2``).
        init: starting ``FusionConfig`` (default ``FusionConfig()``).
        fit: parameter names to fit (``fishtrack_jax.estimation.PARAM_NAMES``); default: all
            that the config's filter uses and the data can inform (no sonar variances without
            contacts, no monocular parameters without monocular ranges).
        max_steps: BFGS iteration limit.
        sonar_bearing_sd, width_px: the contacts' bearing sds (rad; default the config's) and
            the image width (px); with ``width_px`` and ``init.video_sonar_veto`` the frames
            the sonar's veto rejects (``fishtrack_jax.estimation.identity``, smoothed rule)
            are left out of the fit, as the tracker leaves them out of the filter.

    Returns:
        (config, diagnostics): the fitted ``FusionConfig`` and a dict for the JSON file, with
        the fitted ``values`` (variances, s), their ``std_errors`` and ``relative_std_errors``
        (Cramér–Rao: the observed information at the fit; NaN → null where it is singular).
        A parameter whose relative standard error exceeds ``init.fit_max_relative_se`` (or
        has none) is poorly determined by this recording: the config keeps its starting
        (calibrated) value, the others are refitted with it fixed (``written_values``), and
        ``poorly_determined`` lists it with ``message`` saying so (empty when every parameter
        is determined).

    Raises:
        ValueError: when there is nothing to fit (no valid video frame).
    """
    from fishtrack.core.config import FusionConfig
    from fishtrack_jax import estimation as est  # stage 2 is JAX-only (README, Architecture)

    init = FusionConfig() if init is None else init
    valid = np.asarray(video_valid, bool)
    if not valid.any():
        raise ValueError("fit-fusion: the track has no valid video frame to fit on")
    vetoed = np.zeros(valid.shape, bool)
    if width_px is not None and init.tracklet_min_frames > 1:
        # as fuse: the frames of too short tracklets are left out (FusionConfig.tracklet_min_frames)
        from fishtrack_jax.estimation.identity import short_tracklet_frames, video_tracklets

        short = short_tracklet_frames(video_tracklets(video_times, video_xy, valid, width_px, init),
                                      init.tracklet_min_frames)
        valid = valid & ~short
        if not valid.any():
            raise ValueError("fit-fusion: the track has no valid video frame to fit on "
                             f"(all in tracklets under FusionConfig.tracklet_min_frames = {init.tracklet_min_frames})")
    if width_px is not None and init.video_sonar_veto and len(np.atleast_1d(sonar_times)):
        from fishtrack_jax.estimation.identity import sonar_veto

        bsd = init.sonar_bearing_sd_rad if sonar_bearing_sd is None else sonar_bearing_sd
        vetoed = sonar_veto(video_times, video_xy, valid, sonar_times, sonar_range, sonar_bearing, bsd,
                            geometry, width_px, init, mono_range=mono_range).vetoed
        valid = valid & ~vetoed
    n_contacts = int(np.sum(np.isfinite(np.asarray(sonar_range, np.float64))))
    has_mono = mono_range is not None and bool(np.any(np.isfinite(np.asarray(mono_range, np.float64)) & valid))
    if fit is None:
        fit = tuple(n for n in est.active_params(init)
                    if not (n in _SONAR_PARAMS and n_contacts < 2)
                    and not (n in _MONO_PARAMS and not has_mono))
    stream = est.build_stream(video_times, video_xy, valid, sonar_times, sonar_range, sonar_bearing,
                              mono_range=mono_range if has_mono else None,
                              mono_range_var=mono_range_var if has_mono else None, config=init)
    fit = tuple(fit)
    res = est.fit_variances(stream, geometry, init, fit=fit, max_steps=max_steps)
    # what this recording says about every parameter asked for (Cramér–Rao: √diag of the
    # inverse Hessian of −log-likelihood at the fit)
    values = {n: float(v) for n, v in zip(est.PARAM_NAMES, res.params) if n in fit}
    std_errors = {n: float(v) for n, v in zip(est.PARAM_NAMES, res.std_errors) if n in fit}
    rel = {n: float(v) for n, v in zip(est.PARAM_NAMES, res.log_std_errors) if n in fit}
    poor = [n for n in fit if not (rel[n] <= init.fit_max_relative_se)]  # NaN (singular) counts as poor
    kept = tuple(n for n in fit if n not in poor)
    config = res.config
    if poor:
        # keep the calibrated value of what the recording cannot tell, refit the rest with it fixed
        if kept:
            res = est.fit_variances(stream, geometry, init, fit=kept, max_steps=max_steps, std_errors=False)
            config = res.config
        else:
            config = init
    message = ""
    if poor:
        message = (f"fit-fusion: poorly determined by this recording (relative standard error above "
                   f"{init.fit_max_relative_se:g}; {n_contacts} sonar contacts, {int(valid.sum())} valid frames): "
                   + ", ".join(f"{n} ({rel[n]:.0%})" if np.isfinite(rel[n]) else f"{n} (singular)" for n in poor)
                   + "; kept the starting (calibrated) values for them")
    final = est.params_from_config(config)
    diag = {"nll": res.nll, "nll_init": res.nll_init, "grad_norm": res.grad_norm, "steps": res.steps,
            "converged": res.converged, "rows": res.rows, "fitted": list(fit), "frames": int(valid.size),
            "valid_frames": int(valid.sum()), "contacts": n_contacts, "video_vetoed_frames": int(vetoed.sum()),
            "values": values, "std_errors": std_errors, "relative_std_errors": rel,
            "note": ("sonar variances from fewer than ~200 contacts are poorly determined: their relative "
                     "standard error is at least sqrt(2/contacts), 37 % for the ~15 contacts of a 60 s dive; "
                     "see relative_std_errors") if n_contacts < 200 else "",
            "poorly_determined": poor, "message": message,
            # the values written: refitted where determined, the starting ones where not
            "written_values": {n: float(v) for n, v in zip(est.PARAM_NAMES, final) if n in fit}}
    return config, diag


def _video_tracking():
    from fishtrack.core.config.fusion import FusionConfig

    # the tracker's default, so that the fields not fitted keep the tracker's values
    return FusionConfig.video_tracking()


def run_fit_fusion(dive, out, *, method: str = "gabor", backend: str = "jax", init=None,
                   fit=None, max_steps: int = 100) -> pathlib.Path:
    """Track ``dive``, fit its fusion variances, write them to ``out``; returns the path."""
    import fishtrack
    from fishtrack.estimation_io import save_fusion_params
    from fishtrack.fusion import dive_geometry

    dive_obj = fishtrack.open_dive(dive)
    track = fishtrack.track(dive_obj, backend=backend, method=method, estimator="none", show_progress=False)
    cols = track.columns
    geometry = dive_geometry(dive_obj)
    valid = np.asarray(cols["valid"], bool)
    xy = np.stack([cols["x_px"], cols["y_px"]], axis=1).astype(np.float64)
    mono_r = mono_v = None
    if "tail_span_px" in cols:
        from fishtrack.core.config.fusion import FusionConfig
        from fishtrack.monocular import column_extent_px, monocular_ranges

        # the same feature-scaling ranges as the tracker's (whole tail line, pixel sds of
        # the starting config); the EKF takes the per-frame part of the variance
        start = init or FusionConfig.video_tracking()
        mono_r, _, mono_v = monocular_ranges(dive_obj, cols["tail_span_px"], cols["body_width_px"],
                                             valid, start,
                                             extent_px=(column_extent_px(cols) if start.mono_length_cue
                                                        == "tail+extent" else None))
    c = track.contacts
    config, diag = fit_fusion_from_track(
        np.asarray(cols["time_s"], np.float64), xy, valid,
        np.array([k.time_s for k in c], np.float64), np.array([k.range_m for k in c], np.float64),
        np.array([k.bearing_rad for k in c], np.float64), geometry=geometry, mono_range=mono_r,
        mono_range_var=mono_v, init=init or _video_tracking(), fit=fit, max_steps=max_steps,
        sonar_bearing_sd=np.array([k.bearing_sd_rad for k in c], np.float64),
        width_px=dive_obj.metadata.camera.width)
    if diag["message"]:
        print(diag["message"])
    diag["dive"] = str(dive)
    diag["method"] = method
    return pathlib.Path(save_fusion_params(out, config, diag))


def _handle(args: argparse.Namespace) -> int:
    from fishtrack.estimation_io import load_fusion_params

    init = load_fusion_params(args.init) if args.init is not None else None
    fit = tuple(s.strip() for s in args.fit.split(",") if s.strip()) if args.fit else None
    path = run_fit_fusion(args.dive, args.out, method=args.method, backend=args.backend, init=init,
                          fit=fit, max_steps=args.max_steps)
    print(f"fit-fusion: wrote {path}")
    return 0


def add_fit_fusion_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``fit-fusion`` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "fit-fusion", help="fit the fusion variances of a dive (innovation likelihood, BFGS)",
        description="Track a dive, then fit the EKF's measurement and process noise by maximising "
                    "the innovation likelihood; writes a JSON file for 'fishtrack run --fusion-params'.")
    p.add_argument("dive", type=pathlib.Path, help="dive folder")
    p.add_argument("--out", type=pathlib.Path, required=True, help="output JSON path")
    p.add_argument("--init", type=pathlib.Path, default=None, help="start from a fusion-params JSON")
    p.add_argument("--method", choices=("gabor", "sift"), default="gabor", help="perception path")
    p.add_argument("--backend", choices=BACKENDS, default="jax", help="perception backend")
    p.add_argument("--fit", default=None,
                   help="comma-separated parameters to fit (pixel_var_u, pixel_var_v, mono_var_scale, "
                        "sonar_range_var, sonar_bearing_var, accel_psd; turn_rate_psd with motion model "
                        "ct; pixel_bias_var_u, pixel_bias_var_v, pixel_bias_tau, mono_bias_var, "
                        "mono_bias_tau with the bias states); default: all the data informs")
    p.add_argument("--max-steps", type=int, default=100, help="BFGS iteration limit")
    p.set_defaults(func=_handle)
    return p
