"""The paper's experiments as scenarios (§5.1): reference paths, start poses, default gains and
the follow parameters of a swimmer, all carried to any swimmer by :mod:`helixjax.scale`.

Paths (mm scale of the paper's Fig. 6, lengths × σ_L): ``line`` from the origin along
(1, 0.2, 0.1), 80 mm; ``helix`` radius 20 mm, pitch 30 mm, one turn about the vertical;
``sinusoid`` amplitude 8 mm, wavelength 40 mm, 80 mm along a direction inclined 10°.
Starts: the controlled point ``offset_m`` off the path with a heading error (random side).
Defaults where the camera is slow in the swimmer's own time (σ_T < 0.5, e.g. abf): the
latency predictor on and the gain length × 0.8.  Units: m, s, rad, Hz.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from helixjax import paths, presets, rotations
from helixjax.heading import axis_from_disturbance
from helixjax.plant import PlantState
from helixjax.scale import SwimmerScale

from .closed_loop import FollowParams, centre_of_mobility_offset_m
from .law import Gains, make_gains
from .open_loop import nominal_velocity
from .synthesis import paper_gain_T_s_per_rad

__all__ = ["PAPER_PATHS", "FRAME_RATE_HZ", "CLOSED_LOOP_DT_SCALE", "closed_loop_physics_step", "LOOP_DTYPES", "closed_loop_dtype", "make_path", "initial_states", "default_gains",
           "default_follow_params", "default_predict_latency", "default_gain_length_factor", "start_poses"]

PAPER_PATHS = ("line", "helix", "sinusoid")
FRAME_RATE_HZ = 25.0
# physics step of the closed loop, × the preset's recommended (open-loop) step: chosen by the
# accuracy criterion of benchmarks/controller.py — the final positions after 20 s stay within
# 1 µm of 20 × 2 ms in float64 (shm, line, batch 2048, same noise draws).  Model synthesis
# (float32, its `auto` type; 2026-12-21, one draw of starts): 5 × 8 ms max 4.7e-7 m; 4 × 10 ms
# 9.9e-7 m (no margin); 3 × 13.3 ms 3.2e-6 m (2 of 2048 swimmers beyond 1 µm, median 3.8e-8 m;
# another draw of starts: 3.0e-7 m — the worst swimmer is the criterion) — so 5 substeps.  Paper
# synthesis (float64): 5 × 8 ms already max 1.2e-4 m (98.9 % within 1 µm: its sign switching,
# eq. 31, makes the trajectories depend on round-off).
CLOSED_LOOP_DT_SCALE = 4.0


def closed_loop_physics_step(info, frame_rate_Hz: float = FRAME_RATE_HZ, dt_scale=None, dt_s=None):
    """``(dt_s, substeps)`` of the closed loop: an integer number of RK4 steps per camera frame,
    the step nearest ``dt_s`` (default: ``dt_scale``, default CLOSED_LOOP_DT_SCALE, ×
    ``info.recommended_dt_s``)."""
    if dt_s is None:
        dt_s = (CLOSED_LOOP_DT_SCALE if dt_scale is None else float(dt_scale)) * float(info.recommended_dt_s)
    substeps = max(1, int(round(1.0 / (frame_rate_Hz * float(dt_s)))))
    return 1.0 / (frame_rate_Hz * substeps), substeps

# float type of the closed loop, by the same criterion (benchmarks/controller.py, batch 2048, shm,
# line, 20 s, 5 × 8 ms, same noise draws, against 20 × 2 ms in float64; 2-core CPU):
#   model synthesis  float32: max 1.4e-7 m, every swimmer within 1 µm, 1.43× the float64 speed
#                    float64: max 4.2e-8 m
#   paper synthesis  float32: max 4.5e-4 m, 56 % within 1 µm (2.7× faster)
#                    float64: max 1.8e-4 m, 99.2 % within 1 µm
# The paper's sign switching of eq. 31 makes its trajectories depend on round-off (a sign change
# one frame earlier or later); float32 moves the median swimmer by ~1 µm, so it stays float64.
# Float32 also needs the SI magnitudes to fit: a micro swimmer's C is ~1e21 1/(N·m·s) and the
# 2 × 2 solve of the model synthesis forms c11·c33 (> 3.4e38, float32's largest), so Brownian
# (micro) swimmers and mobilities beyond MOBILITY_MAX_FLOAT32 stay float64, as does the camera
# sensing model (not measured in float32).
LOOP_DTYPES = ("auto", "float32", "float64")
MOBILITY_MAX_FLOAT32 = 1e15  # largest |mobility entry| (SI) run in float32: its square stays ≪ 3.4e38


def closed_loop_dtype(dtype: str, synthesis: str, mobility_ref, *, brownian=False, sensing="gaussian") -> str:
    """The closed loop's float type: ``dtype`` ("float32"/"float64") as given, or for "auto" the
    type meeting the accuracy criterion above — float32 for the model synthesis of a swimmer
    whose mobility fits float32's range (no Brownian motion, Gaussian sensing), else float64.
    A float32 request the swimmer's magnitudes cannot hold is a ValueError naming ``--dtype``."""
    if dtype not in LOOP_DTYPES:
        raise ValueError(f"--dtype must be one of {LOOP_DTYPES}; got {dtype!r}")
    largest = float(np.max(np.abs(np.asarray(mobility_ref))))
    fits = largest <= MOBILITY_MAX_FLOAT32
    if dtype == "float32" and not fits:
        raise ValueError(f"--dtype float32: this swimmer's mobility entries reach "
                         f"{largest:.3g} (SI), beyond float32's range in the "
                         f"model synthesis's products (limit {MOBILITY_MAX_FLOAT32:g}); use --dtype float64")
    if dtype == "float32" and sensing != "gaussian":
        raise ValueError("--dtype float32 runs with the Gaussian sensing model only (the camera model is float64); "
                         "use --dtype float64 or auto with --sensing camera")
    if dtype != "auto":
        return dtype
    return "float32" if (synthesis == "model" and fits and not brownian and sensing == "gaussian") else "float64"

