"""Maximum-likelihood fit under thermal noise: minimise the Kalman-filter NLL of :mod:`.kalman`.

``fit_kalman(logs, config)``:

1. the multiple-shooting fit (:func:`.api.fit_logs`, from the default data-driven start or
   ``config.init``) gives the starting model — the shooting estimate is consistent (the
   Brownian kicks have zero mean), only its error bars are not;
2. the filter NLL (:func:`.kalman.kalman_nll`, windows of ``config.window_s``, tracking noise
   σ_p, σ_θ from meta.json or the options — not re-estimated from residuals: the filter
   separates them from the diffusion — and the temperature from meta.json ``temperature_K``,
   else 293.15 K, or fitted with ``fit_temperature``) is minimised over θ (the same
   parametrisation, :mod:`.parametrization`, re-based at the shooting estimate so θ = 0 is it)
   by damped quasi-Newton steps (the exact Hessian ``jax.hessian`` at the start, BFGS updates
   after each accepted step, a bounded step |Δθ|∞ ≤ 0.5, Levenberg damping on rejection);
3. standard errors: Σ_θ = H⁻¹, the inverse observed information (Hessian of the NLL) at the
   optimum, over the identified coordinates (:func:`.uncertainty.theta_covariance`, s² = 1:
   the NLL is a proper likelihood); physical values by the delta method (G = ∂v/∂θ).

The result is a :class:`.api.FitResult` whose ``model`` is model format v1 with
``fit.estimator = "kalman"`` and the filter's figures (``nll``, ``nll_shooting_start``, the
temperature used, iterations), the compensation angles recomputed at the filter's estimate.
"""

from __future__ import annotations

import math
import time

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.compile_options import jit_fast_compile
from helixjax.model_file import model_from_mobility
from helixjax.swimmer import BOLTZMANN_J_PER_K

from . import api
from .kalman import KalmanConfig, check_uniform, kalman_nll
from .parametrization import mobility_from_theta
from .uncertainty import correlation, identifiability_warnings, theta_covariance

__all__ = ["fit_kalman", "fit_kalman_batch", "log_temperatures", "diffusion_ratio", "choose_estimator", "DEFAULT_TEMPERATURE_K"]

DEFAULT_TEMPERATURE_K = 293.15


def log_temperatures(logs):
    """Temperature (K) of each log: meta.json ``temperature_K`` (finite, ≥ 0), else 293.15 K."""
    out = []
    for i, lg in enumerate(logs):
        v = lg.meta.get("temperature_K", None)
        if v is None:
            out.append(DEFAULT_TEMPERATURE_K)
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{lg.path or f'log {i}'}/meta.json, key 'temperature_K': must be a finite number ≥ 0 K; "
                             f"got {v!r}")
        out.append(float(v))
    return out


def diffusion_ratio(mobility_ref, reference_viscosity_Pa_s, log, window_s, sigma):
    """Largest ratio (Brownian spread over one window) / (measurement noise) of a log:
    max(√(2 k_B T a_max τ) / σ_p, √(2 k_B T c⊥ τ) / σ_θ), a_max the largest eigenvalue of A,
    c⊥ = c33 (transverse rotation, the one the cameras see), τ = ``window_s``, M at the log's μ."""
    M = np.asarray(mobility_ref) * float(reference_viscosity_Pa_s) / float(log.meta["viscosity_Pa_s"])
    T = log_temperatures([log])[0]
    kT = BOLTZMANN_J_PER_K * T
    a = float(np.linalg.eigvalsh(0.5 * (M[:3, :3] + M[:3, :3].T)).max())
    c = float(M[5, 5])
    return max(math.sqrt(2 * kT * a * window_s) / sigma[0], math.sqrt(2 * kT * c * window_s) / sigma[1])


