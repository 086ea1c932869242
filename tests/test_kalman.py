"""The Kalman-filter likelihood of identify/kalman.py: exactness, limits, gradients, transformations."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp

from helixjax.compile_options import jit_fast_compile
from helixjax.identify import FitConfig, design_excitation, prepare, simulate_log
from helixjax.identify.kalman import (KalmanConfig, ekf_predict_linear, ekf_update, kalman_filter_terms, kalman_nll,
                                      pem_cost, pem_normal_equations, window_nll)
from helixjax.identify.loss import residuals
from helixjax.model_file import model_from_mobility
from helixjax.presets import preset
from helixjax.rotations import quat_from_angles

jax.config.update("jax_enable_x64", True)


def _linear_filter_nll(x0, P0, F, Q, H, ys, mask):
    h = lambda x: H @ x  # noqa: E731
    retract = lambda x, d: x + d  # noqa: E731
    innov = lambda y, yh: y - yh  # noqa: E731

    def step(carry, inp):
        x, P = carry
        y, m = inp
        x, P, nll = ekf_update(x, P, y, m, h, retract, innov)
        x, P = ekf_predict_linear(x, P, F, Q)
        return (x, P), nll

    (_, _), nlls = jax.lax.scan(step, (x0, P0), (ys, mask))
    return jnp.sum(nlls)


def _exact_nll(x0, P0, F, Q, H, ys, mask):
    """−log p(y_observed) of the stacked Gaussian (dense covariance), the reference."""
    K = ys.shape[0]
    Fk = [np.linalg.matrix_power(F, k) for k in range(K)]
    mean = np.concatenate([H @ Fk[k] @ x0 for k in range(K)])
    m = H.shape[0]
    cov = np.zeros((K * m, K * m))
    for i in range(K):
        for j in range(K):
            # Cov(x_i, x_j) = F^i P0 F^jᵀ + Σ_{l < min(i,j)} F^{i-1-l} Q F^{j-1-l}ᵀ
            c = Fk[i] @ P0 @ Fk[j].T
            for l in range(min(i, j)):
                c = c + Fk[i - 1 - l] @ Q @ Fk[j - 1 - l].T
            cov[i * m:(i + 1) * m, j * m:(j + 1) * m] = H @ c @ H.T + (np.eye(m) if i == j else 0.0)
    keep = np.repeat(np.asarray(mask) > 0, m)
    r = ys.reshape(-1)[keep] - mean[keep]
    C = cov[np.ix_(keep, keep)]
    _, logdet = np.linalg.slogdet(C)
    return 0.5 * r @ np.linalg.solve(C, r) + 0.5 * logdet + 0.5 * keep.sum() * np.log(2 * np.pi)


def test_ekf_is_exact_on_a_linear_gaussian_model_with_lost_frames():
    rng = np.random.default_rng(0)
    F = np.array([[0.9, 0.2, 0.0], [-0.1, 0.95, 0.1], [0.0, 0.05, 0.8]])
    Q = np.diag([0.3, 0.1, 0.2])
    H = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])
    x0, P0 = np.array([0.5, -1.0, 2.0]), np.diag([2.0, 1.0, 0.5])
    K = 12
    ys = rng.normal(size=(K, 2))
    mask = np.ones(K)
    mask[[3, 7]] = 0  # lost frames: no update, no likelihood term
    got = _linear_filter_nll(*(jnp.asarray(a) for a in (x0, P0, F, Q, H, ys, mask)))
    assert float(got) == pytest.approx(_exact_nll(x0, P0, F, Q, H, ys, mask), rel=1e-10)
    # gradient of the filter NLL in Q (the process-noise level) against central differences
    g = jax.grad(lambda s: _linear_filter_nll(jnp.asarray(x0), jnp.asarray(P0), jnp.asarray(F), s * jnp.asarray(Q),
                                              jnp.asarray(H), jnp.asarray(ys), jnp.asarray(mask)))(1.0)
    h = 1e-5
    fd = (_exact_nll(x0, P0, F, (1 + h) * Q, H, ys, mask) - _exact_nll(x0, P0, F, (1 - h) * Q, H, ys, mask)) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=1e-6)


@pytest.fixture(scope="module")
def shm_problem():
    """A short noisy shm log cut into 0.5 s windows (the identifier's layout)."""
    p, info = preset("shm")
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=1.0, seed=0)
    lg = simulate_log(p, prog, duration_s=1.0, rate_Hz=30.0, seed=1)
    init = model_from_mobility(np.asarray(p.mobility_ref), reference_viscosity_Pa_s=info.reference_viscosity_Pa_s,
                               magnetic_moment_A_m2=info.magnetic_moment_A_m2, operating_frequency_Hz=2.3)
    logs, par, base, data, spec, th0, Z0, knowns = prepare([lg], FitConfig(window_s=0.5, progress=False, init=init))
    return par, base, data, spec, jnp.asarray(th0), Z0


