"""Maximum-likelihood fit under thermal noise: the Kalman filter's prediction-error method.

``fit_kalman(logs, config)``:

1. the multiple-shooting fit (:func:`.api.fit_logs`, from the default data-driven start or
   ``config.init``) gives the starting point — the shooting estimate is consistent (the
   Brownian kicks have zero mean), only its error bars are not; the Kalman problem is built at
   the same start model (its ``diagnostics['start']``), θ the shooting θ;
2. the EKF of :mod:`.kalman` (windows of ``config.window_s``, tracking noise σ_p, σ_θ from
   meta.json or the options — not re-estimated from residuals: the filter separates them from
   the diffusion —, the temperature from meta.json ``temperature_K``, else 293.15 K) runs at θ
   (the same parametrisation, :mod:`.parametrization`) and its gains K_k and innovation factors L_k (S_k = L_k L_kᵀ) are frozen;
3. Levenberg–Marquardt on the prediction-error cost V(θ) = ½ Σ_k |L_k⁻¹ e_k(θ)|², e_k the
   innovations of the frozen-gain predictor (:func:`.kalman.kalman_innovations`; Jacobian by
   central differences, :func:`.kalman.pem_normal_equations`), plus a weak prior
   ½|θ − θ₀|²/σ₀² (σ₀ = ``PRIOR_SIGMA`` = 1: one e-fold of each scale, θ₀ the point the
   steps start from: the shooting estimate after step 4) that bounds the steps along combinations the log does not determine (the abf
   translation block: undamped Gauss–Newton steps of 10–100 there stalled the fit at the trust
   bound); a step (λ raised until |Δθ|∞ ≤ ``config.max_step``) is taken when the filter NLL,
   the gains recomputed at the trial point, decreases — the gains are re-frozen at every
   accepted point.  Stop when the Gauss–Newton decrement ½ gᵀH⁻¹g falls below ``tol`` ('tol')
   or no damped step lowers the NLL ('lambda'; converged when the decrement is ≤ ½, i.e. the
   point is within ~1 SE of the prediction-error stationary point).  At that fixed point the
   innovations are the EKF's own and ∂V/∂θ = 0 with the gains held: the prediction-error
   estimate (Ljung, *System Identification*, ch. 7).  It is consistent — at the true θ the
   innovations are white and independent of the past, so E ∂V/∂θ = 0 whatever the gains'
   dependence on θ — and needs no derivative of the filter's covariance recursion (the
   Hessian of the full filter NLL is third-order autodiff through the step's Jacobian: its
   compile did not finish in 12 minutes; these programs compile in seconds);
4. before step 3, under Brownian motion (temperature > 0 and a thermal spread over a window ≥ 0.1×
   the tracking noise), the coordinates the drift leaves undetermined (prediction-error SE at the
   shooting estimate > ``WEAK_SE`` = 0.3, and always the translation block A and the ω_y row,
   :func:`_structurally_weak`) are put back at the shooting fit's *start model* (the data-driven start:
   C22 = C33, A from sedimentation); A and the other weak coordinates are then fitted by the
   filter NLL itself (:func:`_diffusion_block`: L-BFGS-B, forward-difference gradients batched
   in one filter call, on ≤ 8 windows), the ω_y row is held there and C22 — never driven,
   m × B ⊥ m — set to C33 (:func:`_neutral_c22`), and the problem is re-based there
   (:func:`_diffusion_stage`).
   Through the fluctuation–dissipation theorem these set the process noise Q = 2 k_B T M dt;
   left where the shooting iterations wandered (on abf A11 ×0.05–4, C22 ×50–100) the filter
   expected several times the angle variance it saw, followed the measurements, and the headline
   values lost their information (C33 +20–29 % on 10 s logs from the truth);
5. standard errors: Σ_θ = (JᵀJ)⁻¹ of the whitened innovations at θ̂ (the asymptotic
   covariance of the prediction-error estimate with white innovations of covariance S_k,
   s² = 1: the residuals are whitened by the filter's own S_k, which carries the process noise),
   over the identified coordinates (:func:`.uncertainty.theta_covariance`; the prior left out of
   the information, so weakly determined coordinates keep their large errors); physical values by
   the delta method (G = ∂v/∂θ).  The information the *variance* S_k(θ) carries about θ (the
   diffusion ∝ k_B T M) is left out.  This (JᵀJ)⁻¹ holds the gains fixed; where θ also moves
   the gains it overstates the information (measured: C11 over-confident at 30× the abf
   diffusion and on 60 s logs of micro swimmers, docs/identify.md) — ``covariance="gain_aware"``
   gives A⁻¹ H A⁻ᵀ with the gains following θ (:func:`gain_aware_covariances`).

``fit_temperature``: the log temperature factor is profiled (bounded Brent on the filter NLL
at θ̂, standard error from its curvature), then θ is refitted at that temperature.

The result is a :class:`.api.FitResult` whose ``model`` is model format v1 with
``fit.estimator = "kalman"`` and the filter's figures (``nll`` — the filter NLL at θ̂ —,
``nll_shooting_start``, the temperature used, iterations), the compensation angles recomputed
at the filter's estimate.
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
from .kalman import PEM_FD_STEP, KalmanConfig, check_uniform, kalman_filter_terms, pem_cost, pem_normal_equations, pem_sensitivity
from .parametrization import base_model, mobility_from_theta, tracked_offset_m
from .uncertainty import correlation, delta_method, identifiability_warnings, theta_covariance

__all__ = ["fit_kalman", "fit_kalman_batch", "gain_aware_covariances", "disagreement_warnings", "with_window_poses", "gauss_newton_decrement", "log_temperatures", "diffusion_ratio", "choose_estimator", "DEFAULT_TEMPERATURE_K"]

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


_PROGRAMS = {}
PRIOR_SIGMA = 1.0  # weak prior on θ around the shooting estimate (scaled coordinates; e-fold)


def _programs(par, spec, kcfg):
    """Compiled, batched (leading axis B on θ, data, base model, T, log-T factor, gains) programs:
    filter (NLL (B,), gains), frozen-gain normal equations (V, g, H) and frozen-gain cost V.
    The base model is per log (each log's fit may re-base, :func:`_diffusion_stage`); a shared
    one is repeated with :func:`_repeat`."""
    key = (par, spec, kcfg)
    if key not in _PROGRAMS:
        def filt(th, data, base, T, ltf):
            nlls, gains = kalman_filter_terms(par, spec, th, data, base, T, ltf, kcfg)
            return jnp.sum(nlls), gains

        normal = lambda th, data, base, g: pem_normal_equations(par, spec, th, data, base, g, kcfg)  # noqa: E731
        cost = lambda th, data, base, g: pem_cost(par, spec, th, data, base, g, kcfg)  # noqa: E731
        _PROGRAMS[key] = (jit_fast_compile(jax.vmap(filt)), jit_fast_compile(jax.vmap(normal)),
                          jit_fast_compile(jax.vmap(cost)))
    return _PROGRAMS[key]


def _sensitivity_program(par, spec, kcfg):
    """Compiled :func:`.kalman.pem_sensitivity` (one log)."""
    key = ("sensitivity", par, spec, kcfg)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = jit_fast_compile(lambda th, data, base, g, gpm: pem_sensitivity(par, spec, th, data, base, g, gpm,
                                                                                         kcfg))
    return _PROGRAMS[key]


def gain_aware_covariances(par, spec, kcfg, th, datas, bases, T, ltf, gains, H, h=PEM_FD_STEP):
    """Per log b of a batch: Σ_θ = A⁻¹ H A⁻ᵀ (B, n, n, NaN rows for unidentified coordinates),
    the asymptotic covariance of the estimating equation the fit solves
    (:func:`.kalman.pem_sensitivity`: A the derivative of the frozen-gain gradient with the
    gains following θ), against H⁻¹ — what the frozen-gain Gauss–Newton information says.

    With the gains frozen a change of θ cannot be absorbed by the filter's corrections, so ψ_K
    overstates how the innovations respond to θ wherever θ also moves the gains (the process
    noise Q = 2 k_B T M dt: C11 sets the axial diffusion and the roll locking).  Measured on a
    60 s log of a micro swimmer we did not design (docs/identify.md): C11 SE 0.57 % → 0.86 %
    (its error 3.06 %: 5.4 → 3.6 SE), C13 5.0 % → 27 %, C33 1.0 % → 3.9 % (shooting: 2.0, 5.3,
    0.75 %).  Opt-in (``fit_kalman(..., covariance="gain_aware")``): 2n filter runs per log (the
    gains at θ̂ ± h e_j) and 4n frozen-gain innovation runs, not yet checked for coverage."""
    filt = _programs(par, spec, kcfg)[0]
    sens = _sensitivity_program(par, spec, kcfg)
    B, n = th.shape
    covs = []
    E = np.eye(n)
    for b in range(B):
        pts = np.concatenate([th[b] + h * E, th[b] - h * E])
        d_b, base_b = _index(datas, b), _index(bases, b)
        gpm = filt(jnp.asarray(pts), _repeat(d_b, 2 * n), _repeat(base_b, 2 * n),
                   jnp.broadcast_to(T[b], (2 * n,) + T.shape[1:]), jnp.broadcast_to(jnp.asarray(ltf)[b], (2 * n,)))[1]
        A = np.asarray(sens(jnp.asarray(th[b]), _entry(datas, b), _entry(bases, b), _entry(gains, b), gpm))
        Hb = 0.5 * (H[b] + H[b].T)
        _, ident, _ = theta_covariance(Hb, 1.0)
        c = np.full((n, n), np.nan)
        i = np.flatnonzero(ident)
        Ai = np.linalg.pinv(A[np.ix_(i, i)], rcond=1e-12)
        c[np.ix_(i, i)] = Ai @ Hb[np.ix_(i, i)] @ Ai.T
        covs.append(0.5 * (c + c.T))
    return np.stack(covs)


def _repeat(tree, B):
    """``tree`` (a pytree with a leading batch axis of 1) repeated to a batch of B."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)[1:]), tree)


def _one(base):
    """A single :class:`.parametrization.BaseModel` with a leading batch axis of 1."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], base)


def _index(tree, b):
    """Entry ``b`` of a batched pytree, keeping a batch axis of 1."""
    return jax.tree_util.tree_map(lambda x: x[b:b + 1], tree)


def _entry(tree, b=0):
    """Entry ``b`` of a batched pytree, without the batch axis."""
    return jax.tree_util.tree_map(lambda x: x[b], tree)


def _damped_step(H, g, lam, max_step):
    """LM step −(H + λ diag H)⁻¹ g with λ raised (×4) until |step|∞ ≤ ``max_step``: a trust
    region in the scaled coordinates that shrinks the weakly determined combinations first
    (instead of scaling the whole step down to the bound).  Returns (step, λ used)."""
    d = np.abs(np.diag(H)) + 1e-12 * max(np.abs(np.diag(H)).max(), 1e-300)
    for _ in range(40):
        s = -np.linalg.lstsq(H + lam * np.diag(d), g, rcond=None)[0]
        if np.max(np.abs(s)) <= max_step:
            break
        lam *= 4.0
    return s * min(1.0, max_step / max(np.max(np.abs(s)), 1e-300)), lam


def gauss_newton_decrement(H, g):
    """½ gᵀ H⁺ g: the cost drop the undamped Gauss–Newton step predicts — in NLL units, ½ the
    squared distance to the stationary point in standard errors (the convergence measure)."""
    return 0.5 * float(g @ np.linalg.lstsq(H, g, rcond=1e-12)[0])


def _pem_lm(progs, th, datas, base, T, ltf, *, max_iter, max_step, tol, bar=None):
    """Levenberg–Marquardt for the prediction-error estimate (module docstring), a batch of B logs
    at once (per-log damping and stopping): the step from the frozen-gain normal equations, taken
    when it lowers the frozen-gain cost (+ prior), the gains re-frozen at every accepted point;
    converged when the Gauss–Newton decrement at fresh gains is below ``tol`` (a fixed point of
    θ ↦ argmin V(·; K(θ))).

    Returns (θ (B, n), NLL (B,), gains at θ, (V, g, H) at θ, iterations, stop reasons)."""
    filt, normal0, cost = progs
    th = np.array(th, dtype=float)
    B = th.shape[0]
    th_prior = th.copy()
    wp = 1.0 / PRIOR_SIGMA**2

    def normal(t, d, b, gn):  # the weak prior ½ Σ (θ − θ₀)²/σ² on top of the innovations
        V_, g_, H_ = (np.array(a) for a in normal0(t, d, b, gn))
        dt_ = np.asarray(t) - th_prior
        return V_ + 0.5 * wp * np.sum(dt_**2, axis=1), g_ + wp * dt_, H_ + wp * np.eye(th.shape[1])[None]

    def prior(t):
        return 0.5 * wp * np.sum((t - th_prior) ** 2, axis=1)

    nll, gains = filt(jnp.asarray(th), datas, base, T, ltf)
    nll = np.array(nll) + prior(th)
    V, g, H = normal(jnp.asarray(th), datas, base, gains)
    lam = np.full(B, 1e-3)
    done = np.zeros(B, bool)
    reason = np.array(["max_iter"] * B, dtype=object)
    it = 0
    for it in range(1, max_iter + 1):
        steps = np.zeros_like(th)
        for b in np.flatnonzero(~done):
            if gauss_newton_decrement(H[b], g[b]) < tol:
                done[b], reason[b] = True, "tol"
                continue
            steps[b], lam[b] = _damped_step(H[b], g[b], lam[b], max_step)
        if done.all():
            break
        # the trial judged on the frozen-gain cost (the prediction-error criterion at the current gains)
        V1 = np.asarray(cost(jnp.asarray(th + steps), datas, base, gains)) + prior(th + steps)
        ok = (~done) & np.isfinite(V1) & (V1 < V)
        lam = np.where(ok, np.maximum(lam / 3.0, 1e-9), np.where(done, lam, lam * 4.0))
        for b in np.flatnonzero((~done) & (~ok) & (lam > 1e8)):
            done[b], reason[b] = True, "lambda"
        if ok.any():  # re-freeze the gains at the accepted points
            th = np.where(ok[:, None], th + steps, th)
            nll1, gains1 = filt(jnp.asarray(th), datas, base, T, ltf)
            sel = lambda a, b_: jnp.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, b_)  # noqa: E731
            nll = np.where(ok, np.asarray(nll1) + prior(th), nll)
            gains = jax.tree_util.tree_map(sel, gains1, gains)
            V1, g1, H1 = normal(jnp.asarray(th), datas, base, gains)
            V, g, H = (np.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, b_) for a, b_ in ((V1, V), (g1, g), (H1, H)))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(nll=f"{float(nll.sum()):.6g}", lam=f"{float(lam.max()):.1e}")
    V, g, H = (np.array(a) for a in normal0(jnp.asarray(th), datas, base, gains))  # the data's own information
    return th, nll - prior(th), gains, (V, g, H), it, list(reason)


def with_window_poses(data, pose):
    """``data`` with each window's reference pose (p_ref, ang_ref, roll_ref — the filters' prior
    centres) replaced by ``pose``'s ``point_m``, ``angles_rad``, ``roll_rad`` (same shapes)."""
    dtype = data.p_ref.dtype
    return data._replace(p_ref=jnp.asarray(pose["point_m"], dtype), ang_ref=jnp.asarray(pose["angles_rad"], dtype),
                         roll_ref=jnp.asarray(pose["roll_rad"], dtype))


