"""Identification under thermal noise: the Kalman-filter likelihood against multiple shooting.

Logs of the micro preset ``abf`` (30 µm ABF in water) from ``excite``'s scale-aware defaults
(``design_excitation`` + ``simulate_log(brownian=True)``: field sampled ≥ 40 per turn, 0.5 µm /
1° tracking noise, 5 % lost frames), three parts:

1. **cost** — on one log: the filter (NLL + gains) and the frozen-gain prediction-error normal
   equations (one Kalman-fit iteration) against the multiple-shooting loss and its normal
   equations (one LM iteration), compiled, median of 3 calls, ratios in one process
   (``--reverse-gradient``: also the full NLL's reverse-mode gradient);
2. **default start** — ``fit_logs`` (shooting, data-driven start, no ``--init``) then
   ``fit_kalman`` from it: C11, C13, C33 relative error and z = error / standard error;
3. **coverage** — for each diffusion level (the plant's temperature × ``--t-factors``, a proxy
   for a smaller swimmer: the diffusion ∝ k_B T M) and window length: ``--seeds`` logs fitted
   from the truth by both estimators in one vmapped batch each (``fit_windows_batch``,
   ``fit_kalman_batch`` from the shooting estimates); counts of |z| ≤ 1.96 for C11, C13, C33 (delta method on Σ_θ).

    python benchmarks/identify_kalman.py [--duration-s 10] [--seeds 20] [--t-factors 1,30]
        [--windows 1,3] [--skip-default]

The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

HEAD = ("C11", "C13", "C33")


def _timed(f, *a, n=3):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(f(*a))
    first = time.perf_counter() - t0
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t0)
    return first, float(np.median(ts))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--t-factors", default="1,30")
    ap.add_argument("--windows", default="1,3")
    ap.add_argument("--preset", default="abf")
    ap.add_argument("--skip-default", action="store_true")
    ap.add_argument("--skip-cost", action="store_true")
    ap.add_argument("--reverse-gradient", action="store_true", help="also time the full NLL's reverse-mode gradient")
    ap.add_argument("--skip-kalman", action="store_true", help="coverage of the shooting fit only")
    ap.add_argument("--dump", metavar="JSON", help="write the coverage rows' per-log values, z and stop reasons here")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from helixjax.compile_options import jit_fast_compile
    from helixjax.identify import FitConfig, design_excitation, fit_logs, fit_windows_batch, simulate_log
    from helixjax.identify import api, fit as F
    from helixjax.identify.excite import excitation_defaults
    from helixjax.identify.kalman import kalman_filter_terms, kalman_nll, pem_normal_equations
    from helixjax.identify.kalman_fit import fit_kalman, fit_kalman_batch
    from helixjax.identify.parametrization import mobility_values
    from helixjax.identify.uncertainty import delta_method, theta_covariance
    from helixjax.model_file import model_from_mobility
    from helixjax.presets import preset

    p, info = preset(args.preset)
    dflt = excitation_defaults(p, info.B0_T)
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=args.duration_s, seed=1)
    truth = mobility_values(np.asarray(p.mobility_ref))
    init = model_from_mobility(np.asarray(p.mobility_ref), reference_viscosity_Pa_s=info.reference_viscosity_Pa_s,
                               magnetic_moment_A_m2=info.magnetic_moment_A_m2,
                               operating_frequency_Hz=info.operating_frequency_Hz)

    def log(seed, tf=1.0):
        pT = p._replace(temperature_K=p.temperature_K * tf)
        return simulate_log(pT, prog, duration_s=args.duration_s, rate_Hz=30.0, seed=seed,
                            noise_pos_m=dflt["noise_pos_m"], noise_angle_rad=math.radians(1.0), lost_fraction=0.05,
                            brownian=True)

    out = dict(preset=args.preset, duration_s=args.duration_s, load=os.getloadavg()[0],
               noise_pos_m=dflt["noise_pos_m"], field_rate_Hz=dflt["field_rate_Hz"])
    lg0 = log(100)

    # 1. cost on one log (truth start, 1 s windows)
    if not args.skip_cost:
        cfg = FitConfig(init=init, progress=False)
        _, par, base, data, spec, th, Z, knowns = api.prepare([lg0], cfg)
        T = jnp.full(spec.n_windows, float(p.temperature_K))
        fw = data.mask
        c_shoot = _timed(lambda t: F.cost_jit(par, spec, 3.0, "huber", t, Z, data, base, fw), th)
        c_normal = _timed(lambda t: F.normal_jit(par, spec, t, Z, data, base, fw, 3.0, "huber").Hgg, th)
        filt = jit_fast_compile(lambda t: kalman_filter_terms(par, spec, t, data, base, T))
        c_filt = _timed(filt, th)
        gains = filt(th)[1]
        pem = jit_fast_compile(lambda t, g: pem_normal_equations(par, spec, t, data, base, g))
        c_pem = _timed(pem, th, gains)
        out["cost"] = dict(n_windows=spec.n_windows, substeps=spec.substeps, n_theta=par.n,
                           shooting_loss_s=c_shoot[1], shooting_normal_equations_s=c_normal[1],
                           kalman_filter_s=c_filt[1], kalman_pem_normal_equations_s=c_pem[1],
                           compile_s=dict(shooting_loss=c_shoot[0], shooting_normal=c_normal[0],
                                          kalman_filter=c_filt[0], kalman_pem_normal=c_pem[0]),
                           ratio_kalman_filter_to_shooting_loss=c_filt[1] / c_shoot[1],
                           ratio_kalman_iteration_to_shooting_iteration=(c_filt[1] + c_pem[1]) / c_normal[1])
        if args.reverse_gradient:  # the full NLL's reverse-mode gradient (compile ~4 min on 2 cores)
            kgrad = jit_fast_compile(jax.grad(lambda t: kalman_nll(par, spec, t, data, base, T)))
            c_kgrad = _timed(kgrad, th)
            out["cost"].update(kalman_nll_reverse_grad_s=c_kgrad[1], compile_reverse_grad_s=c_kgrad[0])
        print("cost", json.dumps(out["cost"]), flush=True)

    # 2. default start, shooting then Kalman
    if not args.skip_default:
        t0 = time.perf_counter()
        res_s = fit_logs([lg0], FitConfig(progress=False))
        t1 = time.perf_counter()
        res_k = fit_kalman([lg0], FitConfig(progress=False), start=res_s)
        t2 = time.perf_counter()
        d = {}
        for nm, res in (("shooting", res_s), ("kalman", res_k)):
            d[nm] = {n: dict(value=res.values[n], std=res.std[n], rel=(res.values[n] - truth[n]) / truth[n],
                             z=(res.values[n] - truth[n]) / res.std[n] if res.std[n] else None) for n in HEAD}
            d[nm]["converged"] = bool(res.quality.get("converged"))
        d["wall_s"] = dict(shooting=t1 - t0, kalman=t2 - t1)
        out["default_start"] = d
        print("default", json.dumps(d, default=float), flush=True)

    # 3. coverage
    cov_out = []
    for tf in (float(x) for x in args.t_factors.split(",") if args.seeds > 0):
        logs = [log(1000 + s, tf) for s in range(args.seeds)]
        for win in (float(x) for x in args.windows.split(",")):
            cfg = FitConfig(init=init, progress=False, window_s=win)
            probs = [api.prepare([lg], cfg) for lg in logs]
            _, par, base, _, spec, th0, Z0, knowns = probs[0]
            if any(pr[4] != spec for pr in probs):
                raise SystemExit("coverage: the logs' window layouts differ (lost frames emptied a window)")
            datas = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[pr[3] for pr in probs])
            row = dict(t_factor=tf, window_s=win, n=args.seeds)
            t0 = time.perf_counter()
            th_s, std_s, ident, Ss, poses = fit_windows_batch(datas, par, base, spec, jnp.asarray(th0), Z0, cfg,
                                                             return_poses=True)
            t1 = time.perf_counter()
            T = jnp.full(spec.n_windows, float(p.temperature_K) * tf)
            if args.skip_kalman:
                th_k = cov_k = cov_kg = None
                reasons, bases_k = [], base
            else:
                th_k, cov_k, _, reasons, bases_k, cov_kg = fit_kalman_batch(datas, par, spec, base, T, theta0=th_s,
                                                                            poses=poses, gain_aware=True)
            t2 = time.perf_counter()
            base_k = lambda b: jax.tree_util.tree_map(lambda x: x[b], bases_k)  # noqa: E731
            for nm, th_b, covf, base_b in (("shooting", th_s, lambda b: theta_covariance(
                    Ss[b], std_s[b][0] ** 2 / theta_covariance(Ss[b], 1.0)[0][0, 0])[0], lambda b: base),
                                           ("kalman", th_k, lambda b: cov_k[b], base_k),
                                           ("kalman_gain_aware_se", th_k, lambda b: cov_kg[b], base_k)):
                if th_b is None:
                    continue
                zs = {n: [] for n in HEAD}
                rels = {n: [] for n in HEAD}
                for b in range(args.seeds):
                    names, v, G = api._physical_and_jacobian(par, th_b[b], base_b(b), knowns)
                    C = covf(b)
                    Cv = delta_method(G, C, np.isfinite(np.diag(C)))
                    for n in HEAD:
                        i = names.index(n)
                        s = math.sqrt(Cv[i, i]) if np.isfinite(Cv[i, i]) and Cv[i, i] > 0 else float("nan")
                        zs[n].append((v[i] - truth[n]) / s)
                        rels[n].append((v[i] - truth[n]) / truth[n])
                row.setdefault("per_log", {})[nm] = dict(z=zs, rel=rels)
                row[nm] = {n: dict(covered=int(np.sum(np.abs(np.asarray(zs[n])) <= 1.96)),
                                   z_rms=float(np.sqrt(np.nanmean(np.square(zs[n])))),
                                   rel_rms=float(np.sqrt(np.mean(np.square(rels[n]))))) for n in HEAD}
            row["wall_s"] = dict(shooting=t1 - t0, kalman=t2 - t1)
            row["kalman_stops"] = {r: reasons.count(r) for r in set(reasons)}
            row["per_log"]["kalman_stops"] = list(reasons)
            cov_out.append(row)
            print("coverage", json.dumps({k: v for k, v in row.items() if k != "per_log"}), flush=True)
            if args.dump:
                with open(args.dump, "w") as fh:
                    json.dump(cov_out, fh, default=float, indent=1)
    out["coverage"] = cov_out
    out["load_end"] = os.getloadavg()[0]
    print(json.dumps({**out, "coverage": [{k: v for k, v in r.items() if k != "per_log"} for r in cov_out]},
                     default=float))


if __name__ == "__main__":
    main()
