"""Chained form (Lemma 4.1, generalised) by autodiff vs finite differences and the paper."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from helixjax import paths  # noqa: E402
from helixjax.error_kinematics import ErrorState, error_rates, paper_eq9  # noqa: E402
from helixjax.control.law import chained_form as cf  # noqa: E402

V = 0.0025  # m/s

PATHS = {
    "hline": lambda: paths.line((0.0, 0.0, 0.0), (1.0, 0.2, 0.0), 0.2),  # horizontal: z_F vertical
    "iline": lambda: paths.line((0.0, 0.0, 0.0), (1.0, 0.3, 0.4), 0.2),  # spatial straight line
    "helix": lambda: paths.helix((0.0, 0.0, 0.0), 0.01, 0.02, 2),  # R 10 mm, pitch 20 mm
    "hsin": lambda: paths.inclined_sinusoid((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.01, 0.05, 0.1),
    "isin": lambda: paths.inclined_sinusoid((0.0, 0.0, 0.0), (1.0, 0.0, 0.5), 0.01, 0.05, 0.1),
    "spline": lambda: paths.spline([[0, 0, 0], [0.02, 0.01, 0.005], [0.04, -0.01, 0.01], [0.06, 0, 0.0]]),
}
_cache = {}


def get_path(name):
    if name not in _cache:
        _cache[name] = PATHS[name]()
    return _cache[name]


Q = ErrorState(0.03, 0.002, 0.3, -0.0015, 0.2)
DELTA = (0.1, 0.2, 0.3, 0.4)  # δd, δi, δ̇d, δ̇i


@jax.jit
def _inputs_jit(q, path, d, v):
    u1, G, g = cf.chained_inputs(q, path, v, *d)
    z = cf.chained_state(q, path)
    pgam = cf.paper_gammas(q, paths.frame_at(path, q.s), v, *d)
    return (u1, G, g, z), cf.paper_inputs(pgam), pgam


def _call(q, name, d, v):
    q = ErrorState(*[jnp.asarray(x, dtype=float) for x in q])
    return _inputs_jit(q, get_path(name), jnp.asarray(d, dtype=float), jnp.asarray(v, dtype=float))


def _inputs(q, name, d=(0.0, 0.0, 0.0, 0.0), v=V):
    """((u1, G, g, z) autodiff, (u1, G, g) paper) — jitted once per path kind."""
    ours, paper, _ = _call(q, name, d, v)
    return ours, paper


def _paper_gammas(q, name, d=(0.0, 0.0, 0.0, 0.0)):
    return _call(q, name, d, V)[2]


# ----------------------------------------------------------------------------------
# autodiff quantities along simulated motions
# ----------------------------------------------------------------------------------
def _omega(t):
    return 0.15 * jnp.sin(1.1 * t) + 0.05, 0.2 * jnp.cos(0.7 * t) - 0.1


def _delta(t):  # δd, δi and rates
    return 0.1 + 0.05 * jnp.sin(t), 0.2 + 0.1 * jnp.cos(0.5 * t), 0.05 * jnp.cos(t), -0.05 * jnp.sin(0.5 * t)


def _simulate(path, q0, dt, n):
    """Open loop RK4 of the corrected eq. 9 with time-varying Ω and δ; records z and ż."""

    def rhs(x, t):
        fr = paths.frame_at(path, x[0])
        return jnp.stack(error_rates(ErrorState(*x), fr, V, *_omega(t), *_delta(t)))

    def record(x, t):
        q = ErrorState(*x)
        form = cf.chained_form(q, path, V, *_delta(t))
        Om = jnp.stack(_omega(t))
        zd = cf.chained_rates(q, path, V, *_omega(t), *_delta(t))
        return jnp.stack(form.z), form.u1, form.G @ Om + form.g, jnp.stack(zd)

    def step(x, k):
        t = k * dt
        k1 = rhs(x, t)
        k2 = rhs(x + 0.5 * dt * k1, t + 0.5 * dt)
        k3 = rhs(x + 0.5 * dt * k2, t + 0.5 * dt)
        k4 = rhs(x + dt * k3, t + dt)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), record(x, t)

    _, rec = jax.lax.scan(step, jnp.stack([jnp.asarray(v, dtype=float) for v in q0]), jnp.arange(n + 1.0))
    return rec


@pytest.mark.parametrize("name", ["helix", "spline"])
def test_chained_inputs_match_finite_differences_along_motion(name):
    path = get_path(name)
    dt, n = 2e-3, 600
    z, u1, u23, zdot = jax.jit(lambda q0: _simulate(path, q0, dt, n))(
        (0.01, 0.002, 0.3, -0.0015, 0.25))
    z, u1, u23, zdot = map(np.asarray, (z, u1, u23, zdot))
    # 4th-order central differences of the recorded z(t)
    fd = (z[:-4] - 8 * z[1:-3] + 8 * z[3:-1] - z[4:]) / (12 * dt)
    mid = slice(2, -2)
    U1, U23, ZD = u1[mid], u23[mid], zdot[mid]
    # chained-form identities: ż1 = u1, ż2 = z3 u1, ż4 = z5 u1 ...
    np.testing.assert_allclose(fd[:, 0], U1, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(fd[:, 1], z[mid, 2] * U1, rtol=0, atol=1e-7 * np.abs(fd[:, 1]).max() + 1e-12)
    np.testing.assert_allclose(fd[:, 3], z[mid, 4] * U1, rtol=0, atol=1e-7 * np.abs(fd[:, 3]).max() + 1e-12)
    # ... and ż3 = u2, ż5 = u3 with (u2, u3) = G Ω + g (autodiff), also = jvp of z along q̇
    for k, col in ((2, 0), (4, 1)):
        scale = np.abs(fd[:, k]).max()
        np.testing.assert_allclose(fd[:, k], U23[:, col], rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(ZD[:, k], U23[:, col], rtol=0, atol=1e-12 * scale)
    assert scale > 1e-3  # the motion is not trivial


@pytest.mark.parametrize("name", ["iline", "helix", "isin", "spline"])
def test_closed_form_z3_z5_of_corrected_kinematics(name):
    """z3 = D tθde + τ d_z, z5 = D tθie/cθde − τ d_y, D = 1 − c d_y + ω_y d_z; G, u1 ∝ v."""
    path = get_path(name)
    fr = paths.frame_at(path, Q.s)
    c, tau, wy = fr.curvature_per_m, fr.torsion_per_m, fr.omega_y_per_m
    D = 1 - c * Q.d_y + wy * Q.d_z
    (u1a, Ga, ga, z), _ = _inputs(Q, name, DELTA[:2] + (0.0, 0.0))
    np.testing.assert_allclose(z.z3, D * np.tan(Q.theta_de) + tau * Q.d_z, rtol=1e-13)
    np.testing.assert_allclose(z.z5, D * np.tan(Q.theta_ie) / np.cos(Q.theta_de) - tau * Q.d_y, rtol=1e-13)
    (u1b, Gb, gb, _), _ = _inputs(Q, name, DELTA[:2] + (0.0, 0.0), 3 * V)
    np.testing.assert_allclose(Gb, Ga, rtol=1e-12)
    np.testing.assert_allclose(gb, 3 * ga, rtol=1e-12)
    np.testing.assert_allclose(u1b, 3 * u1a, rtol=1e-12)


# ----------------------------------------------------------------------------------
# the paper's γ's
# ----------------------------------------------------------------------------------
def test_paper_gammas_agree_on_horizontal_line_delta_zero():
    """Horizontal straight line, δ ≡ 0 (θie mapped to the paper's downward sign): all of
    z3, z5, u1, γ21, γ22, γ31, γ32, γ33 agree with the autodiff chained form."""
    for q in (Q, ErrorState(0.05, -0.004, -0.9, 0.003, -0.8), ErrorState(0.0, 0.0, 0.0, 0.0, 0.0)):
        (u1, G, g, z), (pu1, pG, pg) = _inputs(q, "hline")
        pgam = _paper_gammas(q, "hline")
        np.testing.assert_allclose([z.z3, z.z5], [pgam.z3, pgam.z5], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(u1, pu1, rtol=1e-12)
        np.testing.assert_allclose(G, pG, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(g, pg, atol=1e-14)


def test_paper_gammas_agree_where_heading_frame_is_levelled():
    """Horizontal sinusoid (z_F vertical) with θie = 0, and the helix with θde = 0, d_z = 0
    (y_H = y_F there), δ ≡ 0: the paper's γ's equal the autodiff ones (c, τ, c' terms)."""
    for name, q in (("hsin", ErrorState(0.03, 0.002, 0.3, -0.0015, 0.0)),
                    ("hsin", ErrorState(0.011, -0.003, -0.5, 0.001, 0.0)),
                    ("helix", ErrorState(0.03, 0.002, 0.0, 0.0, 0.2))):
        (u1, G, g, z), (pu1, pG, pg) = _inputs(q, name)
        np.testing.assert_allclose(u1, pu1, rtol=1e-12)
        np.testing.assert_allclose(G, pG, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(g, pg, rtol=1e-10, atol=1e-14)


@jax.jit
def _paper_internal_jit(path, qv, d, Om):
    def zf(x):
        fr = paths.frame_at(path, x[0])
        pgam = cf.paper_gammas(ErrorState(x[0], x[1], x[2], x[3], -x[4]), fr, V)  # z3, z5: no δ
        return jnp.stack([pgam.z3, pgam.z5])

    fr = paths.frame_at(path, qv[0])
    qd = jnp.stack(paper_eq9(ErrorState(*qv), fr, V, Om[0], Om[1], *d))
    _, dz = jax.jvp(zf, (qv,), (qd,))
    pgam = cf.paper_gammas(ErrorState(qv[0], qv[1], qv[2], qv[3], -qv[4]), fr, V, *d)
    _, G, g = cf.paper_inputs(pgam)
    return dz, G @ Om + g, pgam, fr


def _paper_internal(name, qp, d, Om):
    """ż of the paper's own z3, z5 along the paper's own eq. 9 (θie downward), by jvp."""
    dz, lemma, pgam, fr = _paper_internal_jit(get_path(name), jnp.asarray(qp),
                                              jnp.asarray(d, dtype=float), Om)
    return np.asarray(dz), np.asarray(lemma), pgam, fr


def test_paper_gamma33_contradicts_paper_eq9():
    """Lemma 4.1 against the paper's own eq. 9 (no convention change): u2 (γ21, γ22) and the
    Ω parts of u3 (γ31, γ32) are right; γ33 is wrong in two places:
    (i) the factor (τ + c Tθie/Cθde) must be (τ − c Tθie/Cθde);
    (ii) its δ̇ terms lack the factor 1/(Cθde C²θie): (1 − c d_y)(δ̇i Cδd − δ̇d Sθie Tθde)/(Cθde C²θie)."""
    Om = jnp.array([0.3, -0.2])
    qp = [0.03, 0.002, 0.3, -0.0015, -0.2]
    for name, d in (("hsin", (0.0, 0.0, 0.0, 0.0)), ("helix", DELTA), ("hsin", DELTA)):
        dz, lemma, pg, fr = _paper_internal(name, qp, d, Om)
        np.testing.assert_allclose(lemma[0], dz[0], rtol=1e-12)  # γ21, γ22 consistent with (9)
        assert abs(lemma[1] - dz[1]) > 1e-2 * abs(dz[1])  # γ33 is not
        c, tau, dc, dtau = fr.curvature_per_m, fr.torsion_per_m, fr.dcurvature_ds, fr.dtorsion_ds
        d_y, th, d_z, ti = qp[1], qp[2], qp[3], qp[4]
        A = 1 - c * d_y
        cde, tde, cie, sie, tie = np.cos(th), np.tan(th), np.cos(ti), np.sin(ti), np.tan(ti)
        g33 = ((-d_y * dtau - (d_z * tau + 2 * A * tde) * (tau - c * tie / cde) + d_y * dc * tie / cde) * pg.u1
               + A * (d[3] * np.cos(d[0]) - d[2] * sie * tde) / (cde * cie**2))
        fixed = pg.gamma31 * Om[0] + pg.gamma32 * Om[1] + g33
        np.testing.assert_allclose(fixed, dz[1], rtol=1e-12)


@pytest.mark.parametrize(
    "name,q,d,what",
    [
        ("hsin", ErrorState(0.03, 0.002, 0.3, -0.0015, 0.2), (0, 0, 0, 0), "g33"),  # γ33 sign of c Tθie
        ("helix", ErrorState(0.03, 0.002, 0.0, -0.0015, 0.2), (0, 0, 0, 0), "g33"),  # ... with τ d_z
        ("iline", Q, (0, 0, 0, 0), "G"),  # heading frame not levelled with F (ψ ≠ 0)
        ("isin", Q, (0, 0, 0, 0), "G"),
        ("helix", Q, (0, 0, 0, 0), "G"),
        ("hline", Q, (0.1, 0.2, 0.0, 0.0), "G"),  # δ ≠ 0: heading-roll terms Ω_z tθi
        ("hline", Q, (0.0, 0.0, 0.3, 0.0), "g22"),  # δ̇d sign (9e)
        ("hline", Q, (0.0, 0.0, 0.0, 0.4), "g33"),  # δ̇i scaling
        ("spline", Q, (0, 0, 0, 0), "z"),  # ω_y ≠ 0: D = 1 − c d_y + ω_y d_z
    ],
)
def test_paper_gammas_differ_where_paper_is_wrong(name, q, d, what):
    (u1, G, g, z), (pu1, pG, pg) = _inputs(q, name, d)
    pgam = _paper_gammas(q, name, d)

    def rel(a, b):
        a, b = np.asarray(a), np.asarray(b)
        return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)

    if what == "g33":
        assert rel(g[1], pg[1]) > 0.05
        np.testing.assert_allclose(G, pG, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(g[0], pg[0], rtol=1e-10, atol=1e-14)
    elif what == "g22":
        assert rel(g[0], pg[0]) > 0.05
        np.testing.assert_allclose(g[0], -pg[0], rtol=1e-10)  # exactly the opposite sign here
    elif what == "G":
        assert rel(G, pG) > 0.02
        assert abs(G[0, 0]) > 0.01 or d[0] != 0  # u2 depends on Ω_y, which the paper's form excludes
    else:
        assert rel(z.z3, pgam.z3) > 1e-3 and rel(z.z5, pgam.z5) > 1e-3 and rel(u1, pu1) > 1e-3


# ----------------------------------------------------------------------------------
# the generalised chained form in closed loop (kept here to balance the test files)
# ----------------------------------------------------------------------------------
def test_proposition_4_1_on_spline_up_vector_frame():
    """Spline with the up-vector frame (ω_y ≠ 0, τ ≠ 0): Prop. 4.1 within 1% (see
    test_control_law.py::test_proposition_4_1_second_order_in_arc_length)."""
    import test_control_law as tcl

    tcl.test_proposition_4_1_second_order_in_arc_length("spline")


def test_smooth_law_at_singularities_and_gradient_matches_fd():
    """smooth=True: finite, bounded, finite derivatives at the singular states; inside the
    domain it equals the hard law to 1e-4 and dΩ/dkd1 matches central differences."""
    import test_control_law as tcl

    vals, grads, prm = tcl.check_singular_states(True)
    X = np.array(tcl.SINGULAR)
    X[-1] = [0.02, 0.002, 0.2, -0.0015, -0.1]  # same batch shape: no recompilation
    x = jnp.asarray(X)
    hard = jax.jit(lambda p, x: tcl._law_vec(p, x, tcl.get_path("helix"), V, False))(prm, x[-1])
    np.testing.assert_allclose(vals(prm, x, V)[-1], hard, rtol=1e-4)
    gp, _, _ = grads(prm, x, V)
    h = 1.0
    fd = (vals(prm._replace(kd1_per_m2=prm.kd1_per_m2 + h), x, V)
          - vals(prm._replace(kd1_per_m2=prm.kd1_per_m2 - h), x, V))[-1] / (2 * h)
    np.testing.assert_allclose(gp.kd1_per_m2[-1], fd @ np.array([1.0, 0.7]), rtol=1e-6)
    assert abs(float(gp.kd1_per_m2[-1])) > 0


# ----------------------------------------------------------------------------------
# the closed form used by the law against its autodiff oracle
# ----------------------------------------------------------------------------------
@jax.jit
def _both_forms(q, path, d, v):
    return cf.chained_form(q, path, v, *d), cf.chained_form_autodiff(q, path, v, *d)


@pytest.mark.parametrize("name", list(PATHS))
def test_analytic_chained_form_equals_autodiff(name):
    """z, u1, G, g of the hand derivative == jacfwd of (ḋ_y, ḋ_z)/ṡ, at random states and next
    to the singular points θde, θie → ±π/2 (no NaN; there the oracle's own round-off grows
    like a power of 1/cos θ, so the tolerance is relative to the largest entry and looser: at
    cos θ ≈ 1e-6 the jacfwd oracle moves by up to 2.4e-6 of G's largest entry between two
    instruction selections of the same program — LLVM -O0 against -O2 — while the closed form
    does not move at all)."""
    path = get_path(name)
    rng = np.random.default_rng(7)
    L = float(paths.length_m(path))
    for i in range(12):
        q = [rng.uniform(0.1, 0.9) * L, rng.uniform(-3e-3, 3e-3), rng.uniform(-1.4, 1.4),
             rng.uniform(-3e-3, 3e-3), rng.uniform(-1.4, 1.4)]
        near = i % 3
        if near == 1:
            q[2] = np.sign(q[2]) * (np.pi / 2 - 1e-6 * rng.uniform(0.5, 1.0))
        elif near == 2:
            q[4] = np.sign(q[4]) * (np.pi / 2 - 1e-6 * rng.uniform(0.5, 1.0))
        q = ErrorState(*[jnp.asarray(x) for x in q])
        d = jnp.asarray(rng.uniform(-0.3, 0.3, 4))
        a, b = _both_forms(q, path, d, jnp.asarray(V))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            x, y = np.asarray(x), np.asarray(y)
            assert np.all(np.isfinite(x))
            tol = 1e-12 if near == 0 else 1e-5
            np.testing.assert_allclose(x, y, rtol=0, atol=tol * np.max(np.abs(y)) + 1e-300)
