"""Calibrate the Gabor video path's fusion preset on many synthetic dives; judge it on others.

``python -m benchmarks.calibrate_fusion [--full] [sizes]`` (issue 12):

1. **Sets.** A calibration set and a disjoint held-out set of synthetic dives
   (``fishtrack.synth.make_dive``): every scenario × seeds × resolutions (``add_design_args``,
   ``design_specs``). The first ``--seeds`` / ``--held-seeds`` seeds draw each dive's length
   from [``--seconds-min``, ``--seconds-max``] by the seed, the sonar sweeping at ``--sweep-s``;
   the further ``--more-seeds`` / ``--held-more-seeds`` seeds draw, per dive (seed × scenario
   × size), the length from [``--more-seconds-min``, ``--more-seconds-max``] with probability
   ``--more-long-share`` (else from the first range) and the simulated Micron's sweep period
   from ``--more-sweep-s MIN,MAX`` (``make_dive(sonar_sweep_s=)``: a slower head, fewer
   contacts). The ``--dense-seeds`` / ``--held-dense-seeds`` seeds after those (round 17)
   are **contact-dense**: each dive draws a contacts target c from ``--dense-contacts``
   (13–15, the top of the issue's 1–15) and a sweep s from ``--dense-sweep-s`` and lasts
   c · s seconds (the head crosses a fish in its sector about once a sweep), at
   ``--dense-sizes`` (default ``--sizes``). Round 12's options name round 12's dives and round
   16's name round 16's (the new options default to none), so older caches stay valid.
   Calibration seeds are 1000 + i, held-out seeds 2000 + i, so the two never share a dive.
   The sonar contacts are those the simulated Micron gives (counted per dive in the output;
   the issue asks 1–15). Round 16's sets: docs/uncertainty.md "Round 16".
2. **Stage 1 once per dive** (``fishtrack.track(..., estimator="none")``: image positions,
   the detection confidence (frames below ``ConfidenceConfig.gabor_threshold`` already
   invalid), tail and body-line sizes, sonar contacts), cached under ``--work`` as one
   ``.npz`` a dive, so a rerun (or a cut-short run started again) only refits. Everything
   after this step works on :class:`CalibrationDive` records (numpy), which the tests also
   build from ``fishtrack_jax.estimation.simulate_dive`` with exact truth.
2b. **The tail length from the span** (``--no-tail-span-fit`` skips it): the Gabor path's
   fitted tail line reads a short tail long (the kernel's length adds a few pixels), so the
   monocular range is biased short on small images. On the calibration set's valid frames on
   the fish (position within half a length of the true body centre) the true tail lengths
   are regressed on the spans (Theil–Sen): l = offset + gain · span,
   ``FusionConfig.tail_length_offset_px`` / ``tail_length_per_span_px``, which the
   monocular range divides; the fits below run with it.
3. **Pooled likelihood fit**, for each noise model: the white-noise measurement parameters
   of the video path (σ_u², σ_v², the monocular variance scale) maximise the innovation
   likelihood summed over every calibration dive (the EKF of ``fishtrack_jax.estimation``,
   gate off, the other values of ``FusionConfig.video_tracking()``; sonar rows keep each
   contact's own sds). The ``confidence`` model fits one more number, the exponent γ of
   σ(c) = σ · c^(−γ) (``FusionConfig.video_confidence_noise_exponent``: a frame the path
   is less sure of gets a wider pixel noise). The ``mixture`` model fits two more, the
   off-fish prior ε (by its logit) and the off-fish component's variance ratio (by the log of
   its excess over 1) of ``FusionConfig.video_outlier_model``: each video row is on the fish
   (the fitted white noise) or, with probability ε, off it (that noise × the ratio), and the
   likelihood is the mixture's. The model with the lower pooled calibration NLL per accepted
   row is kept (same data, nested models: γ = 0 and ε → 0 are the ``white`` one).
4. **Coverage scaling.** The video path's errors are correlated over seconds (a bias of
   the §5.2 position estimate, the tail beat) and include gross failures (seaweed, a second
   fish), so white-noise sds fitted to them are not the sds that cover the truth. One factor
   k multiplies the fitted pixel sds and √(monocular variance scale): the smallest k
   (bisection in log k on [0.1, 20], ``--bisect-steps``) at which the pooled 2σ coverage of
   each ``--targets`` quantity (default range and bearing, which these sds set) on the
   calibration set (RTS-smoothed, with sonar, gate on) is ≥ 95 %. Depth is reported, not
   targeted: a first run that targeted it too ran k to the bound (20, pixel sd 416 px) with
   depth stuck at 94 %, its misses coming from dives where the path is fooled, which no
   white-noise sd covers.
   **Round 18, the per-dive band** (``--per-dive-share S``, off by default): the issue's
   second criterion is each quantity inside 80–100 % on ≥ 90 % of the dives, and a scale for
   the pooled 95 % alone left it short held out (the misses gather on a few two-fish dives).
   With it each per-sensor scale is the smallest at which, as well, the calibration dives
   (with scored frames) whose own 2σ coverage lies in 80–100 % make a share ≥ S — or, with
   ``--per-dive-confidence C``, whose one-sided Wilson lower bound at confidence C is ≥ S
   (``share_lower_bound``: the share of *new* dives in band is then ≥ S with confidence C,
   the calibration dives taken as a random draw of them) — unless that takes the pooled
   coverage above ``--pooled-max`` (0.98, the pooled band's top): then the largest scale
   keeping it there, marked ``capped`` (``coverage_scales``; the json's
   ``inflation.per_dive``). docs/uncertainty.md "Round 18".
5. **Held-out figures** with the resulting preset, and with the shipped one: pooled 2σ
   coverage of range / bearing / depth, its spread over dives (min, 10th percentile, median;
   share of dives inside 80–100 %), RMSE, tracked frames; smoothed and online, with and
   without sonar (without: also the monocular range's relative error, the issue's ≤ 15 %).
6. **Heading anchor** (``--no-heading-anchor`` skips it): the held-out bearing RMSE and the
   fused bearing's mean error per yaw-from-side-on bin (side-on, fully visible frames, signed
   along the swim direction) with the preset as fitted and with
   ``FusionConfig.video_heading_anchor`` on (the camera predicts the image anchor of a yawed
   fish from the state's velocity), and the latter's pooled coverage.

``--cached-only`` uses the dives whose stage 1 is cached under ``--work`` (a sweep cut
short); the json lists the others under ``sizes.skipped_uncached``. The scorer and the pooled
fit pad every stream to a few lengths (``SCORE_PADDING``; outputs bit-identical to the
unpadded filter), so hundreds of dives share a handful of compiled programs. Beside the
refitted preset the json has the shipped preset as it is (``shipped_preset``,
``calibration_shipped_preset``, ``held_out_shipped_preset``: its own step-2b values).

A frame is scored where the fused state is valid (not lost: ``lost_after_s``, two-sided
when smoothed, as ``fishtrack.fusion.fuse``) and the fish is visible; its hit is
|error| ≤ 2 × the reported sd (as ``fishtrack.evaluate``).

Everything goes to ``benchmarks/results/calibrate_fusion.json`` (``--out``); the preset's
values are what ``FusionConfig.video_tracking()`` would hold (copied by hand, only where
better held out, with the set sizes in its docstring). ``--full`` is the issue's size (20
seeds × every scenario × 320×240 and 640×480, 10–60 s); on a shared 2-core machine that is
days of rendering, so the defaults are small and the README says which sizes were run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import time
import warnings
import zlib
from typing import NamedTuple

import numpy as np

from ._common import RESULTS, machine_info

FULL = dict(seeds=20, held_seeds=20, sizes="320x240,640x480", seconds_min=10.0, seconds_max=60.0)
#: The bisection's bracket for the common scale k (the fitted sds × k).
K_BRACKET = (0.1, 20.0)
#: The pooled calibration coverage each target quantity must reach.
TARGET_COVERAGE = 0.95
#: The issue's bands, reported beside each figure.
BANDS = {"pooled_coverage": (0.90, 0.98), "per_dive_coverage": (0.80, 1.00), "share_of_dives": 0.90,
         "range_rmse_m": 0.05, "bearing_rmse_rad": math.radians(1.0), "mono_range_rel_error": 0.15}
QUANTITIES = ("range_m", "bearing_rad", "depth_m")
NOISE_MODELS = ("white", "confidence", "mixture", "markov")
#: The starting persistence ρ of the "markov" fit where the base preset has none (ρ = 0 is the
#: "mixture" model, a logit of −∞).
MARKOV_RHO_INIT = 0.5
#: Yaw-from-side-on bins (deg) of the heading-anchor figures (as position_bias_sources).
YAW_BINS_DEG = (-30.0, -10.0, 0.0, 10.0, 30.0)


class CalibrationDive(NamedTuple):
    """One dive's stage-1 output and truth, all that the calibration needs (numpy, (F,) per
    frame, (C,) per sonar contact)."""

    name: str
    geometry: object             # fishtrack_jax.estimation.SensorGeometry
    time_s: np.ndarray
    xy: np.ndarray               # (F, 2) image position px, NaN where invalid
    valid: np.ndarray
    confidence: np.ndarray       # detection confidence in [0, 1]
    mono_range: np.ndarray       # monocular feature range m (NaN where none)
    mono_var: np.ndarray         # its per-frame (pixel) variance m²
    c_t: np.ndarray
    c_r: np.ndarray
    c_b: np.ndarray
    c_rsd: np.ndarray
    c_bsd: np.ndarray
    truth: dict                  # range_m, bearing_rad, depth_m (F,) and visible (F,) bool


#: The simulated sonar head's seconds per sweep of its 90° sector (the thesis's ~4 s;
#: ``fishtrack.sonar.synth.SWEEP_S``): a dive at this sweep has no suffix in its name, so the
#: caches of earlier rounds stay valid.
DEFAULT_SWEEP_S = 4.0


def _spec(scenario: str, seed: int, size: tuple[int, int], smin: float, smax: float, *,
          long_share: float = 1.0, short: tuple[float, float] | None = None,
          sweep: tuple[float, float] = (DEFAULT_SWEEP_S, DEFAULT_SWEEP_S)) -> dict:
    """One dive of a set. Its length is drawn from [smin, smax] by its seed (round 12's
    design: the same for every scenario and size of that seed). With ``long_share`` < 1 or a
    sweep range (round 16's design) the draws are the dive's own (seeded by seed, scenario
    and size): its length from [smin, smax] with probability ``long_share``, else from
    ``short`` (= [smin, smax] when None), and the sonar's sweep period (s per 90° sector)
    from ``sweep``."""
    if long_share >= 1.0 and sweep[1] <= sweep[0]:
        seconds = float(np.round(np.random.default_rng(seed).uniform(smin, smax), 1))
        sweep_s = float(sweep[0])
    else:
        rng = np.random.default_rng([int(seed), zlib.crc32(scenario.encode()), int(size[0]), int(size[1])])
        long_s, u = rng.uniform(smin, smax), rng.uniform()
        lo, hi = short if short is not None else (smin, smax)
        short_s = rng.uniform(lo, hi)
        seconds = float(np.round(long_s if u < long_share else short_s, 1))
        sweep_s = float(np.round(rng.uniform(*sweep), 1)) if sweep[1] > sweep[0] else float(sweep[0])
    name = f"{scenario}_s{seed}_{size[0]}x{size[1]}_{seconds:g}s"
    if sweep_s != DEFAULT_SWEEP_S:
        name += f"_sw{sweep_s:g}"
    return {"scenario": scenario, "seed": int(seed), "size": list(size), "seconds": seconds,
            "sweep_s": sweep_s, "name": name}


def _pair(text: str, what: str) -> tuple[float, float]:
    """"A,B" or "A" (= "A,A") as two floats, A <= B, both positive."""
    try:
        vals = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{what}: expected 'MIN,MAX' or one number, got {text!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or not all(math.isfinite(v) and v > 0 for v in vals) or vals[0] > vals[1]:
        raise ValueError(f"{what}: expected 'MIN,MAX' with 0 < MIN <= MAX, got {text!r}")
    return vals[0], vals[1]


def add_design_args(ap, *, seeds: int = 1, held_seeds: int = 1, sizes: str = "320x240",
                    seconds: tuple[float, float] = (8.0, 12.0), more_seeds: int = 0,
                    more_seconds: tuple[float, float] = (10.0, 60.0)) -> None:
    """The set design's options (shared by the scripts that read this cache)."""
    from fishtrack.synth import SCENARIOS

    ap.add_argument("--seeds", type=int, default=seeds, help="calibration seeds per scenario and size")
    ap.add_argument("--held-seeds", type=int, default=held_seeds, help="held-out seeds per scenario and size")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated scenarios")
    ap.add_argument("--sizes", default=sizes, help="comma-separated WxH")
    ap.add_argument("--seconds-min", type=float, default=seconds[0])
    ap.add_argument("--seconds-max", type=float, default=seconds[1])
    ap.add_argument("--sweep-s", default=str(DEFAULT_SWEEP_S),
                    help="the first seeds' sonar sweep period, s per 90° sector: 'S' or 'MIN,MAX' (drawn per seed)")
    ap.add_argument("--more-seeds", type=int, default=more_seeds,
                    help="further seeds per scenario and size in each set (after --seeds / --held-seeds), "
                         "their lengths drawn from [--more-seconds-min, --more-seconds-max] (with "
                         "--more-long-share: that share of them, the rest from [--seconds-min, --seconds-max])")
    ap.add_argument("--held-more-seeds", type=int, default=None,
                    help="the held-out set's further seeds (default: --more-seeds)")
    ap.add_argument("--more-seconds-min", type=float, default=more_seconds[0])
    ap.add_argument("--more-seconds-max", type=float, default=more_seconds[1])
    ap.add_argument("--more-long-share", type=float, default=1.0,
                    help="probability (drawn per seed) that a further seed's length comes from the "
                         "--more-seconds range; else from --seconds-min/max (1: all, round 12's design)")
    ap.add_argument("--more-sweep-s", default=str(DEFAULT_SWEEP_S),
                    help="the further seeds' sonar sweep period: 'S' or 'MIN,MAX' (drawn per seed)")
    ap.add_argument("--dense-seeds", type=int, default=0,
                    help="contact-dense seeds per scenario and size in the calibration set (after the further "
                         "seeds; round 17): each dive draws a contacts target from --dense-contacts and a sweep "
                         "from --dense-sweep-s, and lasts target x sweep seconds (the head crosses the fish "
                         "about once a sweep)")
    ap.add_argument("--held-dense-seeds", type=int, default=None,
                    help="the held-out set's contact-dense seeds (default: --dense-seeds)")
    ap.add_argument("--dense-contacts", default="13,15",
                    help="the contact-dense dives' contacts target: 'N' or 'MIN,MAX' (whole numbers, drawn per dive)")
    ap.add_argument("--dense-sweep-s", default="3.6,4",
                    help="the contact-dense dives' sonar sweep period: 'S' or 'MIN,MAX' (drawn per dive)")
    ap.add_argument("--dense-sizes", default=None,
                    help="the contact-dense seeds' sizes, comma-separated WxH (default: --sizes)")


def design_specs(args, set_name: str) -> list[dict]:
    """The dives of one set (``"calibration"``: seeds 1000 + i, ``"held_out"``: 2000 + i) of
    the design ``add_design_args`` parsed: every scenario × size × seed."""
    if set_name not in ("calibration", "held_out"):
        raise ValueError(f"design_specs: set must be 'calibration' or 'held_out', got {set_name!r}")
    sizes = [tuple(int(x) for x in s.split("x")) for s in str(args.sizes).split(",")]
    scenarios = [s.strip() for s in str(args.scenarios).split(",") if s.strip()]
    base, n = (1000, args.seeds) if set_name == "calibration" else (2000, args.held_seeds)
    more = args.more_seeds if set_name == "calibration" or args.held_more_seeds is None else args.held_more_seeds
    for what, v in (("--seeds / --held-seeds", n), ("--more-seeds / --held-more-seeds", more)):
        if int(v) != v or v < 0:
            raise ValueError(f"{what} must be a whole number >= 0, got {v}")
    if not (0.0 <= args.more_long_share <= 1.0):
        raise ValueError(f"--more-long-share must be in [0, 1], got {args.more_long_share}")
    smin, smax = _pair(f"{args.seconds_min},{args.seconds_max}", "--seconds-min/--seconds-max")
    mmin, mmax = _pair(f"{args.more_seconds_min},{args.more_seconds_max}", "--more-seconds-min/--more-seconds-max")
    sweep, more_sweep = _pair(args.sweep_s, "--sweep-s"), _pair(args.more_sweep_s, "--more-sweep-s")
    dense = _dense_seeds(args, set_name)
    dense_sizes = sizes if getattr(args, "dense_sizes", None) in (None, "") else _sizes(args.dense_sizes, "--dense-sizes")
    dense_contacts = _contacts_pair(getattr(args, "dense_contacts", "13,15"), "--dense-contacts")
    dense_sweep = _pair(getattr(args, "dense_sweep_s", "3.6,4"), "--dense-sweep-s")
    return ([_spec(sc, base + i, size, smin, smax, sweep=sweep)
             for sc in scenarios for size in sizes for i in range(n)]
            + [_spec(sc, base + i, size, mmin, mmax, long_share=args.more_long_share, short=(smin, smax),
                     sweep=more_sweep)
               for sc in scenarios for size in sizes for i in range(n, n + more)]
            + [_dense_spec(sc, base + i, size, dense_contacts, dense_sweep)
               for sc in scenarios for size in dense_sizes for i in range(n + more, n + more + dense)])


def _sizes(text: str, what: str) -> list[tuple[int, int]]:
    """"WxH,WxH,..." as (W, H) pairs, each at least 16."""
    out = []
    for part in str(text).split(","):
        try:
            w, h = (int(x) for x in part.strip().lower().split("x"))
        except ValueError:
            raise ValueError(f"{what}: expected 'WxH[,WxH...]', got {text!r}") from None
        if w < 16 or h < 16:
            raise ValueError(f"{what}: expected sizes of at least 16x16, got {text!r}")
        out.append((w, h))
    return out


def _dense_seeds(args, set_name: str) -> int:
    """The contact-dense seeds of one set (``--dense-seeds`` / ``--held-dense-seeds``)."""
    n = getattr(args, "dense_seeds", 0)
    held = getattr(args, "held_dense_seeds", None)
    if set_name == "held_out" and held is not None:
        n, what = held, "--held-dense-seeds"
    else:
        what = "--dense-seeds"
    if int(n) != n or n < 0:
        raise ValueError(f"{what} must be a whole number >= 0, got {n}")
    return int(n)


def _contacts_pair(text: str, what: str) -> tuple[int, int]:
    """"A,B" or "A" (= "A,A") as two whole numbers, 1 <= A <= B."""
    try:
        vals = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{what}: expected 'MIN,MAX' or one whole number, got {text!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if (len(vals) != 2 or not all(math.isfinite(v) and v == int(v) and v >= 1 for v in vals)
            or vals[0] > vals[1]):
        raise ValueError(f"{what}: expected 'MIN,MAX' with whole numbers 1 <= MIN <= MAX, got {text!r}")
    return int(vals[0]), int(vals[1])


def _dense_spec(scenario: str, seed: int, size: tuple[int, int], contacts: tuple[int, int],
                sweep: tuple[float, float]) -> dict:
    """One contact-dense dive (round 17): from its own seed × scenario × size, a contacts
    target c (a whole number in ``contacts``) and a sweep period s (from ``sweep``, 0.1 s);
    the dive lasts c · s seconds (0.1 s). The head crosses a fish in its sector once a sweep,
    so such a dive gets about c contacts (round 16's cache: a dive of t s at sweep s got
    round(t / s) contacts, ±1); the count it got is the json's ``contacts``."""
    rng = np.random.default_rng([int(seed), zlib.crc32(scenario.encode()), int(size[0]), int(size[1]), 17])
    target = int(rng.integers(contacts[0], contacts[1] + 1))
    sweep_s = float(np.round(rng.uniform(*sweep), 1)) if sweep[1] > sweep[0] else float(sweep[0])
    seconds = float(np.round(target * sweep_s, 1))
    name = f"{scenario}_s{seed}_{size[0]}x{size[1]}_{seconds:g}s"
    if sweep_s != DEFAULT_SWEEP_S:
        name += f"_sw{sweep_s:g}"
    return {"scenario": scenario, "seed": int(seed), "size": list(size), "seconds": seconds,
            "sweep_s": sweep_s, "name": name, "contacts_target": target}


def _stage1(spec: dict, work: pathlib.Path) -> dict:
    """Render the dive (once) and run stage 1 (once); the cached arrays."""
    import fishtrack
    from fishtrack.synth import make_dive

    folder = work / spec["name"]
    cache = work / (spec["name"] + ".npz")
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        return {k: z[k] for k in z.files}
    if not (folder / "metadata.json").exists():
        sweep = spec.get("sweep_s", DEFAULT_SWEEP_S)
        make_dive(folder, spec["scenario"], seconds=spec["seconds"], seed=spec["seed"],
                  size=tuple(spec["size"]), sonar_sweep_s=None if sweep == DEFAULT_SWEEP_S else sweep)
    tr = fishtrack.track(folder, method="gabor", estimator="none", show_progress=False)
    c = tr.contacts
    arrays = {k: np.asarray(v) for k, v in tr.columns.items()}
    arrays.update(c_t=np.array([k.time_s for k in c], float), c_r=np.array([k.range_m for k in c], float),
                  c_b=np.array([k.bearing_rad for k in c], float),
                  c_rsd=np.array([k.range_sd_m for k in c], float),
                  c_bsd=np.array([k.bearing_sd_rad for k in c], float))
    tmp = cache.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(cache)  # a run cut short never leaves half a cache file
    return arrays


#: A frame's tail span enters the span fit when the path's position lies within this many
#: fish lengths of the true body centre (on the fish; the sonar veto's half length).
TAIL_SPAN_ON_FISH_LENGTHS = 0.5


def tail_span_pairs(dive, a: dict) -> tuple[np.ndarray, np.ndarray]:
    """(measured span px, true tail length px) of a dive's valid on-fish frames."""
    t = dive.truth[np.asarray(a["frame"], int)]
    length = np.maximum(np.asarray(t["length_px"], float), 1.0)
    off = np.hypot(np.asarray(a["x_px"], float) - np.asarray(t["x_px"], float),
                   np.asarray(a["y_px"], float) - np.asarray(t["y_px"], float)) / length
    span, true = np.asarray(a["tail_span_px"], float), np.asarray(t["tail_length_px"], float)
    ok = (a["valid"].astype(bool) & (off <= TAIL_SPAN_ON_FISH_LENGTHS) & np.isfinite(span) & (span > 0)
          & np.isfinite(true) & (true > 0))
    return span[ok], true[ok]


def theil_sen(y: np.ndarray, x: np.ndarray, alpha: float = 0.95) -> tuple[float, float, float]:
    """(slope, low, high): ``scipy.stats.theilslopes(y, x, alpha)``'s median slope and its
    confidence interval, the same numbers (the same pairwise slopes, each computed as scipy
    does, and the same order statistics), without scipy's n × n difference matrices: the
    slopes are written into one array of the pairs with distinct x (8 bytes a pair) and the
    order statistics taken by an in-place partition. Round 17: 29 000 on-fish frames made
    scipy's matrices ~11 GB, more than the shared machine had free."""
    from scipy.stats import norm

    y = np.asarray(y, float).ravel()
    x = np.asarray(x, float).ravel()
    if x.size != y.size or x.size < 2:
        raise ValueError(f"theil_sen: x and y must be of one length >= 2, got {x.size} and {y.size}")
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], y[order]
    n = xs.size
    first = np.searchsorted(xs, xs, side="right")  # the first index with a larger x
    nt = int(np.sum(n - first))
    if nt == 0:
        raise ValueError("theil_sen: all x are identical")
    slopes = np.empty(nt)
    pos = 0
    for i in range(n):
        j = int(first[i])
        if j < n:
            # scipy: (y_a - y_b) / (x_a - x_b) for x_a > x_b, here a = the later index
            slopes[pos:pos + n - j] = (ys[j:] - ys[i]) / (xs[j:] - xs[i])
            pos += n - j
    z = norm.ppf((1.0 - alpha if alpha > 0.5 else alpha) / 2.0)

    def reps(v):
        _, counts = np.unique(v, return_counts=True)
        return [int(k) for k in counts[counts > 1]]

    sigsq = 1 / 18.0 * (n * (n - 1) * (2 * n + 5) - sum(k * (k - 1) * (2 * k + 5) for k in reps(x))
                        - sum(k * (k - 1) * (2 * k + 5) for k in reps(y)))
    sigma = np.sqrt(sigsq)
    ru = min(int(np.round((nt - z * sigma) / 2.0)), nt - 1)
    rl = max(int(np.round((nt + z * sigma) / 2.0)) - 1, 0)
    mid = [nt // 2] if nt % 2 else [nt // 2 - 1, nt // 2]
    slopes.partition(sorted(set(mid + [rl, ru])))
    med = float(slopes[mid[0]]) if nt % 2 else float(np.mean(slopes[mid]))
    return med, float(slopes[rl]), float(slopes[ru])


def fit_tail_span(span_px: np.ndarray, true_px: np.ndarray) -> dict:
    """Step 2b: the tail's length predicted from the span, l = offset + gain · span
    (``FusionConfig.tail_length_offset_px`` / ``tail_length_per_span_px``), by Theil–Sen
    (the median of pairwise slopes: robust to the lines that caught a fin or weed) of the
    true lengths on the measured spans, the intercept the median residual (scipy's
    median(y) − slope·median(x) moves with one-sided outliers)."""
    span_px, true_px = np.asarray(span_px, float), np.asarray(true_px, float)
    if span_px.size < 10:
        raise ValueError(f"fit_tail_span: needs at least 10 on-fish frames, got {span_px.size}")
    gain, lo, hi = theil_sen(true_px, span_px)  # scipy.stats.theilslopes' numbers, in less memory
    offset = float(np.median(true_px - gain * span_px))
    pred = offset + gain * span_px
    # the predicted length's relative sd (FusionConfig.tail_length_rel_sd; round 13): the
    # robust spread (1.4826 × MAD) of log(true / predicted), which is about the same on short
    # and long tails, so a relative sd, not a pixel one
    ok = (pred > 0) & (true_px > 0)
    lr = np.log(true_px[ok] / pred[ok])
    rel_sd = float(1.4826 * np.median(np.abs(lr - np.median(lr))))
    return {"tail_length_offset_px": offset, "tail_length_per_span_px": float(gain), "gain_95": [float(lo), float(hi)],
            "tail_length_rel_sd": rel_sd,
            "frames": int(span_px.size),
            "median_abs_rel_error_before": float(np.median(np.abs(span_px / true_px - 1.0))),
            "median_abs_rel_error_after": float(np.median(np.abs(pred / true_px - 1.0))),
            "median_rel_bias_before": float(np.median(span_px / true_px - 1.0)),
            "median_rel_bias_after": float(np.median(pred / true_px - 1.0))}


def extent_pairs(dive, a: dict) -> tuple[np.ndarray, np.ndarray]:
    """(measured extent px, true projected fish length px) of a dive's valid on-fish frames
    with a tail span (``fishtrack.monocular.extent_px_from_lines``; round 14)."""
    from fishtrack.monocular import column_extent_px

    t = dive.truth[np.asarray(a["frame"], int)]
    length = np.maximum(np.asarray(t["length_px"], float), 1.0)
    off = np.hypot(np.asarray(a["x_px"], float) - np.asarray(t["x_px"], float),
                   np.asarray(a["y_px"], float) - np.asarray(t["y_px"], float)) / length
    ext = column_extent_px(a)
    if ext is None:
        return np.zeros(0), np.zeros(0)
    span = np.asarray(a["tail_span_px"], float)
    ok = (a["valid"].astype(bool) & (off <= TAIL_SPAN_ON_FISH_LENGTHS) & np.isfinite(ext) & (ext > 0)
          & np.isfinite(span) & (span > 0))
    return ext[ok], length[ok]


def fit_extent(extent_px: np.ndarray, true_length_px: np.ndarray) -> dict:
    """Step 2b (round 14): the extent's share of the fish's length,
    ``FusionConfig.extent_length_fraction`` = median(extent / true length), and its relative
    sd ``extent_rel_sd`` = 1.4826 × MAD of log(extent / (fraction · true length))."""
    extent_px, true_length_px = np.asarray(extent_px, float), np.asarray(true_length_px, float)
    if extent_px.size < 10:
        raise ValueError(f"fit_extent: needs at least 10 on-fish frames, got {extent_px.size}")
    lr = np.log(extent_px / true_length_px)
    med = float(np.median(lr))
    return {"extent_length_fraction": float(np.exp(med)),
            "extent_rel_sd": float(1.4826 * np.median(np.abs(lr - med))), "frames": int(extent_px.size)}


def extent_disagreement_pairs(dive, a: dict, config) -> tuple[np.ndarray, np.ndarray]:
    """(log error of the ``"tail+extent"`` range against the true camera distance, the two
    cues' log ratio log(D_E / D_T)) on a dive's valid on-fish frames with both cues."""
    from fishtrack.monocular import column_extent_px, monocular_ranges

    t = dive.truth[np.asarray(a["frame"], int)]
    length = np.maximum(np.asarray(t["length_px"], float), 1.0)
    off = np.hypot(np.asarray(a["x_px"], float) - np.asarray(t["x_px"], float),
                   np.asarray(a["y_px"], float) - np.asarray(t["y_px"], float)) / length
    valid = a["valid"].astype(bool)
    ext = column_extent_px(a)
    cfg = dataclasses.replace(config, mono_length_cue="tail+extent")
    d = monocular_ranges(dive, a["tail_span_px"], a["body_width_px"], valid, cfg, extent_px=ext, padding=None)[0]
    d_t = monocular_ranges(dive, a["tail_span_px"], a["body_width_px"], valid,
                           dataclasses.replace(config, mono_length_cue="tail"), padding=None)[0]
    d_e = dive.metadata.camera.focal_px * config.extent_length_fraction * dive.metadata.fish.length_m / ext
    z = np.asarray(t["x_cam_m"], float)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = valid & (off <= TAIL_SPAN_ON_FISH_LENGTHS) & np.isfinite(d) & np.isfinite(d_e) & (z > 0)
        return np.log(d[ok] / z[ok]), np.log(d_e[ok] / d_t[ok])


def fit_extent_disagreement(log_error: np.ndarray, log_ratio: np.ndarray) -> dict:
    """Step 2b (round 14, ``--extent-disagreement-fit``): the gain c of
    ``FusionConfig.extent_disagreement_gain`` by maximum likelihood of the combined range's
    log errors e_i ~ N(0, s0² + c · r_i²), r_i the cues' log ratio (s0 fitted with it, not
    used: the pooled fit scales the variance)."""
    from scipy.optimize import minimize

    e, r2 = np.asarray(log_error, float), np.asarray(log_ratio, float) ** 2
    if e.size < 10:
        raise ValueError(f"fit_extent_disagreement: needs at least 10 on-fish frames, got {e.size}")

    def nll(th):
        v = np.exp(2.0 * th[0]) + np.exp(th[1]) * r2
        return float(np.mean(0.5 * np.log(v) + 0.5 * e ** 2 / v))

    res = minimize(nll, x0=np.array([np.log(max(np.std(e), 1e-3)), np.log(0.1)]), method="Nelder-Mead",
                   options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 2000})
    return {"extent_disagreement_gain": float(np.exp(res.x[1])), "s0": float(np.exp(res.x[0])),
            "nll": float(res.fun), "nll_c0": float(nll(np.array([np.log(np.sqrt(np.mean(e ** 2))), -50.0]))),
            "frames": int(e.size)}


def from_stage1(name: str, dive, a: dict, config) -> CalibrationDive:
    """A rendered dive's record: its stage-1 arrays (``_stage1``) and its truth."""
    from fishtrack.fusion import dive_geometry
    from fishtrack.monocular import column_extent_px, monocular_ranges

    valid = a["valid"].astype(bool)
    ext = column_extent_px(a) if getattr(config, "mono_length_cue", "tail") == "tail+extent" else None
    mono = monocular_ranges(dive, a["tail_span_px"], a["body_width_px"], valid, config, extent_px=ext)
    xy = np.where(valid[:, None], np.stack([a["x_px"], a["y_px"]], axis=1).astype(float), np.nan)
    conf = np.asarray(a["confidence"], float) if "confidence" in a else valid.astype(float)
    t = dive.truth[np.asarray(a["frame"], int)]
    truth = {q: np.asarray(t[q], float) for q in QUANTITIES}
    truth["visible"] = t["visible"].astype(bool)
    truth["side_on"] = t["side_on"].astype(bool) & t["fully_visible"].astype(bool)
    truth["heading_rad"] = np.asarray(t["heading_rad"], float)
    return CalibrationDive(name, dive_geometry(dive), np.asarray(a["time_s"], float), xy, valid, conf,
                           np.asarray(mono[0], float), np.asarray(mono[2], float),
                           *(np.asarray(a[k], float) for k in ("c_t", "c_r", "c_b", "c_rsd", "c_bsd")),
                           truth)


def from_simulated(name: str, d, *, xy=None, confidence=None) -> CalibrationDive:
    """A record from ``fishtrack_jax.estimation.simulate_dive`` (exact truth, no video);
    ``xy`` / ``confidence`` replace its image positions / give it a confidence (default 1)."""
    from fishtrack_jax import estimation as est

    geom = est.make_geometry(d.focal_px, d.cx, d.cy,
                             camera_mounting=est.mounting(d.camera_T, (0.0, 0.0, 0.0)),
                             sonar_mounting=est.mounting(d.sonar_T, (0.0, 0.0, 0.0)))
    n = len(d.video_times)
    valid = np.asarray(d.video_valid, bool)
    xy = np.asarray(d.video_xy if xy is None else xy, float)
    conf = np.ones(n) if confidence is None else np.asarray(confidence, float)
    c = len(d.sonar_times)
    truth = {"range_m": np.asarray(d.truth_range, float), "bearing_rad": np.asarray(d.truth_bearing, float),
             "depth_m": np.asarray(d.truth_depth, float), "visible": np.ones(n, bool)}
    return CalibrationDive(name, geom, np.asarray(d.video_times, float), np.where(valid[:, None], xy, np.nan),
                           valid, conf, np.asarray(d.mono_range, float), np.asarray(d.mono_range_var_pixel, float),
                           np.asarray(d.sonar_times, float), np.asarray(d.sonar_range, float),
                           np.asarray(d.sonar_bearing, float), np.full(c, float(d.sonar_range_sd)),
                           np.full(c, float(d.sonar_bearing_sd)), truth)


def vetoed_frames(d: CalibrationDive, config, *, sonar: bool = True, smooth: bool = True) -> np.ndarray:
    """(F,) the frames the sonar's veto rejects (``FusionConfig.video_sonar_veto``; none
    without it or without sonar) and those of too short tracklets
    (``FusionConfig.tracklet_min_frames``), as ``fishtrack.fusion.fuse`` does."""
    from fishtrack_jax.estimation.identity import short_tracklet_frames, sonar_veto, video_tracklets

    width = round(2.0 * float(d.geometry.cx) + 1.0)  # pixel centres at integers: cx = (W − 1) / 2
    out = np.zeros(len(d.time_s), bool)
    valid = d.valid
    if getattr(config, "tracklet_min_frames", 0) > 1:
        out = short_tracklet_frames(video_tracklets(d.time_s, d.xy, d.valid, width, config),
                                    config.tracklet_min_frames, causal=not smooth)
        valid = valid & ~out
    if not (config.video_sonar_veto and sonar and d.c_t.size):
        return out
    return out | sonar_veto(d.time_s, np.where(valid[:, None], d.xy, np.nan), valid, d.c_t, d.c_r, d.c_b, d.c_bsd,
                            d.geometry, width, config, causal=not smooth, mono_range=d.mono_range).vetoed


def _stream(d: CalibrationDive, config, *, sonar: bool = True, smooth: bool = True):
    from fishtrack.confidence import confidence_pixel_sd
    from fishtrack_jax import estimation as est

    keep = slice(None) if sonar else slice(0, 0)
    valid = d.valid & ~vetoed_frames(d, config, sonar=sonar, smooth=smooth)
    with warnings.catch_warnings():
        # a 10 s dive's one contact may fall outside its valid video frames: not a clock error
        warnings.filterwarnings("ignore", message="build_stream: the sonar times", category=UserWarning)
        return est.build_stream(d.time_s, np.where(valid[:, None], d.xy, np.nan), valid,
                                d.c_t[keep], d.c_r[keep], d.c_b[keep],
                                d.c_rsd[keep], d.c_bsd[keep], mono_range=d.mono_range, mono_range_var=d.mono_var,
                                pixel_sd=confidence_pixel_sd(config, d.confidence), config=config,
                                video_confidence=d.confidence)


def _padding():
    from fishtrack.core.config.batch import StreamPaddingConfig

    # rows and frames padded to a few lengths (384 holds a 10 s dive at 30 Hz with its
    # contacts; then ×√2 a step): one compiled filter for many dives, the outputs those of the
    # unpadded stream (``fishtrack_jax.estimation.pad_stream``)
    return StreamPaddingConfig(min_rows=384, steps_per_octave=2)


SCORE_PADDING = _padding()


def _run(d: CalibrationDive, config, *, sonar: bool = True, smooth: bool = True):
    """(per-frame estimates, confirmation age (F,)) of the fused track, its stream padded
    (``SCORE_PADDING``) and the padding cut off again."""
    from fishtrack_jax import estimation as est

    n = len(d.time_s)
    s = _stream(d, config, sonar=sonar, smooth=smooth)
    n_rows = int(s.times.shape[0])
    nf = SCORE_PADDING.bucket(n)
    s = est.pad_stream(s, SCORE_PADDING.bucket(n_rows))
    frames, filtered, _ = est.run_ekf(s, d.geometry, config, n_frames=nf, smooth=smooth, n_rows=n_rows)
    age = np.asarray(est.confirmation_age(s, filtered, n_frames=nf, two_sided=smooth))[:n]
    return type(frames)(*(np.asarray(v)[:n] for v in frames)), age


def score(d: CalibrationDive, config, *, sonar: bool = True, smooth: bool = True) -> dict:
    """The fused track's per-frame 2σ hits and errors against the truth, and its figures."""
    n = len(d.time_s)
    frames, age = _run(d, config, sonar=sonar, smooth=smooth)
    state_valid = np.asarray(frames.valid, bool) & (age <= config.lost_after_s)
    sv = state_valid & d.truth["visible"]
    sd = {"range_m": frames.range_sd_m, "bearing_rad": frames.bearing_sd_rad, "depth_m": frames.depth_sd_m}
    hits, ev = {}, {"name": d.name, "tracked_frames": int(state_valid.sum()), "frames": n}
    for q in QUANTITIES:
        e = np.asarray(getattr(frames, q), float) - d.truth[q]
        ok = sv & np.isfinite(e)
        h = np.abs(e[ok]) <= 2 * np.asarray(sd[q], float)[ok]
        hits[q] = (h, e[ok])
        ev[f"{q}_within_2sd"] = float(h.mean()) if h.size else float("nan")
        ev[f"{q}_rmse"] = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")
        ev[f"{q}_scored"] = int(ok.sum())
    ok = sv & np.isfinite(np.asarray(frames.range_m, float))
    rel = np.abs(np.asarray(frames.range_m, float)[ok] / d.truth["range_m"][ok] - 1.0)
    hits["range_rel"] = (np.zeros(rel.size, bool), rel)
    ev["contacts"] = int(d.c_t.size)
    return {"eval": ev, "hits": hits}


def pooled(scores: list[dict]) -> dict:
    """Pooled-over-frames coverage and RMSE per quantity, with the spread over dives."""
    out = {}
    for name in QUANTITIES:
        h = np.concatenate([s["hits"][name][0] for s in scores]) if scores else np.zeros(0, bool)
        e = np.concatenate([s["hits"][name][1] for s in scores]) if scores else np.zeros(0)
        per = np.array([s["eval"].get(f"{name}_within_2sd", np.nan) for s in scores], float)
        per = per[np.isfinite(per)]
        rm = np.array([s["eval"].get(f"{name}_rmse", np.nan) for s in scores], float)
        rm = rm[np.isfinite(rm)]
        out[name] = {"frames": int(h.size), "coverage_2sd": float(h.mean()) if h.size else float("nan"),
                     "rmse": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
                     "per_dive_coverage": {"min": float(per.min()) if per.size else None,
                                           "p10": float(np.percentile(per, 10)) if per.size else None,
                                           "median": float(np.median(per)) if per.size else None,
                                           "share_in_80_100": float(np.mean(per >= 0.8)) if per.size else None},
                     "per_dive_rmse": {"p10": float(np.percentile(rm, 10)) if rm.size else None,
                                       "median": float(np.median(rm)) if rm.size else None,
                                       "p90": float(np.percentile(rm, 90)) if rm.size else None,
                                       "max": float(rm.max()) if rm.size else None}}
    rel = np.concatenate([s["hits"]["range_rel"][1] for s in scores]) if scores else np.zeros(0)
    out["range_rel_error"] = {"median": float(np.median(rel)) if rel.size else float("nan"),
                              "rms": float(np.sqrt(np.mean(rel ** 2))) if rel.size else float("nan")}
    out["tracked_share"] = float(sum(s["eval"]["tracked_frames"] for s in scores)
                                 / max(sum(s["eval"]["frames"] for s in scores), 1))
    out["per_dive"] = [s["eval"] for s in scores]
    return out


def pooled_fit(dives: list[CalibrationDive], base, *, noise_model: str = "white",
               max_steps: int = 60) -> tuple[dict, object]:
    """Fit σ_u², σ_v², mono_var_scale (and γ with ``noise_model="confidence"``) on the
    summed innovation likelihood of all dives. Returns (report, fitted ``FusionConfig``)."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx
    from fishtrack_jax import estimation as est
    from fishtrack_jax.estimation.fitting import config_with_params

    if noise_model not in NOISE_MODELS:
        raise ValueError(f"pooled_fit: noise_model must be one of {NOISE_MODELS}, got {noise_model!r}")
    # the streams at unit pixel sd: the fitted variance (× c^(-2γ)) goes on the camera rows
    unit = dataclasses.replace(base, pixel_sd_u_px=1.0, pixel_sd_v_px=1.0, video_confidence_noise_exponent=0.0)
    streams = [_stream(d, unit) for d in dives]
    base_p = est.params_from_config(base)
    # the monocular log-range bias's variance and time constant where the base models it
    # (FusionConfig.mono_bias; round 13): fitted with the white parts
    names = ("pixel_var_u", "pixel_var_v", "mono_var_scale") + (("mono_bias_var", "mono_bias_tau")
                                                                   if base.mono_bias else ())
    nb = len(names)
    idx = [est.PARAM_NAMES.index(n) for n in names]
    mixture = noise_model in ("mixture", "markov")
    markov = noise_model == "markov"
    # the off-fish component as clutter (no update) with the Markov chain, as the preset runs it
    clutter = markov or bool(base.video_outlier_clutter)
    i_eps, i_ratio = est.PARAM_NAMES.index("video_outlier_prob"), est.PARAM_NAMES.index("video_outlier_var_ratio")
    i_rho = est.PARAM_NAMES.index("video_outlier_persistence")
    if not markov:
        base_p = base_p._replace(video_outlier_persistence=jnp.zeros_like(base_p.video_outlier_persistence))

    def total(theta):
        vals = list(base_p)
        for i, v in zip(idx, jnp.exp(theta[:nb])):
            vals[i] = v
        if mixture:
            # ε by its logit, the variance ratio by its log above 1 (the off-fish part is wider)
            vals[i_eps] = jax.nn.sigmoid(theta[nb])
            vals[i_ratio] = 1.0 + jnp.exp(theta[nb + 1])
        if markov:
            vals[i_rho] = jax.nn.sigmoid(theta[nb + 2])  # ρ by its logit
        params = est.FusionParams(*vals)
        gamma = theta[nb] if noise_model == "confidence" else 0.0
        # the dives in one vmapped filter per length bucket (a few compiled programs whatever
        # the set's size; a 10 s dive is not padded to the longest dive's rows)
        ll_sum, acc_sum = 0.0, 0.0
        for stacked, geoms, x0s, P0s in groups:
            ll, acc = jax.vmap(lambda s, g, x0, P0: _dive_loglik(s, g, x0, P0, params, gamma),
                               in_axes=(0, 0, 0, 0))(stacked, geoms, x0s, P0s)
            ll_sum, acc_sum = ll_sum + jnp.sum(ll), acc_sum + jnp.sum(acc)
        return -ll_sum / acc_sum

    def _dive_loglik(s, g, x0, P0, params, gamma):
        cam = s.kind != est.KIND_SONAR
        conf = jnp.maximum(s.confidence, 1e-3)
        mult = jnp.where(cam, jnp.exp(-2.0 * gamma * jnp.log(conf)), 1.0)
        r = s.R
        r = r.at[:, 0, 0].set(jnp.where(cam, params.pixel_var_u * mult, r[:, 0, 0]))
        r = r.at[:, 1, 1].set(jnp.where(cam, params.pixel_var_v * mult, r[:, 1, 1]))
        out = est.ekf_filter(s._replace(R=r), g, params, x0, P0, use_gate=False,
                             model=base.motion_model, velocity_tau_s=base.velocity_tau_s,
                             min_confidence=base.min_video_confidence, video_outliers=mixture,
                             pixel_bias=base.pixel_bias, mono_bias=base.mono_bias,
                             heading_anchor=est.robust_video_options(base)["heading_anchor"],
                             video_outlier_clutter=clutter)
        return jnp.sum(out.loglik), jnp.sum(out.accepted)

    def stack(*a):
        return jnp.stack([jnp.asarray(v) for v in a])

    buckets: dict[int, list[int]] = {}
    for i, s in enumerate(streams):
        buckets.setdefault(SCORE_PADDING.bucket(int(s.times.shape[0])), []).append(i)
    groups = []
    for n_rows, members in sorted(buckets.items()):
        padded = [est.pad_stream(streams[i], n_rows)._replace(time_origin_s=0.0) for i in members]
        inits = [est.initial_state(dives[i].geometry, base) for i in members]
        groups.append((jax.tree.map(stack, *padded), jax.tree.map(stack, *[dives[i].geometry for i in members]),
                       stack(*[v[0] for v in inits]), stack(*[v[1] for v in inits])))

    f = jax.jit(total)
    extra = ([base.video_confidence_noise_exponent] if noise_model == "confidence" else
             [math.log(base.video_outlier_prob / (1 - base.video_outlier_prob)),
              math.log(base.video_outlier_sd_ratio ** 2 - 1.0)] if mixture else [])
    if markov:
        rho0 = base.video_outlier_persistence if base.video_outlier_persistence > 0 else MARKOV_RHO_INIT
        extra.append(math.log(rho0 / (1.0 - rho0)))
    y0 = jnp.concatenate([jnp.log(jnp.asarray([base_p[i] for i in idx])), jnp.asarray(extra, jnp.float32)])
    sol = optx.minimise(lambda y, _: f(y), optx.BFGS(rtol=1e-4, atol=1e-4), y0, max_steps=max_steps,
                        throw=False)
    theta = np.asarray(sol.value, float)
    vals = np.exp(theta[:nb])
    fitted = {n: float(v) for n, v in zip(names, vals)}
    gamma = float(theta[nb]) if noise_model == "confidence" else 0.0
    if noise_model == "confidence":
        fitted["video_confidence_noise_exponent"] = gamma
    p = list(base_p)
    for i, v in zip(idx, vals):
        p[i] = v
    if mixture:
        p[i_eps] = 1.0 / (1.0 + math.exp(-float(theta[nb])))
        p[i_ratio] = 1.0 + math.exp(float(theta[nb + 1]))
        fitted.update(video_outlier_prob=p[i_eps], video_outlier_sd_ratio=math.sqrt(p[i_ratio]))
    if markov:
        p[i_rho] = 1.0 / (1.0 + math.exp(-float(theta[nb + 2])))
        fitted["video_outlier_persistence"] = p[i_rho]
    cfg = config_with_params(dataclasses.replace(base, video_outlier_model=mixture, video_outlier_clutter=clutter),
                             est.FusionParams(*[float(v) for v in p]))
    # γ < 0 (surer frames noisier) is not a model the preset takes: it is the white one then
    cfg = dataclasses.replace(cfg, video_confidence_noise_exponent=max(gamma, 0.0))
    return {"noise_model": noise_model, "values": fitted, "nll": float(f(sol.value)), "nll_init": float(f(y0)),
            "steps": int(sol.stats["num_steps"])}, cfg


def fitted_config(base, noise_model: str, values: dict):
    """The fitted ``FusionConfig`` of a ``pooled_fit`` report's ``values`` for ``noise_model``,
    built as ``pooled_fit`` builds it (the base's other parameters through the same
    ``FusionParams`` round trip). Round 18's ``--pooled-fits-from`` takes a finished fit this
    way instead of repeating its BFGS (the fit is deterministic for a given base and set)."""
    from fishtrack_jax import estimation as est
    from fishtrack_jax.estimation.fitting import config_with_params

    if noise_model not in NOISE_MODELS:
        raise ValueError(f"fitted_config: noise_model must be one of {NOISE_MODELS}, got {noise_model!r}")
    mixture, markov = noise_model in ("mixture", "markov"), noise_model == "markov"
    clutter = markov or bool(base.video_outlier_clutter)
    need = ["pixel_var_u", "pixel_var_v", "mono_var_scale"] + (["video_outlier_prob", "video_outlier_sd_ratio"]
                                                                if mixture else [])
    missing = [n for n in need + (["video_outlier_persistence"] if markov else []) if n not in values]
    if missing:
        raise ValueError(f"fitted_config: the {noise_model} fit's values lack {missing}")
    p = list(est.params_from_config(base))
    if not markov:
        p[est.PARAM_NAMES.index("video_outlier_persistence")] = 0.0
    for n in ("pixel_var_u", "pixel_var_v", "mono_var_scale", "mono_bias_var", "mono_bias_tau"):
        if n in values:
            p[est.PARAM_NAMES.index(n)] = float(values[n])
    if mixture:
        p[est.PARAM_NAMES.index("video_outlier_prob")] = float(values["video_outlier_prob"])
        p[est.PARAM_NAMES.index("video_outlier_var_ratio")] = float(values["video_outlier_sd_ratio"]) ** 2
    if markov:
        p[est.PARAM_NAMES.index("video_outlier_persistence")] = float(values["video_outlier_persistence"])
    cfg = config_with_params(dataclasses.replace(base, video_outlier_model=mixture, video_outlier_clutter=clutter),
                             est.FusionParams(*[float(v) for v in p]))
    gamma = float(values.get("video_confidence_noise_exponent", 0.0))
    return dataclasses.replace(cfg, video_confidence_noise_exponent=max(gamma, 0.0))


#: The fitted noise whose scale sets each target quantity's coverage (issue 12, "structure
#: before scale"): the column sd the bearing, the row sd the depth, the monocular variance the
#: range (with the sonar's contacts between).
SCALE_OF = {"bearing_rad": "pixel_u", "range_m": "mono", "depth_m": "pixel_v"}


def inflated(cfg, k):
    """The config with its pixel sds × k and monocular variance scale × k²; ``k`` one common
    factor or a dict of per-sensor factors ``{"pixel_u", "pixel_v", "mono"}``."""
    ku, kv, km = (k["pixel_u"], k["pixel_v"], k["mono"]) if isinstance(k, dict) else (k, k, k)
    # with the monocular log-range bias (FusionConfig.mono_bias) its sd takes the range's scale
    # too: the white and the correlated part of the same error, widened together
    return dataclasses.replace(cfg, pixel_sd_u_px=cfg.pixel_sd_u_px * ku, pixel_sd_v_px=cfg.pixel_sd_v_px * kv,
                               mono_range_var_scale=cfg.mono_range_var_scale * km * km,
                               mono_bias_sd=cfg.mono_bias_sd * (km if cfg.mono_bias else 1.0))


def _smallest_reaching(cov, bracket, steps: int, target: float) -> tuple[float, list]:
    # bisection in log k for the smallest k with cov(k) >= target (cov rising with k)
    lo, hi = bracket
    tried = [(lo, cov(lo))]
    if tried[0][1] >= target:
        return lo, tried
    for _ in range(int(steps)):
        mid = math.sqrt(lo * hi)
        c = cov(mid)
        tried.append((mid, c))
        print(f"  k={mid:.3f}: calibration coverage {c:.3f}", flush=True)
        if c >= target:
            hi = mid
        else:
            lo = mid
    return hi, tried


def coverage_scale(dives: list[CalibrationDive], fitted, targets: list[str], *,
                   bracket=K_BRACKET, steps: int = 8, target: float = TARGET_COVERAGE) -> tuple[float, list]:
    """One common k: the smallest in ``bracket`` (bisection in log k) at which the pooled
    smoothed with-sonar 2σ coverage of every target quantity on ``dives`` is ≥ ``target``.
    Returns (k, [(k tried, min coverage)])."""

    def min_cov(k):
        p = pooled([score(d, inflated(fitted, k)) for d in dives])
        return min(p[n]["coverage_2sd"] for n in targets)

    return _smallest_reaching(min_cov, bracket, steps, target)


#: Round 18: a dive's 2σ coverage of a quantity is "in band" inside this range (the issue's
#: second criterion: inside 80–100 % on ≥ 90 % of the dives).
PER_DIVE_BAND = (0.80, 1.00)
#: Round 18: the pooled calibration coverage a scale chosen for the per-dive band may not exceed
#: (the top of the issue's pooled band, 90–98 %).
POOLED_MAX = 0.98


def share_lower_bound(inside: int, n: int, confidence: float = 0.0) -> float:
    """The share ``inside / n`` of dives in band, or with ``confidence`` in (0, 1) its one-sided
    Wilson score lower bound at that confidence (round 18: the share of *new* dives in band is
    then at least the bound with that confidence, if the calibration dives are a random draw of
    them). NaN without dives."""
    n, inside = int(n), int(inside)
    if n <= 0:
        return float("nan")
    if not 0 <= inside <= n:
        raise ValueError(f"share_lower_bound: inside must be in [0, n], got {inside} of {n}")
    p = inside / n
    if not confidence:
        return p
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"share_lower_bound: confidence must be in (0, 1) or 0, got {confidence}")
    from statistics import NormalDist

    z = NormalDist().inv_cdf(confidence)
    z2 = z * z
    return (p + z2 / (2 * n) - z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))) / (1 + z2 / n)


def scale_criterion(p: dict, q: str, *, target: float = TARGET_COVERAGE, per_dive_share: float | None = None,
                    per_dive_confidence: float = 0.0, band=PER_DIVE_BAND) -> dict:
    """One quantity's coverage criterion on a ``pooled`` result: its pooled 2σ coverage, the
    dives (with scored frames) whose own coverage lies in ``band``, their share and its lower
    bound (``share_lower_bound``), and ``met``: pooled ≥ ``target`` and, with
    ``per_dive_share``, the bound ≥ it (round 18)."""
    per = np.array([e.get(f"{q}_within_2sd", np.nan) for e in p["per_dive"]], float)
    per = per[np.isfinite(per)]
    inside = int(np.sum((per >= band[0]) & (per <= band[1])))
    bound = share_lower_bound(inside, per.size, per_dive_confidence)
    cov = float(p[q]["coverage_2sd"])
    met = cov >= target and (per_dive_share is None or (per.size > 0 and bound >= per_dive_share))
    return {"coverage": cov, "dives": int(per.size), "inside": inside,
            "share": inside / per.size if per.size else float("nan"), "share_bound": bound, "met": bool(met)}


def _smallest_meeting(check, bracket, steps: int) -> tuple[float, list]:
    # bisection in log k for the smallest k with check(k)["met"] (met rising with k); the top
    # of the bracket is taken, unevaluated, where nothing below it meets (as _smallest_reaching)
    lo, hi = bracket
    first = check(lo)
    tried = [{"k": lo, **first}]
    if first["met"]:
        return lo, tried
    for _ in range(int(steps)):
        mid = math.sqrt(lo * hi)
        c = check(mid)
        tried.append({"k": mid, **c})
        print(f"  k={mid:.3f}: calibration coverage {c['coverage']:.3f}, dives in band {c['inside']}/{c['dives']}"
              f" (bound {c['share_bound']:.3f}){' met' if c['met'] else ''}", flush=True)
        if c["met"]:
            hi = mid
        else:
            lo = mid
    return hi, tried


def _largest_within(check, bracket, steps: int, cap: float) -> tuple[float, list]:
    # bisection in log k for the largest k in bracket with check(k)["coverage"] <= cap (the
    # bottom of the bracket within it, the top above it)
    lo, hi = bracket
    tried = []
    for _ in range(int(steps)):
        mid = math.sqrt(lo * hi)
        c = check(mid)
        tried.append({"k": mid, **c})
        print(f"  k={mid:.3f}: calibration coverage {c['coverage']:.3f} (cap {cap:.3f})", flush=True)
        if c["coverage"] <= cap:
            lo = mid
        else:
            hi = mid
    return lo, tried


def coverage_scales(dives: list[CalibrationDive], fitted, targets: list[str], *,
                    bracket=K_BRACKET, steps: int = 8, target: float = TARGET_COVERAGE,
                    passes: int = 1, per_dive_share: float | None = None, per_dive_confidence: float = 0.0,
                    pooled_max: float = POOLED_MAX, band=PER_DIVE_BAND, score_fn=None):
    """Per-sensor scales: for each target quantity in ``SCALE_OF`` order (bearing, range,
    depth), the smallest factor in ``bracket`` on the noise that sets it (``SCALE_OF``) at
    which its pooled smoothed with-sonar 2σ coverage on ``dives`` is ≥ ``target``, the
    factors found before held. A scale whose quantity is not a target stays 1. With
    ``passes`` > 1, each later pass raises (bisection between its value and the bracket's
    top) every scale whose quantity the scales set after it have brought back under
    ``target``, until none is or the passes run out.

    Round 18, with ``per_dive_share``: the smallest factor at which, as well, the dives whose
    own coverage lies in ``band`` (80–100 %) make a share whose lower bound
    (``share_lower_bound`` at ``per_dive_confidence``; 0: the share itself) is ≥
    ``per_dive_share`` — the issue's second criterion — unless that factor takes the pooled
    coverage above ``pooled_max``: then the largest factor keeping it within (bisection between
    the pooled-only factor and that one), the scale marked ``capped``. ``score_fn(dive,
    config)`` replaces ``score`` (tests).

    Returns ({scale: k}, {scale: [(k tried, coverage)]}) without ``per_dive_share`` (the rule of
    rounds 12–17), else ({scale: k}, {scale: [criterion records]}, {quantity: the final
    criterion with "capped"}) (``scale_criterion``'s records with their "k")."""
    score_fn = score if score_fn is None else score_fn
    per_dive = per_dive_share is not None
    k = {"pixel_u": 1.0, "pixel_v": 1.0, "mono": 1.0}
    tried: dict = {}
    capped: dict = {}
    for p in range(int(passes)):
        raised = False
        for q, name in SCALE_OF.items():
            if q not in targets:
                continue

            def run(x, q=q, name=name):
                return pooled([score_fn(d, inflated(fitted, {**k, name: x})) for d in dives])

            if not per_dive:
                def cov(x, q=q):
                    return run(x)[q]["coverage_2sd"]

                lo = bracket[0] if p == 0 else k[name]
                if p > 0 and cov(lo) >= target:
                    continue
                print(f"coverage scale {name} ({q}), pass {p + 1}:", flush=True)
                k[name], t = _smallest_reaching(cov, (lo, bracket[1]), steps, target)
                tried[name] = tried.get(name, []) + t
                raised = True
                continue

            def check(x, q=q, crit=None):
                return scale_criterion(run(x), q, target=target, per_dive_share=crit if crit is not None
                                       else per_dive_share, per_dive_confidence=per_dive_confidence, band=band)

            lo = bracket[0] if p == 0 else k[name]
            if p > 0:
                if lo >= bracket[1]:
                    continue  # at the bracket's top already: nothing left to raise
                c = check(lo)
                # a capped scale stays where the pooled coverage is still inside [target, cap]
                if c["met"] or (capped.get(name) and target <= c["coverage"] <= pooled_max):
                    continue
            print(f"coverage scale {name} ({q}), pass {p + 1}, per-dive band:", flush=True)
            k_need, t = _smallest_meeting(check, (lo, bracket[1]), steps)
            capped[name] = False
            at = next((r for r in t if r["k"] == k_need), None)
            if at is None:
                at = check(k_need)
                t.append({"k": k_need, **at})
            if at["coverage"] > pooled_max:
                # the per-dive share would need more than the pooled band allows: the pooled
                # target alone, then the largest k up to k_need keeping pooled <= pooled_max
                print(f"  pooled {at['coverage']:.3f} > {pooled_max}: capped", flush=True)
                k_pool, t2 = _smallest_meeting(lambda x: check(x, crit=-1.0), (lo, k_need), steps)
                k_cap, t3 = _largest_within(lambda x: check(x), (k_pool, k_need), steps, pooled_max)
                t += t2 + t3
                k_need, capped[name] = k_cap, True
            k[name] = k_need
            tried[name] = tried.get(name, []) + t
            raised = True
        if p > 0 and not raised:
            break
    if not per_dive:
        return k, tried
    final_p = pooled([score_fn(d, inflated(fitted, k)) for d in dives])
    final = {q: {**scale_criterion(final_p, q, target=target, per_dive_share=per_dive_share,
                                   per_dive_confidence=per_dive_confidence, band=band),
                 "capped": bool(capped.get(name, False))}
             for q, name in SCALE_OF.items() if q in targets}
    return k, tried, final


def heading_figures(dives: list[CalibrationDive], cfg) -> dict:
    """Bearing RMSE and the heading-dependent mean bearing error of the fused track
    (smoothed, with sonar) on side-on, fully visible frames, binned by the yaw from side-on
    (``YAW_BINS_DEG``, + = snout nearer the camera) and the swim direction in the image;
    the error signed along the swim direction (so a bias towards the snout is + either way)."""
    errs, yaws, dirs = [], [], []
    for d in dives:
        if "heading_rad" not in d.truth:
            continue
        frames, age = _run(d, cfg)
        ok = (np.asarray(frames.valid, bool) & (age <= cfg.lost_after_s) & d.truth["visible"]
              & d.truth["side_on"])
        e = np.asarray(frames.bearing_rad, float) - d.truth["bearing_rad"]
        ok &= np.isfinite(e)
        hd = d.truth["heading_rad"][ok]
        sgn = np.sign(np.sin(hd))
        yaw = ((hd - sgn * np.pi / 2 + np.pi) % (2 * np.pi) - np.pi) * sgn
        errs.append(e[ok]), yaws.append(yaw), dirs.append(sgn)
    e, yaw, sgn = (np.concatenate(a) if a else np.zeros(0) for a in (errs, yaws, dirs))
    rows = []
    for b0, b1 in zip(YAW_BINS_DEG[:-1], YAW_BINS_DEG[1:]):
        m = (np.degrees(yaw) >= b0) & (np.degrees(yaw) < b1)
        if m.sum() >= 5:
            rows.append({"yaw_deg": [b0, b1], "frames": int(m.sum()),
                         "mean_bearing_error_along_swim_deg": float(np.degrees(np.mean(e[m] * sgn[m]))),
                         "mean_bearing_error_deg": float(np.degrees(np.mean(e[m])))})
    spread = [r["mean_bearing_error_along_swim_deg"] for r in rows]
    return {"frames": int(e.size), "bearing_rmse_deg": float(np.degrees(np.sqrt(np.mean(e ** 2)))) if e.size else None,
            "by_yaw": rows, "yaw_bin_range_deg": float(max(spread) - min(spread)) if spread else None}


def held_out_figures(dives: list[CalibrationDive], cfg, subsets: dict | None = None) -> dict:
    """The held-out figures of one preset: smoothed and online, with and without sonar.
    ``subsets`` ({label: dive names}) adds, under ``"subsets"``, the same figures pooled over
    each subset's dives (the same scores, not another run; round 17: the 13–15-contact
    dives, the dives of round 16's design)."""
    runs = {"smoothed_with_sonar": {}, "online_with_sonar": {"smooth": False},
            "smoothed_without_sonar": {"sonar": False}, "online_without_sonar": {"sonar": False, "smooth": False}}
    scores = {k: [score(d, cfg, **kw) for d in dives] for k, kw in runs.items()}
    out = {k: pooled(v) for k, v in scores.items()}
    if subsets:
        out["subsets"] = {label: {"dives": sorted(set(names) & {d.name for d in dives}),
                                  **{k: pooled([s for s in v if s["eval"]["name"] in set(names)])
                                     for k, v in scores.items()}}
                          for label, names in subsets.items()}
    return out


def calibrate(cal: list[CalibrationDive], held: list[CalibrationDive], base, *,
              targets=("bearing_rad", "range_m", "depth_m"), noise_models=NOISE_MODELS, max_steps: int = 60,
              bisect_steps: int = 8, heading_anchor: bool = True, scales: str = "per_sensor",
              scale_passes: int = 1, bracket=K_BRACKET, held_subsets: dict | None = None,
              per_dive_share: float | None = None, per_dive_confidence: float = 0.0,
              pooled_max: float = POOLED_MAX, fits_from: dict | None = None) -> dict:
    """Steps 3–5 of the module docstring on the records; the json's body (no machine info).
    ``heading_anchor``: also the held-out figures of the preset with
    ``FusionConfig.video_heading_anchor`` on (step 6). ``scales``: "per_sensor"
    (``coverage_scales``) or "common" (one k, ``coverage_scale``). ``per_dive_share``,
    ``per_dive_confidence``, ``pooled_max``: the per-sensor scales also for the per-dive band
    (round 18; ``coverage_scales``). ``fits_from`` ({model: a ``pooled_fit`` report}): those
    models' fits taken as they are (``fitted_config``), not refitted."""
    if scales not in ("per_sensor", "common"):
        raise ValueError(f"calibrate: scales must be 'per_sensor' or 'common', got {scales!r}")
    if per_dive_share is not None and scales != "per_sensor":
        raise ValueError("calibrate: per_dive_share needs scales='per_sensor'")
    if per_dive_share is not None and not 0.0 < per_dive_share <= 1.0:
        raise ValueError(f"calibrate: per_dive_share must be in (0, 1], got {per_dive_share}")
    if not TARGET_COVERAGE <= pooled_max <= 1.0:
        raise ValueError(f"calibrate: pooled_max must be in [{TARGET_COVERAGE}, 1], got {pooled_max}")
    if not cal or not held:
        raise ValueError(f"calibrate: needs calibration and held-out dives, got {len(cal)} and {len(held)}")
    shared = {d.name for d in cal} & {d.name for d in held}
    if shared:
        raise ValueError(f"calibrate: dives in both sets: {sorted(shared)}")
    fits = {}
    for model in noise_models:
        if fits_from and model in fits_from:
            rep = {**fits_from[model], "taken_from": "fits_from"}
            fits[model] = (rep, fitted_config(base, model, rep["values"]))
            print(f"pooled fit ({model}), taken as given: {rep}", flush=True)
            continue
        fits[model] = pooled_fit(cal, base, noise_model=model, max_steps=max_steps)
        print(f"pooled fit ({model}): {fits[model][0]}", flush=True)
    usable = {m: v for m, v in fits.items()
              if m != "confidence" or v[1].video_confidence_noise_exponent > 0}
    chosen = min(usable or fits, key=lambda m: fits[m][0]["nll"])
    fit, fitted = fits[chosen]
    per_dive = None
    if scales == "common":
        k, tried = coverage_scale(cal, fitted, list(targets), steps=bisect_steps, bracket=tuple(bracket))
        reached = bool(max(c for _, c in tried) >= TARGET_COVERAGE)
    elif per_dive_share is None:
        k, tried = coverage_scales(cal, fitted, list(targets), steps=bisect_steps, passes=scale_passes,
                                   bracket=tuple(bracket))
        reached = {n: bool(max(c for _, c in t) >= TARGET_COVERAGE) for n, t in tried.items()}
    else:
        k, tried, final = coverage_scales(cal, fitted, list(targets), steps=bisect_steps, passes=scale_passes,
                                          bracket=tuple(bracket), per_dive_share=per_dive_share,
                                          per_dive_confidence=per_dive_confidence, pooled_max=pooled_max)
        # "reached": the pooled target, as before; the per-dive criterion beside it
        reached = {SCALE_OF[q]: bool(c["coverage"] >= TARGET_COVERAGE) for q, c in final.items()}
        per_dive = {"share": per_dive_share, "confidence": per_dive_confidence, "band": list(PER_DIVE_BAND),
                    "pooled_max": pooled_max, "final": final}
    preset = inflated(fitted, k)
    return {
        "pooled_fits": {m: v[0] for m, v in fits.items()}, "noise_model": chosen, "pooled_fit": fit,
        "inflation": {"scales": scales, "k": k, "targets": list(targets), "bisection": tried,
                      "bracket": list(bracket),
                      "passes": scale_passes,
                      "reached": reached, "per_dive": per_dive},
        "preset": {n: getattr(preset, n) for n in ("pixel_sd_u_px", "pixel_sd_v_px", "mono_range_var_scale",
                                                   "video_confidence_noise_exponent", "video_outlier_model",
                                                   "video_outlier_prob", "video_outlier_sd_ratio",
                                                   "video_outlier_persistence", "video_outlier_clutter",
                                                   "video_sonar_veto", "sonar_veto_whole_window", "tail_length_offset_px",
                                                   "tail_length_per_span_px", "tail_length_sd_px", "tail_length_rel_sd",
                                                   "mono_bias", "mono_bias_sd", "mono_bias_tau_s", "accel_psd_m2ps3",
                                                   "accel_psd_forward_ratio", "mono_length_cue",
                                                   "extent_length_fraction", "extent_rel_sd", "extent_weight",
                                                   "extent_guard_log", "extent_disagreement_gain")},
        "calibration": pooled([score(d, preset) for d in cal]),
        "held_out": held_out_figures(held, preset, held_subsets),
        "held_out_previous_preset": held_out_figures(held, base, held_subsets),
        "bands": BANDS,
        **(heading_anchor_comparison(held, preset) if heading_anchor else {}),
    }


def heading_anchor_comparison(held: list[CalibrationDive], preset) -> dict:
    """Step 6: the preset with and without the heading-dependent image anchor, held out."""
    anchored = dataclasses.replace(preset, video_heading_anchor=True)
    return {"heading_anchor": {
        "without": heading_figures(held, preset), "with": heading_figures(held, anchored),
        "held_out_with": {"smoothed_with_sonar": pooled([score(d, anchored) for d in held])}}}


def main(argv=None) -> int:
    from fishtrack.core.config.fusion import FusionConfig
    from fishtrack.dive import open_dive

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true",
                    help="the issue's size: 20 calibration and 20 held-out seeds × every scenario × "
                         "320x240 and 640x480, 10-60 s (overrides the size options)")
    add_design_args(ap)
    ap.add_argument("--work", type=pathlib.Path, default=pathlib.Path("/tmp/fishtrack_calibrate_fusion"),
                    help="dive folders and stage-1 cache")
    ap.add_argument("--max-steps", type=int, default=60, help="BFGS iterations of the pooled fit")
    ap.add_argument("--bisect-steps", type=int, default=8, help="bisection steps of the coverage scale")
    ap.add_argument("--noise-models", default=",".join(NOISE_MODELS),
                    help="pixel-noise models to fit (the lower calibration NLL is kept)")
    ap.add_argument("--targets", default="bearing_rad,range_m,depth_m",
                    help="quantities whose pooled calibration 2-sigma coverage must reach 95 %%")
    ap.add_argument("--scales", choices=("per_sensor", "common"), default="per_sensor",
                    help="per-sensor coverage scales (column sd for bearing, monocular variance for range, "
                         "row sd for depth) or one common k")
    ap.add_argument("--scale-passes", type=int, default=1,
                    help="per-sensor scales: passes over the sensors, each later one raising a scale whose "
                         "quantity the later scales pushed back under 95 %%")
    ap.add_argument("--k-max", type=float, default=K_BRACKET[1],
                    help="top of the coverage scales' bracket (a scale that reaches it without 95 %% "
                         "coverage is reported as not reached)")
    ap.add_argument("--per-dive-share", type=float, default=None,
                    help="round 18: each per-sensor scale also the smallest at which the calibration dives "
                         "whose own 2-sigma coverage lies in 80-100 %% make at least this share (the issue: 0.9), "
                         "or its lower bound at --per-dive-confidence does; capped where the pooled coverage "
                         "would pass --pooled-max (default: off, the pooled target alone, rounds 12-17)")
    ap.add_argument("--per-dive-confidence", type=float, default=0.0,
                    help="round 18: the one-sided confidence of the Wilson lower bound that --per-dive-share "
                         "applies to (0: the calibration share itself)")
    ap.add_argument("--pooled-max", type=float, default=POOLED_MAX,
                    help="round 18: the pooled calibration coverage a scale chosen for the per-dive share may "
                         "not pass (the issue's pooled band's top)")
    ap.add_argument("--pooled-fits-from", type=pathlib.Path, default=None,
                    help="round 18: a json with 'pooled_fits' ({model: report}, as this script writes) whose "
                         "fits are taken as they are instead of refitting those models (the BFGS is "
                         "deterministic for a given base preset and set, and the slow part)")
    ap.add_argument("--no-heading-anchor", action="store_true",
                    help="skip step 6 (the preset with the heading-dependent image anchor, held out)")
    ap.add_argument("--cached-only", action="store_true",
                    help="use only the dives whose stage 1 is already cached under --work (a sweep cut "
                         "short); the others are listed as skipped")
    ap.add_argument("--stage1-only", action="store_true",
                    help="render and cache stage 1 of every dive and stop (interleaved: seed index, then "
                         "calibration / held-out, scenario and size, so a sweep cut short stays balanced)")
    ap.add_argument("--tail-span-fit", action=argparse.BooleanOptionalAction, default=True,
                    help="step 2b: fit the tail length from the span (FusionConfig.tail_length_offset_px / "
                         "tail_length_per_span_px) on the "
                         "calibration set's on-fish frames before the noise fit (--no-tail-span-fit: keep the "
                         "base preset's)")
    ap.add_argument("--tail-rel-sd-fit", action="store_true",
                    help="step 2b also sets FusionConfig.tail_length_rel_sd (the predicted length's robust "
                         "relative sd on the calibration set's on-fish frames)")
    ap.add_argument("--extent-disagreement-fit", action="store_true",
                    help="step 2b, with mono_length_cue 'tail+extent': also fit "
                         "FusionConfig.extent_disagreement_gain (maximum likelihood on the on-fish frames)")
    ap.add_argument("--base-overrides", default=None,
                    help="JSON object of FusionConfig fields put on video_tracking() before the fit (the "
                         "model's structure: e.g. mono_bias, tail_length_rel_sd, accel_psd_forward_ratio); "
                         "the fitted and scaled values replace theirs")
    ap.add_argument("--out", type=pathlib.Path, default=RESULTS / "calibrate_fusion.json")
    args = ap.parse_args(argv)
    if args.full:
        for k, v in FULL.items():
            setattr(args, k, v)
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    args.work.mkdir(parents=True, exist_ok=True)

    base = FusionConfig.video_tracking()
    overrides = {}
    if args.base_overrides:
        overrides = json.loads(args.base_overrides)
        base = FusionConfig.from_dict({**base.to_dict(), **overrides}, source="--base-overrides")
    shipped = base  # the preset as it ships (with the overrides), before step 2b refits anything
    cal, held = design_specs(args, "calibration"), design_specs(args, "held_out")
    if args.stage1_only:
        t0 = time.perf_counter()
        # seed index, smaller size first, calibration before held-out; scenarios in order (stable)
        order = sorted(cal + held, key=lambda x: (x["seed"] % 1000, x["size"][0], x["seed"] // 1000))
        failed = []
        for spec in order:
            try:
                a = _stage1(spec, args.work)
            except Exception as exc:  # one bad dive must not stop a sweep of hundreds: it stays uncached
                failed.append(spec["name"])
                print(f"stage 1: {spec['name']}: FAILED {type(exc).__name__}: {exc}", flush=True)
                continue
            print(f"stage 1: {spec['name']}: {int(a['frame'].size)} frames, {int(a['c_t'].size)} contacts "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
        if failed:
            print(f"stage 1: {len(failed)} dives failed: {failed}", flush=True)
        return 1 if failed else 0
    skipped = []
    if args.cached_only:
        skipped = [x["name"] for x in cal + held if not (args.work / (x["name"] + ".npz")).exists()]
        cal = [x for x in cal if x["name"] not in skipped]
        held = [x for x in held if x["name"] not in skipped]
    t0 = time.perf_counter()
    loaded = {}
    for label, ss in (("calibration", cal), ("held_out", held)):
        for spec in ss:
            a = _stage1(spec, args.work)
            spec["contacts"] = int(a["c_t"].size)
            spec["frames"] = int(a["frame"].size)
            spec["valid_share"] = float(np.mean(a["valid"]))
            loaded[spec["name"]] = (a, open_dive(args.work / spec["name"]))
            print(f"{label}: {spec['name']}: {spec['frames']} frames, {spec['contacts']} contacts "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    tail_span = None
    if args.tail_span_fit:
        # step 2b, on the calibration set only: the monocular range's span model
        pairs = [tail_span_pairs(loaded[x["name"]][1], loaded[x["name"]][0]) for x in cal]
        tail_span = fit_tail_span(np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs]))
        print(f"tail span model: {tail_span}", flush=True)
        base = dataclasses.replace(base, tail_length_offset_px=tail_span["tail_length_offset_px"],
                                   tail_length_per_span_px=tail_span["tail_length_per_span_px"])
        if args.tail_rel_sd_fit:
            base = dataclasses.replace(base, tail_length_rel_sd=tail_span["tail_length_rel_sd"])
        if base.mono_length_cue == "tail+extent":
            # round 14: the extent's share of the length and its sd, the same on-fish frames
            pairs = [extent_pairs(loaded[x["name"]][1], loaded[x["name"]][0]) for x in cal]
            tail_span["extent"] = fit_extent(np.concatenate([p[0] for p in pairs]),
                                             np.concatenate([p[1] for p in pairs]))
            print(f"extent model: {tail_span['extent']}", flush=True)
            base = dataclasses.replace(base, extent_length_fraction=tail_span["extent"]["extent_length_fraction"],
                                       extent_rel_sd=tail_span["extent"]["extent_rel_sd"])
            if args.extent_disagreement_fit:
                pairs = [extent_disagreement_pairs(loaded[x["name"]][1], loaded[x["name"]][0], base) for x in cal]
                tail_span["extent_disagreement"] = fit_extent_disagreement(
                    np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs]))
                print(f"extent disagreement: {tail_span['extent_disagreement']}", flush=True)
                base = dataclasses.replace(
                    base, extent_disagreement_gain=tail_span["extent_disagreement"]["extent_disagreement_gain"])
    sets = {label: [from_stage1(x["name"], loaded[x["name"]][1], loaded[x["name"]][0], base) for x in ss]
            for label, ss in (("calibration", cal), ("held_out", held))}
    stage1_s = time.perf_counter() - t0
    # the held-out figures also pooled over these dives (round 17): the 13-15-contact ones and
    # those of round 16's design (without the contact-dense seeds)
    held_subsets = {"contacts_13_15": [x["name"] for x in held if 13 <= x["contacts"] <= 15],
                    "without_dense_seeds": [x["name"] for x in held if "contacts_target" not in x]}

    body = calibrate(sets["calibration"], sets["held_out"], base,
                     targets=[t.strip() for t in args.targets.split(",") if t.strip()],
                     noise_models=[m.strip() for m in args.noise_models.split(",") if m.strip()],
                     max_steps=args.max_steps, bisect_steps=args.bisect_steps,
                     heading_anchor=not args.no_heading_anchor, scales=args.scales,
                     scale_passes=args.scale_passes, bracket=(K_BRACKET[0], args.k_max),
                     held_subsets=held_subsets, per_dive_share=args.per_dive_share,
                     per_dive_confidence=args.per_dive_confidence, pooled_max=args.pooled_max,
                     fits_from=(json.loads(args.pooled_fits_from.read_text())["pooled_fits"]
                                if args.pooled_fits_from else None))
    # the shipped preset as it is (its own step-2b values, so its own monocular ranges), on both
    # sets: the comparison the refit must be judged against (round 16)
    shipped_sets = {label: [from_stage1(x["name"], loaded[x["name"]][1], loaded[x["name"]][0], shipped) for x in ss]
                    for label, ss in (("calibration", cal), ("held_out", held))}
    body["calibration_shipped_preset"] = pooled([score(d, shipped) for d in shipped_sets["calibration"]])
    body["held_out_shipped_preset"] = held_out_figures(shipped_sets["held_out"], shipped, held_subsets)
    body["shipped_preset"] = {n: getattr(shipped, n) for n in body["preset"]}
    doc = {
        "procedure": "benchmarks/calibrate_fusion.py docstring: pooled innovation-likelihood fit of "
                     "pixel_sd_u/v and mono_range_var_scale (and the confidence exponent) on the calibration "
                     "set, the noise model with the lower calibration NLL, then the smallest common scale k "
                     "with pooled calibration 2-sigma coverage >= 95 % in each target quantity"
                     + ("" if args.per_dive_share is None else
                        f"; round 18: and the dives inside 80-100 % a share whose one-sided "
                        f"{args.per_dive_confidence:g} Wilson lower bound is >= {args.per_dive_share:g}, "
                        f"the pooled coverage at most {args.pooled_max:g}"),
        "method": "gabor",
        "sizes": {"full": bool(args.full), "seeds": args.seeds, "held_seeds": args.held_seeds,
                  "more_seeds": args.more_seeds,
                  "held_more_seeds": args.more_seeds if args.held_more_seeds is None else args.held_more_seeds,
                  "more_seconds": [args.more_seconds_min, args.more_seconds_max],
                  "more_long_share": args.more_long_share, "sweep_s": list(_pair(args.sweep_s, "--sweep-s")),
                  "more_sweep_s": list(_pair(args.more_sweep_s, "--more-sweep-s")),
                  "dense_seeds": args.dense_seeds,
                  "held_dense_seeds": args.dense_seeds if args.held_dense_seeds is None else args.held_dense_seeds,
                  "dense_contacts": list(_contacts_pair(args.dense_contacts, "--dense-contacts")),
                  "dense_sweep_s": list(_pair(args.dense_sweep_s, "--dense-sweep-s")),
                  "dense_sizes": args.dense_sizes or args.sizes,
                  "scenarios": scenarios, "resolutions": [f"{w}x{h}" for w, h in sizes],
                  "seconds": [args.seconds_min, args.seconds_max],
                  "calibration_dives": len(cal), "held_out_dives": len(held), "skipped_uncached": skipped},
        "calibration_set": cal, "held_out_set": held, "tail_span_model": tail_span, "base_overrides": overrides,
        **body,
        "stage1_s": stage1_s, "total_s": time.perf_counter() - t0, "machine": machine_info(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    hs = body["held_out"]["smoothed_with_sonar"]
    print(f"preset {doc['preset']} ({doc['noise_model']}); held-out pooled 2σ coverage "
          + ", ".join(f"{n} {hs[n]['coverage_2sd']:.1%}" for n in QUANTITIES) + f"; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
