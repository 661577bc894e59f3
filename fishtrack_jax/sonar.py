"""Sonar scan processing in JAX, batched over scans (thesis §4.3.2, eq. 4.3–4.7, 5.6–5.7).

Stage 1 of the sonar path: polar scan images (B, N_bearing, N_bin), float32 in [0, 1] (rows =
bearings, columns = range bins), go through special thresholding (eq. 4.3), a 3×3 median or the
modified median that fills valleys and keeps peaks (eq. 4.4), a grey opening with a disk of
radius 3 (eq. 4.5–4.7), region grouping at 80 % of each scan's maximum with connected-component
labelling, and target identification (gate, multiple-echo rejection, minimum size). Everything is
fixed-shape and jit-compiled (every public op is ``jax.jit``-wrapped, shape settings static); regions come padded to a capacity with a ``valid`` mask.

Border conventions, matched to OpenCV so that the tests can compare:

* median: replicated border (``cv2.medianBlur``, ``scipy.ndimage.median_filter(mode="nearest")``);
* erosion / dilation: pixels outside the image are ignored (eq. 4.5–4.6 take the min / max over
  ``(x+m, y+n) ∈ D_f``; OpenCV's default border value does the same);
* labels: 8-connectivity, numbered 1, 2, … in raster order of each component's first pixel,
  exactly as ``scipy.ndimage.label(mask, structure=np.ones((3, 3)))``.

The generic ops (median, opening, labelling, region statistics) live in
:mod:`fishtrack_jax.regions` and are re-exported here; this module is the §4.3.2 chain itself.
The twin is :mod:`fishtrack_torch.sonar` (tensors (B, 1, N_bearing, N_bin)).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from fishtrack.core import equations
from fishtrack.core.config.sonar import SonarProcessingConfig
from fishtrack.core.plans import disk_footprint  # one definition for both backends
from fishtrack.core.types import ProcessedScans, Regions, Target  # one definition for both backends

from . import executables

# The generic image ops this chain composes (re-exported: they were first defined here).
from .regions import (  # noqa: F401
    _check_batch,
    _use_host,
    _host_regions,
    _device_regions,
    median3x3,
    modified_median3x3,
    open_disk,
    label_regions,
)

__all__ = [
    "Regions",
    "Target",
    "ProcessedScans",
    "disk_footprint",
    "special_threshold",
    "median3x3",
    "modified_median3x3",
    "open_disk",
    "label_regions",
    "group_regions",
    "identify_target",
    "process_scans",
]

#: Orders of multiple echoes looked for behind a region (§4.3.1: equispaced along a bearing).
_ECHO_ORDERS = (2, 3)
#: Half-size (pixels) of the window searched for the echo's source and at the region itself.
_ECHO_WINDOW = 3


@jax.jit
def special_threshold(polar: Float[ArrayLike, "B H W"], bin_spacing_m: Float[ArrayLike, " B"], *,
                      far_cut_m: float | Float[Array, ""] = SonarProcessingConfig.far_cut_m,
                      near_cut_m: float | Float[Array, ""] = SonarProcessingConfig.near_cut_m,
                      intensity_floor: float | Float[Array, ""] = SonarProcessingConfig.intensity_floor
                      ) -> Float[Array, "B H W"]:
    """Special thresholding (eq. 4.3): zero bins beyond T1, nearer than T2 or weaker than T3.

    Args:
        polar: (B, H, W) float32 in [0, 1]; column j lies at range (j + 0.5) · spacing.
        bin_spacing_m: (B,) range step of each scan's columns (metres).
        far_cut_m: T1, metres. near_cut_m: T2, metres. intensity_floor: T3 in [0, 1].

    Returns:
        (B, H, W) float32, the kept bins unchanged and the rest 0.
    """
    _check_batch(polar, "special_threshold")
    W = polar.shape[2]
    rng = equations.bin_range_m(jnp.arange(W, dtype=jnp.float32)[None, :], jnp.asarray(bin_spacing_m, jnp.float32)[:, None])
    keep_r = (rng <= far_cut_m) & (rng >= near_cut_m)
    keep = keep_r[:, None, :] & (polar >= intensity_floor)
    return jnp.where(keep, polar, 0.0).astype(polar.dtype)


@functools.partial(jax.jit, static_argnames=("max_regions", "max_iters", "labelling"))
def group_regions(image: Float[Array, "B H W"], valid: Bool[Array, "B H W"] | None = None, *,
                  fraction: float | Float[Array, ""] = SonarProcessingConfig.THESIS_REGION_FRACTION,
                  max_regions: int = SonarProcessingConfig.max_regions, max_iters: int = 0,
                  weights: Float[Array, "B H W"] | None = None, labelling: str = "auto") -> Regions:
    """Region grouping (§4.3.2): pixels ≥ ``fraction`` of the scan's maximum, 8-connected.

    Args:
        image: (B, H, W) float32 (the opened scan).
        valid: (B, H, W) bool, pixels that hold data (default all).
        fraction: threshold as a fraction of each scan's maximum (thesis: 0.8). A scan whose
            maximum is 0 has no regions.
        max_regions: capacity K (static); the K largest regions by area are kept.
        max_iters: label-propagation bound (see :func:`label_regions`).
        weights: (B, H, W) weights for the weighted centroid and strength (default: image).
        labelling: :func:`label_regions`' method (static).

    Returns:
        :class:`Regions` with arrays (B, K, …).
    """
    _check_batch(image, "group_regions")
    img, w, mask = _region_inputs(image, valid, weights, fraction)
    K = max_regions
    if _use_host(labelling):
        labels, a_k, top, *res = jax.pure_callback(functools.partial(_host_regions, K=K),
                                                   _host_shapes(mask.shape, K), mask, w > 0, img, w)
        ok = a_k > 0
    else:
        labels, a_k, top, ok, res = _device_regions(img, w, mask, K, max_iters, labelling)
    return _assemble_regions(labels, a_k, top, ok, res, w)


def _region_inputs(image, valid, weights, fraction):
    """The grouping's image, weights and foreground (pixels >= fraction of the scan's max)."""
    img = image if valid is None else jnp.where(valid, image, 0.0)
    w = img if weights is None else (weights if valid is None else jnp.where(valid, weights, 0.0))
    vmax = jnp.max(img, axis=(1, 2))
    mask = (img >= (fraction * vmax)[:, None, None]) & (img > 0)
    return img, w, mask


def _host_shapes(shape, K: int):
    """What :func:`fishtrack.core.host_regions.host_regions` returns, as ShapeDtypeStructs."""
    B, H, W = shape
    return ((jax.ShapeDtypeStruct((B, H, W), jnp.int32), jax.ShapeDtypeStruct((B, K), jnp.float32),
             jax.ShapeDtypeStruct((B, K), jnp.int32)) + (jax.ShapeDtypeStruct((B, K), jnp.float32),) * 12)


def _assemble_regions(labels, a_k, top, ok, res, w) -> Regions:
    """:class:`Regions` from a labelling's K largest regions and their statistics."""
    mr, mc, vr, vc, sw, wr, wc, peak, rmin, rmax, cmin, cmax = res
    z = jnp.zeros_like(mr)
    bbox = jnp.stack([rmin, cmin, rmax, cmax], axis=-1)
    bbox = jnp.where(ok[..., None], bbox, 0.0).astype(jnp.int32)

    echo = _echo_ratio(w, wr, wc)
    return Regions(
        labels=labels,
        label=jnp.where(ok, top + 1, 0).astype(jnp.int32),
        area=jnp.where(ok, a_k, 0).astype(jnp.int32),
        centroid=jnp.where(ok[..., None], jnp.stack([mr, mc], -1), 0.0),
        weighted_centroid=jnp.where(ok[..., None], jnp.stack([wr, wc], -1), 0.0),
        variance=jnp.where(ok[..., None], jnp.stack([vr, vc], -1), 0.0),
        peak=jnp.where(ok, peak, z),
        strength=jnp.where(ok, sw, z),
        bbox=bbox,
        echo_ratio=jnp.where(ok, echo, 0.0),
        valid=ok,
    )


