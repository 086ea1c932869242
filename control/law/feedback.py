"""Path-following control law: Proposition 4.1, eqs. (25)–(27), inversion (29), saturated.

Inside the chained form's domain (:mod:`helixjax.control.law.chained_form`)::

    u12 = −kd1 z2 − sgn(u1) kt1 z3,     u13 = −kd2 z4 − sgn(u1) kt2 z5        (25)
    u2 = u12 u1,                         u3 = u13 u1                           (26)–(27)
    G (Ω_y, Ω_z) = (u2, u3) − g                                                 (29), general

which makes z2(s), z4(s) obey z'' + kt z' + kd z = 0 in the arc-length scale
(Lemma 4.2: ' = d/dz1 · sign(u1)).  kd in 1/m², kt in 1/m; critically damped for
kt = 2 √kd.  The 2×2 system is solved with a relative Tikhonov term
(GᵀG + λ I) Ω = Gᵀ r, λ = ``reg`` ‖G‖²_F (exact to ~``reg`` inside the domain).

Outside the domain the law saturates instead of blowing up:

* the chained form is evaluated at a *clipped* state: θde, θie clipped to ±θ_out, (d_y, d_z)
  shifted along ∇D so that D = 1 − c d_y + ω_y d_z ≥ D_min;
* its output is blended, with a C¹ weight w ∈ [0, 1], with a fallback: turn x_d towards
  the line-of-sight direction x_des = normalize(L x_F − d_y y_F − d_z z_F) (L =
  ``lookahead_m``) at rate ``fallback_gain_per_m`` · |v| · angle(x_d, x_des) about
  x_d × x_des (yaw left when they are antiparallel), expressed as heading-frame rates
  Ω_y = ω·y_H, Ω_z = ω·z_H.  w = 1 (pure chained law) while |θde|, |θie| ≤ θ_in,
  D ≥ D_in and the conditioning |det G| / (‖G‖²_F / 2) ≥ 10⁻²; w = 0 at |θ| ≥ θ_out,
  D ≤ D_min or conditioning ≤ 10⁻³;
* both parts are limited to |Ω| ≤ Ω_max (direction kept), so the blend is too.

Outputs are finite with finite gradients everywhere (θde = ±π/2, θie = ±π/2, d_y = 1/c,
u1 = 0, v = 0).  ``smooth=True`` (static) replaces sign(u1) by tanh(u1/``u1_smooth_m_s``),
the clips by softplus soft-clips and the norm limit by Ω / (1 + (|Ω|/Ω_max)⁸)^⅛ — for
gradient-based tuning.  The fallback assumes v > 0 (the paper's case); the chained part
keeps the paper's sign(u1).

:func:`simulate_kinematic` integrates the corrected eq. 9 (``error_rates``) under the law
with RK4 in time (tests, tuning studies).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from helixjax import heading, paths
from helixjax.checks import scalar
from helixjax.error_kinematics import ErrorState, disturbance_direction_from_errors, error_rates
from .chained_form import chained_form
from helixjax.floats import float_dtype, tiny

__all__ = ["LawParams", "LawOutput", "make_gains", "control_law", "steering_command",
           "simulate_kinematic", "KinematicRun"]


class LawParams(NamedTuple):
    """Differentiable parameters of the law (all leaves are arrays)."""

    kd1_per_m2: jnp.ndarray  # horizontal distance gain
    kt1_per_m: jnp.ndarray  # horizontal orientation gain
    kd2_per_m2: jnp.ndarray  # vertical distance gain
    kt2_per_m: jnp.ndarray  # vertical orientation gain
    delta_theta_d_rad: jnp.ndarray  # compensation direction angle δθd
    delta_theta_i_rad: jnp.ndarray  # compensation inclination angle δθi
    omega_max_rad_s: jnp.ndarray  # |(Ω_y, Ω_z)| limit
    lookahead_m: jnp.ndarray  # fallback line-of-sight distance L
    fallback_gain_per_m: jnp.ndarray  # fallback turn rate per (m/s · rad)
    theta_in_rad: jnp.ndarray  # pure chained law for |θde|, |θie| ≤ θ_in
    theta_out_rad: jnp.ndarray  # pure fallback for |θ| ≥ θ_out (< π/2)
    denom_in: jnp.ndarray  # pure chained law for D ≥ D_in
    denom_min: jnp.ndarray  # pure fallback for D ≤ D_min (> 0)
    u1_smooth_m_s: jnp.ndarray  # tanh width of sign(u1) (smooth=True)
    reg: jnp.ndarray  # relative Tikhonov term of the 2×2 solve
    max_inclination_rad: jnp.ndarray = 1.37  # climb bound: the axis stays below this inclination (< π/2)
    climb_gain_per_m: jnp.ndarray = 1000.0  # climb bound: inclination rate per rad of margin, per m/s of speed (1/m)


class LawOutput(NamedTuple):
    """Commanded steering rates (rad/s) and diagnostics."""

    Omega_y_rad_s: jnp.ndarray
    Omega_z_rad_s: jnp.ndarray
    u1: jnp.ndarray  # ṡ at the (clipped) state, m/s
    u2: jnp.ndarray  # demanded ż3, 1/s
    u3: jnp.ndarray  # demanded ż5, 1/s
    z3: jnp.ndarray
    z5: jnp.ndarray
    weight: jnp.ndarray  # 1 = pure chained law (25)–(29), 0 = pure fallback


def make_gains(
    kd1_per_m2,
    kt1_per_m,
    kd2_per_m2,
    kt2_per_m,
    *,
    delta_theta_d_rad=0.0,
    delta_theta_i_rad=0.0,
    omega_max_rad_s=1.0,
    lookahead_m=None,
    fallback_gain_per_m=None,
    theta_in_rad=1.0,
    theta_out_rad=1.3,
    denom_in=0.4,
    denom_min=0.15,
    u1_smooth_m_s=1e-4,
    reg=1e-9,
    max_inclination_rad=1.37,
    climb_gain_per_m=1000.0,
) -> LawParams:
    """Checked :class:`LawParams` (static entry point; raises ``ValueError`` naming the
    argument).  Gains kd (1/m²) and kt (1/m) must be strictly positive (Prop. 4.1).

    Defaults: ``lookahead_m`` = 1/√kd1 (the closed loop's length scale),
    ``fallback_gain_per_m`` = kt1 (heading time constant 1/(kt1 v), as the chained law's).
    """
    vals = {}
    for nm, x in (("kd1_per_m2", kd1_per_m2), ("kt1_per_m", kt1_per_m),
                  ("kd2_per_m2", kd2_per_m2), ("kt2_per_m", kt2_per_m)):
        vals[nm] = scalar(f"{nm} (gain {nm[:3]})", x, positive=True)
    if lookahead_m is None:
        lookahead_m = 1.0 / np.sqrt(vals["kd1_per_m2"])
    if fallback_gain_per_m is None:
        fallback_gain_per_m = vals["kt1_per_m"]
    vals["delta_theta_d_rad"] = scalar("delta_theta_d_rad", delta_theta_d_rad)
    vals["delta_theta_i_rad"] = scalar("delta_theta_i_rad", delta_theta_i_rad)
    for nm, x in (("omega_max_rad_s", omega_max_rad_s), ("lookahead_m", lookahead_m),
                  ("fallback_gain_per_m", fallback_gain_per_m), ("u1_smooth_m_s", u1_smooth_m_s)):
        vals[nm] = scalar(nm, x, positive=True)
    ti = scalar("theta_in_rad", theta_in_rad, positive=True)
    to = scalar("theta_out_rad", theta_out_rad, positive=True)
    if not ti < to < np.pi / 2:
        raise ValueError(f"need 0 < theta_in_rad < theta_out_rad < pi/2, got {ti}, {to}")
    dmin = scalar("denom_min", denom_min, positive=True)
    din = scalar("denom_in", denom_in, positive=True)
    if not dmin < din <= 1.0:
        raise ValueError(f"need 0 < denom_min < denom_in <= 1, got {dmin}, {din}")
    vals.update(theta_in_rad=ti, theta_out_rad=to, denom_in=din, denom_min=dmin,
                reg=scalar("reg", reg, nonneg=True))
    mi = scalar("max_inclination_rad", max_inclination_rad, positive=True)
    if not mi < np.pi / 2:
        raise ValueError(f"max_inclination_rad must be < pi/2 (the axis must stay below the vertical); got {mi}")
    vals.update(max_inclination_rad=mi, climb_gain_per_m=scalar("climb_gain_per_m", climb_gain_per_m, positive=True))
    return LawParams(**{k: jnp.asarray(vals[k], dtype=jnp.result_type(float)) for k in LawParams._fields})


# ----------------------------------------------------------------------------------
# smooth / hard primitives
# ----------------------------------------------------------------------------------
_BETA_ANGLE = 40.0  # 1/rad, soft-clip sharpness (smooth=True)
_BETA_DENOM = 40.0


def _softplus(x, beta):
    return jnp.logaddexp(0.0, beta * x) / beta


def _clip(x, lim, smooth):
    if smooth:
        return x - _softplus(x - lim, _BETA_ANGLE) + _softplus(-x - lim, _BETA_ANGLE)
    return jnp.clip(x, -lim, lim)


def _floor(x, lo, smooth):
    if smooth:
        return lo + _softplus(x - lo, _BETA_DENOM)
    return jnp.maximum(x, lo)


def _smoothstep(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _limit(Om, om_max, smooth):
    """|Ω| ≤ Ω_max, direction kept; NaN-free gradient at Ω = 0."""
    n2 = jnp.sum(Om * Om)
    if smooth:
        r2 = n2 / (om_max * om_max)
        r8 = (r2 * r2) * (r2 * r2)
        return Om / jnp.sqrt(jnp.sqrt(jnp.sqrt(1.0 + r8)))
    big = n2 > om_max * om_max
    n = jnp.sqrt(jnp.where(big, n2, 1.0))
    return Om * jnp.where(big, om_max / n, 1.0)


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _solve2(G, r, reg):
    """(GᵀG + λ I)⁻¹ Gᵀ r, λ = reg ‖G‖²_F + tiny (1e-300 in float64; closed-form 2×2).

    At G = 0 exactly the determinant λ² underflows to 0 (so did 0/0 = NaN): there the
    solution is 0 (no input reaches the chained form, none is commanded), with a finite
    gradient (the division only sees det > 0)."""
    lam = reg * jnp.sum(G * G) + tiny(G)
    a00 = G[0, 0] * G[0, 0] + G[1, 0] * G[1, 0] + lam
    a11 = G[0, 1] * G[0, 1] + G[1, 1] * G[1, 1] + lam
    a01 = G[0, 0] * G[0, 1] + G[1, 0] * G[1, 1]
    b0 = G[0, 0] * r[0] + G[1, 0] * r[1]
    b1 = G[0, 1] * r[0] + G[1, 1] * r[1]
    det = a00 * a11 - a01 * a01
    ok = det > 0
    return jnp.where(ok, jnp.stack([a11 * b0 - a01 * b1, a00 * b1 - a01 * b0]) / jnp.where(ok, det, 1.0), 0.0)


def _fallback(params, q, frame, v, smooth):
    """Line-of-sight steering of x_d towards x_des (see module docstring)."""
    x_d = disturbance_direction_from_errors(frame, q)
    x_des = params.lookahead_m * frame.x_F - q.d_y * frame.y_F - q.d_z * frame.z_F
    x_des = x_des / jnp.sqrt(jnp.sum(x_des * x_des))
    x_B = heading.axis_from_disturbance(x_d, params.delta_theta_d_rad, params.delta_theta_i_rad)
    H = heading.heading_frame(x_B)
    ax = jnp.cross(x_d, x_des)
    s2 = jnp.sum(ax * ax)
    cosa = jnp.dot(x_d, x_des)
    tiny = s2 < 1e-20
    ax = jnp.where(tiny, H.z_H, ax)  # antiparallel: yaw left
    sina = jnp.sqrt(jnp.where(tiny, 1.0, s2))
    angle = jnp.arctan2(jnp.where(tiny, 0.0, sina), cosa)
    speed = v * jnp.tanh(v / params.u1_smooth_m_s) if smooth else jnp.abs(v)
    rate = params.fallback_gain_per_m * speed * angle
    w = rate * ax / sina
    Om = jnp.stack([jnp.dot(w, H.y_H), jnp.dot(w, H.z_H)])
    return _limit(Om, params.omega_max_rad_s, smooth)


def control_law(
    params: LawParams,
    q: ErrorState,
    path,
    v_m_s,
    delta_theta_d_rate_rad_s=0.0,
    delta_theta_i_rate_rad_s=0.0,
    *,
    smooth: bool = False,
) -> LawOutput:
    """Steering rates (Ω_y, Ω_z) from the error state q on ``path`` (one swimmer).

    ``v_m_s``: total speed along x_d (the law's u1 = ṡ uses it); δθd, δθi from
    ``params``, their rates as arguments (the paper takes them as 0).  ``smooth``
    (static) selects the differentiable variant.  See the module docstring.
    """
    f = float_dtype(*q)
    qv = jnp.stack([jnp.asarray(x, dtype=f) for x in q])
    s, d_y, th_d, d_z, th_i = qv[0], qv[1], _wrap(qv[2]), qv[3], _wrap(qv[4])
    frame = paths.frame_at(path, s)
    c, wy = frame.curvature_per_m, frame.omega_y_per_m
    p = params

    # clipped state (identity inside the domain)
    D = 1.0 - c * d_y + wy * d_z
    Dc = _floor(D, p.denom_min, smooth)
    n2 = c * c + wy * wy
    inv = 1.0 / jnp.where(n2 > 0.0, n2, 1.0)
    dy_c = d_y - (Dc - D) * c * inv
    dz_c = d_z + (Dc - D) * wy * inv
    q_c = ErrorState(s, dy_c, _clip(th_d, p.theta_out_rad, smooth), dz_c, _clip(th_i, p.theta_out_rad, smooth))

    cf = chained_form(q_c, path, v_m_s, p.delta_theta_d_rad, p.delta_theta_i_rad,
                      delta_theta_d_rate_rad_s, delta_theta_i_rate_rad_s, frame=frame)
    z, u1, G, g = cf
    sgn = jnp.tanh(u1 / p.u1_smooth_m_s) if smooth else jnp.sign(u1)
    u12 = -p.kd1_per_m2 * z.z2 - sgn * p.kt1_per_m * z.z3  # (25)
    u13 = -p.kd2_per_m2 * z.z4 - sgn * p.kt2_per_m * z.z5
    u2, u3 = u12 * u1, u13 * u1  # (26), (27)
    Om_c = _limit(_solve2(G, jnp.stack([u2, u3]) - g, p.reg), p.omega_max_rad_s, smooth)  # (29)

    # blend with the fallback outside the domain
    span = p.theta_out_rad - p.theta_in_rad
    rcond = jnp.abs(G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]) / (0.5 * jnp.sum(G * G) + tiny(G))
    w = (_smoothstep((p.theta_out_rad - jnp.abs(th_d)) / span)
         * _smoothstep((p.theta_out_rad - jnp.abs(th_i)) / span)
         * _smoothstep((D - p.denom_min) / (p.denom_in - p.denom_min))
         * _smoothstep((rcond - 1e-3) / 9e-3))
    q_w = ErrorState(s, d_y, th_d, d_z, th_i)
    Om_f = _fallback(p, q_w, frame, v_m_s, smooth)
    Om = w * Om_c + (1.0 - w) * Om_f
    Om_y = _climb_bound(p, q_w, frame, Om[0], v_m_s, smooth)
    return LawOutput(Om_y, Om[1], u1, u2, u3, z.z3, z.z5, w)


def _climb_bound(p: LawParams, q: ErrorState, frame, Omega_y, v_m_s, smooth):
    """Keep the axis below the vertical on any path (no stall):  θ̇i = −Ω_y, so

        Ω_y ≥ −k |v| (θ_max − θi)                                                   (CB)

    θi = asin(x_B·ẑ) the axis inclination (x_B from the errors, the path frame and δ),
    θ_max = ``max_inclination_rad``, k = ``climb_gain_per_m`` (per metre of travel, like
    the law's own rates, so nothing steers at zero speed): the pitch-up rate shrinks to zero
    at θ_max and turns into a pitch-down beyond it.  A heavy swimmer holds altitude with its
    axis δθi above the velocity, so on a climbing path δθi + slope + θie can reach π/2,
    where θd is undefined, the chained form leaves its domain and the swimmer stalls and
    sinks (docs/tuning.md); (CB) bounds θie in the law itself, for any gains.  ``smooth``: a
    softplus max of width 1 % of k|v| (exact at v = 0).
    """
    x_d = disturbance_direction_from_errors(frame, q)
    x_B = heading.axis_from_disturbance(x_d, p.delta_theta_d_rad, p.delta_theta_i_rad)
    theta_i = jnp.arcsin(jnp.clip(x_B[2], -1.0, 1.0))
    rate = p.climb_gain_per_m * jnp.sqrt(v_m_s * v_m_s + tiny(theta_i))
    lo = -rate * (p.max_inclination_rad - theta_i)
    if smooth:
        return lo + _softplus(Omega_y - lo, 1.0 / (0.01 * rate + tiny(rate)))
    return jnp.maximum(Omega_y, lo)


def steering_command(params, q, path, v_m_s, delta_theta_d_rate_rad_s=0.0,
                     delta_theta_i_rate_rad_s=0.0, *, smooth=False):
    """Just ``(Ω_y, Ω_z)`` of :func:`control_law`."""
    out = control_law(params, q, path, v_m_s, delta_theta_d_rate_rad_s,
                      delta_theta_i_rate_rad_s, smooth=smooth)
    return out.Omega_y_rad_s, out.Omega_z_rad_s


# ----------------------------------------------------------------------------------
# kinematic closed loop (corrected eq. 9)
# ----------------------------------------------------------------------------------
class KinematicRun(NamedTuple):
    t_s: jnp.ndarray  # (n + 1,)
    q: jnp.ndarray  # (n + 1, 5) rows (s, d_y, θde, d_z, θie)
    Omega_rad_s: jnp.ndarray  # (n, 2) command at the start of each step
    weight: jnp.ndarray  # (n,) chained-law weight at the start of each step
    z3: jnp.ndarray  # (n + 1,) chained state along the run
    z5: jnp.ndarray


@partial(jax.jit, static_argnames=("n_steps", "smooth"))
def simulate_kinematic(params: LawParams, path, q0, v_m_s, dt_s, n_steps: int, *, smooth: bool = False,
                       plant_delta_rad=None) -> KinematicRun:
    """RK4 in time of q̇ = error_rates(q, frame(s), v, Ω(q)) with the law in continuous
    feedback (evaluated at every stage).  ``v_m_s`` constant; δ constant (the plant's δ
    defaults to the law's; give ``plant_delta_rad = (δd, δi)`` for a model mismatch)."""
    f = jnp.result_type(float)
    pd = (params.delta_theta_d_rad, params.delta_theta_i_rad) if plant_delta_rad is None else plant_delta_rad

    def law(x):
        return control_law(params, ErrorState(*x), path, v_m_s, smooth=smooth)

    def rhs(x):
        out = law(x)
        fr = paths.frame_at(path, x[0])
        r = error_rates(ErrorState(*x), fr, v_m_s, out.Omega_y_rad_s, out.Omega_z_rad_s, pd[0], pd[1])
        return jnp.stack(r), out

    a_coef = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype=f)
    b_coef = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype=f) / 6.0

    def step(x, _):
        # the 4 RK4 stages in a fori_loop: the law is traced (and compiled) once
        def stage(i, carry):
            k, acc, rec = carry
            kn, out = rhs(x + a_coef[i] * dt_s * k)
            rec = jax.tree_util.tree_map(lambda r, o: jnp.where(i == 0, o, r), rec, out)
            return kn, acc + b_coef[i] * kn, rec

        out0 = jax.eval_shape(law, x)
        rec0 = jax.tree_util.tree_map(lambda sd: jnp.zeros(sd.shape, sd.dtype), out0)
        _, acc, out = jax.lax.fori_loop(0, 4, stage, (jnp.zeros_like(x), jnp.zeros_like(x), rec0))
        return x + dt_s * acc, (x, jnp.stack([out.Omega_y_rad_s, out.Omega_z_rad_s]), out.weight, out.z3, out.z5)

    x0 = jnp.stack([jnp.asarray(v, dtype=f) for v in q0])
    # n + 1 steps, the last one only to record the law's outputs at the final state
    _, (Q, Om, w, z3, z5) = jax.lax.scan(step, x0, None, length=n_steps + 1)
    t = jnp.arange(n_steps + 1, dtype=f) * dt_s
    return KinematicRun(t, Q, Om[:-1], w[:-1], z3, z5)
