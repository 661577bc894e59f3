"""Projection-curve segmentation (thesis §2.4, eq. 2.13–2.14), vectorised with fixed shapes.

The thresholded Gabor response (1 = feature) is projected onto rows, H_v(y) = Σ_x I(x, y),
and onto columns, H_h(x) = Σ_y I(x, y). For a side-on fish the band across the tail is nearly
vertical and the lateral band along the body nearly horizontal, so

* H_v has a run of rows above the tail-width threshold A spanning the tail's height, with a
  peak where the body band crosses it: the **tail interval** [y_tailstart, y_tailstop]
  (eq. 2.13) is the run of rows with H_v > A (gaps of ≤ 2·``tail_gap`` rows bridged) holding
  the peak y_max (eq. 2.14), then widened to the rows the tail's column strip covers. The thesis
  scans from the top and takes the first run; here the run around the global peak is taken so
  that a single speck of marine snow above the fish cannot capture the search.
* The slope test of §2.4: the mean slopes of H_v over [y_max − δ, y_max] and
  [y_max, y_max + δ], relative to H_v(y_max), must have magnitudes below m_min
  (``slope_max``).
* Inside the tail rows, H_h has a spike (the tail band) and a plateau beside it (the body
  band): the **tail columns** are the run around the spike above ``tail_column_fraction`` of
  its height, the **body interval** the longer of the two adjacent runs with at least
  ``body_min_count`` pixels per column (gaps up to ``body_gap`` columns bridged).

Tuning notes (the thesis gives no values for A, δ, m_min): on synthetic clear dives the tail
band is 4–6 px wide and 25–30 rows tall and the lateral band 2 px; A = 1–2 px, a bridged row
search and the strip refinement keep the whole tail; the slope test as written ("magnitudes
below m_min") is kept but off by default (``slope_max = 1``; relative slopes never exceed
1/δ): the body band's spike sits inside the tail's rows, so a steep peak is the normal case
for a fish, and no m_min separated fish from snow on those dives. A tail interval taller
than ``max_tail_fraction`` of the frame is rejected (texture or noise fills every row).

Rows outside the tail interval and columns outside tail and body are background (§2.4,
Fig. 2.10 c–d). Everything is computed with masks and argmax over fixed-size arrays; a frame
where a search fails gets ``tail_found`` / ``body_found`` False, never an exception.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from fishtrack.core.config.features import ProjectionConfig
from fishtrack.core.types import ProjectionResult  # one definition for both backends

__all__ = [
    "ProjectionResult",
    "projection_histograms",
    "run_around",
    "close_1d",
    "slope_test",
    "segment",
]


def projection_histograms(
    binary: Float[Array, "B H W"],
) -> tuple[Float[Array, "B H"], Float[Array, "B W"]]:
    """Row histogram H_v(y) and column histogram H_h(x) of a (soft or hard) binary image."""
    return jnp.sum(binary, axis=2), jnp.sum(binary, axis=1)


def run_around(
    indicator: Bool[Array, "B N"], centre: Int[Array, "B"]
) -> tuple[Int[Array, "B"], Int[Array, "B"], Bool[Array, "B"]]:
    """The maximal run of True around ``centre`` in each row of ``indicator``.

    Returns:
        (start, stop) inclusive and ``ok`` = indicator[centre]; where not ok, start = stop =
        centre.
    """
    n = indicator.shape[1]
    idx = jnp.arange(n, dtype=jnp.int32)[None, :]
    c = centre.astype(jnp.int32)[:, None]
    off = ~indicator
    # last False at or before centre, first False at or after centre
    before = jnp.max(jnp.where(off & (idx <= c), idx, -1), axis=1)
    after = jnp.min(jnp.where(off & (idx >= c), idx, n), axis=1)
    ok = jnp.take_along_axis(indicator, c, axis=1)[:, 0]
    start = jnp.where(ok, before + 1, centre)
    stop = jnp.where(ok, after - 1, centre)
    return start.astype(jnp.int32), stop.astype(jnp.int32), ok


def _shift1d(x: jax.Array, s: int, fill: bool) -> jax.Array:
    # y[i] = x[i - s] along axis 1, filled outside.
    if s == 0:
        return x
    n = x.shape[1]
    pad = jnp.full((x.shape[0], abs(s)), fill, x.dtype)
    if s > 0:
        return jnp.concatenate([pad, x[:, : n - s]], axis=1)
    return jnp.concatenate([x[:, -s:], pad], axis=1)


def close_1d(indicator: Bool[Array, "B N"], gap: int) -> Bool[Array, "B N"]:
    """1-D morphological closing with a window of 2·gap + 1: bridges runs of ≤ 2·gap False.

    Never extends a run past its outer ends (the outside counts as True for the erosion, so
    the run ends stay put only where real pixels are).
    """
    if gap <= 0:
        return indicator
    dil = indicator
    for s in range(1, gap + 1):
        dil = dil | _shift1d(indicator, s, False) | _shift1d(indicator, -s, False)
    ero = dil
    for s in range(1, gap + 1):
        ero = ero & _shift1d(dil, s, True) & _shift1d(dil, -s, True)
    return ero | indicator


def slope_test(
    row_hist: Float[Array, "B H"], peak: Int[Array, "B"], window: int, slope_max: float
) -> Bool[Array, "B"]:
    """§2.4: |slope| of H_v on [y_max − δ, y_max] and [y_max, y_max + δ] below m_min.

    Slopes are (H_v(y_max) − H_v(y_max ∓ δ)) / δ divided by H_v(y_max) (so m_min is unit-free);
    at the image border the window is clipped.
    """
    n = row_hist.shape[1]
    p = peak.astype(jnp.int32)
    lo = jnp.clip(p - window, 0, n - 1)
    hi = jnp.clip(p + window, 0, n - 1)
    take = lambda i: jnp.take_along_axis(row_hist, i[:, None], axis=1)[:, 0]  # noqa: E731
    hp = take(p)
    safe = jnp.maximum(hp, 1e-6)
    left = (hp - take(lo)) / jnp.maximum(p - lo, 1) / safe
    right = (hp - take(hi)) / jnp.maximum(hi - p, 1) / safe
    return (jnp.abs(left) < slope_max) & (jnp.abs(right) < slope_max)


def segment(
    binary: Float[Array, "B H W"], config: ProjectionConfig | None = None
) -> ProjectionResult:
    """Projection-curve search for the tail and body intervals (eq. 2.13–2.14, §2.4).

    Args:
        binary: (B, H, W) float, 1 on feature pixels (the thresholded Gabor response; a
            soft threshold's output also works for the histograms).
        config: ``ProjectionConfig``.

    Returns:
        ``ProjectionResult``.
    """
    if binary.ndim != 3:
        raise ValueError(f"segment: expected (B, H, W), got shape {binary.shape}")
    cfg = config or ProjectionConfig()
    b, h, w = binary.shape
    hv, _ = projection_histograms(binary)
    # eq. 2.14: the peak; eq. 2.13: the run of rows above A that holds it.
    peak = jnp.argmax(hv, axis=1).astype(jnp.int32)
    ty0, ty1, ok_rows = run_around(close_1d(hv > cfg.tail_width_a, int(cfg.tail_gap)), peak)
    slope_ok = slope_test(hv, peak, int(cfg.slope_window), cfg.slope_max)
    tail_found = ok_rows & slope_ok  # the row count is tested after the refinement

    rows = jnp.arange(h, dtype=jnp.int32)[None, :]
    row_mask = (rows >= ty0[:, None]) & (rows <= ty1[:, None])  # (B, H)
    hh = jnp.sum(binary * row_mask[:, :, None].astype(binary.dtype), axis=1)  # (B, W)

    # The tail spike in the column histogram.
    xpk = jnp.argmax(hh, axis=1).astype(jnp.int32)
    hpk = jnp.max(hh, axis=1)
    tx0, tx1, _ = run_around(hh > cfg.tail_column_fraction * hpk[:, None], xpk)
    tx0 = jnp.where(hpk > 0, tx0, xpk)
    tx1 = jnp.where(hpk > 0, tx1, xpk)

    # The fish's columns: a bridged run of non-empty columns around the spike.
    present = hh >= cfg.body_min_count
    closed = close_1d(present, int(cfg.body_gap))
    fx0, fx1, _ = run_around(closed | _in_interval(w, tx0, tx1), xpk)
    cols = jnp.arange(w, dtype=jnp.int32)[None, :]
    left_mass = jnp.sum(jnp.where((cols >= fx0[:, None]) & (cols < tx0[:, None]), hh, 0.0), 1)
    right_mass = jnp.sum(jnp.where((cols > tx1[:, None]) & (cols <= fx1[:, None]), hh, 0.0), 1)
    right = right_mass >= left_mass
    bx0 = jnp.where(right, tx1 + 1, fx0)
    bx1 = jnp.where(right, fx1, tx0 - 1)
    # Trim to real pixels (the bridge may end in a gap next to the tail).
    in_body = (cols >= bx0[:, None]) & (cols <= bx1[:, None]) & present
    bx0t = jnp.min(jnp.where(in_body, cols, w), axis=1)
    bx1t = jnp.max(jnp.where(in_body, cols, -1), axis=1)
    has_body = bx1t >= bx0t
    bx0 = jnp.where(has_body, bx0t, bx0).astype(jnp.int32)
    bx1 = jnp.where(has_body, bx1t, bx1).astype(jnp.int32)
    body_found = tail_found & has_body & ((bx1 - bx0 + 1) >= cfg.min_body_cols)

    col_t = _in_interval(w, tx0, tx1)
    col_b = _in_interval(w, bx0, bx1)
    # Refinement: the tail's rows are where the tail's column strip holds pixels (bridged
    # over short gaps), around the peak row — the rows' own search sees the tail band's
    # 1–2 px per row against marine-snow rows, the strip sees the tail alone.
    strip = jnp.sum(binary * col_t[:, None, :].astype(binary.dtype), axis=2)  # (B, H)
    strip_on = close_1d(strip >= 1.0, int(cfg.tail_gap))
    centre = jnp.where(jnp.take_along_axis(strip_on, peak[:, None], axis=1)[:, 0],
                       peak, jnp.argmax(strip, axis=1).astype(jnp.int32))
    sy0, sy1, s_ok = run_around(strip_on, centre)
    ty0 = jnp.where(s_ok & tail_found, jnp.minimum(ty0, sy0), ty0)
    ty1 = jnp.where(s_ok & tail_found, jnp.maximum(ty1, sy1), ty1)
    row_mask = (rows >= ty0[:, None]) & (rows <= ty1[:, None])
    n_rows = ty1 - ty0 + 1
    # A "tail" taller than max_tail_fraction of the frame is texture (noise, weed), not a fish.
    tail_found = tail_found & (n_rows >= cfg.min_tail_rows) & (n_rows <= cfg.max_tail_fraction * h)
    body_found = body_found & tail_found
    tail_mask = row_mask[:, :, None] & col_t[:, None, :] & tail_found[:, None, None]
    body_mask = row_mask[:, :, None] & col_b[:, None, :] & body_found[:, None, None]
    return ProjectionResult(
        row_hist=hv,
        col_hist=hh,
        peak_row=peak,
        tail_rows=jnp.stack([ty0, ty1], axis=1),
        tail_cols=jnp.stack([tx0, tx1], axis=1),
        body_cols=jnp.stack([bx0, bx1], axis=1),
        body_side=jnp.where(right, 1, -1).astype(jnp.int32),
        slope_ok=slope_ok,
        tail_found=tail_found,
        body_found=body_found,
        tail_mask=tail_mask,
        body_mask=body_mask,
    )


def _in_interval(n: int, lo: jax.Array, hi: jax.Array) -> Bool[Array, "B N"]:
    idx = jnp.arange(n, dtype=jnp.int32)[None, :]
    return (idx >= lo[:, None]) & (idx <= hi[:, None])