def choose_estimator(result, logs, config, threshold=0.3):
    """'kalman' when the thermal spread over one window reaches ``threshold`` × the tracking noise
    (:func:`diffusion_ratio` at the shooting estimate), else 'shooting'.  At 0.3 the process noise
    adds ≥ 9 % to the per-frame variance (0.3²) and correlates the residuals along the window,
    which the shooting fit's independent-residual error bars ignore."""
    _, (sp, sa) = api._sigmas(config, logs)
    sig = (sp or 50e-6, sa or float(np.deg2rad(1.0)))
    M = np.asarray(result.model.mobility)
    r = max(diffusion_ratio(M, result.model.reference_viscosity_Pa_s, lg, config.window_s, sig) for lg in logs)
    return ("kalman" if r >= threshold else "shooting"), r


_NLL_CACHE = {}


def _programs(par, spec, kcfg):
    key = (par, spec, kcfg)
    if key not in _NLL_CACHE:
        def f(u, data, base, T):
            return kalman_nll(par, spec, u[:-1], data, base, T, u[-1], kcfg)

        _NLL_CACHE[key] = (jit_fast_compile(f), jit_fast_compile(jax.value_and_grad(f)), jit_fast_compile(jax.hessian(f)))
    return _NLL_CACHE[key]


def _newton(u0, vg, hess, data, base, T, free, max_iter, max_step, tol, bar):
    """Damped quasi-Newton on the NLL: the exact Hessian at the start, BFGS updates after each
    accepted step (a Hessian costs ~n gradients), Levenberg damping on rejection; the exact
    Hessian again at the end (for the standard errors)."""
    m = free.astype(float)
    u = np.asarray(u0, dtype=float)
    v, g = (np.asarray(a) for a in vg(jnp.asarray(u), data, base, T))
    g = g * m
    H = np.asarray(hess(jnp.asarray(u), data, base, T))
    H = 0.5 * (H + H.T) * m[:, None] * m[None, :] + np.diag(1.0 - m)
    lam, it, reason, drop, step = 1e-3, 0, "max_iter", np.inf, np.zeros_like(u)
    for it in range(1, max_iter + 1):
        d = np.abs(np.diag(H)) + 1e-12 * np.abs(np.diag(H)).max()
        accepted = False
        for _ in range(10):
            try:
                step = -np.linalg.solve(H + lam * np.diag(d), g) * m
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            step *= min(1.0, max_step / max(np.max(np.abs(step)), 1e-300))
            v1, g1 = (np.asarray(a) for a in vg(jnp.asarray(u + step), data, base, T))
            g1 = g1 * m
            if np.isfinite(v1) and v1 <= v:
                drop = float(v - v1)
                yv = g1 - g
                sy = float(step @ yv)
                if sy > 1e-12 * float(np.linalg.norm(step) * np.linalg.norm(yv)):  # BFGS update, kept SPD
                    Hs = H @ step
                    H = H - np.outer(Hs, Hs) / float(step @ Hs) + np.outer(yv, yv) / sy
                u, v, g = u + step, v1, g1
                lam = max(lam / 10.0, 1e-9)
                accepted = True
                break
            lam *= 10.0
        if bar is not None:
            bar.update(1)
            bar.set_postfix(nll=f"{float(v):.6g}", lam=f"{lam:.1e}")
        if not accepted:
            reason = "lambda"
            break
        if drop < tol or float(np.max(np.abs(step))) < 1e-6:
            reason = "tol"
            break
    H = np.asarray(hess(jnp.asarray(u), data, base, T))
    return u, float(v), g, 0.5 * (H + H.T), it, reason


