"""Gain tuning by differentiating the closed loop (paper §5.7, done by gradient descent).

The paper tunes kd1,2 / kt1,2 by hand (Fig. 17: kd sets the convergence rate and the
lateral error, kt damps).  Here they are optimised with Adam on a scenario-averaged
objective, differentiating through the batched closed-loop rollout of the magnetic plant
(:func:`helixjax.control.closed_loop.follow_rollout`, gains shared by the batch).

Decision variables θ (:func:`theta_names`).  Inside the chained form's domain the law makes
the distance errors obey z'' + kt z' + kd z = 0 in arc length (Proposition 4.1, eqs.
25–27), a second-order system of natural wavenumber ωn = √kd (1/m) and damping ratio
ζ = kt / (2 √kd).  θ is that pair per axis, ``log_wn1_per_m, zeta1_logit, log_wn2_per_m,
zeta2_logit``, with

    kd = ωn²,   kt = 2 ζ ωn,   ζ = ζ_min + (ζ_max − ζ_min) · σ(ζ̃)                   (T1)

(σ the logistic function, ``zeta_box`` = (ζ_min, ζ_max) = (0.7, 2)): every iterate is
positive and at least 0.7-damped by construction (+ ``log λ`` with the paper synthesis,
where λ of eq. 31 acts; + the compensation angles δθd, δθi in rad with ``tune_angles``).
log ωn stays within ±``log_box``/2 of its start (kd within ×/÷ e^log_box).

Climb bound (vertical axis; :func:`climb_limit_log_wn2`).  The swimmer is heavy: it holds
its altitude with its axis inclined by δθi (the model's hold angle, ~0.8–1 rad for shm), so
the vertical law can raise the axis by at most π/2 − δθi − (path inclination) before the
axis passes the vertical, where the heading θd is undefined, the chained form leaves its
domain and the swimmer stalls and sinks (what the earlier 3 s tuning ran into:
docs/tuning.md).  From a start z0 below the path with z0' = 0, the solution of
z'' + kt z' + kd z = 0 has the peak slope

    max_s |z'| = z0 ωn g(ζ),   g(ζ) = exp(−ζ acos ζ / √(1 − ζ²))  (ζ < 1; acosh for ζ > 1;
                                g(1) = 1/e)                                              (T2)

so the iterates are kept (projected after every step) inside

    atan(z_max ωn2 g(ζ2)) ≤ π/2 − δθi − max_s θi_path(s) − ``climb_margin_rad``        (T3)

with z_max the largest start offset of the scenarios (``offset_range_m[1]``) and
``climb_margin_rad`` = 0.12 rad (the peak inclination measured in closed loop exceeds
(T2)'s by 0.04–0.09 rad: latency, the turn out of the heading error; docs/tuning.md).
Initial gains beyond (T3) set the bound to their own peak slope instead: the tuning never
makes the climb more aggressive than its start.

Scenarios (:func:`make_scenarios`, numpy ``seed``): start offsets U(1, 5) mm in a random
direction ⊥ the path, heading errors U(0, 30°) to a random side, fluid viscosity ±10 %
(U(0.9, 1.1) × nominal; the controller's model keeps the nominal value), a constant
disturbance force of random direction and magnitude U(0, ``disturbance_frac``) × net
weight, and the camera noise (PRNG key from the seed).

Objective (:func:`objective_terms`, distances in mm; RMS pooled over scenarios and frames,
as ``follow``'s Table 2 measures pool the swimmers)::

    J = RMS(|d|) + w_settle · RMS(|d|, t ≥ settle_frac·T) + w_effort · mean (I/I_max)²
        + w_sat · mean (1 − σ)

|d|² = d_y² + d_z² of the TRUE pose of the chosen body point (``on_path``, default the tracked
point O_G) on the reference path, as ``follow`` reports it (the loop steers the centre of
mobility along the displaced path of helixjax.steering_path), I the
coil currents of the log, σ the coil-limit scale (1 below the limits; the limits are
enforced by the uniform field scaling of coils.apply_limits, so they always hold).  The
training horizon T is ``horizon_s`` = 10 s (the convergence from 1–5 mm takes ~4 length
scales 1/ωn ≈ 16 mm ≈ 10 s at 1.7 mm/s, then the start of the steady phase).

Evaluation: the true controller (``smooth=False``) over the longer ``validate_horizon_s``
(20 s): random search (ranked by J's distance terms over the first ``horizon_s``), the
validation and the held-out comparison.  Validation (:func:`validate`, a safety net): each
method keeps its best candidate — Adam's iterates by training J, random search's draws by
their true J — whose pooled RMS over t ≥ settle_frac · 20 s is not above the initial
gains' on the training scenarios AND on deterministic worst-case starts
(:func:`make_stress_scenarios`: 5 mm below the path, 30° heading error); if none of the
first ``VALIDATE_MAX_CHECKS`` passes, the initial gains are kept.

Surrogates: the gradient uses ``FollowConfig(smooth=True)`` (tanh for sign(u1) and the
sign of (31), softplus clips, smooth |Ω| limit, log-sum-exp coil scaling, also in the
loop's coil log that the effort and saturation terms read).  Physics step:
``dt_scale`` × the preset's recommended step (8 ms for shm instead of 2 ms, as ``follow``; the RMS of the
rollout changes by < 1 µm, docs/tuning.md).  Memory: ``RolloutConfig(checkpoint=True)``
rematerialises each camera frame in the reverse pass; :func:`estimate_grad_bytes` checks a
run against the available RAM before compiling.

Gradient modes: ``grad_mode="reverse"`` (default) — value_and_grad through the rollout with
the substeps of each frame rematerialised and the controller's residuals kept per frame
(RolloutConfig(checkpoint="physics")); cost independent of P; measured with the lean
controller (benchmarks/controller.py, batch 4, 10 s): 1.21 s per gradient against 1.42 s
for forward mode, and a compile of 84 s against 163 s; ``grad_mode="forward"`` — forward
mode with the P tangents batched in one program (jacfwd: the primal once, the tangent ops
on (P, N) arrays); memory independent of the horizon.
"""

