"""Sampled-data closed-loop rollout: ``lax.scan`` over camera frames.

Algorithm 1 of the paper as a loop: at each camera frame k (period
``substeps · dt_s``) the controller sees the plant state and returns a command;
the coils hold that command's field program for the frame while the plant is
integrated with ``substeps`` fixed steps of ``dt_s``:

    (c_k, u_k, log_k) = controller(c_{k−1}, x(t_k), t_k, key_k)
    x(t_{k+1}) = Φ_{dt}^{substeps}(x(t_k); B(t) = field_fn(u_k, t))

The core knows no particular controller: ``controller`` is any pure function
(the sensing model — noise, latency, dropped frames — lives inside it).  With
no controller the command is constant: an open-loop field program.

Batches: give the state trailing batch axes, ``(3, N)``/``(4, N)``; parameter
leaves may be shared or carry the same trailing axis.  The per-swimmer
controller is vmapped over that axis automatically.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from .fields import field_at
from . import kernels as kc
from .integrate import INTEGRATORS, NODE_OFFSETS, brownian_kick, noise_factor, plant_rates_of_field, step_with_fields
from .plant import PlantState, plant_kernel
from .swimmer import SwimmerParams, mobility_at

CHECKPOINT_POLICIES = (False, True, "frame", "physics", "substeps")

__all__ = ["CHECKPOINT_POLICIES", "RolloutConfig", "Trajectory", "rollout", "simulate_open_loop", "check_batch", "expand_shared",
           "batched_controller"]


class RolloutConfig(NamedTuple):
    """Static configuration (never traced; hashable)."""

    dt_s: float  # physics step (s)
    substeps: int  # physics steps per camera frame
    n_frames: int  # number of camera frames
    integrator: str = "rkmk4"  # "rkmk4" (order 4) or "lie_euler" (order 1)
    brownian: bool = False  # thermal noise from params.temperature_K (fluctuation–dissipation)
    # reverse mode (each substep is always rematerialised from its start state, see rollout):
    # False keeps every substep's start state; "physics" (or "substeps") rematerialises the
    # substeps of each frame and keeps the controller's residuals per frame (the cheaper
    # gradient); True (or "frame") rematerialises whole frames (least memory)
    checkpoint: bool | str = False

    @property
    def frame_period_s(self) -> float:
        return self.dt_s * self.substeps


class Trajectory(NamedTuple):
    """States at the camera frames (time axis first) and per-frame controller logs."""

    t_s: jnp.ndarray  # (n_frames + 1,)
    position_m: jnp.ndarray  # (n_frames + 1, 3[, N])
    quat: jnp.ndarray  # (n_frames + 1, 4[, N])
    log: Any  # controller log pytree, leaves (n_frames, ...[, N]); None without a controller


def _validate_config(config: RolloutConfig):
    if not isinstance(config, RolloutConfig):
        raise ValueError("config must be a RolloutConfig")
    if not (config.dt_s > 0):
        raise ValueError(f"config.dt_s must be > 0 s; got {config.dt_s}")
    if int(config.substeps) < 1 or int(config.n_frames) < 1:
        raise ValueError("config.substeps and config.n_frames must be ≥ 1")
    if config.checkpoint not in CHECKPOINT_POLICIES:
        raise ValueError(f"config.checkpoint must be one of {CHECKPOINT_POLICIES}; got {config.checkpoint!r}")
    if config.integrator not in INTEGRATORS:
        raise ValueError(f"config.integrator must be one of {sorted(INTEGRATORS)}; got {config.integrator!r}")


def check_batch(params: SwimmerParams, state: PlantState):
    """Batch shape of ``state``; ValueError naming the argument on a mismatch."""
    if state.position_m.shape[:1] != (3,) or state.quat.shape[:1] != (4,):
        raise ValueError("state.position_m must be (3[, N]) and state.quat (4[, N]) (component-first)")
    batch = state.position_m.shape[1:]
    if state.quat.shape[1:] != batch:
        raise ValueError(f"state.quat batch shape {state.quat.shape[1:]} != state.position_m batch shape {batch}")
    for name in params._fields:
        shape = jnp.shape(getattr(params, name))[_LEAD.get(name, 0):]
        if shape not in ((), batch):
            raise ValueError(f"params.{name} has batch shape {shape}; expected () or {batch} to match the state")
    return batch


_LEAD = {"mobility_ref": 2, "moment_body_A_m2": 1, "disturbance_force_N": 1,
         "disturbance_torque_N_m": 1, "field_gradient_T_per_m": 2}


def expand_shared(params: SwimmerParams, batch) -> SwimmerParams:
    """Give shared (unbatched) leaves singleton batch axes so they broadcast."""
    nb = len(batch)

    def fix(name, a):
        a = jnp.asarray(a)
        if nb and a.ndim == _LEAD.get(name, 0):
            return a.reshape(a.shape + (1,) * nb)
        return a

    return SwimmerParams(*(fix(n, getattr(params, n)) for n in params._fields))


def batched_controller(controller: Callable, batch: tuple) -> Callable:
    """The per-swimmer ``controller`` as one call for the batch (trailing axis N of ``batch``).

    A controller may draw its randomness for the whole batch at once
    (``controller.draw_batch(key, n)`` → a pytree with a trailing axis n, handed to each swimmer
    in place of its key) instead of one key split per swimmer."""
    if not batch:
        return controller
    if len(batch) != 1:
        raise ValueError("closed-loop rollouts take one batch axis (3, N)")
    n = batch[0]
    draw = getattr(controller, "draw_batch", None)

    def ctrl(c, x, t, k):
        if draw is not None:
            return jax.vmap(controller, in_axes=(-1, -1, None, -1), out_axes=-1)(c, x, t, draw(k, n))
        keys = jax.random.split(k, n)
        return jax.vmap(controller, in_axes=(-1, -1, None, 0), out_axes=-1)(c, x, t, keys)

    return ctrl


def rollout(
    params: SwimmerParams,
    state0: PlantState,
    config: RolloutConfig,
    *,
    command=None,
    field_fn: Callable = field_at,
    controller: Callable | None = None,
    ctrl_state=None,
    key=None,
    t0_s: float = 0.0,
    frame0=0,
    return_carry: bool = False,
):
    """Integrate the plant over ``config.n_frames`` camera frames.

    ``field_fn(command, t_s) -> B_world`` (T, shape (3[, N])); the default
    evaluates a field program (:func:`helixjax.fields.field_at`).  Without a
    controller, ``command`` is that constant program.  With one,
    ``controller(ctrl_state, state, t_s, key) -> (ctrl_state, command, log)``
    is called once per frame for one swimmer (vmapped over a batch).
    ``key`` (a PRNG key) feeds the Brownian noise and the controller.
    A ``field_fn`` may carry ``field_fn.table(command, ts) -> (B, log)``: the field at all
    the nodes ``ts`` of a frame at once (B a 3-tuple of (nodes[, N]) arrays) and a dict
    (or None) merged into the controller's log of the frame; else ``field_fn`` is mapped
    over the nodes.  Works under ``jax.jit`` (``config``, ``field_fn`` and ``controller`` static),
    ``jax.vmap`` and ``jax.grad``.

    Continuing a run in pieces: ``frame0`` (an int, may be traced) is the index of the first
    frame — frame k starts at ``t0_s + k T_f`` and draws its noise from ``fold_in(key, k)`` —
    and ``return_carry=True`` returns ``(trajectory, carry)``, ``carry = (state, ctrl_state,
    command)`` at the end, to pass back as ``state0``, ``ctrl_state``, ``command`` with
    ``frame0 + n_frames``: the pieces are the frames of one long rollout (with a controller
    the command is None: each frame makes its own, and a ``command`` passed in is not used).
    """
    _validate_config(config)
    batch = check_batch(params, state0)
    if controller is None and command is None:
        raise ValueError("rollout needs a `command` (field program) or a `controller`")
    if key is None:
        if config.brownian:
            raise ValueError("config.brownian=True needs a PRNG `key`")
        key = jax.random.PRNGKey(0)
    params = expand_shared(params, batch)
    M = mobility_at(params)
    L = noise_factor(params, config.dt_s) if config.brownian else None
    dt = config.dt_s
    n_sub = int(config.substeps)

    ctrl = batched_controller(controller, batch) if controller is not None else None

    # a run-time array of ones (not foldable by XLA): dividing the stage rates by it makes
    # XLA materialise them once instead of recomputing them inside every consumer.  Never
    # differentiated (stop_gradient): a state0 that carries a tangent (the tuner's) would
    # otherwise add a −x·ṫ/one² term to every one of those divisions
    one = 1.0 + 0.0 * jax.lax.stop_gradient(state0.position_m[0])
    fdtype = state0.position_m.dtype  # the loop's float type (times too): that of the state
    pk = plant_kernel(params, M, one)
    nb = len(batch)

    rates_b = plant_rates_of_field(pk)
    # the distinct node times of a frame on a grid of dt/m (RK4: m = 2, the end node of one
    # substep is the start node of the next, so 2·substeps + 1 evaluations instead of 3·substeps)
    offsets = NODE_OFFSETS[config.integrator]
    m = 2 if any(c % 1.0 for c in offsets) else 1
    node_idx = tuple(int(round(c * m)) for c in offsets)

    # reverse mode: every substep is rematerialised from its start (p, q).  Kept, the VJP of a
    # step stores each scalar intermediate of the component kernels as its own residual stack,
    # and XLA's fusion duplicates the long scalar chains that read them: the gradient of a
    # 0.5 s open-loop rollout compiled ~2.5x slower and ran ~2.7x slower than with the
    # recomputation (benchmarks/README.md).  The forward program is unchanged.
    def _step(p, q, fields):
        return step_with_fields(config.integrator, rates_b, p, q, dt, fields)

    step = jax.checkpoint(_step)

    own_table = getattr(field_fn, "table", None)

    def field_table(cmd, ts):
        """The frame's field at the nodes ``ts`` as 3 arrays (nodes[, N]) and the field's log."""
        if own_table is not None:  # the program's own table (e.g. all nodes × batch in one program)
            comps, flog = own_table(cmd, ts)
        else:
            tab = jax.vmap(lambda t: field_fn(cmd, t))(ts)  # (nodes, 3[, N])
            comps, flog = tuple(tab[:, i] for i in range(3)), None
        return tuple(c.reshape(c.shape + (1,) * (nb + 1 - c.ndim)) for c in comps), flog

    def physics(state, t_start, cmd, k):
        # the field planned for the frame: it depends on the command and on time only, so it
        # is evaluated at every node of every substep in one batched call, outside the serial
        # substep loop (the same values as evaluating it inside the steps)
        # nodes m·i + j, i < n_sub, j in node_idx: the last substep's end node is m·(n_sub − 1) + max j
        ts = t_start + (dt / m) * jnp.arange(m * (n_sub - 1) + max(node_idx) + 1, dtype=fdtype)
        table, flog = field_table(cmd, ts)
        shape = state.position_m.shape[1:]

        def sub(i, carry):
            p, q = carry
            fields = tuple(tuple(jax.lax.dynamic_index_in_dim(c, m * i + j, keepdims=False) for c in table)
                           for j in node_idx)
            p, q = step(p, q, fields)
            if L is not None:
                p, q = brownian_kick(L, p, q, jax.random.fold_in(k, i))
            return p, q

        bc = lambda c: tuple(jnp.broadcast_to(x, shape) for x in kc.unstack(c))  # noqa: E731
        p, q = jax.lax.fori_loop(0, n_sub, sub, (bc(state.position_m), bc(state.quat)))
        return PlantState(jnp.stack(p), jnp.stack(q)), flog

    def frame(carry, k_index):
        # with a controller the command is made afresh each frame and not carried (the scan
        # carry needs no command structure up front: no extra trace of the controller)
        state, c = carry
        t = jnp.asarray(t0_s + k_index * config.frame_period_s, fdtype)  # k_index: the frame's index in the whole run
        k_frame = jax.random.fold_in(key, k_index)
        k_ctrl, k_plant = jax.random.split(k_frame)
        log, cmd = None, command
        if ctrl is not None:
            c, cmd, log = ctrl(c, state, t, k_ctrl)
        state, flog = physics(state, t, cmd, k_plant)
        if isinstance(log, dict) and isinstance(flog, dict):
            log = {**log, **flog}  # the field's own log of the frame (e.g. coil currents at its start)
        return (state, c), (state, log)

    if config.checkpoint in ("physics", "substeps"):
        physics = jax.checkpoint(physics)
    body = jax.checkpoint(frame) if config.checkpoint in (True, "frame") else frame
    (state, c), (states, logs) = jax.lax.scan(body, (state0, ctrl_state), frame0 + jnp.arange(config.n_frames))
    carry = (state, c, None if ctrl is not None else command)
    t = t0_s + (frame0 + jnp.arange(config.n_frames + 1)) * config.frame_period_s
    pos = jnp.concatenate([state0.position_m[None], states.position_m], axis=0)
    quat = jnp.concatenate([state0.quat[None], states.quat], axis=0)
    traj = Trajectory(t, pos, quat, logs)
    return (traj, carry) if return_carry else traj


def simulate_open_loop(params, state0, program, config, key=None, field_fn=field_at) -> Trajectory:
    """Open-loop rollout under a fixed field program (jit-compiled once per config)."""
    return _open_loop_jit(params, state0, program, key, config=config, field_fn=field_fn)


def _open_loop(params, state0, program, key, *, config, field_fn):
    return rollout(params, state0, config, command=program, field_fn=field_fn, key=key)


_open_loop_jit = jax.jit(_open_loop, static_argnames=("config", "field_fn"))