def start_at_fitted_pose(data, spec, start):
    """Centre each window's filter prior on the shooting fit's fitted start (its
    ``diagnostics['initial_pose']``) instead of the windows' observation-based reference, when the
    window layouts agree (else ``data`` unchanged).

    Why: the EKF linearises around its running estimate; from the reference (a line through the
    first frames, the roll from a steady phase lag) its first updates correct errors of several σ
    and a roll error of up to ~0.5 rad, and the linearisation errors of those updates enter the
    likelihood.  The prior stays diffuse (KalmanConfig), so the window's data is not counted
    twice; only the point of linearisation moves."""
    pose = (start.diagnostics or {}).get("initial_pose")
    if pose is None or tuple(pose["t_start_s"]) != tuple(spec.t_start_s) or \
            tuple(pose["log_index"]) != tuple(spec.log_index):
        return data
    return with_window_poses(data, pose)


C22_INDEX = 4  # ω_y: rotation about the magnet axis y_B (never driven: m × B ⊥ m)


def c22_positive_bound(M):
    """Smallest M[4, 4] keeping the mobility positive definite (the Schur bound m₄ᵀ M₋₄⁻¹ m₄)."""
    idx = [i for i in range(6) if i != C22_INDEX]
    m4 = M[idx, C22_INDEX]
    return float(m4 @ np.linalg.solve(M[np.ix_(idx, idx)], m4))


