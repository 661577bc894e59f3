"""Synthetic sonar: a fish (and its seabed) seen by a Tritech Micron's 3° × 35° beam.

:class:`SonarScene` renders one ping at a time (``.ping(time_s, bearing_rad, n_bins,
bin_spacing_m) -> uint8 (n_bins,)``), the interface the Micron emulator drives; and
:func:`write_dive_sonar` sweeps a simulated head over a synthetic dive and writes the pings as a
real SeaNet capture (mtHeadData packets in a ``.ftsonar`` recording, through the protocol
module's encoder and capture writer) with per-ping truth in ``sonar_truth.csv``.

Echo model (amplitudes in [0, 1] of full scale, bins = round(255 · amplitude)):

* the fish: ``n_scatterers`` points along its body axis (length 0.30 m, elliptical weights), at
  the fish's true position relative to the sonar (P_sonar = P_cam + T_cam − T_sonar, both
  mountings unrotated, eq. 5.14), each weighted by the beam pattern (Gaussian with a 3°
  horizontal × 35° vertical full width at half maximum, §4.2 Table 4.1) and spread in range by
  ``echo_sigma_m`` (chirp resolution plus body thickness), softly saturating;
* multiple echoes (§4.3.1: "very strong reflectors may give multiple echoes along a bearing
  line … equispaced in range"): the fish's echo repeated at 2, 3, … times its range, each
  ``multiple_gain`` times weaker, on the same bearing;
* the seabed, flat ``altitude_m`` below the sonar: at range r it is seen at depression
  asin(h / r), weighted by the vertical beam pattern, with its own speckle;
* near-field ringing of the transducer face nearer than 10 cm;
* speckle: the echo amplitude plus a complex Gaussian background, so the bins are Rician
  (Rayleigh where there is no echo).

Ranges: bin ``i`` is centred at ``(i + 0.5) · spacing`` (``fishtrack.sonar.scans.bin_range_m``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, Sequence

import numpy as np

from fishtrack.core import equations
from fishtrack.core.config.sonar import SonarSettings

__all__ = ["SonarScene", "FishInSonar", "sweep_schedule", "write_dive_sonar", "sea_scene",
           "fit_noise_profile", "SEA_NOISE_PROFILE", "TurningFish",
           "DEFAULT_CAMERA_T_M", "DEFAULT_SONAR_T_M"]

#: Mounting translations in the body frame (eq. 5.14), metres, both unrotated.
DEFAULT_CAMERA_T_M = (0.20, 0.0, 0.05)
DEFAULT_SONAR_T_M = (0.15, 0.0, -0.10)
#: 4·ln 2: a Gaussian exp(-4 ln2 (x / FWHM)²) is 0.5 at x = ±FWHM / 2.
_FWHM = 4.0 * math.log(2.0)
#: Seconds per 90° sweep at the thesis's settings (§1.6.3: about 4 s).
SWEEP_S = 4.0


class FishInSonar(NamedTuple):
    """Where the fish is relative to the sonar at N times (sonar frame: X fwd, Y stbd, Z down).

    Attributes:
        position_m: (N, 3). range_m: (N,) Euclidean. bearing_rad: (N,) atan2(Y, X).
        elevation_rad: (N,) atan2(Z, hypot(X, Y)), positive below the sonar.
        heading_rad, pitch_rad: (N,) body yaw (snout direction) and pitch.
    """

    position_m: np.ndarray
    range_m: np.ndarray
    bearing_rad: np.ndarray
    elevation_rad: np.ndarray
    heading_rad: np.ndarray
    pitch_rad: np.ndarray


def _translation(metadata: Any, which: str, default: Sequence[float]) -> np.ndarray:
    """Mounting translation from a DiveMetadata-like object or a dict; default when absent."""
    if metadata is None:
        return np.asarray(default, float)
    mount = getattr(metadata, f"{which}_mounting", None)
    if mount is None and isinstance(metadata, dict):
        mount = (metadata.get("mounting") or {}).get(which)
    if mount is None:
        return np.asarray(default, float)
    t = mount.get("translation_m") if isinstance(mount, dict) else getattr(mount, "translation_m", None)
    return np.asarray(default if t is None else t, float)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class SonarScene:
    """A synthetic scene for a scanning sonar: one fish trajectory, a seabed, the head itself.

    Args:
        trajectory: any object with ``state(times_s)`` returning ``position_m`` (N, 3) in the
            camera frame (X fwd, Y stbd, Z down) and ``heading_rad`` (N,) (``pitch_rad``
            optional), e.g. ``fishtrack.synth.trajectory.FishTrajectory``; None: no fish.
        camera_t_m, sonar_t_m: mounting translations in the body frame (eq. 5.14).
        seed: seeds the speckle.
        altitude_m: height of the sonar above a flat seabed (None: no seabed).
        extra_trajectories: other fish (distractors) rendered the same way.
        fish_length_m: body length (§5.4: about 30 cm).
        fish_amplitude: echo amplitude of the fish at the beam's centre (0–1).
        n_scatterers: points along the body axis.
        echo_sigma_m: range spread of each scatterer's echo (metres).
        beam_h_rad, beam_v_rad: beam full widths at half maximum (3° × 35°, Table 4.1).
        multiple_gain: amplitude ratio of each successive multiple echo; n_multiples of them;
            the m-th multiple's range spread is echo_sigma_m · (1 + multiple_spread · m).
        seabed_amplitude: seabed return amplitude at the beam's centre.
        ringing_amplitude, ringing_range_m: near-field ringing nearer than ringing_range_m.
        noise_sigma: scale of the complex Gaussian background (Rayleigh speckle).
        noise_profile: the sea (:func:`sea_scene`): ((range fraction, sigma, offset), …) —
            the background's scale and the offset subtracted before quantising, as functions
            of range / range scale, interpolated; it replaces ``noise_sigma`` (time-varied
            gain and spreading loss bend the raw level with range). None: ``noise_sigma``.
        ad_low: amplitude subtracted before quantising (the head's AD low) besides the
            profile's offset: weak returns read 0, as on real scans.
        gain: overall receiver gain, multiplying every amplitude.
        ping_gain_sd: standard deviation of a per-ping log-gain (interference, gain steps:
            radial streaks on real fans).
        seabed_texture: 0–1 static roughness of the seabed's return (a fixed random field
            of position, the same in every sweep).
        structures: static reflectors ((x_m, y_m, radius_m, amplitude), …) in the sonar
            frame: piles, a wall's corner, a moored object.
        range_scale_m: the range the noise profile's fractions refer to (None: the ping's
            own length).
    """

    trajectory: Any = None
    camera_t_m: Sequence[float] = DEFAULT_CAMERA_T_M
    sonar_t_m: Sequence[float] = DEFAULT_SONAR_T_M
    seed: int = 0
    altitude_m: float | None = 1.2
    extra_trajectories: Sequence[Any] = ()
    fish_length_m: float = 0.30
    fish_amplitude: float = 0.85
    n_scatterers: int = 31
    echo_sigma_m: float = 0.02
    beam_h_rad: float = math.radians(3.0)
    beam_v_rad: float = math.radians(35.0)
    multiple_gain: float = 0.45
    n_multiples: int = 2
    multiple_spread: float = 1.0
    seabed_amplitude: float = 0.7
    ringing_amplitude: float = 0.9
    ringing_range_m: float = 0.10
    noise_sigma: float = 0.07
    noise_profile: Sequence[tuple[float, float]] | None = None
    ad_low: float = 0.0
    gain: float = 1.0
    ping_gain_sd: float = 0.0
    seabed_texture: float = 0.0
    structures: Sequence[tuple[float, float, float, float]] = ()
    range_scale_m: float | None = None
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng([int(self.seed), 0x50AA])
        # The seabed's static texture: a sum of plane waves with fixed random directions,
        # wavelengths 0.2–1.5 m and phases (a function of position only: the same every sweep).
        tex = np.random.default_rng([int(self.seed), 0x7E47])
        n = 24
        ang = tex.uniform(0, 2 * np.pi, n)
        k = 2 * np.pi / tex.uniform(0.2, 1.5, n)
        self._tex_k = np.stack([k * np.cos(ang), k * np.sin(ang)], 1)
        self._tex_phase = tex.uniform(0, 2 * np.pi, n)

    def _texture(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Static seabed texture in [0, 2] (mean 1) at sonar-frame positions."""
        arg = x[:, None] * self._tex_k[None, :, 0] + y[:, None] * self._tex_k[None, :, 1] + self._tex_phase
        f = np.cos(arg).sum(axis=1) * math.sqrt(2.0 / self._tex_k.shape[0])  # ~N(0, 1)
        return np.clip(1.0 + self.seabed_texture * f, 0.0, 2.0)

    # --- geometry -----------------------------------------------------------------------
    def fish_in_sonar(self, times_s, trajectory: Any = None) -> FishInSonar:
        """The (primary or given) fish relative to the sonar at ``times_s`` (N,)."""
        traj = self.trajectory if trajectory is None else trajectory
        t = np.atleast_1d(np.asarray(times_s, float))
        st = traj.state(t)
        p = np.asarray(st.position_m, float) + (np.asarray(self.camera_t_m, float)
                                               - np.asarray(self.sonar_t_m, float))[None, :]
        rng = np.linalg.norm(p, axis=1)
        brg = np.arctan2(p[:, 1], p[:, 0])
        elev = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        pitch = np.asarray(getattr(st, "pitch_rad", np.zeros_like(t)), float)
        return FishInSonar(p, rng, brg, elev, np.asarray(st.heading_rad, float), pitch)

    def seabed_onset_m(self) -> float:
        """Nearest range where the seabed's return reaches 10 % of its peak (inf: no seabed).

        The vertical beam pattern falls to 0.1 at ±(FWHM/2)·sqrt(log2(10)); the seabed is seen
        there first, at slant range h / sin(that angle).
        """
        if self.altitude_m is None:
            return math.inf
        ang = min(0.5 * self.beam_v_rad * math.sqrt(math.log2(10.0)), math.pi / 2)
        return self.altitude_m / math.sin(ang)

    def _fish_profile(self, fish: FishInSonar, k: int, bearing: float, ranges: np.ndarray) -> np.ndarray:
        """Echo amplitude profile (n_bins,) of fish sample k on a beam at ``bearing``."""
        s = np.linspace(-0.5, 0.5, self.n_scatterers) * self.fish_length_m
        w = np.sqrt(np.clip(1.0 - (2.0 * s / self.fish_length_m) ** 2, 0.0, None)) + 1e-3
        h, pt = fish.heading_rad[k], fish.pitch_rad[k]
        u = np.array([math.cos(h) * math.cos(pt), math.sin(h) * math.cos(pt), -math.sin(pt)])
        pts = fish.position_m[k][None, :] + s[:, None] * u[None, :]
        r = np.linalg.norm(pts, axis=1)
        b = np.arctan2(pts[:, 1], pts[:, 0])
        e = np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))
        g = np.exp(-_FWHM * (_wrap(b - bearing) / self.beam_h_rad) ** 2
                   - _FWHM * (e / self.beam_v_rad) ** 2) * w
        # Soft saturation: a fifth of the body in the beam (a side-on fish at 1 m fills about
        # that much of a 3° beam) reaches ~76 % of fish_amplitude.
        s0 = 0.2 * w.sum()
        out = np.zeros_like(ranges)
        for m in range(self.n_multiples + 1):
            # The m-th multiple has travelled the path m + 1 times: it is smeared as much.
            sig = self.echo_sigma_m * (1.0 + self.multiple_spread * m)
            prof = np.exp(-0.5 * ((ranges[None, :] - (m + 1) * r[:, None]) / sig) ** 2)
            total = (g[:, None] * prof).sum(axis=0)
            out = out + (self.multiple_gain ** m) * self.fish_amplitude * np.tanh(total / s0)
        return out

    def ping(self, time_s: float, bearing_rad: float, n_bins: int, bin_spacing_m: float) -> np.ndarray:
        """One ping's bins, uint8 (n_bins,), bin i centred at (i + 0.5) · bin_spacing_m."""
        ranges = equations.bin_range_m(np.arange(n_bins), float(bin_spacing_m))
        amp = np.zeros(n_bins)
        trajs = ([self.trajectory] if self.trajectory is not None else []) + list(self.extra_trajectories)
        for traj in trajs:
            amp += self._fish_profile(self.fish_in_sonar([time_s], traj), 0, float(bearing_rad), ranges)
        # Near-field ringing of the transducer face: strong, decaying, oscillating.
        ring = self.ringing_amplitude * np.exp(-ranges / (0.35 * self.ringing_range_m)) \
            * (0.75 + 0.25 * np.cos(2 * np.pi * ranges / 0.02))
        amp += np.where(ranges < self.ringing_range_m, ring, 0.0)
        # Static structures: each a blob of scatterers seen through the horizontal beam.
        for (sx, sy, srad, samp) in self.structures:
            r0, b0 = math.hypot(sx, sy), math.atan2(sy, sx)
            g = math.exp(-_FWHM * (float(_wrap(b0 - bearing_rad)) / (self.beam_h_rad + srad / max(r0, 1e-6))) ** 2)
            amp += samp * g * np.exp(-0.5 * ((ranges - r0) / max(srad, self.echo_sigma_m)) ** 2)
        offset = self.ad_low
        if self.noise_profile is None:
            sigma = self.noise_sigma
        else:
            prof = np.asarray(self.noise_profile, float)
            full = self.range_scale_m or n_bins * float(bin_spacing_m)
            sigma = np.interp(ranges / full, prof[:, 0], prof[:, 1])
            offset = offset + np.interp(ranges / full, prof[:, 0], prof[:, 2])
        noise = sigma * (self._rng.standard_normal(n_bins)
                         + 1j * self._rng.standard_normal(n_bins)) / math.sqrt(2.0)
        total = amp + noise
        if self.altitude_m is not None:
            h = self.altitude_m
            dep = np.arcsin(np.clip(h / np.maximum(ranges, 1e-9), 0.0, 1.0))
            bed = self.seabed_amplitude * np.exp(-_FWHM * (dep / self.beam_v_rad) ** 2)
            bed = np.where(ranges > h, bed, 0.0)
            if self.seabed_texture > 0:
                ground = np.sqrt(np.maximum(ranges ** 2 - h * h, 0.0))
                bed = bed * self._texture(ground * math.cos(bearing_rad), ground * math.sin(bearing_rad))
            speck = (self._rng.standard_normal(n_bins) + 1j * self._rng.standard_normal(n_bins)) / math.sqrt(2.0)
            total = total + bed * speck
        level = np.abs(total) * self.gain
        if self.ping_gain_sd > 0:
            level = level * math.exp(self.ping_gain_sd * float(self._rng.standard_normal()))
        level = level - offset
        return np.clip(np.rint(255.0 * level), 0, 255).astype(np.uint8)

    def in_beam(self, fish: FishInSonar, bearing_rad) -> np.ndarray:
        """Fish centre within the beam's half widths (horizontal and vertical)."""
        return ((np.abs(_wrap(fish.bearing_rad - np.asarray(bearing_rad))) <= 0.5 * self.beam_h_rad)
                & (np.abs(fish.elevation_rad) <= 0.5 * self.beam_v_rad))


