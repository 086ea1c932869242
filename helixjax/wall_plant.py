"""Wall-aware plant: mobility of pose beside plane walls + steric contact, batched rollout.

Walls are planes {x : n_W · x = c} (world frame, n_W the unit normal into the fluid).  For
one swimmer at pose (p, R), B the world field (T):

    h_k   = n_k · p − c_k                         height of O_G above wall k (m)
    M     = (μ_ref/μ) [M_free + ΔM_B(table, Rᵀ n, h)]   one wall (:mod:`helixjax.wall`); several: the
            resistance corrections superposed, M⁻¹ = R_free + Σ_k [(M_free + ΔM_k)⁻¹ − R_free]
    F_c,k = Σ_j F₀ exp(−g_kj / λ) n_k  at the contact points X_kj    (steric repulsion)
    [v_B; Ω_B] = M [F_B + Rᵀ ΣF_c;  T_B + Rᵀ Σ (R X_kj) × F_c,kj]

with F_B, T_B the free plant's wrench (:func:`helixjax.plant.wrench_body`: magnetic torque,
net weight, gradient force, disturbances), g_kj the gaps of the envelope's contact points
(tail ends, head; :func:`helixjax.wall.envelope_gaps`).  The repulsion is smooth (C^∞), so
rollouts stay differentiable; against a steady load F it settles at the gap λ ln(F₀/F),
so the body stays off the wall while F < F₀ (λ = ``range_m``, F₀ = ``force_N``; the exponent is
capped at 30, reached only 30 λ inside a wall, so a start inside a wall cannot overflow).  The torque
of the contact force about O_G lets the body pivot and roll along the wall.  Explicit
integration is stable while dt · |M_⊥| F/λ ≲ 1 (:func:`default_contact` picks λ).

``twist(model, params, p, q, B)`` is written for one swimmer; :func:`rollout` (open or closed
loop, the controller interface of :func:`helixjax.rollout.rollout`) vmaps it over a batch
(state (3, N)/(4, N)); see docs/hydrodynamics.md.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .fields import field_at
from .plant import PlantState, wrench_body
from .rotations import quat_mul, quat_normalize, quat_to_matrix
from .swimmer import SwimmerParams
from .wall import WallTable, envelope_gaps, wall_mobility

__all__ = ["Walls", "Contact", "WallModel", "wall_model", "default_contact", "contact_wrench_body", "twist",
           "min_gap_m", "rollout", "rollout_open_loop", "mobility_at_pose"]


class Walls(NamedTuple):
    """Plane walls: unit normals (K, 3) into the fluid (world) and offsets c (K,) (m)."""

    normal_world: jnp.ndarray
    offset_m: jnp.ndarray


class Contact(NamedTuple):
    """Steric repulsion F₀ exp(−g/λ) per contact point."""

    force_N: jnp.ndarray
    range_m: jnp.ndarray


class WallModel(NamedTuple):
    walls: Walls
    table: WallTable
    contact: Contact


def wall_model(table: WallTable, normals_world, offsets_m, contact: Contact) -> WallModel:
    """Bundle walls (normals normalised), table and contact into a :class:`WallModel` pytree."""
    n = jnp.atleast_2d(jnp.asarray(normals_world, dtype=float))
    n = n / jnp.linalg.norm(n, axis=1, keepdims=True)
    return WallModel(Walls(n, jnp.atleast_1d(jnp.asarray(offsets_m, dtype=float))), table, contact)


def default_contact(load_N, mobility_perp_m_per_N_s, dt_s, min_range_m, safety=0.25, force_factor=50.0) -> Contact:
    """λ = max(min_range_m, dt |M_⊥| F / safety) (explicit-step stability at the load F), F₀ = force_factor · F."""
    lam = max(float(min_range_m), float(dt_s) * float(mobility_perp_m_per_N_s) * float(load_N) / safety)
    return Contact(jnp.asarray(force_factor * float(load_N)), jnp.asarray(lam))


def _heights(walls: Walls, p):
    return walls.normal_world @ p - walls.offset_m


def contact_wrench_body(model: WallModel, p, Rm):
    """Contact force and torque about O_G in the body frame, (3,), (3,), for one swimmer."""
    F = jnp.zeros(3, p.dtype)
    T = jnp.zeros(3, p.dtype)
    hs = _heights(model.walls, p)
    for k in range(model.walls.normal_world.shape[0]):
        nB = Rm.T @ model.walls.normal_world[k]
        gaps, pts = envelope_gaps(model.table.body, nB, hs[k])
        active = jnp.stack([model.table.body.tail_radius_m > 0, model.table.body.tail_radius_m > 0, model.table.body.head_radius_m > 0])
        mag = jnp.where(active, model.contact.force_N * jnp.exp(jnp.minimum(-gaps / model.contact.range_m, 30.0)), 0.0)
        f = mag[:, None] * nB[None, :]
        F = F + f.sum(0)
        T = T + jnp.cross(pts, f).sum(0)
    return F, T


def min_gap_m(model: WallModel, p, q):
    """Smallest envelope gap over walls and contact points (m), one swimmer."""
    Rm = quat_to_matrix(q)
    hs = _heights(model.walls, p)
    gs = [envelope_gaps(model.table.body, Rm.T @ model.walls.normal_world[k], hs[k])[0]
          for k in range(model.walls.normal_world.shape[0])]
    return jnp.min(jnp.concatenate(gs))


def mobility_at_pose(model: WallModel, params: SwimmerParams, p, q):
    """Body-frame 6×6 mobility about O_G beside the walls at pose (p, q), at params' reference viscosity."""
    Rm = quat_to_matrix(q)
    M = params.mobility_ref
    hs = _heights(model.walls, p)
    K = model.walls.normal_world.shape[0]
    dMs = [wall_mobility(model.table, Rm.T @ model.walls.normal_world[k], hs[k])
           * (model.table.viscosity_Pa_s / params.reference_viscosity_Pa_s) for k in range(K)]
    if K == 1:
        M = M + dMs[0]
    else:
        # several walls: superpose the corrections of the RESISTANCE, R = R_free + Σ_k [(M_free + ΔM_k)⁻¹ − R_free];
        # summing the mobility corrections overshoots (two walls each lowering the same entry by 50–80 %
        # gave an indefinite M in a corner, and a blow-up); the resistance sum stays SPD
        R0 = jnp.linalg.inv(M)
        M = jnp.linalg.inv(R0 + sum(jnp.linalg.inv(M + d) - R0 for d in dMs))
    return M