def _omega_y_row(name):
    """θ coordinates of the ω_y row of the Cholesky factor (``L_wy_*``)."""
    return name.split("_")[1:2] == ["wy"]


def _neutral_c22(M0):
    """C22 := C33 (a helix's transverse isotropy), or just above the positive-definiteness bound
    (:func:`c22_positive_bound`) where the ω_y row's couplings need more.

    Rotation about the magnet axis is never driven (m × B ⊥ m), so the drift carries no
    information on C22.  Its diffusion ∝ k_B T C22 tilts the axis, and C22 was profiled by the
    filter NLL until 2026-12-21; but the NLL used it to absorb axis scatter the model does not
    explain: on the abf demo's log its optimum was 8.7× the truth (7.3× with the ω_y row held at
    the start, where the bound allowed the truth), and the model.json carried C22 4.6× the
    truth, which the tuner's Brownian plant then diffused with.  The neutral value gave the
    same headline values on the micro swimmers of tests/swimmer_generator.py (seeds 1000–1002 of
    ``benchmarks/identify_any.py --micro``: C11, C13, C33 within 0.6 points of the profiled fit's,
    and seed 1002 converged, which it did not before) and better ones on the demo's log (C11
    +1.3 %, C13 −0.2 %, C33 +1.6 % against +3.2, +1.5, +2.8 %), without the profile's calls."""
    M = np.array(M0, dtype=float)
    c22 = max(float(M[5, 5]), 1.01 * c22_positive_bound(M))
    M[C22_INDEX, C22_INDEX] = c22
    return M, dict(C22_start=float(M0[C22_INDEX, C22_INDEX]), C22=c22, rule="C22 = C33 (neutral)")