SLOW_CAMERA_TIME_SCALE = 0.5  # σ_T below which the paper's camera rate is slow for the swimmer
# Defaults where the camera is slow in the swimmer's own time (σ_T < SLOW_CAMERA_TIME_SCALE),
# measured on abf (batch 4, RMS distance of O_G, Brownian plant, 25 Hz).  With the paper's gain
# length × σ_L (5 µm) the sinusoid's RMS against the predicted fraction f: 0 → 0.553, 0.5 → 0.290,
# 0.75 → 0.274, 1 → 0.335, 1.25 → 0.431 µm (seed 0).  The predictor lets the loop run faster:
# gain length 4 µm (× 0.8), f = 0.75 → 0.241 µm, f = 0.5 → 0.220 µm (seed 1: 0.238, against
# 0.282 at 5 µm, f = 0.75); 3 µm → 0.265 µm, 2 of 4 converged (too fast for the latency).
# Without Brownian motion the sinusoid still leaves 0.183 µm (4 µm, f = 0.5): its bound is the
# loop's tracking of the 6 µm radius of curvature, not the diffusion.  Line 0.157 → 0.145 µm,
# helix 0.208 → 0.179 µm at (4 µm, 0.5) against (5 µm, 0.75).
PREDICT_LATENCY_SLOW_CAMERA = 0.5
GAIN_LENGTH_SLOW_CAMERA = 0.8


def default_predict_latency(time_scale: float) -> float:
    """The default :attr:`FollowConfig.predict_latency` of a swimmer of time scale σ_T
    (helixjax.scale): ``PREDICT_LATENCY_SLOW_CAMERA`` when σ_T < 0.5 — a camera at the paper's
    rate is then over 2× slower relative to the swimmer (abf: 4.2×) and its one-frame latency a
    sizeable part of the loop's time constant —, else 0 (the paper's loop, unchanged)."""
    return PREDICT_LATENCY_SLOW_CAMERA if float(time_scale) < SLOW_CAMERA_TIME_SCALE else 0.0


def default_gain_length_factor(time_scale: float) -> float:
    """The factor on the similarity-scaled gain length (the paper's 4 mm × σ_L) of a swimmer of
    time scale σ_T: ``GAIN_LENGTH_SLOW_CAMERA`` where the latency predictor is on by default
    (σ_T < 0.5: with the stale pose carried forward the loop can be run faster than at
    similarity), else 1 (the paper's gains)."""
    return GAIN_LENGTH_SLOW_CAMERA if float(time_scale) < SLOW_CAMERA_TIME_SCALE else 1.0


def make_path(name: str, length_scale: float = 1.0):
    """One of the paper's three reference paths (module docstring), every length × σ_L
    (``length_scale``, :mod:`helixjax.scale`; 1 = the paper's mm-scale paths)."""
    k = float(length_scale)
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"length_scale must be > 0; got {length_scale!r}")
    if name == "line":
        return paths.line((0.0, 0.0, 0.0), (1.0, 0.2, 0.1), 0.08 * k)
    if name == "helix":
        return paths.helix((0.0, 0.0, 0.0), 0.020 * k, 0.030 * k, 1.0)
    if name == "sinusoid":
        d = (math.cos(math.radians(10.0)), 0.0, math.sin(math.radians(10.0)))
        return paths.inclined_sinusoid((0.0, 0.0, 0.0), d, 0.008 * k, 0.040 * k, 0.080 * k)
    raise ValueError(f"--path must be one of {PAPER_PATHS}; got {name!r}")


def default_gains(scale=None) -> Gains:
    """The default gains of a swimmer of :class:`helixjax.scale.SwimmerScale` ``scale`` (default
    the paper's): the paper's critically damped 4 mm loop scaled by σ_L, its length ×
    :func:`default_gain_length_factor` (0.8 where the camera is slow for the swimmer
    and the latency predictor is on, e.g. abf: 4 µm instead of 5 µm)."""
    sc = SwimmerScale() if scale is None else scale
    return Gains().scaled(sc.length * default_gain_length_factor(sc.time))