def twist(model: WallModel, params: SwimmerParams, p, q, B_world_T):
    """World velocity of O_G (m/s) and body angular velocity (rad/s) of one swimmer beside the walls."""
    Rm = quat_to_matrix(q)
    w = wrench_body(params, PlantState(p, q), B_world_T)
    Fc, Tc = contact_wrench_body(model, p, Rm)
    wrench = w + jnp.concatenate([Fc, Tc])
    M = mobility_at_pose(model, params, p, q)
    tw = (M @ wrench) * (params.reference_viscosity_Pa_s / params.viscosity_Pa_s)
    return Rm @ tw[:3], tw[3:]


def _rk4(model, params, program, field_fn, t, p, q, dt):
    """Classical RK4 on (p, q), q̇ = ½ q ⊗ (0, Ω_B), normalised (order 4, as integrate.qrk4_step)."""

    @jax.jit  # traced once for the four stages (the same shapes): the field and the wall table are long to trace
    def f(tt, pp, qq):
        v, w = twist(model, params, pp, qq, field_fn(program, tt))
        return v, 0.5 * quat_mul(qq, jnp.concatenate([jnp.zeros(1, w.dtype), w]))

    h = 0.5 * dt
    v1, d1 = f(t, p, q)
    v2, d2 = f(t + h, p + h * v1, q + h * d1)
    v3, d3 = f(t + h, p + h * v2, q + h * d2)
    v4, d4 = f(t + dt, p + dt * v3, q + dt * d3)
    return p + dt / 6 * (v1 + 2 * v2 + 2 * v3 + v4), quat_normalize(q + dt / 6 * (d1 + 2 * d2 + 2 * d3 + d4))


def _param_axes(params: SwimmerParams, n: int):
    lead = {"mobility_ref": 2, "moment_body_A_m2": 1, "disturbance_force_N": 1, "disturbance_torque_N_m": 1,
            "field_gradient_T_per_m": 2}
    return SwimmerParams(*(-1 if jnp.ndim(x) > lead.get(f, 0) and jnp.shape(x)[-1] == n else None
                           for f, x in params._asdict().items()))


