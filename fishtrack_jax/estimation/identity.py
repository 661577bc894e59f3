"""Which object the video path is on: tracklets of its positions, and the sonar's veto.

The Gabor path gives one position a frame and no identity: with a second fish in view it
jumps to it and back (40–85 px between frames on the calibration dives) and can stay on it for
seconds. Each of those frames is inside a likelihood model's band once the state has followed
them, so the filter cannot reject them one at a time. Two steps instead, before the filter:

* ``video_tracklets``: a ``lax.scan`` over the frames with ``FusionConfig.tracklet_slots``
  slots; a valid position continues the nearest slot whose last position is within
  (``tracklet_jump_width`` + ``tracklet_speed_width_s`` · Δt) × the image width and which was
  continued within ``tracklet_max_gap_s``, else it starts a new tracklet in the oldest slot.
  A tracklet is then one object's positions, as far as motion can tell.
* ``sonar_veto``: every sonar contact is projected into the image (its slant range and
  bearing in the sonar's plane; the column barely depends on the unresolved elevation) and
  checked against the video rows within ``sonar_veto_window_s`` of it: a tracklet whose rows
  there lie (median) farther from the contact's column than ``sonar_veto_lengths`` fish
  lengths (at the contact's range) or the contact's 2σ bearing band, whichever is wider, is
  *contradicted* by it, otherwise *confirmed*. Each frame takes the verdict of its tracklet's nearest
  check in time (``causal``: the latest check at or before it), and a contradicted frame is
  vetoed: the caller marks it invalid, so the filter never sees it. A tracklet that no contact
  checked keeps its frames. With ``sonar_veto_whole_window`` a contact whose window runs past
  the recording's first or last frame (its scan may be cut by the end) checks nothing.
* The range check (``sonar_veto_range_log`` > 0, with the frames' monocular ranges; round
  15): a check also contradicts where the median log ratio of the tracklet's monocular ranges
  there (at least ``sonar_veto_range_min_rows`` of them) to the contact's camera distance
  exceeds it — the 2-D sonar cannot see elevation, so a second fish at nearly the same bearing
  but another height passes the column check, not the range one. With
  ``sonar_veto_cut_range_only`` a contact the whole-window rule would drop checks by its range
  only, and only to contradict (a cut scan clips the bearing extent, not the range).
* Rules on the frames no check reaches (off by default): ``sonar_veto_rivals`` vetoes a frame
  of an unchecked tracklet where another tracklet's confirmed frame lies within
  ``sonar_veto_rival_s`` (``rival_frames``); ``sonar_veto_unchecked_min_frames`` vetoes the
  frames of unchecked tracklets shorter than that.
* Reachability (``sonar_veto_reach_speed_mps`` > 0, off by default; round 17): a contact
  outside a tracklet's window still judges it if the tracklet has no check — its rows nearest
  the contact in time lie farther from the contact's column, in metres at the contact's
  camera distance, than the check's tolerance plus a sideways fish speed × their time from
  it (``unreachable_frames``).

Stage 2, cheap: the scan is one compiled loop over frames; the veto is numpy over the
(contact, nearby row) pairs, of which a contact has a few dozen.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .frames import SensorGeometry, sensor_to_body
from .sensor_models import camera_h

__all__ = ["VideoIdentity", "video_tracklets", "contact_columns", "sonar_veto", "rival_frames", "short_tracklet_frames",
           "unreachable_frames"]


class VideoIdentity(NamedTuple):
    """Per frame (F,): ``tracklet`` label (−1 where invalid), ``vetoed`` (a sonar check
    contradicts the frame's tracklet), ``checked`` (some check applies to it)."""

    tracklet: np.ndarray
    vetoed: np.ndarray
    checked: np.ndarray


@functools.partial(jax.jit, static_argnames=("slots",))
def _tracklets(times, xy, valid, width, jump, speed, max_gap, *, slots: int):
    def step(carry, row):
        slot_xy, slot_t, slot_label, next_label = carry
        t, p, ok = row
        dt = t - slot_t
        dist = jnp.sqrt(jnp.sum((slot_xy - p[None, :]) ** 2, axis=-1))
        near = (dt <= max_gap) & (dist <= width * (jump + speed * dt))
        cont = ok & jnp.any(near)
        k_near = jnp.argmin(jnp.where(near, dist, jnp.inf))
        k_new = jnp.argmin(slot_t)  # the oldest (an empty slot is −inf)
        k = jnp.where(cont, k_near, k_new)
        label = jnp.where(cont, slot_label[k], next_label)
        upd = ok
        slot_xy = jnp.where(upd, slot_xy.at[k].set(p), slot_xy)
        slot_t = jnp.where(upd, slot_t.at[k].set(t), slot_t)
        slot_label = jnp.where(upd, slot_label.at[k].set(label), slot_label)
        next_label = next_label + (ok & ~cont).astype(next_label.dtype)
        return (slot_xy, slot_t, slot_label, next_label), jnp.where(ok, label, -1)

    init = (jnp.zeros((slots, 2), xy.dtype), jnp.full((slots,), -jnp.inf, times.dtype),
            jnp.full((slots,), -1, jnp.int32), jnp.zeros((), jnp.int32))
    _, labels = jax.lax.scan(step, init, (times, xy, valid))
    return labels


def video_tracklets(times, xy, valid, width_px: float, config) -> np.ndarray:
    """(F,) tracklet label per frame (−1 where not valid); labels count up from 0 in order of
    their first frame. ``times`` (F,) s, ``xy`` (F, 2) px, ``width_px`` the image width."""
    times = np.asarray(times, np.float64)
    xy = np.asarray(xy, np.float64)
    valid = np.asarray(valid, bool) & np.all(np.isfinite(xy), axis=-1) & np.isfinite(times)
    if times.size == 0:
        return np.zeros(0, np.int64)
    t0 = float(np.min(times[valid])) if valid.any() else 0.0
    n = times.size
    # padded to a power of two (invalid rows change nothing): few compiled shapes for many lengths
    pad = max(256, 1 << (n - 1).bit_length()) - n
    labels = _tracklets(jnp.asarray(np.pad(np.where(valid, times - t0, 0.0), (0, pad)), jnp.float32),
                        jnp.asarray(np.pad(np.where(valid[:, None], xy, 0.0), ((0, pad), (0, 0))), jnp.float32),
                        jnp.asarray(np.pad(valid, (0, pad))),
                        float(width_px), float(config.tracklet_jump_width),
                        float(config.tracklet_speed_width_s), float(config.tracklet_max_gap_s),
                        slots=int(config.tracklet_slots))
    return np.asarray(labels, np.int64)[:n]


def short_tracklet_frames(labels, min_frames: int, *, causal: bool = False) -> np.ndarray:
    """(F,) the frames of tracklets shorter than ``min_frames`` valid frames
    (``FusionConfig.tracklet_min_frames``; ``labels`` from :func:`video_tracklets`, −1 where
    invalid). ``causal``: a frame counts only its tracklet's frames up to and including it,
    so a tracklet's first ``min_frames`` − 1 frames are always short (online, its length is
    not known yet). ``min_frames`` ≤ 1 marks nothing."""
    labels = np.asarray(labels, np.int64)
    out = np.zeros(labels.shape, bool)
    ok = labels >= 0
    if min_frames <= 1 or not ok.any():
        return out
    lab = labels[ok]
    if causal:
        # the running count of each label in frame order
        order = np.argsort(lab, kind="stable")
        srt = lab[order]
        start = np.searchsorted(srt, srt, side="left")
        rank = np.empty(lab.size, np.int64)
        rank[order] = np.arange(lab.size) - start + 1
        out[ok] = rank < min_frames
    else:
        out[ok] = np.bincount(lab)[lab] < min_frames
    return out


@jax.jit
def _contact_columns(rng, brg, g: SensorGeometry):
    p_s = jnp.stack([rng * jnp.cos(brg), rng * jnp.sin(brg), jnp.zeros_like(rng)], axis=-1)
    p_b = jax.vmap(lambda p: sensor_to_body(p, g.sonar))(p_s)
    return jax.vmap(lambda p: camera_h(p, g))(p_b)


def contact_columns(sonar_range, sonar_bearing, geometry: SensorGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(C,) image column (px) where each contact's fish would appear, and (C,) the camera
    distance X_c to it (m); the contact is placed in the sonar's plane (elevation 0)."""
    r = np.asarray(sonar_range, np.float64).reshape(-1)
    if r.size == 0:
        return np.zeros(0), np.zeros(0)
    b = np.broadcast_to(np.asarray(sonar_bearing, np.float64), r.shape)
    # padded to a power of two (at least 16; padding contacts at 1 m, 0 rad): few compiled
    # shapes for recordings with different numbers of contacts
    pad = max(16, 1 << (r.size - 1).bit_length()) - r.size
    h = np.asarray(_contact_columns(jnp.asarray(np.pad(r, (0, pad), constant_values=1.0), jnp.float32),
                                    jnp.asarray(np.pad(b, (0, pad)), jnp.float32), geometry), np.float64)
    return h[:r.size, 0], h[:r.size, 2]


def sonar_veto(times, xy, valid, sonar_times, sonar_range, sonar_bearing, sonar_bearing_sd,
               geometry: SensorGeometry, width_px: float, config, *, causal: bool = False,
               mono_range=None) -> VideoIdentity:
    """The frames of tracklets a sonar contact contradicts (module docstring).

    Args:
        times, xy, valid: (F,) frame times s, (F, 2) image positions px, (F,) valid.
        sonar_times, sonar_range, sonar_bearing, sonar_bearing_sd: (C,) contacts (s, m, rad,
            rad; the sd scalar or (C,)).
        geometry: the sensors' ``SensorGeometry``; width_px: the image width.
        config: ``FusionConfig`` (its ``tracklet_*`` and ``sonar_veto_*`` fields).
        causal: a frame takes only checks at or before its time (online filtering).
        mono_range: optional (F,) monocular range of each frame, m (NaN where none): with
            ``config.sonar_veto_range_log`` > 0 a check also contradicts its tracklet where the
            median log ratio of these ranges (≥ ``sonar_veto_range_min_rows`` of them) to the
            contact's camera distance exceeds it (the range check; module docstring).
    """
    times = np.asarray(times, np.float64)
    xy = np.asarray(xy, np.float64)
    valid = np.asarray(valid, bool) & np.all(np.isfinite(xy), axis=-1)
    n = times.size
    labels = video_tracklets(times, xy, valid, width_px, config)
    vetoed = np.zeros(n, bool)
    checked = np.zeros(n, bool)
    c_t = np.asarray(sonar_times, np.float64).reshape(-1)
    c_r = np.asarray(sonar_range, np.float64).reshape(-1)
    c_b = np.asarray(sonar_bearing, np.float64).reshape(-1)
    c_bsd = np.broadcast_to(np.asarray(sonar_bearing_sd, np.float64), c_t.shape)
    usable = np.isfinite(c_t) & np.isfinite(c_r) & np.isfinite(c_b) & np.isfinite(c_bsd)  # a contact without a range checks nothing
    range_log = float(getattr(config, "sonar_veto_range_log", 0.0)) if mono_range is not None else 0.0
    cut = np.zeros(c_t.shape, bool)
    if getattr(config, "sonar_veto_whole_window", False) and n:
        # a contact whose window runs past the recording's ends (its scan may be cut) checks
        # nothing — or, with the range check and ``sonar_veto_cut_range_only``, only by its
        # range (a cut scan clips the echo region's bearing extent, not its range), and only
        # to contradict
        cut = ~((c_t - config.sonar_veto_window_s >= times.min()) & (c_t + config.sonar_veto_window_s <= times.max()))
        if not (range_log > 0 and getattr(config, "sonar_veto_cut_range_only", False)):
            usable &= ~cut
    c_t, c_r, c_b, c_bsd, cut = c_t[usable], c_r[usable], c_b[usable], c_bsd[usable], cut[usable]
    reach = None
    if c_t.size == 0 or not valid.any():
        return _after_checks(times, labels, vetoed, checked, config, causal, xy=xy, reach=reach)
    u_c, x_c = contact_columns(c_r, c_b, geometry)
    focal = float(geometry.focal_px)
    tol = np.maximum(config.sonar_veto_lengths * focal * config.sonar_veto_fish_length_m / np.maximum(x_c, 1e-2),
                     2.0 * focal * c_bsd)
    if float(getattr(config, "sonar_veto_reach_speed_mps", 0.0)) > 0 and (~cut).any():
        # reachability (round 17): the whole-window contacts, their tolerance in metres at
        # their camera distance (the check's, tol px × X_c / f)
        w = ~cut
        reach = (c_t[w], u_c[w], x_c[w], tol[w] * x_c[w] / focal, focal, float(geometry.cx))
    # (contact, valid row) pairs within the window: few per contact
    rows = np.flatnonzero(valid)
    t_rows = times[rows]
    order = np.argsort(t_rows, kind="stable")
    rows, t_rows = rows[order], t_rows[order]
    lo = np.searchsorted(t_rows, c_t - config.sonar_veto_window_s, side="left")
    hi = np.searchsorted(t_rows, c_t + config.sonar_veto_window_s, side="right")
    counts = np.maximum(hi - lo, 0)
    if counts.sum() == 0:
        return _after_checks(times, labels, vetoed, checked, config, causal, xy=xy, reach=reach)
    pair_c = np.repeat(np.arange(c_t.size), counts)
    pair_r = rows[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi)])]
    off_px = np.abs(xy[pair_r, 0] - u_c[pair_c])
    pair_l = labels[pair_r]
    # one check per (contact, tracklet): confirmed when the median offset of its rows there
    # is inside the tolerance (a median: one frame of the path's jitter decides nothing)
    key = pair_l * c_t.size + pair_c
    ukey, inv = np.unique(key, return_inverse=True)
    srt_pairs = np.lexsort((off_px, inv))
    grp_start = np.searchsorted(inv[srt_pairs], np.arange(ukey.size), side="left")
    grp_count = np.bincount(inv, minlength=ukey.size)
    med = 0.5 * (off_px[srt_pairs][grp_start + (grp_count - 1) // 2] + off_px[srt_pairs][grp_start + grp_count // 2])
    confirmed = med <= tol[ukey % c_t.size]
    keep_chk = np.ones(ukey.size, bool)
    if range_log > 0:
        # the range check (round 15): the tracklet's monocular range there against the
        # contact's camera distance; a median over enough rows (the monocular range's frame
        # errors last about a second, so a row or two says little)
        mono = np.asarray(mono_range, np.float64).reshape(-1)
        if mono.shape != times.shape:
            raise ValueError(f"sonar_veto: mono_range has {mono.size} values for {times.size} frames")
        with np.errstate(divide="ignore", invalid="ignore"):
            lr = np.log(mono[pair_r] / x_c[pair_c])
        fin = np.isfinite(lr)
        cnt = np.bincount(inv[fin], minlength=ukey.size)
        srt_lr = np.lexsort((np.where(fin, lr, np.inf), inv))
        lr_s = np.where(fin, lr, np.inf)[srt_lr]
        g0 = np.searchsorted(inv[srt_lr], np.arange(ukey.size), side="left")
        c1 = np.maximum(cnt, 1)
        med_lr = 0.5 * (lr_s[g0 + (c1 - 1) // 2] + lr_s[g0 + c1 // 2])
        far = (cnt >= int(config.sonar_veto_range_min_rows)) & (np.abs(med_lr) > range_log)
        confirmed = confirmed & ~far
        cut_chk = cut[ukey % c_t.size]
        keep_chk = ~cut_chk | far  # a cut contact only contradicts, by its range
        confirmed = np.where(cut_chk, False, confirmed)
    ukey, confirmed = ukey[keep_chk], confirmed[keep_chk]
    if ukey.size == 0:
        return _after_checks(times, labels, vetoed, checked, config, causal, xy=xy, reach=reach)
    chk_label, chk_contact = ukey // c_t.size, ukey % c_t.size
    chk_t = c_t[chk_contact]
    # each valid frame: its tracklet's nearest check (causal: the latest at or before it)
    srt = np.lexsort((chk_t, chk_label))
    chk_label, chk_t, confirmed = chk_label[srt], chk_t[srt], confirmed[srt]
    fl, ft = labels[rows], times[rows]
    first = np.searchsorted(chk_label, fl, side="left")
    last = np.searchsorted(chk_label, fl, side="right")  # one past the label's checks
    # position of the frame's time among its label's checks (keys sorted by label, then time)
    all_t, rank = np.unique(np.concatenate([chk_t, ft]), return_inverse=True)
    stride = np.int64(all_t.size + 1)  # exact integer keys: label, then time rank
    chk_key = chk_label.astype(np.int64) * stride + rank[:chk_t.size]
    pos = np.searchsorted(chk_key, fl.astype(np.int64) * stride + rank[chk_t.size:], side="right")
    before = pos - 1
    has_before = (before >= first) & (before < last)
    after = pos
    has_after = (after >= first) & (after < last) & (not causal)
    bi, ai = np.clip(before, 0, max(chk_t.size - 1, 0)), np.clip(after, 0, max(chk_t.size - 1, 0))
    d_before = np.where(has_before, ft - chk_t[bi], np.inf)
    d_after = np.where(has_after, chk_t[ai] - ft, np.inf)
    has = has_before | has_after
    if config.sonar_veto_rule == "nearest":
        use_after = d_after < d_before
        verdict_ok = np.where(use_after, confirmed[ai], confirmed[bi])
    else:  # "unanimous": no check of the tracklet (so far, when causal) confirms it
        conf_cum = np.cumsum(confirmed)  # in (label, time) order
        upto = np.where(causal, np.where(has_before, bi, first - 1), last - 1)
        n_conf = np.where(upto >= first, conf_cum[np.maximum(upto, 0)], 0) \
            - np.where(first > 0, conf_cum[np.maximum(first - 1, 0)], 0)
        verdict_ok = n_conf > 0
    checked[rows] = has
    vetoed[rows] = has & ~verdict_ok
    return _after_checks(times, labels, vetoed, checked, config, causal, xy=xy, reach=reach)


def _after_checks(times, labels, vetoed, checked, config, causal, *, xy=None, reach=None) -> VideoIdentity:
    """The rules on the frames no contact checked (off by default): reachability from the
    contacts outside their windows (``sonar_veto_reach_speed_mps``, round 17; ``reach`` the
    whole-window contacts' times, columns, camera distances, tolerances in m, the focal length
    and cx), rivals of a confirmed tracklet (``sonar_veto_rivals``) and unchecked tracklets
    shorter than ``sonar_veto_unchecked_min_frames`` valid frames (online: so far)."""
    vetoed = np.array(vetoed, bool)
    if reach is not None:
        c_t, u_c, x_c, tol_m, focal, cx = reach
        vetoed |= unreachable_frames(times, xy[:, 0], np.where(checked, -1, labels), c_t, u_c, x_c, tol_m, focal,
                                     config.sonar_veto_reach_speed_mps, int(config.sonar_veto_reach_rows),
                                     causal=causal)
    if getattr(config, "sonar_veto_rivals", False):
        vetoed |= rival_frames(times, labels, checked, vetoed, config.sonar_veto_rival_s, causal=causal)
    n_min = int(getattr(config, "sonar_veto_unchecked_min_frames", 0))
    if n_min > 1:
        vetoed |= short_tracklet_frames(np.where(checked, -1, labels), n_min, causal=causal)
    return VideoIdentity(labels, vetoed, checked)


def rival_frames(times, labels, checked, vetoed, window_s: float, *, causal: bool = False) -> np.ndarray:
    """(F,) the frames of unchecked tracklets that a confirmed tracklet rivals
    (``FusionConfig.sonar_veto_rivals``; round 15): a valid frame (``labels`` ≥ 0) whose
    tracklet no contact checked (``checked`` False) is marked where a frame of another tracklet
    that a contact confirmed (checked, not ``vetoed``) lies within ``window_s`` of it (``causal``:
    at or before it). The sonar saw the fish where that other tracklet is; two objects at once
    cannot both be it."""
    times = np.asarray(times, np.float64)
    labels = np.asarray(labels, np.int64)
    ok = labels >= 0
    conf = ok & np.asarray(checked, bool) & ~np.asarray(vetoed, bool)
    cand = ok & ~np.asarray(checked, bool)
    out = np.zeros(labels.shape, bool)
    if not conf.any() or not cand.any():
        return out
    tc, lc = times[conf], labels[conf]
    ti, li = times[cand], labels[cand]
    t_lo, t_hi = ti - window_s, (ti if causal else ti + window_s)
    # confirmed frames in each candidate's window, all tracklets and its own tracklet's: one
    # search each over the sorted times and over (label, time) keys (each label's times
    # shifted past the previous label's, so one sorted array holds them all)
    t_all = np.sort(tc)
    n_all = np.searchsorted(t_all, t_hi, side="right") - np.searchsorted(t_all, t_lo, side="left")
    shift = (np.max(np.abs(times[ok])) + abs(window_s)) * 4.0 + 1.0
    key = np.sort(lc * shift + tc)
    n_own = (np.searchsorted(key, li * shift + t_hi, side="right")
             - np.searchsorted(key, li * shift + t_lo, side="left"))
    out[cand] = n_all > n_own
    return out


def unreachable_frames(times, u, labels, c_t, c_u, c_x, c_tol_m, focal_px: float, speed_mps: float, rows: int, *,
                       causal: bool = False) -> np.ndarray:
    """(F,) the frames of tracklets no contact could have been (reachability, round 17;
    ``FusionConfig.sonar_veto_reach_speed_mps``).

    For each tracklet (``labels`` ≥ 0; pass −1 for the frames a check already judged) and
    each contact c: the tracklet's ``rows`` frames nearest in time to the contact give
    s_i = c_x · |u_i − c_u| / f − ``speed_mps`` · |t_i − t_c| (the sideways offset from the
    contact at its camera distance, m, less what a fish at that speed covers in between); the
    contact cannot have been that object where median(s_i) > ``c_tol_m``. Offline the verdict
    marks every frame of the tracklet; ``causal``: a frame is marked only by contacts at or
    before it, judged on the tracklet's frames up to it (so the verdict can change over its
    first ``rows`` frames after the contact and holds from then on).

    Args:
        times: (F,) s; u: (F,) image columns px; labels: (F,) tracklet labels (−1: skip).
        c_t, c_u, c_x, c_tol_m: (C,) the contacts' times s, image columns px, camera
            distances m and tolerances m.
        focal_px: the camera's focal length; speed_mps: the sideways speed, m/s (≥ 0);
            rows: frames per (tracklet, contact) pair (≥ 1).
    """
    times = np.asarray(times, np.float64)
    u = np.asarray(u, np.float64)
    labels = np.asarray(labels, np.int64)
    c_t, c_u, c_x, c_tol = (np.asarray(v, np.float64).reshape(-1) for v in (c_t, c_u, c_x, c_tol_m))
    out = np.zeros(labels.shape, bool)
    ok = (labels >= 0) & np.isfinite(u) & np.isfinite(times)
    if not ok.any() or c_t.size == 0:
        return out
    k = int(rows)
    idx = np.flatnonzero(ok)
    idx = idx[np.lexsort((times[idx], labels[idx]))]  # by tracklet, then time
    starts = np.flatnonzero(np.r_[True, labels[idx][1:] != labels[idx][:-1]])
    for a, b in zip(starts, np.r_[starts[1:], idx.size]):
        fr = idx[a:b]
        t = times[fr]
        # Exact pruning: every s_i of a (tracklet, contact) pair is at most
        # c_x · max|u − c_u| / f − speed · (the contact's time distance from the tracklet's
        # span), so a pair whose bound is ≤ its tolerance cannot veto (median ≤ max ≤ bound)
        # and is skipped. Without it a one-hour recording (108,000 frames, 900 contacts) spent
        # 26 CPU-s offline and 150 online on pairs seconds to an hour apart.
        u_fr = u[fr]
        du_max = np.maximum(np.abs(u_fr.max() - c_u), np.abs(u_fr.min() - c_u))
        dt_min = np.maximum(0.0, np.maximum(t[0] - c_t, c_t - t[-1]))
        bound = c_x * du_max / focal_px - speed_mps * dt_min
        for j in np.flatnonzero(bound > c_tol):
            dt = np.abs(t - c_t[j])
            s = c_x[j] * np.abs(u[fr] - c_u[j]) / focal_px - speed_mps * dt
            if not causal:
                near = np.argsort(dt, kind="stable")[:k]
                if np.median(s[near]) > c_tol[j]:
                    out[fr] = True
                continue
            # online: frames at or after the contact, each judged on the frames up to it
            first = int(np.searchsorted(t, c_t[j], side="left"))
            if first >= t.size:
                continue
            before = np.arange(max(first - k, 0), first)  # the k nearest before it (latest)
            verdict = False
            for m in range(first, t.size):
                if m - first < k:
                    cand = np.r_[before, np.arange(first, m + 1)]
                    near = cand[np.argsort(dt[cand], kind="stable")[:k]]
                    verdict = bool(np.median(s[near]) > c_tol[j])
                    out[fr[m]] |= verdict
                else:  # the nearest k no longer change: the last verdict holds
                    out[fr[m:]] |= verdict
                    break
    return out
