"""Path-following error state q = (s, d_y, θde, d_z, θie) and its kinematics (eq. 9, corrected).

Conventions (docs/architecture.md, docs/derivations.md): world z up; the path frame F
(x_F, y_F, z_F) at arc length s has Darboux vector ω_F = (τ, ω_y, c) per metre in F
coordinates (Frenet: ω_y = 0); H is the non-rolling heading frame and x_d the direction
of the total velocity (``helixjax.heading``).

Error state (eq. 6, as defined here)::

    p = r(s) + d_y y_F + d_z z_F          (s: closest point, (p − r)·x_F = 0)
    x_d = cos θie cos θde x_F + cos θie sin θde y_F + sin θie z_F

so θde is the direction error to the left of x_F (towards y_F) and θie the inclination
error *above* the x_F–y_F plane (towards z_F).

Kinematic model: the swimmer moves with total velocity v along x_d (ṗ = v x_d); the
axis turns with the world angular velocity ω = Ω_y y_H + Ω_z z_H (+ any roll about
x_B, which does not move x_B); δd, δi may vary in time.  Corrected eq. 9::

    ṡ    = v cθie cθde / (1 − c d_y + ω_y d_z)
    ḋ_y  = v cθie sθde + τ d_z ṡ
    ḋ_z  = v sθie − τ d_y ṡ
    θ̇ie = −ω_D·e_de − ṡ (τ sθde − ω_y cθde)
    θ̇de = ω_D·e_ie / cθie − ṡ (c − tθie (τ cθde + ω_y sθde))

with e_de = −sθde x_F + cθde y_F, e_ie = −sθie cθde x_F − sθie sθde y_F + cθie z_F
(the unit vectors along ∂x_d/∂θde / cθie and ∂x_d/∂θie) and ω_D the angular velocity
of the disturbance frame::

    ω_D = (Ω_z tan θi + δ̇i sδd) x_H + (Ω_y + δ̇i cδd) y_H + (Ω_z − δ̇d) z_H

(θi the inclination of the axis x_B in the world; x_B is recovered from x_d and δ).
The rotational part is affine in the steering rates: (θ̇de, θ̇ie) = M (Ω_y, Ω_z) + b,
see :func:`steering_map`.  Singular at 1 − c d_y + ω_y d_z = 0 and θie = ±π/2.

:func:`paper_eq9` is eq. 9 exactly as printed, for comparison only.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from . import heading
from .rotations import dot
from .floats import tiny as guard

__all__ = [
    "ErrorState",
    "errors_from_pose",
    "direction_in_path_frame",
    "disturbance_direction_from_errors",
    "steering_map",
    "error_rates",
    "paper_eq9",
]


class ErrorState(NamedTuple):
    """q = (s, d_y, θde, d_z, θie): s, d_y, d_z in m; θde, θie in rad.

    The same NamedTuple holds the rates q̇ (m/s, rad/s) returned by :func:`error_rates`.
    """

    s: jnp.ndarray
    d_y: jnp.ndarray
    theta_de: jnp.ndarray
    d_z: jnp.ndarray
    theta_ie: jnp.ndarray


def _safe_atan2(y, x):
    """atan2 with a finite gradient at (0, 0) (value 0 there)."""
    tiny = (x * x + y * y) < guard(x)
    return jnp.where(tiny, 0.0, jnp.arctan2(jnp.where(tiny, 0.0, y), jnp.where(tiny, 1.0, x)))


def _safe_hypot(a, b):
    n2 = a * a + b * b
    tiny = n2 < guard(n2)
    return jnp.where(tiny, 0.0, jnp.sqrt(jnp.where(tiny, 1.0, n2)))


def errors_from_pose(frame, s_m, p_m, x_B, delta_theta_d_rad=0.0, delta_theta_i_rad=0.0) -> ErrorState:
    """Error state of a swimmer at ``p_m`` with axis ``x_B`` against the path frame at ``s_m``.

    ``frame`` is a ``paths.PathFrame`` (or anything with ``point, x_F, y_F, z_F``) at the
    projection ``s_m`` of ``p_m``.  d_y = (p − r)·y_F, d_z = (p − r)·z_F,
    θde = atan2(x_d·y_F, x_d·x_F), θie = atan2(x_d·z_F, |x_d projected on x_F, y_F|)
    (= asin(x_d·z_F), with a finite gradient everywhere but x_d ∥ z_F).
    """
    p = jnp.asarray(p_m)
    rel = p - frame.point
    x_d = heading.disturbance_direction(x_B, delta_theta_d_rad, delta_theta_i_rad)
    ux, uy, uz = dot(x_d, frame.x_F), dot(x_d, frame.y_F), dot(x_d, frame.z_F)
    theta_de = _safe_atan2(uy, ux)
    theta_ie = jnp.arctan2(uz, _safe_hypot(ux, uy))
    return ErrorState(
        jnp.asarray(s_m, dtype=rel.dtype),
        dot(rel, frame.y_F),
        theta_de,
        dot(rel, frame.z_F),
        theta_ie,
    )


def direction_in_path_frame(theta_de_rad, theta_ie_rad):
    """x_d in F coordinates: (cθie cθde, cθie sθde, sθie)."""
    ci = jnp.cos(theta_ie_rad)
    return jnp.stack([ci * jnp.cos(theta_de_rad), ci * jnp.sin(theta_de_rad), jnp.sin(theta_ie_rad)])


def disturbance_direction_from_errors(frame, q: ErrorState):
    """x_d in world coordinates from the orientation errors and the path frame."""
    u = direction_in_path_frame(q.theta_de, q.theta_ie)
    return u[0] * frame.x_F + u[1] * frame.y_F + u[2] * frame.z_F


def _translation(q, frame, v_m_s):
    c, tau, wy = frame.curvature_per_m, frame.torsion_per_m, frame.omega_y_per_m
    cde, sde = jnp.cos(q.theta_de), jnp.sin(q.theta_de)
    cie, sie = jnp.cos(q.theta_ie), jnp.sin(q.theta_ie)
    s_dot = v_m_s * cie * cde / (1.0 - c * q.d_y + wy * q.d_z)
    d_y_dot = v_m_s * cie * sde + tau * q.d_z * s_dot
    d_z_dot = v_m_s * sie - tau * q.d_y * s_dot
    return s_dot, d_y_dot, d_z_dot


def steering_map(
    q: ErrorState,
    frame,
    v_m_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
):
    """Affine map of the steering rates: ``(θ̇de, θ̇ie) = M @ (Ω_y, Ω_z) + b``.

    Returns ``(M, b)`` with M of shape (2, 2) (rows θ̇de, θ̇ie; columns Ω_y, Ω_z) and b
    of shape (2,) (the δ̇ and path terms).  A controller inverts M to get (Ω_y, Ω_z).
    """
    x_d = disturbance_direction_from_errors(frame, q)
    x_B = heading.axis_from_disturbance(x_d, delta_theta_d_rad, delta_theta_i_rad)
    H = heading.heading_frame(x_B)
    tan_i = heading.tan_inclination(H.x_H)

    cde, sde = jnp.cos(q.theta_de), jnp.sin(q.theta_de)
    cie, sie = jnp.cos(q.theta_ie), jnp.sin(q.theta_ie)
    e_de = -sde * frame.x_F + cde * frame.y_F
    e_ie = -sie * cde * frame.x_F - sie * sde * frame.y_F + cie * frame.z_F

    # ω_D = Ω_y g_y + Ω_z g_z + ω_δ
    g_y = H.y_H
    g_z = tan_i * H.x_H + H.z_H
    sd, cd = jnp.sin(delta_theta_d_rad), jnp.cos(delta_theta_d_rad)
    w_delta = -delta_theta_d_rate_rad_s * H.z_H + delta_theta_i_rate_rad_s * (sd * H.x_H + cd * H.y_H)

    s_dot, _, _ = _translation(q, frame, v_m_s)
    c, tau, wy = frame.curvature_per_m, frame.torsion_per_m, frame.omega_y_per_m
    path_de = -s_dot * (c - (sie / cie) * (tau * cde + wy * sde))
    path_ie = -s_dot * (tau * sde - wy * cde)

    M = jnp.stack(
        [
            jnp.stack([dot(g_y, e_ie) / cie, dot(g_z, e_ie) / cie]),
            jnp.stack([-dot(g_y, e_de), -dot(g_z, e_de)]),
        ]
    )
    b = jnp.stack([dot(w_delta, e_ie) / cie + path_de, -dot(w_delta, e_de) + path_ie])
    return M, b


def error_rates(
    q: ErrorState,
    frame,
    v_m_s,
    Omega_y_rad_s,
    Omega_z_rad_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
) -> ErrorState:
    """q̇ of the corrected eq. 9 (see the module docstring) for the frame at q.s.

    v_m_s: total speed along x_d; Ω_y, Ω_z: heading-frame steering rates (rad/s);
    δd, δi and their rates.  ``frame`` is the PathFrame at ``q.s`` (uses ``x_F, y_F,
    z_F, curvature_per_m, torsion_per_m, omega_y_per_m``).
    """
    s_dot, d_y_dot, d_z_dot = _translation(q, frame, v_m_s)
    M, b = steering_map(
        q, frame, v_m_s, delta_theta_d_rad, delta_theta_i_rad, delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s
    )
    theta_de_dot = M[0, 0] * Omega_y_rad_s + M[0, 1] * Omega_z_rad_s + b[0]
    theta_ie_dot = M[1, 0] * Omega_y_rad_s + M[1, 1] * Omega_z_rad_s + b[1]
    return ErrorState(s_dot, d_y_dot, theta_de_dot, d_z_dot, theta_ie_dot)


def paper_eq9(
    q: ErrorState,
    frame,
    v_m_s,
    Omega_y_rad_s,
    Omega_z_rad_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
) -> ErrorState:
    """Eq. 9 exactly as printed in the paper (Frenet c, τ; ω_y ignored). Comparison only.

    ṡ = v Cθde Cθie/(1 − c d_y);  ḋ_y = v Sθde Cθie + τ d_z ṡ;  ḋ_z = −v Sθie − τ d_y ṡ;
    θ̇ie = Ω_y Cδd − Ω_z Sδd Sδi − δ̇i Cδd + τ ṡ Sθde;
    θ̇de = Ω_z Cδi/Cθie + δ̇d/Cθie − τ ṡ Tθie Cθde − c ṡ.
    """
    c, tau = frame.curvature_per_m, frame.torsion_per_m
    cde, sde = jnp.cos(q.theta_de), jnp.sin(q.theta_de)
    cie, sie = jnp.cos(q.theta_ie), jnp.sin(q.theta_ie)
    cdd, sdd = jnp.cos(delta_theta_d_rad), jnp.sin(delta_theta_d_rad)
    cdi, sdi = jnp.cos(delta_theta_i_rad), jnp.sin(delta_theta_i_rad)
    s_dot = v_m_s * cde * cie / (1.0 - c * q.d_y)
    d_y_dot = v_m_s * sde * cie + tau * q.d_z * s_dot
    d_z_dot = -v_m_s * sie - tau * q.d_y * s_dot
    theta_ie_dot = (
        Omega_y_rad_s * cdd - Omega_z_rad_s * sdd * sdi - delta_theta_i_rate_rad_s * cdd + tau * s_dot * sde
    )
    theta_de_dot = (
        Omega_z_rad_s * cdi / cie
        + delta_theta_d_rate_rad_s / cie
        - tau * s_dot * (sie / cie) * cde
        - c * s_dot
    )
    return ErrorState(s_dot, d_y_dot, theta_de_dot, d_z_dot, theta_ie_dot)
