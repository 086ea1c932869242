"""Figs. 10–11 in simulation: contact starts in a beaker corner (bottom z = 0, a side wall).

The line along x at y = 0, z = 25 mm; the side wall y = 6 mm.  "bottom": the swimmer lying on
the bottom below the line (axis horizontal, envelope at the contact equilibrium gap); "side":
against the side wall at the line's height, its axis in the wall's plane at the hold
inclination.  Randomised along-line position, yaw, roll.  Counted: penetrations (smallest
envelope gap over every RK4 substep ≤ 0), detached (every gap > 1 mm at the end), converged
(|d| < 0.5 mm over the last quarter).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .line import away_from_walls, line_path
from .loop import wall_runner
from .setup import CONTACT_LINE_HEIGHT_M, CONTACT_SIDE_WALL_M, FRAME_RATE_HZ, Setup

__all__ = ["contact_model", "contact_starts", "run_contact", "final_gaps", "calibrated_in_beaker"]

def contact_model(setup: Setup, side_wall_y_m):
    """Beaker corner of Figs. 10–11: bottom z = 0 and a side wall y = ``side_wall_y_m`` (fluid at y < Y_w, z > 0)."""
    from helixjax import wall_plant

    return wall_plant.wall_model(setup.table, [(0.0, 0.0, 1.0), (0.0, -1.0, 0.0)], [0.0, -float(side_wall_y_m)],
                                 setup.contact)


def calibrated_in_beaker(setup: Setup, model, path, along_m=10e-3, n_iter=4) -> Setup:
    """``setup`` with the controller's model and compensation inclination calibrated in the beaker:
    the wall-aware mobility (:func:`helixjax.wall_plant.mobility_at_pose`) of O_G on the reference
    line (``along_m`` from its start, axis along it at the inclination that holds altitude there,
    found by fixed-point iteration), δθi its hold inclination at the study's frequency.  The paper
    measures δθi in the beaker; near walls the free-space value is far off (the sedimentation
    parallel to a wall slows as ~a/h while the propulsion changes little: hold 18° at the corner's
    line against 58° in free space, docs/hydrodynamics.md).  The plant is unchanged."""
    import jax.numpy as jnp

    from helixjax import presets, rotations, wall_plant
    from helixjax.control.scenarios import default_follow_params

    p = jnp.asarray(path.params["start"]) + along_m * jnp.asarray(path.params["direction"])
    thi = setup.delta_theta_i_rad
    yaw = math.atan2(float(path.params["direction"][1]), float(path.params["direction"][0]))
    for _ in range(n_iter):
        q = rotations.quat_from_angles(jnp.asarray(yaw), jnp.asarray(thi), jnp.asarray(0.0))
        M = wall_plant.mobility_at_pose(model, setup.params, p, q)
        pw = setup.params._replace(mobility_ref=M)
        thi = float(presets.hold_inclination_rad(pw, setup.freq_Hz))
    fp = default_follow_params(pw, setup.info, freq_Hz=setup.freq_Hz)
    return setup._replace(fp=fp, delta_theta_i_rad=float(fp.law.delta_theta_i_rad))


def contact_starts(setup: Setup, kind, n, seed):
    """``(model, path, state0)`` for the contact starts: ``kind`` "bottom" (Fig. 10) or "side" (Fig. 11).

    Bottom: the axis horizontal (θi = 0, lying on the bottom), yaw U(−30°, 30°) from the line's
    direction, below the line.  Side: the axis in the wall's plane at the hold inclination
    δθi (yaw U(−5°, 5°)), at the line's height.  Random roll; the envelope at the contact's
    equilibrium gap λ ln(F₀/W) under the weight W."""
    import jax
    import jax.numpy as jnp

    from helixjax import rotations, wall_plant
    from helixjax.plant import PlantState
    from helixjax.rotations import quat_to_matrix
    from helixjax.wall import envelope_gaps

    rng = np.random.default_rng(seed + (0 if kind == "bottom" else 1000))
    lam, F0 = float(setup.contact.range_m), float(setup.contact.force_N)
    gap0 = lam * math.log(F0 / setup.info.net_weight_N)
    if kind == "bottom":
        k_wall, yaw, incl = 0, math.radians(30.0), 0.0
    elif kind == "side":
        k_wall, yaw, incl = 1, math.radians(5.0), setup.delta_theta_i_rad
    else:
        raise ValueError(f"kind must be 'bottom' or 'side'; got {kind!r}")
    Yw, z_line = CONTACT_SIDE_WALL_M, CONTACT_LINE_HEIGHT_M
    model = contact_model(setup, Yw)
    path = line_path(z_line)
    q = rotations.quat_from_angles(jnp.asarray(rng.uniform(-1, 1, n) * yaw), jnp.full(n, incl),
                                   jnp.asarray(rng.uniform(0, 2 * np.pi, n)))
    p = np.stack([rng.uniform(8e-3, 12e-3, n), np.zeros(n), np.full(n, z_line)])
    nw = np.asarray(model.walls.normal_world[k_wall])
    c = float(model.walls.offset_m[k_wall])

    def low(qq):  # envelope gap with O_G on the wall plane
        return jnp.min(envelope_gaps(model.table.body, quat_to_matrix(qq).T @ model.walls.normal_world[k_wall], 0.0)[0])

    g_at0 = np.asarray(jax.vmap(low, in_axes=-1)(q))
    h = gap0 - g_at0  # height of O_G above that wall
    # place O_G at height h along the wall's normal, keeping the other coordinates
    p = p - nw[:, None] * (nw @ p - c)[None] + nw[:, None] * h[None]
    # a yawed swimmer on the bottom may reach through the side wall: move it off along that wall's normal
    st = away_from_walls(model, PlantState(jnp.asarray(p), q), gap0)
    g = np.asarray(jax.vmap(wall_plant.min_gap_m, in_axes=(None, -1, -1))(model, st.position_m, st.quat))
    assert np.all(g > 0.99 * gap0), g
    return model, path, st


def run_contact(setup: Setup, n_starts=8, horizon_s=20.0, seed=0, progress=True, kinds=("bottom", "side"), contact_mode=True,
                calibrate=True):
    """Figs. 10–11: contact starts (module docstring), all kinds in one batched rollout (same corner,
    same line).  Returns ``{kind: (summary, P, G, q)}``."""
    import jax
    import jax.numpy as jnp
    from tqdm.auto import tqdm

    from helixjax.plant import PlantState

    n_frames = int(math.ceil(horizon_s * FRAME_RATE_HZ))
    bar = tqdm(total=2, desc="contact starts (Figs. 10–11)", disable=not progress)
    starts = [contact_starts(setup, kind, n_starts, seed) for kind in kinds]
    model, path = starts[0][:2]
    st = PlantState(jnp.concatenate([s[2].position_m for s in starts], 1), jnp.concatenate([s[2].quat for s in starts], 1))
    loop_setup = calibrated_in_beaker(setup, model, path) if calibrate else setup
    run = wall_runner(loop_setup, path, n_frames, contact_mode)
    bar.update(1)
    t0 = time.perf_counter()
    P_all, Q_all, G_all, q_all, sat_all = (np.asarray(a) for a in run(model, st, jax.random.PRNGKey(seed)))
    wall_s = time.perf_counter() - t0
    bar.update(1)
    bar.close()
    out = {}
    for j, kind in enumerate(kinds):
        sl = slice(j * n_starts, (j + 1) * n_starts)
        P, Q, G, q, sat = P_all[..., sl], Q_all[..., sl], G_all[..., sl], q_all[..., sl], sat_all[sl]
        T = q.shape[0]
        dist = np.hypot(q[:, 1], q[:, 3])
        final_gap = final_gaps(model, P[-1], Q[-1])
        late = dist[3 * T // 4:]
        conv = np.all(late < 0.5e-3, axis=0)
        # detach time: the frame after which the envelope stays > 1 mm from every wall (NaN: never)
        near = G <= 1e-3
        t_det = [float((np.nonzero(near[:, i])[0].max() + 1) / FRAME_RATE_HZ) if near[:, i].any() else 0.0
                 for i in range(G.shape[1])]
        t_det = [t if not near[-1, i] else float("nan") for i, t in enumerate(t_det)]
        summ = dict(kind=kind, n=int(P.shape[-1]), penetrations=int(np.sum(G.min(axis=0) <= 0.0)),
                    min_gap_m=float(G.min()), start_gap_m=float(G[0].min()),
                    detached=int(np.sum(final_gap.min(axis=0) > 1e-3)), converged=int(conv.sum()),
                    detach_time_s=t_det, final_rms_distance_m=float(np.sqrt(np.mean(late**2))),
                    final_mean_d_y_m=float(np.mean(q[3 * T // 4:, 1])), final_mean_d_z_m=float(np.mean(q[3 * T // 4:, 3])),
                    coil_saturated=int(sat.sum()), finite=bool(np.all(np.isfinite(q))),
                    line_height_m=float(path.params["start"][2]),
                    side_wall_y_m=float(-model.walls.offset_m[1]), wall_s=wall_s,
                    delta_theta_i_loop_rad=loop_setup.delta_theta_i_rad, contact_mode=bool(contact_mode))
        out[kind] = (summ, P, G, q)
    return out


def final_gaps(model, p, q):
    """Envelope gap to each wall (K, N) at positions (3, N), quaternions (4, N)."""
    import jax
    import jax.numpy as jnp

    from helixjax.rotations import quat_to_matrix
    from helixjax.wall import envelope_gaps

    def one(pp, qq):
        Rm = quat_to_matrix(qq)
        h = model.walls.normal_world @ pp - model.walls.offset_m
        return jnp.stack([jnp.min(envelope_gaps(model.table.body, Rm.T @ model.walls.normal_world[k], h[k])[0])
                          for k in range(model.walls.normal_world.shape[0])])

    return np.asarray(jax.vmap(one, in_axes=(-1, -1), out_axes=-1)(jnp.asarray(p), jnp.asarray(q)))
