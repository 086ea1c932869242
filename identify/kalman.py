"""Likelihood with process noise: an extended Kalman filter over the identifier's rollout.

At the micro scale thermal motion is not measurement noise: the body diffuses while it is
driven (fluctuation–dissipation, the plant of :mod:`helixjax.integrate`), so the tracked pose
is a random walk around the deterministic flow.  The multiple-shooting residuals of
:mod:`.loss` treat all scatter as independent per frame; this module instead evaluates the
exact-to-first-order (EKF) likelihood of the observations under the stochastic plant

    x_{i+1} = Φ_dt(x_i; B) ⊞ ξ_i,   ξ_i ~ N(0, Q_b),   Q_b = 2 k_B T M(μ) dt     (eq. 3 + FDT)
    y_k = h(x_k) + ε_k,             ε_k ~ N(0, diag(σ_p² I₃, σ_θ² I₂))

(x = (p, q): O_G (m) and the body quaternion; Φ_dt one quaternion-RK4 step of the plant, as in
:mod:`.loss`; ⊞ the kick of the core, p + R ξ_v, q ⊗ exp(ξ_ω); h the tracked point p + ℓ x_B
and the axis angles θd, θi of eq. 32).

**Filter.** Error state δ = (δp world, δφ body) ∈ R⁶, x ⊞ δ = (p + δp, q ⊗ exp δφ), scaled by
(σ_p, σ_θ) so the covariance is O(1).  Prediction per integration step:
P ← F P Fᵀ + G Q_b Gᵀ with F = ∂(Φ(x ⊞ δ) ⊟ Φ(x))/∂δ (forward-mode, 6 tangents) and
G = blockdiag(R(q), I₃) — every substep, so the stiff magnetic locking of the roll contracts
the thermal kicks exactly as in the plant.  Update at each valid frame (lost frames skip it):
innovation e = y ⊖ h(x) (θd wrapped), S = H P Hᵀ + R_meas, Joseph-form covariance update.

**Negative log-likelihood** (innovation form)

    NLL = Σ_k valid [ ½ e_kᵀ S_k⁻¹ e_k + ½ log det S_k + (5/2) log 2π ]

in units where the residuals are divided by σ (a θ-independent constant Σ log σ is dropped).
Each multiple-shooting window (:mod:`.windows`) is one filter run, started from the window's
reference pose with a diffuse prior (10 σ on position and axis, 0.5 rad on the unobserved
roll), so the initial-pose nuisances of the shooting fit are integrated out instead of
fitted.  Windows of all logs are stacked on one axis and vmapped: the likelihood is batched
over logs, jit-compiled, differentiable in θ (reverse mode through ``lax.scan`` with a
checkpoint per frame, or forward mode for the Fisher information, :func:`fisher_terms`).

Zero temperature gives Q_b = 0: the filter then tracks the deterministic flow from a diffuse
initial state, and its likelihood is the deterministic residual likelihood with the initial
pose marginalised; with a tight prior it is exactly the shooting residual likelihood ½Σr² + const
at the window's reference start (tests/test_kalman.py).

Compile with :func:`helixjax.compile_options.jit_fast_compile` (as the shooting fit does): with
XLA:CPU's newer MLIR fusion emitters the forward-mode Jacobian of the RK4 step inside the scans
fuses into a program that does not finish in minutes; the classic emitters run it in seconds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from helixjax import kernels as kc
from helixjax.integrate import plant_rates_of_field, step_with_fields
from helixjax.plant import plant_kernel
from helixjax.rotations import angles_from_axis
from helixjax.swimmer import BOLTZMANN_J_PER_K, SwimmerParams

from .loss import initial_state
from .parametrization import known_factors, mobility_from_theta, tracked_offset_m
from .windows import WindowData, WindowSpec

__all__ = ["KalmanConfig", "Gains", "ekf_update", "ekf_predict_linear", "window_filter", "window_nll",
           "window_innovations", "kalman_filter_terms", "kalman_nll", "kalman_nll_terms", "kalman_innovations",
           "pem_normal_equations", "pem_sensitivity", "pem_cost", "PEM_FD_STEP", "check_uniform", "NonUniformFramesError", "INTEGRATOR", "LOG_2PI"]

INTEGRATOR = "qrk4"  # the identifier's integrator (identify/loss.py)
LOG_2PI = float(np.log(2.0 * np.pi))


class KalmanConfig(NamedTuple):
    """Static settings of the filter (hashable, never traced)."""

    prior_pos_sigmas: float = 10.0  # initial position std, in σ_p
    prior_angle_sigmas: float = 10.0  # initial axis std, in σ_θ
    prior_roll_rad: float = 0.5  # initial roll std (rad); the magnet locks to the field within ms
    checkpoint: bool = True  # rematerialise each frame's substeps in reverse mode (bounded memory)


# ------------------------------------------------------------------------------------------------
# Generic EKF pieces (any state manifold: ``retract(x, δ)``; used by the plant filter and the tests)
# ------------------------------------------------------------------------------------------------


def _ekf_update_full(x, P, y, mask, h_fn, retract, innov):
    """:func:`ekf_update` that also returns the gain K (n, m) and the innovation Cholesky L (m, m)
    (K = 0 and L = I where ``mask`` is 0)."""
    n = P.shape[0]
    zero = jnp.zeros(n, dtype=P.dtype)
    # H = −∂e/∂δ: the Jacobian of the innovation itself, so that it carries the innovation's
    # scaling (residuals in noise units) and wrapping — the Jacobian of the raw measurement h
    # would be in m (rad) per noise unit, σ times too small, and the update would ignore P
    ed = lambda d: innov(y, h_fn(retract(x, d)))  # noqa: E731
    e = ed(zero)
    H = -jax.jacfwd(ed)(zero)
    m = e.shape[0]
    S = H @ P @ H.T + jnp.eye(m, dtype=P.dtype)
    L = jnp.linalg.cholesky(S)
    w = jax.scipy.linalg.solve_triangular(L, e, lower=True)
    nll = 0.5 * w @ w + jnp.sum(jnp.log(jnp.diagonal(L))) + 0.5 * m * LOG_2PI
    K = jax.scipy.linalg.cho_solve((L, True), H @ P).T  # P Hᵀ S⁻¹
    IKH = jnp.eye(n, dtype=P.dtype) - K @ H
    P_new = IKH @ P @ IKH.T + K @ K.T
    x_new = retract(x, K @ e)
    sel = mask > 0
    x_out = jax.tree_util.tree_map(lambda a, b: jnp.where(sel, a, b), x_new, x)
    return (x_out, jnp.where(sel, 0.5 * (P_new + P_new.T), P), jnp.where(sel, nll, 0.0), jnp.where(sel, K, 0.0),
            jnp.where(sel, L, jnp.eye(m, dtype=P.dtype)))


def ekf_update(x, P, y, mask, h_fn, retract, innov):
    """One masked EKF measurement update; returns (x⁺, P⁺, nll_k).

    ``h_fn(x) -> ŷ`` (m,), ``innov(y, ŷ) -> e`` (angle wrapping, scaling by σ), ``retract(x, δ)``
    the state perturbation; measurement noise is the identity in the units of e; the measurement
    Jacobian is that of the innovation, H = −∂e/∂δ.
    nll_k = ½ eᵀS⁻¹e + ½ log det S + (m/2) log 2π where ``mask`` is 1, else 0 (and no update).
    """
    return _ekf_update_full(x, P, y, mask, h_fn, retract, innov)[:3]


def ekf_predict_linear(x, P, F, Q):
    """Linear prediction x ← F x, P ← F P Fᵀ + Q (the linear-Gaussian reference of the tests)."""
    return F @ x, F @ P @ F.T + Q


# ------------------------------------------------------------------------------------------------
# The plant filter (one window)
# ------------------------------------------------------------------------------------------------


def _qmul(a, b):
    return jnp.stack(kc.quat_mul(tuple(a), tuple(b)))


def _retract(x, d, sig):
    """(p + σ_p δp, q ⊗ exp(σ_θ δφ)) — δ in noise units."""
    p, q = x
    dq = jnp.stack(kc.quat_exp(tuple(sig[1] * d[3:])))
    return p + sig[0] * d[:3], _qmul(q, dq)


def _boxminus(x1, x0, sig):
    """δ with x1 ≈ x0 ⊞ δ (first order; exact derivative at δ = 0), noise units."""
    dq = _qmul(kc.quat_conj(tuple(x0[1])), x1[1])
    sgn = jnp.where(dq[0] < 0, -1.0, 1.0)
    return jnp.concatenate([(x1[0] - x0[0]) / sig[0], 2.0 * sgn * dq[1:] / sig[1]])


def _measure(x, ell):
    """Tracked point p + ℓ x_B (m) and (θd, θi) (rad)."""
    p, q = x
    xb = jnp.stack(kc.rotate(tuple(q), (1.0, 0.0, 0.0)))
    td, ti = angles_from_axis(xb)
    return jnp.concatenate([p + ell * xb, jnp.stack([td, ti])])


def _innovation(y, yhat, sig):
    dd = y[3] - yhat[3]
    dd = jnp.arctan2(jnp.sin(dd), jnp.cos(dd))
    return jnp.concatenate([(y[:3] - yhat[:3]) / sig[0], jnp.stack([dd, y[4] - yhat[4]]) / sig[1]])


def _window_model(M_mu, moment_A_m2, weight_N, ell_m, temperature_K, field, sig, dt, cfg):
    """The pieces every filter of one window shares: (step (x, g) -> x, retract, measurement,
    innovation, Q_b (6, 6) body kick covariance (SI), G scaling (6,), P0 (6, 6) noise units)."""
    dtype = field.dtype
    zeros3 = jnp.zeros(3, dtype)
    params = SwimmerParams(M_mu, jnp.ones((), dtype), jnp.ones((), dtype),
                           jnp.stack([jnp.zeros((), dtype), moment_A_m2, jnp.zeros((), dtype)]), weight_N,
                           zeros3, zeros3, jnp.zeros((3, 3), dtype), temperature_K)
    # a run-time 1.0 (not foldable): the plant kernel divides the stage rates by it so that XLA
    # materialises them once instead of recomputing them in every consumer (helixjax.rollout)
    one = 1.0 + 0.0 * field[0, 0]
    rates_b = plant_rates_of_field(plant_kernel(params, M_mu, one))

    def step(x, g):
        fields = tuple(kc.unstack(jax.lax.dynamic_index_in_dim(field, 2 * g + j, axis=1, keepdims=False))
                       for j in range(3))
        p, q = step_with_fields(INTEGRATOR, rates_b, kc.unstack(x[0]), kc.unstack(x[1]), dt, fields)
        return jnp.stack(p), jnp.stack(q)

    Qb = 2.0 * BOLTZMANN_J_PER_K * temperature_K * dt * M_mu
    inv_s = jnp.concatenate([jnp.full(3, 1.0 / sig[0]), jnp.full(3, 1.0 / sig[1])])
    retract = lambda x, d: _retract(x, d, sig)  # noqa: E731
    h_fn = lambda x: _measure(x, ell_m)  # noqa: E731
    innov = lambda y, yh: _innovation(y, yh, sig)  # noqa: E731
    # δ = (δp, roll about x_B, tilts about y_B, z_B) in noise units; the roll prior is given in rad
    P0 = jnp.diag(jnp.concatenate([jnp.full(3, cfg.prior_pos_sigmas**2, dtype),
                                   jnp.atleast_1d((cfg.prior_roll_rad / sig[1]) ** 2).astype(dtype),
                                   jnp.full(2, cfg.prior_angle_sigmas**2, dtype)]))
    return step, retract, h_fn, innov, Qb, inv_s, P0


def window_filter(M_mu, moment_A_m2, weight_N, ell_m, temperature_K, field, obs, mask, x0, sig, *, dt, substeps,
                  cfg: KalmanConfig = KalmanConfig()):
    """The EKF over one window (module docstring): per-frame NLL (J,), gains K (J, 6, 5) and
    innovation Cholesky factors L (J, 5, 5) (noise units; K = 0, L = I at lost frames).

    ``M_mu`` (6, 6) the mobility at the window's viscosity; ``field`` (3, 2S+1) the field at the
    stage times k dt/2 (T); ``obs`` (5, J) observed tracked point (m) and θd, θi (rad), one per
    output frame; ``mask`` (J,); ``x0`` = (p (3,), q (4,)) the reference start; ``sig`` (2,)
    σ_p (m), σ_θ (rad)."""
    step, retract, h_fn, innov, Qb, inv_s, P0 = _window_model(M_mu, moment_A_m2, weight_N, ell_m, temperature_K,
                                                              field, sig, dt, cfg)
    dtype = field.dtype

    def substep(carry, g):
        x, P = carry
        x1 = step(x, g)
        F = jax.jacfwd(lambda d: _boxminus(step(retract(x, d), g), x1, sig))(jnp.zeros(6, dtype))
        R = jnp.stack([jnp.stack(r) for r in kc.quat_to_rows(kc.unstack(x1[1]))])
        G = jax.scipy.linalg.block_diag(R, jnp.eye(3, dtype=dtype)) * inv_s[:, None]
        P = F @ P @ F.T + G @ Qb @ G.T
        return (x1, 0.5 * (P + P.T)), None

    def propagate(x, P, k):
        (x, P), _ = jax.lax.scan(substep, (x, P), k * substeps + jnp.arange(substeps))
        return x, P

    if cfg.checkpoint:
        propagate = jax.checkpoint(propagate)

    def frame(carry, k):
        x, P = carry
        x, P, nll, K, L = _ekf_update_full(x, P, obs[:, k], mask[k], h_fn, retract, innov)
        x, P = propagate(x, P, k)  # after the last frame: unused (the field table covers it)
        return (x, P), (nll, K, L)

    _, (nlls, K, L) = jax.lax.scan(frame, (x0, P0), jnp.arange(obs.shape[1]))
    return nlls, K, L


def window_nll(M_mu, moment_A_m2, weight_N, ell_m, temperature_K, field, obs, mask, x0, sig, *, dt, substeps,
               cfg: KalmanConfig = KalmanConfig()):
    """Filter NLL of one window: (nll, per-frame nll (J,)) — :func:`window_filter`."""
    nlls, _, _ = window_filter(M_mu, moment_A_m2, weight_N, ell_m, temperature_K, field, obs, mask, x0, sig,
                               dt=dt, substeps=substeps, cfg=cfg)
    return jnp.sum(nlls), nlls


def window_innovations(M_mu, moment_A_m2, weight_N, ell_m, field, obs, mask, x0, sig, K, L, *, dt, substeps,
                       cfg: KalmanConfig = KalmanConfig()):
    """Whitened innovations w_k = L_k⁻¹ e_k (J, 5) of the frozen-gain predictor (0 at lost frames).

    The predictor of the EKF with its gains K_k and innovation factors L_k held (computed once by
    :func:`window_filter` at some θ₀): x̂ ← x̂ ⊞ K_k e_k at each valid frame, then the mean flow
    Φ_dt over the frame's substeps.  At θ = θ₀ the innovations are the EKF's, so
    ½|w|² + Σ log diag L + (5/2) log 2π per valid frame is the filter NLL there.  No covariance
    and no Jacobian of the step: a primal program as light as the shooting residuals."""
    step, retract, h_fn, innov, _, _, _ = _window_model(M_mu, moment_A_m2, weight_N, ell_m, 0.0 * M_mu[0, 0], field,
                                                        sig, dt, cfg)

    def frame(x, k):
        e = innov(obs[:, k], h_fn(x))
        w = jax.scipy.linalg.solve_triangular(L[k], e, lower=True) * mask[k]
        x = retract(x, (K[k] @ e) * mask[k])
        x, _ = jax.lax.scan(lambda xx, g: (step(xx, g), None), x, k * substeps + jnp.arange(substeps))
        return x, w

    _, w = jax.lax.scan(frame, x0, jnp.arange(obs.shape[1]))
    return w


class NonUniformFramesError(ValueError):
    """The log's observations are not on one uniform frame grid (jittered camera times): the
    filter cannot update there; the shooting fit can (``--estimator auto`` falls back to it)."""


def check_uniform(data: WindowData):
    """:class:`NonUniformFramesError` unless every observation sits on an output frame (a uniform camera, the
    layout the filter updates at): idx0 = frame index and zero interpolation weight."""
    idx0, w, mask = np.asarray(data.idx0), np.asarray(data.w), np.asarray(data.mask)
    J = idx0.shape[0]
    ok = (np.abs(w) < 1e-6) & (idx0 == np.arange(J)[:, None])
    if not np.all(ok | (mask == 0)):
        raise NonUniformFramesError("--estimator kalman needs a uniform camera rate (observations on the frame grid "
                                    "of the log's median period); use --estimator shooting for jittered frame times")


def _window_params(par, spec: WindowSpec, theta, data: WindowData, base, temperature_K, log_T_factor):
    """Per-window (M(μ) (N, 6, 6), moment (N,), weight (N,), ℓ (), T (N,), x0 batched)."""
    M = mobility_from_theta(par, theta, base)
    fv, fm, fw = known_factors(par, theta)
    mu = data.viscosity * fv
    M_mu = M[None] * (base.reference_viscosity_Pa_s / mu)[:, None, None]
    ell = tracked_offset_m(par, theta, base)
    x0 = initial_state(data, jnp.zeros((6, spec.n_windows)), ell)
    T = temperature_K * jnp.exp(log_T_factor)
    return M_mu, data.moment * fm, data.weight * fw, ell, T, (x0.position_m.T, x0.quat.T)


def kalman_filter_terms(par, spec: WindowSpec, theta, data: WindowData, base, temperature_K, log_T_factor=0.0,
                        cfg: KalmanConfig = KalmanConfig()):
    """Every window's EKF (all logs stacked on N; vmapped): per-frame NLL (N, J) and the
    :class:`Gains` (K (N, J, 6, 5), L (N, J, 5, 5)) of :func:`window_filter`."""
    M_mu, mom, W, ell, T, x0 = _window_params(par, spec, theta, data, base, temperature_K, log_T_factor)
    obs = jnp.concatenate([data.obs_pos, data.obs_ang])  # (5, J, N)
    f = lambda M, m, w, t, fld, ob, mk, p0, q0: window_filter(  # noqa: E731
        M, m, w, ell, t, fld, ob, mk, (p0, q0), data.sigma, dt=spec.dt_s, substeps=spec.substeps, cfg=cfg)
    nlls, K, L = jax.vmap(f, in_axes=(0, 0, 0, 0, 2, 2, 1, 0, 0))(M_mu, mom, W, T, data.field, obs, data.mask, *x0)
    return nlls, Gains(K, L)


def kalman_nll_terms(par, spec: WindowSpec, theta, data: WindowData, base, temperature_K, log_T_factor=0.0,
                     cfg: KalmanConfig = KalmanConfig()):
    """Per-frame NLL (N, J) of every window (all logs stacked on N; vmapped)."""
    return kalman_filter_terms(par, spec, theta, data, base, temperature_K, log_T_factor, cfg)[0]


def kalman_nll(par, spec, theta, data, base, temperature_K, log_T_factor=0.0, cfg: KalmanConfig = KalmanConfig()):
    """Total filter NLL (scalar) over every window of every log; jit/grad-safe in θ, log_T_factor."""
    return jnp.sum(kalman_nll_terms(par, spec, theta, data, base, temperature_K, log_T_factor, cfg))


class Gains(NamedTuple):
    """The filter's gains and innovation factors, frozen for the prediction-error fit."""

    K: jnp.ndarray  # (N, J, 6, 5) Kalman gain (noise units)
    L: jnp.ndarray  # (N, J, 5, 5) Cholesky factor of the innovation covariance S


