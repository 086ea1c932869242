"""``fit_logs(logs, config) -> FitResult``: identify a swimmer model from tracked logs.

Pipeline: checks (the swimmer follows the field) → windows (:mod:`.windows`) → Adam
warm-up and Levenberg–Marquardt (:mod:`.fit`) → noise re-estimate and outlier flags →
LM again → covariance (:mod:`.uncertainty`) → compensation angles at the operating
frequency (:mod:`.compensation`) → model file v1 (:mod:`helixjax.model_file`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.logs import Log, read_log
from helixjax.model_file import ModelFile, model_from_mobility, read_model
from helixjax.presets import f_step_out_Hz, preset
from helixjax.swimmer import make_swimmer

from . import fit as F
from .compensation import compensation_angles
from .parametrization import base_model, make_parametrization, mobility_from_theta, physical_values, theta_init
from .uncertainty import correlation, delta_method, identifiability_warnings, theta_covariance
from .windows import build_windows, field_frequency_Hz

__all__ = ["FitConfig", "FitResult", "fit_logs", "fit_windows_batch", "prepare", "check_follows_field",
           "operating_point"]


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit_logs` (SI units)."""

    window_s: float = 1.0
    dt_max_s: float = 4e-3  # RKMK4 step bound; 4 ms is < 0.15/(m B0 λmax(C)) for shm
    loss: str = "huber"  # 'huber' | 'cauchy' | 'l2'
    robust_k: float = 3.0  # threshold in σ units
    outlier_sigma: float = 6.0
    n_adam: int = 5  # Adam warm-up steps (each one Jacobian of the normal equations)
    adam_lr: float = 2e-3
    max_iter: int = 25
    refine_iter: int = 8
    full_C: bool = False
    free: tuple = ()
    sigma_pos_m: float | None = None  # default: meta 'tracking_noise_position_m' or 50 µm
    sigma_angle_rad: float | None = None  # default: meta 'tracking_noise_angle_rad' or 1°
    estimate_noise: bool = True
    init: object = None  # ModelFile, path to model.json, or None (shm preset)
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


def _as_logs(logs):
    out = []
    for lg in logs:
        out.append(lg if isinstance(lg, Log) else read_log(lg))
    return out


def _init_mobility(init):
    if init is None:
        p, info = preset("shm")
        return np.asarray(p.mobility_ref), float(info.reference_viscosity_Pa_s), "shm preset"
    m = init if isinstance(init, ModelFile) else read_model(init)
    return np.asarray(m.mobility), float(m.reference_viscosity_Pa_s), str(getattr(m, "path", None) or "model")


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
    2πf (D C⁻¹)_xx in ≥ 80 % of the 1 s windows.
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
    Mm = np.asarray(M) * mu_ref / float(lg.meta["viscosity_Pa_s"])
    A, D, C = Mm[:3, :3], Mm[:3, 3:], Mm[3:, 3:]
    k = (D @ np.linalg.inv(C))[0, 0]
    Ap = A - D @ np.linalg.solve(C, D.T)
    apar = Ap[0, 0]
    W = float(lg.meta["net_weight_N"])
    rate = float(np.median(np.diff(lg.t_s)))
    per = max(3, int(round(1.0 / rate)))
    ratios = []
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
        vp = 2 * np.pi * float(np.median(f_fr[sl])) * k
        if vp > 0:
            ratios.append((vel @ x - sed_ax) / vp)
    ratios = np.asarray(ratios)
    if ratios.size >= 3 and np.mean(ratios < 0.4) >= 0.8:
        raise ValueError(
            f"{name}: the observed propulsion does not follow the field (median {100 * np.median(ratios):.0f} % of "
            "the synchronous speed 2πf (D C⁻¹)_xx of the initial model): the swimmer is past step-out or not "
            "driven by this field; nothing fitted")
    return float(np.median(fso))


def prepare(logs, config: FitConfig = FitConfig()):
    """Logs → (par, base, data, spec, θ0, Z0, knowns) — the fit's inputs."""
    logs = _as_logs(logs)
    M0, mu_ref, _ = _init_mobility(config.init)
    if config.check_step_out:
        for i, lg in enumerate(logs):
            check_follows_field(lg, M0, mu_ref, name=str(lg.path or f"log {i}"))
    sp = config.sigma_pos_m or float(logs[0].meta.get("tracking_noise_position_m", 50e-6))
    sa = config.sigma_angle_rad or float(logs[0].meta.get("tracking_noise_angle_rad", np.deg2rad(1.0)))

    def fso(lg):
        B = float(np.median(np.linalg.norm(lg.field_B_T, axis=1)))
        return float(f_step_out_Hz(_swimmer(M0, mu_ref, lg), B))

    data, spec = build_windows(logs, window_s=config.window_s, dt_max_s=config.dt_max_s, sigma=(sp, sa), f_so_Hz=fso)
    par = make_parametrization(config.full_C, config.free)
    base = base_model(M0, mu_ref)
    th0 = jnp.asarray(theta_init(par, base))
    Z0 = jnp.zeros((6, spec.n_windows))
    knowns = tuple(float(logs[0].meta[k]) for k in ("viscosity_Pa_s", "magnetic_moment_A_m2", "net_weight_N"))
    return logs, par, base, data, spec, th0, Z0, knowns