def test_zero_temperature_tight_prior_is_the_deterministic_residual_likelihood(shm_problem):
    par, base, data, spec, th, Z0 = shm_problem
    tight = KalmanConfig(prior_pos_sigmas=1e-7, prior_angle_sigmas=1e-7, prior_roll_rad=1e-9)
    T0 = jnp.zeros(spec.n_windows)
    nll = jit_fast_compile(lambda t: kalman_nll(par, spec, t, data, base, T0, 0.0, tight))(th)
    r, _ = residuals(par, spec, th, Z0, data, base)
    n_valid = float(jnp.sum(data.mask))
    ref = 0.5 * float(jnp.sum(r * r)) + 2.5 * n_valid * np.log(2 * np.pi)
    assert float(nll) == pytest.approx(ref, rel=1e-7)


def test_filter_nll_derivative_matches_finite_differences(shm_problem):
    par, base, data, spec, th, _ = shm_problem
    T = jnp.full(spec.n_windows, 1.0e12)  # unphysically hot: process noise ~ tracking noise at the shm scale
    f = lambda t: kalman_nll(par, spec, t, data, base, T)  # noqa: E731
    fj = jit_fast_compile(f)  # (plain jax.jit: see the kalman module docstring)
    u = jnp.asarray(np.random.default_rng(2).normal(size=par.n)) * 0.01
    d = jnp.zeros(par.n).at[0].set(1.0).at[par.index("L_wz_wx")].set(0.5)  # c11 scale and the c13 coupling
    # directional derivative by forward mode (the reverse-mode gradient's compile takes minutes on a
    # loaded CPU: benchmarks/identify_kalman.py times it)
    gd = jit_fast_compile(lambda t: jax.jvp(f, (t,), (d,))[1])(th + u)
    h = 1e-5
    fd = (fj(th + u + h * d) - fj(th + u - h * d)) / (2 * h)
    assert float(gd) == pytest.approx(float(fd), rel=1e-5)


def test_window_filter_jit_equals_eager():
    p, info = preset("shm")
    M = np.asarray(p.mobility_ref)
    J, sub = 3, 2
    dt = 1.0 / 30.0 / sub
    t = np.arange(2 * J * sub + 1) * 0.5 * dt
    field = jnp.asarray(np.stack([np.zeros_like(t), info.B0_T * np.cos(4 * np.pi * t), info.B0_T * np.sin(4 * np.pi * t)]))
    obs = jnp.asarray(np.random.default_rng(3).normal(size=(5, J)) * np.array([50e-6] * 3 + [0.02] * 2)[:, None])
    x0 = (jnp.zeros(3), quat_from_angles(0.0, 0.0, 0.0))
    sig = jnp.asarray([50e-6, 0.01745])
    f = lambda fld: window_nll(jnp.asarray(M), 0.0135, 8e-4, 0.0, 293.0, fld, obs, jnp.asarray([1.0, 0.0, 1.0]), x0, sig,  # noqa: E731
                               dt=dt, substeps=sub)[0]
    with jax.disable_jit():
        eager = float(f(field))
    assert float(jit_fast_compile(f)(field)) == pytest.approx(eager, rel=1e-12)


