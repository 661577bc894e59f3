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
  on a and b (a lateral acceleration q seen at the current distance), r·q on X′ (r =
  ``FusionConfig.accel_psd_forward_ratio``, default 1: the fish's range changes faster than
  its bearing, as the vehicle steers to keep it in view).
  In ``"cv"`` the monocular range is X_c e^(−s): without a sonar, re-linearising that product
  lets the filter drift s (a reason to prefer ``"cv_image"``).
* ``"ct"``: nearly-constant (coordinated) turn, x = (X_b, Y_b, Z_b, V_x, V_y, V_z, s, ω) in the
  body frame, ω the turn rate of the horizontal velocity (rad/s, + towards starboard, i.e. about
  the body's Z-down axis). With λ = iω − 1/τ (1/τ = 0 without decay) and the horizontal
  velocity as the complex number c = V_x + iV_y, over Δt:

      c′ = e^(λΔt) c,   (X, Y)′ = (X, Y) + [(e^(λΔt) − 1)/λ] c,   Z, V_z: as ``"cv"``,  ω′ = ω,

  which is ``"cv"`` at ω = 0 (the classic CT model of Bar-Shalom, Li & Kirubarajan §11.7 for
  τ = ∞). The transition is nonlinear in (V, ω); the EKF linearises it with ``jax.jacfwd``.
  Process noise: the white-acceleration Q of ``"cv"`` on (p, v) (the usual approximation, which
  ignores how the turn rotates the noise within one step) and a random walk q_ω Δt on ω.

Correlated measurement errors (optional bias states, ``StateLayout``): the video path's errors
are not white (a centroid offset that lasts seconds, a tail-length error that follows the
pose). Each can be modelled as a first-order Gauss–Markov (AR(1) in discrete time) state b with
time constant τ_b and stationary variance σ_b²: b′ = e^(−Δt/τ_b) b, Q_b = σ_b²(1 − e^(−2Δt/τ_b)).
``pixel_bias`` adds b_u, b_v (px, added to the predicted pixel), ``mono_bias`` adds b_m (the log
of a multiplicative error of the monocular range, D = X_c e^(−s − b_m)). τ_b and σ_b² are
``FusionParams`` (fitted by the likelihood); the filter starts the biases at 0 with their
stationary variance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .frames import SensorGeometry

__all__ = ["STATE_DIM", "SCALE_INDEX", "TURN_INDEX", "MOTION_MODELS", "StateLayout", "state_layout",
           "cv_transition", "cv_process_noise", "ct_transition", "transition", "process_noise",
           "bias_transition", "state_to_body", "initial_state_for"]

#: Length of the base state vector (position-like (3), velocity-like (3), log fish-size scale);
#: ``"ct"`` and the bias states append to it (``StateLayout.dim``).
STATE_DIM = 7
#: Index of the log fish-size scale s = log κ in the state.
SCALE_INDEX = 6
#: Index of the turn rate ω in a ``"ct"`` state.
TURN_INDEX = 7
MOTION_MODELS = ("cv", "cv_image", "ct")
#: Models whose state is the body-frame position and velocity.
_CARTESIAN = ("cv", "ct")


class StateLayout(NamedTuple):
    """Where each part of the state lives (static: hashable, for jit).

    Attributes:
        model: the motion model.
        dim: the state length.
        turn: index of ω (``"ct"``), −1 if absent.
        bias_u, bias_v: indices of the pixel biases b_u, b_v (px), −1 if absent.
        bias_m: index of the monocular log-range bias b_m, −1 if absent.
    """

    model: str
    dim: int
    turn: int
    bias_u: int
    bias_v: int
    bias_m: int


def state_layout(model: str, pixel_bias: bool = False, mono_bias: bool = False) -> StateLayout:
    """The ``StateLayout`` of a motion model with the chosen bias states.

    Raises:
        ValueError: on an unknown model.
    """
    if model not in MOTION_MODELS:
        raise ValueError(f"motion model must be one of {MOTION_MODELS}, got {model!r}")
    n = STATE_DIM
    turn = -1
    if model == "ct":
        turn, n = n, n + 1
    bu = bv = bm = -1
    if pixel_bias:
        bu, bv, n = n, n + 1, n + 2
    if mono_bias:
        bm, n = n, n + 1
    return StateLayout(model, n, turn, bu, bv, bm)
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


#: Below this |ωΔt| (and without decay) (e^(λΔt) − 1)/λ uses its Taylor series.
_SERIES_WT = 1e-3


def _turn_integral(dt, w, tau):
    # (Re, Im) of (e^(λΔt) − 1)/λ, λ = iω − 1/τ, and of e^(λΔt), in real arithmetic.
    wt = w * dt
    cs, sn = jnp.cos(wt), jnp.sin(wt)
    if tau is None:
        small = jnp.abs(wt) < _SERIES_WT
        ws = jnp.where(small, 1.0, w)  # double-where: the exact branch never divides by ω ≈ 0
        wts = ws * dt
        exact = (jnp.sin(wts) / ws, 2 * jnp.sin(wts / 2) ** 2 / ws)
        series = (dt * (1 - wt ** 2 / 6 + wt ** 4 / 120), dt * (wt / 2 - wt ** 3 / 24))
        a_re, a_im = (jnp.where(small, s_, e_) for s_, e_ in zip(series, exact))
        return a_re, a_im, cs, sn
    e = jnp.exp(-dt / tau)
    # a = e cos ωΔt − 1 without cancellation; c = −1/τ, d = ω; (a + ib)/(c + id).
    a = jnp.expm1(-dt / tau) * cs - 2 * jnp.sin(wt / 2) ** 2
    b = e * sn
    c = -1.0 / tau
    den = c ** 2 + w ** 2
    return (a * c + b * w) / den, (b * c - a * w) / den, e * cs, e * sn


def ct_transition(x, dt, tau=None):
    """The coordinated-turn prediction f(x) of the position, velocity and ω part of a ``"ct"``
    state (the first 8 entries; the rest is returned unchanged)."""
    w = x[TURN_INDEX]
    a_re, a_im, e_re, e_im = _turn_integral(dt, w, tau)
    vx, vy, vz = x[3], x[4], x[5]
    fpv_z, fvv_z, _, _, _ = _decay_factors(dt, tau)
    px = x[0] + a_re * vx - a_im * vy
    py = x[1] + a_im * vx + a_re * vy
    pz = x[2] + dt * fpv_z * vz
    return x.at[:6].set(jnp.stack([px, py, pz, e_re * vx - e_im * vy, e_im * vx + e_re * vy, fvv_z * vz]))


def bias_transition(dt, tau_b):
    """e^(−Δt/τ_b), the one-step decay of a Gauss–Markov bias."""
    return jnp.exp(-dt / tau_b)


def transition(x, dt, layout: StateLayout, params=None, tau=None):
    """(f(x), F): the predicted state and the transition's Jacobian at x.

    Linear models give F x and F; ``"ct"`` gives the coordinated-turn prediction and its
    Jacobian by ``jax.jacfwd``. Bias states decay with their τ_b (``params``: ``FusionParams``).
    """
    dtype = x.dtype
    n = layout.dim
    if layout.model == "ct":
        F = jax.jacfwd(ct_transition)(x[:8], dt, tau)
        F = jnp.zeros((n, n), dtype).at[:8, :8].set(F)
        xp = ct_transition(x[:8], dt, tau)
    else:
        F = jnp.zeros((n, n), dtype).at[:STATE_DIM, :STATE_DIM].set(cv_transition(dt, tau).astype(dtype))
        xp = None
    for idx, _, tau_b in _bias_terms(layout, params):
        F = F.at[idx, idx].set(bias_transition(dt, tau_b))
    k = STATE_DIM if xp is None else xp.shape[0]
    base = F[:k, :k] @ x[:k] if xp is None else xp
    if n == k:
        return base, F
    return jnp.concatenate([base, F[k:, k:] @ x[k:]]), F


def _bias_terms(layout: StateLayout, params):
    out = []
    if layout.bias_u >= 0:
        out += [(layout.bias_u, params.pixel_bias_var_u, params.pixel_bias_tau),
                (layout.bias_v, params.pixel_bias_var_v, params.pixel_bias_tau)]
    if layout.bias_m >= 0:
        out.append((layout.bias_m, params.mono_bias_var, params.mono_bias_tau))
    return out


def process_noise(dt, q, x, model, tau=None, params=None):
    """Q(Δt) of ``model`` (a name or a ``StateLayout``) at state x (the image model's q/X_c²
    depends on the estimate); with a layout, ω's random walk (``params.turn_rate_psd``) and the
    bias states' Q_b = σ_b²(1 − e^(−2Δt/τ_b)) are included."""
    layout = model if isinstance(model, StateLayout) else None
    name = layout.model if layout is not None else model
    if name in _CARTESIAN:
        q7 = cv_process_noise(dt, q, tau)
    else:
        xc = jnp.maximum(x[2], _MIN_FORWARD_M)
        # the forward axis's own q (``FusionParams.accel_forward_ratio`` × q; issue 12, round 13)
        q_fwd = q * (params.accel_forward_ratio if params is not None else 1.0)
        q7 = cv_process_noise(dt, jnp.stack([q / xc ** 2, q / xc ** 2, q_fwd]), tau)
    if layout is None or layout.dim == STATE_DIM:
        return q7
    out = jnp.zeros((layout.dim, layout.dim), q7.dtype).at[:STATE_DIM, :STATE_DIM].set(q7)
    if layout.turn >= 0:
        out = out.at[layout.turn, layout.turn].set(params.turn_rate_psd * dt)
    for idx, var, tau_b in _bias_terms(layout, params):
        out = out.at[idx, idx].set(var * -jnp.expm1(-2 * dt / tau_b))
    return out


def state_to_body(x, g: SensorGeometry, model: str):
    """(p_b (3,), v_b (3,)): the fish position and velocity in the body frame for a state."""
    if model in _CARTESIAN:
        return x[:3], x[3:6]

    scale = jnp.exp(x[SCALE_INDEX])

    def pos(s):
        p_c = scale * s[2] * jnp.stack([jnp.ones((), s.dtype), s[0], s[1]])
        return g.camera.R @ p_c + g.camera.T

    p, v = jax.jvp(pos, (x[:3],), (x[3:6],))
    return p, v


def initial_state_for(g: SensorGeometry, config, model: str):
    """x0, P0 for ``model`` from a ``FusionConfig`` (fish ``initial_range_m`` ahead, at rest;
    ω = 0 with sd ``initial_turn_rate_sd_radps``; biases 0 with their stationary sds when the
    config's ``pixel_bias`` / ``mono_bias`` are on)."""
    dtype = g.focal_px.dtype
    r0 = config.initial_range_m
    psd, vsd = config.initial_position_sd_m, config.initial_velocity_sd_mps
    layout = state_layout(model, getattr(config, "pixel_bias", False), getattr(config, "mono_bias", False))
    if model in _CARTESIAN:
        p0 = g.camera.R @ jnp.asarray([r0, 0.0, 0.0], dtype) + g.camera.T
        x0 = jnp.concatenate([p0, jnp.zeros(4, dtype)])
        sd = [psd] * 3 + [vsd] * 3 + [config.mono_scale_sd]
    else:
        x0 = jnp.asarray([0.0, 0.0, r0, 0.0, 0.0, 0.0, 0.0], dtype)
        sd = [psd / r0, psd / r0, psd, vsd / r0, vsd / r0, vsd, config.mono_scale_sd]
    if layout.turn >= 0:
        sd.append(config.initial_turn_rate_sd_radps)
    if layout.bias_u >= 0:
        sd += [config.pixel_bias_sd_u_px, config.pixel_bias_sd_v_px]
    if layout.bias_m >= 0:
        sd.append(config.mono_bias_sd)
    x0 = jnp.concatenate([x0, jnp.zeros(layout.dim - STATE_DIM, dtype)])
    return x0, jnp.diag(jnp.asarray(sd, dtype) ** 2)