def fit_kalman(logs, config: api.FitConfig = api.FitConfig(), *, start=None, fit_temperature=False,
               kalman_config: KalmanConfig = KalmanConfig(), max_iter=30, tol=1e-3) -> api.FitResult:
    """Kalman-filter maximum-likelihood fit (module docstring).  ``start`` — a shooting
    :class:`.api.FitResult` to start from (default: run :func:`.api.fit_logs`)."""
    t_wall = time.perf_counter()
    if start is None:
        start = api.fit_logs(logs, config)
    logs, ell0, starts, sigma, stated, dt = api._setup(logs, config)
    M0 = np.asarray(start.model.mobility, dtype=float)
    mu_ref = float(start.model.reference_viscosity_Pa_s)
    ell_fit = float(start.values.get("tracked_point_offset_m", ell0))
    k = float(np.linalg.solve(M0[3:, 3:], M0[:3, 3:].T).T[0, 0])
    st = api.Start(M0, mu_ref, "shooting fit", max(abs(2 * math.pi * k), 1e-9))
    sig = tuple(s if s is not None else d for s, d in zip(stated, sigma))
    par, base, data, spec, th0, _, knowns = api.problem_for(logs, config, st, ell_fit, sig, dt)
    check_uniform(data)
    temps = np.asarray(log_temperatures(logs))
    T = jnp.asarray(temps[np.asarray(spec.log_index)])
    f, vg, hess = _programs(par, spec, kalman_config)
    u0 = np.concatenate([np.zeros(par.n), [0.0]])
    free = np.ones(par.n + 1, bool)
    free[-1] = bool(fit_temperature)
    bar = None
    if config.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=max_iter, leave=False, desc="identify (Kalman filter NLL, Newton)")
    nll0 = float(f(jnp.asarray(u0), data, base, T))
    u, nll, g, H, iters, reason = _newton(u0, vg, hess, data, base, T, free, max_iter, float(config.max_step), tol, bar)
    if bar is not None:
        bar.close()
    idx = np.flatnonzero(free)
    cov_f, ident_f, ev = theta_covariance(H[np.ix_(idx, idx)], 1.0)
    theta = u[: par.n]
    cov = cov_f[: par.n, : par.n] if fit_temperature else cov_f
    ident = ident_f[: par.n]
    names, v, G = api._physical_and_jacobian(par, theta, base, knowns)
    vals = dict(zip(names, (float(x) for x in v)))
    f_op, B0 = api.operating_point(logs)
    warnings = []
    names, comp, cv, std_arr, std = api.angles_and_errors(par, theta, base, knowns, config, spec, logs, cov, ident,
                                                          names, vals, G, warnings)
    corr = correlation(cv)
    head = [i for i, n in enumerate(names) if n in ("C11", "C13", "C33", "D11", "A11", "A22_A33", "lever_arm_m")]
    warnings += identifiability_warnings([names[i] for i in head], [vals[names[i]] for i in head], std_arr[head],
                                         corr[np.ix_(head, head)], free=par.free)
    T_used = temps * math.exp(float(u[-1]))
    T_std = None
    if fit_temperature and np.isfinite(cov_f[-1, -1]):
        T_std = [float(t * math.sqrt(cov_f[-1, -1])) for t in T_used]
    converged = reason in ("tol",) and bool(start.quality.get("converged", True))
    quality = dict(start.quality)
    quality.update(estimator="kalman", converged=converged, stop=reason, kalman_iterations=iters, nll=nll,
                   nll_shooting_start=nll0, gradient_norm=float(np.linalg.norm(g[free])),
                   temperature_K=[float(t) for t in T_used], temperature_fitted=bool(fit_temperature),
                   temperature_std_K=T_std, sigma_position_m=float(sig[0]), sigma_angle_rad=float(sig[1]),
                   window_s=config.window_s, n_windows=spec.n_windows, dt_s=spec.dt_s,
                   information_eigenvalues=[float(e) for e in ev], shooting_values=dict(start.values),
                   shooting_std=dict(start.std), wall_time_s=time.perf_counter() - t_wall)
    Mfit = np.asarray(mobility_from_theta(par, jnp.asarray(theta), base))
    Mfit = 0.5 * (Mfit + Mfit.T)
    model = model_from_mobility(
        Mfit, reference_viscosity_Pa_s=mu_ref, magnetic_moment_A_m2=float(vals.get("magnetic_moment_A_m2", knowns[1])),
        delta_theta_i_rad=vals.get("delta_theta_i_rad"), delta_theta_d_rad=vals.get("delta_theta_d_rad"),
        operating_frequency_Hz=f_op, std={n: std[n] for n in names}, fitted=names,
        fit=dict({k_: v_ for k_, v_ in quality.items() if k_ not in ("shooting_values", "shooting_std")},
                 values={n: vals[n] for n in names}, warnings=list(warnings),
                 excited=[n for n in names if std[n] is not None], correlation_names=names,
                 correlation=[[None if not np.isfinite(c) else float(c) for c in row] for row in corr],
                 shooting={"values": {n: start.values.get(n) for n in names}, "std": {n: start.std.get(n) for n in names}},
                 logs=[str(lg.path) if lg.path is not None else None for lg in logs]), validate=False)
    return api.FitResult(vals, std, names, corr, warnings, model, theta, cov, quality,
                         [n for n in names if std[n] is not None], start.diagnostics)