def test_frozen_gain_innovations_reproduce_the_filter_and_its_normal_equations(shm_problem):
    """At the gains' own θ the frozen-gain predictor is the EKF (NLL identity); the prediction-error
    normal equations' gradient Jᵀw is the derivative of V(θ) (central differences of V)."""
    par, base, data, spec, th, _ = shm_problem
    T = jnp.full(spec.n_windows, 1.0e12)  # process noise ~ tracking noise at the shm scale
    nlls, gains = jit_fast_compile(lambda t: kalman_filter_terms(par, spec, t, data, base, T))(th)
    V, g, H = jit_fast_compile(lambda t, gn: pem_normal_equations(par, spec, t, data, base, gn))(th, gains)
    logdet = float(jnp.sum(jnp.log(jnp.diagonal(gains.L, axis1=-2, axis2=-1)) * data.mask.T[..., None]))
    nv = float(jnp.sum(data.mask))
    assert float(jnp.sum(nlls)) == pytest.approx(float(V) + logdet + 2.5 * nv * np.log(2 * np.pi), rel=1e-12)
    assert np.all(np.linalg.eigvalsh(np.asarray(H)) > -1e-9 * np.abs(np.asarray(H)).max())  # JᵀJ is PSD
    cost = jit_fast_compile(lambda t: pem_cost(par, spec, t, data, base, gains))
    d = jnp.zeros(par.n).at[0].set(1.0).at[par.index("L_wz_wx")].set(0.5)
    h = 1e-5
    fd = (cost(th + h * d) - cost(th - h * d)) / (2 * h)
    assert float(g @ d) == pytest.approx(float(fd), rel=1e-5)


def test_gain_aware_sensitivity_is_the_derivative_of_the_estimating_equation(shm_problem):
    """pem_sensitivity: with the gains held at θ̂ (``gains_pm`` = θ̂'s) A is the Gauss–Newton
    H = JᵀJ to rounding; with the filter's own gains at θ̂ ± h e_j (process noise of the size of
    the tracking noise) it differs from H — the gains move with θ — and stays finite."""
    from helixjax.identify.kalman import Gains, pem_sensitivity

    par, base, data, spec, th, _ = shm_problem
    T = jnp.full(spec.n_windows, 1.0e12)  # process noise ~ tracking noise: the gains move with θ
    filt = jit_fast_compile(lambda t: kalman_filter_terms(par, spec, t, data, base, T)[1])
    gains = filt(th)
    _, _, H = jit_fast_compile(lambda t, gn: pem_normal_equations(par, spec, t, data, base, gn))(th, gains)
    n, h = par.n, 1e-5
    E = np.eye(n)
    held = Gains(*(jnp.broadcast_to(x, (2 * n,) + x.shape) for x in gains))
    sens = jit_fast_compile(lambda t, g, gpm: pem_sensitivity(par, spec, t, data, base, g, gpm))
    np.testing.assert_allclose(np.asarray(sens(th, gains, held)), np.asarray(H), rtol=1e-9,
                               atol=1e-9 * float(np.abs(np.asarray(H)).max()))
    pts = [th + h * E[j] for j in range(n)] + [th - h * E[j] for j in range(n)]
    gl = [filt(p) for p in pts]
    moving = Gains(jnp.stack([g.K for g in gl]), jnp.stack([g.L for g in gl]))
    A = np.asarray(sens(th, gains, moving))
    assert not np.allclose(A, np.asarray(H), rtol=1e-3)  # the gains do move
    assert np.all(np.isfinite(A))


