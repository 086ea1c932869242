"""What both field syntheses share: the field phase carried across frames, a smooth sign.

The *field phase* φ is the angle of the rotating part of the field in the heading basis
(y_H, z_H) of x_B (:func:`helixjax.fields.rotation_basis`); it advances by 2πf per second and
is kept continuous across frames in the controller memory.  Units: rad, Hz, s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from helixjax.rotations import dot
from helixjax.swimmer import SwimmerParams, mobility_at
from helixjax.floats import as_float, tiny

__all__ = ["SynthesisState", "init_synthesis", "advance_phase", "smooth_sign", "normalize", "safe_norm",
           "mobility_blocks", "magnet_rotation", "TWO_PI", "COS_MIN"]

TWO_PI = 2.0 * jnp.pi
COS_MIN = 0.1  # clamp of cos θi in the heading-roll term tan θi (|θi| ≤ 84°)


class SynthesisState(NamedTuple):
    """Controller memory of the synthesis: the field phase φ at the next frame start (rad)."""

    phase_rad: jnp.ndarray


def init_synthesis(phase_rad=0.0) -> SynthesisState:
    return SynthesisState(as_float(phase_rad))


def advance_phase(phase_rad, freq_Hz, dt_s):
    """φ + 2π f dt, wrapped to [0, 2π) (continuous field across frames)."""
    ph = phase_rad + TWO_PI * freq_Hz * dt_s
    return ph - TWO_PI * jnp.floor(ph / TWO_PI)


def smooth_sign(x, width):
    """tanh(x / width): a differentiable sign (width > 0, same units as x)."""
    return jnp.tanh(x / width)


def normalize(v):
    """v / |v| (v ≠ 0)."""
    return v / jnp.sqrt(dot(v, v))


def safe_norm(v):
    """|v|, 0 with a zero gradient at v = 0."""
    n2 = dot(v, v)
    ok = n2 > tiny(n2, 1e-200)
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


def mobility_blocks(params: SwimmerParams):
    """(A, D, C): the translational, coupling and rotational 3 × 3 blocks of the mobility at the
    swimmer's viscosity (eq. 3)."""
    M = mobility_at(params)
    return M[:3, :3], M[:3, 3:], M[3:, 3:]


def magnet_rotation(params: SwimmerParams):
    """(Q, |m|): Q (3, 3) has as columns the magnet-frame axes (x_B, m̂, z_M = x_B × m̂) in body
    coordinates (the moment ⊥ x_B), |m| in A·m².  The field's torque m × B lies in the x_B–z_M
    plane: z_M is the steering-torque axis, m̂ the direction it never drives."""
    m = jnp.asarray(params.moment_body_A_m2)
    mabs = jnp.sqrt(dot(m, m))
    cb, sb = m[1] / mabs, m[2] / mabs
    one, zero = jnp.ones_like(cb), jnp.zeros_like(cb)
    Q = jnp.stack([jnp.stack([one, zero, zero]), jnp.stack([zero, cb, sb]), jnp.stack([zero, -sb, cb])], axis=1)
    return Q, mabs
