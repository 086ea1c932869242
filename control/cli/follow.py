"""``helixjax follow`` subcommand (registered through the helixjax.commands entry point)."""

from __future__ import annotations

import argparse
import json
import sys

from ..follow import __doc__ as FOLLOW_DOC
from ..scenarios import LOOP_DTYPES, PAPER_PATHS

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("follow", help="closed-loop 3D path following (paper §5): CSV, summary.json, figures",
                       description=FOLLOW_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--path", choices=PAPER_PATHS, default="line", help="reference path (default line)")
    p.add_argument("--preset", default="shm", help="swimmer preset of the simulated plant (default shm)")
    p.add_argument("--plant", choices=("magnetic", "kinematic"), default="magnetic",
                   help="magnetic: the Stokes rigid body driven by the coil field (default); kinematic: eq. 9 driven by (v, Ω_y, Ω_z)")
    p.add_argument("--open-loop", action="store_true", help="the open-loop baseline of §5.5 (program from the reference path, no feedback)")
    p.add_argument("--synthesis", choices=("model", "paper"), default="model",
                   help="field synthesis: model-based (uses the swimmer model; default) or the paper's eqs. 30-31")
    p.add_argument("--model", default=None, help="model.json (from `helixjax identify`) for the synthesis and compensation angles")
    p.add_argument("--gains", default=None, help="gains.json (from `helixjax tune`)")
    p.add_argument("--batch", type=int, default=4, help="swimmers simulated at once (random start offsets and noise)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--freq-Hz", type=float, default=None, help="field frequency (default: the preset's, 2.3 Hz for shm)")
    p.add_argument("--duration-s", type=float, default=None, help="simulated time (default: to the end of the path)")
    p.add_argument("--on-path", default="tracked", metavar="tracked|centre-of-mobility|OFFSET_M",
                   help="the body point that must lie on the path, whose errors are reported and drawn: 'tracked' "
                        "(default: the point the cameras and the log report, O_G for the presets), "
                        "'centre-of-mobility' (the controller's internal steering point), or an offset in metres "
                        "along the axis x_B from O_G (e.g. 0.004 for a point 4 mm ahead, towards the head)")
    p.add_argument("--start-offset-m", type=float, default=None,
                   help="random starts: each swimmer's chosen point starts U(0, this) m off the path in a random "
                        "direction (default: every swimmer 5 mm off)")
    p.add_argument("--start-heading-rad", type=float, default=None,
                   help="random starts: heading error U(0, this) rad to a random side (default 30° for every swimmer)")
    p.add_argument("--sensing", choices=("gaussian", "camera"), default="gaussian",
                   help="what the controller sees: 'gaussian' (50 µm / 1° noise, one frame latency; default) or "
                        "'camera' (the swimmer projected into the calibrated views of --cameras, pixel noise, "
                        "lost frames when the axis faces a camera, triangulated back)")
    p.add_argument("--cameras", default=None, help="cameras.json (from `helixjax calibrate`) for --sensing camera")
    p.add_argument("--camera-rate-Hz", type=float, default=None,
                   help="camera frames (= controller updates) per second (default: the preset's, 25 Hz)")
    p.add_argument("--predict-latency", type=float, default=None, metavar="FRACTION",
                   help="steer on a predicted pose: the measurement (one camera latency old) carried forward by "
                        "the last command over this fraction of the latency; 0 = the paper's loop (default: 0.5 "
                        "for a swimmer whose camera is > 2× slower than the paper's in its own time, e.g. abf — "
                        "whose default gain length is then 0.8× the scaled paper's, 4 µm; else 0)")
    p.add_argument("--dtype", choices=LOOP_DTYPES, default="auto",
                   help="float type of the closed loop: auto (default) runs the model synthesis in float32, "
                        "which stays within 1 µm of the float64 reference and is ~1.4× faster, and the paper "
                        "synthesis, Brownian (micro) swimmers and camera sensing in float64; the errors and the "
                        "summary are float64 either way")
    p.add_argument("--physics-steps", type=int, default=None, metavar="N",
                   help="RK4 steps of the plant per camera frame (default: the coarsest meeting the accuracy "
                        "criterion — final positions after 20 s within 1 µm of 20 × 2 ms —, 5 for shm at 25 Hz; "
                        "recorded in summary.json)")
    p.add_argument("--out", default="out/follow", help="output folder")
    p.set_defaults(func=_main)


def _main(args) -> int:
    import jax

    from helixjax.checks import output_path

    jax.config.update("jax_enable_x64", True)  # the loop and the tuner are float64 programs

    from ..follow import run_follow

    output_path(args.out, "--out", folder=True)

    s, _ = run_follow(args.path, args.preset, args.plant, args.open_loop, args.batch, args.seed, args.out,
                      args.synthesis, args.model, args.gains, args.duration_s, args.freq_Hz, on_path=args.on_path,
                      start_offset_m=args.start_offset_m, start_heading_rad=args.start_heading_rad,
                      sensing=args.sensing, cameras=args.cameras, camera_rate_Hz=args.camera_rate_Hz,
                      predict_latency=args.predict_latency, dtype=args.dtype, physics_steps=args.physics_steps)
    keys = [k for k in s if k.startswith("rms_") or k.startswith("measured_rms_d")] + [
        "swimmers_in_steady_part", "converged_fraction", "nan_swimmers", "wall_s"] + [
        k for k in ("brownian_floor_m", "rms_distance_over_brownian_floor") if k in s]
    print(json.dumps({k: s[k] for k in keys}, indent=2))
    if s.get("steady_frames", 1) == 0:
        print("warning: no swimmer reached the steady part of the path (arc length ≥ half the path) within the "
              "run: the RMS measures are NaN; the loop did not converge (try --synthesis model, a longer "
              "--duration-s, or check the model)", file=sys.stderr)
    print(f"wrote {args.out}/trajectory.csv, reference.csv, summary.json, paths.png "
          f"(errors of the {s['on_path']['description']})")
    return 0