from __future__ import annotations

import math
import os
import time
from typing import NamedTuple

import numpy as np

__all__ = ["TuneSettings", "Scenarios", "make_scenarios", "make_stress_scenarios", "theta_names", "theta_from_params", "apply_theta",
           "log_gain_names", "log_gains_from_params", "log_gains_from_theta", "theta_from_log_gains",
           "apply_log_gains", "peak_slope_factor", "climb_limit_log_wn2", "ClimbBound", "climb_bound",
           "project_theta", "gains_summary", "objective_terms", "estimate_grad_bytes", "memory_limit_bytes", "check_settings",
           "Tuner", "tune", "run_tune", "get_tuner", "random_search", "validate", "start_late_rms", "setup",
           "tune_from_cli_defaults", "DEFAULTS"]

DEG = math.pi / 180.0


class TuneSettings(NamedTuple):
    """Everything that defines a tuning run (recorded in gains.json)."""

    preset: str = "shm"
    model_file: str | None = None
    path: str = "line"
    on_path: str = "tracked"  # the body point whose distance the objective measures (control/on_path.py)
    synthesis: str = "model"
    steps: int = 12  # Adam steps (each one gradient of `batch` rollouts)
    batch: int = 4  # training scenarios
    seed: int = 0
    horizon_s: float = 10.0  # simulated time per training rollout (convergence + start of the steady phase)
    lr: float = 0.12  # Adam step (θ units: log ωn, logit ζ)
    log_box: float = math.log(20.0)  # |log kd − log kd0| ≤ log_box (|log ωn − log ωn0| ≤ log_box/2)
    tune_lam: bool | None = None  # None: tune λ only with synthesis="paper" (the only one using it)
    tune_angles: bool = False
    w_settle: float = 1.0
    settle_frac: float = 0.5
    w_effort: float = 0.05
    w_sat: float = 1.0
    offset_range_m: tuple = (1e-3, 5e-3)
    heading_max_rad: float = 30.0 * DEG
    viscosity_spread: float = 0.10
    disturbance_frac: float = 0.02  # max |F_dist| / net weight
    heldout_chunks: int = 2  # held-out scenarios = heldout_chunks × batch (other seed)
    random_search_factor: float = math.log(3.0)  # kd log-uniform ×/÷ e^factor around the start, ζ uniform in the box
    grad_mode: str = "reverse"  # "reverse" (substeps rematerialised; faster here) or "forward" (batched tangents)
    checkpoint: bool = True
    dt_s: float | None = None  # physics step; None: dt_scale × the preset's recommended
    memory_fraction: float = 0.5  # estimated peak must stay below this fraction of available RAM
    zeta_box: tuple = (0.7, 2.0)  # damping-ratio range of (T1)
    climb_bound: bool = True  # keep (T3)
    climb_margin_rad: float = 0.12  # margin to the vertical in (T3): the measured overshoot of (T2) is 0.04–0.09 rad
    validate_horizon_s: float = 20.0  # true-controller evaluation horizon (random search, validation, held-out)
    dt_scale: float = 4.0  # dt_s = None: dt_scale × preset recommended step (as follow: CLOSED_LOOP_DT_SCALE)
    length_unit_m: float = 1e-3  # the objective's distance unit: the paper's mm (× σ_L for another swimmer)
    predict_latency: float | None = None  # FollowConfig.predict_latency; None: follow's default for the swimmer


DEFAULTS = TuneSettings()

# settings in metres and seconds that are the paper swimmer's: carried to another swimmer
# (helixjax.scale) when left at their defaults
_SCALED_LENGTHS = ("offset_range_m",)
_SCALED_TIMES = ("horizon_s", "validate_horizon_s")


def scaled_settings(s: TuneSettings, info) -> TuneSettings:
    """``s`` for the swimmer of ``info``: the default start offsets × σ_L, the default horizons
    × σ_T and the objective's unit (mm) × σ_L (helixjax.scale; the paper's swimmer: unchanged).
    Settings the user changed from the defaults are physical values and kept."""
    from helixjax.scale import swimmer_scale

    sc = swimmer_scale(info)
    if sc.is_paper(0.0) or s.length_unit_m != DEFAULTS.length_unit_m:
        return s
    rep = {"length_unit_m": DEFAULTS.length_unit_m * sc.length}
    for nm in _SCALED_LENGTHS:
        if getattr(s, nm) == getattr(DEFAULTS, nm):
            rep[nm] = tuple(float(v) * sc.length for v in getattr(s, nm))
    for nm in _SCALED_TIMES:
        if getattr(s, nm) == getattr(DEFAULTS, nm):
            rep[nm] = float(getattr(s, nm)) * sc.time
    return s._replace(**rep)


def _length_scale(s: TuneSettings) -> float:
    """σ_L of the settings (their objective unit against the paper's mm)."""
    return float(s.length_unit_m) / DEFAULTS.length_unit_m

