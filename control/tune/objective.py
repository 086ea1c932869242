"""The tuner's objective (package docstring, "Objective") and the :class:`Tuner`: its two
compiled functions, the smooth-surrogate value and gradient and the true-controller evaluation."""

from __future__ import annotations

import math

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.compile_options import fast_compile_options
from helixjax.rollout import RolloutConfig
from helixjax.scale import swimmer_scale

from .params import apply_log_gains, apply_theta, climb_bound, log_gains_from_theta
from .scenarios import Scenarios
from .settings import (TuneSettings, check_settings, evaluation_frames, physics_step, rollout_checkpoint,
                       settings_length_scale)
from ..closed_loop import FollowConfig, chosen_point_offset_m, follow_rollout, true_errors
from ..on_path import scaled_steering_path
from ..scenarios import default_predict_latency
from ..actuation.coils import default_coils
from ..actuation.sensing import SensorConfig

__all__ = ["objective_terms", "pooled_rms", "pooled_rms_mm", "COMPILER_OPTIONS", "Tuner"]

def _true_d2_mm2(traj, path, fp, unit_m=1e-3):
    """|d|² in units of ``unit_m``² (mm² for the paper's swimmer) of the true pose per frame, (T, N)."""
    di, dd, ell = fp.law.delta_theta_i_rad, fp.law.delta_theta_d_rad, chosen_point_offset_m(fp)
    # errors of the chosen body point (O_G + o x_B) on the reference path; δ enters only the angles
    te = jax.vmap(lambda P, Q, a, b, l: jnp.stack(true_errors(path, P, Q, a, b, l), axis=1),
                  in_axes=(-1, -1, _ax(dd), _ax(di), _ax(ell)), out_axes=-1)
    q = te(traj.position_m[1:], traj.quat[1:], dd, di, ell)  # (T, 5, N)
    return (q[:, 1] ** 2 + q[:, 3] ** 2) / unit_m**2


def objective_terms(traj, path, fp, rcfg, s: TuneSettings, coils=None):
    """Objective terms of a batched trajectory (module docstring); returns a dict of arrays:
    ``J`` (scalar), ``rms_m`` (N,) RMS distance over the run per scenario, ``late_rms_m`` (N,),
    ``effort``, ``sat``."""
    coils = default_coils() if coils is None else coils
    d2 = _true_d2_mm2(traj, path, fp, s.length_unit_m)
    T = d2.shape[0]
    k_late = min(int(s.settle_frac * T), T - 1)  # static
    ms, ms_late = jnp.mean(d2, axis=0), jnp.mean(d2[k_late:], axis=0)
    I = traj.log["current_A"]  # (T, 3, N)
    Imax = jnp.asarray(coils.current_limit_A)[None, :, None]
    effort = jnp.mean((I / Imax) ** 2)
    sat = jnp.mean(1.0 - traj.log["coil_scale"])
    # pooled over scenarios and frames (every scenario has T frames)
    J = jnp.sqrt(jnp.mean(ms) + 1e-12) + s.w_settle * jnp.sqrt(jnp.mean(ms_late) + 1e-12) + s.w_effort * effort + \
        s.w_sat * sat
    u = s.length_unit_m
    return dict(J=J, rms_m=jnp.sqrt(ms + 1e-12) * u, late_rms_m=jnp.sqrt(ms_late + 1e-12) * u, effort=effort,
                sat=sat)


def _ax(a):
    return -1 if jnp.ndim(a) > 0 else None


