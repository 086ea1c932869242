"""The paper's §5.7 / Fig. 17 in simulation: the effect of kd and kt on the convergence to the
straight line and on the lateral error, and where tuned gains sit.

A grid of gain scales (kd × a, kt × b applied to both the horizontal pair kd1, kt1 and the
vertical pair kd2, kt2, around the defaults of ``follow``) is run as ONE batched rollout of
the magnetic plant with the true (non-smooth) controller: ``per_swimmer_params=True`` gives
every swimmer its own gains; every grid point sees the same ``n_starts`` start poses
(offset 5 mm, heading error 30°; camera-noise draws are per swimmer).  Measures per grid point:

* settling distance: arc length travelled until the true distance |d| = √(d_y² + d_z²)
  stays below ``settle_tol_m`` (default 0.5 mm) — the convergence rate of Fig. 17;
* lateral error: RMS of d_y (horizontal) and d_z (vertical) over the second half of the run;
* peak coil current.

Figure (``gain_study.png``): heat maps of both measures over (kd scale, kt scale) with the
tuned gains (gains.json, if given) marked, and |d|(s) for the kd sweep at the default kt
(the paper's "converges more or less rapidly depending on kd").
``run_gain_study(out_dir, ...)`` returns the summary dict (also ``gain_study.json``).
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np

__all__ = ["run_gain_study"]


def run_gain_study(out_dir, gains_file=None, preset="shm", kd_scales=(0.25, 1.0, 4.0), kt_scales=(0.5, 1.0, 2.0),
                   n_starts=2, horizon_s=14.0, synthesis="model", seed=0, settle_tol_m=0.5e-3):
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from helixjax import presets
    from helixjax.rollout import RolloutConfig

    from helixjax.control.closed_loop import FollowConfig, follow_rollout, true_errors
    from helixjax.control.scenarios import FRAME_RATE_HZ, closed_loop_physics_step, default_follow_params, initial_states, make_path
    from helixjax.control.law import Gains
    from helixjax.control.on_path import on_path_setup

    kd_scales, kt_scales = tuple(float(x) for x in kd_scales), tuple(float(x) for x in kt_scales)
    if not kd_scales or not kt_scales or min(kd_scales + kt_scales) <= 0 or not all(map(math.isfinite, kd_scales + kt_scales)):
        raise ValueError("kd_scales and kt_scales must be non-empty lists of finite numbers > 0")
    if n_starts < 1 or not horizon_s > 0:
        raise ValueError("n_starts must be ≥ 1 and horizon_s > 0")
    tuned = None
    if gains_file is not None:
        from helixjax.control.io import read_gains

        tuned = read_gains(gains_file)
    path = make_path("line")
    params, info = presets.preset(preset)
    fp = default_follow_params(params, info)
    fp, on = on_path_setup(path, fp, "tracked", info)  # the tracked point (O_G) on the line
    steer = on.steering.path
    g0 = Gains()
    grid = [(a, b) for a in kd_scales for b in kt_scales]
    G, S = len(grid), int(n_starts)
    N = G * S
    rng = np.random.default_rng(seed)
    st1 = initial_states(path, S, rng, delta_theta_i_rad=float(fp.law.delta_theta_i_rad), reference_offset_m=on.offset_m)
    state0 = jax.tree_util.tree_map(lambda a: jnp.tile(a, (1, G)), st1)  # swimmer i: grid i // S, start i % S
    sc = np.repeat(np.array(grid), S, axis=0)  # (N, 2)
    fpb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a)[..., None], jnp.shape(a) + (N,)), fp)
    law = fpb.law._replace(kd1_per_m2=jnp.asarray(g0.kd1_per_m2 * sc[:, 0]), kd2_per_m2=jnp.asarray(g0.kd2_per_m2 * sc[:, 0]),
                           kt1_per_m=jnp.asarray(g0.kt1_per_m * sc[:, 1]), kt2_per_m=jnp.asarray(g0.kt2_per_m * sc[:, 1]))
    fpb = fpb._replace(law=law)
    dt_s, sub = closed_loop_physics_step(info)
    cfg = RolloutConfig(dt_s=dt_s, substeps=sub, n_frames=int(math.ceil(horizon_s * FRAME_RATE_HZ)))
    fcfg = FollowConfig(synthesis=synthesis)
    di, ell = float(fp.law.delta_theta_i_rad), on.offset_m

    @jax.jit
    def run(st, fp_, key):
        tr = follow_rollout(params, st, fp_, steer, cfg, fcfg, key=key, per_swimmer_params=True)
        q = jax.vmap(lambda P, Q: jnp.stack(true_errors(path, P, Q, 0.0, di, ell), axis=1), in_axes=(-1, -1),
                     out_axes=-1)(tr.position_m, tr.quat)
        return q, jnp.max(jnp.abs(tr.log["current_A"]), axis=(0, 1))

    t0 = time.perf_counter()
    q, imax = run(state0, fpb, jax.random.PRNGKey(seed))
    q, imax = np.asarray(q), np.asarray(imax)  # (T+1, 5, N)
    wall = time.perf_counter() - t0
    s_arc, dy, dz = q[:, 0], q[:, 1], q[:, 3]
    dist = np.hypot(dy, dz)
    T = dist.shape[0]
    half = T // 2
    settle = np.empty(N)
    for i in range(N):
        above = np.nonzero(dist[:, i] > settle_tol_m)[0]
        k = 0 if above.size == 0 else above[-1] + 1
        settle[i] = (s_arc[min(k, T - 1), i] - s_arc[0, i]) if k < T else np.nan
    rms_y = np.sqrt(np.mean(dy[half:] ** 2, axis=0))
    rms_z = np.sqrt(np.mean(dz[half:] ** 2, axis=0))

    def per_grid(x):
        return np.nanmean(x.reshape(G, S), axis=1).reshape(len(kd_scales), len(kt_scales))

    settle_g, rmsy_g, rmsz_g = per_grid(settle), per_grid(rms_y), per_grid(rms_z)
    summary = dict(
        preset=preset, path="line", synthesis=synthesis, horizon_s=horizon_s, n_starts=S, seed=seed,
        default_gains=g0._asdict(), kd_scales=list(kd_scales), kt_scales=list(kt_scales), settle_tol_m=settle_tol_m,
        settling_distance_m=settle_g.tolist(), steady_rms_d_y_m=rmsy_g.tolist(), steady_rms_d_z_m=rmsz_g.tolist(),
        max_current_A=per_grid(imax).tolist(), wall_s=wall,
        not_settled=int(np.isnan(settle).sum()),
    )
    if tuned is not None:
        summary["tuned_gains"] = tuned._asdict()
        summary["tuned_scales"] = dict(
            kd1=tuned.kd1_per_m2 / g0.kd1_per_m2, kd2=tuned.kd2_per_m2 / g0.kd2_per_m2,
            kt1=tuned.kt1_per_m / g0.kt1_per_m, kt2=tuned.kt2_per_m / g0.kt2_per_m)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "gain_study.json"), "w") as f:
        json.dump(summary, f, indent=2)
    _figure(os.path.join(out_dir, "gain_study.png"), summary, s_arc, dist, sc, S, kd_scales, kt_scales)
    return summary


def _figure(fname, summ, s_arc, dist, sc, S, kd_scales, kt_scales):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.3))
    lkt, lkd = np.log2(kt_scales), np.log2(kd_scales)
    for a, key, title in ((ax[0], "settling_distance_m", "settling distance (mm)"),
                          (ax[1], "steady_rms_d_y_m", "steady RMS d_y, horizontal (mm)")):
        Z = np.asarray(summ[key]) * 1e3
        im = a.imshow(Z, origin="lower", aspect="auto", cmap="viridis",
                      extent=(lkt[0] - 0.5, lkt[-1] + 0.5, lkd[0] - 0.5, lkd[-1] + 0.5) if len(lkt) > 1 and len(lkd) > 1 else None)
        for i, kd in enumerate(lkd):
            for j, kt in enumerate(lkt):
                a.text(kt, kd, f"{Z[i, j]:.2f}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=a)
        a.set_xlabel("log2(kt / kt default)")
        a.set_ylabel("log2(kd / kd default)")
        a.set_title(title)
        if "tuned_scales" in summ:
            t = summ["tuned_scales"]
            a.plot([math.log2(t["kt1"])], [math.log2(t["kd1"])], "r*", ms=14, label="tuned (kd1, kt1)")
            a.plot([math.log2(t["kt2"])], [math.log2(t["kd2"])], "m^", ms=10, label="tuned (kd2, kt2)")
            a.legend(loc="upper right", fontsize=7)
    kt_mid = kt_scales[len(kt_scales) // 2]
    for kd in kd_scales:
        idx = np.nonzero((sc[:, 0] == kd) & (sc[:, 1] == kt_mid))[0][0]
        ax[2].plot((s_arc[:, idx] - s_arc[0, idx]) * 1e3, dist[:, idx] * 1e3, label=f"kd × {kd:g}, kt × {kt_mid:g}")
    ax[2].axhline(summ["settle_tol_m"] * 1e3, color="k", lw=0.8, ls="--")
    ax[2].set_xlabel("arc length travelled (mm)")
    ax[2].set_ylabel("|d| true (mm)")
    ax[2].set_title("convergence to the line (start 1)")
    ax[2].legend(fontsize=8)
    fig.suptitle(f"gain study (paper §5.7, Fig. 17): {summ['preset']}, straight line, {summ['synthesis']} synthesis")
    fig.tight_layout()
    fig.savefig(fname, dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/gain_study")
    ap.add_argument("--gains", default=None, help="gains.json of `helixjax tune` (marked on the maps)")
    ap.add_argument("--horizon-s", type=float, default=14.0)
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    out = run_gain_study(a.out, a.gains, horizon_s=a.horizon_s, n_starts=a.starts, seed=a.seed)
    print(json.dumps({k: out[k] for k in ("settling_distance_m", "steady_rms_d_y_m", "steady_rms_d_z_m", "wall_s")}))