def test_kalman_fit_reduces_to_the_shooting_fit_when_diffusion_is_negligible():
    """shm (cm scale): Brownian motion on and 5 % lost frames, but the thermal spread is ~1e-6 of
    the tracking noise — the prediction-error fit must land on the shooting fit's estimate (well
    inside its error bars) with the same error bars."""
    from helixjax.identify import fit_logs
    from helixjax.identify.kalman_fit import fit_kalman

    p, info = preset("shm")
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=3.0, seed=0)
    lg = simulate_log(p, prog, duration_s=3.0, rate_Hz=30.0, seed=4, lost_fraction=0.05, brownian=True)
    init = model_from_mobility(np.asarray(p.mobility_ref) * 1.1, reference_viscosity_Pa_s=info.reference_viscosity_Pa_s,
                               magnetic_moment_A_m2=info.magnetic_moment_A_m2, operating_frequency_Hz=2.3)
    cfg = FitConfig(init=init, progress=False)
    rs = fit_logs([lg], cfg)
    rk = fit_kalman([lg], cfg, start=rs)
    assert rk.quality["estimator"] == "kalman" and rk.quality["converged"], rk.quality
    for n in ("C11", "C33", "D11"):
        assert abs(rk.values[n] - rs.values[n]) < 0.5 * rs.std[n], (n, rk.values[n], rs.values[n], rs.std[n])
        assert 0.6 < rk.std[n] / rs.std[n] < 1.6, (n, rk.std[n], rs.std[n])


def test_first_update_sees_the_prior_in_noise_units():
    """The first innovation covariance is S = H P₀ Hᵀ + I in noise units: with the tracked point at
    O_G (ℓ = 0) the position block is 1 + (prior σ)² exactly, whatever σ_p is in metres (a
    measurement Jacobian taken in metres per noise unit would make it ≈ 1: no state correction)."""
    from helixjax.identify.kalman import window_filter

    p, info = preset("shm")
    M = jnp.asarray(np.asarray(p.mobility_ref))
    J, sub = 2, 2
    dt = 1.0 / 30.0 / sub
    t = np.arange(2 * J * sub + 1) * 0.5 * dt
    field = jnp.asarray(np.stack([np.zeros_like(t), info.B0_T * np.cos(4 * np.pi * t), info.B0_T * np.sin(4 * np.pi * t)]))
    obs = jnp.zeros((5, J))
    x0 = (jnp.zeros(3), quat_from_angles(0.0, 0.0, 0.0))
    cfg = KalmanConfig(prior_pos_sigmas=7.0, prior_angle_sigmas=3.0)
    f = jit_fast_compile(lambda sg: window_filter(M, 0.0135, 8e-4, 0.0, 293.0, field, obs, jnp.ones(J), x0, sg, dt=dt,
                                                  substeps=sub, cfg=cfg)[2])  # (plain jax.jit: kalman docstring)
    for sig_p in (50e-6, 5e-7):
        L = f(jnp.asarray([sig_p, 0.01745]))
        S0 = np.asarray(L[0] @ L[0].T)
        np.testing.assert_allclose(np.diag(S0)[:3], 1.0 + 7.0**2, rtol=1e-9)
        np.testing.assert_allclose(np.diag(S0)[3:], 1.0 + 3.0**2, rtol=1e-6)  # axis tilts (roll unseen)


