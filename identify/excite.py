"""Identification experiments: design a field program, simulate it, write log v1.

:func:`design_excitation` builds a piecewise-linear field program (a
:class:`helixjax.fields.FieldTable`) of segments of ``segment_s``: each holds a frequency
from ``fractions`` × the step-out frequency f_so of the design model (default 0.3–0.85,
visited in a shuffled order so every level meets every steering state) and a rotation
axis, reached by a linear ramp of ``ramp_s``.  The axis steps alternately in yaw
(horizontal plane, ±25–60°) and in inclination (vertical plane, around the hold
inclination of that frequency ±0.4 rad, clipped to [−0.3, 1.2] rad); the steps shrink as
the frequency approaches step-out, since steering takes torque from the same m B0 budget.
What each part excites: the frequency levels the axial mobility c11 (phase lag and wobble
grow as f → f_so) and propulsion D; the axis steps the transverse response (c33, and
c13 through the wobble); the inclinations sedimentation along (A11) and across (A22 = A33)
the axis.  c22 cannot be excited magnetically (T = m × B ⊥ m = m y_B).

:func:`simulate_log` integrates the core plant (rollout, RKMK4, float64) under the field
*as logged* (samples at ``field_rate_Hz``, linearly interpolated, exactly as log v1 defines
it), then adds Gaussian tracking noise (σ_p on x, y, z; σ_θ on θd, θi), lost frames
(valid = 0) and gross outliers (position jumps of 1–3 mm, angle jumps of 10–30°).  With
``brownian=True`` the plant carries the fluctuation–dissipation kicks ⟨ξξᵀ⟩ = 2 k_B T M dt of
the core rollout (temperature ``params.temperature_K``), and meta.json records
``temperature_K`` and ``brownian``.

**Scale-aware defaults** (:func:`excitation_defaults`), so that one command serves the mm-scale
``shm`` and the 30 µm ``abf`` swimmer alike:

* field sampling: ``field_rate_Hz`` = max(200 Hz, 40 f_max) — at least 40 samples per turn of
  the fastest field of the program (log format v1 needs ≥ 20; 40 keeps the chord error of the
  linear interpolation of a rotating field below 0.3 %);
* integration step: ``dt_max_s`` = min(2 ms, 0.1 / (m B0 λ_max(C)), 1 / (40 f_max)) — a tenth of
  the fastest magnetic alignment time and 40 steps per field turn;
* tracking noise: σ_p = clip(0.04 × the propulsion length per turn 2π (D C⁻¹)_xx, 0.5 µm, 50 µm)
  (a camera resolving 1/25 of a pitch; a microscope's ~0.5 µm floor, the paper's 50 µm ceiling);
* excitation: frequencies are fractions of the step-out frequency of the swimmer, 2.5 s
  segments (``steer_rate_per_s`` κ = ½ c33 m B0, the axis response rate, is reported; longer
  segments for slowly steering swimmers — 5/κ — cost steering events and lost fits).

For ``shm`` these give exactly the former fixed defaults (200 Hz, 2 ms, 50 µm, 2.5 s segments).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.fields import FieldTable, field_at, field_table
from helixjax.logs import Log
from helixjax.plant import PlantState
from helixjax.presets import f_step_out_Hz, hold_inclination_rad, min_hold_frequency_Hz, propulsion_speed_per_Hz
from helixjax.rollout import RolloutConfig, simulate_open_loop
from helixjax.rotations import angles_from_axis, axis_from_angles, quat_from_angles, rotate
from helixjax.swimmer import SwimmerParams, mobility_at

__all__ = ["design_excitation", "simulate_log", "write_program", "read_program", "truth_dict", "excitation_defaults",
           "PROGRAM_COLUMNS"]

PROGRAM_COLUMNS = ("t_s", "freq_Hz", "amplitude_T", "axis_x", "axis_y", "axis_z")
# 2.5 s segments whatever the steering rate κ: the transients are informative, and lengthening
# the segments to 5/κ for slowly steering swimmers cut a 60 s program to 6 steering events and
# lost their fits (tests/test_identify_any.py's near-diagonal swimmer, 11 s segments)
SEGMENT_S = 2.5


def excitation_defaults(params: SwimmerParams, B0_T, *, f_max_Hz=None) -> dict:
    """Scale-aware defaults of the experiment (module docstring), from the swimmer's mobility (SI).

    Returns ``field_rate_Hz``, ``dt_max_s``, ``noise_pos_m``, ``segment_s`` and the numbers they come
    from (``f_max_Hz`` — the fastest field, default 0.85 f_so —, ``step_out_Hz``, ``steer_rate_per_s``,
    ``propulsion_per_turn_m``)."""
    if not B0_T > 0:
        raise ValueError(f"excitation_defaults: B0_T must be > 0; got {B0_T!r}")
    M = np.asarray(mobility_at(params), dtype=float)
    C = M[3:, 3:]
    m = float(np.linalg.norm(np.asarray(params.moment_body_A_m2)))
    fso = float(f_step_out_Hz(params, B0_T))
    fmax = float(f_max_Hz) if f_max_Hz is not None else 0.85 * fso
    field_rate = max(200.0, math.ceil(40.0 * fmax / 10.0) * 10.0)
    dt = min(2e-3, 0.1 / (m * B0_T * float(np.linalg.eigvalsh(0.5 * (C + C.T)).max())), 1.0 / (40.0 * max(fmax, 1e-12)))
    pitch = abs(float(propulsion_speed_per_Hz(params)))  # 2π (D C⁻¹)_xx, m per turn
    noise = float(np.clip(0.04 * pitch, 0.5e-6, 50e-6))
    kappa = 0.5 * float(C[2, 2]) * m * B0_T
    return dict(field_rate_Hz=field_rate, dt_max_s=dt, noise_pos_m=noise, segment_s=SEGMENT_S, f_max_Hz=fmax,
                step_out_Hz=fso, steer_rate_per_s=kappa, propulsion_per_turn_m=pitch)


def design_excitation(params: SwimmerParams, *, B0_T, duration_s=60.0, fractions=(0.3, 0.45, 0.6, 0.72, 0.85),
                      segment_s=SEGMENT_S, ramp_s=0.3, seed=0, coils=None) -> FieldTable:
    """Field program exciting C, D and A (see the module docstring); ValueError past coil limits.

    ``params`` the design model (one swimmer, at its actual viscosity), ``B0_T`` the
    field amplitude.  With ``coils`` (a :class:`helixjax.control.actuation.coils.HelmholtzCoils`, or
    ``"default"``) the program is checked against the coil current/voltage limits.
    """
    if not duration_s > 0 or not B0_T > 0:
        raise ValueError("design_excitation: duration_s and B0_T must be > 0")
    if not segment_s > 0:
        raise ValueError(f"design_excitation: segment_s must be > 0; got {segment_s!r}")
    if max(fractions) >= 1.0 or min(fractions) <= 0:
        raise ValueError("design_excitation: fractions of the step-out frequency must lie in (0, 1)")
    rng = np.random.default_rng(seed)
    fso = float(f_step_out_Hz(params, B0_T))
    fmin_hold = float(min_hold_frequency_Hz(params))
    n_seg = max(1, int(math.ceil(duration_s / segment_s)))
    levels = []
    while len(levels) < n_seg:
        levels += list(rng.permutation(fractions))
    knots_t, knots_f, knots_ax = [], [], []
    yaw, t = 0.0, 0.0
    for s in range(n_seg):
        frac = float(levels[s])
        f = frac * fso
        base = float(hold_inclination_rad(params, f)) if f > fmin_hold * 1.02 else 0.3
        base = min(base, 1.1)
        shrink = 1.25 - frac
        if s % 2 == 0:
            yaw += float(rng.choice([-1, 1]) * rng.uniform(25, 60)) * math.pi / 180 * shrink
            incl = base + float(rng.uniform(-0.15, 0.15))
        else:
            incl = base + float(rng.uniform(-0.4, 0.4)) * shrink
        incl = float(np.clip(incl, -0.3, 1.2))
        ax = np.asarray(axis_from_angles(yaw, incl))
        t_on = t + (ramp_s if s > 0 else 0.0)
        t_end = min((s + 1) * segment_s, max(duration_s, t_on + 1e-3))
        for tt in (t_on, t_end):
            if knots_t and tt <= knots_t[-1]:
                continue
            knots_t.append(tt)
            knots_f.append(f)
            knots_ax.append(ax)
        t = t_end
    if knots_t[-1] < duration_s + 1.0:  # cover the last frame and the field samples after it
        knots_t.append(duration_s + 1.0)
        knots_f.append(knots_f[-1])
        knots_ax.append(knots_ax[-1])
    prog = field_table(np.array(knots_t), np.array(knots_f), np.full(len(knots_t), float(B0_T)), np.array(knots_ax).T)
    if coils is not None:
        try:
            from helixjax.control.actuation.coils import check_field_program, default_coils
        except ImportError:  # pragma: no cover - control layer not installed
            check_field_program = None
        if check_field_program is not None:
            check_field_program(default_coils() if coils == "default" else coils, prog)
    return prog


def write_program(path, prog: FieldTable) -> Path:
    """program.csv the rig can play: t_s,freq_Hz,amplitude_T,axis_x,axis_y,axis_z (linear between rows)."""
    path = Path(path)
    ax = np.asarray(prog.axis)
    ax = ax / np.linalg.norm(ax, axis=0)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(PROGRAM_COLUMNS)
        for i, tt in enumerate(np.asarray(prog.t_s)):
            w.writerow([repr(float(tt)), repr(float(prog.freq_Hz[i])), repr(float(prog.amplitude_T[i]))]
                       + [repr(float(a)) for a in ax[:, i]])
    return path


def read_program(path) -> FieldTable:
    """Read program.csv back into a FieldTable."""
    a = np.genfromtxt(path, delimiter=",", names=True)
    return field_table(a["t_s"], a["freq_Hz"], a["amplitude_T"], np.stack([a["axis_x"], a["axis_y"], a["axis_z"]]))


def _field_fn(cmd, t):
    table, inv_half = cmd
    i = jnp.round(t * inv_half).astype(jnp.int32)
    return table[:, i]


def truth_dict(params: SwimmerParams):
    """The true parameters as plain JSON (mobility at μ_ref, SI)."""
    M = np.asarray(params.mobility_ref)
    return {"reference_viscosity_Pa_s": float(params.reference_viscosity_Pa_s),
            "viscosity_Pa_s": float(params.viscosity_Pa_s),
            "magnetic_moment_A_m2": float(np.linalg.norm(np.asarray(params.moment_body_A_m2))),
            "net_weight_N": float(params.net_weight_N),
            "mobility": {"A": M[:3, :3].tolist(), "D": M[:3, 3:].tolist(), "C": M[3:, 3:].tolist()}}


def _program_f_max(program):
    if isinstance(program, FieldTable):
        return float(np.max(np.abs(np.asarray(program.freq_Hz))))
    return None


def simulate_log(params: SwimmerParams, program, *, duration_s=60.0, rate_Hz=30.0, field_rate_Hz=None,
                 dt_max_s=None, seed=0, noise_pos_m=50e-6, noise_angle_rad=0.01745, lost_fraction=0.0,
                 outlier_fraction=0.0, position0_m=(0.0, 0.0, 0.0), meta_extra=None, field_fn=field_at,
                 brownian=False) -> Log:
    """Simulate ``program`` with the core plant and return a (noisy) :class:`Log` (not written).

    ``field_rate_Hz`` and ``dt_max_s`` default to :func:`excitation_defaults` at the program's
    fastest frequency (200 Hz and 2 ms for ``shm``); ``brownian`` adds the plant's thermal kicks
    (PRNG key from ``seed``)."""
    if field_rate_Hz is None or dt_max_s is None:
        amp = np.asarray(program.amplitude_T) if isinstance(program, FieldTable) else None
        B0 = float(np.max(amp)) if amp is not None and np.max(amp) > 0 else 1e-3
        d = excitation_defaults(params, B0, f_max_Hz=_program_f_max(program))
        field_rate_Hz = d["field_rate_Hz"] if field_rate_Hz is None else field_rate_Hz
        dt_max_s = d["dt_max_s"] if dt_max_s is None else dt_max_s
    if not (duration_s > 0 and rate_Hz > 0 and field_rate_Hz > 0):
        raise ValueError("simulate_log: duration_s, rate_Hz and field_rate_Hz must be > 0")
    for nm, v in (("lost_fraction", lost_fraction), ("outlier_fraction", outlier_fraction)):
        if not 0 <= v < 1:
            raise ValueError(f"simulate_log: {nm} must be in [0, 1); got {v}")
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_Hz)) + 1
    period = 1.0 / rate_Hz
    sub = int(math.ceil(period / dt_max_s - 1e-9))
    dt = period / sub
    t_end = (n - 1) * period
    ft = np.arange(0.0, t_end + 2.0 / field_rate_Hz, 1.0 / field_rate_Hz)
    FB = np.asarray(field_at(program, jnp.asarray(ft)) if field_fn is field_at else
                    np.stack([np.asarray(field_fn(program, float(x))) for x in ft], 1))  # (3, m)
    stage = np.arange(2 * sub * (n - 1) + 3) * (0.5 * dt)
    table = np.stack([np.interp(stage, ft, FB[k]) for k in range(3)])
    B0 = FB[:, 0]
    ax0 = np.asarray(program.axis)[:, 0] if isinstance(program, FieldTable) else np.asarray(program.axis)
    td0, ti0 = (float(a) for a in angles_from_axis(jnp.asarray(ax0)))
    q0 = np.asarray(quat_from_angles(td0, ti0, 0.0))
    x0 = np.asarray(rotate(jnp.asarray(q0), jnp.array([1.0, 0, 0])))
    y0 = np.asarray(rotate(jnp.asarray(q0), jnp.array([0, 1.0, 0])))
    z0 = np.asarray(rotate(jnp.asarray(q0), jnp.array([0, 0, 1.0])))
    b = B0 - (B0 @ x0) * x0
    roll = math.atan2(float(b @ z0), float(b @ y0))
    state0 = PlantState(jnp.asarray(position0_m, dtype=float), quat_from_angles(td0, ti0, roll))
    cfg = RolloutConfig(dt_s=dt, substeps=sub, n_frames=n - 1, integrator="rkmk4", brownian=bool(brownian))
    # compiled once per configuration (the swimmer, the table and the key are arguments; an eager
    # rollout closing over them compiled anew for every log: ~1 s of a 10 s log's 1.1 s)
    tr = simulate_open_loop(params, state0, (jnp.asarray(table), jnp.asarray(2.0 / dt)), cfg,
                            key=jax.random.PRNGKey(int(seed)) if brownian else None, field_fn=_field_fn)
    pos = np.asarray(tr.position_m)  # (n, 3)
    ax = np.asarray(rotate(jnp.asarray(tr.quat).T, jnp.broadcast_to(jnp.array([1.0, 0, 0])[:, None], (3, n))))
    td, ti = (np.asarray(a) for a in angles_from_axis(jnp.asarray(ax)))
    t = np.arange(n) * period
    P = pos.T + rng.normal(0.0, noise_pos_m, (3, n))
    td = td + rng.normal(0.0, noise_angle_rad, n)
    ti = ti + rng.normal(0.0, noise_angle_rad, n)
    valid = rng.random(n) >= lost_fraction
    n_out = int(round(outlier_fraction * n))
    out_idx = rng.choice(np.flatnonzero(valid), size=min(n_out, int(valid.sum())), replace=False) if n_out else []
    for i in out_idx:
        d = rng.normal(size=3)
        P[:, i] += d / np.linalg.norm(d) * rng.uniform(1e-3, 3e-3)
        td[i] += rng.choice([-1, 1]) * np.deg2rad(rng.uniform(10, 30))
        ti[i] += rng.choice([-1, 1]) * np.deg2rad(rng.uniform(10, 30))
    td = np.arctan2(np.sin(td), np.cos(td))
    ti = np.clip(ti, -np.pi / 2, np.pi / 2)
    nan = np.where(valid, 1.0, np.nan)
    meta = {"format": "helixjax-log", "version": 1,
            "viscosity_Pa_s": float(params.viscosity_Pa_s),
            "magnetic_moment_A_m2": float(np.linalg.norm(np.asarray(params.moment_body_A_m2))),
            "net_weight_N": float(params.net_weight_N), "camera_rate_Hz": float(rate_Hz),
            "reference_viscosity_Pa_s": float(params.reference_viscosity_Pa_s),
            # a noise-free log (the truth, e.g. to render videos from) states no tracking noise (null)
            "tracking_noise_position_m": float(noise_pos_m) if noise_pos_m > 0 else None,
            "tracking_noise_angle_rad": float(noise_angle_rad) if noise_angle_rad > 0 else None,
            "field_rate_Hz": float(field_rate_Hz), "temperature_K": float(np.max(np.asarray(params.temperature_K))),
            "brownian": bool(brownian), "generator": "helixjax excite (simulated)", "seed": int(seed),
            "lost_fraction": float(lost_fraction), "outlier_fraction": float(outlier_fraction),
            "outlier_frames": [int(i) for i in sorted(out_idx)], "truth": truth_dict(params)}
    meta.update(meta_extra or {})
    return Log(meta=meta, t_s=t, x_m=P[0] * nan, y_m=P[1] * nan, z_m=P[2] * nan, theta_d_rad=td * nan,
               theta_i_rad=ti * nan, valid=valid, field_t_s=ft, field_B_T=FB.T)