def _lm_loop(st, normal, n_iter, bar, tol=1e-10):
    it = 0
    for it in range(1, n_iter + 1):
        prev = st.cost
        st = F.lm_iterate(st, normal)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{float(jnp.max(st.cost)):.6g}", lam=f"{float(jnp.max(st.lam)):.1e}")
        rel = jnp.max(jnp.abs(prev - st.cost) / jnp.maximum(jnp.abs(prev), 1e-300))
        if bool(jnp.all(st.accepted)) and float(rel) < tol or bool(jnp.all(st.lam >= 1e12)):
            break
        if bool(jnp.all(st.accepted)) and float(jnp.max(st.step)) < 1e-9:
            break
    return st, it


def _fit_core(normal_fn, noise, th, Z, data, config: FitConfig, bar=None):
    """Adam warm-up → LM → noise re-estimate and outlier flags → LM, on one log layout or a
    batch of them (``normal_fn(θ, Z, data, frame_w) -> NormalEq`` decides which).
    Returns (LMState, data with the re-estimated σ, frame weights, outliers, iterations)."""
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
    st, it1 = _lm_loop(F.lm_state(th, Z, ne, 1e-2), normal, config.max_iter, bar)
    sig, Zn, fw, n_out = noise(st.ne.r, st.Z, data.mask, data.sigma, float(config.outlier_sigma),
                               bool(config.estimate_noise))
    data = data._replace(sigma=sig)
    normal = lambda t, z: normal_fn(t, z, data, fw)  # noqa: E731
    st, it2 = _lm_loop(F.lm_state(st.theta, Zn, normal(st.theta, Zn), 1e-3), normal, config.refine_iter, bar)
    return st, data, fw, n_out, it1 + it2


def fit_logs(logs, config: FitConfig = FitConfig()) -> FitResult:
    """Fit the model to ``logs`` (Log objects or folders). See the module docstring."""
    t_wall = time.perf_counter()
    logs, par, base, data, spec, th, Z, knowns = prepare(logs, config)
    k, kind = float(config.robust_k), config.loss
    bar = None
    if config.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=config.n_adam + config.max_iter + config.refine_iter, desc="identify", leave=False)
    normal_fn = lambda t, z, d, w: F.normal_jit(par, spec, t, z, d, base, w, k, kind)  # noqa: E731
    st, data, fw, n_out, iters = _fit_core(normal_fn, F.noise_jit, th, Z, data, config, bar)
    if bar is not None:
        bar.close()
    res = _finish(par, base, spec, config, logs, knowns, st, data, fw, int(n_out))
    res.quality.update(iterations=iters, adam_steps=int(config.n_adam), wall_time_s=time.perf_counter() - t_wall)
    res.model.fit.update(iterations=iters, wall_time_s=res.quality["wall_time_s"])
    return res


_PHYS_CACHE = {}


def _physical_and_jacobian(par, theta, base, knowns):
    """(names, physical values (n,), G = ∂values/∂θ (n, n_θ)) in one compiled call (eager
    jnp would compile every primitive separately: seconds in a fresh process)."""
    names = []  # insertion order of physical_values (a returned dict would come back key-sorted)
    jax.eval_shape(lambda t: names.extend(physical_values(par, t, base, knowns)) or 0.0, jnp.asarray(theta))
    if par not in _PHYS_CACHE:
        def f(t, base, kn):
            vec = lambda u: jnp.stack(list(physical_values(par, u, base, kn).values()))  # noqa: E731
            return vec(t), jax.jacfwd(vec)(t)

        _PHYS_CACHE[par] = jax.jit(f)
    v, G = _PHYS_CACHE[par](jnp.asarray(theta), base, tuple(jnp.asarray(float(k)) for k in knowns))
    return names, np.asarray(v), np.asarray(G)


def _theta_information(par, spec, ne: F.NormalEq, fw):
    """(S, s², Σ_θ, identified mask, eigenvalues) of one log's final normal equations: S the
    Schur complement (nuisances eliminated), s² = ΣWr²/(n_r − n_θ − 6 n_windows)."""
    S, _ = F.schur(np.asarray(ne.Hgg), np.asarray(ne.Hgz), np.asarray(ne.Hzz), np)
    n_r = int(5 * np.asarray(fw).sum())
    s2 = float(np.sum(np.asarray(ne.W) * np.asarray(ne.r) ** 2) / max(n_r - par.n - 6 * spec.n_windows, 1))
    cov, ident, ev = theta_covariance(S, s2)
    return S, s2, cov, ident, ev