def _ping_pong(s: SonarSettings) -> bool:
    # A sector scan runs back and forth (SonarSettings may carry an explicit switch).
    return bool(getattr(s, "ping_pong", True))


def sweep_schedule(seconds: float, settings: SonarSettings | None = None, *, sweep_s: float = SWEEP_S,
                   start_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ping times, head bearing codes (1/16 gradian) and directions of a ping-pong sector scan.

    The head steps ``settings.step_rad`` (rounded to whole 1/16 gradians) between the sector
    limits and turns round at each, taking ``sweep_s`` per sweep (thesis: ~4 s per 90°).
    With a ``ping_pong`` attribute False on the settings every sweep runs to starboard and the
    head flies back.

    Returns:
        (times_s (n,), bearing codes (n,) int, direction (n,) +1 to starboard / -1 to port).
    """
    from . import codec

    s = settings or SonarSettings()
    left = int(codec.rad_to_bearing(s.left_limit_rad))
    right = int(codec.rad_to_bearing(s.right_limit_rad))
    step = max(1, int(round(s.step_rad * codec.GRAD16_PER_TURN / (2 * math.pi))))
    if right <= left:
        raise ValueError(f"sweep_schedule: left limit {left} must be below right limit {right}")
    fwd = np.arange(left, right + 1, step)
    dt = sweep_s / max(len(fwd) - 1, 1)
    n = int(math.floor(seconds / dt)) + 1
    codes, dirs = [], []
    while len(codes) < n:
        codes.extend(fwd.tolist()); dirs.extend([1] * len(fwd))
        if _ping_pong(s):
            back = fwd[::-1][1:-1] if len(fwd) > 2 else fwd[::-1][1:]
            codes.extend(back.tolist()); dirs.extend([-1] * len(back))
    times = start_s + dt * np.arange(n)
    return times, np.asarray(codes[:n], int), np.asarray(dirs[:n], int)


def write_dive_sonar(dive_dir: Path, trajectory: Any, metadata: Any, seconds: float, seed: int, *,
                     settings: SonarSettings | None = None, scene: SonarScene | None = None,
                     capture_name: str = "sonar.ftsonar", truth_name: str = "sonar_truth.csv",
                     sweep_s: float = SWEEP_S) -> dict:
    """Simulate the Micron sweeping over a synthetic dive; write a SeaNet capture and truth.

    The head runs the thesis's settings (5 m range, 90° sector, ~4 s a sweep, ping-pong;
    ``SonarSettings`` defaults) for ``seconds``; each ping is rendered by a :class:`SonarScene`
    of ``trajectory`` (mountings from ``metadata``: ``camera_mounting`` / ``sonar_mounting``,
    or a dict's ``mounting``), encoded as an mtHeadData packet and written, with its time
    (seconds since the dive start), to ``dive_dir / capture_name`` (``.ftsonar``). Per ping,
    ``sonar_truth.csv`` gets: ``time_s, bearing_rad, in_beam, range_m`` (fish centre relative
    to the sonar, Euclidean), then ``fish_bearing_rad, fish_elevation_rad, clear_of_seabed``
    (fish nearer than the seabed's first return by 0.1 m), ``direction``, ``bin_spacing_m``.

    Args:
        dive_dir: an existing folder.
        trajectory: the fish's trajectory (camera frame; ``state(times_s)``).
        metadata: DiveMetadata-like object or dict (for the mountings), or None.
        seconds: dive duration.
        seed: speckle seed.
        settings, scene: override the head settings / the scene.

    Returns:
        ``{"capture": capture_name, "sonar_truth": truth_name, "n_pings": n, "range_m": …,
        "n_bins": …, "bin_spacing_m": …, "left_limit_rad": …, "right_limit_rad": …,
        "step_rad": …, "sweep_s": …, "ping_pong": …, "altitude_m": …}`` for the dive metadata.
    """
    from . import codec
    from .capture import RX, CaptureWriter

    s = settings or SonarSettings()
    dive_dir = Path(dive_dir)
    if scene is None:
        scene = SonarScene(trajectory=trajectory, seed=seed,
                           camera_t_m=tuple(_translation(metadata, "camera", DEFAULT_CAMERA_T_M)),
                           sonar_t_m=tuple(_translation(metadata, "sonar", DEFAULT_SONAR_T_M)))
    ad = s.ad_interval or codec.ad_interval_for(s.range_m, s.n_bins, s.sound_speed_mps)
    spacing = codec.ad_interval_to_bin_spacing(ad, s.sound_speed_mps)
    times, codes, dirs = sweep_schedule(seconds, s, sweep_s=sweep_s)
    left = int(codec.rad_to_bearing(s.left_limit_rad))
    right = int(codec.rad_to_bearing(s.right_limit_rad))
    step = max(1, int(round(s.step_rad * codec.GRAD16_PER_TURN / (2 * math.pi))))
    base_ctrl = codec.HdCtrl.DEFAULT | (codec.HdCtrl.ADC8ON if s.eight_bit else 0) \
        | (codec.HdCtrl.PINGPONG if _ping_pong(s) else 0)
    gain_byte = int(round(s.gain * 210))
    bearings = np.array([codec.bearing_to_rad(int(c)) for c in codes])
    fish = scene.fish_in_sonar(times) if scene.trajectory is not None else None
    meta = {"source": "fishtrack.sonar.synth", "seed": int(seed), "seconds": float(seconds),
            "settings": {k: getattr(s, k) for k in ("range_m", "left_limit_rad", "right_limit_rad",
                                                     "step_rad", "n_bins", "gain")}}
    cap_path = dive_dir / capture_name
    # Capture times are seconds since the dive start, as SonarPing.time_s documents for
    # synthetic dives.
    with CaptureWriter(cap_path, meta) as w:
        for k in range(times.size):
            bins = scene.ping(float(times[k]), float(bearings[k]), s.n_bins, spacing)
            ctrl = base_ctrl | (codec.HdCtrl.SCANRIGHT if dirs[k] > 0 else 0)
            pkt = codec.encode_head_data(bins=bins, bearing=int(codes[k]), eight_bit=s.eight_bit,
                                         ad_interval=ad, range_scale=codec.m_to_range_scale(s.range_m),
                                         left_limit=left, right_limit=right, step=step,
                                         gain=gain_byte, hd_ctrl=ctrl, slope=s.slope,
                                         ad_span=s.ad_span, ad_low=s.ad_low)
            w.write(float(times[k]), RX, codec.encode_packet(pkt))
    onset = scene.seabed_onset_m()
    with open(dive_dir / truth_name, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["time_s", "bearing_rad", "in_beam", "range_m", "fish_bearing_rad",
                     "fish_elevation_rad", "clear_of_seabed", "direction", "bin_spacing_m"])
        inb = scene.in_beam(fish, bearings) if fish is not None else np.zeros(times.size, bool)
        for k in range(times.size):
            if fish is None:
                r = fb = fe = float("nan")
                clear = True
            else:
                r, fb, fe = fish.range_m[k], fish.bearing_rad[k], fish.elevation_rad[k]
                clear = bool(r < onset - 0.1)
            wr.writerow([f"{times[k]:.6f}", f"{bearings[k]:.6f}", int(inb[k]), f"{r:.6f}",
                         f"{fb:.6f}", f"{fe:.6f}", int(clear), int(dirs[k]), f"{spacing:.6f}"])
    return {"capture": capture_name, "sonar_truth": truth_name, "n_pings": int(times.size),
            "range_m": float(s.range_m), "n_bins": int(s.n_bins), "bin_spacing_m": float(spacing),
            "ad_interval": int(ad), "left_limit_rad": float(s.left_limit_rad),
            "right_limit_rad": float(s.right_limit_rad), "step_rad": float(step * 2 * math.pi / codec.GRAD16_PER_TURN),
            "sweep_s": float(sweep_s), "ping_pong": _ping_pong(s),
            "altitude_m": None if scene.altitude_m is None else float(scene.altitude_m)}


# --- the sea --------------------------------------------------------------------------------

#: Rayleigh quantiles: q_p = sigma * sqrt(-2 ln(1 - p)), before the AD-low offset.
_FIT_P = np.array([0.5, 0.75, 0.9, 0.95, 0.99])


def fit_noise_profile(images: Sequence[np.ndarray], *, n_bands: int = 10
                      ) -> list[tuple[float, float, float]]:
    """Fit the sea's background: per range band (equal fractions of the range), the Rayleigh
    scale sigma and the offset (AD low) that, subtracted and clipped at 0, best match the
    band's quantiles (p50, p75, p90, p95, p99) of the bins / 255 (least squares on a grid).

    Args:
        images: scan images (n_pings, n_bins) in [0, 1] (``Scan.image``), all of one range.
        n_bands: range bands.

    Returns:
        ((band centre fraction, sigma, offset), …) — :class:`SonarScene`'s ``noise_profile``.
    """
    img = np.concatenate([np.asarray(i, np.float64) for i in images])
    W = img.shape[1]
    edges = np.linspace(0, W, n_bands + 1).astype(int)
    # |sigma (n1 + i n2) / sqrt 2| is Rayleigh with scale sigma / sqrt 2: q_p = sigma sqrt(-ln(1-p)).
    unit = np.sqrt(-np.log(1.0 - _FIT_P))
    sig, low = np.meshgrid(np.linspace(0.005, 0.5, 200), np.linspace(0.0, 0.3, 121), indexing="ij")
    model = np.maximum(sig[..., None] * unit - low[..., None], 0.0)  # (S, L, P)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        q = np.quantile(img[:, a:b], _FIT_P)
        err = ((model - q) ** 2).sum(-1)
        i, j = np.unravel_index(int(np.argmin(err)), err.shape)
        out.append((float((a + b) / 2.0 / W), float(sig[i, j]), float(low[i, j])))
    return out


#: The background fitted (``fit_noise_profile(n_bands=10)``) to the real Micron DST capture in
#: shared/data/seanet (50 m range, gain 58/210, 794 bins, 10 sweeps): (range fraction, Rayleigh
#: scale, offset). ``test_sea_histograms_match_the_real_capture`` compares the histograms.
SEA_NOISE_PROFILE = ((0.05, 0.2264, 0.1100), (0.15, 0.2164, 0.2200), (0.25, 0.2314, 0.2275),
                     (0.35, 0.2065, 0.1900), (0.45, 0.1717, 0.1175), (0.55, 0.1592, 0.0825),
                     (0.65, 0.1393, 0.0425), (0.75, 0.1319, 0.0425), (0.85, 0.1343, 0.0550),
                     (0.95, 0.1194, 0.0500))


def sea_scene(trajectory: Any = None, seed: int = 0, *, range_scale_m: float = 5.0,
              altitude_m: float | None = 2.0, fish_amplitude: float = 1.0, **kw) -> SonarScene:
    """A scene with the sea in it: the real capture's background level per range band (as
    fractions of the range scale, since SeaNet's time-varied gain is set for the range),
    AD low, a textured seabed, two piles, near-field ringing over the first 0.3 m, per-ping
    gain jitter, speckle. ``kw`` overrides any :class:`SonarScene` field."""
    args = dict(trajectory=trajectory, seed=seed, altitude_m=altitude_m, fish_amplitude=fish_amplitude,
                noise_profile=SEA_NOISE_PROFILE, range_scale_m=range_scale_m,
                ping_gain_sd=0.15, seabed_texture=0.6, seabed_amplitude=0.5,
                ringing_amplitude=0.9, ringing_range_m=0.3,
                structures=((3.2, -1.6, 0.15, 0.8), (4.2, 1.0, 0.25, 0.6)))
    args.update(kw)
    return SonarScene(**args)


class _FishState(NamedTuple):
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    heading_rad: np.ndarray
    pitch_rad: np.ndarray


@dataclass(frozen=True)
class TurningFish:
    """A fish swimming at ``speed_m_s`` on a circle (it turns all the time), camera frame.

    Centre (``centre_x_m``, ``centre_y_m``), radius ``radius_m``, depth ``z_m`` with a small
    bob; one lap takes 2π·radius / speed. ``leaves_at_s``: from then on the fish is gone (far
    out of any range the head is set to), so a tracker must go back to "no target".
    """

    speed_m_s: float = 1.0
    radius_m: float = 0.8
    centre_x_m: float = 1.8
    centre_y_m: float = 0.0
    z_m: float = -0.05
    phase: float = 0.0
    leaves_at_s: float | None = None

    #: Where a fish that has left is put (camera frame, metres): beyond any Micron range.
    _GONE_M: ClassVar[float] = 1e4

    def _pos(self, t):
        w = self.speed_m_s / self.radius_m
        a = w * t + self.phase
        p = np.stack([self.centre_x_m + self.radius_m * np.cos(a), self.centre_y_m + self.radius_m * np.sin(a),
                      self.z_m + 0.05 * np.sin(0.7 * t)], 1)
        if self.leaves_at_s is not None:
            p[t >= self.leaves_at_s, 0] = self._GONE_M
        return p

    def state(self, times_s):
        t = np.atleast_1d(np.asarray(times_s, float))
        p = self._pos(t)
        v = (self._pos(t + 1e-4) - self._pos(t - 1e-4)) / 2e-4
        return _FishState(p, v, np.arctan2(v[:, 1], v[:, 0]), np.zeros_like(t))
