"""Control law (25)–(29): Proposition 4.1 in closed loop, saturation, transformations."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.linalg import expm  # noqa: E402

from helixjax import paths  # noqa: E402
from helixjax.error_kinematics import ErrorState  # noqa: E402
from helixjax.control.law import chained_form as cf  # noqa: E402
from helixjax.control import law  # noqa: E402

V = 0.0025  # m/s, as in the paper's experiments (mm/s scale)
KD1, KD2 = 1.0e4, 1.5e4  # 1/m²: closed-loop length scales 10 mm, 8 mm
KT1, KT2 = 0.7 * 2 * np.sqrt(KD1), 0.8 * 2 * np.sqrt(KD2)  # 1/m: damping ratios 0.7, 0.8
PRM = law.make_gains(KD1, KT1, KD2, KT2, omega_max_rad_s=1.0)
DT, N = 0.1, 500  # one compile per path kind (n_steps static, dt traced)

PATHS = {
    "line": lambda: paths.line((0.0, 0.0, 0.0), (1.0, 0.3, 0.4), 0.2),  # spatial straight line
    "hline": lambda: paths.line((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.2),
    "helix": lambda: paths.helix((0.0, 0.0, 0.0), 0.01, 0.02, 2),  # R 10 mm, pitch 20 mm
    "sinusoid": lambda: paths.inclined_sinusoid((0.0, 0.0, 0.0), (1.0, 0.0, 0.5), 0.01, 0.06, 0.15),
    "spline": lambda: paths.spline([[0, 0, 0], [0.02, 0.01, 0.005], [0.04, -0.01, 0.01],
                                    [0.06, 0, 0.0], [0.08, 0.01, 0.01]]),
}
_cache = {}


def get_path(name):
    if name not in _cache:
        _cache[name] = PATHS[name]()
    return _cache[name]


def _second_order(kd, kt, z0, zp0, s):
    A = np.array([[0.0, 1.0], [-kd, -kt]])
    return np.array([(expm(A * si) @ np.array([z0, zp0]))[0] for si in s])


@pytest.mark.parametrize("name", ["line", "helix", "sinusoid"])
def test_proposition_4_1_second_order_in_arc_length(name):
    """z2(s), z4(s) of the closed loop follow z'' + kt z' + kd z = 0 (z' = dz/ds, u1 > 0)
    from the same z(0), z'(0) = z3(0), z5(0): max error ≤ 1% of the initial amplitude."""
    q0 = (0.0, 0.002, 0.2, -0.0015, -0.1)
    run = law.simulate_kinematic(PRM, get_path(name), q0, V, DT, N)
    Q, z3, z5 = np.asarray(run.q), np.asarray(run.z3), np.asarray(run.z5)
    assert np.all(np.asarray(run.weight) == 1.0)  # pure chained law, no fallback blending
    assert np.max(np.linalg.norm(np.asarray(run.Omega_rad_s), axis=1)) < 0.9 * float(PRM.omega_max_rad_s)
    s = Q[:, 0] - Q[0, 0]
    assert s[-1] > 0.1  # 100 mm of path, several closed-loop lengths
    z2 = _second_order(KD1, KT1, Q[0, 1], z3[0], s)
    z4 = _second_order(KD2, KT2, Q[0, 3], z5[0], s)
    amp2 = max(abs(Q[0, 1]), abs(z3[0]) / np.sqrt(KD1))
    amp4 = max(abs(Q[0, 3]), abs(z5[0]) / np.sqrt(KD2))
    e2, e4 = np.max(np.abs(Q[:, 1] - z2)) / amp2, np.max(np.abs(Q[:, 3] - z4)) / amp4
    assert e2 <= 0.01 and e4 <= 0.01, (e2, e4)
    # chained identities along the loop: z3 = dz2/ds, z5 = dz4/ds (central differences)
    ds = np.gradient(s)
    np.testing.assert_allclose(np.gradient(Q[:, 1], s)[5:-5], z3[5:-5], atol=2e-3 * abs(z3[0]) + 1e-6)
    assert np.all(ds > 0)
    assert abs(Q[-1, 1]) < 1e-5 and abs(Q[-1, 3]) < 1e-5  # converged (10 µm)