def test_kalman_batch_with_its_diffusion_stage_equals_the_loop_over_logs(shm_problem):
    """fit_kalman_batch (vmapped programs, per-log damping, per-log re-basing by the diffusion
    stage) on two logs = the same fit of each log alone; the per-log bases are the logs' own.
    "Alone" is a batch of two copies of the log (the same compiled programs as the pair: any
    coupling between batch members — a shared damping, a pooled re-basing — changes the pair's
    result for a log against its copies')."""
    from helixjax.identify.kalman_fit import fit_kalman_batch

    par, base, data, spec, th, Z0 = shm_problem
    p, info = preset("shm")
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=1.0, seed=0)
    lg2 = simulate_log(p, prog, duration_s=1.0, rate_Hz=30.0, seed=2)
    init = model_from_mobility(np.asarray(p.mobility_ref), reference_viscosity_Pa_s=info.reference_viscosity_Pa_s,
                               magnetic_moment_A_m2=info.magnetic_moment_A_m2, operating_frequency_Hz=2.3)
    data2, spec2 = prepare([lg2], FitConfig(window_s=0.5, progress=False, init=init))[3:5]
    assert spec2 == spec
    datas = jax.tree_util.tree_map(lambda *a: jnp.stack(a), data, data2)
    T = jnp.full(spec.n_windows, 293.15)
    kw = dict(diffusion=True, max_iter=8)
    th_b, cov_b, nll_b, _, bases_b, _ = fit_kalman_batch(datas, par, spec, base, T, **kw)
    for b in range(2):
        one = jax.tree_util.tree_map(lambda x: jnp.stack([x[b], x[b]]), datas)
        th_1, cov_1, nll_1, _, bases_1, _ = fit_kalman_batch(one, par, spec, base, T, **kw)
        np.testing.assert_array_equal(np.asarray(th_1[0]), np.asarray(th_1[1]))
        np.testing.assert_allclose(th_b[b], th_1[0], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(nll_b[b], nll_1[0], rtol=1e-9)
        np.testing.assert_allclose(np.asarray(bases_b.L0[b]), np.asarray(bases_1.L0[0]), rtol=1e-6, atol=1e-9)
    assert not np.allclose(np.asarray(bases_b.L0[0]), np.asarray(bases_b.L0[1]))  # each log re-based on its own


def test_disagreement_with_the_shooting_fit_is_warned_in_its_standard_errors():
    """A Kalman headline value more than 2 shooting SE from the converged shooting fit is named in
    a warning; within 2 SE, or against an unconverged shooting fit (no reference), nothing."""
    from types import SimpleNamespace

    from helixjax.identify.kalman_fit import disagreement_warnings

    shoot = SimpleNamespace(values={"C11": 100.0, "C13": -5.0, "C33": 10.0}, std={"C11": 2.0, "C13": 1.0, "C33": None},
                            quality={"converged": True})
    w = disagreement_warnings({"C11": 104.5, "C13": -6.5, "C33": 99.0}, shoot)
    assert len(w) == 1 and w[0].startswith("C11") and "2.2 of the shooting fit's standard errors" in w[0]
    assert disagreement_warnings({"C11": 103.9, "C13": -5.0, "C33": 10.0}, shoot) == []
    shoot.quality["converged"] = False
    assert disagreement_warnings({"C11": 150.0}, shoot) == []


def test_neutral_c22_is_c33_within_positive_definiteness():
    """C22 (never driven: m × B ⊥ m) is set to C33, or just above the positive-definiteness
    bound the ω_y row's couplings impose; the mobility stays SPD either way."""
    from helixjax.identify.kalman_fit import _neutral_c22, c22_positive_bound

    rng = np.random.default_rng(3)
    X = rng.normal(size=(6, 6))
    M = X @ X.T + 6 * np.eye(6)
    out, info = _neutral_c22(M)
    assert out[4, 4] == pytest.approx(M[5, 5]) and info["C22"] == pytest.approx(M[5, 5])
    np.testing.assert_array_equal(np.delete(out.ravel(), 4 * 6 + 4), np.delete(M.ravel(), 4 * 6 + 4))
    M2 = M.copy()
    M2[4, :4] = M2[:4, 4] = 4.0 * np.sqrt(M[4, 4] * np.diag(M)[:4])  # couplings beyond C33's room
    M2[4, 4] = 1e3 * M[5, 5]
    out2, _ = _neutral_c22(M2)
    assert out2[4, 4] == pytest.approx(1.01 * c22_positive_bound(M2)) and out2[4, 4] > M2[5, 5]
    assert np.linalg.eigvalsh(out2).min() > 0 and np.linalg.eigvalsh(out).min() > 0
