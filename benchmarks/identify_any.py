"""Identify swimmers helixjax did not design (issue 9): N random physical swimmers, default start.

Each swimmer is drawn by ``tests/swimmer_generator.py`` (own resistive-force sum, random helix,
head, lever arm of either sign, ±c13, viscosity 0.5–1.5 Pa·s, moment and weight ×0.3–3) and its
log written by ``scipy.integrate.solve_ivp`` (not the identifier's rollout): 60 s at 30 Hz, 50 µm /
1° tracking noise, 5 % lost frames, the identification program ``design_excitation`` of the
swimmer.  ``helixjax identify`` runs from its default (data-driven) start through the CLI, so the
model.json, its ``fit.converged`` and the exit status are what is judged.  Pass: C11, C13, C33
within 5 % and within 3 reported standard errors.

Two further columns say what bounds C13: ``se/c11`` — its reported standard error over C11
(the axis observes c13 only through the wobble, a cone of half-angle ~|c13|/c11 at the spin
frequency: whatever the program, se(C13)/C11 ≈ σ_θ/√(frames), docs/identify.md), and
``T5%`` — the log length (s) at which the standard error would be 2.5 % of |C13| (so that
5 % is a 2σ bound), 60 s × (se/|C13| / 0.025)².

    python benchmarks/identify_any.py [--n 20] [--duration-s 60] [--seed0 1000] [--out out/identify_any]

``--micro`` (issue 14): random *micro* swimmers instead (``random_micro_swimmer``: µm helix and
head in water, step-out 20–60 Hz, near-buoyant, 293 K), their logs written with Brownian motion
by the generator's own Euler–Maruyama scheme at the centre of mobility (``simulate_brownian``,
not helixjax's plant), tracking noise of ``excite``'s scale-aware default (4 % of the pitch per
turn, ≥ 0.5 µm; 1°), meta.json ``temperature_K`` set; ``helixjax identify`` (``--estimator
auto``: the Kalman fit when the diffusion matters) judged as above.

    python benchmarks/identify_any.py --micro [--n 5] [--duration-s 60]

Prints one row per swimmer and a JSON summary as the last line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--out", default="out/identify_any")
    ap.add_argument("--micro", action="store_true", help="micro swimmers with Brownian motion (issue 14)")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import swimmer_generator as G
    from helixjax.logs import write_log

    exe = os.path.join(os.path.dirname(sys.executable), "helixjax")
    rows = []
    print(f"{'#':>3} {'f_so':>5} {'lever':>6} {'c13/√':>7} {'μ':>5} | {'C11 err':>8} {'z':>5} | {'C13 err':>8} {'z':>5} | "
          f"{'C33 err':>8} {'z':>5} | {'se/c11':>7} {'T5%':>6} | conv est start pass  wall  (lever: mm, µm with --micro)")
    for i in range(args.n):
        seed = args.seed0 + i
        rng = np.random.default_rng(seed)
        sw = G.random_micro_swimmer(rng) if args.micro else G.random_swimmer(rng)
        prog = G.design_for(sw, args.duration_s, seed)
        noise = dict(noise_pos_m=G.micro_noise_pos_m(sw), brownian=True) if args.micro else {}
        lg = G.swimmer_log(sw, prog, duration_s=args.duration_s, rate_Hz=30.0, seed=seed, lost_fraction=0.05, **noise)
        d = os.path.join(args.out, f"swimmer{i:02d}")
        write_log(os.path.join(d, "log"), lg, overwrite=True)
        model = os.path.join(d, "model.json")
        t0 = time.perf_counter()
        p = subprocess.run([exe, "identify", os.path.join(d, "log"), "-o", model, "--no-progress"],
                           capture_output=True, text=True,
                           env={**os.environ, "HELIXJAX_COMPILE_CACHE": "1",
                                "HELIXJAX_CACHE_DIR": os.path.join(args.out, "xla")})  # accuracy study: cache on
        wall = time.perf_counter() - t0
        M = sw.mobility
        tv = {"C11": M[3, 3], "C13": M[3, 5], "C33": M[5, 5]}
        row = dict(i=i, seed=seed, f_so_Hz=sw.f_so_Hz, lever_arm_mm=sw.lever_arm_m * 1e3, estimator=None,
                   c13_norm=M[3, 5] / np.sqrt(M[3, 3] * M[5, 5]), viscosity=sw.viscosity_Pa_s, rc=p.returncode,
                   wall_s=wall, min_hold_Hz=sw.min_hold_Hz)
        if not os.path.exists(model):
            row.update(converged=False, passed=False, error=p.stderr.strip().splitlines()[-1:] or "")
            rows.append(row)
            print(f"{i:3d} no model.json: rc {p.returncode}: {row['error']}", flush=True)
            continue
        obj = json.load(open(model))
        fit = obj["fit"]
        vals, std = fit["values"], obj["std"]
        ok = True
        for n, t in tv.items():
            e = (vals[n] - t) / t
            z = (vals[n] - t) / std[n] if std.get(n) else float("inf")
            row[n + "_rel"], row[n + "_z"] = e, z
            ok &= abs(e) <= 0.05 and abs(z) <= 3.0
        se13 = std.get("C13") or float("nan")
        row.update(estimator=fit.get("estimator", "shooting"), converged=bool(fit.get("converged")), start=fit.get("start"), passed=bool(ok and fit.get("converged")),
                   delta_theta_i_rad=obj["delta_theta_i_rad"], C13_se_over_C11=se13 / tv["C11"],
                   T_for_5pct_s=args.duration_s * (se13 / abs(tv["C13"]) / 0.025) ** 2)
        rows.append(row)
        print(f"{i:3d} {sw.f_so_Hz:5.2f} {sw.lever_arm_m * (1e6 if args.micro else 1e3):+6.2f} {row['c13_norm']:+7.3f} {sw.viscosity_Pa_s:5.2f} | "
              f"{row['C11_rel']:+8.2%} {row['C11_z']:+5.2f} | {row['C13_rel']:+8.2%} {row['C13_z']:+5.2f} | "
              f"{row['C33_rel']:+8.2%} {row['C33_z']:+5.2f} | {row['C13_se_over_C11']:7.1e} {row['T_for_5pct_s']:6.0f} | "
              f"{str(row['converged'])[0]:>4} {row['estimator'][:1]} "
              f"{(row['start'] or '')[:12]:12s} {str(row['passed'])[0]:>4} {wall:5.1f}", flush=True)
    n_pass = sum(r["passed"] for r in rows)
    print(json.dumps(dict(n=len(rows), passed=n_pass, converged=sum(bool(r.get("converged")) for r in rows),
                          machine=f"{os.cpu_count()} CPU cores (shared)", rows=rows), default=float))


if __name__ == "__main__":
    main()
