"""Model-based synthesis (:func:`model_field`, field_fn :func:`model_field_at`).  Uses the
swimmer model of eq. (3), Ω_B = C T_B + Dᵀ F_B (C, D at the actual viscosity, F the net
weight plus the constant disturbance force, T the magnetic plus the constant disturbance
torque), to produce, averaged over one field turn, the world angular velocity

    ω_des = (2πf + Ω_z tan θi) x_B + Ω_y y_H + Ω_z z_H

(the Ω_z tan θi roll is the heading frame's own roll, heading.py, so that the magnet keeps
the angle φ − α in the rolling heading basis).

*Roll estimate.*  In steady synchronous rotation the magnet lags the field by α,
sin α = 2πf / (C∥ m B0), C∥ = 1/‖C_xz⁻¹ e_x‖ the effective axial mobility of the torque
plane for a spin exactly about x_B (which this synthesis enforces; C∥ ≤ λ_max(C_xz),
the mobility of ``presets.f_step_out_Hz``, whose spin axis is tilted by the wobble).  The magnet direction is estimated
as angle ψ = φ − α in the heading basis; with the roll of the moment in the body
(m ⊥ x_B at angle β from y_B) the whole body frame follows.  The field below is built
relative to this estimated magnet frame M = (x_B, m̂, x_B × m̂); an actual roll error e
decays as ė ≈ −C∥ m B_m e (B_m the field along m), so the swimmer locks onto the
estimate even if α is not exact.

*Torque.*  Only torques ⊥ m can be made (m × B), i.e. T = T_x x_B + T_z z_M.  With the
drift rate d = C Rᵀ T_dist + Dᵀ Rᵀ F of the disturbances and the weight (magnet
coordinates, R = R_M), the rate is Ω = C T + d, and two of its three components are
set exactly at every instant by the 2 × 2 solve C_xz (T_x, T_z) = (r_x, r_z):
  - axial: Ω_x = ω_des · x_B (r_x = ω_des·x_B − d_x): synchronous spin, no coning from
    the c13 coupling;
  - along z_M: Ω_z = 2 g · z_M (r_z = 2 g·z_M − d_z) with a constant world vector
    g ⊥ x_B.  The transverse rate can only be steered along the rotating z_M (the
    y_M component is C_yx T_x + C_yz T_z + d_y, not controllable); 2 (g·z_M) z_M
    averages to g over a turn and is the least-energy modulation doing so — the
    sinusoidal counterpart of the paper's sign switching.
g solves the 2 × 2 linear system ⟨P⊥ ω(ψ; g)⟩_ψ = Ω_y y_H + Ω_z z_H, the turn average
that includes the uncontrolled y_M part (half of the weight-induced pitch Dᵀ F comes
through it).  In closed form: a world vector w has magnet coordinates Rᵀw = (x·w,
cψ w1 + sψ w2, cψ w2 − sψ w1) (w_j = e_j·w), so the magnet-frame rate is
m(ψ) = a_c + cψ (a_c1 + 2 g2 k) + sψ (a_s1 − 2 g1 k) (k = ∂m/∂r_z, g = g1 y_H + g2 z_H),
its world transverse part m_y y_M + m_z z_M has harmonics 0–2 only, the turn average is
(½(m1_y − m2_z), ½(m2_y + m1_z)) and the system is [[k_z, k_y], [−k_y, k_z]] g = Ω − b,
solved in closed form; the wobble below takes the first and second harmonics from the
same coefficients (docs/derivations.md, "Model synthesis: closed-form turn averages").
*Field.*  m × B = m (B_z, 0, −B_x) in M coordinates, so B_z = T_x/m, B_x = −T_z/m; the
component along m is B_m = √(max_s(B0² − B_x² − B_z², (κ B0)²)) (smooth max; κ = 0.2 keeps
a restoring stiffness), so |B| ≈ B0 whenever the torque is feasible.
*Within the frame* the field is re-evaluated at every t: it rotates with the estimated
roll and B∥ oscillates at f.  The axis is predicted (``predict_axis=True``): its mean
moves along the commanded steering, x̄(t) = exp((t − t_k) [ω_s]×) x̄_k,
ω_s = Ω_y y_H + Ω_z z_H, and on top of it the planned wobble δ(ψ) — the integral of
the oscillating part of ω(ψ), harmonics 1–2 (the only ones), stored in the command — so that the
field is built around the body's actual predicted axis x = x̄ + δ × x̄; the measured
axis at t_k is taken to lie on the wobble (x̄_k = x_k − δ(ψ_k) × x_k).  Without the
prediction the field pulls the axis back towards the stale x_k and the steering
rate comes out ~5 % off; with it, the rate matches the model to < 1 % (tests).


Units: T, s, rad, rad/s, N, N·m, A·m².  Per-swimmer functions (one point; vmapped by the
rollout); :func:`model_field_at` also accepts commands with one trailing batch axis.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from helixjax import kernels as kc
from helixjax.fields import rotation_basis
from helixjax.rotations import cross, dot, matrix_to_quat
from helixjax.swimmer import SwimmerParams

from .common import COS_MIN, TWO_PI, magnet_rotation, mobility_blocks, normalize
from helixjax.floats import as_float

__all__ = ["ModelFieldCommand", "axial_mobility", "lag_angle_rad", "model_field", "model_field_at",
           "model_field_and_rate", "model_field_components", "model_field_components_and_rate",
           "model_field_table", "synchronous_quat"]


class ModelFieldCommand(NamedTuple):
    """Frame command of the model-based synthesis (leaves: single swimmer, or a trailing N)."""

    t0_s: jnp.ndarray  # frame start t_k (s)
    phase0_rad: jnp.ndarray  # field phase φ_k at t_k
    freq_Hz: jnp.ndarray
    amplitude_T: jnp.ndarray  # B0
    axis: jnp.ndarray  # (3,) x_B at t_k (world, unit)
    omega_steer_rad_s: jnp.ndarray  # (3,) ω_s = Ω_y y_H + Ω_z z_H (world)
    spin_rad_s: jnp.ndarray  # ω_des · x_B = 2πf + Ω_z tan θi
    lag_rad: jnp.ndarray  # α: magnet angle = φ − α
    torque_steer_N_m: jnp.ndarray  # (3,) g (world, ⊥ x_B): T_z = 2 g·z_M
    mobility_C: jnp.ndarray  # (3, 3) C in magnet coordinates (1/(N·m·s))
    coupling_DT: jnp.ndarray  # (3, 3) Dᵀ in magnet coordinates (1/(N·s))
    force_N: jnp.ndarray  # (3,) world force in the model (−W ẑ + F_dist)
    torque_N_m: jnp.ndarray  # (3,) world disturbance torque
    moment_A_m2: jnp.ndarray  # |m|
    predict: jnp.ndarray  # 1.0: predict the axis along ω_s inside the frame; 0.0: hold it
    wobble_cos: jnp.ndarray  # (3, 3) δ(ψ) = Σ_n wobble_cos[:, n-1] cos nψ + wobble_sin[:, n-1] sin nψ (rad)
    wobble_sin: jnp.ndarray  # (3, 3) planned wobble rotation of the axis, ψ the magnet angle


def _mm(A, B):
    """A @ B of 3 × 3 blocks written out as sums of products: under vmap it stays elementwise
    (fusible) instead of becoming a batched matrix product — and without a reduce op, which
    XLA:CPU runs ~20× slower in float32 over a trailing batch (2048 swimmers: 3.4 ms against
    0.16 ms for the magnet-frame blocks of a frame)."""
    return jnp.stack([jnp.stack([A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] for j in range(3)])
                      for i in range(3)])


def _mv(A, v):
    """A @ v (3 × 3 by 3) as sums of products (see :func:`_mm`)."""
    return jnp.stack([A[i, 0] * v[0] + A[i, 1] * v[1] + A[i, 2] * v[2] for i in range(3)])


def axial_mobility(C_magnet):
    """C∥ = 1/‖C_xz⁻¹ e_x‖ of the torque plane (x, z of the magnet frame), 1/(N·m·s)."""
    c11, c13, c31, c33 = C_magnet[0, 0], C_magnet[0, 2], C_magnet[2, 0], C_magnet[2, 2]
    det = c11 * c33 - c13 * c31
    return det / jnp.sqrt(c33**2 + c31**2)


def lag_angle_rad(params: SwimmerParams, freq_Hz, B0_T):
    """Steady lag α of the magnet behind the field: sin α = 2πf / (C∥ |m| B0) (clipped < 1)."""
    Q, mabs = magnet_rotation(params)
    _, _, C = mobility_blocks(params)
    r = TWO_PI * freq_Hz / (axial_mobility(Q.T @ C @ Q) * mabs * B0_T)
    return jnp.arcsin(jnp.clip(r, -0.999, 0.999))


def _magnet_frame(x, psi):
    e1, e2 = rotation_basis(x)
    yM = jnp.cos(psi) * e1 + jnp.sin(psi) * e2
    zM = cross(x, yM)
    return jnp.stack([x, yM, zM], axis=1), e1, e2


def _torques(R, g, spin, C, DT, F_w, Td_w):
    """Magnet-frame torque (T_x, T_z) and the resulting world angular velocity."""
    d = C @ (R.T @ Td_w) + DT @ (R.T @ F_w)
    rx = spin - d[0]  # axial rate to make
    rz = 2.0 * dot(g, R[:, 2]) - d[2]  # rate along z_M to make
    c11, c13, c31, c33 = C[0, 0], C[0, 2], C[2, 0], C[2, 2]
    det = c11 * c33 - c13 * c31
    Tx = (c33 * rx - c13 * rz) / det
    Tz = (c11 * rz - c31 * rx) / det
    T = jnp.stack([Tx, jnp.zeros_like(Tx), Tz])
    return Tx, Tz, R @ (C @ T + d)


KAPPA_MIN_FIELD = 0.2  # κ: the field along m never below κ B0 (a restoring stiffness of the roll)
SMOOTH_MAX_WIDTH = 0.02  # ε / B0² of the smooth max giving B_m
_HARMONICS = np.arange(1.0, 3.0)  # wobble harmonics n = 1, 2 (the rate has no higher ones)


def _wobble(cos_c, sin_c, psi):
    """δ(ψ) = Σ_n c_n cos nψ + s_n sin nψ, n = 1, 2 (world rotation vector, rad)."""
    n = jnp.asarray(_HARMONICS, jnp.result_type(psi))
    return cos_c @ jnp.cos(n * psi) + sin_c @ jnp.sin(n * psi)


def model_field_components_and_rate(cmd: ModelFieldCommand, t_s):
    """World field B (T) of a :class:`ModelFieldCommand` at ``t_s`` and its time derivative
    dB/dt (T/s), each a 3-tuple of arrays.

    Component (kernel) form (helixjax.kernels): pure elementwise arithmetic, so the command's
    leaves may carry any trailing batch axes and ``t_s`` any shape broadcasting against them
    (e.g. ``(nodes, 1)`` against a batch ``(N,)``: a whole frame's table in one fused loop).
    The algebra of the module docstring: the mean axis predicted along ω_s, the planned
    wobble δ(ψ), the magnet frame R_M = (x, y_M, z_M) at ψ = φ_k + 2πf (t − t_k) − α, the 2 × 2
    torque solve and the field B = R_M (−T_z/m, B_m, T_x/m).  dB/dt is carried along by hand
    (forward mode written out: d/dt (R(t) v) = ω × R v for the steering rotation, ψ̇ = 2πf, the
    derivative of each normalisation); the test oracle is ``jax.jvp`` of :func:`model_field_at`.
    """
    U = kc.unstack
    cr, dt_, sc, ax = kc.cross, kc.dot, kc.scale, kc.add
    p = cmd.predict
    tau = (t_s - cmd.t0_s) * p
    ws = U(cmd.omega_steer_rad_s)
    om = sc(p, ws)  # d/dt of rot(t) v0 = ω × (rot v0)
    rot = kc.quat_exp(sc(tau, ws))
    xr = kc.rotate(rot, U(cmd.axis))
    inv_m = 1.0 / jnp.sqrt(dt_(xr, xr))
    xm = sc(inv_m, xr)
    xm_d = cr(om, xm)
    w = TWO_PI * cmd.freq_Hz
    psi = cmd.phase0_rad + w * (t_s - cmd.t0_s) - cmd.lag_rad
    c1, s1 = jnp.cos(psi), jnp.sin(psi)
    c2, s2 = c1 * c1 - s1 * s1, 2.0 * s1 * c1
    wc, wsn = cmd.wobble_cos, cmd.wobble_sin
    d0 = tuple(wc[i, 0] * c1 + wc[i, 1] * c2 + wsn[i, 0] * s1 + wsn[i, 1] * s2 for i in range(3))
    d0_d = tuple(w * (wsn[i, 0] * c1 - wc[i, 0] * s1 + 2.0 * (wsn[i, 1] * c2 - wc[i, 1] * s2)) for i in range(3))
    delta = kc.rotate(rot, d0)
    delta_d = ax(cr(om, delta), kc.rotate(rot, d0_d))
    raw = ax(xm, cr(delta, xm))
    raw_d = ax(ax(xm_d, cr(delta_d, xm)), cr(delta, xm_d))
    inv_r = 1.0 / jnp.sqrt(dt_(raw, raw))
    x = sc(inv_r, raw)
    x_d = sc(inv_r, kc.axpy(-dt_(x, raw_d), x, raw_d))
    g0 = kc.rotate(rot, U(cmd.torque_steer_N_m))
    g0_d = cr(om, g0)
    gx = dt_(g0, x)
    g = kc.axpy(-gx, x, g0)
    g_d = kc.axpy(-gx, x_d, kc.axpy(-(dt_(g0_d, x) + dt_(g0, x_d)), x, g0_d))
    # heading basis e1 = a/|a|, a = ẑ × x (x̂ × x where x is vertical)
    vertical = x[0] * x[0] + x[1] * x[1] < 1e-20
    zero = jnp.zeros_like(x[0])
    sel = lambda u, v: tuple(jnp.where(vertical, a_, b_) for a_, b_ in zip(u, v))  # noqa: E731
    a = sel((zero, -x[2], x[1]), (-x[1], x[0], zero))
    a_d = sel((zero, -x_d[2], x_d[1]), (-x_d[1], x_d[0], zero))
    inv_a = 1.0 / jnp.sqrt(dt_(a, a))
    e1 = sc(inv_a, a)
    e1_d = sc(inv_a, kc.axpy(-dt_(e1, a_d), e1, a_d))
    e2 = cr(x, e1)
    e2_d = ax(cr(x_d, e1), cr(x, e1_d))
    yM = tuple(c1 * u + s1 * v for u, v in zip(e1, e2))
    yM_d = tuple(w * (c1 * v - s1 * u) + c1 * ud + s1 * vd for u, v, ud, vd in zip(e1, e2, e1_d, e2_d))
    zM = cr(x, yM)
    zM_d = ax(cr(x_d, yM), cr(x, yM_d))

    def to_magnet(W):
        return (dt_(x, W), dt_(yM, W), dt_(zM, W)), (dt_(x_d, W), dt_(yM_d, W), dt_(zM_d, W))

    C, DT = cmd.mobility_C, cmd.coupling_DT
    (tT, tT_d), (tF, tF_d) = to_magnet(U(cmd.torque_N_m)), to_magnet(U(cmd.force_N))
    d = ax(kc.matvec(C, tT), kc.matvec(DT, tF))
    d_d = ax(kc.matvec(C, tT_d), kc.matvec(DT, tF_d))
    rx, rx_d = cmd.spin_rad_s - d[0], -d_d[0]
    rz = 2.0 * dt_(g, zM) - d[2]
    rz_d = 2.0 * (dt_(g_d, zM) + dt_(g, zM_d)) - d_d[2]
    c11, c13, c31, c33 = C[0, 0], C[0, 2], C[2, 0], C[2, 2]
    inv_det = 1.0 / (c11 * c33 - c13 * c31)
    Tx, Tx_d = (c33 * rx - c13 * rz) * inv_det, (c33 * rx_d - c13 * rz_d) * inv_det
    Tz, Tz_d = (c11 * rz - c31 * rx) * inv_det, (c11 * rz_d - c31 * rx_d) * inv_det
    m = cmd.moment_A_m2
    Bx, Bx_d, Bz, Bz_d = -Tz / m, -Tz_d / m, Tx / m, Tx_d / m
    B0 = cmd.amplitude_T
    # B_m = √(smooth max(B0² − B_x² − B_z², (κ B0)²)), smooth max(a, b) = (a + b + √((a − b)² + ε²))/2
    av, bv, ev = B0 * B0 - Bx * Bx - Bz * Bz, (KAPPA_MIN_FIELD * B0) ** 2, SMOOTH_MAX_WIDTH * B0 * B0
    av_d = -2.0 * (Bx * Bx_d + Bz * Bz_d)
    root = jnp.sqrt((av - bv) ** 2 + ev * ev)
    By = jnp.sqrt(0.5 * (av + bv + root))
    By_d = 0.25 * av_d * (1.0 + (av - bv) / root) / By
    B = tuple(x[i] * Bx + yM[i] * By + zM[i] * Bz for i in range(3))
    B_d = tuple(x_d[i] * Bx + x[i] * Bx_d + yM_d[i] * By + yM[i] * By_d + zM_d[i] * Bz + zM[i] * Bz_d for i in range(3))
    return B, B_d


def model_field_components(cmd: ModelFieldCommand, t_s):
    """World field (T) of a :class:`ModelFieldCommand` at ``t_s`` as a 3-tuple of arrays
    (:func:`model_field_components_and_rate` without the rate; XLA drops its unused part)."""
    return model_field_components_and_rate(cmd, t_s)[0]


def _model_field_single(cmd: ModelFieldCommand, t_s):
    # stacked by a sum (kernels.stack_by_sum): under the forward-mode dB/dt a concatenation
    # of the components compiles on CPU to a program ~10³× slower
    return kc.stack_by_sum(model_field_components(cmd, t_s))


def model_field_at(cmd: ModelFieldCommand, t_s):
    """World field (T) of a :class:`ModelFieldCommand` at time ``t_s`` — the field_fn of
    the model-based synthesis (shape (3,), or (3, N) for a command with a trailing batch axis)."""
    if jnp.ndim(cmd.freq_Hz) == 0:
        return _model_field_single(cmd, t_s)
    return jax.vmap(_model_field_single, in_axes=(-1, None), out_axes=-1)(cmd, t_s)


def model_field_and_rate(cmd: ModelFieldCommand, t_s):
    """(B, dB/dt) of :func:`model_field_at` (T, T/s): forward mode in t per swimmer."""
    t = as_float(t_s)

    def one(c):
        return jax.jvp(lambda tt: _model_field_single(c, tt), (t,), (jnp.ones_like(t),))

    if jnp.ndim(cmd.freq_Hz) == 0:
        return one(cmd)
    return jax.vmap(one, in_axes=-1, out_axes=-1)(cmd)


def model_field_table(cmd: ModelFieldCommand, ts_s):
    """(B, dB/dt) of :func:`model_field_at` at the times ``ts_s`` (nodes,) as 3-tuples of
    arrays (nodes[, N]) (T, T/s): the component form over nodes × batch in one elementwise
    program, with its hand-carried dB/dt (the frame table of :func:`helixjax.rollout.rollout`;
    ~30 % cheaper than ``jax.jvp`` of the components, which compiles to the same values)."""
    return model_field_components_and_rate(cmd, _node_times(cmd, ts_s))


def _node_times(cmd: ModelFieldCommand, ts_s):
    """The times (nodes,) shaped (nodes, 1[, ...]) to broadcast against the command's batch axes."""
    ts = as_float(ts_s)
    return ts.reshape(ts.shape + (1,) * jnp.ndim(cmd.freq_Hz))


def _model_field_frame_table(cmd: ModelFieldCommand, ts_s):
    """The rollout's frame table of the unlimited model field (no log): B at the times ``ts_s``."""
    return model_field_components(cmd, _node_times(cmd, ts_s)), None


model_field_at.and_rate = model_field_and_rate  # used by coils.field_and_rate
model_field_at.table_and_rate = model_field_table  # used by coils.limited_field_fn
model_field_at.table = _model_field_frame_table  # used by helixjax.rollout (without coil limits)


def model_field(params: SwimmerParams, x_B, freq_Hz, B0_T, Omega_y_rad_s, Omega_z_rad_s, phase_rad, t_s=0.0, *,
                include_force=True, predict_axis=True) -> ModelFieldCommand:
    """Model-based field command for the frame starting at ``t_s`` (module docstring).

    ``params``: the swimmer model (single swimmer; C, D at its viscosity, |m| and the moment's
    roll in the body, net weight and constant disturbances).  ``x_B``: measured axis (3,).
    ``Omega_y_rad_s``, ``Omega_z_rad_s``: commanded steering rates in the heading frame.
    ``phase_rad``: field phase φ_k at ``t_s``.  ``include_force``: model the Dᵀ F coupling
    of the weight/disturbance force and the disturbance torque (else a pure C-model).
    Evaluate with :func:`model_field_at`.
    """
    x = normalize(jnp.asarray(x_B))
    dtype = x.dtype
    f = jnp.asarray(freq_Hz, dtype=dtype)
    B0 = jnp.asarray(B0_T, dtype=dtype) + 0.0 * f
    Q, mabs = magnet_rotation(params)
    _, D, C = mobility_blocks(params)
    Cm = _mm(_mm(Q.T, C), Q)
    DTm = _mm(_mm(Q.T, D.T), Q)
    if include_force:
        F_w = jnp.asarray(params.disturbance_force_N) - jnp.asarray(params.net_weight_N) * jnp.array([0.0, 0.0, 1.0], dtype)
        Td_w = jnp.asarray(params.disturbance_torque_N_m)
    else:
        F_w = jnp.zeros(3, dtype)
        Td_w = jnp.zeros(3, dtype)
    F_w, Td_w = F_w.astype(dtype), Td_w.astype(dtype)
    e1, e2 = rotation_basis(x)
    omega_s = Omega_y_rad_s * e1 + Omega_z_rad_s * e2
    cos_i = jnp.sqrt(jnp.maximum(x[0] ** 2 + x[1] ** 2, COS_MIN**2))
    spin = TWO_PI * f + Omega_z_rad_s * x[2] / cos_i
    alpha = TWO_PI * f / (axial_mobility(Cm) * mabs * B0)
    alpha = jnp.arcsin(jnp.clip(alpha, -0.999, 0.999))

    # closed-form turn averages (module docstring): m(ψ) = a_c + cψ a_1 + sψ a_2 in magnet
    # coordinates, linear in the drift d(ψ) = C Rᵀ T_dist + Dᵀ Rᵀ F and in r_z
    c11, c13, c31, c33 = Cm[0, 0], Cm[0, 2], Cm[2, 0], Cm[2, 2]
    inv_det = 1.0 / (c11 * c33 - c13 * c31)

    def rate_m(dv, spin_, rz_extra):
        rx = spin_ - dv[0]
        rz = rz_extra - dv[2]
        T = jnp.stack([(c33 * rx - c13 * rz) * inv_det, jnp.zeros_like(rx), (c11 * rz - c31 * rx) * inv_det])
        return _mv(Cm, T) + dv

    def parts(w):  # Rᵀ w = P0 + cψ P1 + sψ P2
        w1, w2 = dot(w, e1), dot(w, e2)
        z0 = jnp.zeros_like(w1)
        return (jnp.stack([dot(w, x), z0, z0]), jnp.stack([z0, w1, w2]), jnp.stack([z0, w2, -w1]))

    PT, PF = parts(Td_w), parts(F_w)
    dc, d1, d2 = (_mv(Cm, a) + _mv(DTm, b) for a, b in zip(PT, PF))
    zero = jnp.zeros((), dtype=dtype)
    a_c, a_1, a_2 = rate_m(dc, spin, zero), rate_m(d1, zero, zero), rate_m(d2, zero, zero)
    kv = rate_m(jnp.zeros(3, dtype=dtype), zero, jnp.ones((), dtype=dtype))  # ∂m/∂r_z
    b = jnp.stack([0.5 * (a_1[1] - a_2[2]), 0.5 * (a_2[1] + a_1[2])])
    target = jnp.stack([jnp.asarray(Omega_y_rad_s, dtype=dtype), jnp.asarray(Omega_z_rad_s, dtype=dtype)])
    r = target - b
    kk = kv[1] * kv[1] + kv[2] * kv[2]
    g1 = (kv[2] * r[0] - kv[1] * r[1]) / kk
    g2 = (kv[1] * r[0] + kv[2] * r[1]) / kk
    g = g1 * e1 + g2 * e2

    # planned wobble of the axis: δ(ψ) = ∫ (ω⊥(ψ) − ⟨ω⊥⟩) dψ / (2πf), from the harmonics of ω⊥
    m0, m1, m2 = a_c, a_1 + 2.0 * g2 * kv, a_2 - 2.0 * g1 * kv
    a_n = jnp.stack([m0[1] * e1 + m0[2] * e2, 0.5 * (m1[1] + m2[2]) * e1 + 0.5 * (m1[2] - m2[1]) * e2], axis=1)
    b_n = jnp.stack([-m0[2] * e1 + m0[1] * e2, 0.5 * (m2[1] - m1[2]) * e1 + 0.5 * (m1[1] + m2[2]) * e2], axis=1)
    rate = TWO_PI * f
    harm = jnp.asarray(_HARMONICS, dtype)
    wob_cos = -b_n / (harm * rate)
    wob_sin = a_n / (harm * rate)
    if not predict_axis:
        wob_cos, wob_sin = 0.0 * wob_cos, 0.0 * wob_sin
    # the measured axis sits on the wobble: start the mean axis at x_k − δ(ψ_k) × x_k
    delta_k = _wobble(wob_cos, wob_sin, jnp.asarray(phase_rad, dtype=dtype) - alpha)
    x_mean = normalize(x - cross(delta_k, x))
    return ModelFieldCommand(
        t0_s=jnp.asarray(t_s, dtype=dtype), phase0_rad=jnp.asarray(phase_rad, dtype=dtype), freq_Hz=f,
        amplitude_T=B0, axis=x_mean, omega_steer_rad_s=omega_s, spin_rad_s=spin, lag_rad=alpha,
        torque_steer_N_m=g, mobility_C=Cm, coupling_DT=DTm, force_N=F_w, torque_N_m=Td_w,
        moment_A_m2=mabs, predict=jnp.asarray(1.0 if predict_axis else 0.0, dtype=dtype),
        wobble_cos=wob_cos, wobble_sin=wob_sin,
    )


def synchronous_quat(params: SwimmerParams, x_B, phase_rad, freq_Hz, B0_T):
    """Body quaternion with axis ``x_B`` and the magnet at its steady lag behind a field of
    phase ``phase_rad`` (magnet angle φ − α in the heading basis): a steady-synchronous start."""
    x = normalize(as_float(x_B))
    alpha = lag_angle_rad(params, freq_Hz, B0_T)
    RM, _, _ = _magnet_frame(x, phase_rad - alpha)
    Q, _ = magnet_rotation(params)
    return matrix_to_quat(RM @ Q.T)  # body axes in world = R_M Qᵀ

