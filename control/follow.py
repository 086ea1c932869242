"""``helixjax follow``: closed-loop 3D path following of the paper's experiments (§5.1).

Reference paths (the paper's three, in simulation, mm scale of its Fig. 6):

* ``line``: a spatial straight line from the origin along (1, 0.2, 0.1), 80 mm;
* ``helix``: radius 20 mm, pitch 30 mm, 1 turn about the vertical;
* ``sinusoid``: amplitude 8 mm, wavelength 40 mm, 80 mm along a direction inclined 10°.

Any swimmer (``--preset abf``, the micro swimmer): the paths, starts, gains, camera noise
and tolerances are the paper's carried to the swimmer by :mod:`helixjax.scale` — lengths ×
σ_L (body length against the paper's 20 mm), times × σ_T (body-length travel time against
the paper's 6.7 s); for ``abf`` the line is 100 µm long, starts 6 µm off, the camera noise
0.06 µm, and Brownian motion is on in the plant; its 25 Hz camera being slow for it, the
loop steers on the pose predicted over half the latency and its gain length is 4 µm (0.8 × the
scaled 5 µm; docs/micro.md); the summary then gives the Brownian floor (the RMS distance a
perfect controller acting once per camera frame would leave) and the run's RMS distance
against it.

Which point: the body point put on the path is ``--on-path`` — by default the tracked point
(O_G, what the cameras and a log report); the controller steers the centre of mobility along
a displaced path so that this point lies on the reference (docs/derivations.md, "The chosen
point on the path").  Every figure below is that point's.

Each swimmer's point starts 5 mm (× σ_L) off the path with a 30° heading error (randomised in
direction per swimmer; ``--start-offset-m``/``--start-heading-rad`` draw uniform random starts
up to those bounds), at the field frequency 2.3 Hz, with the camera model's noise and latency
(``--sensing camera --cameras cameras.json``: the calibrated views).  The summary reports the
paper's Table 2 measures (RMS and SD of d_y, d_z, θde, θie; the angles against the attitude
the swimmer must have with its point on the path) over the steady part (arc length ≥ half
the path and ≥ 2 mm before its end), on the true pose and (``measured_``) on the camera's
measurement, plus ``swimmers_in_steady_part`` and ``converged_fraction`` (swimmers whose
distance stays below 0.5 mm over the second half of their steady part).  Files: trajectory.csv
(per swimmer and frame: O_G, the chosen point, errors, coil currents and voltages),
reference.csv (``s_m,x_m,y_m,z_m`` every ≤ 0.5 mm), summary.json, paths.png.
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from helixjax.compile_options import fast_compile_options
from helixjax.scale import swimmer_scale

from .on_path import describe_point, on_path_setup

__all__ = ["PAPER_PATHS", "make_path", "default_follow_params", "default_gains", "Gains", "run_follow", "summarize_errors"]

PAPER_PATHS = ("line", "helix", "sinusoid")
FRAME_RATE_HZ = 25.0
# physics step of the closed loop: 4 × the preset's recommended (open-loop) step, chosen by the
# accuracy criterion of benchmarks/controller.py — the final positions after 20 s stay within
# 1 µm of 20 × 2 ms (shm, line, batch 16, same noise draws, float64): 5 × 8 ms deviates by
# 1.2e-8 m (model synthesis) and 1.9e-7 m (paper); 2 × 20 ms by 6.4e-7 m and 1.6e-5 m
CLOSED_LOOP_DT_SCALE = 4.0
STEADY_FROM = 0.5  # steady part: arc length ≥ half the path (convergence from 5 mm takes ~4 length scales)


def make_path(name: str, length_scale: float = 1.0):
    """One of the paper's three reference paths (module docstring), every length × σ_L
    (``length_scale``, :mod:`helixjax.scale`; 1 = the paper's mm-scale paths)."""
    from helixjax import paths

    k = float(length_scale)
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"length_scale must be > 0; got {length_scale!r}")
    if name == "line":
        return paths.line((0.0, 0.0, 0.0), (1.0, 0.2, 0.1), 0.08 * k)
    if name == "helix":
        return paths.helix((0.0, 0.0, 0.0), 0.020 * k, 0.030 * k, 1.0)
    if name == "sinusoid":
        d = (math.cos(math.radians(10.0)), 0.0, math.sin(math.radians(10.0)))
        return paths.inclined_sinusoid((0.0, 0.0, 0.0), d, 0.008 * k, 0.040 * k, 0.080 * k)
    raise ValueError(f"--path must be one of {PAPER_PATHS}; got {name!r}")