def _finish(par, base, spec, config, logs, knowns, st, data, fw, n_out):
    _, s2, cov, ident, ev = _theta_information(par, spec, st.ne, fw)
    fw = np.asarray(fw)
    r = np.asarray(st.ne.r)
    theta = np.asarray(st.theta)
    names, v, G = _physical_and_jacobian(par, theta, base, knowns)
    vals = dict(zip(names, (float(x) for x in v)))
    warnings = []
    f_op, B0 = operating_point(logs)
    if config.compensation:
        d, Gd, th_h, note = compensation_angles(par, jnp.asarray(theta), base, knowns, f_op, B0, dt_max_s=config.dt_max_s)
        if note:
            warnings.append(note)
        vals["delta_theta_i_rad"], vals["delta_theta_d_rad"] = float(d[0]), float(d[1])
        names += ["delta_theta_i_rad", "delta_theta_d_rad"]
        G = np.concatenate([G, Gd])
    cv = delta_method(G, cov, ident)
    std_arr = np.sqrt(np.clip(np.diag(cv), 0, None))
    std_arr[~np.isfinite(np.diag(cv))] = np.nan
    std = {n: (None if not np.isfinite(s) else float(s)) for n, s in zip(names, std_arr)}
    corr = correlation(cv)
    warnings += identifiability_warnings(names, [vals[n] for n in names], std_arr, corr, free=par.free)
    wmask = fw[None] * np.ones_like(r)
    rp = r[:3] * float(data.sigma[0])
    ra = r[3:] * float(data.sigma[1])
    quality = dict(
        rms_position_m=float(np.sqrt(np.sum(rp**2 * wmask[:3]) / max(wmask[:3].sum(), 1))),
        rms_angle_rad=float(np.sqrt(np.sum(ra**2 * wmask[3:]) / max(wmask[3:].sum(), 1))),
        residual_variance=s2, final_loss=float(st.cost), n_windows=spec.n_windows, n_logs=len(logs),
        n_frames_used=int(fw.sum()), outliers_flagged=int(n_out), window_s=config.window_s, dt_s=spec.dt_s,
        sigma_position_m=float(data.sigma[0]), sigma_angle_rad=float(data.sigma[1]), loss=config.loss,
        robust_k=config.robust_k, information_eigenvalues=[float(e) for e in ev],
        operating_B0_T=B0)
    M = np.asarray(mobility_from_theta(par, jnp.asarray(theta), base))
    M = 0.5 * (M + M.T)
    mom = vals.get("magnetic_moment_A_m2", knowns[1])
    excited = [n for n in names if std[n] is not None]
    model = model_from_mobility(
        M, reference_viscosity_Pa_s=float(base.reference_viscosity_Pa_s), magnetic_moment_A_m2=float(mom),
        delta_theta_i_rad=vals.get("delta_theta_i_rad", 0.0), delta_theta_d_rad=vals.get("delta_theta_d_rad", 0.0),
        operating_frequency_Hz=f_op, std={n: std[n] for n in names}, fitted=names,
        fit=dict(quality, values={n: vals[n] for n in names}, warnings=list(warnings), excited=excited,
                 correlation_names=names, correlation=[[None if not np.isfinite(c) else float(c) for c in row] for row in corr],
                 logs=[str(lg.path) if lg.path is not None else None for lg in logs]))
    return FitResult(vals, std, names, corr, warnings, model, theta, cov, quality, excited)


def fit_windows_batch(datas, par, base, spec, th0, Z0, config: FitConfig = FitConfig()):
    """Fit a batch of logs of identical window layout in one vmapped, compiled run.

    ``datas`` — a WindowData whose leaves carry a leading batch axis (B, ...).  Returns
    (θ (B, n_θ), standard errors of θ (B, n_θ), identified mask (n_θ,), S (B, n_θ, n_θ)).
    The iterations stop when every log has converged; no compensation angles.
    """
    k, kind = float(config.robust_k), config.loss
    B = datas.mask.shape[0]
    th = jnp.broadcast_to(th0, (B,) + th0.shape)
    Z = jnp.broadcast_to(Z0, (B,) + Z0.shape)
    normal_fn = lambda t, z, d, w: F.normal_batch(par, spec, t, z, d, base, w, k, kind)  # noqa: E731
    st, datas, fw, _, _ = _fit_core(normal_fn, F.noise_batch, th, Z, datas, config)
    out_std, Ss, ident = [], [], None
    for b in range(B):
        S, _, cov, ident, _ = _theta_information(par, spec, F.NormalEq(*(a[b] for a in st.ne)), fw[b])
        out_std.append(np.sqrt(np.diag(cov)))
        Ss.append(S)
    return np.asarray(st.theta), np.asarray(out_std), ident, np.asarray(Ss)