def kalman_innovations(par, spec: WindowSpec, theta, data: WindowData, base, gains: Gains,
                       cfg: KalmanConfig = KalmanConfig()):
    """Whitened innovations (N, J, 5) of the frozen-gain predictor (:func:`window_innovations`)
    of every window at θ."""
    M_mu, mom, W, ell, _, x0 = _window_params(par, spec, theta, data, base, 0.0, 0.0)
    obs = jnp.concatenate([data.obs_pos, data.obs_ang])
    f = lambda M, m, w, fld, ob, mk, p0, q0, K, L: window_innovations(  # noqa: E731
        M, m, w, ell, fld, ob, mk, (p0, q0), data.sigma, K, L, dt=spec.dt_s, substeps=spec.substeps, cfg=cfg)
    return jax.vmap(f, in_axes=(0, 0, 0, 2, 2, 1, 0, 0, 0, 0))(M_mu, mom, W, data.field, obs, data.mask, *x0, gains.K, gains.L)


PEM_FD_STEP = 1e-5  # central-difference step in θ (O(1) scaled coordinates), as the shooting fit's


def pem_normal_equations(par, spec, theta, data, base, gains: Gains, cfg: KalmanConfig = KalmanConfig(),
                         h=PEM_FD_STEP):
    """Gauss–Newton quantities of the prediction-error cost V(θ) = ½ Σ |w_k(θ)|² with the gains
    frozen: (V, g = Jᵀw (n,), H = JᵀJ (n, n)), J = ∂w/∂θ by central differences (one vmapped
    primal program over 2n + 1 points, error O(h²))."""
    n = par.n
    E = jnp.eye(n, dtype=jnp.result_type(theta))
    steps = jnp.concatenate([jnp.zeros((1, n), E.dtype), h * E, -h * E])
    w = jax.vmap(lambda d: kalman_innovations(par, spec, theta + d, data, base, gains, cfg))(steps)
    Jw = ((w[1:n + 1] - w[n + 1:]) / (2.0 * h)).reshape(n, -1)
    r = w[0].reshape(-1)
    return 0.5 * r @ r, Jw @ r, Jw @ Jw.T