_BATCH_CACHE = {}


def fit_kalman_batch(datas, par, spec, base, temperature_K, *, kalman_config: KalmanConfig = KalmanConfig(),
                     theta0=None, max_iter=20, max_step=0.5, tol=1e-3):
    """Fit a batch of logs of identical window layout (leading batch axis B on ``datas``' leaves)
    with one vmapped, compiled NLL/gradient/Hessian program; θ per log, temperature held.

    Returns (θ (B, n), covariance of θ (B, n, n) — the inverse Hessian, NaN rows for unidentified
    coordinates —, NLL (B,), stop reasons)."""
    key = (par, spec, kalman_config)
    if key not in _BATCH_CACHE:
        f = lambda t, d, T: kalman_nll(par, spec, t, d, base, T, 0.0, kalman_config)  # noqa: E731
        _BATCH_CACHE[key] = (jit_fast_compile(jax.vmap(jax.value_and_grad(f), in_axes=(0, 0, None))),
                             jit_fast_compile(jax.vmap(jax.hessian(f), in_axes=(0, 0, None))))
    vg, hess = _BATCH_CACHE[key]
    B = datas.mask.shape[0]
    th = np.zeros((B, par.n)) if theta0 is None else np.array(theta0, dtype=float)
    v, g = (np.asarray(a) for a in vg(jnp.asarray(th), datas, temperature_K))
    H = np.asarray(hess(jnp.asarray(th), datas, temperature_K))
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    lam = np.full(B, 1e-3)
    done = np.zeros(B, bool)
    reason = np.array(["max_iter"] * B, dtype=object)
    for _ in range(max_iter):
        steps = np.zeros_like(th)
        for b in np.flatnonzero(~done):
            d = np.abs(np.diag(H[b])) + 1e-12 * np.abs(np.diag(H[b])).max()
            s = -np.linalg.solve(H[b] + lam[b] * np.diag(d), g[b])
            steps[b] = s * min(1.0, max_step / max(np.max(np.abs(s)), 1e-300))
        v1, g1 = (np.asarray(a) for a in vg(jnp.asarray(th + steps), datas, temperature_K))
        for b in np.flatnonzero(~done):
            if np.isfinite(v1[b]) and v1[b] <= v[b]:
                drop, s, yv = v[b] - v1[b], steps[b], g1[b] - g[b]
                sy = float(s @ yv)
                if sy > 1e-12 * float(np.linalg.norm(s) * np.linalg.norm(yv)):
                    Hs = H[b] @ s
                    H[b] = H[b] - np.outer(Hs, Hs) / float(s @ Hs) + np.outer(yv, yv) / sy
                th[b], v[b], g[b] = th[b] + s, v1[b], g1[b]
                lam[b] = max(lam[b] / 10.0, 1e-9)
                if drop < tol or np.max(np.abs(s)) < 1e-6:
                    done[b], reason[b] = True, "tol"
            else:
                lam[b] *= 10.0
                if lam[b] > 1e8:
                    done[b], reason[b] = True, "lambda"
        if done.all():
            break
    H = np.asarray(hess(jnp.asarray(th), datas, temperature_K))
    covs = np.stack([theta_covariance(0.5 * (H[b] + H[b].T), 1.0)[0] for b in range(B)])
    return th, covs, v, list(reason)
