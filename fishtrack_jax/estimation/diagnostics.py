"""What a filter run says about itself: when the fish was last confirmed, and whether the
innovations are as large as the filter expected (consistency).

* ``confirmation_age``: per video frame, the seconds since the last accepted update of any
  sensor (online), or to the nearest one before or after (smoothed). A state that no sensor
  has confirmed for longer than ``FusionConfig.lost_after_s`` is an extrapolation, not a
  track: ``lost_spans`` turns the frames beyond it into spans.
* ``nis_consistency``: the normalised innovation squared y_kᵀS_k⁻¹y_k of every row the filter
  tried to use (accepted or gated), per sensor. For a consistent filter it is chi-square with
  m_k degrees of freedom (Bar-Shalom, Li & Kirubarajan 2001, §5.4): a fraction p of rows lie
  inside the two-sided band between the (1 ∓ p)/2 quantiles and the mean of NIS / m is 1. A
  fraction well under p, or a mean far from 1, says the noise settings do not describe the
  recording (too small R: NIS large, overconfident bands; too large: NIS small).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .ekf import FLAG_INVALID, FLAG_LOW_CONFIDENCE, FLAG_NAN, FilterOutput
from .measurements import MeasurementStream
from .params import chi2_quantile
from .sensor_models import KIND_CAMERA, KIND_CAMERA_RANGE, KIND_SONAR

__all__ = ["confirmation_age", "lost_spans", "nis_band", "nis_consistency", "nis_series", "SENSOR_NAMES"]

#: Row kind → the name the diagnostics use.
SENSOR_NAMES = {KIND_CAMERA: "camera", KIND_CAMERA_RANGE: "camera+range", KIND_SONAR: "sonar"}


@functools.partial(jax.jit, static_argnames=("n_frames", "two_sided"))
def confirmation_age(stream: MeasurementStream, filtered: FilterOutput, *, n_frames: int,
                     two_sided: bool = False) -> jax.Array:
    """(F,) seconds from each video frame to the last accepted row of any sensor (inf if none).

    ``two_sided``: the nearest accepted row before or after the frame (for a smoothed state,
    which the later rows inform too).
    """
    t = filtered.times
    acc = filtered.accepted
    last = jax.lax.cummax(jnp.where(acc, t, -jnp.inf))
    age = t - last
    if two_sided:
        nxt = jax.lax.cummin(jnp.where(acc, t, jnp.inf), reverse=True)
        age = jnp.minimum(age, nxt - t)
    n = t.shape[0]
    target = jnp.where(stream.frame >= 0, stream.frame, n_frames)
    rows = jnp.full((n_frames,), -1, jnp.int32).at[target].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    return jnp.where(rows >= 0, age[jnp.maximum(rows, 0)], jnp.inf)


def lost_spans(lost: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] frame indices (inclusive) of the runs of True in ``lost`` (F,)."""
    lost = np.asarray(lost, bool)
    if not lost.any():
        return []
    d = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def _tried(filtered: FilterOutput) -> np.ndarray:
    # rows whose NIS was computed: valid, finite, confident enough (accepted or gated)
    flags = np.asarray(filtered.flags)
    return (flags & (FLAG_INVALID | FLAG_NAN | FLAG_LOW_CONFIDENCE)) == 0


def nis_series(filtered: FilterOutput, time_origin_s: float = 0.0) -> dict[str, dict[str, np.ndarray]]:
    """Per sensor name: {"time_s", "nis", "dof", "accepted"} of the rows tried (numpy)."""
    tried = _tried(filtered)
    kind = np.asarray(filtered.kind)
    t = np.asarray(filtered.times, np.float64) + float(time_origin_s)
    out = {}
    for k, name in SENSOR_NAMES.items():
        m = tried & (kind == k)
        if m.any():
            out[name] = {"time_s": t[m], "nis": np.asarray(filtered.nis, np.float64)[m],
                         "dof": np.asarray(filtered.dof)[m], "accepted": np.asarray(filtered.accepted)[m]}
    return out


def nis_band(dof: int, probability: float) -> tuple[float, float]:
    """The two-sided chi-square(dof) band holding ``probability`` of a consistent filter's NIS."""
    return chi2_quantile((1 - probability) / 2, dof), chi2_quantile((1 + probability) / 2, dof)


def nis_consistency(filtered: FilterOutput, config) -> dict:
    """Per-sensor NIS summary and a verdict, JSON-ready.

    Args:
        filtered: ``ekf_filter``'s output.
        config: ``FusionConfig`` (``nis_band_probability``, ``nis_min_inside_fraction``,
            ``nis_mean_ratio_limit``, ``nis_min_rows``).

    Returns:
        {"band_probability": p, "sensors": {name: {"rows", "inside_band", "above_band",
        "below_band", "mean_nis_per_dof", "consistent"}}, "consistent": bool (every judged
        sensor), "warning": str ("" when consistent)}. A sensor with fewer than
        ``nis_min_rows`` rows is reported but not judged (``consistent`` None).
    """
    p = config.nis_band_probability
    sensors: dict[str, dict] = {}
    problems = []
    for name, s in nis_series(filtered).items():
        lo = np.empty(len(s["nis"]))
        hi = np.empty(len(s["nis"]))
        for m in np.unique(s["dof"]):
            a, b = nis_band(int(m), p)
            lo[s["dof"] == m], hi[s["dof"] == m] = a, b
        nis = s["nis"]
        n = int(nis.size)
        inside = float(np.mean((nis >= lo) & (nis <= hi)))
        ratio = float(np.mean(nis / s["dof"]))
        entry = {"rows": n, "inside_band": inside, "above_band": float(np.mean(nis > hi)),
                 "below_band": float(np.mean(nis < lo)), "mean_nis_per_dof": ratio,
                 "consistent": None}
        if n >= config.nis_min_rows:
            lim = config.nis_mean_ratio_limit
            ok = inside >= config.nis_min_inside_fraction and 1 / lim <= ratio <= lim
            entry["consistent"] = bool(ok)
            if not ok:
                way = "noise set too small: bands too narrow" if ratio > 1 else \
                    "noise set too large: bands too wide"
                problems.append(f"{name}: NIS inside its {p:.0%} band for {inside:.0%} of {n} rows, "
                                f"mean NIS/dof {ratio:.2g} ({way})")
        sensors[name] = entry
    warning = ("filter inconsistent: " + "; ".join(problems) +
               " (refit with 'fishtrack fit-fusion')") if problems else ""
    return {"band_probability": p, "sensors": sensors, "consistent": not problems, "warning": warning}