def test_general_inversion_equals_paper_29_where_paper_holds():
    """Horizontal line, δ ≡ 0: the 2×2 solve gives the paper's (29) with its γ's."""
    path = get_path("hline")

    @jax.jit
    def both(q):
        out = law.control_law(PRM, q, path, V)
        pg = cf.paper_gammas(q, paths.frame_at(path, q.s), V)
        Oz = (out.u2 - pg.gamma22) / pg.gamma21
        Oy = (out.u3 - pg.gamma33 - pg.gamma32 / pg.gamma21 * (out.u2 - pg.gamma22)) / pg.gamma31
        return jnp.stack([out.Omega_y_rad_s, out.Omega_z_rad_s]), jnp.stack([Oy, Oz]), out.weight

    for q in (ErrorState(0.01, 0.002, 0.3, -0.001, 0.2), ErrorState(0.02, -0.003, -0.4, 0.002, -0.3)):
        ours, paper, w = both(q)
        assert w == 1.0 and np.linalg.norm(ours) < 0.9 * float(PRM.omega_max_rad_s)
        np.testing.assert_allclose(ours, paper, rtol=1e-7)


def test_regularised_2x2_solve_equals_numpy_and_is_zero_without_input():
    """(29)'s solve (GᵀG + λI)⁻¹Gᵀr equals numpy's; at G = 0 exactly (λ² underflows) it gives 0
    with finite derivatives, not 0/0."""
    from helixjax.control.law.feedback import _solve2

    rng = np.random.default_rng(3)
    for scale in (1e-9, 1e-3, 1.0, 1e4):
        G, r, reg = scale * rng.normal(size=(2, 2)), rng.normal(size=2), 1e-6
        lam = reg * np.sum(G * G) + 1e-300
        ref = np.linalg.solve(G.T @ G + lam * np.eye(2), G.T @ r)
        np.testing.assert_allclose(_solve2(jnp.asarray(G), jnp.asarray(r), reg), ref, rtol=1e-9)
    zero, r = jnp.zeros((2, 2)), jnp.array([0.3, -0.2])
    np.testing.assert_array_equal(_solve2(zero, r, 1e-6), 0.0)
    for jac in (jax.jacfwd(lambda G: _solve2(G, r, 1e-6))(zero), jax.jacrev(lambda G: _solve2(G, r, 1e-6))(zero),
                jax.jacfwd(lambda rr: _solve2(zero, rr, 1e-6))(r)):
        assert np.all(np.isfinite(np.asarray(jac)))


@pytest.mark.parametrize("name", ["line", "helix"])
def test_large_initial_errors_converge(name):
    """From outside the chained form's domain — facing backwards (θde = 2.5, −2.9), pointing
    straight up (θie → π/2), perpendicular (θde = π/2) — the loop returns to the path."""
    cases = [(0.01, 0.003, 2.5, 0.002, 0.3), (0.01, -0.004, -2.9, -0.003, -1.2),
             (0.01, 0.0, 0.0, 0.0, 1.5), (0.01, 0.008, np.pi / 2, 0.0, 0.0)]
    for q0 in cases:
        run = law.simulate_kinematic(PRM, get_path(name), q0, V, DT, N)
        Q, w = np.asarray(run.q), np.asarray(run.weight)
        assert np.all(np.isfinite(Q)) and w.min() == 0.0  # the fallback was used
        assert np.max(np.linalg.norm(np.asarray(run.Omega_rad_s), axis=1)) <= 1.0 + 1e-12
        wrap = lambda a: np.arctan2(np.sin(a), np.cos(a))  # noqa: E731
        assert abs(Q[-1, 1]) < 5e-5 and abs(Q[-1, 3]) < 5e-5, (q0, Q[-1])
        assert abs(wrap(Q[-1, 2])) < 0.02 and abs(wrap(Q[-1, 4])) < 0.02, (q0, Q[-1])
        assert w[-100:].min() == 1.0  # back in the chained form's domain


# ----------------------------------------------------------------------------------
# saturation at the singularities
# ----------------------------------------------------------------------------------
H = np.pi / 2
C_HELIX = 0.01 / (0.01**2 + (0.02 / (2 * np.pi)) ** 2)
SINGULAR = np.array([
    [0.01, 0.0, H, 0.0, 0.0],
    [0.01, 0.0, -H, 0.0, 0.0],
    [0.01, 0.001, 0.2, 0.0, H],
    [0.01, 0.001, 0.2, 0.0, -H],
    [0.01, 0.001, 0.2, 0.0, H - 1e-9],
    [0.01, 1.0 / C_HELIX, 0.1, 0.0, 0.1],  # d_y = 1/c (on the helix: the axis)
    [0.01, 1.0 / C_HELIX + 1e-3, 0.1, 0.0, 0.1],  # beyond it (D < 0)
    [0.01, 0.002, np.pi, 0.001, 0.0],  # exactly backwards
    [0.01, 0.0, 0.0, 0.0, 0.0],  # on the path
])


def _law_vec(prm, x, path, v, smooth):
    out = law.control_law(prm, ErrorState(*x), path, v, smooth=smooth)
    return jnp.stack([out.Omega_y_rad_s, out.Omega_z_rad_s])


