"""``fit_logs(logs, config) -> FitResult``: identify a swimmer model from tracked logs.

Pipeline: checks (the swimmer follows the field) → windows (:mod:`.windows`) → Adam
warm-up and Levenberg–Marquardt (:mod:`.fit`) → noise re-estimate and outlier flags →
LM again → covariance (:mod:`.uncertainty`) → compensation angles at the operating
frequency (:mod:`.compensation`) → model file v1 (:mod:`helixjax.model_file`).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.logs import Log, read_log
from helixjax.model_file import ModelFile, model_from_mobility, read_model
from helixjax.presets import f_step_out_Hz, held_spin_terms
from helixjax.swimmer import BOLTZMANN_J_PER_K, make_swimmer, mobility_at

from . import fit as F
from .compensation import compensation_or_null
from .convergence import verdict
from .initial import field_rotation_at, initial_models
from .parametrization import (HEADLINE_NAMES, BaseModel, base_model, make_parametrization, mobility_from_theta,
                              physical_values,
                              theta_init)
from .uncertainty import correlation, delta_method, identifiability_warnings, theta_covariance
from .windows import build_windows, field_frequency_Hz

__all__ = ["FitConfig", "FitResult", "Start", "fit_logs", "fit_windows_batch", "prepare", "problem_for", "starts_for", "start_from_mobility",
           "check_follows_field", "operating_point", "validate_config"]


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit_logs` (SI units)."""

    window_s: float = 1.0
    dt_max_s: float = 4e-3  # RKMK4 step bound; 4 ms is < 0.15/(m B0 λmax(C)) for shm
    loss: str = "huber"  # 'huber' | 'cauchy' | 'l2'
    robust_k: float = 3.0  # threshold in σ units
    outlier_sigma: float = 6.0
    n_adam: int = 0  # optional Adam warm-up steps (each one Jacobian); the data-driven start does not need them
    adam_lr: float = 2e-3
    max_iter: int = 25
    refine_iter: int = 20  # after the noise re-estimate; precise logs (a few µm) need ~18 (benchmarks/vision_e2e.py)
    full_C: bool = True  # accepted for compatibility: the whole 6×6 mobility is always fitted
    free: tuple = ()
    fit_tracked_offset: bool = True  # fit ℓ (tracked point O_G + ℓ x_B), from meta tracked_point_offset_m or 0
    n_starts: int = 3  # data-driven starts tried in turn (multi-start) until one converges
    max_step: float = 0.5  # LM trust bound |Δθ|∞ in the scaled coordinates
    loss_tol: float = 1e-3  # stop when a step lowers ½χ² by less (first pass: 100×)
    sigma_pos_m: float | None = None  # default: meta 'tracking_noise_position_m' or 50 µm
    sigma_angle_rad: float | None = None  # default: meta 'tracking_noise_angle_rad' or 1°
    estimate_noise: bool = True
    init: object = None  # ModelFile, path to model.json, or None (estimated from the logs, :mod:`.initial`)
    compensation: bool = True
    progress: bool = True
    check_step_out: bool = True


@dataclasses.dataclass
class FitResult:
    values: dict  # physical values (SI) of the fitted parameters
    std: dict  # standard errors (None where not identified)
    names: list  # order of ``correlation``
    correlation: np.ndarray
    warnings: list
    model: ModelFile
    theta: np.ndarray
    theta_cov: np.ndarray
    quality: dict
    excited: list  # names with a finite standard error
    diagnostics: dict = None  # observed vs predicted at the frames used (report figure): t_s, obs, pred, mask, log


def _diagnostics(spec, data, r, fw):
    """Observed and predicted tracked point and angles at the window frames (numpy):
    prediction = observation + r σ (the scaled residuals of the final normal equations)."""
    period = spec.dt_s * spec.substeps
    t = np.asarray(spec.t_start_s)[None, :] + (np.asarray(data.idx0) + np.asarray(data.w)) * period  # (J, N)
    obs = np.concatenate([np.asarray(data.obs_pos), np.asarray(data.obs_ang)])  # (5, J, N)
    sig = np.array([float(data.sigma[0])] * 3 + [float(data.sigma[1])] * 2)
    pred = obs + np.asarray(r) * sig[:, None, None]
    return dict(t_s=t, obs=obs, pred=pred, mask=np.asarray(data.mask) > 0, used=np.asarray(fw) > 0,
                log=np.broadcast_to(np.asarray(spec.log_index)[None, :], t.shape), sigma=sig)