DIFFUSION_MIN_RATIO = 0.1  # Brownian spread / tracking noise below which the diffusion carries no information
DIFFUSION_WINDOWS = 8  # windows (evenly spread) the diffusion block's NLL uses: its coordinates are nuisances


def _window_subset(spec, d1, T1, k):
    """(spec, batched data, T) restricted to ≤ k windows evenly spread over all of them."""
    N = spec.n_windows
    if N <= k:
        return spec, d1, T1
    idx = np.unique(np.round(np.linspace(0, N - 1, k)).astype(int))
    sub = {f: (getattr(d1, f) if f == "sigma" else getattr(d1, f)[..., idx]) for f in d1._fields}
    spec_s = spec._replace(n_windows=len(idx), log_index=tuple(spec.log_index[i] for i in idx),
                           t_start_s=tuple(spec.t_start_s[i] for i in idx),
                           n_obs=int(np.asarray(sub["mask"]).sum()))
    return spec_s, type(d1)(**sub), T1[:, idx]


def _structurally_weak(name):
    """θ coordinates (:mod:`.parametrization` names) of the parts of M a rotating-field drive
    barely excites, whatever their prediction-error SE says: the translation block A (entries
    ``L_vi_vj``, ``logL_vi``; driven by the net weight alone) and the ω_y row (``L_wy_*``: rotation
    about the magnet axis, seen only through the spin-rate wobble a camera slower than the spin
    does not resolve).  Left at the shooting values they feed the process noise through the
    positive-definiteness bound on C22 (on the 60 s abf excite log A11 −97 % and C12 ×20 held C22
    at ≥ 47× the truth, and C33 came out +8.4 %, 2.8 SE; reset and fitted by the NLL: filter
    NLL −377, C33 +2.1 %, 1.5 SE).  The ω_y row is reset and then held there, not fitted
    (:func:`_diffusion_stage`, :func:`_neutral_c22`)."""
    parts = name.split("_")[1:]
    return bool(parts) and (all(p.startswith("v") for p in parts) or parts[0] == "wy")


