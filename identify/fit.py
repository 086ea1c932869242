"""Fit the swimmer model to windows: Adam warm-up, then Levenberg–Marquardt (IRLS).

Unknowns: θ (global, :mod:`.parametrization`) and Z (6 per window, :mod:`.windows`).
Both stages minimise the robust loss L(θ, Z) = Σ ρ(r) (+ roll prior) of :mod:`.loss`.

One compiled program does the heavy work: :func:`normal_equations` — the residuals r, the
loss L, its gradient g = Jᵀ W r and the Gauss–Newton matrix H = Jᵀ W J at (θ, Z).  The
Jacobian J is taken by central differences (:func:`jacobian_central`, step h = 1e-5 in the
O(1) scaled coordinates): the 2(n_θ + 6) + 1 primal rollouts run as one vmapped program —
the windows are independent, so a step that moves Z_c of every window at once gives each
window's own ∂r/∂Z_c.  It agrees with the forward-mode Jacobian (:func:`jacobian`,
``jax.jvp`` vmapped over the same n_θ + 6 tangents) to ~1e-9 relative (test), and on XLA:CPU
it compiles ~2× and runs ~3× faster (the vmapped jvp of the component-wise rollout is a
3.5× larger program: benchmarks/identify_fit.py, docs/identify.md).  W = ρ′(r)/r are the
IRLS weights, so g is the gradient of L (to the Jacobian's accuracy).

* Adam (optax) for ``n_adam`` steps on (θ, Z) with that gradient — a first-order warm-up;
  the best point seen is kept.
* Levenberg–Marquardt on the stacked residual vector r: the damped normal equations

      [H_θθ + λ diag H_θθ     H_θZ         ] [Δθ]     [g_θ]
      [H_Zθ           H_ZZ + λ diag H_ZZ   ] [ΔZ] = − [g_Z]

  are solved by the Schur complement over the 6×6 per-window blocks; the normal equations
  at the trial point give its loss, and the step is accepted when L decreases (λ ← λ/3,
  the trial's normal equations are kept for the next step), else rejected (λ ← 4λ).  Every
  step is first bounded to |Δθ|∞ ≤ 0.5 in the scaled coordinates (a trust region: the
  parametrisation's coordinates are O(1), so no step can move a scale by more than e^0.5).  One
  Jacobian per iteration, and no other compiled rollout: the compile of this one program
  is most of a cold fit (docs/identify.md).
* After the first convergence the tracking noise σ_p, σ_θ is re-estimated from the
  residuals (1.4826 × median absolute residual, when ``estimate_noise``), frames with any
  |r| > ``outlier_sigma`` are flagged as outliers (weight 0) and LM runs again.

Every function is pure on arrays; the ``*_jit`` entry points are compiled once per window
layout, the ``*_batch`` ones vmap over a leading batch axis of logs of equal layout (the
coverage study).  The Schur solve, the accept/reject logic and the bookkeeping run in
numpy on the host (:func:`lm_solve` is array-namespace generic: jnp under jit/vmap, numpy
in the fit) — small 6×6 blocks, nothing to compile.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp
import optax

from helixjax.compile_options import FAST_COMPILE_OPTIONS, jit_fast_compile

from .loss import N_NUISANCE, ROLL_PRIOR_RAD, residuals, robust_rho, robust_weight, total_loss

__all__ = ["NormalEq", "LMState", "jacobian", "jacobian_central", "FD_STEP", "normal_equations", "schur", "lm_solve",
           "lm_solve_host", "lm_accept", "lm_iterate", "adam_warmup", "bound_step", "noise_and_outliers", "noise_host", "normal_jit", "normal_batch", "FIT_COMPILE_OPTIONS", "cost_jit", "lm_state", "to_host"]


class NormalEq(NamedTuple):
    """Gauss–Newton quantities at one point (θ, Z) (leading batch axis in the batched fit)."""

    Hgg: jnp.ndarray  # (n_θ, n_θ)
    Hgz: jnp.ndarray  # (n_θ, 6, N)
    Hzz: jnp.ndarray  # (6, 6, N)
    gg: jnp.ndarray  # (n_θ,)   ∂L/∂θ
    gz: jnp.ndarray  # (6, N)   ∂L/∂Z
    W: jnp.ndarray  # (5, J, N) IRLS weights × frame weights
    r: jnp.ndarray  # (5, J, N) scaled residuals (masked)
    cost: jnp.ndarray  # ()      L(θ, Z)


class LMState(NamedTuple):
    theta: jnp.ndarray
    Z: jnp.ndarray
    lam: jnp.ndarray
    cost: jnp.ndarray
    accepted: jnp.ndarray
    step: jnp.ndarray  # |Δθ|∞ of the last accepted step
    ne: NormalEq  # normal equations at (theta, Z)


def jacobian(par, spec, theta, Z, data, base):
    """r (5, J, N), roll prior (N,), J_θ (n_θ, 5, J, N), J_Z (6, 5, J, N) (forward mode)."""
    f = lambda th, z: residuals(par, spec, th, z, data, base)  # noqa: E731
    ng, N = par.n, spec.n_windows
    Tg = jnp.concatenate([jnp.eye(ng), jnp.zeros((N_NUISANCE, ng))])
    TZ = jnp.concatenate([jnp.zeros((ng, N_NUISANCE, N)),
                          jnp.broadcast_to(jnp.eye(N_NUISANCE)[:, :, None], (N_NUISANCE, N_NUISANCE, N))])
    (r, rr), (dr, _) = jax.vmap(lambda a, b: jax.jvp(f, (theta, Z), (a, b)), out_axes=((None, None), 0))(Tg, TZ)
    return r, rr, dr[:ng], dr[ng:]


FD_STEP = 1e-5  # central-difference step in the scaled coordinates (θ and Z are O(1))


def jacobian_central(par, spec, theta, Z, data, base, h=FD_STEP):
    """:func:`jacobian` by central differences: r, roll prior, J_θ (n_θ, 5, J, N), J_Z (6, 5, J, N).

    One vmapped primal program over 2(n_θ + 6) + 1 points (the centre, ±h along each θ
    coordinate, ±h along each nuisance component Z_c of every window at once).  Error
    O(h²) + O(ε|r|/h): ~1e-9 relative at h = 1e-5 in float64."""
    ng = par.n
    K = ng + N_NUISANCE
    E = jnp.eye(K)
    steps = jnp.concatenate([jnp.zeros((1, K)), h * E, -h * E])  # (2K + 1, K)
    f = lambda d: residuals(par, spec, theta + d[:ng], Z + d[ng:, None], data, base)  # noqa: E731
    r, rr = jax.vmap(f)(steps)
    d = (r[1:K + 1] - r[K + 1:]) / (2.0 * h)
    return r[0], rr[0], d[:ng], d[ng:]


def normal_equations(par, spec, theta, Z, data, base, frame_w, k, kind, jac="central") -> NormalEq:
    """H = JᵀWJ in blocks, g = JᵀWr and L at (θ, Z); ``jac`` 'central' (:func:`jacobian_central`,
    the fit's) or 'forward' (:func:`jacobian`, forward-mode autodiff)."""
    r, rr, Jg, Jz = (jacobian_central if jac == "central" else jacobian)(par, spec, theta, Z, data, base)
    W = robust_weight(r, k, kind) * frame_w[None]
    JgW = Jg * W[None]
    JzW = Jz * W[None]
    Hgg = jnp.einsum("arjn,brjn->ab", JgW, Jg)
    Hgz = jnp.einsum("arjn,crjn->acn", JgW, Jz)
    Hzz = jnp.einsum("arjn,crjn->acn", JzW, Jz)
    Hzz = Hzz.at[5, 5].add(1.0 / ROLL_PRIOR_RAD**2)
    gg = jnp.einsum("arjn,rjn->a", JgW, r)
    gz = jnp.einsum("arjn,rjn->an", JzW, r).at[5].add(rr / ROLL_PRIOR_RAD)
    cost = jnp.sum(robust_rho(r, k, kind) * frame_w[None]) + 0.5 * jnp.sum(rr * rr)
    return NormalEq(Hgg, Hgz, Hzz, gg, gz, W, r, cost)


def schur(Hgg, Hgz, Hzz, xp=jnp):
    """Marginal information of θ: S = H_θθ − Σ_n H_θZ H_ZZ⁻¹ H_Zθ, and H_ZZ⁻¹ (6, 6, N).

    H_ZZ gets a ridge of 1e-12 × its largest diagonal entry (a window whose frames were all
    dropped as outliers keeps only its roll prior: its pose is then held, not singular)."""
    ridge = 1e-12 * xp.max(xp.abs(xp.diagonal(Hzz, axis1=0, axis2=1)), axis=-1)
    Hzz = Hzz + xp.eye(Hzz.shape[0])[:, :, None] * ridge[None, None, :]
    Hzz_inv = xp.moveaxis(xp.linalg.inv(xp.moveaxis(Hzz, -1, 0)), 0, -1)
    S = Hgg - xp.einsum("acn,cdn,bdn->ab", Hgz, Hzz_inv, Hgz)
    return S, Hzz_inv


def lm_solve(ne: NormalEq, lam, xp=jnp, free=None):
    """Damped Gauss–Newton step (Δθ, ΔZ) by the Schur complement (pure; jit/vmap-able with
    ``xp = jax.numpy``; the fit runs it in numpy on the host: 6×6 blocks, nothing to compile).
    ``free`` (n_θ,) bool: coordinates held where False (their rows of the normal equations are
    replaced by Δθ_i = 0 — a continuation stage without another compiled program)."""
    Hgg, Hgz, Hzz, gg, gz = ne.Hgg, ne.Hgz, ne.Hzz, ne.gg, ne.gz
    if free is not None:
        m = xp.asarray(free, dtype=Hgg.dtype)
        Hgg = Hgg * m[:, None] * m[None, :] + xp.diag(1.0 - m) * (xp.max(xp.diag(Hgg)) + 1.0)
        Hgz = Hgz * m[:, None, None]
        gg = gg * m
    dg = xp.diag(Hgg)
    dg = dg + 1e-9 * xp.maximum(xp.max(dg), 1e-300)
    dz = xp.diagonal(Hzz, axis1=0, axis2=1).T  # (6, N)
    Hgg_d = Hgg + lam * xp.diag(dg)
    Hzz_d = Hzz + lam * xp.eye(N_NUISANCE)[:, :, None] * dz[:, None, :]
    S, Hzz_inv = schur(Hgg_d, Hgz, Hzz_d, xp)
    rhs = -gg + xp.einsum("acn,cdn,dn->a", Hgz, Hzz_inv, gz)
    dth = xp.linalg.solve(S, rhs)
    dZ = xp.einsum("cdn,dn->cn", Hzz_inv, -gz - xp.einsum("acn,a->cn", Hgz, dth))
    return dth, dZ


def lm_solve_host(ne: NormalEq, lam, free=None):
    """:func:`lm_solve` in numpy, for one log or a leading batch axis of logs."""
    ne = to_host(ne)
    lam = np.asarray(lam)
    if lam.ndim == 0:
        return lm_solve(ne, lam, np, free)
    steps = [lm_solve(NormalEq(*(a[b] for a in ne)), lam[b], np, free) for b in range(lam.shape[0])]
    return np.stack([s[0] for s in steps]), np.stack([s[1] for s in steps])


def to_host(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def _select(ok, a, b, xp=jnp):
    """where(ok, a, b) with ``ok`` () or (B,) broadcast over the trailing axes of a, b."""
    return xp.where(xp.reshape(ok, xp.shape(ok) + (1,) * (xp.ndim(a) - xp.ndim(ok))), a, b)


def lm_state(theta, Z, ne: NormalEq, lam=1e-2) -> LMState:
    """Initial LM state at (θ, Z) with its normal equations (host arrays)."""
    ne = to_host(ne)
    shape = np.shape(ne.cost)
    return LMState(np.asarray(theta), np.asarray(Z), np.full(shape, lam), ne.cost, np.zeros(shape, bool),
                   np.full(shape, np.inf), ne)


def lm_accept(state: LMState, dth, dZ, ne_trial: NormalEq, xp=np) -> LMState:
    """Accept the trial (θ + Δθ, Z + ΔZ) when its loss is finite and lower (λ/3), else reject (4λ)."""
    ok = xp.isfinite(ne_trial.cost) & (ne_trial.cost < state.cost)
    sel = lambda a, b: _select(ok, a, b, xp)  # noqa: E731
    return LMState(sel(state.theta + dth, state.theta), sel(state.Z + dZ, state.Z),
                   xp.where(ok, xp.maximum(state.lam / 3.0, 1e-10), xp.minimum(state.lam * 4.0, 1e12)),
                   xp.where(ok, ne_trial.cost, state.cost), ok,
                   xp.where(ok, xp.max(xp.abs(dth), axis=-1), state.step),
                   NormalEq(*(sel(a, b) for a, b in zip(ne_trial, state.ne))))


def bound_step(dth, dZ, max_step):
    """(Δθ, ΔZ) scaled by min(1, max_step / |Δθ|∞) — a trust bound in the scaled θ
    coordinates (O(1) by construction: log-scales and correlation-like Cholesky entries)."""
    m = np.max(np.abs(dth), axis=-1) if np.ndim(dth) else abs(dth)
    f = np.minimum(1.0, max_step / np.maximum(m, 1e-300))
    return dth * np.reshape(f, np.shape(f) + (1,)), dZ * np.reshape(f, np.shape(f) + (1,) * (np.ndim(dZ) - np.ndim(f)))


def lm_iterate(state: LMState, normal, max_step=0.5, free=None) -> LMState:
    """One Levenberg–Marquardt / IRLS iteration; ``normal(θ, Z) -> NormalEq`` is the
    compiled program (the problem bound), everything else runs on the host.  The step is
    bounded (:func:`bound_step`, |Δθ|∞ ≤ ``max_step``) before it is tried."""
    dth, dZ = lm_solve_host(state.ne, state.lam, free)
    if max_step is not None:
        dth, dZ = bound_step(np.asarray(dth), np.asarray(dZ), float(max_step))
    return lm_accept(state, dth, dZ, to_host(normal(state.theta + dth, state.Z + dZ)))


_ADAM_STEP = {}


def _adam_step(lr):
    if lr not in _ADAM_STEP:
        opt = optax.adam(lr)

        def step(x, s, g):
            upd, s = opt.update(g, s, x)
            return optax.apply_updates(x, upd), s

        _ADAM_STEP[lr] = (opt, jax.jit(step))
    return _ADAM_STEP[lr]


def adam_warmup(theta, Z, ne: NormalEq, normal, *, n_steps, lr, callback=None):
    """``n_steps`` of optax Adam on (θ, Z) with the exact gradient (g_θ, g_Z) of the normal
    equations; returns the best (θ, Z, NormalEq) seen (per log in the batched fit).
    ``callback(ne)`` after each step (progress)."""
    opt, step = _adam_step(float(lr))
    x = (jnp.asarray(theta), jnp.asarray(Z))
    s = opt.init(x)
    best = (np.asarray(theta), np.asarray(Z), to_host(ne))
    for _ in range(int(n_steps)):
        x, s = step(x, s, (ne.gg, ne.gz))
        ne = to_host(normal(*x))
        if callback is not None:
            callback(ne)
        better = np.isfinite(ne.cost) & (ne.cost < best[2].cost)
        best = (_select(better, np.asarray(x[0]), best[0], np), _select(better, np.asarray(x[1]), best[1], np),
                NormalEq(*(_select(better, a, b, np) for a, b in zip(ne, best[2]))))
    return best


def noise_and_outliers(r, Z, mask, sigma, outlier_sigma, estimate_noise, xp=jnp):
    """New σ (2,), Z rescaled to it, frame weights (J, N) with outliers set to 0, n outliers.

    ``r`` — the scaled residuals (5, J, N) of the normal equations at the current point.
    Array-namespace generic: ``xp`` jax.numpy (jit/vmap, the batched fit) or numpy
    (:func:`noise_host`, the single fit: nothing to compile)."""
    m = mask
    n = xp.maximum(xp.sum(m), 1.0)

    def mad(x, cnt):  # median |x| over valid entries (masked entries set to +inf)
        a = xp.where(m[None] > 0, xp.abs(x), xp.inf).ravel()
        s = xp.sort(a)
        return s[xp.clip(xp.floor(0.5 * cnt).astype(xp.int32), 0, a.size - 1)]

    sp = 1.4826 * mad(r[:3], 3 * n) * sigma[0]
    sa = 1.4826 * mad(r[3:], 2 * n) * sigma[1]
    sig = xp.where(estimate_noise, xp.stack([sp, sa]), sigma)
    sig = xp.where(xp.isfinite(sig) & (sig > 0), sig, sigma)
    scale = sigma / sig
    rs = xp.concatenate([r[:3] * scale[0], r[3:] * scale[1]])
    out = (xp.max(xp.abs(rs), axis=0) > outlier_sigma) & (m > 0)
    # more than 10 % "outliers" means the model is not there yet, not that the tracker failed: flag none
    out = out & (xp.sum(out) <= 0.1 * n)
    Zn = xp.concatenate([Z[0:3] * scale[0], Z[3:5] * scale[1], Z[5:6]])
    return sig, Zn, xp.where(out, 0.0, 1.0) * m, xp.sum(out)


def noise_host(r, Z, mask, sigma, outlier_sigma, estimate_noise):
    """:func:`noise_and_outliers` in numpy on host copies (one log)."""
    r, Z, mask, sigma = (np.asarray(a) for a in (r, Z, mask, sigma))
    return noise_and_outliers(r, Z, mask, sigma, outlier_sigma, estimate_noise, xp=np)


# XLA:CPU options of the fit's compiled programs: the fast-compile set of the core plus LLVM
# optimisation level 1 instead of 2 — the normal-equations program compiles ~1/3 faster at the
# same run time (level 0 would run it 4× slower): benchmarks/identify_fit.py, docs/identify.md
FIT_COMPILE_OPTIONS = {**FAST_COMPILE_OPTIONS, "xla_backend_optimization_level": 1}

# jit-compiled entry points (static: parametrisation, window layout, loss settings)
normal_jit = jit_fast_compile(normal_equations, FIT_COMPILE_OPTIONS, static_argnums=(0, 1, 7, 8),
                              static_argnames=("jac",))
normal_batch = jit_fast_compile(jax.vmap(normal_equations, in_axes=(None, None, 0, 0, 0, None, 0, None, None)),
                                static_argnums=(0, 1, 7, 8))
noise_jit = jax.jit(noise_and_outliers, static_argnums=(4, 5))
noise_batch = jax.jit(jax.vmap(noise_and_outliers, in_axes=(0, 0, 0, 0, None, None)), static_argnums=(4, 5))
# the loss alone (not used by the fit, which takes L from the normal equations): for tests
cost_jit = jax.jit(lambda par, spec, k, kind, th, Z, data, base, fw: total_loss(par, spec, th, Z, data, base, fw, k=k, kind=kind),
                   static_argnums=(0, 1, 2, 3))
