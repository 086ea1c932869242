"""Open-loop baseline (paper §5.5): the field program computed once from the reference path.

Without feedback the coils play a precomputed :class:`~helixjax.fields.FieldTable`: a
rotating field (amplitude B0, frequency f(t) from a velocity profile, no B∥) whose rotation
axis n(t) is the path tangent at the *planned* arc length s(t), tilted by the
compensation angles (δθi up, δθd to the left), so that the swimmer's velocity — δθi below
and δθd to the right of its axis (``heading.disturbance_direction``) — points along the
path:

    n(t) = axis_from_disturbance(x_F(s(t)), δθd, δθi)         (heading.py)
    ṡ = max(0, v_nom(f(t), n(t)) · x_F(s(t))),  s(0) = s0,  s ≤ L

Nominal model of the speed (documented assumption; the roll-averaged held-axis spin model of
``helixjax.presets``): the swimmer spins synchronously about n at 2πf and its velocity is

    v_nom = v_p n + [a′_∥ n nᵀ + a′_⊥ (I − n nᵀ)] F,   v_p = 2πf (D C⁻¹)_xx,
    A′ = A − D C⁻¹ Dᵀ,  a′_∥ = A′_xx,  a′_⊥ = (A′_yy + A′_zz)/2,  F = −W ẑ + F_dist

(for a horizontal path at the hold inclination this is ``PresetInfo.hold_speed_m_s``).
Neglected: the axis offset that the weight–rotation coupling Dᵀ F and the c13 coupling give
the swimmer relative to the field axis, gradients, walls — exactly the modelling errors
the closed loop corrects and that make the open loop drift (§5.5, Fig. 12).

δθi defaults to ``presets.hold_inclination_rad(params, f)`` at each knot's frequency.
s(t) is integrated by the explicit midpoint rule on the knots (spacing ``dt_s``).  The
program is built in jnp (same phase rule as ``fields.field_table``: trapezoid integral of
the piecewise-linear frequency), so it is jit- and grad-safe in the model parameters.
Units: m, s, Hz, T, rad.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.fields import FieldTable
from helixjax.heading import axis_from_disturbance
from helixjax.paths import frame_at, length_m
from helixjax.presets import held_spin_terms, hold_inclination_rad
from helixjax.swimmer import SwimmerParams

from .actuation.profiles import ConstantProfile, FrequencyLimits, RectangularProfile, SineSumProfile, frequency_at

__all__ = ["OpenLoopPlan", "nominal_velocity", "open_loop_program", "program_axis"]


class OpenLoopPlan(NamedTuple):
    """The precomputed program and the nominal motion it was planned for (knot axis first)."""
    program: FieldTable  # play with field_at / rollout(command=program)
    t_s: jnp.ndarray  # (K,)
    s_m: jnp.ndarray  # (K,) planned arc length
    freq_Hz: jnp.ndarray  # (K,)
    axis: jnp.ndarray  # (3, K) field rotation axis (unit)
    speed_m_s: jnp.ndarray  # (K,) planned ṡ
    delta_theta_i_rad: jnp.ndarray  # (K,) tilt used


def nominal_velocity(params: SwimmerParams, freq_Hz, axis):
    """Roll-averaged velocity (m/s, world (3,)) spinning synchronously about unit ``axis``
    at ``freq_Hz`` under the net weight and the constant disturbance force (module docstring)."""
    k, apar, aper = held_spin_terms(params)
    n = axis / jnp.sqrt(jnp.sum(axis * axis))
    F = jnp.asarray(params.disturbance_force_N) - jnp.asarray(params.net_weight_N) * jnp.array([0.0, 0.0, 1.0])
    Fn = jnp.dot(F, n)
    return 2.0 * jnp.pi * freq_Hz * k * n + apar * Fn * n + aper * (F - Fn * n)


def _as_profile(profile_or_freq):
    if isinstance(profile_or_freq, (ConstantProfile, RectangularProfile, SineSumProfile)):
        return profile_or_freq
    f = np.asarray(profile_or_freq, dtype=float)
    if f.ndim != 0 or not np.isfinite(f) or f <= 0:
        raise ValueError(f"profile must be a frequency profile or a scalar frequency > 0 Hz; got {profile_or_freq!r}")
    return ConstantProfile(jnp.asarray(float(f)), FrequencyLimits(0.0, math.inf, math.inf, 0.0))


def program_axis(path, s_m, delta_theta_d_rad, delta_theta_i_rad):
    """Field axis at arc length ``s_m``: the tangent x_F tilted by (δθd, δθi) (heading.py)."""
    return axis_from_disturbance(frame_at(path, s_m).x_F, delta_theta_d_rad, delta_theta_i_rad)


def open_loop_program(path, params: SwimmerParams, B0_T, profile, duration_s, *, dt_s=0.04, s0_m=0.0,
                      delta_theta_i_rad=None, delta_theta_d_rad=0.0, phase0_rad=0.0) -> OpenLoopPlan:
    """Plan the open-loop field program over ``duration_s`` (module docstring).

    ``path``: a ``helixjax.paths`` path (``frame_at``, ``length_m``).  ``profile``: a
    frequency profile (``profiles``) or a scalar frequency (Hz).  ``dt_s``: knot spacing
    (static).  ``delta_theta_i_rad``: None → hold inclination at each knot frequency.
    """
    if not (float(duration_s) > 0 and float(dt_s) > 0):
        raise ValueError(f"duration_s and dt_s must be > 0; got {duration_s!r}, {dt_s!r}")
    n = int(math.ceil(float(duration_s) / float(dt_s))) + 1
    prof = _as_profile(profile)
    di = None if delta_theta_i_rad is None else jnp.asarray(delta_theta_i_rad, dtype=float)
    plan = _plan(path, params, jnp.asarray(B0_T, dtype=float), prof, jnp.asarray(s0_m, dtype=float), di,
                 jnp.asarray(delta_theta_d_rad, dtype=float), jnp.asarray(phase0_rad, dtype=float), n=n, dt=float(dt_s))
    if not isinstance(plan.s_m, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(plan.delta_theta_i_rad))):
        raise ValueError("open_loop_program: no hold inclination exists at some profile frequency (below "
                         "presets.min_hold_frequency_Hz); raise the frequency or give delta_theta_i_rad")
    return plan


@partial(jax.jit, static_argnames=("n", "dt"))
def _plan(path, params, B0_T, profile, s0, delta_i, dd, phase0_rad, *, n, dt):
    t = dt * jnp.arange(n, dtype=B0_T.dtype)
    L = length_m(path)

    def freq_fn(tt):
        return frequency_at(profile, tt)

    def tilt(f):
        if delta_i is None:
            return _hold_inclination_nan(params, f)
        return delta_i + 0.0 * f

    def axis_at(s, f):
        return axis_from_disturbance(frame_at(path, s).x_F, dd, tilt(f))

    def sdot(s, tt):
        f = freq_fn(tt)
        v = nominal_velocity(params, f, axis_at(s, f))
        return jnp.maximum(jnp.dot(v, frame_at(path, s).x_F), 0.0)

    def step(s, tt):
        s_mid = jnp.minimum(s + 0.5 * dt * sdot(s, tt), L)
        s_new = jnp.minimum(s + dt * sdot(s_mid, tt + 0.5 * dt), L)
        return s_new, s

    _, s = jax.lax.scan(step, s0, t)
    f = freq_fn(t)
    di = jax.vmap(tilt)(f)
    axis = jax.vmap(lambda si, fi: axis_at(si, fi), out_axes=1)(s, f)
    speed = jax.vmap(sdot)(s, t)
    phase = phase0_rad + jnp.concatenate([jnp.zeros(1, t.dtype), jnp.cumsum(jnp.pi * (f[1:] + f[:-1]) * dt)])
    B0 = B0_T + 0.0 * f
    program = FieldTable(t, f, B0, axis, jnp.zeros_like(f), phase)
    return OpenLoopPlan(program, t, s, f, axis, speed, di)


def _hold_inclination_nan(params, f):
    """presets.hold_inclination_rad, NaN (not an error) where no inclination holds (traced use)."""
    return hold_inclination_rad(params, f)
