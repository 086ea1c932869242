"""Identify the micro preset ``abf`` (30 µm, water, Brownian motion) from its default start.

The log is simulated by the core rollout **with thermal noise** (``RolloutConfig(brownian=True)``,
fluctuation–dissipation at the preset's 293 K) under ``design_excitation`` of the preset, then
tracking noise (0.5 µm, 1°) and 5 % lost frames are added; ``fit_logs`` runs from the default
(data-driven) start.  Brownian motion is not in the identifier's model, so it shows up as extra
residual (the noise re-estimate absorbs it).

    python benchmarks/identify_abf.py [--duration-s 60] [--seed 1] [--window-s 1]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate-Hz", type=float, default=30.0)
    ap.add_argument("--window-s", type=float, default=1.0, help="multiple-shooting window of the fit (s)")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from helixjax.fields import field_at
    from helixjax.identify import FitConfig, design_excitation, fit_logs
    from helixjax.identify.excite import _field_fn, truth_dict
    from helixjax.identify.parametrization import mobility_values
    from helixjax.logs import Log
    from helixjax.plant import PlantState
    from helixjax.presets import preset
    from helixjax.rollout import RolloutConfig, rollout
    from helixjax.rotations import angles_from_axis, quat_from_angles, rotate

    p, info = preset("abf")
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=args.duration_s, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    n = int(round(args.duration_s * args.rate_Hz)) + 1
    period = 1.0 / args.rate_Hz
    fmax = float(np.max(np.asarray(prog.freq_Hz)))
    field_rate = max(200.0, 40 * fmax)
    dt_max = min(2e-4, float(info.recommended_dt_s))
    sub = int(math.ceil(period / dt_max))
    dt = period / sub
    ft = np.arange(0.0, (n - 1) * period + 2.0 / field_rate, 1.0 / field_rate)
    FB = np.asarray(field_at(prog, jnp.asarray(ft)))
    stage = np.arange(2 * sub * (n - 1) + 3) * (0.5 * dt)
    table = np.stack([np.interp(stage, ft, FB[k]) for k in range(3)])
    ax0 = np.asarray(prog.axis)[:, 0]
    td0, ti0 = (float(a) for a in angles_from_axis(jnp.asarray(ax0)))
    state0 = PlantState(jnp.zeros(3), quat_from_angles(td0, ti0, 0.0))
    cfg = RolloutConfig(dt_s=dt, substeps=sub, n_frames=n - 1, integrator="rkmk4", brownian=True)
    tr = rollout(p, state0, cfg, command=(jnp.asarray(table), 2.0 / dt), field_fn=_field_fn,
                 key=jax.random.PRNGKey(args.seed))
    pos = np.asarray(tr.position_m).T
    ax = np.asarray(rotate(jnp.asarray(tr.quat).T, jnp.broadcast_to(jnp.array([1.0, 0, 0])[:, None], (3, n))))
    td, ti = (np.asarray(a) for a in angles_from_axis(jnp.asarray(ax)))
    sp, sa = 0.5e-6, math.radians(1.0)
    P = pos + rng.normal(0, sp, pos.shape)
    td = td + rng.normal(0, sa, n)
    td = np.arctan2(np.sin(td), np.cos(td))
    ti = np.clip(ti + rng.normal(0, sa, n), -math.pi / 2, math.pi / 2)
    valid = rng.random(n) >= 0.05
    nan = np.where(valid, 1.0, np.nan)
    meta = {"format": "helixjax-log", "version": 1, "viscosity_Pa_s": float(p.viscosity_Pa_s),
            "magnetic_moment_A_m2": info.magnetic_moment_A_m2, "net_weight_N": info.net_weight_N,
            "camera_rate_Hz": args.rate_Hz, "tracking_noise_position_m": sp, "tracking_noise_angle_rad": sa,
            "truth": truth_dict(p)}
    lg = Log(meta=meta, t_s=np.arange(n) * period, x_m=P[0] * nan, y_m=P[1] * nan, z_m=P[2] * nan,
             theta_d_rad=td * nan, theta_i_rad=ti * nan, valid=valid, field_t_s=ft, field_B_T=FB.T)
    res = fit_logs([lg], FitConfig(progress=False, window_s=args.window_s))
    tv = mobility_values(np.asarray(p.mobility_ref))
    out = dict(converged=res.quality["converged"], start=res.quality["start"],
               rms_position_m=res.quality["rms_position_m"], sigma_position_m=res.quality["sigma_position_m"],
               rms_angle_rad=res.quality["rms_angle_rad"], wall_time_s=res.quality["wall_time_s"])
    for n_ in ("C11", "C13", "C33", "D11", "A11", "A22_A33", "lever_arm_m"):
        v, s = res.values[n_], res.std[n_]
        out[n_] = dict(value=v, truth=tv[n_], rel=(v - tv[n_]) / tv[n_], z=(v - tv[n_]) / s if s else None)
        print(f"{n_:12s} rel {(v - tv[n_]) / tv[n_]:+.3%}  z {((v - tv[n_]) / s) if s else float('nan'):+.2f}")
    for w in res.warnings:
        print("warning:", w)
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main()
