"""``helixjax demo`` subcommand (entry point ``demo = "helixjax.experiments.cli:register"``)."""

from __future__ import annotations

import argparse

from .demo import __doc__ as DEMO_DOC

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("demo", help="the whole pipeline on a bundled swimmer (shm default, --preset abf): excite → identify → tune → follow → report.md",
                       description=DEMO_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/demo", help="output folder (report.md, model.json, gains.json, logs, figures)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the whole pipeline")
    p.add_argument("--duration-s", type=float, default=60.0, help="length of the excitation log (s)")
    p.add_argument("--preset", choices=("shm", "abf"), default="shm",
                   help="the swimmer: shm (the paper's mm-scale swimmer, default) or abf (the 25 µm micro swimmer, "
                        "Brownian motion on; paths and settings scaled to it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_main)


def _main(args) -> int:
    from helixjax.checks import output_path

    output_path(args.out, "--out", folder=True)
    from .demo import run_demo

    run_demo(args.out, seed=args.seed, duration_s=args.duration_s, progress=not args.no_progress, preset=args.preset)
    return 0
