"""Controller step latency and closed-loop throughput (issue: controller benchmark).

* latency: one jitted controller step (measurement → projection → errors → chained form →
  law → synthesis → coil check) for one swimmer, median of many calls, for the paper's and
  the model-based synthesis;
* throughput: simulated swimmer-seconds per wall second of the closed loop at batch 1024
  (shm, straight line, 25 Hz camera, dt = 2 ms), compile excluded.

    python benchmarks/controller.py [--batch 1024] [--seconds 4]

The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds of the throughput run")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)

    from helixjax import presets
    from helixjax.control import follow as F
    from helixjax.control.closed_loop import FollowConfig, follow_rollout, init_follow_state, make_follow_controller
    from helixjax.rollout import RolloutConfig

    params, info = presets.preset("shm")
    path = F.make_path("line")
    fp = F.default_follow_params(params, info)
    rng = np.random.default_rng(0)
    out = {}
    for syn in ("paper", "model"):
        cfg = FollowConfig(syn)
        ctrl, _ = make_follow_controller(path, cfg, 0.04)
        st = F.initial_states(path, 1, rng, delta_theta_i_rad=float(fp.law.delta_theta_i_rad))
        st1 = jax.tree_util.tree_map(lambda a: a[:, 0], st)
        fs = init_follow_state(st1, 0.01, cfg)
        step = jax.jit(ctrl)
        key = jax.random.PRNGKey(0)
        r = step((fs, fp), st1, 0.0, key)
        jax.block_until_ready(r)
        times = []
        for i in range(300):
            t0 = time.perf_counter()
            r = step((fs, fp), st1, 0.04 * i, key)
            jax.block_until_ready(r)
            times.append(time.perf_counter() - t0)
        out[f"controller_step_us_{syn}"] = float(np.median(times) * 1e6)
        print(f"controller step ({syn} synthesis), one swimmer, jitted: median {out[f'controller_step_us_{syn}']:.1f} µs")

    n = args.batch
    st = F.initial_states(path, n, rng, delta_theta_i_rad=float(fp.law.delta_theta_i_rad),
                          reference_offset_m=float(fp.reference_offset_m))
    frames = int(round(args.seconds * 25))
    for syn in ("paper", "model"):
        rcfg = RolloutConfig(dt_s=0.002, substeps=20, n_frames=frames)
        run = jax.jit(lambda s, k: follow_rollout(params, s, fp, path, rcfg, FollowConfig(syn), key=k))
        t0 = time.perf_counter()
        jax.block_until_ready(run(st, jax.random.PRNGKey(1)))
        comp = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(run(st, jax.random.PRNGKey(2)))
        el = time.perf_counter() - t0
        out[f"closed_loop_swimmer_seconds_per_s_{syn}_b{n}"] = n * args.seconds / el
        out[f"closed_loop_compile_s_{syn}"] = comp - el
        print(f"closed loop ({syn}) batch {n}: {el:.2f} s for {args.seconds} s → {n*args.seconds/el:.3g} swimmer-s/s "
              f"(compile ≈ {comp - el:.1f} s)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