def _window_max(img: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """Max of img (B, H, W) over a (2w+1)² window around (row, col) (B, ...) (rounded, clipped)."""
    B, H, W = img.shape
    w = _ECHO_WINDOW
    d = jnp.arange(-w, w + 1, dtype=jnp.int32)
    n = 2 * w + 1
    rr = jnp.clip(jnp.round(row).astype(jnp.int32)[..., None, None] + d.reshape(1, 1, n, 1), 0, H - 1)
    cc = jnp.clip(jnp.round(col).astype(jnp.int32)[..., None, None] + d.reshape(1, 1, 1, n), 0, W - 1)
    flat = img.reshape(B, H * W)
    ix = (rr * W + cc).reshape(B, -1)
    vals = jnp.take_along_axis(flat, ix, axis=1).reshape(rr.shape[:-2] + (2 * w + 1, 2 * w + 1))
    return jnp.max(vals, axis=(-2, -1))


def _echo_ratio(img: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """Return at range/k (k in _ECHO_ORDERS) on the region's bearing over the return at it."""
    own = _window_max(img, row, col)
    src = jnp.max(jnp.stack([_window_max(img, row, (col + 0.5) / k - 0.5) for k in _ECHO_ORDERS]), axis=0)
    return jnp.where(own > 0, src / jnp.where(own > 0, own, 1.0), 0.0)


@functools.partial(jax.jit, static_argnames=("min_region_px",))
def identify_target(regions: Regions, bin_spacing_m: Float[Array, " B"],
                    bearing0_rad: Float[Array, " B"], bearing_step_rad: Float[Array, " B"],
                    gate_range_m: Float[Array, "B G"] | None = None,
                    gate_bearing_rad: Float[Array, "B G"] | None = None,
                    gate_valid: Bool[Array, "B G"] | None = None, *,
                    gate_radius_m: float | Float[Array, ""] = SonarProcessingConfig.gate_radius_m,
                    echo_bearing_tol_rad: float | Float[Array, ""] = SonarProcessingConfig.echo_bearing_tol_rad,
                    echo_range_tol_m: float | Float[Array, ""] = SonarProcessingConfig.echo_range_tol_m,
                    echo_source_fraction: float | Float[Array, ""] = SonarProcessingConfig.echo_source_fraction,
                    min_region_px: int = SonarProcessingConfig.min_region_px) -> Target:
    """Target identification (§4.3.2 "Object identification") and its range/bearing (eq. 5.6–5.7).

    1. Minimum size: regions smaller than ``min_region_px`` are abandoned.
    2. Multiple echoes: a region lying within ``echo_bearing_tol_rad`` of the bearing of a
       nearer region, at k = 2, 3, … times that region's range (within ``echo_range_tol_m``),
       is an echo of it and is discarded ("discarded behind the nearest target along
       equivalent space of scanline"). A region is also an echo when the filtered scan holds
       a return of at least ``echo_source_fraction`` of its own at 1/2 or 1/3 of its range on
       its bearing (``Regions.echo_ratio``): the source may be too weak after the opening to be
       a region itself while its echo is.
    3. Gate: when any gate is valid (the previous sonar position, the current video estimate),
       only regions within ``gate_radius_m`` (Cartesian distance) of a valid gate remain.
    4. Of the remaining regions the largest (then the strongest) wins.

    Range and bearing come from the region's weighted centroid: ρ = (col + 0.5) · Δ (eq. 5.6
    with the ADInterval spacing), φ = φ0 + row · step. Their variances add the region's extent
    (second moment) and the quantisation of a bin / a step (Δ²/12, step²/12).

    Args:
        regions: from :func:`group_regions`, (B, K).
        bin_spacing_m, bearing0_rad, bearing_step_rad: (B,) polar grid of each scan.
        gate_range_m, gate_bearing_rad, gate_valid: (B, G) gates, or None for no gating.
        gate_radius_m: a float or a (B, G) array (e.g. growing with the gate's age).

    Returns:
        :class:`Target`, (B,) arrays.
    """
    dr = jnp.asarray(bin_spacing_m, jnp.float32)[:, None]
    st = jnp.asarray(bearing_step_rad, jnp.float32)[:, None]
    b0 = jnp.asarray(bearing0_rad, jnp.float32)[:, None]
    row = regions.weighted_centroid[..., 0]
    col = regions.weighted_centroid[..., 1]
    rng = equations.bin_range_m(col, dr)
    brg = b0 + row * st
    sized = regions.valid & (regions.area >= min_region_px)

    # Multiple echoes: pair (i nearer, j farther).
    ri, rj = rng[:, :, None], rng[:, None, :]
    k = jnp.round(rj / jnp.where(ri > 0, ri, 1.0))
    echo_pair = (sized[:, :, None] & regions.valid[:, None, :] & (k >= 2)
                 & (jnp.abs(rj - k * ri) <= echo_range_tol_m)
                 & (jnp.abs(brg[:, None, :] - brg[:, :, None]) <= echo_bearing_tol_rad))
    is_echo = jnp.any(echo_pair, axis=1) | (regions.echo_ratio >= echo_source_fraction)
    ok = sized & ~is_echo

    x, y = rng * jnp.cos(brg), rng * jnp.sin(brg)
    if gate_range_m is None:
        any_gate = jnp.zeros(rng.shape[:1], bool)
        dist = jnp.full(rng.shape, jnp.inf)
    else:
        gv = jnp.asarray(gate_valid, bool)
        gx = gate_range_m * jnp.cos(gate_bearing_rad)
        gy = gate_range_m * jnp.sin(gate_bearing_rad)
        d = jnp.hypot(x[:, :, None] - gx[:, None, :], y[:, :, None] - gy[:, None, :])
        rad = jnp.broadcast_to(jnp.asarray(gate_radius_m, jnp.float32), gv.shape)
        inside = jnp.any(gv[:, None, :] & (d <= rad[:, None, :]), axis=2)
        dist = jnp.min(jnp.where(gv[:, None, :], d, jnp.inf), axis=2)
        any_gate = jnp.any(gv, axis=1)
    in_gate = jnp.where(any_gate[:, None], inside if gate_range_m is not None else True, True)
    ok = ok & in_gate
    # The gate filters ("we only consider those objects that fall into this region"); among
    # what is left the largest region wins (then the strongest).
    score = regions.area.astype(jnp.float32) + 1e-3 * regions.strength
    score = jnp.where(ok, score, -jnp.inf)
    best = jnp.argmax(score, axis=1)
    found = jnp.any(ok, axis=1)

    def at(a):
        return jnp.take_along_axis(a, best[:, None], axis=1)[:, 0]

    var = regions.variance
    r_var = at(var[..., 1]) * dr[:, 0] ** 2 + dr[:, 0] ** 2 / 12.0
    b_var = at(var[..., 0]) * st[:, 0] ** 2 + st[:, 0] ** 2 / 12.0
    nan = jnp.float32(jnp.nan)
    return Target(
        range_m=jnp.where(found, at(rng), nan),
        bearing_rad=jnp.where(found, at(brg), nan),
        range_var_m2=jnp.where(found, r_var, nan),
        bearing_var_rad2=jnp.where(found, b_var, nan),
        row=jnp.where(found, at(row), nan),
        strength=jnp.where(found, at(regions.peak), 0.0),
        area=jnp.where(found, at(regions.area), 0),
        region=jnp.where(found, best, -1).astype(jnp.int32),
        valid=found,
    )


#: Config fields that only enter arithmetic: passed traced, so changing them never recompiles.
_TRACED_FIELDS = ("far_cut_m", "near_cut_m", "intensity_floor", "region_fraction", "gate_radius_m",
                  "echo_bearing_tol_rad", "echo_range_tol_m", "echo_source_fraction")


#: Config fields the jitted chain depends on statically (modes, kernel size, capacities).
_STATIC_FIELDS = ("median", "opening", "opening_radius_px", "max_regions", "label_max_iters", "min_region_px",
                  "labelling")


def _static_config(config: SonarProcessingConfig) -> SonarProcessingConfig:
    """The jit cache key: the defaults with only the static fields taken from ``config``
    (thresholds are traced; gating ages and the polar grid never enter the jitted chain)."""
    return dataclasses.replace(SonarProcessingConfig(), **{f: getattr(config, f) for f in _STATIC_FIELDS})


def _filter(polar, valid, bin_spacing_m, floats, config: SonarProcessingConfig):
    """Special threshold, median and opening: (filtered x, opened), both 0 outside valid."""
    x = jnp.where(valid, polar, 0.0).astype(jnp.float32)
    x = special_threshold(x, bin_spacing_m, far_cut_m=floats["far_cut_m"],
                          near_cut_m=floats["near_cut_m"], intensity_floor=floats["intensity_floor"])
    if config.median == "modified":
        x = modified_median3x3(x)
    elif config.median == "standard":
        x = median3x3(x)
    x = jnp.where(valid, x, 0.0)
    opened = open_disk(x, config.opening_radius_px, binary=config.opening == "binary")
    if config.opening == "binary":
        # A binary opening keeps the shape; the grouping threshold acts on the filtered grey
        # levels inside it.
        opened = opened * x
    return x, jnp.where(valid, opened, 0.0)


def _identify(regions, x, opened, bin_spacing_m, bearing0_rad, bearing_step_rad,
              gate_range_m, gate_bearing_rad, gate_valid, floats, config) -> ProcessedScans:
    target = identify_target(regions, bin_spacing_m, bearing0_rad, bearing_step_rad,
                             gate_range_m, gate_bearing_rad, gate_valid,
                             gate_radius_m=floats["gate_radius_m"],
                             echo_bearing_tol_rad=floats["echo_bearing_tol_rad"],
                             echo_range_tol_m=floats["echo_range_tol_m"],
                             echo_source_fraction=floats["echo_source_fraction"],
                             min_region_px=config.min_region_px)
    return ProcessedScans(target, regions, x, opened)


def _process(polar, valid, bin_spacing_m, bearing0_rad, bearing_step_rad,
             gate_range_m, gate_bearing_rad, gate_valid, floats, config: SonarProcessingConfig):
    x, opened = _filter(polar, valid, bin_spacing_m, floats, config)
    regions = group_regions(opened, valid, fraction=floats["region_fraction"],
                            max_regions=config.max_regions, max_iters=config.label_max_iters,
                            weights=x, labelling=config.labelling)
    return _identify(regions, x, opened, bin_spacing_m, bearing0_rad, bearing_step_rad,
                     gate_range_m, gate_bearing_rad, gate_valid, floats, config)


_process_jit = jax.jit(_process, static_argnames=("config",))


# The host-labelling chain in two programs around the host call. JAX's persistent
# compilation cache never stores a program holding a host callback, so the one-program
# chain above recompiles in every process; these two halves are stored and loaded. The
# numbers are the same: the host call is the same function pure_callback would run.
def _before_labels(polar, valid, bin_spacing_m, floats, config: SonarProcessingConfig):
    x, opened = _filter(polar, valid, bin_spacing_m, floats, config)
    img, w, mask = _region_inputs(opened, valid, x, floats["region_fraction"])
    return x, opened, img, w, mask


def _after_labels(host, x, opened, w, bin_spacing_m, bearing0_rad, bearing_step_rad,
                  gate_range_m, gate_bearing_rad, gate_valid, floats, config: SonarProcessingConfig):
    labels, a_k, top, *res = host
    regions = _assemble_regions(labels, a_k, top, a_k > 0, res, w)
    return _identify(regions, x, opened, bin_spacing_m, bearing0_rad, bearing_step_rad,
                     gate_range_m, gate_bearing_rad, gate_valid, floats, config)


# kept in the compiled-program cache when it is on (:mod:`fishtrack_jax.executables`)
_before_labels_jit = executables.persistent(jax.jit(_before_labels, static_argnames=("config",)),
                                            "sonar_before_labels")
_after_labels_jit = executables.persistent(jax.jit(_after_labels, static_argnames=("config",)),
                                           "sonar_after_labels")


def _process_host_labelling(polar, valid, spacing, b0, step, g0, g1, g2, floats,
                            config: SonarProcessingConfig) -> ProcessedScans:
    x, opened, img, w, mask = _before_labels_jit(polar, valid, spacing, floats, config=config)
    mask_h, w_h = np.asarray(mask), np.asarray(w)
    host = _host_regions(mask_h, w_h > 0, np.asarray(img), w_h, K=config.max_regions)
    host = tuple(np.asarray(a, s.dtype) for a, s in zip(host, _host_shapes(mask_h.shape,
                                                                            config.max_regions)))
    return _after_labels_jit(host, x, opened, w, spacing, b0, step, g0, g1, g2, floats,
                             config=config)


def process_scans(polar: Float[ArrayLike, "B H W"], valid: Bool[ArrayLike, "B H W"],
                  bin_spacing_m: Float[ArrayLike, " B"], bearing0_rad: Float[ArrayLike, " B"],
                  bearing_step_rad: Float[ArrayLike, " B"], config: SonarProcessingConfig | None = None,
                  *, gate_range_m: Float[ArrayLike, "B G"] | None = None,
                  gate_bearing_rad: Float[ArrayLike, "B G"] | None = None,
                  gate_valid: Bool[ArrayLike, "B G"] | None = None) -> ProcessedScans:
    """The whole §4.3.2 chain on a batch of scans, jit-compiled.

    The config's shape and mode fields are static; its thresholds are traced, so tuning them
    never recompiles.

    special threshold (eq. 4.3) → (modified) median (eq. 4.4) → opening, disk r = 3
    (eq. 4.5–4.7) → region grouping at 80 % of the maximum → target identification → range and
    bearing with variances (eq. 5.6–5.7).

    Args:
        polar: (B, H, W) float32 in [0, 1] (``fishtrack.sonar.scans_to_batch``).
        valid: (B, H, W) bool.
        bin_spacing_m, bearing0_rad, bearing_step_rad: (B,) the polar grid of each scan.
        config: :class:`~fishtrack.core.config.SonarProcessingConfig` (default thesis settings).
        gate_range_m, gate_bearing_rad, gate_valid: optional (B, G) gates.

    Returns:
        :class:`ProcessedScans` (target (B,), regions (B, K), filtered and opened images).

    Raises:
        ValueError: when shapes do not match, or only some of the gate arrays are given.
    """
    config = config or SonarProcessingConfig()
    polar = jnp.asarray(polar, jnp.float32)
    _check_batch(polar, "process_scans")
    valid = jnp.asarray(valid, bool)
    if valid.shape != polar.shape:
        raise ValueError(f"process_scans: valid {valid.shape} does not match polar {polar.shape}")
    B = polar.shape[0]
    vecs = [jnp.asarray(v, jnp.float32).reshape(-1) for v in (bin_spacing_m, bearing0_rad, bearing_step_rad)]
    for v in vecs:
        if v.shape != (B,):
            raise ValueError(f"process_scans: per-scan grid arrays must have shape ({B},), got {v.shape}")
    n_given = sum(a is not None for a in (gate_range_m, gate_bearing_rad, gate_valid))
    if n_given not in (0, 3):
        raise ValueError("process_scans: gate_range_m, gate_bearing_rad and gate_valid must be given together")
    if gate_range_m is None:
        gate_range_m = jnp.zeros((B, 1), jnp.float32)
        gate_bearing_rad = jnp.zeros((B, 1), jnp.float32)
        gate_valid = jnp.zeros((B, 1), bool)
    g = [jnp.asarray(gate_range_m, jnp.float32), jnp.asarray(gate_bearing_rad, jnp.float32),
         jnp.asarray(gate_valid, bool)]
    if g[0].ndim != 2 or g[0].shape[0] != B or g[1].shape != g[0].shape or g[2].shape != g[0].shape:
        raise ValueError(f"process_scans: gates must all be shaped ({B}, G), got "
                         f"{[tuple(a.shape) for a in g]}")
    floats = {f: jnp.float32(getattr(config, f)) for f in _TRACED_FIELDS if f != "far_cut_m"}
    floats["far_cut_m"] = jnp.float32(config.effective_far_cut_m())
    static = _static_config(config)
    if _use_host(static.labelling):
        return _process_host_labelling(polar, valid, *vecs, *g, floats, static)
    return _process_jit(polar, valid, *vecs, *g, floats, config=static)