class Gains(NamedTuple):
    """Gains of the law (25)–(29): critically damped with a 4 mm length scale (the paper's swimmer)."""

    kd1_per_m2: float = 1.0 / 0.004**2
    kt1_per_m: float = 2.0 / 0.004
    kd2_per_m2: float = 1.0 / 0.004**2
    kt2_per_m: float = 2.0 / 0.004
    lam_T_s_per_rad: float | None = None  # None: λ* of synthesis.paper_gain_T_s_per_rad

    def scaled(self, length_scale: float) -> "Gains":
        """The same loop for a swimmer σ_L times the paper's (kd/σ_L², kt/σ_L; helixjax.scale)."""
        k = float(length_scale)
        return self._replace(kd1_per_m2=self.kd1_per_m2 / k**2, kt1_per_m=self.kt1_per_m / k,
                             kd2_per_m2=self.kd2_per_m2 / k**2, kt2_per_m=self.kt2_per_m / k)


def default_gains(scale=None) -> Gains:
    """The default gains of a swimmer of :class:`helixjax.scale.SwimmerScale` ``scale`` (default
    the paper's): the paper's critically damped 4 mm loop scaled by σ_L, its length ×
    :func:`.closed_loop.default_gain_length_factor` (0.8 where the camera is slow for the swimmer
    and the latency predictor is on, e.g. abf: 4 µm instead of 5 µm)."""
    from helixjax.scale import SwimmerScale

    from .closed_loop import default_gain_length_factor

    sc = SwimmerScale() if scale is None else scale
    return Gains().scaled(sc.length * default_gain_length_factor(sc.time))


def default_follow_params(model_params, info, freq_Hz=None, gains: Gains = Gains(), delta_theta_i_rad=None,
                          delta_theta_d_rad=0.0, omega_max_rad_s=2.0, adapt_rate_per_m_s=30.0, scale=None):
    """FollowParams for a swimmer model: gains (critically damped, 4 mm length scale),
    compensation inclination from the model at the frequency, nominal speed |v| of the model
    spinning synchronously at f about the held axis (open_loop.nominal_velocity).

    ``scale``: a :class:`helixjax.scale.SwimmerScale` (default: the paper's, σ = 1).  The
    rate bound Ω_max (``omega_max_rad_s`` is the paper swimmer's) scales by 1/σ_T, the
    adaptation rate γ by 1/(σ_L σ_T), the climb bound's gain by 1/σ_L and the loop's internal
    lengths and times (FollowParams.length_scale, .time_scale) with it; ``gains`` are taken
    as given (scale them with :meth:`Gains.scaled`)."""
    from helixjax.scale import SwimmerScale

    sc = SwimmerScale() if scale is None else scale
    import jax.numpy as jnp

    from helixjax import presets

    from .closed_loop import FollowParams
    from .law import make_gains
    from .synthesis import paper_gain_T_s_per_rad

    f = info.operating_frequency_Hz if freq_Hz is None else float(freq_Hz)
    fso = float(presets.f_step_out_Hz(model_params, info.B0_T))
    if not 0 < f < fso:
        raise ValueError(f"--freq-Hz {f} Hz must be in (0, step-out {fso:.3g} Hz) for this swimmer and B0 = {info.B0_T} T")
    di = float(presets.hold_inclination_rad(model_params, f)) if delta_theta_i_rad is None else float(delta_theta_i_rad)
    law = make_gains(gains.kd1_per_m2, gains.kt1_per_m, gains.kd2_per_m2, gains.kt2_per_m,
                     delta_theta_i_rad=di, delta_theta_d_rad=delta_theta_d_rad,
                     omega_max_rad_s=omega_max_rad_s / sc.time, u1_smooth_m_s=1e-4 * sc.speed,
                     climb_gain_per_m=1000.0 / sc.length)
    # total speed along x_d: the model's roll-averaged velocity spinning at f about the held axis
    from .open_loop import nominal_velocity

    axis = jnp.array([math.cos(di), 0.0, math.sin(di)])
    v = float(jnp.linalg.norm(nominal_velocity(model_params, f, axis)))
    lam = float(paper_gain_T_s_per_rad(model_params)) if gains.lam_T_s_per_rad is None else float(gains.lam_T_s_per_rad)
    if not lam > 0:
        raise ValueError(f"lam_T_s_per_rad must be > 0; got {lam}")
    from .closed_loop import centre_of_mobility_offset_m

    return FollowParams(law, jnp.asarray(f), jnp.asarray(info.B0_T), jnp.asarray(lam), jnp.asarray(v), model_params,
                        jnp.asarray(float(adapt_rate_per_m_s) / (sc.length * sc.time)),
                        jnp.asarray(centre_of_mobility_offset_m(model_params)),
                        length_scale=jnp.asarray(sc.length), time_scale=jnp.asarray(sc.time))


