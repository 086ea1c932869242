"""Paper synthesis (:func:`paper_field`): eqs. (30)–(31), implemented as written:

    B⊥ = B0 (cos φ y_H + sin φ z_H)                                        (30)
    B∥ = −sign(((B⊥ × Ω) · x_B)) λ ‖(I − x_B x_Bᵀ) Ω‖ x_B                  (31)

with B⊥ and the sign evaluated at the frame time and B∥ held for the frame (Algorithm 1
computes both once per camera frame).  λ in T·s/rad.  ``smooth_width`` replaces sign by
tanh(sin γ / width), sin γ = (B⊥ × Ω)·x_B / (B0 ‖(I − x xᵀ)Ω‖), for gradients.  The
command is a :class:`~helixjax.fields.RotatingField` (axis x_B, parallel_T = B∥,
phase0 = φ_k − 2πf t_k), evaluated with ``field_at``.

Physics of (31): the torque m × B∥ x_B is ⊥ m and rotates with the magnet, and the
sign picks the half-turn in which it points along Ω.  Averaged over a turn (sign
evaluated continuously, magnet at the field phase) the steering torque is (2/π) λ m ‖Ω⊥‖
along Ω⊥, so the rate is Ω⊥ only for λ* = π / (2 m c⊥) (c⊥ the transverse rotational
mobility) — the paper's C = I assumption leaves this gain to tuning and ignores the
weight–rotation coupling Dᵀ F of eq. (3).


Units: T, s, rad, rad/s, A·m².  Per-swimmer functions (one point; vmapped by the rollout).
"""

from __future__ import annotations


import jax.numpy as jnp

from helixjax.fields import RotatingField, rotation_basis
from helixjax.rotations import cross, dot
from helixjax.swimmer import SwimmerParams

from .common import TWO_PI, magnet_rotation, mobility_blocks, normalize, safe_norm

__all__ = ["paper_parallel_field", "paper_field", "paper_gain_T_s_per_rad"]


def paper_parallel_field(x_B, B_perp_T, Omega_world_rad_s, lam_T_s_per_rad, smooth_width=None):
    """Scalar B∥ (T) of eq. (31): −sign((B⊥ × Ω)·x_B) λ ‖(I − x_B x_Bᵀ) Ω‖ (along x_B).

    ``smooth_width`` (dimensionless, e.g. 0.1): sign → tanh(sin γ / width), with
    sin γ = (B⊥ × Ω)·x_B / (|B⊥| ‖(I − x xᵀ)Ω‖).  NaN-free at Ω = 0 (B∥ = 0).
    """
    x = normalize(jnp.asarray(x_B))
    Om = jnp.asarray(Omega_world_rad_s)
    P = Om - dot(x, Om) * x
    mag = safe_norm(P)
    s = dot(cross(B_perp_T, Om), x)
    if smooth_width is None:
        sg = jnp.sign(s)
    else:
        scale = smooth_width * safe_norm(B_perp_T) * mag
        sg = jnp.tanh(s / jnp.where(scale > 0, scale, 1.0))
    return -sg * lam_T_s_per_rad * mag


def paper_field(x_B, freq_Hz, B0_T, Omega_world_rad_s, lam_T_s_per_rad, phase_rad, t_s=0.0, *,
                smooth_width=None) -> RotatingField:
    """Field program of eqs. (30)–(31) for the frame starting at ``t_s`` with phase ``phase_rad``.

    B⊥ (30) = B0 (cos φ y_H + sin φ z_H) with φ = ``phase_rad`` + 2πf (t − t_s); B∥ (31)
    evaluated at t = t_s (sign from B⊥(t_s)) and held.  Returns
    ``RotatingField(freq_Hz, B0_T, x_B, B∥, phase_rad − 2πf t_s)`` for ``field_at``.
    """
    x = normalize(jnp.asarray(x_B))
    e1, e2 = rotation_basis(x)
    B_perp = B0_T * (jnp.cos(phase_rad) * e1 + jnp.sin(phase_rad) * e2)
    Bpar = paper_parallel_field(x, B_perp, Omega_world_rad_s, lam_T_s_per_rad, smooth_width)
    f = jnp.asarray(freq_Hz, dtype=x.dtype)
    return RotatingField(f, jnp.asarray(B0_T, dtype=x.dtype) + 0.0 * f, x, Bpar,
                         phase_rad - TWO_PI * f * t_s)


def paper_gain_T_s_per_rad(params: SwimmerParams):
    """λ* = π / (2 |m| c_zM), c_zM = z_Mᵀ C z_M with z_M = x_B × m̂ (C_zz for the magnet along
    y_B): the gain of (31) that turns, on a turn average with continuous sign, into the
    commanded rate (weightless model).  B∥ x_B exerts the torque m × B∥ about z_M only (never
    about the moment), so the steering mobility is C's z_M entry; C_yy, which the field never
    drives and an identified model may hold far from the truth, does not enter."""
    _, _, C = mobility_blocks(params)
    Q, mabs = magnet_rotation(params)
    z = Q[:, 2]  # z_M in body coordinates
    c_z = jnp.einsum("i...,ij...,j...->...", z, C, z)
    return jnp.pi / (2.0 * mabs * c_z)