def pem_sensitivity(par, spec, theta, data, base, gains: Gains, gains_pm: Gains, cfg: KalmanConfig = KalmanConfig(),
                    h=PEM_FD_STEP):
    """A = Σ_k ψ_K,k ψ_k ᵀ (n, n): the derivative of the prediction-error estimating equation
    F(θ) = Σ_k ψ_K,kᵀ w_k (gains frozen at θ̂ in ψ_K, the innovations w of the filter with its
    *own* gains at θ) — ψ_K = ∂w/∂θ with the gains held (:func:`pem_normal_equations`), ψ = the
    total derivative, the gains K(θ ± h e_j) given in ``gains_pm`` (leading axis 2n: +h e_j then
    −h e_j; the innovations whitened by the frozen factors L of ``gains`` throughout).  The
    estimate's asymptotic covariance is A⁻¹ H A⁻ᵀ (H = Σ ψ_K ψ_Kᵀ, the score variance at white
    innovations): H⁻¹ only when the gains do not move with θ."""
    n = par.n
    E = jnp.eye(n, dtype=jnp.result_type(theta))
    steps = jnp.concatenate([h * E, -h * E])
    w_K = jax.vmap(lambda d: kalman_innovations(par, spec, theta + d, data, base, gains, cfg))(steps)
    w_T = jax.vmap(lambda d, K: kalman_innovations(par, spec, theta + d, data, base, Gains(K, gains.L), cfg))(
        steps, gains_pm.K)
    psi_K = ((w_K[:n] - w_K[n:]) / (2.0 * h)).reshape(n, -1)
    psi = ((w_T[:n] - w_T[n:]) / (2.0 * h)).reshape(n, -1)
    return psi_K @ psi.T


def pem_cost(par, spec, theta, data, base, gains: Gains, cfg: KalmanConfig = KalmanConfig()):
    """V(θ) = ½ Σ |w_k(θ)|² with the gains frozen (scalar)."""
    w = kalman_innovations(par, spec, theta, data, base, gains, cfg)
    return 0.5 * jnp.sum(w * w)
