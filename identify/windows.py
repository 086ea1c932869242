"""Multiple shooting: cut logs into windows that each start from the observed pose.

Every log is cut into consecutive, non-overlapping windows of ``window_s`` (default 1 s).
Window n starts at the time t_n of its first frame; the model is integrated from t_n
with the log's field (linear interpolation of field.csv, evaluated once here at every
integrator stage time t_n + k·dt/2) and compared with the window's valid frames.  The
initial pose of each window is a nuisance parameter Z_n = (δp (3) in units of σ_p,
δθd, δθi in units of σ_θ, roll φ in rad) around a reference taken from the observations:

* position and axis: a robust line through the first ≤ 8 valid frames (Theil–Sen slope,
  median intercept), evaluated at t_n — robust to a lost or outlying first frame;
* roll (not observed: the camera sees the axis only): the magnet y_B is put at the
  field's direction in the plane ⊥ x_B, lagging it by the synchronous phase lag
  φ_lag = arcsin(min(f / f_so, 0.95)) of the initial model (f the local field frequency,
  f_so its step-out frequency).  The roll is forgotten within ~1/(m B c11) (tens of ms for
  the shm swimmer), so it is only weakly determined: a weak prior (σ = π) on it keeps the
  normal equations regular.

Windows with fewer than ``min_valid`` valid frames are dropped.  All windows of all logs
are stacked along a trailing batch axis N (the rollout's batch layout) and padded to
the same number of frames (mask 0).  The rollout outputs the model every camera period
(``substeps`` equal steps of ≤ ``dt_max_s`` each); observation times off that grid (camera
jitter, logs of another rate) are linearly interpolated between outputs — exact for a
uniform camera, which is the case the tests measure.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import jax.numpy as jnp


__all__ = ["WindowData", "WindowSpec", "build_windows", "field_frequency_Hz"]


class WindowData(NamedTuple):
    """Stacked window data (dynamic pytree; trailing axis N = windows)."""

    field: jnp.ndarray  # (3, 2S+1, N) field at the stage times t_n + k dt/2 (T)
    obs_pos: jnp.ndarray  # (3, J, N) observed positions (m); 0 where masked
    obs_ang: jnp.ndarray  # (2, J, N) observed θd, θi (rad)
    mask: jnp.ndarray  # (J, N) 1 valid, 0 lost / padding
    idx0: jnp.ndarray  # (J, N) int, output frame before the observation
    w: jnp.ndarray  # (J, N) linear interpolation weight in [0, 1)
    viscosity: jnp.ndarray  # (N,) Pa·s (meta of the log)
    moment: jnp.ndarray  # (N,) A·m²
    weight: jnp.ndarray  # (N,) N
    p_ref: jnp.ndarray  # (3, N) reference initial position (m)
    ang_ref: jnp.ndarray  # (2, N) reference initial θd, θi (rad)
    roll_ref: jnp.ndarray  # (N,) reference initial roll (rad)
    sigma: jnp.ndarray  # (2,) σ_p (m), σ_θ (rad)


class WindowSpec(NamedTuple):
    """Static facts about the windows (never traced)."""

    dt_s: float
    substeps: int  # integration steps per output frame (the camera period)
    n_frames: int  # output frames per window
    n_windows: int
    n_obs: int
    log_index: tuple  # log of each window
    t_start_s: tuple  # start time of each window


def field_frequency_Hz(t_s, B_T):
    """Instantaneous rotation frequency of sampled field vectors (Hz, one per interval)."""
    B = np.asarray(B_T)
    step = np.arctan2(np.linalg.norm(np.cross(B[:-1], B[1:]), axis=1), np.sum(B[:-1] * B[1:], axis=1))
    return step / (2 * np.pi * np.diff(np.asarray(t_s)))


def _theil_sen(t, y):
    if len(t) < 2:
        return float(y[0]), 0.0
    i, j = np.triu_indices(len(t), 1)
    slope = float(np.median((y[j] - y[i]) / (t[j] - t[i])))
    return float(np.median(y - slope * t)), slope


def _local_field(log, t, h=2e-3):
    ft, B = log.field_t_s, log.field_B_T
    tt = np.clip(np.array([t, t + h]), ft[0], ft[-1])
    b0 = np.array([np.interp(tt[0], ft, B[:, k]) for k in range(3)])
    b1 = np.array([np.interp(tt[1], ft, B[:, k]) for k in range(3)])
    dtt = max(tt[1] - tt[0], 1e-12)
    omega_vec = np.cross(b0, b1) / max(np.dot(b0, b0), 1e-300) / dtt  # ≈ B × Ḃ / |B|²
    return b0, omega_vec


def axes_at_zero_roll(theta_d, theta_i):
    """Body axes (x_B, y_B, z_B), each (N, 3), of ``quat_from_angles(θd, θi, 0)`` in numpy:
    x_B = (cos θi cos θd, cos θi sin θd, sin θi) (eq. 32), y_B horizontal, z_B = x_B × y_B."""
    cd, sd = np.cos(theta_d), np.sin(theta_d)
    ci, si = np.cos(theta_i), np.sin(theta_i)
    x = np.stack([ci * cd, ci * sd, si], axis=-1)
    y = np.stack([-sd, cd, np.zeros_like(cd)], axis=-1)
    z = np.stack([-si * cd, -si * sd, ci], axis=-1)
    return x, y, z


def _roll_references(theta_d, theta_i, B, omega_vec, f_so_Hz):
    """Roll (N,) putting y_B at the field direction ⊥ x_B, lagging it by the synchronous lag.

    ``theta_d``, ``theta_i``, ``f_so_Hz`` (N,); ``B``, ``omega_vec`` (N, 3).  numpy only
    (eager jnp would compile every primitive in a fresh process)."""
    x, y0, z0 = axes_at_zero_roll(theta_d, theta_i)
    rolls = np.zeros(len(theta_d))
    for n in range(len(theta_d)):
        b = B[n] - np.dot(B[n], x[n]) * x[n]
        nb = np.linalg.norm(b)
        if nb < 1e-300:
            continue
        b /= nb
        wx = float(np.dot(omega_vec[n], x[n]))
        f = abs(wx) / (2 * np.pi)
        lag = math.asin(min(f / max(f_so_Hz[n], 1e-12), 0.95)) * (1.0 if wx >= 0 else -1.0)
        yb = math.cos(lag) * b - math.sin(lag) * np.cross(x[n], b)
        rolls[n] = math.atan2(float(np.dot(yb, z0[n])), float(np.dot(yb, y0[n])))
    return rolls


def build_windows(logs, *, window_s=1.0, dt_max_s=2e-3, sigma=(50e-6, 0.01745), f_so_Hz=None,
                  min_valid=5):
    """(WindowData, WindowSpec) from a list of :class:`helixjax.logs.Log`.

    ``f_so_Hz`` — a callable ``f_so_Hz(log) -> float`` (step-out frequency of the initial
    model for that log) used by the roll reference; ``dt_max_s`` the largest integration
    step (the step is the camera period divided into equal substeps).
    """
    if not logs:
        raise ValueError("identify: no logs given")
    period = min(float(np.median(np.diff(lg.t_s))) for lg in logs)
    sub = int(math.ceil(period / dt_max_s - 1e-9))
    dt = period / sub
    rows = []
    for li, lg in enumerate(logs):
        rate = float(np.median(np.diff(lg.t_s)))
        per_win = max(2, int(round(window_s / rate)))
        fso = float(f_so_Hz(lg)) if f_so_Hz is not None else 1e9
        n = lg.n_frames
        for s in range(0, n, per_win):
            sl = slice(s, min(n, s + per_win))
            v = lg.valid[sl]
            if v.sum() < min_valid:
                continue
            t = lg.t_s[sl]
            t0 = float(t[0])
            ok = np.flatnonzero(v)[:8]
            tt = t[ok] - t0
            p_ref = [(_theil_sen(tt, getattr(lg, c)[sl][ok]))[0] for c in ("x_m", "y_m", "z_m")]
            td = np.unwrap(lg.theta_d_rad[sl][ok])
            a_ref = [_theil_sen(tt, td)[0], _theil_sen(tt, lg.theta_i_rad[sl][ok])[0]]
            a_ref[1] = float(np.clip(a_ref[1], -np.pi / 2 + 1e-6, np.pi / 2 - 1e-6))
            B, om = _local_field(lg, t0)
            rows.append(dict(li=li, t0=t0, tau=t - t0, valid=v, pos=np.stack([lg.x_m[sl], lg.y_m[sl], lg.z_m[sl]]),
                             ang=np.stack([lg.theta_d_rad[sl], lg.theta_i_rad[sl]]), p_ref=p_ref, a_ref=a_ref,
                             B=B, om=om, fso=fso, visc=float(lg.meta["viscosity_Pa_s"]),
                             mom=float(lg.meta["magnetic_moment_A_m2"]), W=float(lg.meta["net_weight_N"]), log=lg))
    if not rows:
        names = ", ".join(str(lg.path) if lg.path is not None else f"log {i}" for i, lg in enumerate(logs))
        raise ValueError(f"{names}: no window of {window_s} s holds {min_valid} valid frames (too few tracked "
                         "frames, or --window-s shorter than 5 camera periods)")
    rolls = _roll_references(np.array([r["a_ref"][0] for r in rows]), np.array([r["a_ref"][1] for r in rows]),
                             np.array([r["B"] for r in rows]), np.array([r["om"] for r in rows]),
                             np.array([r["fso"] for r in rows]))
    for r, roll in zip(rows, rolls):
        r["roll"] = float(roll)
    N = len(rows)
    J = max(len(r["tau"]) for r in rows)
    tau_max = max(float(r["tau"][-1]) for r in rows)
    n_fr = int(math.ceil(tau_max / period - 1e-9)) + 1
    S = n_fr * sub
    field = np.zeros((3, 2 * S + 1, N))
    obs_pos = np.zeros((3, J, N))
    obs_ang = np.zeros((2, J, N))
    mask = np.zeros((J, N))
    idx0 = np.zeros((J, N), dtype=np.int32)
    w = np.zeros((J, N))
    stage_t = np.arange(2 * S + 1) * (0.5 * dt)
    for n, r in enumerate(rows):
        lg = r["log"]
        ts = np.clip(r["t0"] + stage_t, lg.field_t_s[0], lg.field_t_s[-1])
        for k in range(3):
            field[k, :, n] = np.interp(ts, lg.field_t_s, lg.field_B_T[:, k])
        m = len(r["tau"])
        v = r["valid"]
        obs_pos[:, :m, n] = np.where(v, np.nan_to_num(r["pos"]), 0.0)
        obs_ang[:, :m, n] = np.where(v, np.nan_to_num(r["ang"]), 0.0)
        mask[:m, n] = v.astype(float)
        x = r["tau"] / period
        i0 = np.clip(np.floor(x + 1e-9).astype(int), 0, n_fr - 1)
        idx0[:m, n] = i0
        w[:m, n] = np.clip(x - i0, 0.0, 1.0)
    data = WindowData(
        jnp.asarray(field), jnp.asarray(obs_pos), jnp.asarray(obs_ang), jnp.asarray(mask), jnp.asarray(idx0),
        jnp.asarray(w), jnp.asarray([r["visc"] for r in rows]), jnp.asarray([r["mom"] for r in rows]),
        jnp.asarray([r["W"] for r in rows]), jnp.asarray(np.array([r["p_ref"] for r in rows]).T),
        jnp.asarray(np.array([r["a_ref"] for r in rows]).T), jnp.asarray([r["roll"] for r in rows]),
        jnp.asarray(np.asarray(sigma, dtype=float)))
    spec = WindowSpec(dt, sub, n_fr, N, J, tuple(r["li"] for r in rows), tuple(r["t0"] for r in rows))
    return data, spec