def check_singular_states(smooth):
    """Values finite and |Ω| ≤ Ω_max, derivatives (w.r.t. params, q, v) finite, at SINGULAR."""
    path = get_path("helix")
    prm = PRM._replace(delta_theta_d_rad=jnp.asarray(0.05), delta_theta_i_rad=jnp.asarray(0.1))

    def f(prm, x, v):
        return jnp.sum(_law_vec(prm, x, path, v, smooth) * jnp.array([1.0, 0.7]))

    vals = jax.jit(jax.vmap(lambda p, x, v: _law_vec(p, x, path, v, smooth), in_axes=(None, 0, None)))
    grads = jax.jit(jax.vmap(jax.jacfwd(f, argnums=(0, 1, 2)), in_axes=(None, 0, None)))
    for v in (V, 0.0):  # v = 0: u1 = 0
        Om = np.asarray(vals(prm, jnp.asarray(SINGULAR), v))
        assert np.all(np.isfinite(Om))
        assert np.all(np.linalg.norm(Om, axis=1) <= float(prm.omega_max_rad_s) * (1 + 1e-12))
        if v == 0.0:
            np.testing.assert_allclose(Om, 0.0, atol=1e-12)  # no speed, no steering
        gp, gx, gv = grads(prm, jnp.asarray(SINGULAR), v)
        for leaf in jax.tree_util.tree_leaves((gp, gx, gv)):
            assert np.all(np.isfinite(np.asarray(leaf)))
    return vals, grads, prm


def test_law_bounded_finite_with_finite_gradients_at_singularities():
    """Hard (default) variant; the smooth one: test_chained_form.py::test_smooth_law_*."""
    check_singular_states(False)


def test_law_steers_back_towards_the_path_at_singularities():
    """Horizontal line: perpendicular to the left → turn right (Ω_z < 0), and vice versa;
    pointing up → pitch down (Ω_y > 0), and vice versa.  Finite and at the rate limit."""
    path = get_path("hline")
    X = jnp.asarray([[0.0, 0.0, H, 0.0, 0.0], [0.0, 0.0, -H, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, H], [0.0, 0.0, 0.0, 0.0, -H]])
    Om = np.asarray(jax.jit(jax.vmap(lambda x: _law_vec(PRM, x, path, V, False)))(X))
    assert Om[0, 1] < 0 < Om[1, 1]
    assert Om[3, 0] < 0 < Om[2, 0]
    assert np.all(np.abs(Om) <= 1.0)


# ----------------------------------------------------------------------------------
# transformations and input checks
# ----------------------------------------------------------------------------------
def test_jit_equals_eager_and_vmap_equals_loop():
    path = get_path("line")
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(0, 0.1, 4), rng.normal(0, 2e-3, 4), rng.normal(0, 0.5, 4),
                         rng.normal(0, 2e-3, 4), rng.normal(0, 0.5, 4)])
    X[0, 2] = 2.5  # one in the fallback region
    jitted = jax.jit(lambda x: _law_vec(PRM, x, path, V, False))
    batched = np.asarray(jax.jit(jax.vmap(lambda x: _law_vec(PRM, x, path, V, False)))(jnp.asarray(X)))
    for i in range(X.shape[0]):
        one = np.asarray(jitted(jnp.asarray(X[i])))
        np.testing.assert_allclose(batched[i], one, rtol=1e-12, atol=1e-15)
        if i == 0:
            eager = np.asarray(_law_vec(PRM, jnp.asarray(X[i]), path, V, False))
            np.testing.assert_allclose(eager, one, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("gain", ["kd1", "kt1", "kd2", "kt2"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_make_gains_rejects_non_positive_gain(gain, bad):
    kw = dict(kd1_per_m2=KD1, kt1_per_m=KT1, kd2_per_m2=KD2, kt2_per_m=KT2)
    key = next(k for k in kw if k.startswith(gain))
    kw[key] = bad
    with pytest.raises(ValueError, match=gain):
        law.make_gains(**kw)


def test_make_gains_checks_other_parameters():
    with pytest.raises(ValueError, match="omega_max_rad_s"):
        law.make_gains(KD1, KT1, KD2, KT2, omega_max_rad_s=0.0)
    with pytest.raises(ValueError, match="theta_out_rad"):
        law.make_gains(KD1, KT1, KD2, KT2, theta_out_rad=2.0)
    p = law.make_gains(KD1, KT1, KD2, KT2, delta_theta_i_rad=0.1)
    assert float(p.lookahead_m) == pytest.approx(0.01) and float(p.delta_theta_i_rad) == 0.1
