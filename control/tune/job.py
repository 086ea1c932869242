"""``helixjax tune`` as a job: set up the swimmer, model and path, run Adam and random search,
validate, evaluate on held-out scenarios and write gains.json with the record of the run."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from helixjax import presets
from helixjax.checks import require_float64
from helixjax.scale import swimmer_scale

from .objective import Tuner, pooled_rms
from .params import (
    gains_summary, log_gain_names, log_gains_from_params, log_gains_from_theta, project_theta,
    theta_from_log_gains, theta_names, tune_lam
)
from .scenarios import make_scenarios, make_stress_scenarios
from .search import VALIDATE_MAX_CHECKS, random_search, start_late_rms, tune, validate
from .settings import DEFAULTS, TuneSettings, check_settings, scaled_settings
from ..io import params_from_model_file, write_gains
from ..law import Gains
from ..on_path import on_path_setup
from ..scenarios import default_follow_params, default_gains, make_path

__all__ = ["setup", "get_tuner", "run_tune", "tune_from_cli_defaults"]

_TUNERS: dict = {}


def get_tuner(s: TuneSettings, gains=None, prepared=None) -> Tuner:
    """A :class:`Tuner` for ``s`` (cached per settings and initial gains, so repeated runs in
    one process — tests, the gain study — reuse the compiled functions)."""
    key = (s._replace(seed=0, steps=1, lr=1.0, heldout_chunks=1, random_search_factor=1.0, log_box=1.0), gains)
    if key not in _TUNERS:
        path, fp0, _, info = setup(s, gains) if prepared is None else (prepared[0], prepared[1], None, prepared[2])
        _TUNERS[key] = (Tuner(path, fp0, scaled_settings(s, info), info), info)
    tuner, info = _TUNERS[key]
    tuner.s = scaled_settings(s, info)  # the fields that differ do not enter the compiled functions
    return tuner


def _gains_from_log_gains(phi, s: TuneSettings, lam_default):
    ex = {n: float(phi[i]) for i, n in enumerate(log_gain_names(s))}
    lam = math.exp(ex["log_lam"]) if "log_lam" in ex else None
    return Gains(math.exp(ex["log_kd1"]), math.exp(ex["log_kt1"]), math.exp(ex["log_kd2"]), math.exp(ex["log_kt2"]),
                 lam_T_s_per_rad=lam if lam is not None else lam_default)


def setup(s: TuneSettings, gains=None):
    """(path, fp0, true_params, info) of a setting; checks before compiling."""
    require_float64("the tuner")
    check_settings(s, None, Gains() if gains is None else gains)
    true_params, info = presets.preset(s.preset)
    s = scaled_settings(s, info)

    sc = swimmer_scale(info)
    path = make_path(s.path, sc.length)
    if gains is None:
        gains = default_gains(sc)
    check_settings(s, info, gains)  # memory estimate
    model_params = true_params
    if s.model_file is not None:
        model_params, _ = params_from_model_file(s.model_file, true_params)
    fp0 = default_follow_params(model_params, info, None, gains, scale=sc)
    fp0, _ = on_path_setup(path, fp0, s.on_path, info, length_scale=sc.length)
    return path, fp0, true_params, info


def run_tune(s: TuneSettings = DEFAULTS, out=None, gains=None, progress=True):
    """The whole job: tune, random search with the same rollout budget, validation of both
    against the start (training scenarios, longer horizon), held-out evaluation with the true
    controller; writes gains.json to ``out`` (if given).  Returns the record."""
    t_start = time.perf_counter()
    path, fp0, true_params, info = setup(s, gains)
    s = scaled_settings(s, info)  # the paper's default offsets/horizons carried to this swimmer
    tuner = get_tuner(s, gains, (path, fp0, info))
    cb = tuner.climb
    phi0 = log_gains_from_params(fp0, s)
    theta_init = theta_from_log_gains(phi0, s)
    theta0 = project_theta(theta_init, theta_init, s, cb)
    train = make_scenarios(path, fp0, true_params, info, s.batch, s.seed, s)
    t0 = time.perf_counter()
    theta_t, hist = tune(tuner, theta0, train, progress)
    t_tune = time.perf_counter() - t0
    t0 = time.perf_counter()
    rs_ranked = random_search(tuner, theta0, train, s.steps, s.seed + 1, progress, ranked=True)
    t_rs = time.perf_counter() - t0
    t0 = time.perf_counter()
    # validation: training scenarios + worst-case starts, longer horizon, true controller;
    # each method keeps its best candidate (Adam: iterates by training J; random search:
    # draws by true J) that is no worse than the start (up to VALIDATE_MAX_CHECKS each)
    sets = {"training": train, "stress": make_stress_scenarios(path, fp0, true_params, info, s.batch, s.seed + 20_011, s)}
    adam_ranked = sorted([(h["J"], np.asarray(h["theta"])) for h in hist if math.isfinite(h["J"])], key=lambda x: x[0])
    start = start_late_rms(tuner, phi0, sets)  # evaluated once for both methods
    phi_t, val_t = validate(tuner, phi0, [log_gains_from_theta(th, s) for _, th in adam_ranked], sets,
                            VALIDATE_MAX_CHECKS, start)
    phi_r, val_r = validate(tuner, phi0, [log_gains_from_theta(th, s) for _, th in rs_ranked], sets,
                            VALIDATE_MAX_CHECKS, start)
    theta_t = adam_ranked[val_t["accepted_index"]][1] if val_t["accepted_index"] is not None else theta_init
    theta_r = rs_ranked[val_r["accepted_index"]][1] if val_r["accepted_index"] is not None else theta_init
    val = dict(tuned=val_t, random_search=val_r)
    t_val = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = {"default": [], "tuned": [], "random_search": []}
    for c in range(s.heldout_chunks):
        held = make_scenarios(path, fp0, true_params, info, s.batch, s.seed + 10_007 + c, s)
        for name, ph in (("default", phi0), ("tuned", phi_t), ("random_search", phi_r)):
            res[name].append(tuner.evaluate_shared_log_gains(ph, held))
    t_held = time.perf_counter() - t0

    def cat(name, key):
        return np.concatenate([e[key] for e in res[name]])

    heldout = {}
    for name in res:
        u = s.length_unit_m
        heldout[f"{name}_rms_m"] = pooled_rms(cat(name, "ms"), u)
        heldout[f"{name}_late_rms_m"] = pooled_rms(cat(name, "ms_late"), u)
        heldout[f"{name}_train_window_rms_m"] = pooled_rms(cat(name, "ms_train"), u)
        heldout[f"{name}_worst_late_rms_m"] = float(np.sqrt(np.max(cat(name, "ms_late")))) * u
        heldout[f"{name}_saturated_frac"] = float(np.mean(cat(name, "sat_frac")))
    T_val = tuner.n_eval / 25.0
    heldout.update({
        "scenarios": s.batch * s.heldout_chunks, "seeds": [s.seed + 10_007 + c for c in range(s.heldout_chunks)],
        "rollouts": s.steps * s.batch,
        "validation_rollouts": {k: (1 + len(v["checked"])) * 2 * s.batch for k, v in val.items()},
        "controller": "true (smooth=False)",
        "horizon_s": T_val, "late_from_s": min(int(s.settle_frac * tuner.n_eval), tuner.n_eval - 1) / 25.0,
        "train_window_s": s.horizon_s,
        "rms_definition": "RMS of the true distance sqrt(d_y^2 + d_z^2), pooled over the held-out scenarios and the "
                          f"frames of a {T_val:g} s run (late: t >= late_from_s; train_window: the first "
                          f"{s.horizon_s:g} s; worst_late: the worst scenario's late RMS)",
    })
    lam_default = None if s.synthesis != "paper" and not tune_lam(s) else float(fp0.lam_T_s_per_rad)
    # a rejected result keeps the initial gains exactly (not exp(log(·)): the stall below the
    # path is chaotic, a 1e-16 relative change can decide it)
    g_init = _gains_from_log_gains(phi0, s, None)._replace(
        **{k: float(getattr(fp0.law, k)) for k in ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m")},
        **({"lam_T_s_per_rad": float(fp0.lam_T_s_per_rad)} if tune_lam(s) else {}))
    tuned_gains = _gains_from_log_gains(phi_t, s, None) if val_t["accepted_index"] is not None else g_init
    rs_gains = _gains_from_log_gains(phi_r, s, None) if val_r["accepted_index"] is not None else g_init
    gk = ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m")
    record = dict(
        heldout=heldout, seed=s.seed, preset=s.preset, reference_path=s.path, synthesis=s.synthesis,
        model=s.model_file, parameters=list(theta_names(s)), log_gain_parameters=list(log_gain_names(s)),
        theta_default=[float(x) for x in theta0], theta_tuned=[float(x) for x in theta_t],
        theta_random_search=[float(x) for x in theta_r],
        log_gains_default=[float(x) for x in phi0], log_gains_tuned=[float(x) for x in phi_t],
        default_gains={k: float(getattr(fp0.law, k)) for k in gk},
        random_search_gains={k: float(getattr(rs_gains, k)) for k in gk},
        damping={"default": gains_summary(phi0, s, cb), "tuned": gains_summary(phi_t, s, cb),
                 "random_search": gains_summary(phi_r, s, cb)},
        climb_bound=None if cb is None else dict(cb._asdict(), start_projected=bool(theta0[2] < theta_init[2] - 1e-12)),
        validation=dict(val, horizon_s=T_val, scenario_sets=list(sets)),
        settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in s._asdict().items()},
        rollout=dict(n_frames=tuner.n_frames, substeps=tuner.substeps, dt_s=tuner.rcfg.dt_s,
                     physics_steps=tuner.n_frames * tuner.substeps, checkpoint=tuner.rcfg.checkpoint,
                     eval_frames=tuner.n_eval),
        history=hist,
        wall_s=dict(tune=t_tune, random_search=t_rs, validation=t_val, heldout=t_held,
                    total=time.perf_counter() - t_start),
    )
    if s.tune_angles:
        names = log_gain_names(s)
        record["delta_theta_d_rad"] = float(phi_t[names.index("delta_theta_d_rad")])
        record["delta_theta_i_rad"] = float(phi_t[names.index("delta_theta_i_rad")])
    if lam_default is not None and tuned_gains.lam_T_s_per_rad is None:
        tuned_gains = tuned_gains._replace(lam_T_s_per_rad=lam_default)
    record["gains"] = tuned_gains
    if out is not None:
        d = os.path.dirname(os.path.abspath(out))
        os.makedirs(d, exist_ok=True)
        write_gains(out, tuned_gains, **{k: v for k, v in record.items() if k != "gains"})
    return record


def tune_from_cli_defaults(model=None, preset="shm", path="line", output="gains.json", seed=0, progress=True,
                           steps=None, **overrides):
    """``helixjax tune`` with its defaults (the demo pipeline's entry point); returns the record."""
    s = DEFAULTS._replace(preset=preset, model_file=model, path=path, seed=int(seed),
                          **({} if steps is None else {"steps": int(steps)}), **overrides)
    return run_tune(s, out=output, progress=progress)
