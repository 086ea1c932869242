"""Identification: cold and warm fit time of one 60 s, 30 Hz log; coverage over 20 seeds.

* cold: ``helixjax identify LOG -o model.json`` in a fresh process without the persistent
  compile cache (Python start, imports, reading the log, every compilation, the fit, the
  compensation angles, writing the model) — the wall time a user waits on a new machine;
  and the fit's own ``wall_time_s`` (fit_logs, compilation included) from model.json;
  then the same with the persistent compile cache filled (a repeated command);
* warm: fit_logs again on a second noise draw in this process (compiled programs reused);
* coverage: 20 noise seeds of 60 s logs, how often the 95 % interval (±1.96 std) of each
  excited parameter covers the truth (the issue asks ≥ 18 of 20).

Truth: the shm preset with C ×1.2 (c13 ×1.8), D ×0.9, A11 ×1.1, A22 = A33 ×0.95 (the
recovery test's); initial guess: the shm preset; excitation: ``design_excitation`` of the
preset, seed 1; tracking noise 50 µm / 1°.

    python benchmarks/identify_fit.py [--seeds 20] [--skip-cold]

The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


EXCITED = ("C11", "C13", "C33", "D11", "A11", "A22_A33")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20, help="noise seeds of the coverage study (0: skip)")
    ap.add_argument("--skip-cold", action="store_true", help="skip the fresh-process CLI timing")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from helixjax.logs import write_log
    from helixjax.presets import preset
    from helixjax.identify import FitConfig, design_excitation, fit_logs, simulate_log
    from helixjax.identify.parametrization import mobility_values, perturbed_mobility

    p, info = preset("shm")
    M = perturbed_mobility(p.mobility_ref, info.reference_viscosity_Pa_s, C_scale=1.2, c13_scale=1.8, D_scale=0.9,
                           A11_scale=1.1, Aperp_scale=0.95)
    truth = p._replace(mobility_ref=jnp.asarray(M))
    tv = mobility_values(M)
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=60.0, seed=1)
    out = {"machine": f"{os.cpu_count()} CPU cores, {jax.default_backend()}"}
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = os.path.join(tmp, "log")
        write_log(log_dir, simulate_log(truth, prog, duration_s=60.0, rate_Hz=30.0, seed=3))
        if not args.skip_cold:
            model = os.path.join(tmp, "model.json")
            exe = os.path.join(os.path.dirname(sys.executable), "helixjax")
            cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "helixjax"]
            def cli(env):
                t0 = time.perf_counter()
                subprocess.run(cmd + ["identify", log_dir, "-o", model, "--no-progress"], check=True,
                               stdout=subprocess.DEVNULL, env={**os.environ, **env})
                return time.perf_counter() - t0, json.load(open(model))["fit"]["wall_time_s"]

            out["cold_cli_wall_s"], out["cold_fit_logs_wall_s"] = cli({"HELIXJAX_COMPILE_CACHE": "0"})
            print(f"cold: helixjax identify (fresh process, no compile cache) {out['cold_cli_wall_s']:.1f} s wall; "
                  f"fit_logs incl. compilation {out['cold_fit_logs_wall_s']:.1f} s", flush=True)
            cache = {"HELIXJAX_CACHE_DIR": os.path.join(tmp, "xla"), "HELIXJAX_COMPILE_CACHE": "1"}
            cli(cache)  # fills the persistent cache
            out["cached_cli_wall_s"], out["cached_fit_logs_wall_s"] = cli(cache)
            print(f"with the persistent compile cache filled: {out['cached_cli_wall_s']:.1f} s wall; "
                  f"fit_logs {out['cached_fit_logs_wall_s']:.1f} s", flush=True)
        cfg = FitConfig(progress=False)
        fit_logs([log_dir], cfg)  # compile in this process
        lg = simulate_log(truth, prog, duration_s=60.0, rate_Hz=30.0, seed=4)
        t0 = time.perf_counter()
        res = fit_logs([lg], cfg)
        out["warm_fit_wall_s"] = time.perf_counter() - t0
        out["warm_iterations"] = res.quality["iterations"]
        print(f"warm: fit_logs {out['warm_fit_wall_s']:.1f} s ({res.quality['iterations']} LM iterations)", flush=True)
    if args.seeds > 0:
        from tqdm.auto import tqdm

        hits = {n: 0 for n in EXCITED}
        worst = {n: 0.0 for n in EXCITED}
        cfg = FitConfig(progress=False, compensation=False)
        t0 = time.perf_counter()
        for seed in tqdm(range(args.seeds), desc="coverage (60 s logs)"):
            res = fit_logs([simulate_log(truth, prog, duration_s=60.0, rate_Hz=30.0, seed=200 + seed)], cfg)
            for n in EXCITED:
                z = (res.values[n] - tv[n]) / res.std[n]
                hits[n] += int(abs(z) <= 1.96)
                worst[n] = max(worst[n], abs(res.values[n] - tv[n]) / abs(tv[n]))
        out["coverage_seeds"] = args.seeds
        out["coverage_hits"] = hits
        out["coverage_max_rel_error"] = worst
        out["coverage_wall_s"] = time.perf_counter() - t0
        print("95 % interval coverage over", args.seeds, "seeds:", hits, flush=True)
        print("largest relative error:", {k: f"{v:.2e}" for k, v in worst.items()}, flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