def fitted_initial_pose(spec, data, Z):
    """Each window's fitted start (numpy): tracked point (3, N) (m), axis θd, θi (2, N) and roll
    (N,) (rad) — the reference of :mod:`.windows` moved by the nuisances Z (6, N) — with the
    windows' start times; the Kalman fit starts its filters there (:mod:`.kalman_fit`)."""
    sig = np.asarray(data.sigma)
    return dict(t_start_s=tuple(spec.t_start_s), log_index=tuple(spec.log_index),
                point_m=np.asarray(data.p_ref) + sig[0] * Z[0:3], angles_rad=np.asarray(data.ang_ref) + sig[1] * Z[3:5],
                roll_rad=np.asarray(data.roll_ref) + Z[5])


def _as_logs(logs):
    out = []
    for lg in logs:
        out.append(lg if isinstance(lg, Log) else read_log(lg))
    return out


def _swimmer(M, mu_ref, lg):
    return make_swimmer(M, (0.0, float(lg.meta["magnetic_moment_A_m2"]), 0.0), reference_viscosity_Pa_s=mu_ref,
                        viscosity_Pa_s=float(lg.meta["viscosity_Pa_s"]), net_weight_N=float(lg.meta["net_weight_N"]),
                        validate=False)


def operating_point(logs):
    """(median field frequency (Hz), median |B| (T)) over the frames of all logs."""
    fr, bm = [], []
    for lg in logs:
        f = field_frequency_Hz(lg.field_t_s, lg.field_B_T)
        tm = 0.5 * (lg.field_t_s[1:] + lg.field_t_s[:-1])
        on = np.linalg.norm(lg.field_B_T, axis=1)
        sel = (tm >= lg.t_s[0]) & (tm <= lg.t_s[-1])
        fr.append(f[sel & (on[1:] > 0.01 * on.max())])
        bm.append(on[(lg.field_t_s >= lg.t_s[0]) & (lg.field_t_s <= lg.t_s[-1])])
    return float(np.median(np.concatenate(fr))), float(np.median(np.concatenate(bm)))


def check_follows_field(lg, M, mu_ref, *, name="log"):
    """ValueError when the swimmer of ``lg`` is past step-out for the whole log.

    Two tests (either fails → error): (a) the field frequency exceeds 1.25 × the step-out
    frequency of the initial model at every frame; (b) the observed propulsion along the axis
    (velocity minus the model's sedimentation) is below 40 % of the synchronous prediction
    2πf (D C⁻¹)_xx in ≥ 80 % of the 1 s windows.  The prediction's sign follows the tracked
    axis x against the field's rotation axis n̂ ∝ B × dB/dt: a synchronous swimmer facing along
    n̂ spins about +x_B and propels along +x_B; tail-first along its tracked axis (n̂·x < −½: the
    tracker's head and tail swapped, or a swimmer turned round — at strong rotational diffusion
    it does) it spins and propels the other way, which is synchronous too: warned for some
    windows, an error naming the axis when every window is tail-first (what a tracker that swaps
    head and tail produces; a fit in that reversed frame from a model of the swimmer would start
    from the wrong lever arm) — unless the log's thermal rotational diffusion (meta.json
    ``temperature_K``) turns the axis by ≥ ½ rad within a window, so that the swimmer may
    have turned round before the first one ended (warned then).
    """
    p = _swimmer(M, mu_ref, lg)
    f = field_frequency_Hz(lg.field_t_s, lg.field_B_T)
    tm = 0.5 * (lg.field_t_s[1:] + lg.field_t_s[:-1])
    f_fr = np.interp(lg.t_s, tm, f)
    Bm = np.linalg.norm(lg.field_B_T, axis=1)
    B_fr = np.interp(lg.t_s, lg.field_t_s, Bm)
    fso = np.asarray(f_step_out_Hz(p._replace(), B_fr))
    v = lg.valid
    if np.all(f_fr[v] > 1.25 * fso[v]):
        raise ValueError(
            f"{name}: the field turns at {np.median(f_fr):.3g} Hz, above the step-out frequency "
            f"{np.median(fso):.3g} Hz of the initial model throughout the log: the swimmer is past step-out "
            "(asynchronous) and the synchronous-plant fit would be meaningless; nothing fitted")
    k, apar, _ = (float(v) for v in held_spin_terms(p))  # (D C⁻¹)_xx, a′_∥ at the log's viscosity
    W = float(lg.meta["net_weight_N"])
    rate = float(np.median(np.diff(lg.t_s)))
    per = max(3, int(round(1.0 / rate)))
    om_fr = field_rotation_at(lg, lg.t_s)[0]  # the field's angular velocity at the frames
    n_fr = om_fr / np.maximum(np.linalg.norm(om_fr, axis=1, keepdims=True), 1e-300)  # its unit axis (0: not turning)
    ratios, tail_first = [], 0
    for s in range(0, lg.n_frames - per + 1, per):
        sl = slice(s, s + per)
        ok = lg.valid[sl]
        if ok.sum() < 5:
            continue
        t = lg.t_s[sl][ok]
        vel = np.array([np.polyfit(t, getattr(lg, c)[sl][ok], 1)[0] for c in ("x_m", "y_m", "z_m")])
        td, ti = np.median(np.unwrap(lg.theta_d_rad[sl][ok])), np.median(lg.theta_i_rad[sl][ok])
        x = np.array([np.cos(ti) * np.cos(td), np.cos(ti) * np.sin(td), np.sin(ti)])
        sed_ax = -W * apar * x[2]
        facing = -1.0 if float(np.median(n_fr[sl][ok] @ x)) < -0.5 else 1.0
        vp = 2 * np.pi * float(np.median(f_fr[sl])) * k
        if vp > 0:
            ratios.append((vel @ x - sed_ax) / (facing * vp))
            tail_first += facing < 0
    ratios = np.asarray(ratios)
    where = (f"{name}: the tracked axis points against the field's rotation axis B × dB/dt (the swimmer moves "
             f"tail-first along it) in {tail_first} of {ratios.size} 1 s windows")
    # the transverse rotational diffusion over one window (rad): above ~½ rad a swimmer can turn
    # round before the first window ends, so a log tail-first throughout may be physical
    Mmu = np.asarray(mobility_at(p))
    temperature_K = _meta_number(lg, "temperature_K", 0.0, positive=False, name=name)
    if temperature_K < 0:
        raise ValueError(f"{name}/meta.json, key 'temperature_K': must be a finite number ≥ 0 K; got {temperature_K!r}")
    turn_rad = math.sqrt(2.0 * BOLTZMANN_J_PER_K * temperature_K * max(float(Mmu[4, 4]), float(Mmu[5, 5])) * per * rate)
    if ratios.size >= 3 and tail_first == ratios.size and turn_rad < 0.5:
        raise ValueError(
            f"{where}: the tracker probably reports the axis from tail to head — reverse it (θd + π, −θi) — or the "
            "swimmer swims backwards throughout; nothing fitted")
    if tail_first:
        warnings.warn(f"{where}: the swimmer turned round during the log (or the tracker swapped head and tail "
                      "there); those windows are fitted as tracked", stacklevel=2)
    if ratios.size >= 3 and np.mean(ratios < 0.4) >= 0.8:
        raise ValueError(
            f"{name}: the observed propulsion does not follow the field (median {100 * np.median(ratios):.0f} % of "
            "the synchronous speed 2πf (D C⁻¹)_xx of the initial model): the swimmer is past step-out or not "
            "driven by this field; nothing fitted")
    return float(np.median(fso))


