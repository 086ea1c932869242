"""``helixjax tune`` subcommand (registered through the helixjax.commands entry point)."""

from __future__ import annotations

import argparse
import json

__all__ = ["register"]

DESCRIPTION = """\
Tune the path-following gains kd1, kt1, kd2, kt2 (and λ of eq. 31 with --synthesis paper)
by gradient descent (Adam) through the batched closed-loop rollout of the magnetic plant,
over random scenarios (start offsets 1-5 mm, heading errors 0-30°, viscosity ±10 %, a
small constant disturbance force, camera noise).  Decision variables per axis: the natural
wavenumber ωn = √kd and the damping ratio ζ = kt/(2√kd) of Proposition 4.1's error
dynamics, ζ kept in [0.7, 2]; the vertical pair is also kept within the climb bound (the
axis, held at δθi to carry the weight, must not be driven past the vertical when the
swimmer starts below the path).  The gradient uses the smooth surrogate of the
controller; the evaluation the true one.  Then: random search in the same feasible set
with the same number of rollouts, a validation of both results against the initial gains
(training scenarios and worst-case starts, 20 s, true controller; a result worse than the
start is not kept), and a held-out comparison (other seeds, 20 s, true controller) of
default vs tuned vs random-search gains, recorded in gains.json's `heldout` object.  Use
the result with `helixjax follow --gains gains.json`.

The training rollouts are the first --horizon-s (default 10 s) from 10 mm into the path:
the convergence and the start of the steady phase.  See docs/tuning.md.
"""


def register(sub) -> None:
    from ..scenarios import PAPER_PATHS
    from ..tune import DEFAULTS as D

    p = sub.add_parser("tune", help="tune the control gains by differentiating the closed loop (paper §5.7)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--preset", default=None, help="swimmer preset of the plant and the controller's model (default shm)")
    src.add_argument("--model", default=None,
                     help="model.json (from `helixjax identify`) for the synthesis and compensation angles; plant: shm")
    p.add_argument("--path", choices=PAPER_PATHS, default=D.path, help=f"reference path (default {D.path})")
    p.add_argument("--on-path", default=D.on_path, metavar="tracked|centre-of-mobility|OFFSET_M",
                   help="the body point whose distance from the path the objective measures (default tracked: "
                        "the point the cameras report, O_G for the presets); see `helixjax follow --help`")
    p.add_argument("-o", "--out", default="gains.json", help="output gains.json (default ./gains.json)")
    p.add_argument("--steps", type=int, default=D.steps, help=f"Adam steps (default {D.steps})")
    p.add_argument("--batch", type=int, default=D.batch, help=f"training scenarios per step (default {D.batch})")
    p.add_argument("--seed", type=int, default=D.seed, help="random seed (scenarios, noise, random search)")
    p.add_argument("--horizon-s", type=float, default=D.horizon_s,  # × σ_T for another swimmer (scaled_settings)
                   help=f"simulated seconds per training rollout (default {D.horizon_s} s for the paper's swimmer; "
                        "another swimmer's default is scaled by its body-length travel time, helixjax.scale)")
    p.add_argument("--validate-horizon-s", type=float, default=D.validate_horizon_s,
                   help=f"seconds of the true-controller evaluations: random search, validation, held-out "
                        f"(default {D.validate_horizon_s} s, scaled likewise)")
    p.add_argument("--climb-margin-rad", type=float, default=D.climb_margin_rad,
                   help=f"margin to the vertical of the climb bound (default {D.climb_margin_rad})")
    p.add_argument("--no-climb-bound", action="store_true", help="do not bound the vertical gains by the climb angle")
    p.add_argument("--synthesis", choices=("model", "paper"), default=D.synthesis,
                   help="field synthesis of the loop being tuned (default model, as `follow`)")
    p.add_argument("--lr", type=float, default=D.lr, help=f"Adam learning rate in θ units: log ωn, logit ζ (default {D.lr})")
    p.add_argument("--tune-angles", action="store_true", help="also tune the compensation angles δθd, δθi")
    p.add_argument("--grad-mode", choices=("reverse", "forward"), default=D.grad_mode,
                   help="forward mode, all gain tangents in one program (default; compiles faster here) or "
                        "reverse mode with per-frame checkpointing")
    p.add_argument("--no-checkpoint", action="store_true", help="reverse mode: do not rematerialise frames (more memory)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_main)


def _main(args) -> int:
    import jax

    from helixjax.checks import output_path

    jax.config.update("jax_enable_x64", True)  # the loop and the tuner are float64 programs

    from ..tune import DEFAULTS, run_tune

    output_path(args.out, "-o/--out", default_name="gains.json")

    s = DEFAULTS._replace(preset=args.preset or "shm", model_file=args.model, path=args.path, steps=args.steps,
                          batch=args.batch, seed=args.seed, horizon_s=args.horizon_s, synthesis=args.synthesis,
                          lr=args.lr, tune_angles=args.tune_angles, grad_mode=args.grad_mode,
                          checkpoint=not args.no_checkpoint, validate_horizon_s=args.validate_horizon_s,
                          climb_margin_rad=args.climb_margin_rad, climb_bound=not args.no_climb_bound, on_path=args.on_path)
    rec = run_tune(s, out=args.out, progress=not args.quiet)
    g = rec["gains"]
    h = rec["heldout"]
    dz = rec["damping"]["tuned"]
    print(json.dumps({"gains": {k: getattr(g, k) for k in ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m")},
                      "zeta": [dz["zeta1"], dz["zeta2"]], "wn_per_m": [dz["wn1_per_m"], dz["wn2_per_m"]],
                      "heldout_rms_mm": {k: h[f"{k}_rms_m"] * 1e3 for k in ("default", "tuned", "random_search")},
                      "heldout_late_rms_mm": {k: h[f"{k}_late_rms_m"] * 1e3 for k in ("default", "tuned", "random_search")},
                      "rollouts": h["rollouts"], "wall_s": rec["wall_s"]["total"]}, indent=2))
    print(f"wrote {args.out}")
    return 0