def initial_states(path, n, rng, offset_m=5e-3, heading_error_rad=math.radians(30.0), delta_theta_i_rad=0.0,
                   reference_offset_m=0.0, s_start_m=0.01):
    """Start poses: the controlled point (O_G + ℓ x_B, ℓ = ``reference_offset_m``)
    ``offset_m`` off the path at arc length ``s_start_m`` (random direction ⊥ tangent), the
    axis turned by ``heading_error_rad`` (random side) from the tilted tangent."""
    from helixjax import paths

    fr = jax.tree_util.tree_map(lambda a: a[0], paths.frames_along(path, jnp.asarray([s_start_m])))
    ang = rng.uniform(0, 2 * np.pi, n)
    side = rng.choice([-1.0, 1.0], n)
    roll = rng.uniform(0, 2 * np.pi, n)
    off = jnp.broadcast_to(jnp.asarray(offset_m, dtype=float), (n,))
    head = jnp.asarray(heading_error_rad, dtype=float)
    return _start_poses(fr, jnp.asarray(ang), jnp.asarray(side), jnp.asarray(roll), off, head,
                        float(delta_theta_i_rad), float(reference_offset_m))


@jax.jit
def _start_poses(fr, ang, side, roll, offset_m, heading_error_rad, delta_theta_i_rad, reference_offset_m):
    """:func:`initial_states` from its random draws (one compiled program)."""
    from helixjax import rotations
    from helixjax.heading import axis_from_disturbance
    from helixjax.plant import PlantState

    off = jnp.cos(ang)[None] * fr.y_F[:, None] + jnp.sin(ang)[None] * fr.z_F[:, None]
    p_ref = fr.point[:, None] + offset_m[None] * off
    td0, ti0 = rotations.angles_from_axis(axis_from_disturbance(fr.x_F, 0.0, delta_theta_i_rad))
    q0 = rotations.quat_from_angles(td0 + side * heading_error_rad, jnp.full(ang.shape, ti0), roll)
    x_B = rotations.body_axes(q0)[0]
    return PlantState(p_ref - reference_offset_m * x_B, q0)


CONVERGED_TOL_M = 0.5e-3


STEADY_END_MARGIN_M = 2e-3  # the steady part ends this far before the path's end (× σ_L)