# LLVM's expensive passes dominate the compile of the differentiated closed loop on CPU
# (~25 % of it) without a measurable run-time benefit (benchmarks/tune_gradient.py); the
# classic fusion emitters compile the gradient another ~30 % faster (97.7 -> 67.4 s, batch 4,
# 10 s; run 0.42 -> 0.33 s, same session).  Used where the installed jaxlib accepts them
# (helixjax.compile_options.fast_compile_options)
COMPILER_OPTIONS = {"xla_llvm_disable_expensive_passes": True, "xla_cpu_use_fusion_emitters": False}

VALIDATE_MAX_CHECKS = 6  # candidates validated per method (best first) before falling back to the start


class Scenarios(NamedTuple):
    state0: object  # PlantState (3, N) / (4, N)
    plant: object  # SwimmerParams with per-swimmer viscosity (N,) and disturbance force (3, N)
    key: object  # PRNG key (camera noise)
    offset_m: np.ndarray
    heading_rad: np.ndarray


from .closed_loop import chosen_point_offset_m
from .on_path import on_path_setup, scaled_steering_path
from .tune_params import (ClimbBound, zeta_logit, check_initial_gains, tune_lam, zeta_of_gains,  # noqa: F401
                          apply_log_gains, apply_theta, climb_bound, climb_limit_log_wn2, gains_summary,
                          log_gain_names, log_gains_from_params, log_gains_from_theta, peak_slope_factor,
                          project_theta, theta_from_log_gains, theta_from_params, theta_names)


# ----------------------------------------------------------------------------------
# scenarios
# ----------------------------------------------------------------------------------
def make_scenarios(path, fp, true_params, info, n, seed, s: TuneSettings = DEFAULTS) -> Scenarios:
    """``n`` random scenarios (module docstring) from ``seed``."""
    import jax
    import jax.numpy as jnp

    from .follow import initial_states

    if n < 1:
        raise ValueError(f"the scenario set is empty (batch {n}); need ≥ 1 scenario")
    rng = np.random.default_rng(seed)
    lo, hi = s.offset_range_m
    off = rng.uniform(lo, hi, n)
    head = rng.uniform(0.0, s.heading_max_rad, n)
    visc = float(info.viscosity_Pa_s) * rng.uniform(1.0 - s.viscosity_spread, 1.0 + s.viscosity_spread, n)
    u = rng.normal(size=(3, n))
    u /= np.linalg.norm(u, axis=0, keepdims=True)
    fmag = rng.uniform(0.0, s.disturbance_frac, n) * float(info.net_weight_N)
    state0 = initial_states(path, n, rng, offset_m=off, heading_error_rad=head,
                            delta_theta_i_rad=float(fp.law.delta_theta_i_rad),
                            reference_offset_m=float(chosen_point_offset_m(fp)), s_start_m=0.01 * _length_scale(s))
    plant = true_params._replace(viscosity_Pa_s=jnp.asarray(visc),
                                 disturbance_force_N=jnp.asarray(np.asarray(true_params.disturbance_force_N)[:, None] + u * fmag))
    return Scenarios(state0, plant, jax.random.PRNGKey(int(seed)), off, head)


def make_stress_scenarios(path, fp, true_params, info, n, seed, s: TuneSettings = DEFAULTS) -> Scenarios:
    """``n`` deterministic worst-case starts for the validation: the largest offset
    (``offset_range_m[1]``) below the path — directions spread over ±25° about −z_F — with the
    largest heading error (``heading_max_rad``) to alternating sides, nominal fluid, no
    disturbance force; the climb (T3) is hardest there."""
    import jax
    import jax.numpy as jnp

    from helixjax import paths, rotations
    from helixjax.heading import axis_from_disturbance
    from helixjax.plant import PlantState

    if n < 1:
        raise ValueError(f"the scenario set is empty (batch {n}); need ≥ 1 scenario")
    s_start = 0.01 * _length_scale(s)
    fr = paths.frame_at(path, s_start)
    ang = -0.5 * math.pi + (np.linspace(-25.0, 25.0, n) if n > 1 else np.zeros(1)) * DEG
    z0 = float(s.offset_range_m[1])
    off = np.cos(ang)[None] * np.asarray(fr.y_F)[:, None] + np.sin(ang)[None] * np.asarray(fr.z_F)[:, None]
    p_ref = np.asarray(fr.point)[:, None] + z0 * off
    side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    di, ell = float(fp.law.delta_theta_i_rad), float(chosen_point_offset_m(fp))
    td0, ti0 = (float(a) for a in rotations.angles_from_axis(axis_from_disturbance(fr.x_F, 0.0, di)))
    roll = np.random.default_rng(seed).uniform(0, 2 * np.pi, n)
    q0 = rotations.quat_from_angles(jnp.asarray(td0 + side * s.heading_max_rad), jnp.full(n, ti0), jnp.asarray(roll))
    x_B = np.asarray(rotations.body_axes(q0)[0])
    state0 = PlantState(jnp.asarray(p_ref - ell * x_B), q0)
    plant = true_params._replace(viscosity_Pa_s=jnp.asarray(np.full(n, float(info.viscosity_Pa_s))),
                                 disturbance_force_N=jnp.asarray(np.repeat(np.asarray(true_params.disturbance_force_N)[:, None], n, 1)))
    return Scenarios(state0, plant, jax.random.PRNGKey(int(seed)), np.full(n, z0), np.full(n, s.heading_max_rad))


# ----------------------------------------------------------------------------------
# objective
# ----------------------------------------------------------------------------------
def _true_d2_mm2(traj, path, fp, unit_m=1e-3):
    """|d|² in units of ``unit_m``² (mm² for the paper's swimmer) of the true pose per frame, (T, N)."""
    import jax
    import jax.numpy as jnp

    from .closed_loop import true_errors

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
    import jax.numpy as jnp

    from .coils import default_coils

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
    import jax.numpy as jnp

    return -1 if jnp.ndim(a) > 0 else None