WEAK_SE = 0.3  # θ coordinates with a drift-only (prediction-error) SE above this are fitted by the NLL (and those of _structurally_weak)


def _diffusion_block(filt, th, weak, d1, base, T1, ltf, *, h=1e-4, max_iter=12, half_width=3.0):
    """Minimise the filter NLL (+ the weak prior about the current point) over the θ coordinates
    ``weak`` (those the drift leaves undetermined), the others held: L-BFGS-B with forward-difference
    gradients (step ``h``; error ~h × the NLL's curvature, ≪ the gradients of these few iterations),
    all k + 1 points of a gradient in one batched filter call (central differences cost 2k + 1).

    The prediction-error steps cannot move these: with the gains frozen, a coordinate that does not
    change the drift has no Gauss–Newton direction — but through the fluctuation–dissipation
    theorem it sets the process noise Q = 2 k_B T M dt, and so the filter's S_k.  On abf the
    shooting fit leaves A and the ω_y couplings 4–60× off; with them the filter expected 3.6× the
    angle variance it saw and biased C33 by +8–18 %; with the truth's A, B, C22 it recovers C33 to
    0.5 %."""
    from scipy.optimize import minimize

    weak = np.flatnonzero(weak)
    k = len(weak)
    if k == 0:
        return th, 0
    center = np.array(th[0], dtype=float)
    P = k + 1
    dP, bP = _repeat(d1, P), _repeat(base, P)
    TP = jnp.broadcast_to(T1, (P,) + T1.shape[1:])
    lP = jnp.broadcast_to(jnp.asarray(ltf), (P,))
    E = np.concatenate([np.zeros((1, k)), h * np.eye(k)])
    wp = 1.0 / PRIOR_SIGMA**2
    count = [0]

    def fg(u):
        pts = np.repeat(center[None], P, axis=0)
        pts[:, weak] = u[None] + E
        v = np.asarray(filt(jnp.asarray(pts), dP, bP, TP, lP)[0])
        count[0] += 1
        du = u - center[weak]
        return float(v[0] + 0.5 * wp * du @ du), (v[1:] - v[0]) / h + wp * du

    u0 = center[weak]
    r = minimize(fg, u0, jac=True, method="L-BFGS-B", bounds=[(a - half_width, a + half_width) for a in u0],
                 options=dict(maxiter=max_iter))
    out = center.copy()
    out[weak] = r.x
    return out[None], count[0]


def _diffusion_stage(par, spec, kcfg, th, H, d1, base1, T1):
    """Step 4 of the module docstring for one log (batch axis 1 on ``th``, ``d1``, ``base1``, ``T1``;
    ``H`` its prediction-error information at ``th``; θ = 0 is the start model): the coordinates
    with SE > ``WEAK_SE`` and those of :func:`_structurally_weak` reset to the start and fitted by
    the filter NLL (:func:`_diffusion_block`; the ω_y row held at the start), then C22 = C33
    (:func:`_neutral_c22`).  Returns (θ, base) re-based there —
    the mobility and tracked offset moved into the base, θ = 0 except the freed knowns — and a
    summary for the fit's quality record."""
    se = np.sqrt(np.clip(np.diag(np.linalg.pinv(0.5 * (H + H.T), rcond=1e-12)), 0.0, None))
    weak = (se > WEAK_SE) | np.array([_structurally_weak(nm) for nm in par.names])
    # back to the start model's values first: the shooting iterations leave these wherever they
    # wandered (on abf A11 ×0.05–4, C22 ×50–100 through the PD bound of the wandering ω_y–v
    # couplings), and the filter's process noise Q ∝ M takes them at their word
    th = np.where(weak[None], 0.0, th)
    # the ω_y row stays at the start (its neutral couplings: the lever arm's transfer, no
    # more): fitted by the NLL it raised the positive-definiteness bound on C22 to 4× the truth
    fitted = weak & ~np.array([_omega_y_row(nm) for nm in par.names])
    spec_d, d_d, T_d = _window_subset(spec, d1, T1, DIFFUSION_WINDOWS)
    th, n_eval = _diffusion_block(_programs(par, spec_d, kcfg)[0], th, fitted, d_d, base1, T_d, 0.0)
    base = _entry(base1)
    mu_ref, ell_scale = float(base.reference_viscosity_Pa_s), float(base.ell_scale_m)
    M1 = np.asarray(mobility_from_theta(par, jnp.asarray(th[0]), base))
    ell = float(np.asarray(tracked_offset_m(par, jnp.asarray(th[0]), base)))
    M1, c22_info = _neutral_c22(0.5 * (M1 + M1.T))
    keep = np.array([nm.startswith("log_") for nm in par.names])  # freed knowns: not part of the base
    return np.where(keep, th, 0.0), _one(base_model(M1, mu_ref, ell, ell_scale)), \
        dict(coordinates=[par.names[i] for i in np.flatnonzero(fitted)],
             held_at_start=[par.names[i] for i in np.flatnonzero(weak & ~fitted)], filter_calls=n_eval, c22=c22_info)