def validate_config(config: FitConfig) -> None:
    """ValueError naming the option for a setting out of its range (before any long computation)."""
    def pos(name, v, opt, allow_none=False):
        if v is None and allow_none:
            return
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{opt} must be a finite number > 0; got {v!r}")

    pos("window_s", config.window_s, "--window-s")
    pos("dt_max_s", config.dt_max_s, "dt_max_s")
    pos("robust_k", config.robust_k, "--robust-k")
    pos("outlier_sigma", config.outlier_sigma, "outlier_sigma")
    pos("sigma_pos_m", config.sigma_pos_m, "--sigma-pos-m", allow_none=True)
    pos("sigma_angle_rad", config.sigma_angle_rad, "--sigma-angle-rad", allow_none=True)
    pos("adam_lr", config.adam_lr, "adam_lr")
    pos("max_step", config.max_step, "max_step")
    pos("loss_tol", config.loss_tol, "loss_tol")
    for name, opt in (("max_iter", "--max-iter"), ("n_adam", "--adam-steps"), ("refine_iter", "refine_iter"),
                      ("n_starts", "n_starts")):
        v = getattr(config, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{opt} must be an integer ≥ 0; got {v!r}")
    if config.loss not in ("huber", "cauchy", "l2"):
        raise ValueError(f"--loss must be 'huber', 'cauchy' or 'l2'; got {config.loss!r}")


def _meta_number(lg, key, default, *, positive=True, name="log"):
    if key not in lg.meta or lg.meta[key] is None:
        return default
    v = lg.meta[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(f"{name}/meta.json, key '{key}': must be a finite number{' > 0' if positive else ''}; "
                         f"got {v!r}")
    return float(v)


def _check_logs(logs):
    """Cross-log checks: the same folder twice (warned), plausible knowns, one tracked point."""
    seen = {}
    for i, lg in enumerate(logs):
        key = str(lg.path.resolve()) if lg.path is not None else None
        if key is not None and key in seen:
            warnings.warn(f"log {lg.path} is given twice (arguments {seen[key] + 1} and {i + 1}): its frames count twice",
                          stacklevel=3)
        seen.setdefault(key, i)
    ells = set()
    for i, lg in enumerate(logs):
        name = str(lg.path or f"log {i}")
        for k in ("tracking_noise_position_m", "tracking_noise_angle_rad"):
            _meta_number(lg, k, None, name=name)
        ells.add(_meta_number(lg, "tracked_point_offset_m", 0.0, positive=False, name=name))
        W = float(lg.meta["net_weight_N"])
        m = float(lg.meta["magnetic_moment_A_m2"])
        Bmax = float(np.max(np.linalg.norm(lg.field_B_T, axis=1)))
        # the weight's torque on a lever of 1 m would exceed the largest magnetic torque 1e6 ×:
        # no swimmer steered by this field can be that heavy (a unit mistake: mg or g for N)
        if abs(W) * 1.0 > 1e6 * m * max(Bmax, 1e-300):
            raise ValueError(f"{name}/meta.json, key 'net_weight_N': {W!r} N is implausible for a swimmer whose "
                             f"magnetic torque is at most m·B = {m * Bmax:.3g} N·m (is it in mN or g?)")
    if len(ells) > 1:
        raise ValueError(f"the logs give different tracked_point_offset_m {sorted(ells)}: fit logs of one tracked "
                         "point together")
    return ells.pop()


def _sigmas(config, logs):
    """(σ_p, σ_θ) to start from, and the stated ones (None where the default is used)."""
    sp_meta = _meta_number(logs[0], "tracking_noise_position_m", None, name=str(logs[0].path or "log 0"))
    sa_meta = _meta_number(logs[0], "tracking_noise_angle_rad", None, name=str(logs[0].path or "log 0"))
    sp = config.sigma_pos_m or sp_meta
    sa = config.sigma_angle_rad or sa_meta
    return (sp or 50e-6, sa or float(np.deg2rad(1.0))), (sp, sa)


class Start(NamedTuple):
    """One starting model: 6×6 mobility at μ_ref, μ_ref, a label, the tracked-offset length scale (m)."""

    mobility: np.ndarray
    reference_viscosity_Pa_s: float
    label: str
    ell_scale_m: float


def start_from_mobility(M, reference_viscosity_Pa_s, label) -> Start:
    """A :class:`Start` at the 6×6 mobility ``M``: the tracked-offset scale is its propulsion
    length per turn 2π|k|, k = (D C⁻¹)_xx (m/rad)."""
    M = np.asarray(M, dtype=float)
    k = float(np.linalg.solve(M[3:, 3:], M[:3, 3:].T).T[0, 0])
    return Start(M, float(reference_viscosity_Pa_s), label, max(abs(2 * math.pi * k), 1e-9))


def starts_for(logs, config: FitConfig, ell0_m=0.0):
    """Starting models: ``config.init`` (one) or the data-driven ones of :mod:`.initial`."""
    if config.init is not None:
        m = config.init if isinstance(config.init, ModelFile) else read_model(config.init)
        return [start_from_mobility(m.mobility, m.reference_viscosity_Pa_s,
                                    f"--init {getattr(m, 'path', None) or 'model'}")]
    out = []
    try:
        ims = initial_models(logs, ell0_m)
    except ValueError as e:
        names = ", ".join(str(lg.path) if lg.path is not None else f"log {i}" for i, lg in enumerate(logs))
        raise ValueError(f"{names}: {e}") from None
    for im in ims:
        k = im.estimates["k_m_per_rad"]
        if any(np.allclose(im.mobility, s.mobility, rtol=1e-9, atol=0.0) for s in out):
            continue  # a duplicate (e.g. the c11/c⊥ variants clipped to the same model): one fit is enough
        out.append(Start(im.mobility, im.reference_viscosity_Pa_s, im.label, max(2 * math.pi * k, 1e-9)))
    return out[: max(1, int(config.n_starts))]


def _dt_max(logs, config, start):
    """Integration step bound: ≤ config.dt_max_s, ≤ 1/(40 f_max) of the field, ≤ 0.15/(m B λmax(C))."""
    fmax = max(float(np.percentile(field_frequency_Hz(lg.field_t_s, lg.field_B_T), 99.5)) for lg in logs)
    M = np.asarray(start.mobility) * start.reference_viscosity_Pa_s
    rate = max(float(lg.meta["magnetic_moment_A_m2"]) * float(np.max(np.linalg.norm(lg.field_B_T, axis=1)))
               * float(np.linalg.eigvalsh(M[3:, 3:]).max()) / float(lg.meta["viscosity_Pa_s"]) for lg in logs)
    dt = min(float(config.dt_max_s), 1.0 / (40.0 * max(fmax, 1e-9)), 0.15 / max(rate, 1e-300))
    # snap the substeps per camera period to a short ladder, so that logs of similar swimmers share
    # one compiled program (the layout is static)
    period = min(float(np.median(np.diff(lg.t_s))) for lg in logs)
    sub = int(math.ceil(period / dt - 1e-9))
    ladder = [1, 2, 3, 4, 6, 9, 12, 16, 24, 32, 48, 64, 96, 128]
    sub = next((x for x in ladder if x >= sub), sub)
    return period / sub


def problem_for(logs, config, start: Start, ell0_m, sigma, dt_max_s):
    """(par, base, data, spec, θ0, Z0, knowns) of one start (windows' roll references use its f_so)."""
    M0, mu_ref = np.asarray(start.mobility), float(start.reference_viscosity_Pa_s)

    def fso(lg):
        B = float(np.median(np.linalg.norm(lg.field_B_T, axis=1)))
        C = M0[3:, 3:] * mu_ref / float(lg.meta["viscosity_Pa_s"])
        a, b, d = C[0, 0], C[0, 2], C[2, 2]
        lam = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
        return lam * float(lg.meta["magnetic_moment_A_m2"]) * B / (2 * math.pi)

    data, spec = build_windows(logs, window_s=config.window_s, dt_max_s=dt_max_s, sigma=sigma, f_so_Hz=fso)
    par = make_parametrization(config.free, fit_offset=config.fit_tracked_offset)
    base = base_model(M0, mu_ref, ell0_m, start.ell_scale_m)
    th0 = jnp.asarray(theta_init(par, base))
    Z0 = jnp.zeros((6, spec.n_windows))
    knowns = tuple(float(logs[0].meta[k]) for k in ("viscosity_Pa_s", "magnetic_moment_A_m2", "net_weight_N"))
    return par, base, data, spec, th0, Z0, knowns


def prepare(logs, config: FitConfig = FitConfig()):
    """Logs → (logs, par, base, data, spec, θ0, Z0, knowns) — the fit's inputs at the first start."""
    logs, ell0, starts, sigma, _, dt = _setup(logs, config)
    return (logs,) + problem_for(logs, config, starts[0], ell0, sigma, dt)


def _setup(logs, config):
    """Checked inputs of a fit: (logs, tracked-offset start, starting models, σ, stated σ, dt)."""
    validate_config(config)
    logs = _as_logs(logs)
    ell0 = _check_logs(logs)
    starts = starts_for(logs, config, ell0)
    if config.check_step_out and config.init is not None:
        for i, lg in enumerate(logs):
            check_follows_field(lg, starts[0].mobility, starts[0].reference_viscosity_Pa_s, name=str(lg.path or f"log {i}"))
    sigma, stated = _sigmas(config, logs)
    dt = _dt_max(logs, config, starts[0])
    return logs, ell0, starts, sigma, stated, dt


def _lm_loop(st, normal, n_iter, bar, tol=1e-9, max_step=0.5, step_tol=1e-5, abs_tol=1e-3):
    """LM iterations; returns (state, iterations, stop reason: 'tol' | 'step' | 'lambda' | 'max_iter').

    Stops when an accepted step lowers the loss by < ``abs_tol`` (the loss is ½χ² in noise
    units: a change of 1e-3 moves the parameters by ≪ 0.1 standard error) or by < ``tol``
    relative, or moves θ by < ``step_tol`` (the coordinates are O(1)), or λ saturates.
    Host numpy only (eager jnp would compile each small operation in a fresh process)."""
    it, reason = 0, "max_iter" if n_iter > 0 else "tol"
    for it in range(1, n_iter + 1):
        prev = np.asarray(st.cost)
        st = F.lm_iterate(st, normal, max_step)
        cost, lam, acc = np.asarray(st.cost), np.asarray(st.lam), np.asarray(st.accepted)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{float(np.max(cost)):.6g}", lam=f"{float(np.max(lam)):.1e}")
        drop = prev - cost
        rel = np.max(np.abs(drop) / np.maximum(np.abs(prev), 1e-300))
        if bool(np.all(acc)) and (float(rel) < tol or float(np.max(drop)) < abs_tol):
            reason = "tol"
            break
        if bool(np.all(lam >= 1e12)):
            reason = "lambda"
            break
        if bool(np.all(acc)) and float(np.max(np.asarray(st.step))) < step_tol:
            reason = "step"
            break
    return st, it, reason


def _fit_core(normal_fn, noise, th, Z, data, config: FitConfig, bar=None):
    """Adam warm-up → LM → noise re-estimate and outlier flags → LM, on one log layout or a
    batch of them (``normal_fn(θ, Z, data, frame_w) -> NormalEq`` decides which).
    Returns (LMState, data with the re-estimated σ, frame weights, outliers, iterations, stop reason)."""
    fw = data.mask
    normal = lambda t, z: normal_fn(t, z, data, fw)  # noqa: E731
    if bar is not None:
        bar.set_description("identify (compiling the Jacobian)")
    ne = normal(th, Z)
    if bar is not None:
        bar.set_description("identify (Adam + LM)")
    if config.n_adam > 0:
        th, Z, ne = F.adam_warmup(th, Z, ne, normal, n_steps=int(config.n_adam), lr=float(config.adam_lr),
                                  callback=None if bar is None else lambda e: (bar.update(1), bar.set_postfix(
                                      loss=f"{float(np.max(e.cost)):.6g}", stage="Adam")))
    # first pass to 0.1 in ½χ² (the refinement after the noise re-estimate finishes the job)
    st, it1, _ = _lm_loop(F.lm_state(th, Z, ne, 1e-2), normal, config.max_iter, bar, max_step=config.max_step,
                          abs_tol=100.0 * float(config.loss_tol))
    sig, Zn, fw, n_out = noise(st.ne.r, st.Z, data.mask, data.sigma, float(config.outlier_sigma),
                               bool(config.estimate_noise))
    data = data._replace(sigma=sig)
    normal = lambda t, z: normal_fn(t, z, data, fw)  # noqa: E731
    st, it2, reason = _lm_loop(F.lm_state(st.theta, Zn, normal(st.theta, Zn), 1e-3), normal, config.refine_iter, bar,
                               max_step=config.max_step, abs_tol=float(config.loss_tol))
    if reason == "max_iter" and config.refine_iter > 0:
        # the refinement is capped short on purpose; it counts as settled when its last steps barely moved
        reason = "tol" if float(np.max(st.step)) < 1e-3 else reason
    return st, data, fw, n_out, it1 + it2, reason


def fit_logs(logs, config: FitConfig = FitConfig()) -> FitResult:
    """Fit the model to ``logs`` (Log objects or folders). See the module docstring.

    Starts: ``config.init``, else the data-driven starting models of :mod:`.initial` (the
    step-out estimate first, then c11/c⊥ = 3 and 9), tried in turn until one converges
    with residuals at the noise level; the best is kept and named in ``quality['start']``."""
    t_wall = time.perf_counter()
    logs, ell0, starts, sigma, stated, dt = _setup(logs, config)
    k, kind = float(config.robust_k), config.loss
    tried = []
    for si, start in enumerate(starts):
        par, base, data, spec, th, Z, knowns = problem_for(logs, config, start, ell0, sigma, dt)
        bar = None
        if config.progress:
            from tqdm.auto import tqdm
            bar = tqdm(total=config.n_adam + config.max_iter + config.refine_iter, leave=False,
                       desc=f"identify start {si + 1}/{len(starts)}")
        normal_fn = lambda t, z, d, w: F.normal_jit(par, spec, t, z, d, base, w, k, kind)  # noqa: E731
        st, data_f, fw, n_out, iters, reason = _fit_core(normal_fn, F.noise_host, th, Z, data, config, bar)
        if bar is not None:
            bar.close()
        sig_est = np.asarray(data_f.sigma)
        v = verdict(par.names, st.theta, th, float(st.cost), reason, sig_est, stated)
        score = float(np.sum((sig_est / np.asarray(sigma)) ** 2))
        tried.append(dict(start=start, problem=(par, base, spec, knowns), st=st, data=data_f, fw=fw, n_out=n_out,
                          iters=iters, verdict=v, score=score, label=start.label))
        if v.converged and score < 2 * 1.4**2:  # converged, both σ within ~1.4× the stated ones: done
            break
    best = min(tried, key=lambda r: (not r["verdict"].converged, r["score"]))
    par, base, spec, knowns = best["problem"]
    res = _finish(par, base, spec, config, logs, knowns, best["st"], best["data"], best["fw"], int(best["n_out"]),
                  best["verdict"])
    starts_report = [dict(start=r["label"], converged=bool(r["verdict"].converged), score=r["score"],
                          iterations=r["iters"]) for r in tried]
    # the start the kept fit's θ is relative to (the Kalman fit re-builds its problem there)
    res.diagnostics["start"] = dict(start=best["start"], ell0_m=float(ell0))
    res.quality.update(iterations=sum(r["iters"] for r in tried), adam_steps=int(config.n_adam),
                       wall_time_s=time.perf_counter() - t_wall, start=best["label"], starts_tried=starts_report)
    res.model.fit.update(iterations=res.quality["iterations"], wall_time_s=res.quality["wall_time_s"],
                         start=best["label"], starts_tried=starts_report)
    return res


PHYS_FD_STEP = 1e-6  # central-difference step of G = ∂values/∂θ (θ is O(1); the map is smooth)


def _physical_and_jacobian(par, theta, base, knowns, with_mobility=False):
    """(names, physical values (n,), G = ∂values/∂θ (n, n_θ)[, 6×6 mobility]) on the host:
    numpy evaluations of :func:`physical_values` (a few 6×6 products each), G by central
    differences (error ~1e-10 relative) — a compiled jacfwd of this small map cost ~1.3 s of
    compile in every fresh process."""
    bnp = BaseModel(*(np.asarray(a, dtype=float) for a in base))
    kn = tuple(float(k) for k in knowns)
    th = np.asarray(theta, dtype=float)

    def vec(t):
        return np.array([float(x) for x in physical_values(par, t, bnp, kn, xp=np).values()])

    names = list(physical_values(par, th, bnp, kn, xp=np))
    v = vec(th)
    h = PHYS_FD_STEP
    G = np.stack([(vec(th + h * e) - vec(th - h * e)) / (2 * h) for e in np.eye(th.size)], axis=1)
    out = (names, v, G)
    return out + (mobility_from_theta(par, th, bnp, xp=np),) if with_mobility else out


def _theta_information(par, spec, ne: F.NormalEq, fw):
    """(S, s², Σ_θ, identified mask, eigenvalues) of one log's final normal equations: S the
    Schur complement (nuisances eliminated), s² = ΣWr²/(n_r − n_θ − 6 n_windows)."""
    S, _ = F.schur(np.asarray(ne.Hgg), np.asarray(ne.Hgz), np.asarray(ne.Hzz), np)
    n_r = int(5 * np.asarray(fw).sum())
    s2 = float(np.sum(np.asarray(ne.W) * np.asarray(ne.r) ** 2) / max(n_r - par.n - 6 * spec.n_windows, 1))
    cov, ident, ev = theta_covariance(S, s2)
    return S, s2, cov, ident, ev


COMPENSATION_DIRECTIONS = 8  # leading eigen-directions of Σ_θ for the compensation angles' delta method


def _leading_directions(cov, ident, m):
    """(n_θ, m') orthonormal: the m leading eigenvectors of Σ_θ over the identified coordinates."""
    idx = np.flatnonzero(ident)
    if idx.size == 0:
        return np.eye(cov.shape[0])[:, :1]
    ev, V = np.linalg.eigh(0.5 * (cov[np.ix_(idx, idx)] + cov[np.ix_(idx, idx)].T))
    top = V[:, np.argsort(ev)[::-1][: min(m, idx.size)]]
    U = np.zeros((cov.shape[0], top.shape[1]))
    U[idx] = top
    return U


def angles_and_errors(par, theta, base, knowns, config, spec, logs, cov, ident, names, vals, G, warnings):
    """The compensation angles (δθi, δθd, or null where the swimmer cannot hold altitude) at the
    logs' operating point appended to ``names``/``vals`` (in place) and the standard errors of
    every physical value by the delta method through its Jacobian ``G`` (NaN where not excited).
    Shared by the shooting fit and the Kalman fit; returns ``(names, comp, cv, std_arr, std)``."""
    f_op, B0 = operating_point(logs)
    comp = None
    names = list(names)
    if config.compensation:
        comp = compensation_or_null(par, theta, base, knowns, f_op, B0, dt_max_s=min(config.dt_max_s, spec.dt_s),
                                    directions=_leading_directions(cov, ident, COMPENSATION_DIRECTIONS))
        if comp["warning"]:
            warnings.append(comp["warning"])
        names += ["delta_theta_d_rad", "delta_theta_i_rad"]  # the order of comp["delta"] and of the core
        if comp["delta"] is not None:
            vals["delta_theta_d_rad"], vals["delta_theta_i_rad"] = comp["delta"]
            G = np.concatenate([G, comp["G"]])
        else:
            vals["delta_theta_i_rad"] = vals["delta_theta_d_rad"] = None
            G = np.concatenate([G, np.full((2, G.shape[1]), np.nan)])
    cv = delta_method(np.nan_to_num(G), cov, ident)
    std_arr = np.sqrt(np.clip(np.diag(cv), 0, None))
    std_arr[~np.isfinite(np.diag(cv))] = np.nan
    std_arr[~np.all(np.isfinite(G), axis=1)] = np.nan
    if "C22" in names:  # L₅₅ is held: c22 is never excited (its other terms are c12's and c23's)
        std_arr[names.index("C22")] = np.nan
    std = {n: (None if not np.isfinite(s) else float(s)) for n, s in zip(names, std_arr)}
    return names, comp, cv, std_arr, std


def _finish(par, base, spec, config, logs, knowns, st, data, fw, n_out, verdict_=None):
    _, s2, cov, ident, ev = _theta_information(par, spec, st.ne, fw)
    fw = np.asarray(fw)
    r = np.asarray(st.ne.r)
    theta = np.asarray(st.theta)
    names, v, G, M = _physical_and_jacobian(par, theta, base, knowns, with_mobility=True)
    vals = dict(zip(names, (float(x) for x in v)))
    warnings = []
    if verdict_ is not None and not verdict_.converged:
        warnings.append(verdict_.message)
    f_op, B0 = operating_point(logs)
    names, comp, cv, std_arr, std = angles_and_errors(par, theta, base, knowns, config, spec, logs, cov, ident, names,
                                                      vals, G, warnings)
    corr = correlation(cv)
    head = [i for i, n in enumerate(names)
            if n in HEADLINE_NAMES or n == "C22" or (n.startswith("delta_") and vals.get(n) is not None)]
    warnings += identifiability_warnings([names[i] for i in head], [vals[names[i]] for i in head], std_arr[head],
                                         corr[np.ix_(head, head)], free=par.free)
    wmask = fw[None] * np.ones_like(r)
    sig = np.asarray(data.sigma)  # host copy: indexing the device array compiles a slice per index
    rp = r[:3] * float(sig[0])
    ra = r[3:] * float(sig[1])
    converged = True if verdict_ is None else bool(verdict_.converged)
    quality = dict(
        converged=converged, stop=None if verdict_ is None else verdict_.stop,
        rms_position_m=float(np.sqrt(np.sum(rp**2 * wmask[:3]) / max(wmask[:3].sum(), 1))),
        rms_angle_rad=float(np.sqrt(np.sum(ra**2 * wmask[3:]) / max(wmask[3:].sum(), 1))),
        residual_variance=s2, final_loss=float(st.cost), n_windows=spec.n_windows, n_logs=len(logs),
        n_frames_used=int(fw.sum()), outliers_flagged=int(n_out), window_s=config.window_s, dt_s=spec.dt_s,
        sigma_position_m=float(sig[0]), sigma_angle_rad=float(sig[1]), loss=config.loss,
        robust_k=config.robust_k, information_eigenvalues=[float(e) for e in ev],
        operating_B0_T=B0, min_hold_frequency_Hz=None if comp is None else comp["min_hold_frequency_Hz"],
        step_out_Hz=None if comp is None else comp["step_out_Hz"],
        held_at_initial=["C22"], parametrization="cholesky-6x6 (identify/parametrization.py)")
    M = 0.5 * (M + M.T)
    mom = vals.get("magnetic_moment_A_m2", knowns[1])
    excited = [n for n in names if std[n] is not None]
    model = model_from_mobility(
        M, reference_viscosity_Pa_s=float(base.reference_viscosity_Pa_s), magnetic_moment_A_m2=float(mom),
        delta_theta_i_rad=vals.get("delta_theta_i_rad"), delta_theta_d_rad=vals.get("delta_theta_d_rad"),
        operating_frequency_Hz=f_op, std={n: std[n] for n in names}, fitted=names,
        fit=dict(quality, values={n: vals[n] for n in names}, warnings=list(warnings), excited=excited,
                 correlation_names=names, correlation=[[None if not np.isfinite(c) else float(c) for c in row] for row in corr],
                 logs=[str(lg.path) if lg.path is not None else None for lg in logs]), validate=False)
    diag = _diagnostics(spec, data, r, fw)
    diag["initial_pose"] = fitted_initial_pose(spec, data, np.asarray(st.Z))
    return FitResult(vals, std, names, corr, warnings, model, theta, cov, quality, excited, diag)


def fit_windows_batch(datas, par, base, spec, th0, Z0, config: FitConfig = FitConfig(), *, return_poses=False):
    """Fit a batch of logs of identical window layout in one vmapped, compiled run.

    ``datas`` — a WindowData whose leaves carry a leading batch axis (B, ...).  Returns
    (θ (B, n_θ), standard errors of θ (B, n_θ), identified mask (n_θ,), S (B, n_θ, n_θ)), and with
    ``return_poses`` the fitted window starts (:func:`fitted_initial_pose`'s arrays with a leading
    B axis: point_m, angles_rad, roll_rad).  The iterations stop when every log has converged; no
    compensation angles.
    """
    k, kind = float(config.robust_k), config.loss
    B = datas.mask.shape[0]
    th = jnp.broadcast_to(th0, (B,) + th0.shape)
    Z = jnp.broadcast_to(Z0, (B,) + Z0.shape)
    normal_fn = lambda t, z, d, w: F.normal_batch(par, spec, t, z, d, base, w, k, kind)  # noqa: E731
    st, datas, fw, _, _, _ = _fit_core(normal_fn, F.noise_batch, th, Z, datas, config)
    out_std, Ss, ident = [], [], None
    for b in range(B):
        S, _, cov, ident, _ = _theta_information(par, spec, F.NormalEq(*(a[b] for a in st.ne)), fw[b])
        out_std.append(np.sqrt(np.diag(cov)))
        Ss.append(S)
    out = (np.asarray(st.theta), np.asarray(out_std), ident, np.asarray(Ss))
    if return_poses:
        poses = [fitted_initial_pose(spec, jax.tree_util.tree_map(lambda a: a[b], datas), np.asarray(st.Z[b]))
                 for b in range(B)]
        out += ({k_: np.stack([pz[k_] for pz in poses]) for k_ in ("point_m", "angles_rad", "roll_rad")},)
    return out
