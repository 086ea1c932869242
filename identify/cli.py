"""``helixjax identify`` and ``helixjax excite`` (registered through the helixjax.commands entry point).

Bad input (a log breaking format v1, a missing file, a swimmer past step-out) raises
ValueError, which the core CLI prints as one line and turns into exit status 2; no model
is written then.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register", "run_identify", "run_excite"]

IDENTIFY_EPILOG = """\
example:
  helixjax excite --preset shm -o out/run1 --seed 1
  helixjax identify out/run1 -o out/model.json
  helixjax identify run1 run2 --init out/model.json --full-C -o model2.json

Fits C (c11, c13 = c31, c22, c33; --full-C for a full symmetric C), D (via D11) and A
(A11, A22 = A33) by multiple shooting over windows, Adam warm-up then Levenberg–Marquardt,
with a robust loss; writes model.json (model format v1) with standard errors, the fitted
names, fit quality, and δθi, δθd at the logs' median field frequency.
"""

EXCITE_EPILOG = """\
example:
  helixjax excite --preset shm -o out/run1 --duration-s 60 --rate-Hz 30 --seed 1
writes out/run1/{meta.json,frames.csv,field.csv} (log format v1) and out/run1/program.csv
(t_s,freq_Hz,amplitude_T,axis_x,axis_y,axis_z: linear between rows) that the rig can play.
"""


def register(subparsers) -> None:
    p = subparsers.add_parser("identify", help="fit the swimmer model (mobility, compensation angles) to logs",
                              description="Identify the swimmer model from one or more log v1 folders.",
                              epilog=IDENTIFY_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", metavar="LOG", help="log v1 folders (meta.json, frames.csv, field.csv)")
    p.add_argument("-o", "--output", required=True, help="model.json to write (model format v1)")
    p.add_argument("--init", default=None, help="initial model.json (default: the shm preset)")
    p.add_argument("--full-C", action="store_true", help="fit a full symmetric C (adds c12, c23)")
    p.add_argument("--free", action="append", default=[], choices=("viscosity", "moment", "weight"),
                   help="free a known quantity of meta.json (repeatable)")
    p.add_argument("--window-s", type=float, default=1.0, help="multiple-shooting window (s), default 1")
    p.add_argument("--loss", choices=("huber", "cauchy", "l2"), default="huber")
    p.add_argument("--robust-k", type=float, default=3.0, help="robust-loss threshold in σ units")
    p.add_argument("--max-iter", type=int, default=25, help="Levenberg–Marquardt iterations (first pass)")
    p.add_argument("--adam-steps", type=int, default=5, help="optax Adam warm-up steps before Levenberg–Marquardt (default 5)")
    p.add_argument("--sigma-pos-m", type=float, default=None, help="tracking noise σ_p (m), default meta or 50e-6")
    p.add_argument("--sigma-angle-rad", type=float, default=None, help="tracking noise σ_θ (rad), default meta or 1°")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_identify)

    e = subparsers.add_parser("excite", help="design an identification experiment and simulate its log",
                              description="Design a field program exciting every parameter, simulate it with the "
                              "core plant and write a log v1 plus program.csv.",
                              epilog=EXCITE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = e.add_mutually_exclusive_group()
    src.add_argument("--preset", default=None, help="swimmer preset (shm, abf); default shm")
    src.add_argument("--model", default=None, help="model.json to simulate (its mobility and moment)")
    e.add_argument("-o", "--output", required=True, help="log folder to write")
    e.add_argument("--duration-s", type=float, default=60.0)
    e.add_argument("--rate-Hz", type=float, default=30.0, help="camera rate")
    e.add_argument("--field-rate-Hz", type=float, default=200.0, help="field.csv sample rate")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--lost-fraction", type=float, default=0.0)
    e.add_argument("--outlier-fraction", type=float, default=0.0)
    e.add_argument("--noise-pos-m", type=float, default=50e-6)
    e.add_argument("--noise-angle-rad", type=float, default=0.01745)
    e.add_argument("--B0-T", type=float, default=None, help="field amplitude (default: the preset's)")
    e.add_argument("--viscosity-Pa-s", type=float, default=None, help="fluid viscosity (default: preset/model reference)")
    e.add_argument("--net-weight-N", type=float, default=None, help="net weight (default: the preset's)")
    e.add_argument("--truth-json", default=None, help="also write the true parameters to this JSON file")
    e.add_argument("--no-coil-check", action="store_true", help="skip the coil current/voltage check")
    e.add_argument("--overwrite", action="store_true")
    e.set_defaults(func=run_excite)


def _x64():
    import jax

    jax.config.update("jax_enable_x64", True)


def run_identify(args) -> int:
    _x64()
    from helixjax.model_file import write_model

    from .api import FitConfig, fit_logs

    for lg in args.logs:
        if not Path(lg).exists():
            raise ValueError(f"log folder {lg} does not exist")
    out = Path(args.output)
    cfg = FitConfig(window_s=args.window_s, loss=args.loss, robust_k=args.robust_k, max_iter=args.max_iter,
                    n_adam=args.adam_steps, full_C=args.full_C, free=tuple(dict.fromkeys(args.free)),
                    sigma_pos_m=args.sigma_pos_m, sigma_angle_rad=args.sigma_angle_rad, init=args.init,
                    progress=not args.no_progress)
    res = fit_logs(list(args.logs), cfg)
    write_model(out, res.model)
    q = res.quality
    print(f"wrote {out}: {q['n_windows']} windows, {q['n_frames_used']} frames, {q['outliers_flagged']} outliers "
          f"flagged, rms {q['rms_position_m'] * 1e6:.1f} µm / {q['rms_angle_rad'] * 180 / 3.141592653589793:.2f}°, "
          f"{q['iterations']} iterations, {q['wall_time_s']:.1f} s")
    for n in res.names:
        s = res.std[n]
        print(f"  {n:18s} {res.values[n]: .6g}" + (f" ± {s:.3g}" if s is not None else "  (not identified)"))
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def run_excite(args) -> int:
    _x64()
    import numpy as np

    from helixjax.logs import write_log
    from helixjax.presets import preset
    from helixjax.swimmer import make_swimmer

    from .excite import design_excitation, simulate_log, truth_dict, write_program

    name = args.preset or "shm"
    p, info = preset(name)
    B0 = args.B0_T or info.B0_T
    if args.model:
        from helixjax.model_file import read_model

        m = read_model(args.model)
        p = make_swimmer(m.mobility, (0.0, m.magnetic_moment_A_m2, 0.0), reference_viscosity_Pa_s=m.reference_viscosity_Pa_s,
                         viscosity_Pa_s=m.reference_viscosity_Pa_s, net_weight_N=float(p.net_weight_N))
    if args.viscosity_Pa_s:
        p = p._replace(viscosity_Pa_s=np.asarray(float(args.viscosity_Pa_s)))
    if args.net_weight_N is not None:
        p = p._replace(net_weight_N=np.asarray(float(args.net_weight_N)))
    coils = None if args.no_coil_check else "default"
    prog = design_excitation(p, B0_T=B0, duration_s=args.duration_s, seed=args.seed, coils=coils)
    lg = simulate_log(p, prog, duration_s=args.duration_s, rate_Hz=args.rate_Hz, field_rate_Hz=args.field_rate_Hz,
                      seed=args.seed, noise_pos_m=args.noise_pos_m, noise_angle_rad=args.noise_angle_rad,
                      lost_fraction=args.lost_fraction, outlier_fraction=args.outlier_fraction,
                      meta_extra={"program_file": "program.csv", "B0_T": float(B0), "source": args.model or name})
    out = Path(args.output)
    write_log(out, lg, overwrite=args.overwrite)
    write_program(out / "program.csv", prog)
    if args.truth_json:
        Path(args.truth_json).write_text(json.dumps(truth_dict(p), indent=2) + "\n")
    print(f"wrote {out} ({lg.n_frames} frames, {lg.n_valid} valid) and {out / 'program.csv'} "
          f"({len(np.asarray(prog.t_s))} knots)")
    return 0