def default_follow_params(model_params, info, freq_Hz=None, gains: Gains = Gains(), delta_theta_i_rad=None,
                          delta_theta_d_rad=0.0, omega_max_rad_s=2.0, adapt_rate_per_m_s=30.0, scale=None):
    """FollowParams for a swimmer model: gains (critically damped, 4 mm length scale),
    compensation inclination from the model at the frequency, nominal speed |v| of the model
    spinning synchronously at f about the held axis (open_loop.nominal_velocity).

    ``scale``: a :class:`helixjax.scale.SwimmerScale` (default: the paper's, σ = 1).  The
    rate bound Ω_max (``omega_max_rad_s`` is the paper swimmer's) scales by 1/σ_T, the
    adaptation rate γ by 1/(σ_L σ_T), the climb bound's gain by 1/σ_L and the loop's internal
    lengths and times (FollowParams.length_scale, .time_scale) with it; ``gains`` are taken
    as given (scale them with :meth:`Gains.scaled`)."""
    sc = SwimmerScale() if scale is None else scale

    f = info.operating_frequency_Hz if freq_Hz is None else float(freq_Hz)
    fso = float(presets.f_step_out_Hz(model_params, info.B0_T))
    if not 0 < f < fso:
        raise ValueError(f"--freq-Hz {f} Hz must be in (0, step-out {fso:.3g} Hz) for this swimmer and B0 = {info.B0_T} T")
    di = float(presets.hold_inclination_rad(model_params, f)) if delta_theta_i_rad is None else float(delta_theta_i_rad)
    law = make_gains(gains.kd1_per_m2, gains.kt1_per_m, gains.kd2_per_m2, gains.kt2_per_m,
                     delta_theta_i_rad=di, delta_theta_d_rad=delta_theta_d_rad,
                     omega_max_rad_s=omega_max_rad_s / sc.time, u1_smooth_m_s=1e-4 * sc.speed,
                     climb_gain_per_m=1000.0 / sc.length)
    # total speed along x_d: the model's roll-averaged velocity spinning at f about the held axis

    axis = jnp.array([math.cos(di), 0.0, math.sin(di)])
    v = float(jnp.linalg.norm(nominal_velocity(model_params, f, axis)))
    lam = float(paper_gain_T_s_per_rad(model_params)) if gains.lam_T_s_per_rad is None else float(gains.lam_T_s_per_rad)
    if not lam > 0:
        raise ValueError(f"lam_T_s_per_rad must be > 0; got {lam}")

    return FollowParams(law, jnp.asarray(f), jnp.asarray(info.B0_T), jnp.asarray(lam), jnp.asarray(v), model_params,
                        jnp.asarray(float(adapt_rate_per_m_s) / (sc.length * sc.time)),
                        jnp.asarray(centre_of_mobility_offset_m(model_params)),
                        length_scale=jnp.asarray(sc.length), time_scale=jnp.asarray(sc.time))


def initial_states(path, n, rng, offset_m=5e-3, heading_error_rad=math.radians(30.0), delta_theta_i_rad=0.0,
                   reference_offset_m=0.0, s_start_m=0.01):
    """Start poses: the controlled point (O_G + ℓ x_B, ℓ = ``reference_offset_m``)
    ``offset_m`` off the path at arc length ``s_start_m`` (random direction ⊥ tangent), the
    axis turned by ``heading_error_rad`` (random side) from the tilted tangent."""
    ang = rng.uniform(0, 2 * np.pi, n)
    side = rng.choice([-1.0, 1.0], n)
    roll = rng.uniform(0, 2 * np.pi, n)
    return start_poses(path, s_start_m, ang, side, roll, offset_m, heading_error_rad, delta_theta_i_rad,
                       reference_offset_m)


@jax.jit
def start_poses(path, s_start_m, direction_rad, side, roll_rad, offset_m, heading_error_rad, delta_theta_i_rad=0.0,
                reference_offset_m=0.0) -> PlantState:
    """Start poses (one compiled program) from their draws ``direction_rad``, ``side`` (±1) and
    ``roll_rad`` (n,): the controlled point (O_G + ℓ x_B, ℓ = ``reference_offset_m``)
    ``offset_m`` (scalar or (n,)) off the path at ``s_start_m`` along cos(direction) y_F +
    sin(direction) z_F, the axis turned in azimuth by ``side`` · ``heading_error_rad`` from the
    δθi-tilted tangent, rolled by ``roll_rad``."""
    fr = paths.frame_at(path, s_start_m)
    ang, side, roll = (jnp.asarray(a, dtype=fr.point.dtype) for a in (direction_rad, side, roll_rad))
    off = jnp.cos(ang)[None] * fr.y_F[:, None] + jnp.sin(ang)[None] * fr.z_F[:, None]
    p_ref = fr.point[:, None] + jnp.broadcast_to(offset_m, ang.shape)[None] * off
    td0, ti0 = rotations.angles_from_axis(axis_from_disturbance(fr.x_F, 0.0, delta_theta_i_rad))
    q0 = rotations.quat_from_angles(td0 + side * heading_error_rad, jnp.full(ang.shape, ti0), roll)
    x_B = rotations.body_axes(q0)[0]
    return PlantState(p_ref - reference_offset_m * x_B, q0)
