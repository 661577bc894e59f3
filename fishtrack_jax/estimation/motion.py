"""Motion models of the fish relative to the vehicle (thesis §6.2's future work).

Both models are constant velocity (white acceleration) in their own coordinates; over an
interval Δt the exact discretisation of one axis with spectral density q is

    F = [[1, Δt], [0, 1]],   Q = q [[Δt³/3, Δt²/2], [Δt²/2, Δt]],

stacked as x = (position (3), velocity (3), s), where the seventh state s = log κ is the
log of the fish's size relative to the size prior (§5.4): the monocular feature-scaling range
(eq. 5.10) measures X_c/κ, so a fish larger than the prior looks nearer by the factor κ for the
whole dive. κ is constant (no process noise) with the prior's spread as its initial sd; the
sonar, where it overlaps the video, estimates it (the "external reference measurement" that fixes
the length scale, §5.3.2). Optionally the velocity decays with a time
constant τ (an integrated Ornstein–Uhlenbeck / Singer-type model: the vehicle follows the fish,
so their relative velocity does not persist for ever): dv = −v/τ dt + dW, with, for x = Δt/τ,

    F = [[1, Δt (1 − e^(−x))/x], [0, e^(−x)]],
    Q = q [[Δt³ G(x), Δt² H(x)], [Δt² H(x), Δt K(x)]],
    G = (x − 2(1 − e^(−x)) + (1 − e^(−2x))/2)/x³,  H = (1 − e^(−x))²/(2x²),
    K = (1 − e^(−2x))/(2x),

which tends to the constant-velocity model as τ → ∞ (``velocity_tau_s=None``, exact CV).

* ``"cv"``: x = (X_b, Y_b, Z_b, V_x, V_y, V_z), the fish position and velocity in the body
  frame (m, m/s), q per axis in m²/s³. The camera measures only bearings, and between sonar
  contacts the range is unobserved; an EKF in these Cartesian coordinates then gains spurious
  range information from re-linearising the projection (the classic bearings-only EKF
  problem) and grows overconfident along the viewing ray.
* ``"cv_image"``: x = (a, b, X′, ȧ, ḃ, Ẋ′, s) in the camera frame, a = Y_c/X_c and b = Z_c/X_c
  the normalised image coordinates, X′ = X_c/κ the forward distance in the monocular range's own
  length scale (modified-spherical / inverse-depth style), so X_c = κ X′. The pixel measurement
  is linear in (a, b) and the monocular range is X′ itself, so video updates invent neither
  range nor size information; only the sonar, which sees κ X′, informs κ. Process noise: q/X′²
  on a and b (a lateral acceleration q seen at the current distance), q on X′.
  In ``"cv"`` the monocular range is X_c e^(−s): without a sonar, re-linearising that product
  lets the filter drift s (a reason to prefer ``"cv_image"``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .frames import SensorGeometry

__all__ = ["STATE_DIM", "SCALE_INDEX", "MOTION_MODELS", "cv_transition", "cv_process_noise", "process_noise",
           "state_to_body", "initial_state_for"]

#: Length of the state vector (position-like (3), velocity-like (3), log fish-size scale).
STATE_DIM = 7
#: Index of the log fish-size scale s = log κ in the state.
SCALE_INDEX = 6
MOTION_MODELS = ("cv", "cv_image")
_MIN_FORWARD_M = 1e-2


#: Below this Δt/τ the decay factors use their Taylor series (no cancellation in float32).
_SERIES_X = 1e-2


def _decay_factors(dt, tau):
    # (F_pv/Δt, F_vv, G, H, K) of the module docstring; τ = None: the CV limits.
    one = jnp.ones_like(dt)
    if tau is None:
        return one, one, one / 3, one / 2, one
    x = dt / tau
    xs = jnp.where(x < _SERIES_X, 1.0, x)  # double-where: the exact branch never sees x ≈ 0
    em1, em2 = -jnp.expm1(-xs), -jnp.expm1(-2 * xs)
    exact = (em1 / xs, jnp.exp(-xs), (xs - 2 * em1 + em2 / 2) / xs ** 3, em1 ** 2 / (2 * xs ** 2),
             em2 / (2 * xs))
    # Taylor series to x⁴ (error below 1e-10 at the switch): float32-safe near x = 0.
    series = (1 - x / 2 + x ** 2 / 6 - x ** 3 / 24 + x ** 4 / 120, jnp.exp(-x),
              1 / 3 - x / 4 + 7 * x ** 2 / 60 - x ** 3 / 24 + 31 * x ** 4 / 2520,
              0.5 - x / 2 + 7 * x ** 2 / 24 - x ** 3 / 8 + 31 * x ** 4 / 720,
              1 - x + 2 * x ** 2 / 3 - x ** 3 / 3 + 2 * x ** 4 / 15)
    return tuple(jnp.where(x < _SERIES_X, s, e) for s, e in zip(series, exact))


def cv_transition(dt, tau=None):
    """F(Δt), (7, 7); ``tau`` the velocity time constant in s (None: constant velocity)."""
    dt = jnp.asarray(dt)
    fpv, fvv, _, _, _ = _decay_factors(dt, tau)
    eye = jnp.eye(3, dtype=dt.dtype)
    zero = jnp.zeros((3, 3), dt.dtype)
    return _with_scale(jnp.block([[eye, dt * fpv * eye], [zero, fvv * eye]]), 1.0)


def _with_scale(m6, corner):
    # Append the (constant) log-size state as a seventh row and column.
    out = jnp.zeros((STATE_DIM, STATE_DIM), m6.dtype).at[:6, :6].set(m6)
    return out.at[SCALE_INDEX, SCALE_INDEX].set(corner)


def cv_process_noise(dt, q, tau=None):
    """Q(Δt), (7, 7); q a scalar or a (3,) per-axis vector (m²/s³), ``tau`` as above."""
    dt = jnp.asarray(dt)
    _, _, g, h, k = _decay_factors(dt, tau)
    qd = jnp.diag(jnp.broadcast_to(jnp.asarray(q, dt.dtype), (3,)))
    return _with_scale(jnp.block([[dt ** 3 * g * qd, dt ** 2 * h * qd], [dt ** 2 * h * qd, dt * k * qd]]), 0.0)


def process_noise(dt, q, x, model: str, tau=None):
    """Q(Δt) of ``model`` at state x (the image model's q/X_c² depends on the estimate)."""
    if model == "cv":
        return cv_process_noise(dt, q, tau)
    xc = jnp.maximum(x[2], _MIN_FORWARD_M)
    return cv_process_noise(dt, jnp.stack([q / xc ** 2, q / xc ** 2, q]), tau)


def state_to_body(x, g: SensorGeometry, model: str):
    """(p_b (3,), v_b (3,)): the fish position and velocity in the body frame for a state."""
    if model == "cv":
        return x[:3], x[3:6]

    scale = jnp.exp(x[SCALE_INDEX])

    def pos(s):
        p_c = scale * s[2] * jnp.stack([jnp.ones((), s.dtype), s[0], s[1]])
        return g.camera.R @ p_c + g.camera.T

    p, v = jax.jvp(pos, (x[:3],), (x[3:6],))
    return p, v


def initial_state_for(g: SensorGeometry, config, model: str):
    """x0, P0 for ``model`` from a ``FusionConfig`` (fish ``initial_range_m`` ahead, at rest)."""
    dtype = g.focal_px.dtype
    r0 = config.initial_range_m
    psd, vsd = config.initial_position_sd_m, config.initial_velocity_sd_mps
    if model == "cv":
        p0 = g.camera.R @ jnp.asarray([r0, 0.0, 0.0], dtype) + g.camera.T
        x0 = jnp.concatenate([p0, jnp.zeros(4, dtype)])
        sd = jnp.asarray([psd] * 3 + [vsd] * 3 + [config.mono_scale_sd], dtype)
    else:
        x0 = jnp.asarray([0.0, 0.0, r0, 0.0, 0.0, 0.0, 0.0], dtype)
        sd = jnp.asarray([psd / r0, psd / r0, psd, vsd / r0, vsd / r0, vsd, config.mono_scale_sd], dtype)
    return x0, jnp.diag(sd ** 2)
