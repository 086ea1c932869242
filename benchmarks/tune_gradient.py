"""Cost of one tuning gradient vs one forward evaluation of the same batch.

The objective of ``helixjax tune`` (control/tune/: smooth surrogate, batch of scenarios,
shm preset, straight line, the tuner's physics step) evaluated (a) forward only, (b) value +
gradient in reverse mode with the substeps of each frame rematerialised and the
controller's residuals kept (``--grad-mode reverse``, RolloutConfig(checkpoint="physics")),
(c) reverse mode without checkpointing, (d) forward mode with all P tangents in one program
(``jacfwd``, the tuner's default), (e) forward mode as P calls of one compiled single-tangent jvp (``jvp``).  For each: compile time, run time (best of ``--repeats``) and the peak
memory XLA plans for the compiled program (``compiled.memory_analysis()``: temporaries +
arguments + outputs; CPU has no device memory stats).  The last line printed is one JSON
object.

    python benchmarks/tune_gradient.py [--batch 4] [--horizon-s 10] [--dt-scale 2.5]
                                       [--modes fwd,rev_ckpt,rev,jacfwd,jvp]
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--horizon-s", type=float, default=None, help="default: the tuner's (10 s)")
    ap.add_argument("--dt-scale", type=float, default=None, help="physics step / preset step (default: the tuner's, 2.5)")
    ap.add_argument("--synthesis", default="model")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", default="fwd,rev_ckpt,rev,jacfwd,jvp")
    a = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    from helixjax.compile_options import fast_compile_options
    from helixjax.control import tune as T

    base = T.DEFAULTS._replace(batch=a.batch, synthesis=a.synthesis,
                               **({} if a.horizon_s is None else dict(horizon_s=a.horizon_s,
                                                                     validate_horizon_s=max(a.horizon_s, T.DEFAULTS.validate_horizon_s))),
                               **({} if a.dt_scale is None else dict(dt_scale=a.dt_scale)))
    out = dict(batch=a.batch, horizon_s=base.horizon_s, synthesis=a.synthesis, backend=jax.default_backend(),
               compiler_options=fast_compile_options(T.COMPILER_OPTIONS))
    path, fp0, tp, info = T.setup(base)
    th0 = T.theta_from_params(fp0, base)
    scen = T.make_scenarios(path, fp0, tp, info, a.batch, 0, base)
    n_frames, substeps = T.training_frames(base, info)
    out.update(n_frames=n_frames, substeps=substeps, physics_steps=n_frames * substeps, dt_s=T.physics_step(base, info)[0])

    def measure(name, s, which):
        tu = T.Tuner(path, fp0, s, info)
        th = jax.numpy.asarray(th0)
        calls = 1
        if which == "jvp":  # one single-tangent jvp per parameter, P calls
            fn, args, calls = tu._jvp, (th, jax.numpy.eye(th.shape[0])[0], scen.state0, scen.plant, scen.key), th.shape[0]
        else:
            fn = {"loss": tu._loss, "vg": tu._vg}[which]
            args = (th, scen.state0, scen.plant, scen.key)
        t0 = time.perf_counter()
        comp = fn.lower(*args).compile()
        t_c = time.perf_counter() - t0
        ma = comp.memory_analysis()
        mem = None
        if ma is not None:
            mem = int(ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
        jax.block_until_ready(comp(*args))
        ts = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            for _ in range(calls):
                jax.block_until_ready(comp(*args))
            ts.append(time.perf_counter() - t0)
        r = dict(compile_s=t_c, run_s=min(ts), peak_bytes=mem,
                 estimate_bytes=T.estimate_grad_bytes(n_frames, substeps, a.batch, s.checkpoint, s.grad_mode)
                 if which == "vg" else None)
        print(name, json.dumps(r), flush=True)
        return r

    modes = a.modes.split(",")
    res = {}
    if "fwd" in modes:
        res["forward"] = measure("forward", base._replace(checkpoint=False), "loss")
    if "rev_ckpt" in modes:
        res["reverse_checkpoint"] = measure("reverse_checkpoint", base._replace(grad_mode="reverse", checkpoint=True), "vg")
    if "rev" in modes:
        res["reverse_no_checkpoint"] = measure("reverse_no_checkpoint", base._replace(grad_mode="reverse", checkpoint=False), "vg")
    if "jacfwd" in modes:
        res["forward_mode_jacfwd"] = measure("forward_mode_jacfwd", base._replace(grad_mode="forward", checkpoint=False), "vg")
    if "jvp" in modes:
        res["forward_mode_single_jvps"] = measure("forward_mode_single_jvps", base._replace(grad_mode="forward",
                                                                                          checkpoint=False), "jvp")
    out["results"] = res
    if "forward" in res:
        f = res["forward"]["run_s"]
        out["ratios_to_forward"] = {k: v["run_s"] / f for k, v in res.items() if k != "forward"}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
