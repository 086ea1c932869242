"""Stokes solver and wall-aware plant: validation tables and timings (one run; last line JSON).

1. Lone sphere: translation/rotation resistance against 6πμa, 8πμa³ (300, 600, 1200 head nodes).
2. Sphere beside a wall: normal factor against Brenner (1961), parallel against Faxén's series,
   h/a = 1.2, 1.5, 2, 3, 5.
3. Helix (no head) against Rodenborn et al. 2013 (PNAS 110, E338), Fig. 2 as digitised in a public
   file (RODENBORN_FIG2 below): measured thrust F = A12 Ω, torque T = A22 Ω, drag D = A11 U of a
   rotating non-translating / translating non-rotating helix, R = 6.3 mm, L = 130 mm, a = 0.397 mm,
   five pitches; rs and RFT (Lighthill) on the same rows; rs against the slender-body values of
   the λ/R = 9.811 row.  Then a denser pitch sweep λ/R = 2…20 (a/R = 1/16, L/R = 20), rs vs RFT.
4. Presets shm and abf: the solver's mobility about O_G against the presets' RFT, entry by entry.
5. Convergence: every spacing halved (sphere, helix, shm, abf).
6. Timing: one 6×6 at the default resolution (jit, compiled), the wall table, and a batched
   rollout (1024 swimmers) of the wall-aware plant against the free plant.

    python benchmarks/stokes.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from helixjax import rft, rotations, wall, wall_plant  # noqa: E402
from helixjax.fields import rotating_field  # noqa: E402
from helixjax.mobility_cmd import preset_geometry, preset_mobility  # noqa: E402
from helixjax.plant import PlantState  # noqa: E402
from helixjax.presets import preset  # noqa: E402
from helixjax.rollout import RolloutConfig, simulate_open_loop  # noqa: E402
from helixjax.stokes_geometry import Resolution, default_resolution, geometry_from_dict  # noqa: E402
from helixjax.stokes_solver import Wall, resistance, resistance_jit, scaled_change  # noqa: E402
from helixjax.wall_factors import brenner_perpendicular as brenner, faxen_parallel as faxen  # noqa: E402


def sphere_tables(quick):
    a, mu = 1e-3, 1.0
    g = geometry_from_dict({"sphere_radius_m": a, "viscosity_Pa_s": mu})
    free = []
    for n in (300, 600) if quick else (300, 600, 1200):
        R = np.asarray(resistance(g, Resolution(0, n)))
        free.append({"n_head": n, "translation_over_6pi_mu_a": R[0, 0] / (6 * math.pi * mu * a),
                     "rotation_over_8pi_mu_a3": R[3, 3] / (8 * math.pi * mu * a**3)})
    rows = []
    for n in (400,) if quick else (400, 1200):
        for ha in (1.2, 1.5, 2.0, 3.0, 5.0):
            R = np.asarray(resistance(g, Resolution(0, n), wall=Wall(jnp.array([0.0, 0.0, 1.0]), jnp.asarray(ha * a))))
            six = 6 * math.pi * mu * a
            rows.append({"n_head": n, "h_over_a": ha, "perpendicular": R[2, 2] / six, "brenner": brenner(ha),
                         "perp_rel_err": R[2, 2] / six / brenner(ha) - 1, "parallel": R[0, 0] / six, "faxen": faxen(ha),
                         "par_rel_err": R[0, 0] / six / faxen(ha) - 1})
    return free, rows


def pitch_sweep(quick):
    """Rodenborn-type nondimensional thrust/torque/drag, R = 1, a/R = 1/16, L/R = 20 (their a/R, L/R range)."""
    Rh, b, L, mu = 1.0, 1.0 / 16.0, 20.0, 1.0
    rows = []
    for lam in ((2.0, 6.0, 12.0) if quick else (2.0, 3.0, 4.5, 6.0, 9.0, 12.0, 16.0, 20.0)):
        geo = {"helix_radius_m": Rh, "pitch_m": lam, "axial_length_m": L, "filament_radius_m": b, "viscosity_Pa_s": mu}
        g = geometry_from_dict(geo)
        Rs = np.asarray(resistance(g, default_resolution(g, filament="line")))  # the tube needs ~7000 nodes here
        Rr = np.linalg.inv(rft.helix_mobility(mu, Rh, lam, L / lam, b, 0.0, 0.0))
        row = {"lambda_over_R": lam}
        for name, R in (("rs", Rs), ("rft", Rr)):  # nondimensional by μ R² (thrust), μ R³ (torque), μ R (drag)
            row[f"thrust_{name}"] = abs(R[0, 3]) / (mu * Rh**2)
            row[f"torque_{name}"] = R[3, 3] / (mu * Rh**3)
            row[f"drag_{name}"] = R[0, 0] / (mu * Rh)
        for q in ("thrust", "torque", "drag"):
            row[f"{q}_rft_over_rs"] = row[f"{q}_rft"] / row[f"{q}_rs"]
        rows.append(row)
    return rows


# Rodenborn et al. 2013, Fig. 2, as transcribed (digitised from the figure) in a public GitHub file
# ("print ABD results from Rodenborn et al ... figure 2"): R = 6.3 mm, L = 130 mm, filament radius
# a = 0.397 mm (their methods section); measured thrust/(μΩR²), torque/(μΩR³), drag/(μUR).
RODENBORN_FIG2 = {
    "R_m": 6.3e-3, "L_m": 130e-3, "a_m": 0.397e-3,
    "lambda_over_R": [2.226, 3.677, 6.509, 9.811, 15.241],
    "thrust": [6.264, 9.598, 11.034, 9.569, 7.845],
    "torque": [131.93, 100.80, 81.93, 72.69, 68.07],
    "drag": [52.06, 46.96, 39.41, 35.29, 34.12],
    # the same file's slender-body values for the fourth row (λ/R = 9.811)
    "sbt_row": 3, "lighthill_sbt": [9.251, 69.27, 34.13], "johnson_sbt": [9.156, 66.43, 32.88],
}


def rodenborn_rows(filament="tube", factor=2.0 / 3.0):
    """Rodenborn's rows with the filament as a tube (default 4 nodes around: the default 6 needs ~6500
    nodes on the λ/R = 2.2 helix, too many for a dense solve here) or as a line of blobs."""
    d = RODENBORN_FIG2
    R, L, a = d["R_m"], d["L_m"], d["a_m"]
    rows = []
    for i, lr in enumerate(d["lambda_over_R"]):
        lam = lr * R
        g = geometry_from_dict({"helix_radius_m": R, "pitch_m": lam, "axial_length_m": L, "filament_radius_m": a})
        res = default_resolution(g, factor, filament=filament)
        Rs = np.asarray(resistance(g, res))
        Rr = np.linalg.inv(rft.helix_mobility(1.0, R, lam, L / lam, a, 0.0, 0.0))
        row = {"lambda_over_R": lr, "filament": filament, "resolution": res._asdict()}
        for q, k in (("thrust", (0, 3)), ("torque", (3, 3)), ("drag", (0, 0))):
            scale = {"thrust": R**2, "torque": R**3, "drag": R}[q]
            row[f"{q}_measured"] = d[q][i]
            row[f"{q}_rs"] = abs(Rs[k]) / scale
            row[f"{q}_rft"] = abs(Rr[k]) / scale
            row[f"{q}_rs_err"] = row[f"{q}_rs"] / d[q][i] - 1
            row[f"{q}_rft_err"] = row[f"{q}_rft"] / d[q][i] - 1
        if i == d["sbt_row"]:
            for name in ("lighthill_sbt", "johnson_sbt"):
                row[f"rs_vs_{name}"] = [row[f"{q}_rs"] / v - 1 for q, v in zip(("thrust", "torque", "drag"), d[name])]
        rows.append(row)
    return rows


def presets_vs_rft():
    out = {}
    for name in ("shm", "abf"):
        Ms, Mr, rel = preset_mobility(name)
        params, _ = preset(name)
        pr = params._replace(mobility_ref=jnp.asarray(Ms))
        from helixjax.presets import f_step_out_Hz, propulsion_speed_per_Hz

        _, info = preset(name)
        out[name] = {"M_rs": Ms.tolist(), "M_rft": Mr.tolist(), "rel_diff_scaled": rel.tolist(),
                     "diag_ratio_rft_over_rs": (np.diag(Mr) / np.diag(Ms)).tolist(),
                     "D11_ratio_rft_over_rs": float(Mr[0, 3] / Ms[0, 3]),
                     "propulsion_m_per_turn_rs": float(propulsion_speed_per_Hz(pr)),
                     "propulsion_m_per_turn_rft": float(propulsion_speed_per_Hz(params)),
                     "step_out_Hz_rs": float(f_step_out_Hz(pr, info.B0_T)), "step_out_Hz_rft": info.step_out_Hz}
    return out


def convergence_table():
    """Every spacing halved (default_resolution factor 2): the 6×6 resistance's change, max |ΔR_ij|/√(R_ii R_jj)
    and the relative spectral norm of the scaled change (stokes_solver.scaled_change)."""
    geos = {"sphere": {"sphere_radius_m": 1e-3},
            "helix": {"helix_radius_m": 2e-3, "pitch_m": 5e-3, "turns": 3, "filament_radius_m": 0.5e-3},
            "shm": preset_geometry("shm"), "abf": preset_geometry("abf")}
    out = {}
    for name, d in geos.items():
        g = geometry_from_dict(d)
        r1, r2 = default_resolution(g), default_resolution(g, 2.0)
        R1, R2 = np.asarray(resistance(g, r1)), np.asarray(resistance(g, r2))
        mx, nrm = scaled_change(R1, R2)
        out[name] = {"resolution": r1._asdict(), "refined": r2._asdict(), "max_scaled_change": mx, "norm_scaled_change": nrm,
                     "diag_rel_change": (np.abs(np.diag(R1) - np.diag(R2)) / np.diag(R2)).tolist()}
    return out


def timings(quick):
    g = geometry_from_dict(preset_geometry("shm"))
    r = default_resolution(g)
    resistance_jit(g, r).block_until_ready()
    t = time.perf_counter()
    n = 5
    for _ in range(n):
        resistance_jit(g, r).block_until_ready()
    one = (time.perf_counter() - t) / n
    rt = default_resolution(g, 2.0 / 3.0)
    t = time.perf_counter()
    table = wall.build_wall_table(g, rt, n_u=6, n_c=7, n_roll=4)
    table.dM.block_until_ready()
    t_table = time.perf_counter() - t
    params, info = preset("shm")
    ps = wall.solver_params(params, table)
    contact = wall_plant.default_contact(info.net_weight_N, float(table.M_free[2, 2]), 0.004, 0.05e-3)
    model = wall_plant.wall_model(table, [(0.0, 0.0, 1.0)], [0.0], contact)
    N = 1024
    rng = np.random.default_rng(0)
    q0 = rotations.quat_from_angles(jnp.asarray(rng.uniform(0, 6.3, N)), jnp.asarray(rng.uniform(-1, 1, N)), jnp.asarray(rng.uniform(0, 6.3, N)))
    g0 = jax.vmap(wall_plant.min_gap_m, in_axes=(None, -1, -1))(model, jnp.zeros((3, N)), q0)
    p0 = jnp.stack([jnp.zeros(N), jnp.zeros(N), jnp.asarray(rng.uniform(0.05e-3, 3e-3, N)) - g0])
    prog = rotating_field(2.3, info.B0_T, axis=(0.3, 0.0, -1.0))
    frames, sub, dt = (10 if quick else 50), 5, 0.004
    run = jax.jit(wall_plant.rollout_open_loop, static_argnames=("dt_s", "substeps", "n_frames", "field_fn"))
    run(model, ps, PlantState(p0, q0), prog, dt_s=dt, substeps=sub, n_frames=frames)[0].block_until_ready()
    t = time.perf_counter()
    P, Q, G = run(model, ps, PlantState(p0, q0), prog, dt_s=dt, substeps=sub, n_frames=frames)
    P.block_until_ready()
    t_wall = time.perf_counter() - t
    cfg = RolloutConfig(dt_s=dt, substeps=sub, n_frames=frames, integrator="qrk4")
    simulate_open_loop(ps, PlantState(p0, q0), prog, cfg).position_m.block_until_ready()
    t = time.perf_counter()
    simulate_open_loop(ps, PlantState(p0, q0), prog, cfg).position_m.block_until_ready()
    t_free = time.perf_counter() - t
    return {"one_6x6_default_s": one, "resolution": r._asdict(), "wall_table_s": t_table, "wall_table_solves": 5 * 7 * 4,
            "wall_table_resolution": rt._asdict(), "batch": N, "steps": frames * sub,
            "wall_plant_rollout_s": t_wall, "free_plant_rollout_s": t_free, "wall_over_free": t_wall / t_free,
            "min_gap_m": float(np.asarray(G).min())}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    free, wall_rows = sphere_tables(args.quick)
    print("sphere, free:", json.dumps(free))
    for r in wall_rows:
        print("sphere/wall n={n_head} h/a={h_over_a}: perp {perpendicular:.4f} (Brenner {brenner:.4f}, {perp_rel_err:+.2%}), "
              "par {parallel:.4f} (Faxén {faxen:.4f}, {par_rel_err:+.2%})".format(**r))
    rod = rodenborn_rows("line", 1.0) + rodenborn_rows("tube", 2.0 / 3.0)
    for r in rod:
        print(r["filament"], r["resolution"])
        print("Rodenborn λ/R={lambda_over_R:6.3f}: thrust meas {thrust_measured:.3g} rs {thrust_rs:.3g} ({thrust_rs_err:+.1%}) rft {thrust_rft:.3g} ({thrust_rft_err:+.0%}); "
              "torque meas {torque_measured:.4g} rs {torque_rs:.4g} ({torque_rs_err:+.1%}) rft {torque_rft:.4g} ({torque_rft_err:+.0%}); "
              "drag meas {drag_measured:.3g} rs {drag_rs:.3g} ({drag_rs_err:+.1%}) rft {drag_rft:.3g} ({drag_rft_err:+.0%})".format(**r))
        for k in ("rs_vs_lighthill_sbt", "rs_vs_johnson_sbt"):
            if k in r:
                print("   ", k, "(thrust, torque, drag):", ["%+.1f%%" % (100 * x) for x in r[k]])
    sweep = pitch_sweep(args.quick)
    for r in sweep:
        print("λ/R={lambda_over_R:5.1f}  thrust rs {thrust_rs:.4g} rft {thrust_rft:.4g} ({thrust_rft_over_rs:.2f}×)  torque rs {torque_rs:.4g} "
              "rft {torque_rft:.4g} ({torque_rft_over_rs:.2f}×)  drag rs {drag_rs:.4g} rft {drag_rft:.4g} ({drag_rft_over_rs:.2f}×)".format(**r))
    pv = presets_vs_rft()
    for k, v in pv.items():
        print(k, "diag RFT/rs", np.round(v["diag_ratio_rft_over_rs"], 3).tolist(), "D11 RFT/rs", round(v["D11_ratio_rft_over_rs"], 3),
              "v/f rs", v["propulsion_m_per_turn_rs"], "rft", v["propulsion_m_per_turn_rft"], "f_so rs", v["step_out_Hz_rs"], "rft", v["step_out_Hz_rft"])
    conv = convergence_table()
    print("convergence", json.dumps(conv))
    tm = timings(args.quick)
    print("timings", json.dumps(tm))
    print(json.dumps({"sphere_free": free, "sphere_wall": wall_rows, "rodenborn_fig2": rod, "pitch_sweep": sweep, "presets": pv, "convergence": conv, "timings": tm}))


if __name__ == "__main__":
    main()
