"""Configuration for sonar (see fishtrack.core.config).

``SonarSettings``: how the driver talks to a Tritech Micron DST head and how the head is set up
(range, sector, step, bins, gain), with the thesis's field settings as defaults (§1.6.3, §4.4:
the smallest range, 5 m, a 90° sector straight ahead, one sweep in about 4 s, 700 kHz).
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from .camera import FishPrior

__all__ = ["SonarSettings", "SonarProcessingConfig"]


@dataclasses.dataclass(frozen=True)
class SonarSettings:
    """Driver and head settings for a Tritech Micron (SeaNet protocol, :mod:`fishtrack.sonar.codec`).

    Angles are radians, 0 = straight ahead, positive to starboard (converted to the head's
    1/16-gradian units, 6400 per turn, at the codec boundary). Distances in metres, times in
    seconds.
    """

    # --- serial line -----------------------------------------------------------------
    #: Serial baud rate; the Micron's RS-232 default is 115200 8N1.
    baudrate: int = 115200
    #: Seconds to wait for one mtHeadData reply after mtSendData before re-sending it.
    reply_timeout_s: float = 1.0
    #: Seconds to wait for the head's first mtAlive (it sends one about every second).
    alive_timeout_s: float = 5.0
    #: Seconds to wait for each reply during the handshake (version, BBUser, params).
    handshake_timeout_s: float = 3.0
    #: Consecutive reply timeouts after which the head parameters are sent again.
    resend_params_after: int = 3
    #: Consecutive reply timeouts after which the driver re-does the whole handshake.
    rehandshake_after: int = 6
    #: How many times one handshake is tried before it fails (``MicronDriver.handshake``).
    handshake_retries: int = 3
    #: While pinging, a head that stays silent through a whole failed handshake is tried
    #: again (a cable fault must not end a recording for good): the first wait between
    #: handshakes, seconds, doubled after each failure up to ``reconnect_backoff_max_s``
    #: (so a dead line is not flooded with reboots, and a restored one is found within 30 s).
    reconnect_backoff_s: float = 1.0
    reconnect_backoff_max_s: float = 30.0
    #: Seconds of silence from the head after which the driver gives up with an error;
    #: None keeps trying until the user stops it (Ctrl-C, ``duration_s``, ``max_pings``).
    give_up_after_s: float | None = None
    #: SeaNet node of the sonar head (the Micron answers as node 2) and of this computer
    #: (SeaNet's "surface" node 255).
    head_node: int = 2
    host_node: int = 255

    # --- head configuration (mtHeadCommand) -----------------------------------------
    #: Range scale S_r in metres: the thesis sets the Micron's smallest range, 5 m (§1.6.3,
    #: §4.4; eq. 5.6's S_r).
    range_m: float = 5.0
    #: Sector limits (radians, 0 ahead, + starboard): a 90° sector centred ahead (§4.4).
    left_limit_rad: float = -math.pi / 4
    right_limit_rad: float = math.pi / 4
    #: Mechanical step between pings, radians. 16/6400 of a turn (0.9°, SeaNet's "medium"
    #: resolution) gives 100 pings per 90° sweep, about 4 s a sweep at 5 m (§1.6.3).
    step_rad: float = 16 * 2 * math.pi / 6400
    #: Number of range bins per ping (eq. 5.6's N_b). 200 bins over 5 m = 2.5 cm per bin.
    n_bins: int = 200
    #: Explicit ADInterval (units of 640 ns) or None to derive it from range_m and n_bins
    #: (bin spacing = ADInterval × 640 ns × c / 2, thesis eq. 5.6's better form).
    ad_interval: int | None = None
    #: Receiver initial gain as a fraction of full scale, 0–1 (sent as a byte 0–210, SeaNet's
    #: IGainSet range). The thesis gives no value: 0.4 is a middle setting (the field capture
    #: in shared/data/seanet ran at 58/210 ≈ 0.28).
    gain: float = 0.4
    #: 8-bit bins (True) or 4-bit bins packed two a byte (False).
    eight_bit: bool = True
    #: True: continuous 360° rotation; False: sector scan between the limits, back and forth
    #: ("ping-pong", the Micron's only sector mode: the scan direction flips at each limit).
    continuous: bool = False
    #: Speed of sound in water, m/s, for the bin spacing (§4.2.1 uses 1500 m/s).
    sound_speed_mps: float = 1500.0
    #: Transmitter frequency in Hz: the Micron DST chirps 650–750 kHz, centre 700 kHz (§4.4).
    #: Informational (recorded with captures): a DST head takes no frequency parameter.
    frequency_hz: float = 700e3
    #: AD span and low: the head's mapping of echo amplitude onto the 0–255 bin values (not
    #: given in the thesis; common SeaNet defaults).
    ad_span: int = 38
    ad_low: int = 8
    #: Gain slope (SeaNet "Slope" setting, u16), sent as is.
    slope: int = 115

    def __post_init__(self) -> None:
        if not 0.1 <= self.range_m <= 1600.0:
            raise ValueError(f"SonarSettings.range_m must be in [0.1, 1600] m, got {self.range_m}")
        if not 1 <= self.n_bins <= 1500:
            raise ValueError(f"SonarSettings.n_bins must be in [1, 1500], got {self.n_bins}")
        if not 0.0 <= self.gain <= 1.0:
            raise ValueError(f"SonarSettings.gain must be in [0, 1], got {self.gain}")
        if not self.step_rad > 0:
            raise ValueError(f"SonarSettings.step_rad must be positive, got {self.step_rad}")
        if self.ad_interval is not None and not 1 <= self.ad_interval <= 65535:
            raise ValueError(f"SonarSettings.ad_interval must be in [1, 65535], got {self.ad_interval}")
        if self.sound_speed_mps <= 0:
            raise ValueError(f"SonarSettings.sound_speed_mps must be positive, got {self.sound_speed_mps}")
        if self.baudrate <= 0:
            raise ValueError(f"SonarSettings.baudrate must be positive, got {self.baudrate}")
        if not 0 < self.reconnect_backoff_s <= self.reconnect_backoff_max_s:
            raise ValueError("SonarSettings.reconnect_backoff_s must be positive and at most "
                             f"reconnect_backoff_max_s, got {self.reconnect_backoff_s} and "
                             f"{self.reconnect_backoff_max_s}")
        if self.give_up_after_s is not None and not self.give_up_after_s > 0:
            raise ValueError(f"SonarSettings.give_up_after_s must be positive or None, got {self.give_up_after_s}")


@dataclasses.dataclass(frozen=True)
class SonarProcessingConfig:
    """Scan processing and target identification (thesis §4.3.2, eq. 4.3–4.7, 5.6–5.7), tuned
    for real scans; :meth:`thesis` gives the thesis's own chain.

    Integer fields fix array shapes (kernel radius, capacities, polar image size) and are
    static under ``jax.jit``; the float fields are thresholds. Intensities are the bins
    scaled to [0, 1] (byte / 255). Ranges of bin ``i`` (0-based) are taken at the bin centre,
    ``(i + 0.5) * bin_spacing`` (eq. 5.6 with ``n_b = i + 1`` gives the bin's far edge; the
    centre is half a bin nearer).

    Two ways to threshold (``threshold``):

    * ``"relative"`` (default, real scans): each scan is first turned into a *contrast* image,
      robust standard deviations above the scan's own level at that range (the median over its
      bearings; gain and range change the raw levels, spreading loss weakens far echoes, so one
      byte threshold cannot fit every range or setting), less the ping's own level (a ping
      brighter along its whole length is a radial streak, not a target), less the *background*
      learned over the previous sweeps per bearing and range cell (seabed, piles, walls, the
      near-field ring stay where they are; a fish moves). The §4.3.2 chain (median, opening,
      regions, identification) then runs on that contrast image, and a scan whose contrast
      nowhere reaches ``detect_sigma`` has explicitly no target.
    * ``"absolute"`` (thesis): eq. 4.3's byte floor T3 and grouping at 80 % of each scan's
      maximum, on the raw intensities.
    """

    # --- special thresholding (eq. 4.3) ------------------------------------------------
    #: T1: bins farther than this (metres) are dropped. None (default): the whole range, for
    #: sonar-only tracking. The thesis cuts at the camera's reach (< 2 m, §4.3.2); that cut
    #: (``camera_reach_m``) is applied when the contacts feed the video tracker (find_contacts'
    #: ``feeds_video``), and ``thesis()`` sets it here.
    far_cut_m: float | None = None
    #: T1 when the contacts feed the video tracker: the camera sees < 2 m (§4.3.2).
    camera_reach_m: float = 2.0
    #: T2: bins nearer than this (metres) are dropped: sonar-head surface ringing (§4.3.2).
    near_cut_m: float = 0.1
    #: T3 (absolute mode): intensity floor in [0, 1]; weaker bins are dropped (eq. 4.3). The
    #: thesis gives no value; 0.2 (byte 51) sits above the Micron's speckle floor in the
    #: thesis-like synthetic scans. Unused in relative mode.
    intensity_floor: float = 0.2

    # --- relative thresholds (real scans) -------------------------------------------------
    #: "relative" or "absolute" (see the class notes).
    threshold: str = "relative"
    #: Contrast (robust standard deviations above the scan's level at that range, less the
    #: background) a region's peak needs after the opening to be a target. Rayleigh speckle
    #: exceeds its median + 5 MAD-sigmas with probability ~1e-5 per pixel, and the opening
    #: keeps only patches of at least the disk's size, so speckle almost never does.
    #: 4 (not 5): the opening lowers a speckled echo's peak, most for a fish side-on at
    #: close range (a thin arc in polar pixels); at 4 the real capture still gives no target.
    detect_sigma: float = 4.0
    #: Contrast a pixel needs to belong to a region's support (the image the opening runs
    #: on): an echo is speckled too, so a lower level than detect_sigma keeps it connected.
    support_sigma: float = 1.0
    #: The scan's level and spread at a range are pooled over this many metres of range (so
    #: that a target filling most bearings at one range cannot raise its own level), and the
    #: range-dependent threshold follows spreading loss and time-varied gain band by band.
    level_window_m: float = 0.5
    #: Spread floor in intensity units (1/255 = one byte): a scan region that is all zeros
    #: (below the head's AD low) has no spread; one byte of contrast is then one sigma.
    min_spread: float = 0.03
    #: Subtract each ping's own median contrast: a ping whose whole length is brighter
    #: (interference, a gain step) paints a radial streak, not a target.
    ping_normalise: bool = True
    #: Contrast that maps to 1.0 in the image the §4.3.2 chain runs on (relative mode);
    #: contrasts above it saturate. Only the target's weighted centroid depends on it.
    contrast_full_scale: float = 20.0

    # --- background (static returns) ---------------------------------------------------------
    #: Sweeps the background is learned from: the sweeps just before the current one (causal:
    #: a sweep's result never depends on later sweeps, so the model runs live); 0 switches the
    #: model off. Seabed, piles, tank walls and the near-field ring return in every sweep at the
    #: same place; a fish that swims is elsewhere.
    background_sweeps: int = 8
    #: A cell is background at the level it reached (within its 3 × 3 neighbourhood of cells)
    #: in at least this many of those past sweeps. 2 (not 3): with past sweeps only, an object
    #: that appears and stays (the real capture's near-range return from sweep 1 on) must be
    #: learned after two sweeps, and a fish at 1 m/s is near one place in at most one past
    #: sweep of eight in the sea preset's tests.
    background_min_sweeps: int = 2
    #: The first sweeps of a capture (fewer past sweeps than this) report "no target": the
    #: background is not learned yet. On the real capture sweeps 0–2 otherwise report the
    #: seabed and a near-range return that stays from sweep 1 on, and sweep 3 (then without a
    #: gate) a one-off return at 11 m. One sweep takes ~4 s: 4 is ~16 s of warm-up. Sonar-only
    #: tracking only: contacts that feed the video tracker are cut at the camera's reach and
    #: gated by the fusion filter, and a short dive would otherwise get no sonar at all.
    background_warmup_sweeps: int = 4
    #: A contact's neighbourhood, this many metres of range and degrees of bearing either side,
    #: is kept out of the model (0 m: never): a fish circling in a small area otherwise returns
    #: near its old places in two of eight past sweeps and is learned as background (on the sea
    #: preset the model cut the missed fish's contrast from ~20 to ~5 sigma). 0.3 m and 6°:
    #: the fish's length and twice the beam, beyond the cells' 3 × 3 growth.
    background_exclude_m: float = 0.3
    background_exclude_deg: float = 6.0
    #: ... unless the contact is within this distance of the previous contact: a target that
    #: does not move is learned like any static return (an object mistaken for a target on
    #: its first sweep must not stay a target for ever).
    background_exclude_min_move_m: float = 0.15
    #: Background cells in degrees of bearing × metres of range, at least
    #: ``background_cell_native`` (pings, bins) of the head's own resolution: the head's
    #: jitter and the speckle grain are in its own steps and bins (the real 50 m capture,
    #: 1.8° × 6.4 cm, needs cells of 3.6° × 19 cm to learn its drifting returns; the 5 m sea
    #: preset, 0.9° × 2.5 cm, gets 1.8° × 7.5 cm, where 3° × 15 cm cells let a fish circling
    #: in a 1.6 m area be learned as background: 66 % of in-beam sweeps found instead of 75 %
    #: on the tuning seeds). The cell holds the maximum contrast inside it.
    background_cell_deg: float = 1.0
    background_cell_m: float = 0.05
    background_cell_native: tuple[int, int] = (2, 3)

    # --- median filter (eq. 4.4) --------------------------------------------------------
    #: "modified": max(f, median3x3(f)), fills valleys, keeps peaks (§4.3.2);
    #: "standard": plain 3x3 median; "none": skip.
    median: str = "modified"

    # --- opening (eq. 4.5–4.7) -----------------------------------------------------------
    #: Disk radius of the structuring element in polar pixels (rows = bearings, columns =
    #: bins); the disk is {(m, n): m² + n² <= r²} (scikit-image's ``disk``), 37 pixels at r = 3
    #: (thesis). Default 2 (13 pixels): a fish side-on at 1 m is an arc only 3–5 columns
    #: thick, which a radius-3 disk erases from the contrast image (on the sea preset, 3 found
    #: ~25 % of in-beam sweeps, 2 about 70 %, 1 more but with false targets on the real capture).
    opening_radius_px: int = 2
    #: "grey" opening of the intensities (eq. 4.7 on f) or "binary" opening of f > 0.
    opening: str = "grey"

    # --- region grouping (§4.3.2) ----------------------------------------------------------
    #: Pixels at or above this fraction of the scan's maximum form the regions (thesis: 80 %).
    #: Relative mode: every pixel that survived the contrast threshold and the opening
    #: counts (0.01 of the maximum), since "the strongest thing in the scan" is not a target
    #: when nothing stands out.
    region_fraction: float = 0.01
    #: Capacity: at most this many regions per scan are kept (the largest by area).
    max_regions: int = 16
    #: Bound on label-propagation sweeps (min-pool + pointer jumping); 0 = H·W (always
    #: enough). Each sweep at least doubles the reach of a label, so real scans converge in
    #: a handful.
    label_max_iters: int = 0
    #: Connected-component labelling: "auto" (scan-line labelling on the host,
    #: scipy.ndimage.label, when the backend runs on a CPU; fixed-shape label propagation on
    #: an accelerator, where it pays), "host" or "propagate". Same labels either way.
    labelling: str = "auto"

    # --- target identification (§4.3.2 "Object identification") -----------------------
    #: Gate radius in metres around the previous sonar position and/or the video estimate;
    #: regions whose centre lies farther from every valid gate are ignored.
    gate_radius_m: float = 0.3
    #: The previous contact's gate grows by this speed times its age (m/s): a fish swims at up
    #: to ~1 m/s in bursts (the thesis's 0.3 m/s loses it), and a sweep takes ~4 s.
    gate_speed_m_s: float = 1.0
    #: The previous contact is used as a gate only when it is at most this old (seconds);
    #: about two sweeps at the thesis's 4 s per sweep. Older: acquisition without a prior.
    gate_max_age_s: float = 9.0
    #: A second look inside the gate (relative mode; None: off): when a recent contact's gate
    #: (or the video estimate) is in force and the sweep's regions hold no target in it, the
    #: sweep's foreground is opened again with a disk of this radius (pixels) and only regions
    #: inside the gate may be taken (the same ``detect_sigma``, size and echo rules). A fish
    #: crossing the beam against the scan at ~1 m is lit by about one ping: an arc 2–3
    #: columns thick that the acquisition disk (``opening_radius_px``) erases. Without a recent
    #: contact it never runs, so acquisition, and with it a capture with no fish (the real
    #: 50 m capture, fish-free sea), is unchanged. 1 (sea preset, tuning seeds 0, 1: 75 % →
    #: 88 % of in-beam sweeps found; 0, no opening, 94 % but a contact on the ringing at 0.55 m
    #: on a held-out seed).
    gate_opening_radius_px: int | None = 1
    #: The contact's range: the intensity-weighted range of the target's echo (its support)
    #: within this many of the head's own steps either side of the contact's bearing row, not
    #: the mean range of the whole region (None: the region's weighted centroid, the thesis's).
    #: One ping sees the fish where it is at that ping's time; a fish swimming with the scan
    #: stays in the beam for dozens of pings and paints a curved trail whose mean range lies
    #: off the trail (8-14 cm short on the sea preset's tuning seeds), and a fish swimming along
    #: the beam paints a radial streak whose far pings pull the mean out. 0.5: the rows of the
    #: contact's own ping (tuning seeds 0, 1, 240 s: contacts > 5 cm / 2° off 5 -> 1 in 112
    #: sweeps; 1 or 2 steps: 2).
    contact_range_window_pings: float | None = 0.5
    #: The contact's bearing row: the echo's (its support's) intensity-weighted row with each
    #: ping's weight divided by that ping's gain, estimated as its mean level over the median
    #: of the mean levels of this many pings around it (odd; None: the region's weighted
    #: centroid as ``identify_target`` gives it, the thesis's). A whole ping comes back
    #: brighter or dimmer (interference, gain steps: the radial streaks of the real capture,
    #: ±15 % on the sea preset), and across the 3-5 pings that light a fish crossing against
    #: the scan that moves the centroid by a fraction of a ping, a bearing error ~3× as large
    #: (``bearing_motion_sd_factor``). The local median keeps the seabed's change with bearing
    #: out of the estimate. Sea preset, tuning seeds 0, 1 (240 s), bearing rms of the contacts of
    #: fish crossing against the scan 0.68° → 0.58° at 15 (5: 0.61°, 9: 0.59°, 31: 0.59°).
    ping_gain_window_pings: int | None = 15
    #: The contact's bearing sd gets a term for the fish's motion during its echo
    #: (``bearing_motion_sd_factor`` × (beam + fish length / range) / pings lit, added in
    #: quadrature to the region's extent): whatever the fish's own angular rate, the beam sweeps
    #: past its footprint (beam width plus the body's angular length) in the pings that light
    #: it, so a centroid error of δ pings is a bearing error of δ × footprint / pings lit — δ ×
    #: step for a still fish, ~3 δ × step for a fish crossing against the scan at ~1 m (lit by
    #: 3-5 pings), ~0 for one swimming with the scan. The footprint is an upper bound (a
    #: side-on fish, the beam's full width; detection lights fewer pings than that), so the
    #: factor is fitted rather than a centroid sd: the smallest putting the truth inside the
    #: stated 2σ of bearing for ≥ 95 % of contacts on the sea preset's tuning seeds 0, 1 (240 s,
    #: with ``ping_gain_window_pings``): 94.4 % without the term, 95.4 % at 0.04, 96.3 % at 0.08,
    #: 98.1 % at 0.1 (0.1 before the gain correction: 90.7 % → 97.2 %). The errors are
    #: heavy-tailed (median (error/σ)² 0.04), so a larger factor buys the tail with a σ
    #: several times the typical error. 0: no term (the thesis's region extent only).
    bearing_motion_sd_factor: float = 0.04
    #: Horizontal beam width (full width at half maximum) of the Micron, 3° (Table 4.1): the
    #: bearing an echo is swept over beyond the target's own angular size.
    beam_width_rad: float = math.radians(3.0)
    #: Length of the target fish (FishPrior.length_m, §5.4): its largest angular size at a
    #: range, for ``bearing_motion_sd_factor``.
    target_length_m: float = FishPrior.length_m
    #: Multiple echoes: a region whose bearing is within this of a nearer region's ...
    echo_bearing_tol_rad: float = math.radians(3.0)
    #: ... and whose range is within this of an integer multiple (2, 3, …) of the nearer
    #: region's range is an echo of it and is discarded (equal spacing along a bearing).
    echo_range_tol_m: float = 0.08
    #: A region is also an echo when the filtered scan, on its bearing at 1/2 or 1/3 of its
    #: range, holds a return at least this fraction of the region's own (the source may be
    #: too weak after the opening to form a region of its own).
    echo_source_fraction: float = 0.5
    #: Regions smaller than this (pixels) are abandoned ("too small size", §4.3.2).
    min_region_px: int = 4
    #: Regions longer than this along range (metres, bounding box) are not a fish: a 30 cm
    #: fish's echo spans well under a metre, while seabed patches and radial streaks on real
    #: scans run for metres. None: no limit (thesis).
    max_target_extent_m: float | None = 1.0

    # --- polar image (batching) --------------------------------------------------------------
    #: Pixel size of the polar image the chain runs on: rows every this many radians and
    #: columns every ``polar_bin_m`` metres, resampled bilinearly from the pings (None, None:
    #: the head's own step and bins). The disk of eq. 4.5–4.7 has a radius in *pixels*; on the
    #: Micron's own grid (0.9° × 2.5 cm) a 7-pixel disk is wider than a fish's whole echo and
    #: the opening erases it, so the thesis's radius 3 is applied at 0.3° × 1 cm pixels,
    #: about the scale of its display images, where a fish echo spans ~15 × 8 pixels.
    polar_bearing_step_rad: float | None = math.radians(0.3)
    polar_bin_m: float | None = 0.01
    #: Columns are at least this fraction of the head's own bin spacing (None: always
    #: polar_bin_m): upsampling a 6.4 cm bin (50 m range) to 1 cm only multiplies the pixels
    #: by 6 for nothing, while two columns per bin keep a fish's echo wider than the disk.
    polar_bin_per_native: float | None = 0.5
    #: Rows (bearings) of the batched polar image: a 90° sweep at 0.3° needs 301. find_contacts
    #: takes more (a multiple of 64) when a recording's sector is wider.
    n_bearings: int = 304
    #: Columns (bins) of the batched polar image; 208 columns of 1 cm cover the thesis's
    #: 2.08 m. find_contacts takes more (a multiple of 64) when the range kept is longer.
    n_bins: int = 208

    #: The thesis's grouping level: regions at 80 % of each scan's maximum (§4.3.2); the
    #: default of the bare ``group_regions`` ops and of :meth:`thesis`.
    THESIS_REGION_FRACTION: ClassVar[float] = 0.8

    @classmethod
    def thesis(cls) -> "SonarProcessingConfig":
        """The thesis's chain (§4.3.2) as it was reproduced: absolute floor T3 = 0.2, far cut at
        the camera's reach (2 m), grouping at 80 % of each scan's maximum, no background model,
        a 0.3 m/s gate, a radius-3 disk, no extent limit, 1 cm columns, no second look inside
        the gate, range and bearing at the region's weighted centroid, the bearing sd from the
        region's extent only."""
        return cls(far_cut_m=2.0, threshold="absolute", region_fraction=cls.THESIS_REGION_FRACTION,
                   background_sweeps=0,
                   opening_radius_px=3,
                   ping_normalise=False, gate_speed_m_s=0.3, max_target_extent_m=None,
                   polar_bin_per_native=None, gate_opening_radius_px=None,
                   contact_range_window_pings=None, bearing_motion_sd_factor=0.0,
                   ping_gain_window_pings=None)

    def effective_far_cut_m(self, feeds_video: bool = False) -> float:
        """T1 in force: ``far_cut_m``, else the camera's reach when the contacts feed the video
        tracker, else infinity (the whole range)."""
        if self.far_cut_m is not None:
            return float(self.far_cut_m)
        return float(self.camera_reach_m) if feeds_video else math.inf

    def __post_init__(self) -> None:
        if self.far_cut_m is not None and not self.far_cut_m > self.near_cut_m:
            raise ValueError(
                f"SonarProcessingConfig: need far_cut_m > near_cut_m, got {self.far_cut_m}, {self.near_cut_m}")
        if not self.near_cut_m >= 0 or not self.camera_reach_m > self.near_cut_m:
            raise ValueError(
                f"SonarProcessingConfig: need camera_reach_m > near_cut_m >= 0, got "
                f"{self.camera_reach_m}, {self.near_cut_m}")
        if not 0.0 <= self.intensity_floor < 1.0:
            raise ValueError(f"SonarProcessingConfig.intensity_floor must be in [0, 1), got {self.intensity_floor}")
        if self.threshold not in ("relative", "absolute"):
            raise ValueError(f"SonarProcessingConfig.threshold must be 'relative' or 'absolute', got {self.threshold!r}")
        if self.labelling not in ("auto", "host", "propagate"):
            raise ValueError(f"SonarProcessingConfig.labelling must be 'auto', 'host' or 'propagate', got {self.labelling!r}")
        for name in ("detect_sigma", "level_window_m", "min_spread", "contrast_full_scale", "support_sigma",
                     "background_cell_deg", "background_cell_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SonarProcessingConfig.{name} must be positive, got {getattr(self, name)}")
        if self.background_exclude_m < 0 or self.background_exclude_deg < 0 or self.background_exclude_min_move_m < 0:
            raise ValueError("SonarProcessingConfig: background_exclude_m, background_exclude_deg and "
                             "background_exclude_min_move_m must be >= 0")
        if len(self.background_cell_native) != 2 or min(self.background_cell_native) < 1:
            raise ValueError("SonarProcessingConfig.background_cell_native must be two integers >= 1 (steps, bins), "
                             f"got {self.background_cell_native}")
        if self.background_warmup_sweeps < 0:
            raise ValueError(f"SonarProcessingConfig.background_warmup_sweeps must be >= 0, got {self.background_warmup_sweeps}")
        if self.background_sweeps < 0 or self.background_min_sweeps < 1:
            raise ValueError("SonarProcessingConfig: need background_sweeps >= 0 and background_min_sweeps >= 1, "
                             f"got {self.background_sweeps}, {self.background_min_sweeps}")
        if self.max_target_extent_m is not None and not self.max_target_extent_m > 0:
            raise ValueError(f"SonarProcessingConfig.max_target_extent_m must be positive or None, got {self.max_target_extent_m}")
        if self.polar_bin_per_native is not None and not self.polar_bin_per_native > 0:
            raise ValueError(f"SonarProcessingConfig.polar_bin_per_native must be positive or None, got {self.polar_bin_per_native}")
        if self.median not in ("modified", "standard", "none"):
            raise ValueError(f"SonarProcessingConfig.median must be 'modified', 'standard' or 'none', got {self.median!r}")
        if self.opening not in ("grey", "binary"):
            raise ValueError(f"SonarProcessingConfig.opening must be 'grey' or 'binary', got {self.opening!r}")
        if self.gate_opening_radius_px is not None and not 0 <= self.gate_opening_radius_px <= 15:
            raise ValueError(f"SonarProcessingConfig.gate_opening_radius_px must be None or in [0, 15], "
                             f"got {self.gate_opening_radius_px}")
        if self.contact_range_window_pings is not None and not self.contact_range_window_pings > 0:
            raise ValueError(f"SonarProcessingConfig.contact_range_window_pings must be None or positive, "
                             f"got {self.contact_range_window_pings}")
        if self.ping_gain_window_pings is not None and not (
                self.ping_gain_window_pings >= 1 and self.ping_gain_window_pings % 2 == 1):
            raise ValueError(f"SonarProcessingConfig.ping_gain_window_pings must be None or an odd integer >= 1, "
                             f"got {self.ping_gain_window_pings}")
        if not self.bearing_motion_sd_factor >= 0 or not math.isfinite(self.bearing_motion_sd_factor):
            raise ValueError(f"SonarProcessingConfig.bearing_motion_sd_factor must be finite and >= 0, "
                             f"got {self.bearing_motion_sd_factor}")
        if not self.beam_width_rad > 0 or not self.target_length_m > 0:
            raise ValueError(f"SonarProcessingConfig: beam_width_rad and target_length_m must be positive, "
                             f"got {self.beam_width_rad}, {self.target_length_m}")
        if not 0 <= self.opening_radius_px <= 15:
            raise ValueError(f"SonarProcessingConfig.opening_radius_px must be in [0, 15], got {self.opening_radius_px}")
        if not 0.0 < self.region_fraction <= 1.0:
            raise ValueError(f"SonarProcessingConfig.region_fraction must be in (0, 1], got {self.region_fraction}")
        if self.max_regions < 1 or self.n_bearings < 1 or self.n_bins < 1:
            raise ValueError("SonarProcessingConfig: max_regions, n_bearings and n_bins must be >= 1")
        if (self.polar_bearing_step_rad is None) != (self.polar_bin_m is None):
            raise ValueError("SonarProcessingConfig: set both polar_bearing_step_rad and polar_bin_m, or neither")
        if self.polar_bin_m is not None and not (self.polar_bin_m > 0 and self.polar_bearing_step_rad > 0):
            raise ValueError("SonarProcessingConfig: polar_bearing_step_rad and polar_bin_m must be positive")
        if self.label_max_iters < 0 or self.min_region_px < 0:
            raise ValueError("SonarProcessingConfig: label_max_iters and min_region_px must be >= 0")
