"""The closed loop on a rig: one camera frame in, the coil currents and voltages out.

On a rig (DESIGN §1.4) the cameras replace the simulated sensing and the coils replace the
simulated field.  Per camera frame k the tracker gives the pose of frame k (a log v1 row:
the tracked point O_G + ℓ_t x_B, θd, θi, valid); :func:`make_rig_controller`'s ``step`` runs
the same decision as the simulated loop (:func:`.closed_loop.make_follow_decision`: the
projection s_k, the errors of eq. 6, the chained-form law (25)–(29), the field synthesis
(30)–(31) or the model-based one) and returns the frame's field program sampled over the
frame: the field B (T), the coil currents I = B/k (A) and voltages U = R I + L dI/dt (V)
with the coil limits applied (the field scaled uniformly so no current or voltage exceeds its
limit, :func:`.actuation.coils.limit_components`) — what the coil drivers are to play until
the next frame.  The field between samples is the command's known function of time
(``RigController.coil_program`` evaluates it at any instants, e.g. a DAC's own clock).

Timing: the rotating field's phase is carried from frame to frame by the *measured* frame
times, so a late frame does not make the field jump: the phase at ``t_s`` is the previous
command's phase advanced by 2πf (t_s − t_prev).  The loop's filters assume the nominal
frame period.

Everything here is a pure function of pytrees (jit, vmap: several swimmers or rigs at once);
:class:`RigLoop` is the stateful convenience for a Python control loop (numpy in and out,
one compiled step).  Built from files like ``helixjax follow``:
:func:`helixjax.control.follow.make_rig_loop`.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from helixjax.plant import PlantState
from helixjax.rotations import axis_from_angles, quat_from_angles

from .actuation.coils import HelmholtzCoils, default_coils, drive_A_V, field_table_and_rate, limit_components
from .actuation.sensing import Measurement
from .closed_loop import FollowConfig, FollowParams, FollowState, init_follow_state, initial_path_parameter, \
    make_follow_decision
from .synthesis import advance_phase, synthesis_field_fn

__all__ = ["RigState", "RigFrame", "RigController", "make_rig_controller", "RigLoop", "DEFAULT_SAMPLES_PER_FRAME"]

DEFAULT_SAMPLES_PER_FRAME = 40  # 1 kHz at the paper's 25 Hz camera


class RigState(NamedTuple):
    """The rig controller's memory: the loop's (:class:`.closed_loop.FollowState`) and the time
    of the last frame (s)."""
    follow: FollowState
    t_prev_s: jnp.ndarray


class RigFrame(NamedTuple):
    """What one frame's step returns (n = samples per frame; times from the frame's t_s on)."""
    t_s: jnp.ndarray  # (n,) sample times t_s + T_f · i / n (s)
    field_T: jnp.ndarray  # (n, 3) world field the coils make (after the limits)
    current_A: jnp.ndarray  # (n, 3) coil-pair currents (x, y, z pairs)
    voltage_V: jnp.ndarray  # (n, 3) coil-pair voltages R I + L dI/dt
    coil_saturated: jnp.ndarray  # (n,) bool: the request exceeded a limit (the field was scaled down)
    Omega_cmd_rad_s: jnp.ndarray  # (2,) the law's heading rates (Ω_y, Ω_z) about the measured axis
    errors: jnp.ndarray  # (5,) (s, d_y, θde, d_z, θie) of the steering point (m, m, rad, m, rad)
    used_measurement: jnp.ndarray  # bool: the frame's pose was used (valid and finite); else dead reckoning
    command: object  # the frame's field command (the synthesis's pytree), for coil_program


class RigController(NamedTuple):
    """``init(position_m, theta_d_rad, theta_i_rad, t_s=0.0, s0_m=None) -> RigState`` and
    ``step(state, position_m, theta_d_rad, theta_i_rad, valid, t_s) -> (RigState, RigFrame)``
    (pure, jit- and vmap-able); ``coil_program(command, ts_s) -> (field_T, current_A,
    voltage_V, saturated)`` at any times (n,) (arrays (n, 3), (n,))."""
    init: Callable
    step: Callable
    coil_program: Callable
    frame_period_s: float
    samples_per_frame: int


def make_rig_controller(path, follow_params: FollowParams, config: FollowConfig = FollowConfig("model"),
                        frame_period_s: float | None = None, coils: HelmholtzCoils | None = None,
                        samples_per_frame: int = DEFAULT_SAMPLES_PER_FRAME,
                        tracked_point_offset_m: float = 0.0) -> RigController:
    """The controller of :func:`.closed_loop.make_follow_controller` for a rig.

    ``path``: the steering path (``on_path_setup(...)[1].steering.path`` as ``helixjax follow``
    uses); ``follow_params``: gains, model, compensation angles (closed over: a rig runs one
    swimmer with fixed parameters); ``config.sensor`` is not used (the rig's tracker measures);
    ``frame_period_s``: nominal camera period (default ``config.sensor.frame_period_s``);
    ``tracked_point_offset_m``: ℓ_t of the tracker's point O_G + ℓ_t x_B (log v1 meta key
    ``tracked_point_offset_m``), subtracted before the controller sees the position.
    A frame whose pose is not valid or not finite is treated as lost (dead reckoning from
    the last pose and command, as in simulation).
    """
    Tf = float(config.sensor.frame_period_s if frame_period_s is None else frame_period_s)
    if not (math.isfinite(Tf) and Tf > 0):
        raise ValueError(f"frame_period_s must be > 0; got {frame_period_s!r}")
    n = int(samples_per_frame)
    if n < 1:
        raise ValueError(f"samples_per_frame must be ≥ 1; got {samples_per_frame!r}")
    coils = default_coils() if coils is None else coils
    decide, _ = make_follow_decision(path, config, Tf, coils)
    base_fn = synthesis_field_fn(config.synthesis)
    fp = follow_params
    ell = float(tracked_point_offset_m)

    def init(position_m, theta_d_rad, theta_i_rad, t_s=0.0, s0_m=None) -> RigState:
        p = jnp.asarray(position_m, jnp.float64)
        x_B = axis_from_angles(theta_d_rad, theta_i_rad)
        state0 = PlantState(p - ell * x_B, quat_from_angles(theta_d_rad, theta_i_rad))
        s0 = initial_path_parameter(path, state0.position_m) if s0_m is None else s0_m
        fs = init_follow_state(state0, s0, config)
        return RigState(fs, jnp.asarray(t_s, p.dtype) - Tf)

    def coil_program(command, ts_s):
        B, dB = field_table_and_rate(base_fn, command, jnp.asarray(ts_s))
        Bl, log = limit_components(coils, B, dB)
        if config.coil_limits:
            return jnp.stack(Bl, -1), jnp.stack(log.current_A, -1), jnp.stack(log.voltage_V, -1), log.saturated
        # the request as it is (the log still says where it exceeds a limit)
        I, U = drive_A_V(coils, jnp.stack(B), jnp.stack(dB))
        return jnp.stack(B, -1), jnp.moveaxis(I, 0, -1), jnp.moveaxis(U, 0, -1), log.saturated

    def step(state: RigState, position_m, theta_d_rad, theta_i_rad, valid, t_s):
        fs = state.follow
        p = jnp.asarray(position_m, fs.pred_p_m.dtype)
        td, ti = jnp.asarray(theta_d_rad, p.dtype), jnp.asarray(theta_i_rad, p.dtype)
        ok = jnp.asarray(valid, bool) & jnp.all(jnp.isfinite(p)) & jnp.isfinite(td) & jnp.isfinite(ti)
        td, ti = jnp.where(ok, td, 0.0), jnp.where(ok, ti, 0.0)
        p_G = jnp.where(ok, p, 0.0) - ell * axis_from_angles(td, ti)
        t = jnp.asarray(t_s, p.dtype)
        # the field phase at t from the previous frame's, advanced by the measured interval
        # (the state holds it advanced by the nominal period)
        fs = fs._replace(phase_rad=advance_phase(fs.phase_rad, fp.freq_Hz, (t - state.t_prev_s) - Tf))
        new, cmd, log = decide(fs, fp, Measurement(p_G, td, ti, ok), t)
        ts = t + (Tf / n) * jnp.arange(n, dtype=p.dtype)
        B, cur, vol, sat = coil_program(cmd, ts)
        frame = RigFrame(ts, B, cur, vol, sat, jnp.stack([log["Omega_y_cmd"], log["Omega_z_cmd"]]),
                         log["q_steering"], ok, cmd)
        return RigState(new, t), frame

    return RigController(init, step, coil_program, Tf, n)


class RigLoop:
    """A :class:`RigController` with its state, for a Python loop on a rig::

        loop = RigLoop(controller, position_m, theta_d_rad, theta_i_rad, t_s)
        while running:
            p, td, ti, valid, t = tracker.next_frame()
            frame = loop.step(t, p, td, ti, valid)      # numpy arrays
            coils.play(frame.t_s, frame.current_A)      # or frame.voltage_V

    One compiled step (the first call compiles, seconds; later calls take ~0.1–1 ms on a CPU).
    """

    def __init__(self, controller: RigController, position_m, theta_d_rad, theta_i_rad, t_s=0.0):
        self.controller = controller
        p = self._position(position_m)
        td, ti = self._number("theta_d_rad", theta_d_rad, "rad"), self._number("theta_i_rad", theta_i_rad, "rad")
        self.state = controller.init(p, td, ti, self._time(t_s))
        self._step = jax.jit(controller.step)
        self._program = jax.jit(controller.coil_program)
        self._t_prev = None

    @staticmethod
    def _position(position_m):
        p = np.asarray(position_m, dtype=np.float64)
        if p.shape != (3,):
            raise ValueError(f"position_m must be 3 numbers (m); got shape {p.shape}")
        return p

    @staticmethod
    def _number(name, v, unit):
        try:
            return float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number ({unit}); got {v!r}") from None

    def _time(self, t_s):
        t = self._number("t_s", t_s, "s")
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite (s); got {t_s!r}")
        return t

    def step(self, t_s, position_m, theta_d_rad, theta_i_rad, valid=True) -> RigFrame:
        """The coil program to play from ``t_s`` (s, the rig's clock, increasing: now, not the
        image's exposure time) given the tracker's latest pose: a RigFrame of numpy arrays.
        A lost frame: ``valid=False`` (the values are then ignored, may be NaN)."""
        t = self._time(t_s)
        if self._t_prev is not None and t <= self._t_prev:
            raise ValueError(f"t_s must increase from frame to frame; got {t} after {self._t_prev}")
        p = self._position(position_m)
        td, ti = self._number("theta_d_rad", theta_d_rad, "rad"), self._number("theta_i_rad", theta_i_rad, "rad")
        if valid and not (np.all(np.isfinite(p)) and math.isfinite(td) and math.isfinite(ti)):
            raise ValueError(f"frame at t_s={t}: valid=True with a non-finite pose (position {p}, θd {td}, θi {ti}); "
                             "pass valid=False for a lost frame")
        self.state, frame = self._step(self.state, p, td, ti, bool(valid), t)
        self._t_prev = t
        return jax.tree_util.tree_map(np.asarray, frame)

    def coil_program(self, command, ts_s):
        """(field_T, current_A, voltage_V, saturated) of a frame's ``command`` at the times ``ts_s``
        (e.g. past the frame's end while the next frame is late), numpy arrays."""
        return tuple(np.asarray(a) for a in self._program(command, np.asarray(ts_s, dtype=np.float64)))
