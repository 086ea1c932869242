"""Chained form of the corrected error kinematics (Lemma 4.1, generalised): closed form,
with the autodiff construction kept as its test oracle.

Change of coordinates (Lemma 4.1) and inputs, for the error state
q = (s, d_y, θde, d_z, θie) of :mod:`helixjax.error_kinematics` and the path frame at s::

    z1 = s,   z2 = d_y,   z4 = d_z,
    z3 = ḋ_y / ṡ  (= ∂d_y/∂s along the motion),   z5 = ḋ_z / ṡ,
    u1 = ṡ,   u2 = ż3,   u3 = ż5                                               (11)

so that, whatever the frame, ż1 = u1, ż2 = z3 u1, ż3 = u2, ż4 = z5 u1, ż5 = u3.

Oracle (:func:`chained_form_autodiff`): nothing is written out by hand: ṡ, ḋ_y, ḋ_z come from
:func:`helixjax.error_kinematics.error_rates` (corrected eq. 9, any adapted frame), and
u2, u3 are the directional derivatives (``jax.jacfwd``) of (z3, z5) along q̇ — including
the s-dependence of c, τ, ω_y through :func:`helixjax.paths.frame_at`, the heading-frame
roll and the δ, δ̇ terms that the corrected rates carry.  For the corrected kinematics
z3, z5 do not depend on v (it cancels in the ratio) nor on δ, so::

    z3 = D tθde + τ d_z,   z5 = D tθie / cθde − τ d_y,   D = 1 − c d_y + ω_y d_z

and :func:`chained_form` (the controller's) differentiates these by hand (docs/derivations.md,
"Analytic chained form"), with s' = d/ds of the frame scalars (PathFrame's dc/ds, dτ/ds,
dω_y/ds) and κ = −c' d_y + ω_y' d_z::

    ∂z3/∂(s, d_y, θde, d_z, θie) = (κ tθde + τ' d_z,  −c tθde,  D/c²θde,  ω_y tθde + τ,  0)
    ∂z5/∂(…) = (κ tθie/cθde − τ' d_y,  −c tθie/cθde − τ,  D tθie sθde/c²θde,
                ω_y tθie/cθde,  D/(c²θie cθde))

and q̇ = q̇|_{Ω=0} + B Ω with B's rows θde, θie the steering map M of
:func:`helixjax.error_kinematics.steering_map` (the other rows are 0).  q̇ is affine in
the steering rates, hence

    (u2, u3) = G (Ω_y, Ω_z) + g,   G = ∂(z3, z5)/∂q · ∂q̇/∂Ω,   g = ∂(z3, z5)/∂q · q̇|_{Ω=0}

:func:`chained_inputs` returns (u1, G, g): the generalised γ's.  In the paper's special case
(Frenet frame with z_F vertical, δ ≡ 0, θie measured downward) G = [[0, γ21], [γ31, γ32]]
and g = (γ22, γ33).  G does not depend on v; g and u1 are proportional to v.

Domain: |θde| < π/2, |θie| < π/2, D > 0 (ṡ and cos of the angles nonzero).  The code is
NaN-free outside it (ṡ is guarded at ±1e-12 |v|-units and D at ±1e-9 by a tiny shift of
(d_y, d_z)), but the values there are meaningless; :mod:`helixjax.control.law` keeps the
controller out of that region.

:func:`paper_gammas` is Lemma 4.1's closed form as printed (test oracle only); see
docs/derivations.md, "Chained form (Lemma 4.1) and control law (25)–(29)".
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from helixjax import paths
from helixjax.error_kinematics import ErrorState, error_rates, steering_map
from helixjax.floats import as_float, tiny

__all__ = [
    "ChainedState",
    "ChainedForm",
    "PaperGammas",
    "chained_state",
    "chained_form",
    "chained_form_autodiff",
    "chained_inputs",
    "chained_rates",
    "paper_gammas",
    "paper_inputs",
]

_SDOT_EPS = 1e-12  # |ṡ| floor (per unit v) in z3 = ḋ_y/ṡ, z5 = ḋ_z/ṡ
_D_EPS = 1e-9  # |1 − c d_y + ω_y d_z| floor


class ChainedState(NamedTuple):
    """z = (z1, z2, z3, z4, z5): s (m), d_y (m), z3 (1), d_z (m), z5 (1)."""

    z1: jnp.ndarray
    z2: jnp.ndarray
    z3: jnp.ndarray
    z4: jnp.ndarray
    z5: jnp.ndarray


class ChainedForm(NamedTuple):
    """Chained state and inputs: (u2, u3) = G @ (Ω_y, Ω_z) + g.

    u1 (m/s) = ṡ; G (2, 2) in 1/(rad·s)·rad = 1/s per rad/s (rows u2, u3; columns Ω_y, Ω_z);
    g (2,) in 1/s.
    """

    z: ChainedState
    u1: jnp.ndarray
    G: jnp.ndarray
    g: jnp.ndarray


def _f(x):
    return as_float(x)


def _q_vec(q):
    return jnp.stack([_f(x) for x in q])


def _guard_denominator(qv, frame):
    """Shift (d_y, d_z) so that |D| ≥ _D_EPS (identity everywhere but a 1e-9 sliver)."""
    c, wy = frame.curvature_per_m, frame.omega_y_per_m
    d_y, d_z = qv[1], qv[3]
    D = 1.0 - c * d_y + wy * d_z
    n2 = c * c + wy * wy
    target = jnp.where(D >= 0.0, _D_EPS, -_D_EPS)
    active = (jnp.abs(D) < _D_EPS) & (n2 > 0.0)
    delta = jnp.where(active, target - D, 0.0)
    inv = 1.0 / jnp.where(n2 > 0.0, n2, 1.0)
    return qv.at[1].add(-delta * c * inv).at[3].add(delta * wy * inv)


def _z35(path, qv):
    """(z3, z5) = (ḋ_y, ḋ_z)/ṡ from the corrected rates at unit speed (v cancels)."""
    frame = paths.frame_at(path, qv[0])
    qv = _guard_denominator(qv, frame)
    r = error_rates(ErrorState(*qv), frame, 1.0, 0.0, 0.0)
    sd = r.s
    sd = jnp.where(jnp.abs(sd) < _SDOT_EPS, jnp.where(sd >= 0.0, _SDOT_EPS, -_SDOT_EPS), sd)
    return jnp.stack([r.d_y / sd, r.d_z / sd])


def _twice(z):
    return z, z


def _qdot(q, frame, v, Om, dd, di, ddd, ddi):
    return _q_vec(error_rates(q, frame, v, Om[0], Om[1], dd, di, ddd, ddi))


def chained_state(q: ErrorState, path) -> ChainedState:
    """z of Lemma 4.1 (generalised) for the error state q on ``path`` (frame at q.s)."""
    qv = _q_vec(q)
    z35 = _z35(path, qv)
    return ChainedState(qv[0], qv[1], z35[0], qv[3], z35[1])


def chained_form(
    q: ErrorState,
    path,
    v_m_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
    frame=None,
) -> ChainedForm:
    """z, u1 and the affine input map (G, g) at q: (u2, u3) = G (Ω_y, Ω_z) + g — closed form.

    ``v_m_s`` is the total speed along x_d; δ, δ̇ the compensation angles and their rates
    (as in :func:`helixjax.error_kinematics.error_rates`); ``frame`` the PathFrame at q.s
    if the caller has it.  The Jacobian of (z3, z5) is the hand derivative of the module
    docstring, evaluated at the guarded state (the same guards as the autodiff oracle,
    :func:`chained_form_autodiff`, equal to it to round-off outside the 1e-9 sliver of D).
    """
    qv = _q_vec(q)
    frame = paths.frame_at(path, qv[0]) if frame is None else frame
    s, d_y, th_d, d_z, th_i = (qv[i] for i in range(5))
    c, tau, wy = frame.curvature_per_m, frame.torsion_per_m, frame.omega_y_per_m
    dc, dtau, dwy = frame.dcurvature_ds, frame.dtorsion_ds, frame.domega_y_ds
    qg = _guard_denominator(qv, frame)
    gy, gz = qg[1], qg[3]
    D = 1.0 - c * gy + wy * gz
    cde, sde = jnp.cos(th_d), jnp.sin(th_d)
    cie, sie = jnp.cos(th_i), jnp.sin(th_i)
    # ṡ at unit speed with the oracle's floor: z3 = ḋ_y/ṡ, z5 = ḋ_z/ṡ
    sd1 = cie * cde / D
    floor = jnp.abs(sd1) < _SDOT_EPS
    sd1 = jnp.where(floor, jnp.where(sd1 >= 0.0, _SDOT_EPS, -_SDOT_EPS), sd1)
    z3 = cie * sde / sd1 + tau * gz
    z5 = sie / sd1 - tau * gy
    # tangent quantities, written with cos θ kept away from 0 (the law clips θ to ±θ_out)
    inv_cde = 1.0 / jnp.where(cde == 0.0, tiny(cde), cde)
    inv_cie = 1.0 / jnp.where(cie == 0.0, tiny(cie), cie)
    tde, tie = sde * inv_cde, sie * inv_cie
    kap = -dc * gy + dwy * gz
    J3 = (kap * tde + dtau * gz, -c * tde, D * inv_cde * inv_cde, wy * tde + tau)
    r = tie * inv_cde
    J5 = (kap * r - dtau * gy, -c * r - tau, D * r * tde, wy * r, D * inv_cie * inv_cie * inv_cde)
    # q̇ at Ω = 0 and the steering map (rows θde, θie; columns Ω_y, Ω_z)
    qe = ErrorState(s, d_y, th_d, d_z, th_i)
    args = (delta_theta_d_rad, delta_theta_i_rad, delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s)
    r0 = error_rates(qe, frame, v_m_s, 0.0, 0.0, *args)  # q̇ at Ω = 0 (XLA shares its steering map)
    sdot, dydot, dzdot, b = r0.s, r0.d_y, r0.d_z, (r0.theta_de, r0.theta_ie)
    M, _ = steering_map(qe, frame, v_m_s, *args)
    G = jnp.stack([J3[2] * M[0], J5[2] * M[0] + J5[4] * M[1]])
    g = jnp.stack([J3[0] * sdot + J3[1] * dydot + J3[2] * b[0] + J3[3] * dzdot,
                   J5[0] * sdot + J5[1] * dydot + J5[2] * b[0] + J5[3] * dzdot + J5[4] * b[1]])
    return ChainedForm(ChainedState(s, d_y, z3, d_z, z5), sdot, G, g)


def chained_form_autodiff(
    q: ErrorState,
    path,
    v_m_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
) -> ChainedForm:
    """Oracle of :func:`chained_form`: z, u1 and (G, g) by ``jax.jacfwd`` of (z3, z5) =
    (ḋ_y, ḋ_z)/ṡ (corrected eq. 9) along q̇ (test reference; same arguments).
    """
    qv = _q_vec(q)
    q = ErrorState(*qv)
    frame = paths.frame_at(path, qv[0])
    args = (delta_theta_d_rad, delta_theta_i_rad, delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s)
    zero2 = jnp.zeros(2, dtype=qv.dtype)
    qdot0 = _qdot(q, frame, v_m_s, zero2, *args)
    B = jax.jacfwd(lambda Om: _qdot(q, frame, v_m_s, Om, *args))(zero2)  # (5, 2), exact (affine)
    J, z35 = jax.jacfwd(lambda x: _twice(_z35(path, x)), has_aux=True)(qv)  # (2, 5)
    G = J @ B
    g = J @ qdot0
    z = ChainedState(qv[0], qv[1], z35[0], qv[3], z35[1])
    return ChainedForm(z, qdot0[0], G, g)


def chained_inputs(
    q: ErrorState,
    path,
    v_m_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
):
    """``(u1, G, g)`` with (u2, u3) = G @ (Ω_y, Ω_z) + g (see :func:`chained_form`)."""
    cf = chained_form(q, path, v_m_s, delta_theta_d_rad, delta_theta_i_rad,
                      delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s)
    return cf.u1, cf.G, cf.g


def chained_rates(
    q: ErrorState,
    path,
    v_m_s,
    Omega_y_rad_s,
    Omega_z_rad_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
) -> ChainedState:
    """ż for given steering rates, by one ``jax.jvp`` of z along q̇ (independent of G, g)."""
    qv = _q_vec(q)
    q = ErrorState(*qv)
    frame = paths.frame_at(path, qv[0])
    Om = jnp.stack([_f(Omega_y_rad_s), _f(Omega_z_rad_s)])
    qd = _qdot(q, frame, v_m_s, Om, delta_theta_d_rad, delta_theta_i_rad,
               delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s)
    _, dz = jax.jvp(lambda x: _z35(path, x), (qv,), (qd,))
    return ChainedState(qd[0], qd[1], dz[0], qd[3], dz[1])


# ----------------------------------------------------------------------------------
# the paper's closed form (test oracle)
# ----------------------------------------------------------------------------------
class PaperGammas(NamedTuple):
    """Lemma 4.1 as printed: z3, z5, u1 and γ21, γ22, γ31, γ32, γ33."""

    z3: jnp.ndarray
    z5: jnp.ndarray
    u1: jnp.ndarray
    gamma21: jnp.ndarray
    gamma22: jnp.ndarray
    gamma31: jnp.ndarray
    gamma32: jnp.ndarray
    gamma33: jnp.ndarray


def paper_gammas(
    q: ErrorState,
    frame,
    v_m_s,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
) -> PaperGammas:
    """Lemma 4.1's z3, z5, u1, γ21…γ33 exactly as printed.  Comparison only.

    ``q`` is in *our* convention (θie upward); the paper's θie is downward (its F_R_d), so
    the formulas are evaluated at θie_paper = −q.theta_ie.  Frame quantities: c, τ and
    ∂c/∂s, ∂τ/∂s of ``frame`` (ω_y ignored, as in the paper)::

        u1 = v Cθde Cθie / (1 − c d_y)
        z3 = τ d_z + (1 − c d_y) Tθde,    z5 = −τ d_y + (c d_y − 1) Tθie / Cθde
        γ21 = v/u1 Cδi / Cθde
        γ22 = v/u1 δ̇d / Cθde − u1 (2 v/u1 τ Sθie + τ² d_y − d_z τ' + c (c d_y − 1)(1 − 2/C²θde)
                                   + (c τ d_z + d_y c') Tθde)
        γ31 = −v/u1 Cδd / Cθie
        γ32 = v/u1 (Sδi Sδd − Cδi Sθie Tθde) / Cθie
        γ33 = (−d_y τ' − (d_z τ + 2 (1 − c d_y) Tθde)(τ + c Tθie/Cθde) + d_y c' Tθie/Cθde) u1
              + (1 − c d_y)(δ̇i Cδd − δ̇d Sθie Tθde)
    """
    c, tau = frame.curvature_per_m, frame.torsion_per_m
    dc, dtau = frame.dcurvature_ds, frame.dtorsion_ds
    d_y, d_z = _f(q.d_y), _f(q.d_z)
    th_d, th_i = _f(q.theta_de), -_f(q.theta_ie)
    cde, tde = jnp.cos(th_d), jnp.tan(th_d)
    cie, sie, tie = jnp.cos(th_i), jnp.sin(th_i), jnp.tan(th_i)
    cdd, sdd = jnp.cos(delta_theta_d_rad), jnp.sin(delta_theta_d_rad)
    cdi, sdi = jnp.cos(delta_theta_i_rad), jnp.sin(delta_theta_i_rad)
    ddd, ddi = delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s
    v = v_m_s
    A = 1.0 - c * d_y
    u1 = v * cde * cie / A
    vs = v / u1
    z3 = tau * d_z + A * tde
    z5 = -tau * d_y + (c * d_y - 1.0) * tie / cde
    g21 = vs * cdi / cde
    g22 = vs * ddd / cde - u1 * (
        2.0 * vs * tau * sie
        + tau * tau * d_y
        - d_z * dtau
        + c * (c * d_y - 1.0) * (1.0 - 2.0 / (cde * cde))
        + (c * tau * d_z + d_y * dc) * tde
    )
    g31 = -vs * cdd / cie
    g32 = vs / cie * (sdi * sdd - cdi * sie * tde)
    g33 = (
        -d_y * dtau - (d_z * tau + 2.0 * A * tde) * (tau + c * tie / cde) + d_y * dc * tie / cde
    ) * u1 + A * (ddi * cdd - ddd * sie * tde)
    return PaperGammas(z3, z5, u1, g21, g22, g31, g32, g33)


def paper_inputs(pg: PaperGammas):
    """(u1, G, g) of the paper: G = [[0, γ21], [γ31, γ32]], g = (γ22, γ33) (eqs. 16, 20)."""
    zero = jnp.zeros_like(pg.gamma21)
    G = jnp.stack([jnp.stack([zero, pg.gamma21]), jnp.stack([pg.gamma31, pg.gamma32])])
    return pg.u1, G, jnp.stack([pg.gamma22, pg.gamma33])