def convergence_counts(q, L_m, tol_m=CONVERGED_TOL_M, end_margin_m=STEADY_END_MARGIN_M):
    """``(swimmers_in_steady_part, converged)`` for errors ``q`` (T, 5, N): a swimmer is in the
    steady part once its arc length reaches STEADY_FROM · L; it has converged when its distance
    |d| stays below ``tol_m`` over the second half of its frames in the steady part (the end
    of the run, before it leaves the path's end)."""
    s = q[:, 0]
    dist = np.hypot(q[:, 1], q[:, 3])
    steady = (s >= STEADY_FROM * L_m) & (s <= L_m - end_margin_m)
    reached = np.asarray(s.max(axis=0) >= STEADY_FROM * L_m)
    ok = np.zeros(q.shape[-1], dtype=bool)
    for i in np.nonzero(reached & steady.any(axis=0))[0]:
        idx = np.nonzero(steady[:, i])[0]
        late = idx[len(idx) // 2:]
        ok[i] = bool(np.all(dist[late, i] < tol_m)) and bool(np.all(np.isfinite(q[late, :, i])))
    return int(reached.sum()), int(ok.sum())


def summarize_errors(q, L_m, prefix="", end_margin_m=STEADY_END_MARGIN_M):
    """Table 2 measures over the steady part; ``q`` an (T, 5, N) array (s, d_y, θde, d_z, θie)."""
    s = q[:, 0]
    steady = (s >= STEADY_FROM * L_m) & (s <= L_m - end_margin_m)
    out = {}
    for name, k in (("d_y_m", 1), ("d_z_m", 3), ("theta_de_rad", 2), ("theta_ie_rad", 4)):
        vals = q[:, k][steady]
        out[f"{prefix}rms_{name}"] = float(np.sqrt(np.mean(vals**2))) if vals.size else float("nan")
        out[f"{prefix}sd_{name}"] = float(np.std(vals)) if vals.size else float("nan")
    out[f"{prefix}steady_frames"] = int(steady.sum())
    return out


def run_follow(path_name="line", preset="shm", plant="magnetic", open_loop=False, batch=4, seed=0, out="out/follow",
               synthesis="model", model_file=None, gains_file=None, duration_s=None, freq_Hz=None,
               plant_overrides=None, progress=True, write=True, plant_params_fn=None, on_path="tracked",
               start_offset_m=None, start_heading_rad=None, sensing="gaussian", cameras=None, camera_rate_Hz=None,
               predict_latency=None):
    """Run the follow job; returns ``(summary, arrays)`` (see module docstring).

    ``plant_params_fn``: optional ``SwimmerParams -> SwimmerParams`` applied to the simulated
    plant only (a disturbance the controller's model does not know: a field gradient, a
    mobility error); the controller keeps the preset (or ``model_file``) model.
    ``on_path``: the body point put on the path (:mod:`helixjax.control.on_path`); the
    errors, the summary and the figure are that point's, on the reference path.
    ``start_offset_m``, ``start_heading_rad``: random starts, offset U(0, max) off the path and
    heading error U(0, max) to a random side (default: 5 mm and 30° for every swimmer).
    ``camera_rate_Hz``: frames (measurements and controller calls) per second; default the
    preset's ``camera_rate_Hz`` (25 Hz for shm and abf).
    ``sensing``: "gaussian" (control.sensing's noise) or "camera" (the swimmer seen through the
    calibrated cameras of ``cameras`` = cameras.json, helixjax.vision.camera_model).
    ``predict_latency``: the fraction of the camera latency over which the measured pose is carried
    forward by the last command before steering (:class:`.closed_loop.FollowConfig`); default
    :func:`.closed_loop.default_predict_latency` of the swimmer (0.5 for abf, 0 for the paper's).
    """
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from helixjax import paths, presets
    from helixjax.rollout import RolloutConfig

    from .closed_loop import FollowConfig, default_predict_latency

    if sensing not in ("gaussian", "camera"):
        raise ValueError(f"--sensing must be 'gaussian' or 'camera'; got {sensing!r}")
    if sensing == "camera" and cameras is None:
        raise ValueError("--sensing camera needs --cameras cameras.json (from `helixjax calibrate`)")
    if plant not in ("magnetic", "kinematic"):
        raise ValueError(f"--plant must be 'magnetic' or 'kinematic'; got {plant!r}")
    if batch < 1:
        raise ValueError(f"--batch must be ≥ 1; got {batch}")
    true_params, info = presets.preset(preset, **(plant_overrides or {}))
    fr = float(info.camera_rate_Hz if camera_rate_Hz is None else camera_rate_Hz)
    if not (math.isfinite(fr) and fr > 0):
        raise ValueError(f"--camera-rate-Hz must be > 0; got {camera_rate_Hz!r}")
    sc = swimmer_scale(info)  # the paper's settings carried to this swimmer (helixjax.scale)
    if predict_latency is None:
        predict_latency = default_predict_latency(sc.time)
    if not (isinstance(predict_latency, (int, float)) and 0.0 <= predict_latency <= 2.0):
        raise ValueError(f"--predict-latency: a fraction of the camera latency in [0, 2]; got {predict_latency!r}")
    for nm, v, hi in (("--start-offset-m", start_offset_m, 0.05 * sc.length), ("--start-heading-rad", start_heading_rad, 3.0)):
        if v is not None and not (math.isfinite(v) and 0.0 <= v <= hi):
            raise ValueError(f"{nm} must be a finite number in [0, {hi:.3g}]; got {v!r}")
    path = make_path(path_name, sc.length)
    L = float(paths.length_m(path))
    model_params = true_params
    if model_file is not None:
        from .model_io import params_from_model_file

        # the identified mobility drives the synthesis; the compensation inclination is that
        # model's hold angle at THIS run's frequency (the file's δθi holds at the logs' own
        # operating frequency, generally another one)
        model_params, _ = params_from_model_file(model_file, true_params)
    gains = default_gains(sc)
    if gains_file is not None:
        from .gains_io import read_gains

        gains = read_gains(gains_file)
    fp = default_follow_params(model_params, info, freq_Hz, gains, scale=sc)
    # the kinematic plant is a point: nothing to displace
    fp, on = on_path_setup(path, fp, "centre-of-mobility" if plant == "kinematic" else on_path, info,
                           length_scale=sc.length)
    if sensing == "camera":
        from helixjax.vision.camera_model import load_camera_params
        from helixjax.vision.render import geometry_from_info

        g = geometry_from_info(info)  # the head centre: `helixjax track`'s point
        fp = fp._replace(camera=load_camera_params(cameras, tracked_point_offset_m=g.head_centre_x_m,
                                                   axis_lever_m=g.head_centre_x_m - g.tail_start_x_m))
    steer = on.steering.path
    o = on.offset_m
    rng = np.random.default_rng(seed)
    s_start = 0.01 * sc.length
    T = duration_s if duration_s is not None else 1.1 * (L - s_start) / float(fp.speed_m_s) + 4.0 * sc.time
    n_frames = int(math.ceil(T * fr))
    dt = CLOSED_LOOP_DT_SCALE * info.recommended_dt_s
    substeps = max(1, int(round(1.0 / (fr * dt))))
    cfg = RolloutConfig(dt_s=1.0 / (fr * substeps), substeps=substeps, n_frames=n_frames,
                        brownian=bool(info.brownian))
    if progress and (n_frames * substeps * max(batch, 1) > 2e8 or T > 600.0):
        print(f"[follow] {T:.0f} s simulated × {batch} swimmers at {cfg.dt_s * 1e3:.3g} ms steps: this is a long run",
              flush=True)
    off = 5e-3 * sc.length if start_offset_m is None else rng.uniform(0.0, start_offset_m, batch)
    head = math.radians(30.0) if start_heading_rad is None else rng.uniform(0.0, start_heading_rad, batch)
    state0 = initial_states(path, batch, rng, offset_m=off, heading_error_rad=head,
                            delta_theta_i_rad=float(fp.law.delta_theta_i_rad), reference_offset_m=o, s_start_m=s_start)
    visc = info.viscosity_Pa_s * np.ones(batch)
    plant_params = true_params if plant_params_fn is None else plant_params_fn(true_params)
    params_b = plant_params._replace(viscosity_Pa_s=jnp.asarray(visc))
    key = jax.random.PRNGKey(seed)
    di, dd = float(fp.law.delta_theta_i_rad), float(fp.law.delta_theta_d_rad)
    t0 = time.perf_counter()
    if plant == "kinematic":
        from .law import simulate_kinematic

        def one(st):
            from helixjax.rotations import body_axes

            s0 = paths.project(path, st.position_m, jnp.asarray(0.005))
            x_B = body_axes(st.quat)[0]
            from helixjax.error_kinematics import errors_from_pose

            return jnp.stack(errors_from_pose(paths.frame_at(path, s0), s0, st.position_m, x_B, 0.0, di))

        q0 = jax.vmap(one, in_axes=-1)(state0)
        n_steps = n_frames
        runs = [simulate_kinematic(fp.law, path, q0[i], fp.speed_m_s, 1.0 / fr, n_steps) for i in range(batch)]
        qtrue = np.stack([np.asarray(r.q) for r in runs], -1)  # (T, 5, N)
        t = np.asarray(runs[0].t_s)
        P = np.stack([_positions_from_q(path, r.q) for r in runs], -1)
        Qt = None
        qmeas = qtrue[1:]
        log = None
    else:
        if open_loop:
            from .open_loop import open_loop_program

            state0 = initial_states(path, batch, rng, offset_m=0.0, heading_error_rad=0.0, delta_theta_i_rad=di,
                                    reference_offset_m=o, s_start_m=s_start)
            plan = open_loop_program(steer, model_params, info.B0_T, float(fp.freq_Hz), n_frames / fr,
                                     delta_theta_i_rad=di)
            traj = _open_loop_jit(params_b, state0, plan.program, key, cfg)
        else:
            from .sensing import SensorConfig

            # camera noise at the swimmer's scale (50 µm at the paper's: microscope resolution for abf)
            sensor = SensorConfig(model=sensing, camera_rate_Hz=fr).scaled(sc.length)
            fcfg = FollowConfig(synthesis=synthesis, sensor=sensor, predict_latency=float(predict_latency))
            traj = _closed_loop_jit(params_b, state0, fp, steer, cfg, fcfg, key)
        traj.position_m.block_until_ready()
        P = np.asarray(traj.position_m)
        Qt = np.asarray(traj.quat)
        t = np.asarray(traj.t_s)
        X = np.asarray(_axes_of_quats(traj.quat))  # x_B (T, 3, N)
        log = traj.log
        if log is not None:
            # the true and the measured poses in one call (one compiled program): the measured
            # (frames 1..T) behind the true start, which only seeds the first projection
            N = P.shape[-1]
            Pm = np.concatenate([P[:1], np.asarray(log["measured_position_m"])], axis=0)
            Xm = np.concatenate([X[:1], np.asarray(log["measured_axis"])], axis=0)
            q = _chosen_errors(path, on, np.concatenate([P, Pm], -1), np.concatenate([X, Xm], -1), dd, di)
            qtrue, qmeas = q[..., :N], q[1:, :, N:]
        else:
            qtrue = _chosen_errors(path, on, P, X, dd, di)
            qmeas = qtrue[1:]
    wall = time.perf_counter() - t0
    summary = {"path": path_name, "preset": preset, "plant": plant, "open_loop": bool(open_loop),
               "synthesis": None if (open_loop or plant == "kinematic") else synthesis, "batch": batch, "seed": seed,
               "duration_s": float(t[-1]), "path_length_m": L, "freq_Hz": float(fp.freq_Hz),
               "delta_theta_i_rad": di, "gains": {k: float(v) for k, v in zip(("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m"), fp.law[:4])},
               "lam_T_s_per_rad": float(fp.lam_T_s_per_rad), "model": model_file or f"preset {preset} (true)",
               "sensing": sensing if sensing == "gaussian" else f"camera ({cameras})",
               "predict_latency": None if open_loop or plant == "kinematic" else float(predict_latency),
               "on_path": {"point": on_path, "description": describe_point(on), "offset_from_O_G_m": o,
                           "steering_point_offset_from_O_G_m": on.steering_offset_m, "lever_m": on.steering.lever_m,
                           "note": "the Table 2 measures below are those of this point on the reference path; "
                                   "steering_point_* are the controller's internal point on its displaced path"},
               "wall_s": wall}
    em, tol = STEADY_END_MARGIN_M * sc.length, CONVERGED_TOL_M * sc.length
    summary.update(scale={"length": sc.length, "time": sc.time, "converged_tolerance_m": tol,
                          "note": "the paper's mm-scale paths, starts, gains, noise and tolerances × length "
                                  "(times × time; helixjax.scale)"})
    summary.update(summarize_errors(qtrue[1:], L, end_margin_m=em))
    summary["rms_distance_m"] = float(math.hypot(summary["rms_d_y_m"], summary["rms_d_z_m"]))
    if info.brownian:
        from helixjax.scale import brownian_floor_m

        from helixjax.swimmer import mobility_at

        floor = brownian_floor_m(np.asarray(mobility_at(true_params))[:3, :3], info.temperature_K, 1.0 / fr)
        summary.update(brownian_floor_m=floor, rms_distance_over_brownian_floor=summary["rms_distance_m"] / floor)
    reached, conv = convergence_counts(qtrue[1:], L, tol_m=tol, end_margin_m=em)
    summary.update(swimmers_in_steady_part=reached, converged_fraction=conv / batch,
                   nan_swimmers=int(np.sum(~np.all(np.isfinite(P), axis=(0, 1)))),
                   start_offset_max_m=start_offset_m, start_heading_max_rad=start_heading_rad)
    summary.update(summarize_errors(qmeas, L, prefix="measured_", end_margin_m=em))
    if log is not None and "q_steering" in log:
        summary.update(summarize_errors(np.asarray(log["q_steering"]), float(paths.length_m(steer)),
                                        prefix="steering_point_measured_", end_margin_m=em))
    if log is not None and "coil_saturated" in log:
        summary["coil_saturated_frames"] = int(np.asarray(log["coil_saturated"]).sum())
        summary["max_current_A"] = float(np.abs(np.asarray(log["current_A"])).max())
        summary["max_voltage_V"] = float(np.abs(np.asarray(log["voltage_V"])).max())
    P_on = P if Qt is None or o == 0.0 else P + o * X
    if write:
        _write(out, summary, path, t, P, qtrue, qmeas, log, P_on=None if P_on is P else P_on,
               point_label=describe_point(on))
    return summary, dict(t=t, P=P, P_on=P_on, Q=Qt, qtrue=qtrue, qmeas=qmeas, log=log, path=path, on_path=on)


# Compiled once per (shapes, static configuration) and reused across calls: the path, the
# parameters and the keys are traced arguments, so a second run (another seed, another plant
# disturbance, the same path kind) does not recompile.
_JIT_CACHE = {}


def _closed_loop_jit(params, state0, fp, path, cfg, fcfg, key):
    import jax

    from .closed_loop import follow_rollout

    if "closed" not in _JIT_CACHE:
        # the classic fusion emitters: the closed loop compiled 7-37 % faster, run time within the
        # VM's drift (benchmarks/README.md, "Compile options")
        _JIT_CACHE["closed"] = jax.jit(follow_rollout, static_argnames=("rollout_config", "config"),
                                       compiler_options=fast_compile_options() or None)
    return _JIT_CACHE["closed"](params, state0, fp, path, rollout_config=cfg, config=fcfg, key=key)


def _open_loop_jit(params, state0, program, key, cfg):
    import jax

    from helixjax.fields import field_at
    from helixjax.rollout import rollout

    from .coils import default_coils, limited_field_fn

    if "open" not in _JIT_CACHE:
        ffn = limited_field_fn(field_at, default_coils())
        _JIT_CACHE["open"] = jax.jit(lambda p, s, c, k, cfg: rollout(p, s, cfg, command=c, field_fn=ffn, key=k),
                                     static_argnames=("cfg",))
    return _JIT_CACHE["open"](params, state0, program, key, cfg=cfg)


@jax.jit
def _axes_of_quats(quat):
    """x_B (T, 3, N) of the quaternions (T, 4, N)."""
    from helixjax.rotations import body_axes

    return jnp.moveaxis(body_axes(jnp.moveaxis(quat, 1, 0))[0], 0, 1)


def _chosen_errors(path, on, P, X, dd, di):
    """(T, 5, N) errors of the chosen point O_G + o x_B on the reference (numpy), the angles
    against the steady attitude (:func:`helixjax.steering_path.steady_angle_errors`)."""
    import jax
    import jax.numpy as jnp

    from helixjax.steering_path import steady_angle_errors

    from .closed_loop import point_errors

    if "point_errors" not in _JIT_CACHE:
        _JIT_CACHE["point_errors"] = jax.jit(jax.vmap(
            lambda path, p, x, dd, di: jnp.stack(point_errors(path, p, x, dd, di), axis=1),
            in_axes=(None, -1, -1, None, None), out_axes=-1))
    q = _JIT_CACHE["point_errors"](path, jnp.asarray(P + on.offset_m * X), jnp.asarray(X), dd, di)
    return steady_angle_errors(np.asarray(q), on.steering)


def _positions_from_q(path, q):
    """p = r(s) + d_y y_F + d_z z_F for a (T, 5) error trajectory (kinematic plant)."""
    import jax
    import jax.numpy as jnp

    from helixjax import paths

    def one(row):
        fr = paths.frame_at(path, row[0])
        return fr.point + row[1] * fr.y_F + row[3] * fr.z_F

    return np.asarray(jax.vmap(one)(jnp.asarray(q)))  # (T, 3)


REFERENCE_SPACING_M = 0.5e-3  # reference.csv: at most this far between samples


def write_reference_csv(path_csv, path):
    """reference.csv (``s_m,x_m,y_m,z_m``): the reference sampled every ≤ 0.5 mm of arc."""
    from helixjax import paths

    L = float(paths.length_m(path))
    n = max(2, int(math.ceil(L / REFERENCE_SPACING_M)) + 1)
    r = np.asarray(paths.sample(path, n))
    s = np.linspace(0.0, L, n)
    np.savetxt(path_csv, np.column_stack([s, r]), delimiter=",", header="s_m,x_m,y_m,z_m", comments="", fmt="%.9g")
    return r


def _write(out, summary, path, t, P, qtrue, qmeas, log, P_on=None, point_label="O_G"):
    from helixjax.figures import plot_trajectories

    os.makedirs(out, exist_ok=True)
    T, _, N = P.shape
    cols = [np.repeat(np.arange(N), T), np.tile(t, N)]
    cols += [P[:, k, :].T.ravel() for k in range(3)]
    header = "swimmer,t_s,x_m,y_m,z_m"
    if P_on is not None:
        cols += [P_on[:, k, :].T.ravel() for k in range(3)]
        header += ",on_path_x_m,on_path_y_m,on_path_z_m"
    cols += [qtrue[:, k, :].T.ravel() for k in range(5)]
    qm = np.concatenate([np.full((1,) + qmeas.shape[1:], np.nan), qmeas], axis=0)
    cols += [qm[:, k, :].T.ravel() for k in range(5)]
    header += (",s_m,d_y_m,theta_de_rad,d_z_m,theta_ie_rad,"
               "measured_s_m,measured_d_y_m,measured_theta_de_rad,measured_d_z_m,measured_theta_ie_rad")
    if log is not None and "current_A" in log:
        I = np.concatenate([np.full((1, 3, N), np.nan), np.asarray(log["current_A"])], axis=0)
        U = np.concatenate([np.full((1, 3, N), np.nan), np.asarray(log["voltage_V"])], axis=0)
        cols += [I[:, k, :].T.ravel() for k in range(3)] + [U[:, k, :].T.ravel() for k in range(3)]
        header += ",I_x_A,I_y_A,I_z_A,U_x_V,U_y_V,U_z_V"
    np.savetxt(os.path.join(out, "trajectory.csv"), np.column_stack(cols), delimiter=",", header=header,
               comments="", fmt="%.9g")
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    ref = write_reference_csv(os.path.join(out, "reference.csv"), path)
    kind = "open loop" if summary["open_loop"] else f"closed loop ({summary['plant']} plant)"
    plot_trajectories(os.path.join(out, "paths.png"), P if P_on is None else P_on, reference_m=ref,
                      title=f"helixjax follow: {summary['path']}, {kind}, {N} swimmer(s)", point_label=point_label)