def _profile_temperature(filt, th, datas, base, T, bounds=(-3.0, 3.0), h=0.02):
    """argmin over the log temperature factor of the filter NLL at θ (Brent, bounded), and its
    standard error from the curvature (second difference, step ``h``)."""
    from scipy.optimize import minimize_scalar

    def nll(x):
        return float(np.asarray(filt(jnp.asarray(th), datas, base, T, jnp.full((th.shape[0],), x)))[0].sum())

    r = minimize_scalar(nll, bounds=bounds, method="bounded", options=dict(xatol=1e-3))
    x = float(r.x)
    c = (nll(x + h) - 2.0 * nll(x) + nll(x - h)) / (h * h)
    return x, (1.0 / math.sqrt(c) if c > 0 else float("nan"))


def _kalman_core(par, spec, kcfg, th, datas, bases, T, ltf, *, diffusion, kw):
    """Steps 2–4 of the module docstring for a batch of B logs (θ relative to each log's base,
    θ = 0 its start model): under ``diffusion``, the prediction-error information at the starting
    θ names each log's drift-undetermined coordinates and :func:`_diffusion_stage` sets them
    (and C22) by the filter NLL, re-basing there; then :func:`_pem_lm`.

    Returns (θ, NLL, gains, (V, g, H), iterations, stop reasons, bases, NLL at the start,
    per-log diffusion summaries or None)."""
    progs = _programs(par, spec, kcfg)
    filt, normal = progs[0], progs[1]
    B = th.shape[0]
    nll0, gains = filt(jnp.asarray(th), datas, bases, T, ltf)
    nll0 = np.array(nll0)
    infos = None
    if diffusion:
        H = np.asarray(normal(jnp.asarray(th), datas, bases, gains)[2])
        out = [_diffusion_stage(par, spec, kcfg, th[b:b + 1], H[b], _index(datas, b), _index(bases, b),
                                T[b:b + 1]) for b in range(B)]
        th = np.concatenate([o[0] for o in out])
        bases = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *[o[1] for o in out])
        infos = [o[2] for o in out]
    th, nll, gains, neq, iters, reasons = _pem_lm(progs, th, datas, bases, T, ltf, **kw)
    if infos is not None:
        for b, info in enumerate(infos):
            info.update(nll_before=float(nll0[b]), nll_after=float(nll[b]))
    return th, nll, gains, neq, iters, reasons, bases, nll0, infos


DISAGREE_SE = 2.0  # Kalman − shooting of a headline value, in the shooting fit's standard errors


def disagreement_warnings(values, shooting, names=("C11", "C13", "C33"), limit=DISAGREE_SE):
    """Warnings where the Kalman estimate ``values`` and the converged shooting fit ``shooting`` (a
    :class:`.api.FitResult`) differ by more than ``limit`` of the shooting standard error.  Both
    estimators are consistent, and the shooting bars (σ re-estimated from residuals that carry the
    diffusion) are wide, so a larger gap says one fit went wrong: measured at 30× the abf diffusion
    (docs/identify.md), the Kalman C11 ran +29 … +912 % off on 7 of 20 logs, with too-narrow bars
    on 6, while the shooting fit stayed within 2 SE on every one."""
    if not (shooting.quality or {}).get("converged"):
        return []
    out = []
    for n in names:
        s, a, b = shooting.std.get(n), values.get(n), shooting.values.get(n)
        if s and a is not None and b is not None and abs(a - b) > limit * s:
            out.append(f"{n}: the Kalman fit ({a:.4g}) and the shooting fit ({b:.4g}) differ by "
                       f"{abs(a - b) / s:.1f} of the shooting fit's standard errors — the filter may have lost "
                       "the drift's information (strong diffusion); compare fit.shooting, or use --estimator shooting")
    return out