def rollout(model: WallModel, params: SwimmerParams, state0: PlantState, dt_s: float, substeps: int, n_frames: int, *,
            command=None, field_fn=field_at, controller=None, ctrl_state=None, key=None, t0_s: float = 0.0):
    """Sampled-data rollout beside walls, the wall-aware twin of :func:`helixjax.rollout.rollout`.

    Per camera frame k (period substeps · dt_s): ``controller(c, PlantState(p, q), t_k, key) ->
    (c, command, log)`` for one swimmer (vmapped over the batch; ``ctrl_state`` leaves carry the
    trailing batch axis), then ``substeps`` RK4 steps under ``field_fn(command, t)``.  Without a
    controller ``command`` is a fixed field program shared by the batch.  ``state0`` (3, N)/(4, N).
    Returns positions (n_frames + 1, 3, N), quaternions (n_frames + 1, 4, N), the smallest
    envelope gap of each frame's substeps (n_frames, N) and the controller logs (leaves
    (n_frames, ..., N); None without a controller).  jit with static dt_s/substeps/n_frames/
    field_fn/controller.

    The batch is vmapped inside the frame loop (the controller per frame, the RK4 step per
    substep), not around it: a vmap around the scan re-batches the traced loop bodies (the
    Fig. 9 closed loop's trace under cProfile 18.6 → 9.0 s; 6.5 s with the one traced RK4 stage of
    :func:`_rk4`); the arithmetic is the same.
    """
    if controller is None and command is None:
        raise ValueError("rollout needs a `command` (field program) or a `controller`")
    n = state0.position_m.shape[-1]
    key = jax.random.PRNGKey(0) if key is None else key
    keys = jax.random.split(key, n)
    table = getattr(field_fn, "table", None)  # (helixjax.rollout: a frame table with a log)
    p_axes = _param_axes(params, n)

    def decide(c, p, q, t, k_i, k):
        c, cmd, log = controller(c, PlantState(p, q), t, jax.random.fold_in(k_i, k))
        if isinstance(log, dict) and table is not None:  # the field's own log at the frame start
            flog = table(cmd, jnp.reshape(jnp.asarray(t, p.dtype), (1,)))[1]
            log = {**log, **flog} if isinstance(flog, dict) else log
        return c, cmd, log

    def step(prm, cmd, t, p, q):
        p, q = _rk4(model, prm, cmd, field_fn, t, p, q, dt_s)
        return p, q, min_gap_m(model, p, q)

    decide_b = jax.vmap(decide, in_axes=(-1, -1, -1, None, 0, None), out_axes=-1)
    step_b = jax.vmap(step, in_axes=(p_axes, None if controller is None else -1, None, -1, -1), out_axes=-1)

    def frame(carry, k):
        p, q, c = carry
        t = t0_s + k * (substeps * dt_s)
        log, cmd = None, command
        if controller is not None:
            c, cmd, log = decide_b(c, p, q, t, keys, k)

        def sub(i, cc):
            pp, qq, g = cc
            pp, qq, gi = step_b(params, cmd, t + i * dt_s, pp, qq)
            return pp, qq, jnp.minimum(g, gi)

        p, q, g = jax.lax.fori_loop(0, substeps, sub, (p, q, jnp.full((n,), jnp.inf, state0.position_m.dtype)))
        return (p, q, c), (p, q, g, log)

    p0, q0 = state0.position_m, state0.quat
    _, (P, Q, G, logs) = jax.lax.scan(frame, (p0, q0, ctrl_state), jnp.arange(n_frames))
    return jnp.concatenate([p0[None], P]), jnp.concatenate([q0[None], Q]), G, logs


def rollout_open_loop(model: WallModel, params: SwimmerParams, state0: PlantState, program, dt_s: float,
                      substeps: int, n_frames: int, field_fn=field_at):
    """Open-loop :func:`rollout` under a fixed field program: (positions, quaternions, gaps)."""
    P, Q, G, _ = rollout(model, params, state0, dt_s, substeps, n_frames, command=program, field_fn=field_fn)
    return P, Q, G
