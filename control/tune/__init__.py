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
``dt_scale`` × the preset's recommended step (default: ``follow``'s, 8 ms for shm instead of 2 ms; the RMS of the
rollout changes by < 1 µm, docs/tuning.md).  Memory: in reverse mode ``RolloutConfig(checkpoint="physics")``
rematerialises each camera frame's substeps; :func:`estimate_grad_bytes` checks a
run against the available RAM before compiling.

Gradient modes: ``grad_mode="forward"`` (default) — forward mode with the P tangents batched
in one program (jacfwd: the primal once, the tangent ops on (P, N) arrays), no checkpoint;
memory independent of the horizon; ``grad_mode="reverse"`` — value_and_grad through the
rollout with the substeps of each frame rematerialised and the controller's residuals kept
per frame (RolloutConfig(checkpoint="physics")); cost independent of P.  Measured
(benchmarks/tune_gradient.py, batch 4, 10 s, 2-core CPU, one run): forward 0.36 s per
gradient (5.5× the objective), compile 69 s; reverse 0.67 s (10.3×), compile 86 s.

Modules: :mod:`.settings` (TuneSettings, checks, physics step and frames), :mod:`.params`
(θ ↔ gains, the climb bound), :mod:`.scenarios` (training and worst-case starts),
:mod:`.objective` (J and the compiled :class:`Tuner`), :mod:`.search` (Adam, random search,
validation), :mod:`.memory` (the RAM guard), :mod:`.job` (``helixjax tune``: setup, the run,
gains.json).  To change the objective, edit :func:`.objective.objective_terms`.
"""

from . import job, memory, objective, params, scenarios, search, settings
from .job import get_tuner, run_tune, setup, tune_from_cli_defaults
from .memory import estimate_grad_bytes, memory_limit_bytes
from .objective import COMPILER_OPTIONS, Tuner, objective_terms
from .params import (
    ClimbBound, apply_log_gains, apply_theta, climb_bound, climb_limit_log_wn2, gains_summary, log_gain_names,
    log_gains_from_params, log_gains_from_theta, peak_slope_factor, project_theta, theta_from_log_gains,
    theta_from_params, theta_names,
)
from .scenarios import Scenarios, make_scenarios, make_stress_scenarios
from .search import random_search, start_late_rms, tune, validate
from .settings import (
    DEFAULTS, TuneSettings, check_settings, evaluation_frames, physics_step, scaled_settings, training_frames,
)

__all__ = ["job", "memory", "objective", "params", "scenarios", "search", "settings",
           "TuneSettings", "DEFAULTS", "check_settings", "scaled_settings", "physics_step", "training_frames", "evaluation_frames",
           "Scenarios", "make_scenarios", "make_stress_scenarios", "theta_names", "theta_from_params", "apply_theta",
           "log_gain_names", "log_gains_from_params", "log_gains_from_theta", "theta_from_log_gains",
           "apply_log_gains", "peak_slope_factor", "climb_limit_log_wn2", "ClimbBound", "climb_bound",
           "project_theta", "gains_summary", "objective_terms", "COMPILER_OPTIONS", "estimate_grad_bytes",
           "memory_limit_bytes", "Tuner", "tune", "run_tune", "get_tuner", "random_search", "validate",
           "start_late_rms", "setup", "tune_from_cli_defaults"]