def fit_kalman(logs, config: api.FitConfig = api.FitConfig(), *, start=None, fit_temperature=False,
               kalman_config: KalmanConfig = KalmanConfig(), max_iter=50, tol=1e-2, covariance="frozen") -> api.FitResult:
    """Kalman-filter maximum-likelihood fit (module docstring).  ``start`` — a shooting
    :class:`.api.FitResult` to start from (default: run :func:`.api.fit_logs`); ``covariance`` —
    "frozen" ((JᵀJ)⁻¹, step 5) or "gain_aware" (:func:`gain_aware_covariances`)."""
    if covariance not in ("frozen", "gain_aware"):
        raise ValueError(f"fit_kalman: covariance must be 'frozen' or 'gain_aware'; got {covariance!r}")
    t_wall = time.perf_counter()
    if start is None:
        start = api.fit_logs(logs, config)
    logs, ell0, starts, sigma, stated, dt = api._setup(logs, config)
    sig = tuple(s if s is not None else d for s, d in zip(stated, sigma))
    kept = (start.diagnostics or {}).get("start")
    if kept is not None:  # the shooting fit's own problem: θ relative to its start model
        st, ell_fit = kept["start"], kept["ell0_m"]
        th0 = np.asarray(start.theta, dtype=float)[None]
    else:  # a result without its start (built elsewhere): re-based at its estimate
        st = api.start_from_mobility(start.model.mobility, start.model.reference_viscosity_Pa_s, "shooting fit")
        ell_fit = float(start.values.get("tracked_point_offset_m", ell0))
        th0 = None
    par, base, data, spec, _, _, knowns = api.problem_for(logs, config, st, ell_fit, sig, dt)
    if th0 is None or th0.shape[1] != par.n:
        th0 = np.zeros((1, par.n))
    check_uniform(data)
    data = start_at_fitted_pose(data, spec, start)
    temps = np.asarray(log_temperatures(logs))
    T = jnp.asarray(temps[np.asarray(spec.log_index)])
    progs = _programs(par, spec, kalman_config)
    d1 = jax.tree_util.tree_map(lambda x: x[None], data)
    T1 = T[None]
    bar = None
    if config.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=max_iter * (2 if fit_temperature else 1), leave=False,
                   desc="identify (Kalman filter, prediction-error Gauss–Newton)")
    ltf, ltf_std = 0.0, float("nan")
    kw = dict(max_iter=max_iter, max_step=float(config.max_step), tol=tol, bar=bar)
    M_shoot = np.asarray(start.model.mobility, dtype=float)
    spread = max(diffusion_ratio(M_shoot, float(start.model.reference_viscosity_Pa_s), lg, config.window_s, sig)
                 for lg in logs)
    use_diffusion = bool(np.all(temps > 0) and spread >= DIFFUSION_MIN_RATIO)  # the diffusion may set what the drift leaves open
    th, nll, gains, (V, g, H), iters, reasons, base1, nll0, infos = _kalman_core(
        par, spec, kalman_config, th0, d1, _one(base), T1, jnp.zeros(1), diffusion=use_diffusion, kw=kw)
    nll0, diffusion = float(nll0[0]), (infos[0] if infos else None)
    if fit_temperature:
        if not np.all(temps > 0):
            raise ValueError("fit_temperature: the logs' temperature_K must be > 0 (it scales the process noise)")
        ltf, ltf_std = _profile_temperature(progs[0], th, d1, base1, T1)
        th, nll, gains, (V, g, H), it2, reasons = _pem_lm(progs, th, d1, base1, T1, jnp.full(1, ltf), **kw)
        iters += it2
    if bar is not None:
        bar.close()
    reason = reasons[0]
    base = _entry(base1)
    cov_ga = None
    if covariance == "gain_aware":
        cov_ga = gain_aware_covariances(par, spec, kalman_config, th, d1, base1, T1, jnp.full(1, ltf), gains, H)[0]
    nll, g, H = float(nll[0]), g[0], 0.5 * (H[0] + H[0].T)
    # the filter's consistency check: the whitened innovations' mean square (≈ 1 when the
    # predicted S_k — tracking noise + propagated diffusion — matches the scatter seen)
    nis = 2.0 * float(V[0]) / (5.0 * max(int(np.asarray(data.mask).sum()), 1))
    cov, ident, ev = theta_covariance(H, 1.0)
    theta = th[0]
    names, v, G = api._physical_and_jacobian(par, theta, base, knowns)
    std_frozen = None
    if cov_ga is not None:  # reported; the frozen-gain one kept in the quality record
        sd = np.sqrt(np.clip(np.diag(delta_method(np.nan_to_num(G), cov, ident)), 0, None))
        std_frozen = {nm: float(sd[i]) for i, nm in enumerate(names) if nm in ("C11", "C13", "C33", "D11")}
        cov = cov_ga
    vals = dict(zip(names, (float(x) for x in v)))
    f_op, B0 = api.operating_point(logs)
    warnings = []
    names, comp, cv, std_arr, std = api.angles_and_errors(par, theta, base, knowns, config, spec, logs, cov, ident,
                                                          names, vals, G, warnings)
    corr = correlation(cv)
    head = [i for i, n in enumerate(names) if n in ("C11", "C13", "C33", "D11", "A11", "A22_A33", "lever_arm_m")]
    warnings += identifiability_warnings([names[i] for i in head], [vals[names[i]] for i in head], std_arr[head],
                                         corr[np.ix_(head, head)], free=par.free)
    warnings += disagreement_warnings(vals, start)
    T_used = temps * math.exp(ltf)
    T_std = [float(t * ltf_std) for t in T_used] if fit_temperature and np.isfinite(ltf_std) else None
    decrement = gauss_newton_decrement(H, g)
    # how far the remaining Gauss–Newton step would move the headline values, in their standard
    # errors: 'lambda' (no damped step lowers the filter NLL) is converged when that is ≤ ½ (the
    # NLL's and the prediction-error stationary points differ along weakly determined combinations)
    gn = np.linalg.lstsq(H, -g, rcond=1e-12)[0]
    dv = G @ gn
    moves = [abs(dv[i]) / std[nm] for i, nm in enumerate(names[:len(dv)])
             if nm in ("C11", "C13", "C33", "D11") and std.get(nm)]
    remaining_se = float(max(moves)) if moves else float("inf")
    converged = reason == "tol" or (reason == "lambda" and remaining_se <= 0.5)
    quality = dict(start.quality)
    quality.update(estimator="kalman", converged=converged, stop=reason, kalman_iterations=iters, nll=nll,
                   gauss_newton_decrement=decrement, remaining_step_headline_se=remaining_se,
                   diffusion_block=diffusion, whitened_innovation_variance=nis, covariance=covariance,
                   std_frozen_gains=std_frozen,
                   nll_shooting_start=nll0, gradient_norm=float(np.linalg.norm(g)),
                   temperature_K=[float(t) for t in T_used], temperature_fitted=bool(fit_temperature),
                   temperature_std_K=T_std, sigma_position_m=float(sig[0]), sigma_angle_rad=float(sig[1]),
                   window_s=config.window_s, n_windows=spec.n_windows, dt_s=spec.dt_s,
                   information_eigenvalues=[float(e) for e in ev], shooting_values=dict(start.values),
                   shooting_std=dict(start.std), wall_time_s=time.perf_counter() - t_wall)
    Mfit = np.asarray(mobility_from_theta(par, jnp.asarray(theta), base))
    Mfit = 0.5 * (Mfit + Mfit.T)
    model = model_from_mobility(
        Mfit, reference_viscosity_Pa_s=float(base.reference_viscosity_Pa_s),
        magnetic_moment_A_m2=float(vals.get("magnetic_moment_A_m2", knowns[1])),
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


def fit_kalman_batch(datas, par, spec, base, temperature_K, *, kalman_config: KalmanConfig = KalmanConfig(),
                     theta0=None, poses=None, diffusion=True, max_iter=50, max_step=0.5, tol=1e-2, gain_aware=False):
    """Fit a batch of logs of identical window layout (leading batch axis B on ``datas``' leaves)
    with the vmapped prediction-error programs of :func:`fit_kalman`; θ per log, temperature held
    (``temperature_K`` (N,) per window, shared by the batch).  ``base`` — the shared starting
    :class:`.parametrization.BaseModel`; ``theta0``, ``poses`` — the shooting batch's estimates and
    fitted window starts (``fit_windows_batch(..., return_poses=True)``): start there and centre
    the filters' priors on those starts (:func:`with_window_poses`).  ``diffusion``: under Brownian
    motion, each log's drift-undetermined coordinates and C22 by its filter NLL
    (:func:`_diffusion_stage`, as :func:`fit_kalman`), re-based there, then the prediction-error
    steps again.

    Returns (θ (B, n), covariance of θ (B, n, n) — (JᵀJ)⁻¹ of the whitened innovations, NaN rows
    for unidentified coordinates —, NLL (B,), stop reasons, per-log base models (batched
    BaseModel: θ[b] is relative to entry b), ``gain_aware``: the :func:`gain_aware_covariances`
    (B, n, n), else None)."""
    B = datas.mask.shape[0]
    th = np.zeros((B, par.n)) if theta0 is None else np.array(theta0, dtype=float)
    if poses is not None:
        datas = with_window_poses(datas, poses)
    T = jnp.broadcast_to(jnp.asarray(temperature_K), (B,) + jnp.shape(temperature_K))
    kw = dict(max_iter=max_iter, max_step=max_step, tol=tol)
    th, nll, gains, (_, _, H), _, reasons, bases, _, _ = _kalman_core(
        par, spec, kalman_config, th, datas, _repeat(_one(base), B), T, jnp.zeros(B),
        diffusion=bool(diffusion and np.all(np.asarray(temperature_K) > 0)), kw=kw)
    covs = np.stack([theta_covariance(0.5 * (H[b] + H[b].T), 1.0)[0] for b in range(B)])
    covs_ga = gain_aware_covariances(par, spec, kalman_config, th, datas, bases, T, jnp.zeros(B), gains, H) \
        if gain_aware else None
    return th, covs, nll, reasons, bases, covs_ga