def _carry_theta_tangent(state0, theta):
    """``state0`` − 0·θ₀²: the same values to the bit (z = 0·θ₀² is +0, and x − (+0) = x for every
    x, −0 included), but under ``jax.jvp`` (and the vmap over the tangent basis) its tangent is
    a zero array that depends on θ instead of a symbolic zero.  The closed loop's scan carry then
    starts with the tangent (and batch) structure it has after the first frame, and JAX's
    fixed-point passes over the scan body — which carries have tangents (``jvp``), which are
    batched (``vmap``) — stop after one trace instead of re-tracing the frame and its substep
    loop: tracing the default tune gradient 5.4 → 2.8 s, the same compiled program
    (benchmarks/README.md, session 12)."""
    z = 0.0 * jnp.square(theta[0])
    return jax.tree_util.tree_map(lambda x: x - z.astype(x.dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                                  state0)


def pooled_rms(ms_mm2, unit_m=1e-3):
    """Pooled RMS (m) of per-scenario mean squares (``unit_m``², mm² for the paper's swimmer)."""
    return float(math.sqrt(float(np.mean(ms_mm2)))) * unit_m


# LLVM's expensive passes dominate the compile of the differentiated closed loop on CPU
# (~25 % of it) without a measurable run-time benefit (benchmarks/tune_gradient.py); the
# classic fusion emitters compile the gradient another ~30 % faster (97.7 -> 67.4 s, batch 4,
# 10 s; run 0.42 -> 0.33 s, same session).  Used where the installed jaxlib accepts them
# (helixjax.compile_options.fast_compile_options)
COMPILER_OPTIONS = {"xla_llvm_disable_expensive_passes": True, "xla_cpu_use_fusion_emitters": False}


class Tuner:
    """Compiled objective/gradient (smooth surrogate, ``horizon_s``) and evaluation (true
    controller, ``validate_horizon_s``) for one setting.  ``loss_and_grad(θ, scen)`` →
    (J, aux, ∇J); ``evaluate(Θ, scen)`` with Θ (P, N) one θ per scenario (or
    ``evaluate_log_gains(Φ, scen)`` with log-gain vectors) → dict of per-scenario arrays:
    mean squares |d|² in mm² over the training window (``ms_train``, ``ms_train_late``) and
    over the whole evaluation (``ms``, ``ms_late``), ``rms_m``, ``late_rms_m``, saturation."""
    def __init__(self, path, fp0, s: TuneSettings, info):
        n_frames, substeps = check_settings(s, info)
        dt, _ = physics_step(s, info)
        self.s, self.path, self.fp0 = s, path, fp0
        # the loop follows the steering path; the objective is the chosen point on ``path``
        self.steer_path = scaled_steering_path(path, fp0.lever_m, fp0.law.delta_theta_d_rad,
                                               fp0.law.delta_theta_i_rad, settings_length_scale(s)).path
        self.n_frames, self.substeps = n_frames, substeps
        self.n_eval = evaluation_frames(s)
        self.rcfg = RolloutConfig(dt_s=dt, substeps=substeps, n_frames=n_frames, checkpoint=rollout_checkpoint(s))
        self.rcfg_eval = RolloutConfig(dt_s=dt, substeps=substeps, n_frames=self.n_eval, brownian=bool(info.brownian))

        sensor = SensorConfig().scaled(settings_length_scale(s))  # the camera noise at the swimmer's scale, as follow's
        pl = default_predict_latency(swimmer_scale(info).time) if s.predict_latency is None else float(s.predict_latency)
        self.smooth_cfg = FollowConfig(synthesis=s.synthesis, smooth=True, sensor=sensor, predict_latency=pl)
        self.true_cfg = FollowConfig(synthesis=s.synthesis, smooth=False, sensor=sensor, predict_latency=pl)
        self.climb = climb_bound(path, fp0, s)
        self._loss = jax.jit(self._loss_fn)

        opts = dict(compiler_options=fast_compile_options(COMPILER_OPTIONS) or None)
        # one forward-mode jvp with the tangent as a run-time argument (benchmarks; P calls
        # give the gradient)
        def jvp_fn(theta, e, state0, plant, key):
            (J, aux), (dJ, _) = jax.jvp(lambda t: self._loss_fn(t, state0, plant, key), (theta,), (e,))
            return J, aux, dJ

        self._jvp = jax.jit(jvp_fn, **opts)
        if s.grad_mode == "reverse":
            self._vg = jax.jit(jax.value_and_grad(self._loss_fn, has_aux=True), **opts)
        else:
            # all P tangents in one program (jacfwd's vmap over the basis): the primal is
            # computed once, the tangent ops run on (P, N) arrays (2.3–3.4× faster than P
            # separate jvps, docs/tuning.md).  It needs the NaN-free smooth coil-limit log of the loop
            # (closed_loop: the jvp of the non-smooth log's max over the coil ratios was 0/0
            # where XLA's recomputed ratios missed the max)
            def vg_fwd(theta, state0, plant, key):
                f = lambda t: self._loss_fn(t, state0, plant, key)  # noqa: E731
                basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
                (J, aux), (dJ, _) = jax.vmap(lambda e: jax.jvp(f, (theta,), (e,)), out_axes=((None, None), 0))(basis)
                return (J, aux), dJ

            self._vg = jax.jit(vg_fwd, **opts)
        self._eval = jax.jit(self._eval_fn, **opts)

    def _rollout(self, fp, scen_state0, plant, key, cfg, per_swimmer, rcfg=None):
        return follow_rollout(plant, scen_state0, fp, self.steer_path, self.rcfg if rcfg is None else rcfg, cfg, key=key,
                              per_swimmer_params=per_swimmer)

    def _loss_fn(self, theta, state0, plant, key):
        fp = apply_theta(self.fp0, theta, self.s)
        traj = self._rollout(fp, _carry_theta_tangent(state0, theta), plant, key, self.smooth_cfg, False)
        t = objective_terms(traj, self.path, fp, self.rcfg, self.s)
        return t["J"], t

    def _eval_fn(self, Phi, state0, plant, key):
        """True controller, one log-gain vector per scenario (Phi (P, N)), validation horizon."""
        n = state0.position_m.shape[1]
        fpb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a)[..., None], jnp.shape(a) + (n,)), self.fp0)
        fp = apply_log_gains(fpb, Phi, self.s)
        traj = self._rollout(fp, state0, plant, key, self.true_cfg, True, self.rcfg_eval)
        u = self.s.length_unit_m
        d2 = _true_d2_mm2(traj, self.path, fp, u)  # (T_eval, N)
        nt, ne, sf = self.n_frames, self.n_eval, self.s.settle_frac
        kt, ke = min(int(sf * nt), nt - 1), min(int(sf * ne), ne - 1)
        sat = jnp.mean(traj.log["coil_saturated"], axis=0)
        return dict(ms_train=jnp.mean(d2[:nt], axis=0), ms_train_late=jnp.mean(d2[kt:nt], axis=0),
                    ms=jnp.mean(d2, axis=0), ms_late=jnp.mean(d2[ke:], axis=0), sat_frac=sat,
                    d_end_m=jnp.sqrt(d2[-1]) * u, max_current_A=jnp.max(jnp.abs(traj.log["current_A"]), axis=(0, 1)))

    def loss_and_grad(self, theta, scen: Scenarios):
        (J, aux), g = self._vg(jnp.asarray(theta), scen.state0, scen.plant, scen.key)
        return J, aux, g

    def loss(self, theta, scen: Scenarios):
        return self._loss(theta, scen.state0, scen.plant, scen.key)

    def evaluate_log_gains(self, Phi, scen: Scenarios):
        out = {k: np.asarray(v) for k, v in self._eval(jnp.asarray(Phi), scen.state0, scen.plant, scen.key).items()}
        out["rms_m"] = np.sqrt(out["ms"]) * self.s.length_unit_m
        out["late_rms_m"] = np.sqrt(out["ms_late"]) * self.s.length_unit_m
        return out

    def evaluate(self, Theta, scen: Scenarios):
        return self.evaluate_log_gains(log_gains_from_theta(np.asarray(Theta, dtype=np.float64), self.s), scen)

    def evaluate_shared(self, theta, scen: Scenarios):
        n = scen.state0.position_m.shape[1]
        return self.evaluate(np.repeat(np.asarray(theta)[:, None], n, axis=1), scen)

    def evaluate_shared_log_gains(self, phi, scen: Scenarios):
        n = scen.state0.position_m.shape[1]
        return self.evaluate_log_gains(np.repeat(np.asarray(phi)[:, None], n, axis=1), scen)

    def true_objective(self, ev):
        """J's distance terms (mm, pooled) of a true-controller evaluation over the training
        window (what random search ranks by)."""
        return float(np.sqrt(np.mean(ev["ms_train"])) + self.s.w_settle * np.sqrt(np.mean(ev["ms_train_late"])))


def pooled_rms_mm(aux):
    return float(np.sqrt(np.mean(np.asarray(aux["rms_m"]) ** 2))) * 1e3
