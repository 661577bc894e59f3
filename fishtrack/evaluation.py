"""Scoring a track against a synthetic dive's truth: ``fishtrack.evaluate``.

Detection rate over the frames the thesis's assumptions hold in (side-on, fully visible),
false positives, image-position error, and — for a fused track — range, bearing and depth
RMSE and the share of frames whose truth lies inside the reported 2σ interval.
"""

from __future__ import annotations

import numpy as np

from .dive import Dive
from .tracks import Track

__all__ = ["evaluate"]


def evaluate(track_: Track, dive: Dive) -> dict[str, float]:
    """Compare a track with a synthetic dive's truth: detection rate, image and 3-D errors.

    Returns a dict: ``detection_rate`` (valid frames among side-on, fully visible ones),
    ``false_positive_rate`` (valid frames where the fish is not visible), image-position error
    median and 90th percentile in pixels and as a fraction of the fish length, and, when
    the track has a fused state, range / bearing / depth RMSE and the fraction of frames
    whose truth lies inside the reported 2σ interval of each.
    """
    truth = dive.truth
    if truth is None:
        raise ValueError(f"{dive.path}: no truth.csv to evaluate against")
    frames = track_["frame"]
    if len(frames) and int(frames.max()) >= len(truth):
        raise ValueError(f"{dive.path}: truth.csv has {len(truth)} rows but the track reaches "
                         f"frame {int(frames.max())}")
    t = truth[frames]
    names = t.dtype.names or ()
    missing = [c for c in ("frame", "visible", "x_px", "y_px", "length_px") if c not in names]
    if missing:
        raise ValueError(f"{dive.path}: truth.csv lacks the columns {missing}")
    visible = t["visible"].astype(bool)
    good = visible.copy()
    # synthetic dives mark the frames the thesis's assumptions hold in; a hand-made truth
    # file may not, and then every visible frame counts
    for flag in ("side_on", "fully_visible"):
        if flag in names:
            good &= t[flag].astype(bool)
    valid = track_["valid"]
    err = np.hypot(track_["x_px"] - t["x_px"], track_["y_px"] - t["y_px"])
    rel = err / np.maximum(t["length_px"], 1e-6)
    hit = valid & good
    out: dict[str, float] = {
        "frames": float(len(frames)),
        "eligible_frames": float(good.sum()),  # side-on, fully visible (where marked)
        "detection_rate": float(hit.sum() / max(good.sum(), 1)),
        "detection_within_10pct_rate": float((hit & (rel <= 0.10)).sum() / max(good.sum(), 1)),
        "false_positive_rate": float((valid & ~visible).sum() / max((~visible).sum(), 1)),
        "position_err_px_median": float(np.nanmedian(err[hit])) if hit.any() else float("nan"),
        "position_err_px_p90": float(np.nanpercentile(err[hit], 90)) if hit.any() else float("nan"),
        "position_err_rel_median": float(np.nanmedian(rel[hit])) if hit.any() else float("nan"),
    }
    if track_.has_fused_state:
        sv = track_["state_valid"] & visible
        for name in ("range_m", "bearing_rad", "depth_m"):
            if name not in names:
                continue
            e = track_[name] - t[name]
            sd = track_[f"{name}_sd"]
            ok = sv & np.isfinite(e)
            out[f"{name}_rmse"] = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")
            out[f"{name}_within_2sd"] = (float(np.mean(np.abs(e[ok]) <= 2 * sd[ok]))
                                         if ok.any() else float("nan"))
        out["state_valid_rate"] = float(sv.sum() / max(visible.sum(), 1))
    return out