def _pooled_rms(ms_mm2, unit_m=1e-3):
    """Pooled RMS (m) of per-scenario mean squares (``unit_m``², mm² for the paper's swimmer)."""
    return float(math.sqrt(float(np.mean(ms_mm2)))) * unit_m


# ----------------------------------------------------------------------------------
# memory
# ----------------------------------------------------------------------------------
# Bytes per swimmer (float64) kept by the reverse pass, calibrated on
# compiled.memory_analysis() of the shm line rollout (benchmarks/tune_gradient.py):
# per camera frame (scan carry + controller/log residuals + true-error scan) and per physics
# step held inside one rematerialised frame (RKMK4 stages, field program, coil limits).
BYTES_PER_FRAME = 6_000
BYTES_PER_STEP = 12_000
BYTES_FIXED = 64 * 2**20


def estimate_grad_bytes(n_frames, substeps, batch, checkpoint=True, grad_mode="reverse", n_params=4):
    """Estimated peak bytes of one gradient of the closed-loop objective.

    reverse + checkpoint: frames × batch × BYTES_PER_FRAME + substeps × batch × BYTES_PER_STEP;
    reverse without checkpoint: every physics step's residuals are kept; forward (one jvp at
    a time): independent of the horizon but for the logged trajectory."""
    n_frames, substeps, batch = int(n_frames), int(substeps), int(batch)
    if grad_mode == "forward":
        return BYTES_FIXED + 2 * batch * (4 * BYTES_PER_FRAME + substeps * BYTES_PER_STEP // 4) + \
            n_frames * batch * 800
    if checkpoint:
        return BYTES_FIXED + n_frames * batch * BYTES_PER_FRAME + substeps * batch * BYTES_PER_STEP
    return BYTES_FIXED + n_frames * batch * (BYTES_PER_FRAME + substeps * BYTES_PER_STEP)


def memory_limit_bytes(fraction=0.5):
    """``fraction`` of the available RAM (MemAvailable, else total physical memory)."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            avail = 4 * 2**30
    return int(fraction * avail)


def _dt(s: TuneSettings, info):
    """(dt, substeps): an integer number of physics steps per camera frame."""
    from .follow import FRAME_RATE_HZ

    want = float(s.dt_scale) * float(info.recommended_dt_s) if s.dt_s is None else float(s.dt_s)
    substeps = max(1, int(round(1.0 / (FRAME_RATE_HZ * want))))
    return 1.0 / (FRAME_RATE_HZ * substeps), substeps


def _frames(s: TuneSettings, info):
    from .follow import FRAME_RATE_HZ

    _, substeps = _dt(s, info)
    n_frames = int(math.ceil(s.horizon_s * FRAME_RATE_HZ - 1e-9))
    return n_frames, substeps


def _eval_frames(s: TuneSettings):
    from .follow import FRAME_RATE_HZ

    return int(math.ceil(max(s.validate_horizon_s, s.horizon_s) * FRAME_RATE_HZ - 1e-9))


def check_settings(s: TuneSettings, info=None, gains=None):
    """ValueError for bad settings, before anything is compiled (the memory check needs ``info``)."""
    if s.synthesis not in ("model", "paper"):
        raise ValueError(f"--synthesis must be 'model' or 'paper'; got {s.synthesis!r}")
    if s.grad_mode not in ("reverse", "forward"):
        raise ValueError(f"grad_mode must be 'reverse' or 'forward'; got {s.grad_mode!r}")
    if int(s.batch) < 1:
        raise ValueError(f"--batch must be ≥ 1 (the scenario set is empty with batch {s.batch})")
    if int(s.steps) < 1:
        raise ValueError(f"--steps must be ≥ 1; got {s.steps}")
    if int(s.heldout_chunks) < 1:
        raise ValueError(f"heldout_chunks must be ≥ 1; got {s.heldout_chunks}")
    for nm in ("horizon_s", "lr", "log_box", "random_search_factor", "validate_horizon_s", "dt_scale"):
        v = getattr(s, nm)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{nm} must be a finite number > 0; got {v!r}")
    if s.validate_horizon_s < s.horizon_s:
        raise ValueError(f"validate_horizon_s ({s.validate_horizon_s} s) must be ≥ horizon_s ({s.horizon_s} s)")
    if s.dt_s is not None and not (math.isfinite(s.dt_s) and s.dt_s > 0):
        raise ValueError(f"dt_s must be > 0; got {s.dt_s!r}")
    for nm in ("w_settle", "w_effort", "w_sat", "disturbance_frac", "viscosity_spread", "climb_margin_rad"):
        v = getattr(s, nm)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{nm} must be a finite number ≥ 0; got {v!r}")
    if not 0.0 <= s.settle_frac < 1.0:
        raise ValueError(f"settle_frac must be in [0, 1); got {s.settle_frac}")
    if s.viscosity_spread >= 1.0:
        raise ValueError("viscosity_spread must be < 1")
    lo, hi = s.offset_range_m
    if not 0 <= lo <= hi:
        raise ValueError(f"offset_range_m must be 0 ≤ lo ≤ hi; got {s.offset_range_m}")
    zlo, zhi = s.zeta_box
    if not (math.isfinite(zlo) and math.isfinite(zhi) and 0 < zlo < zhi):
        raise ValueError(f"zeta_box must be (ζ_min, ζ_max) with 0 < ζ_min < ζ_max; got {s.zeta_box}")
    if gains is not None:
        check_initial_gains(gains)
        for ax, kd, kt in ((1, gains.kd1_per_m2, gains.kt1_per_m), (2, gains.kd2_per_m2, gains.kt2_per_m)):
            z = zeta_of_gains(float(kd), float(kt))
            if not zlo < z < zhi:
                raise ValueError(f"initial gains: damping ratio ζ{ax} = kt{ax}/(2√kd{ax}) = {z:.3g} is outside "
                                 f"zeta_box ({zlo}, {zhi}); choose kt{ax} = 2ζ√kd{ax} inside it or widen zeta_box")
    if info is not None:
        n_frames, substeps = _frames(s, info)
        need = estimate_grad_bytes(n_frames, substeps, s.batch, s.checkpoint, s.grad_mode, len(theta_names(s)))
        limit = memory_limit_bytes(s.memory_fraction)
        if need > limit:
            raise ValueError(
                f"the gradient of {s.batch} rollouts × {n_frames} frames × {substeps} steps "
                f"({'checkpointed' if s.checkpoint else 'not checkpointed'}) needs ~{need / 2**30:.2f} GiB, above the "
                f"limit {limit / 2**30:.2f} GiB ({s.memory_fraction:.0%} of available RAM): shorten --horizon-s or "
                f"reduce --batch" + ("" if s.checkpoint else ", or enable checkpointing"))
        # the evaluation keeps the whole logged trajectory (≈ 2 kB per frame·swimmer)
        need_eval = BYTES_FIXED + _eval_frames(s) * s.batch * 2_000
        if need_eval > limit:
            raise ValueError(f"the evaluation of {s.batch} rollouts × {_eval_frames(s)} frames needs "
                             f"~{need_eval / 2**30:.2f} GiB, above the limit {limit / 2**30:.2f} GiB: shorten "
                             f"--validate-horizon-s or reduce --batch")
        return n_frames, substeps
    return None


# ----------------------------------------------------------------------------------
# the tuner: two compiled functions (smooth gradient, true-controller evaluation)
# ----------------------------------------------------------------------------------
class Tuner:
    """Compiled objective/gradient (smooth surrogate, ``horizon_s``) and evaluation (true
    controller, ``validate_horizon_s``) for one setting.  ``loss_and_grad(θ, scen)`` →
    (J, aux, ∇J); ``evaluate(Θ, scen)`` with Θ (P, N) one θ per scenario (or
    ``evaluate_log_gains(Φ, scen)`` with log-gain vectors) → dict of per-scenario arrays:
    mean squares |d|² in mm² over the training window (``ms_train``, ``ms_train_late``) and
    over the whole evaluation (``ms``, ``ms_late``), ``rms_m``, ``late_rms_m``, saturation."""

    def __init__(self, path, fp0, s: TuneSettings, info):
        import jax
        import jax.numpy as jnp

        from helixjax.rollout import RolloutConfig

        from .closed_loop import FollowConfig, default_predict_latency

        n_frames, substeps = check_settings(s, info)
        dt, _ = _dt(s, info)
        self.s, self.path, self.fp0 = s, path, fp0
        # the loop follows the steering path; the objective is the chosen point on ``path``
        self.steer_path = scaled_steering_path(path, fp0.lever_m, fp0.law.delta_theta_d_rad,
                                               fp0.law.delta_theta_i_rad, _length_scale(s)).path
        self.n_frames, self.substeps = n_frames, substeps
        self.n_eval = _eval_frames(s)
        # reverse mode: the substeps of each frame are rematerialised, the controller's
        # residuals kept per frame (rollout's "physics" policy, benchmarks/controller.py)
        self.rcfg = RolloutConfig(dt_s=dt, substeps=substeps, n_frames=n_frames,
                                  checkpoint="physics" if s.checkpoint else False)
        self.rcfg_eval = RolloutConfig(dt_s=dt, substeps=substeps, n_frames=self.n_eval, brownian=bool(info.brownian))
        from .sensing import SensorConfig

        from helixjax.scale import swimmer_scale

        sensor = SensorConfig().scaled(_length_scale(s))  # the camera noise at the swimmer's scale, as follow's
        pl = default_predict_latency(swimmer_scale(info).time) if s.predict_latency is None else float(s.predict_latency)
        self.smooth_cfg = FollowConfig(synthesis=s.synthesis, smooth=True, sensor=sensor, predict_latency=pl)
        self.true_cfg = FollowConfig(synthesis=s.synthesis, smooth=False, sensor=sensor, predict_latency=pl)
        self.climb = climb_bound(path, fp0, s)
        self._loss = jax.jit(self._loss_fn)
        from helixjax.compile_options import fast_compile_options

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
        from .closed_loop import follow_rollout

        return follow_rollout(plant, scen_state0, fp, self.steer_path, self.rcfg if rcfg is None else rcfg, cfg, key=key,
                              per_swimmer_params=per_swimmer)

    def _loss_fn(self, theta, state0, plant, key):
        fp = apply_theta(self.fp0, theta, self.s)
        traj = self._rollout(fp, state0, plant, key, self.smooth_cfg, False)
        t = objective_terms(traj, self.path, fp, self.rcfg, self.s)
        return t["J"], t

    def _eval_fn(self, Phi, state0, plant, key):
        """True controller, one log-gain vector per scenario (Phi (P, N)), validation horizon."""
        import jax
        import jax.numpy as jnp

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
        import jax.numpy as jnp

        (J, aux), g = self._vg(jnp.asarray(theta), scen.state0, scen.plant, scen.key)
        return J, aux, g

    def loss(self, theta, scen: Scenarios):
        return self._loss(theta, scen.state0, scen.plant, scen.key)

    def evaluate_log_gains(self, Phi, scen: Scenarios):
        import jax.numpy as jnp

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


_TUNERS: dict = {}


def get_tuner(s: TuneSettings, gains=None, prepared=None) -> Tuner:
    """A :class:`Tuner` for ``s`` (cached per settings and initial gains, so repeated runs in
    one process — tests, the gain study — reuse the compiled functions)."""
    key = (s._replace(seed=0, steps=1, lr=1.0, heldout_chunks=1, random_search_factor=1.0, log_box=1.0), gains)
    if key not in _TUNERS:
        path, fp0, _, info = setup(s, gains) if prepared is None else (prepared[0], prepared[1], None, prepared[2])
        _TUNERS[key] = (Tuner(path, fp0, scaled_settings(s, info), info), info)
    tuner, info = _TUNERS[key]
    tuner.s = scaled_settings(s, info)  # the fields that differ do not enter the compiled functions
    return tuner


def _pooled_rms_mm(aux):
    return float(np.sqrt(np.mean(np.asarray(aux["rms_m"]) ** 2))) * 1e3


def tune(tuner: Tuner, theta0, scen: Scenarios, progress=True):
    """Adam on θ (T1), projected after every step on the boxes and the climb bound (T3)
    (:func:`project_theta`), for ``tuner.s.steps`` steps; returns (θ_best, history), θ_best
    the iterate with the lowest training objective."""
    import jax.numpy as jnp
    import optax

    s = tuner.s
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(s.lr))
    theta0 = np.asarray(theta0, dtype=np.float64)
    theta = jnp.asarray(project_theta(theta0, theta0, s, tuner.climb))
    state = opt.init(theta)
    prev = theta
    hist = []
    best = (math.inf, np.asarray(theta))
    bar = _bar(s.steps, progress, "tune")
    for k in range(s.steps):
        t0 = time.perf_counter()
        J, aux, g = tuner.loss_and_grad(theta, scen)
        J = float(J)
        gs = gains_summary(log_gains_from_theta(np.asarray(theta), s), s, tuner.climb)
        hist.append(dict(step=k, J=J, rms_mm=_pooled_rms_mm(aux), grad_norm=float(jnp.linalg.norm(g)),
                         theta=[float(x) for x in theta], zeta=[gs["zeta1"], gs["zeta2"]],
                         wn_per_m=[gs["wn1_per_m"], gs["wn2_per_m"]], wall_s=time.perf_counter() - t0))
        finite = math.isfinite(J) and bool(jnp.all(jnp.isfinite(g)))
        hist[-1]["finite"] = finite
        if math.isfinite(J) and J < best[0]:
            best = (J, np.asarray(theta))
        if finite:
            prev = theta
            upd, state = opt.update(g, state, theta)
            theta = jnp.asarray(project_theta(np.asarray(optax.apply_updates(theta, upd)), theta0, s, tuner.climb))
        else:
            # a non-finite gradient (the surrogate's tangents can blow up at some gains):
            # back off half-way towards the previous iterate instead of sticking there
            theta, prev = 0.5 * (theta + prev), theta
            if bar is not None:
                bar.write(f"tune: step {k}: non-finite gradient, backing off")
        if bar is not None:
            bar.set_postfix(J=f"{J:.4g}", rms_mm=f"{hist[-1]['rms_mm']:.3f}")
            bar.update(1)
    if bar is not None:
        bar.close()
    return best[1], hist


def _bar(total, progress, desc):
    if not progress:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, leave=True)


def random_search(tuner: Tuner, theta0, scen: Scenarios, n_candidates, seed, progress=True, ranked=False):
    """Best of ``n_candidates`` draws in the same feasible set as Adam — log ωn uniform in
    ±``random_search_factor``/2 around θ0 (kd ×/÷ e^factor), ζ uniform in ``zeta_box``,
    log λ ±factor, then :func:`project_theta` — ranked by J's distance terms with the true
    controller on the training scenarios (n_candidates × batch rollouts).  Returns (θ_best,
    J_best), or with ``ranked`` the list of (J, θ) best first."""
    s = tuner.s
    rng = np.random.default_rng(seed)
    theta0 = np.asarray(theta0, dtype=np.float64)
    found = []
    bar = _bar(n_candidates, progress, "random search")
    names = theta_names(s)
    lo, hi = s.zeta_box
    for _ in range(n_candidates):
        th = np.array(theta0, dtype=float)
        for i, nm in enumerate(names):
            if nm.startswith("log_wn"):
                th[i] += rng.uniform(-0.5 * s.random_search_factor, 0.5 * s.random_search_factor)
            elif nm.startswith("zeta"):
                th[i] = zeta_logit(rng.uniform(lo, hi), s.zeta_box)
            elif nm == "log_lam":
                th[i] += rng.uniform(-s.random_search_factor, s.random_search_factor)
        th = project_theta(th, theta0, s, tuner.climb)
        J = tuner.true_objective(tuner.evaluate_shared(th, scen))
        if math.isfinite(J):
            found.append((J, th))
        if bar is not None:
            bar.set_postfix(best_J=f"{min([f[0] for f in found] or [math.inf]):.4g}")
            bar.update(1)
    if bar is not None:
        bar.close()
    found.sort(key=lambda f: f[0])
    if ranked:
        return found
    return (found[0][1], found[0][0]) if found else (project_theta(theta0, theta0, s, tuner.climb), math.inf)


def validate(tuner: Tuner, phi_start, candidates, scen_sets: dict, max_checks=None, start_late_rms_m=None):
    """Safety net: the first of ``candidates`` (log-gain vectors, best first) that is no worse
    than ``phi_start`` with the true controller over ``validate_horizon_s`` — pooled RMS over
    t ≥ settle_frac · T_val not above the start's on every scenario set of ``scen_sets``
    (the training scenarios and the worst-case starts of :func:`make_stress_scenarios`).
    Returns (φ, info); φ = ``phi_start`` when none passes.  ``start_late_rms_m`` — the start's
    late RMS per scenario set when already known (:func:`start_late_rms`)."""
    start = start_late_rms(tuner, phi_start, scen_sets) if start_late_rms_m is None else start_late_rms_m
    info = dict(start_late_rms_m=start, checked=[], accepted_index=None)
    for i, phi in enumerate(candidates):
        if max_checks is not None and i >= max_checks:
            break
        late = {}
        ok = True
        for k, sc in scen_sets.items():
            late[k] = _pooled_rms(tuner.evaluate_shared_log_gains(phi, sc)["ms_late"], tuner.s.length_unit_m)
            if not (math.isfinite(late[k]) and late[k] <= start[k]):
                ok = False
                break
        info["checked"].append(dict(index=i, late_rms_m=late, passed=ok))
        if ok:
            info["accepted_index"] = i
            return np.asarray(phi), info
    return np.asarray(phi_start), info


def start_late_rms(tuner: Tuner, phi_start, scen_sets: dict):
    """Late pooled RMS (m) of the start gains on each scenario set (what :func:`validate` compares with)."""
    return {k: _pooled_rms(tuner.evaluate_shared_log_gains(phi_start, sc)["ms_late"], tuner.s.length_unit_m)
            for k, sc in scen_sets.items()}


def _gains_from_log_gains(phi, s: TuneSettings, lam_default):
    from .follow import Gains

    ex = {n: float(phi[i]) for i, n in enumerate(log_gain_names(s))}
    lam = math.exp(ex["log_lam"]) if "log_lam" in ex else None
    return Gains(math.exp(ex["log_kd1"]), math.exp(ex["log_kt1"]), math.exp(ex["log_kd2"]), math.exp(ex["log_kt2"]),
                 lam_T_s_per_rad=lam if lam is not None else lam_default)


def setup(s: TuneSettings, gains=None):
    """(path, fp0, true_params, info) of a setting; checks before compiling."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from helixjax import presets

    from .follow import Gains, default_follow_params, default_gains, make_path

    check_settings(s, None, Gains() if gains is None else gains)
    true_params, info = presets.preset(s.preset)
    s = scaled_settings(s, info)
    from helixjax.scale import swimmer_scale

    sc = swimmer_scale(info)
    path = make_path(s.path, sc.length)
    if gains is None:
        gains = default_gains(sc)
    check_settings(s, info, gains)  # memory estimate
    model_params = true_params
    if s.model_file is not None:
        from .model_io import params_from_model_file

        model_params, _ = params_from_model_file(s.model_file, true_params)
    fp0 = default_follow_params(model_params, info, None, gains, scale=sc)
    fp0, _ = on_path_setup(path, fp0, s.on_path, info, length_scale=sc.length)
    return path, fp0, true_params, info


def run_tune(s: TuneSettings = DEFAULTS, out=None, gains=None, progress=True):
    """The whole job: tune, random search with the same rollout budget, validation of both
    against the start (training scenarios, longer horizon), held-out evaluation with the true
    controller; writes gains.json to ``out`` (if given).  Returns the record."""
    t_start = time.perf_counter()
    path, fp0, true_params, info = setup(s, gains)
    s = scaled_settings(s, info)  # the paper's default offsets/horizons carried to this swimmer
    tuner = get_tuner(s, gains, (path, fp0, info))
    cb = tuner.climb
    phi0 = log_gains_from_params(fp0, s)
    theta_init = theta_from_log_gains(phi0, s)
    theta0 = project_theta(theta_init, theta_init, s, cb)
    train = make_scenarios(path, fp0, true_params, info, s.batch, s.seed, s)
    t0 = time.perf_counter()
    theta_t, hist = tune(tuner, theta0, train, progress)
    t_tune = time.perf_counter() - t0
    t0 = time.perf_counter()
    rs_ranked = random_search(tuner, theta0, train, s.steps, s.seed + 1, progress, ranked=True)
    t_rs = time.perf_counter() - t0
    t0 = time.perf_counter()
    # validation: training scenarios + worst-case starts, longer horizon, true controller;
    # each method keeps its best candidate (Adam: iterates by training J; random search:
    # draws by true J) that is no worse than the start (up to VALIDATE_MAX_CHECKS each)
    sets = {"training": train, "stress": make_stress_scenarios(path, fp0, true_params, info, s.batch, s.seed + 20_011, s)}
    adam_ranked = sorted([(h["J"], np.asarray(h["theta"])) for h in hist if math.isfinite(h["J"])], key=lambda x: x[0])
    start = start_late_rms(tuner, phi0, sets)  # evaluated once for both methods
    phi_t, val_t = validate(tuner, phi0, [log_gains_from_theta(th, s) for _, th in adam_ranked], sets,
                            VALIDATE_MAX_CHECKS, start)
    phi_r, val_r = validate(tuner, phi0, [log_gains_from_theta(th, s) for _, th in rs_ranked], sets,
                            VALIDATE_MAX_CHECKS, start)
    theta_t = adam_ranked[val_t["accepted_index"]][1] if val_t["accepted_index"] is not None else theta_init
    theta_r = rs_ranked[val_r["accepted_index"]][1] if val_r["accepted_index"] is not None else theta_init
    val = dict(tuned=val_t, random_search=val_r)
    t_val = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = {"default": [], "tuned": [], "random_search": []}
    for c in range(s.heldout_chunks):
        held = make_scenarios(path, fp0, true_params, info, s.batch, s.seed + 10_007 + c, s)
        for name, ph in (("default", phi0), ("tuned", phi_t), ("random_search", phi_r)):
            res[name].append(tuner.evaluate_shared_log_gains(ph, held))
    t_held = time.perf_counter() - t0

    def cat(name, key):
        return np.concatenate([e[key] for e in res[name]])

    heldout = {}
    for name in res:
        u = s.length_unit_m
        heldout[f"{name}_rms_m"] = _pooled_rms(cat(name, "ms"), u)
        heldout[f"{name}_late_rms_m"] = _pooled_rms(cat(name, "ms_late"), u)
        heldout[f"{name}_train_window_rms_m"] = _pooled_rms(cat(name, "ms_train"), u)
        heldout[f"{name}_worst_late_rms_m"] = float(np.sqrt(np.max(cat(name, "ms_late")))) * u
        heldout[f"{name}_saturated_frac"] = float(np.mean(cat(name, "sat_frac")))
    T_val = tuner.n_eval / 25.0
    heldout.update({
        "scenarios": s.batch * s.heldout_chunks, "seeds": [s.seed + 10_007 + c for c in range(s.heldout_chunks)],
        "rollouts": s.steps * s.batch,
        "validation_rollouts": {k: (1 + len(v["checked"])) * 2 * s.batch for k, v in val.items()},
        "controller": "true (smooth=False)",
        "horizon_s": T_val, "late_from_s": min(int(s.settle_frac * tuner.n_eval), tuner.n_eval - 1) / 25.0,
        "train_window_s": s.horizon_s,
        "rms_definition": "RMS of the true distance sqrt(d_y^2 + d_z^2), pooled over the held-out scenarios and the "
                          f"frames of a {T_val:g} s run (late: t >= late_from_s; train_window: the first "
                          f"{s.horizon_s:g} s; worst_late: the worst scenario's late RMS)",
    })
    lam_default = None if s.synthesis != "paper" and not tune_lam(s) else float(fp0.lam_T_s_per_rad)
    # a rejected result keeps the initial gains exactly (not exp(log(·)): the stall below the
    # path is chaotic, a 1e-16 relative change can decide it)
    g_init = _gains_from_log_gains(phi0, s, None)._replace(
        **{k: float(getattr(fp0.law, k)) for k in ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m")},
        **({"lam_T_s_per_rad": float(fp0.lam_T_s_per_rad)} if tune_lam(s) else {}))
    tuned_gains = _gains_from_log_gains(phi_t, s, None) if val_t["accepted_index"] is not None else g_init
    rs_gains = _gains_from_log_gains(phi_r, s, None) if val_r["accepted_index"] is not None else g_init
    gk = ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m")
    record = dict(
        heldout=heldout, seed=s.seed, preset=s.preset, reference_path=s.path, synthesis=s.synthesis,
        model=s.model_file, parameters=list(theta_names(s)), log_gain_parameters=list(log_gain_names(s)),
        theta_default=[float(x) for x in theta0], theta_tuned=[float(x) for x in theta_t],
        theta_random_search=[float(x) for x in theta_r],
        log_gains_default=[float(x) for x in phi0], log_gains_tuned=[float(x) for x in phi_t],
        default_gains={k: float(getattr(fp0.law, k)) for k in gk},
        random_search_gains={k: float(getattr(rs_gains, k)) for k in gk},
        damping={"default": gains_summary(phi0, s, cb), "tuned": gains_summary(phi_t, s, cb),
                 "random_search": gains_summary(phi_r, s, cb)},
        climb_bound=None if cb is None else dict(cb._asdict(), start_projected=bool(theta0[2] < theta_init[2] - 1e-12)),
        validation=dict(val, horizon_s=T_val, scenario_sets=list(sets)),
        settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in s._asdict().items()},
        rollout=dict(n_frames=tuner.n_frames, substeps=tuner.substeps, dt_s=tuner.rcfg.dt_s,
                     physics_steps=tuner.n_frames * tuner.substeps, checkpoint=tuner.rcfg.checkpoint,
                     eval_frames=tuner.n_eval),
        history=hist,
        wall_s=dict(tune=t_tune, random_search=t_rs, validation=t_val, heldout=t_held,
                    total=time.perf_counter() - t_start),
    )
    if s.tune_angles:
        names = log_gain_names(s)
        record["delta_theta_d_rad"] = float(phi_t[names.index("delta_theta_d_rad")])
        record["delta_theta_i_rad"] = float(phi_t[names.index("delta_theta_i_rad")])
    if lam_default is not None and tuned_gains.lam_T_s_per_rad is None:
        tuned_gains = tuned_gains._replace(lam_T_s_per_rad=lam_default)
    record["gains"] = tuned_gains
    if out is not None:
        from .gains_io import write_gains

        d = os.path.dirname(os.path.abspath(out))
        os.makedirs(d, exist_ok=True)
        write_gains(out, tuned_gains, **{k: v for k, v in record.items() if k != "gains"})
    return record


def tune_from_cli_defaults(model=None, preset="shm", path="line", output="gains.json", seed=0, progress=True,
                           steps=None, **overrides):
    """``helixjax tune`` with its defaults (the demo pipeline's entry point); returns the record."""
    s = DEFAULTS._replace(preset=preset, model_file=model, path=path, seed=int(seed),
                          **({} if steps is None else {"steps": int(steps)}), **overrides)
    return run_tune(s, out=output, progress=progress)
