"""Coils (Algorithm 1's tension_conversion) and field synthesis (eqs. 30–31, model-based)."""

import math
from functools import partial

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from helixjax.fields import RotatingField, field_at, field_table, rotating_field, rotation_basis  # noqa: E402
from helixjax.plant import PlantState  # noqa: E402
from helixjax.presets import preset  # noqa: E402
from helixjax.rollout import RolloutConfig, rollout  # noqa: E402
from helixjax.rotations import angles_from_axis, axis_from_angles, rotate  # noqa: E402
from helixjax.control.actuation import coils as cl  # noqa: E402
from helixjax.control import synthesis as sy  # noqa: E402

MU0 = 4e-7 * math.pi


@pytest.fixture(scope="module")
def shm():
    return preset("shm")


def _coils():
    return cl.HelmholtzCoils(
        coil_constant_T_per_A=jnp.array([2e-3, 1e-3, 4e-3]),
        resistance_ohm=jnp.array([2.0, 3.0, 4.0]),
        inductance_H=jnp.array([0.1, 0.2, 0.3]),
        current_limit_A=jnp.array([2.0, 2.0, 2.0]),
        voltage_limit_V=jnp.array([10.0, 10.0, 10.0]),
    )


# ------------------------------------------------------------------ coils


def test_currents_voltages_hand_values():
    c = _coils()
    B = jnp.array([2e-3, -1e-3, 2e-3])
    I = cl.currents_A(c, B)
    np.testing.assert_allclose(I, [1.0, -1.0, 0.5], rtol=1e-14)
    U = cl.voltages_V(c, I, jnp.array([10.0, 0.0, -2.0]))
    np.testing.assert_allclose(U, [2 + 1.0, -3.0, 2.0 - 0.6], rtol=1e-14)
    # batch axis (3, N)
    Ib = cl.currents_A(c, jnp.stack([B, 2 * B], axis=1))
    np.testing.assert_allclose(Ib[:, 1], 2 * np.asarray(I), rtol=1e-14)


def test_default_coils_hand_values():
    c = cl.default_coils()
    k = 0.8**1.5 * MU0 * 200 / 0.10  # Helmholtz pair, N = 200, a = 10 cm
    np.testing.assert_allclose(c.coil_constant_T_per_A, [k, k, k], rtol=1e-12)
    R_x = 1.72e-8 * (2 * 200 * 2 * math.pi * 0.10) / (math.pi * 0.5e-3**2)
    np.testing.assert_allclose(c.resistance_ohm[0], R_x, rtol=1e-12)
    assert np.all(np.asarray(c.inductance_H) > 0.01) and np.all(np.asarray(c.inductance_H) < 0.2)
    # a 4 mT field needs ≈ 2.2 A: comfortably within 5 A
    assert 2.0 < 4e-3 / k < 2.5


def test_saturation_keeps_direction_and_limits():
    c = _coils()
    B = jnp.array([10e-3, -3e-3, 1e-3])  # x needs 5 A > 2 A
    dB = jnp.array([0.0, 0.05, 0.0])
    Ba, log = cl.apply_limits(c, B, dB)
    # hand: ratios I = (2.5, 1.5, 0.125), U: x = 2·5 = 10 → 1.0; y = 3·(−3) + 0.2·50 = 1 V → 0.1; z = 1 V
    np.testing.assert_allclose(log.max_ratio, 2.5, rtol=1e-12)
    np.testing.assert_allclose(log.scale, 1 / 2.5, rtol=1e-12)
    assert bool(log.saturated)
    np.testing.assert_allclose(np.cross(np.asarray(Ba), np.asarray(B)), 0.0, atol=1e-18)
    assert float(jnp.dot(Ba, B)) > 0
    assert np.all(np.abs(np.asarray(log.current_A)) <= np.asarray(c.current_limit_A) * (1 + 1e-12))
    assert np.all(np.abs(np.asarray(log.voltage_V)) <= np.asarray(c.voltage_limit_V) * (1 + 1e-12))
    # voltage-limited case: fast field change
    Bv, logv = cl.apply_limits(c, jnp.array([1e-3, 0.0, 0.0]), jnp.array([0.0, 0.0, 0.4]))
    # z: U = L dI/dt = 0.3 · 100 = 30 V → ratio 3
    np.testing.assert_allclose(logv.scale, 1 / 3, rtol=1e-12)
    assert np.all(np.abs(np.asarray(logv.voltage_V)) <= 10 * (1 + 1e-12))
    # below the limits: untouched
    B2, log2 = cl.apply_limits(c, jnp.array([1e-3, 1e-3, 1e-3]), jnp.zeros(3))
    np.testing.assert_array_equal(B2, jnp.array([1e-3, 1e-3, 1e-3]))
    assert not bool(log2.saturated) and float(log2.scale) == 1.0


def test_saturation_smooth_limits_and_gradients():
    c = _coils()
    Bs = jnp.stack([jnp.array([10e-3, -3e-3, 1e-3]), jnp.array([1e-3, 0.5e-3, 0.0]), jnp.zeros(3)], axis=1)
    dB = jnp.zeros((3, 3))
    Bh, lh = cl.apply_limits(c, Bs, dB)
    Bsm, ls = cl.apply_limits(c, Bs, dB, smooth=True)
    assert np.all(np.isfinite(np.asarray(Bsm)))
    assert np.all(np.asarray(ls.scale) <= np.asarray(lh.scale) + 1e-15)  # smooth max ≥ max: still within limits
    assert np.all(np.abs(np.asarray(ls.current_A)) <= 2.0 * (1 + 1e-12))
    np.testing.assert_allclose(ls.scale[1], 1.0, atol=1e-9)  # far below saturation: ≈ 1
    np.testing.assert_array_equal(np.asarray(ls.saturated), [True, False, False])

    for smooth in (False, True):
        def loss(B):
            return jnp.sum(cl.apply_limits(c, B, jnp.zeros_like(B), smooth=smooth)[0] ** 2)

        g = jax.jit(jax.grad(loss))(Bs)
        assert np.all(np.isfinite(np.asarray(g))), smooth
    g0 = jax.jit(jax.grad(lambda B: jnp.sum(cl.apply_limits(c, B, B, smooth=True)[0])))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g0)))


def test_limited_field_fn_respects_limits():
    c = cl.default_coils()
    prog = rotating_field(2.3, 12e-3, axis=(1.0, 1.0, 0.2))  # 12 mT > 9 mT per axis
    fn = cl.limited_field_fn(field_at, c)
    for t in np.linspace(0.0, 0.4, 9):
        B, dB = cl.field_and_rate(fn, prog, t)
        assert np.all(np.abs(np.asarray(cl.currents_A(c, B))) <= 5.0 * (1 + 1e-9))
        Braw = field_at(prog, t)
        np.testing.assert_allclose(np.cross(np.asarray(B), np.asarray(Braw)), 0.0, atol=1e-15)


def test_check_field_program():
    c = cl.default_coils()
    cl.check_field_program(c, rotating_field(2.3, 4e-3, axis=(0.6, 0.3, 0.7), parallel_T=1e-3))
    with pytest.raises(ValueError, match=r"coil axis 'x'.*current_limit_A\[0\]"):
        cl.check_field_program(c, rotating_field(2.3, 12e-3, axis=(0.0, 0.0, 1.0)))
    with pytest.raises(ValueError, match=r"coil axis 'z'.*voltage_limit_V\[2\]"):
        cl.check_field_program(c, rotating_field(200.0, 4e-3, axis=(1.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="t_span_s"):
        cl.check_field_program(c, object())
    # the exact peaks of a rotating field agree with a sampled FieldTable of the same program
    prog = rotating_field(3.0, 4e-3, axis=(0.3, -0.5, 0.8), parallel_T=1.5e-3)
    I_pk, U_pk = cl._peaks_rotating(c, prog)
    ts = jnp.linspace(0.0, 1.0 / 3.0, 4001)
    B, dB = jax.vmap(lambda t: cl.field_and_rate(field_at, prog, t))(ts)
    I = np.asarray(cl.currents_A(c, B.T))
    U = np.asarray(cl.voltages_V(c, I, cl.currents_A(c, dB.T)))
    np.testing.assert_allclose(I_pk, np.abs(I).max(axis=1), rtol=1e-5)
    np.testing.assert_allclose(U_pk, np.abs(U).max(axis=1), rtol=1e-5)
    # FieldTable path: same limits
    tab = field_table([0.0, 1.0], 2.3, 12e-3, (0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"coil axis 'x'"):
        cl.check_field_program(c, tab)
    cl.check_field_program(c, field_table([0.0, 1.0], 2.3, 4e-3, (0.0, 0.0, 1.0)))


# ------------------------------------------------------------------ paper synthesis (30)–(31)


def test_paper_field_hand_case():
    x = axis_from_angles(0.0, 0.0)  # x̂: y_H = ŷ, z_H = ẑ
    B0, lam = 4e-3, 2e-3
    Om = jnp.array([0.7, 0.0, 0.5])  # the axial 0.7 is removed by (I − x xᵀ)
    cmd = sy.paper_field(x, 2.3, B0, Om, lam, 0.0, t_s=0.0)
    assert isinstance(cmd, RotatingField)
    # B⊥(0) = B0 ŷ; (B⊥ × Ω)·x = B0 (ŷ × Ω)_x = 0.5 B0 > 0 → B∥ = −λ ‖(0, 0, 0.5)‖ = −1e-3 T
    np.testing.assert_allclose(cmd.parallel_T, -1e-3, rtol=1e-14)
    np.testing.assert_allclose(field_at(cmd, 0.0), [-1e-3, B0, 0.0], atol=1e-18)
    # opposite steering → opposite sign
    np.testing.assert_allclose(sy.paper_field(x, 2.3, B0, -Om, lam, 0.0).parallel_T, 1e-3, rtol=1e-14)
    # at the phase π/2, B⊥ = B0 ẑ and Ω = 0.3 ŷ: (ẑ × ŷ)·x̂ = −1 < 0 → B∥ = +λ · 0.3
    c2 = sy.paper_field(x, 2.3, B0, jnp.array([0.0, 0.3, 0.0]), lam, jnp.pi / 2)
    np.testing.assert_allclose(c2.parallel_T, lam * 0.3, rtol=1e-12)


def test_paper_field_geometry_and_phase_continuity():
    x = axis_from_angles(0.4, 0.6)
    B0, f = 4e-3, 2.3
    Om = jnp.array([0.1, -0.2, 0.3])
    phase, t = 1.1, 0.36
    cmd = sy.paper_field(x, f, B0, Om, 1e-3, phase, t_s=t)
    for tt in t + np.linspace(0, 0.04, 5):
        B = field_at(cmd, tt)
        Bpar = float(jnp.dot(B, x))
        Bperp = B - Bpar * x
        np.testing.assert_allclose(Bpar, cmd.parallel_T, atol=1e-16)  # B∥ along x_B
        np.testing.assert_allclose(jnp.linalg.norm(Bperp), B0, rtol=1e-12)  # |B⊥| = B0, ⊥ x_B
    np.testing.assert_allclose(
        field_at(cmd, t) - cmd.parallel_T * x, B0 * (jnp.cos(phase) * rotation_basis(x)[0]
                                                     + jnp.sin(phase) * rotation_basis(x)[1]), atol=1e-16)
    # the next frame continues the phase: same B⊥ at the boundary
    T = 0.04
    nxt = sy.paper_field(x, f, B0, Om, 1e-3, sy.advance_phase(phase, f, T), t_s=t + T)
    b0 = field_at(cmd, t + T) - cmd.parallel_T * x
    b1 = field_at(nxt, t + T) - nxt.parallel_T * x
    np.testing.assert_allclose(b0, b1, atol=1e-15)
    # B∥ makes a torque along Ω⊥ for a magnet aligned with B⊥ (the purpose of the sign)
    m = field_at(cmd, t) - cmd.parallel_T * x
    torque = jnp.cross(m, cmd.parallel_T * x)
    assert float(jnp.dot(torque, Om - jnp.dot(Om, x) * x)) > 0


def test_paper_smooth_sign_and_gradients():
    x = axis_from_angles(0.2, 0.3)
    Om = jnp.array([0.0, 0.3, -0.2])
    hard = sy.paper_field(x, 2.3, 4e-3, Om, 1e-3, 0.7).parallel_T
    soft = sy.paper_field(x, 2.3, 4e-3, Om, 1e-3, 0.7, smooth_width=1e-3).parallel_T
    np.testing.assert_allclose(soft, hard, rtol=1e-6)
    f = lambda om: sy.paper_field(x, 2.3, 4e-3, om, 1e-3, 0.7, smooth_width=0.1).parallel_T  # noqa: E731
    gf = jax.jit(jax.grad(f))
    for om in (Om, jnp.zeros(3), 0.5 * x):  # generic, zero, purely axial command
        g = gf(om)
        assert np.all(np.isfinite(np.asarray(g)))
        assert np.isfinite(float(f(om)))
    assert float(f(jnp.zeros(3))) == 0.0


# ------------------------------------------------------------------ model-based synthesis vs the plant


F_TEST = 2.5  # Hz: exactly 10 camera frames (25 Hz) per field turn


N_FRAMES, WARM = 60, 20


@partial(jax.jit, static_argnames=("method",))
def _run(params, B0, Oy, Oz, method):
    cfg = RolloutConfig(dt_s=0.002, substeps=20, n_frames=N_FRAMES)
    x0 = axis_from_angles(0.3, 0.6)
    q0 = sy.synchronous_quat(params, x0, 0.0, F_TEST, B0)
    ctrl = sy.rate_controller(lambda s, t: (Oy, Oz), freq_Hz=F_TEST, B0_T=B0,
                              frame_period_s=cfg.frame_period_s, method=method, params=params)
    return rollout(params, PlantState(jnp.zeros(3), q0), cfg, controller=ctrl, ctrl_state=sy.init_synthesis(0.0),
                   field_fn=sy.synthesis_field_fn(method))


def _measured_rates(params, info, method, Oy, Oz):
    """Average steering rates over whole field turns after a warm-up, from θd, θi:
    θ̇i = −Ω_y, θ̇d cos θi = Ω_z (heading.py)."""
    tr = _run(params, info.B0_T, Oy, Oz, method)
    x = jax.vmap(lambda q: rotate(q, jnp.array([1.0, 0.0, 0.0])))(tr.quat)
    td, ti = (np.asarray(a) for a in jax.vmap(angles_from_axis)(x))
    td = np.unwrap(td)
    span = 0.04 * (N_FRAMES - WARM)  # whole turns: (N_FRAMES − WARM) is a multiple of 10
    Oy_m = -(ti[-1] - ti[WARM]) / span
    Oz_m = (td[-1] - td[WARM]) / span * np.cos(np.mean(ti[WARM:]))
    return Oy_m, Oz_m, tr


def test_model_synthesis_produces_commanded_rates(shm):
    params, info = shm
    Oy, Oz = 0.15, 0.3
    Oy_m, Oz_m, tr = _measured_rates(params, info, "model", Oy, Oz)
    err_model = np.hypot(Oy_m - Oy, Oz_m - Oz) / np.hypot(Oy, Oz)
    assert abs(Oy_m - Oy) < 0.03 * Oy and abs(Oz_m - Oz) < 0.03 * Oz, (Oy_m, Oz_m)
    # the paper's synthesis with its best-case gain λ* = π/(2 m c⊥) (C = I otherwise, no weight model)
    Oy_p, Oz_p, _ = _measured_rates(params, info, "paper", Oy, Oz)
    err_paper = np.hypot(Oy_p - Oy, Oz_p - Oz) / np.hypot(Oy, Oz)
    assert err_model < 0.03 and err_paper > 5 * err_model, (err_model, err_paper, Oy_p, Oz_p)
    assert np.all(np.isfinite(np.asarray(tr.quat)))


def test_model_synthesis_weightless_small_and_pure_yaw(shm):
    params, info = shm
    p0 = params._replace(net_weight_N=jnp.zeros_like(params.net_weight_N))
    Oy_m, Oz_m, _ = _measured_rates(p0, info, "model", 0.0, 0.3)
    assert abs(Oz_m - 0.3) < 0.01 * 0.3 and abs(Oy_m) < 0.01 * 0.3, (Oy_m, Oz_m)


def test_paper_gain_is_set_by_the_steering_mobility(shm):
    """λ* = π/(2 |m| C_zz) (eq. 31's gain): the torque of B∥ is about z_B = x_B × m̂ only, so
    C_yy — never driven, held anywhere by an identified model — does not change it (the
    plant's rates do not depend on it either); and on the weightless swimmer the paper's
    synthesis with it gives the commanded yaw rate over whole turns to its own accuracy (8 %
    low here, with a 0.04 rad/s pitch: the sign switching of (31), not the gain; the old
    c⊥ = (C_yy + C_zz)/2 would give half the rate on this model)."""
    params, info = shm
    p0 = params._replace(net_weight_N=jnp.zeros_like(params.net_weight_N))
    M3 = np.array(p0.mobility_ref)
    M3[4, 4] *= 3.0
    p3 = p0._replace(mobility_ref=jnp.asarray(M3))
    C = np.asarray(p0.mobility_ref)[3:, 3:]
    m = float(np.linalg.norm(np.asarray(p0.moment_body_A_m2)))
    assert float(sy.paper_gain_T_s_per_rad(p0)) == pytest.approx(math.pi / (2 * m * C[2, 2]), rel=1e-12)
    assert float(sy.paper_gain_T_s_per_rad(p3)) == pytest.approx(float(sy.paper_gain_T_s_per_rad(p0)), rel=1e-12)
    Oy_m, Oz_m, _ = _measured_rates(p3, info, "paper", 0.0, 0.3)
    assert abs(Oz_m - 0.3) < 0.12 * 0.3, (Oy_m, Oz_m)


def test_model_field_properties(shm):
    params, info = shm
    mf = jax.jit(sy.model_field)
    mfa = jax.jit(sy.model_field_at)
    x = axis_from_angles(0.3, 0.6)
    cmd = mf(params, x, 2.3, info.B0_T, 0.2, -0.1, 0.4, 1.0)
    ts = 1.0 + jnp.linspace(0.0, 0.04, 7)
    Bs = np.asarray(jax.vmap(mfa, in_axes=(None, 0))(cmd, ts))
    np.testing.assert_allclose(np.linalg.norm(Bs, axis=1), info.B0_T, rtol=1e-3)  # |B| ≈ B0 (feasible torque)
    # jit == eager, batch command == per swimmer
    np.testing.assert_allclose(mfa(cmd, 1.01), sy.model_field_at(cmd, 1.01), rtol=1e-12, atol=1e-18)
    x2 = axis_from_angles(-1.0, 0.2)
    cmd2 = mf(params, x2, 2.0, info.B0_T, -0.1, 0.3, 2.0, 1.0)
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b], axis=-1), cmd, cmd2)
    Bb = mfa(both, 1.02)
    np.testing.assert_allclose(Bb[:, 1], mfa(cmd2, 1.02), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(Bb[:, 0], mfa(cmd, 1.02), rtol=1e-12, atol=1e-18)
    # gradient of the field with respect to the commanded rate and the model: finite
    def loss(p, o):
        return jnp.sum(sy.model_field_at(sy.model_field(p, x, 2.3, info.B0_T, o, 0.1, 0.4), 0.01) ** 2)

    gp, go = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, 0.2)
    assert np.isfinite(float(go)) and float(go) != 0.0
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(gp))
    # lag: sin α = 2πf / (C∥ m B0) < 1 below step-out
    alpha = float(sy.lag_angle_rad(params, 2.3, info.B0_T))
    assert 0.0 < alpha < math.pi / 2


def test_model_synthesis_closed_form_turn_average_and_wobble(shm):
    """The closed-form turn average and wobble of the model synthesis against a dense
    ψ quadrature of the magnet-frame rate (with drift from the weight, a disturbance force
    and a disturbance torque): ⟨P⊥ ω⟩ = Ω_y y_H + Ω_z z_H and the wobble harmonics."""
    params, info = shm
    params = params._replace(disturbance_force_N=jnp.array([2e-7, -1e-7, 3e-7]),
                             disturbance_torque_N_m=jnp.array([1e-10, -2e-10, 1.5e-10]))
    x = axis_from_angles(0.4, 0.5)
    f, Oy, Oz = 2.3, 0.17, -0.23
    cmd = sy.model_field(params, x, f, info.B0_T, Oy, Oz, 0.4, 1.0)
    e1, e2 = rotation_basis(x)
    psis = 2 * np.pi * (np.arange(64) + 0.5) / 64

    def transverse(psi):
        R, _, _ = sy.model._magnet_frame(x, psi)
        w = sy.model._torques(R, cmd.torque_steer_N_m, cmd.spin_rad_s, cmd.mobility_C, cmd.coupling_DT,
                        cmd.force_N, cmd.torque_N_m)[2]
        return w - jnp.dot(w, x) * x

    W = np.asarray(jax.vmap(transverse)(jnp.asarray(psis)))  # (64, 3)
    mean = W.mean(axis=0)
    np.testing.assert_allclose(mean, np.asarray(Oy * e1 + Oz * e2), rtol=0, atol=1e-12)
    rate = 2 * np.pi * f
    for n in (1, 2):
        a_n = 2 / 64 * W.T @ np.cos(n * psis)
        b_n = 2 / 64 * W.T @ np.sin(n * psis)
        np.testing.assert_allclose(np.asarray(cmd.wobble_cos[:, n - 1]), -b_n / (n * rate), rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(cmd.wobble_sin[:, n - 1]), a_n / (n * rate), rtol=0, atol=1e-12)
    a3 = 2 / 64 * W.T @ np.cos(3 * psis)
    assert np.max(np.abs(a3)) < 1e-12  # no third harmonic: two are the whole wobble


def test_field_rate_closed_form_equals_time_derivative(shm):
    """dB/dt of a rotating field in closed form and of the model command == forward mode in t."""
    params, info = shm
    prog = rotating_field(jnp.array([2.0, 3.5]), jnp.array([3e-3, 2e-3]), jnp.array([[1.0, 0.0], [0.2, 0.0], [0.3, 1.0]]),
                          jnp.array([1e-3, -5e-4]), jnp.array([0.3, 1.2]))
    t = 0.37
    B, dB = cl.field_and_rate(field_at, prog, t)
    Bj, dBj = jax.jvp(lambda tt: field_at(prog, tt), (jnp.asarray(t),), (jnp.asarray(1.0),))
    np.testing.assert_allclose(B, Bj, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dB, dBj, rtol=0, atol=1e-13)
    cmd = sy.model_field(params, axis_from_angles(0.3, 0.6), 2.3, info.B0_T, 0.2, -0.1, 0.4, 1.0)
    B, dB = sy.model_field_and_rate(cmd, 1.013)
    h = 1e-6
    fd = (sy.model_field_at(cmd, 1.013 + h) - sy.model_field_at(cmd, 1.013 - h)) / (2 * h)
    np.testing.assert_allclose(dB, fd, rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(dB))))


def _model_commands(params, info, n=5):
    """A batch of model-synthesis commands (trailing axis n) at varied axes and rates, with the
    weight, a disturbance force and a disturbance torque in the model."""
    params = params._replace(disturbance_force_N=jnp.array([2e-7, -1e-7, 3e-7]),
                             disturbance_torque_N_m=jnp.array([1e-10, -2e-10, 1.5e-10]))
    rng = np.random.default_rng(3)
    th = rng.uniform(-1.2, 1.2, (2, n))
    rates = rng.uniform(-0.4, 0.4, (2, n))
    one = lambda td, ti, oy, oz, ph: sy.model_field(params, axis_from_angles(td, ti), 2.3, info.B0_T, oy, oz, ph, 1.0)  # noqa: E731
    return jax.vmap(one, out_axes=-1)(th[0], th[1], rates[0], rates[1], jnp.asarray(rng.uniform(0, 6.28, n)))


def test_frame_tables_equal_pointwise_field_and_rate(shm):
    """The frame tables (component form over nodes × batch: model_field_table, the rotating
    field's closed form, the limited field's table and its coil log) equal the per-time
    evaluations they replace: B, dB/dt, the limited field and currents/voltages at the first node."""
    params, info = shm
    cmd = _model_commands(params, info)
    ts = 1.0 + 0.004 * jnp.arange(11)
    B, dB = jax.jit(sy.model_field_table)(cmd, ts)
    Bp, dBp = jax.vmap(lambda t: sy.model_field_and_rate(cmd, t))(ts)  # (11, 3, 5)
    np.testing.assert_allclose(np.stack(B, axis=1), Bp, rtol=0, atol=1e-15 * float(jnp.max(jnp.abs(Bp))) + 1e-18)
    np.testing.assert_allclose(np.stack(dB, axis=1), dBp, rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(dBp))))
    prog = rotating_field(jnp.array([2.0, 3.5, 1.0]), jnp.array([3e-3, 2e-3, 1e-3]),
                          jnp.array([[1.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 1.0, 1e-14]]),
                          jnp.array([1e-3, -5e-4, 0.0]), jnp.array([0.3, 1.2, 0.0]))
    B, dB = field_at.table_and_rate(prog, ts)
    Bp, dBp = jax.vmap(lambda t: cl.field_and_rate(field_at, prog, t))(ts)
    np.testing.assert_allclose(np.stack(B, axis=1), Bp, rtol=0, atol=1e-17)
    np.testing.assert_allclose(np.stack(dB, axis=1), dBp, rtol=0, atol=1e-15)
    # a coil set that saturates part of the frame: limited table == limited field at every node
    c = cl.default_coils()
    U0 = cl.apply_limits(c, Bp[0], dBp[0])[1].voltage_V
    c = c._replace(voltage_limit_V=jnp.full(3, 0.6 * float(jnp.max(jnp.abs(U0)))))
    for smooth in (False, True):
        fn = cl.limited_field_fn(field_at, c, smooth=smooth)
        Bl, log = fn.table(prog, ts)
        np.testing.assert_allclose(np.stack(Bl, axis=1), jax.vmap(lambda t: fn(prog, t))(ts), rtol=0, atol=1e-17)
        _, ref = cl.apply_limits(c, Bp[0], dBp[0], smooth=smooth)
        assert bool(jnp.any(ref.saturated))
        np.testing.assert_allclose(log["current_A"], ref.current_A, rtol=1e-13, atol=0)
        np.testing.assert_allclose(log["voltage_V"], ref.voltage_V, rtol=1e-13, atol=0)
        np.testing.assert_array_equal(log["coil_saturated"], ref.saturated)
        np.testing.assert_allclose(log["coil_scale"], ref.scale, rtol=1e-14, atol=0)


def test_rollout_with_frame_table_equals_pointwise_field(shm):
    """A closed-loop rollout whose field_fn carries a frame table (model synthesis, coil limits)
    gives the trajectory and coil log of the same field evaluated node by node."""
    from helixjax.control import scenarios as S
    from helixjax.control.closed_loop import FollowConfig, follow_rollout
    from helixjax.control import closed_loop as CL

    params, info = shm
    path = S.make_path("line")
    fp = S.default_follow_params(params, info)
    st = S.initial_states(path, 3, np.random.default_rng(0), delta_theta_i_rad=float(fp.law.delta_theta_i_rad))
    rcfg = RolloutConfig(dt_s=0.008, substeps=5, n_frames=30)
    run = lambda: follow_rollout(params, st, fp, path, rcfg, FollowConfig("model"), key=jax.random.PRNGKey(2))  # noqa: E731
    tr = run()
    orig = CL.make_follow_controller

    def pointwise(*a, **k):  # the same controller and limited field, without the table hook
        ctrl, ff = orig(*a, **k)
        return ctrl, (lambda cmd, t: ff(cmd, t))

    CL.make_follow_controller = pointwise
    try:
        tr0 = run()
    finally:
        CL.make_follow_controller = orig
    np.testing.assert_allclose(tr.position_m, tr0.position_m, rtol=0, atol=1e-13)
    np.testing.assert_allclose(tr.quat, tr0.quat, rtol=0, atol=1e-12)
    assert "current_A" not in tr0.log  # the pointwise field has no log: the table's is the coil log
    assert tr.log["current_A"].shape == (30, 3, 3) and tr.log["coil_scale"].shape == (30, 3)
    c = cl.default_coils()
    assert np.all(np.abs(np.asarray(tr.log["current_A"])) <= np.asarray(c.current_limit_A)[None, :, None] * (1 + 1e-12))
    # without coil limits the controller logs the request's currents: below saturation (as here)
    # the same trajectory and the same currents as the limited field's table
    assert not np.any(np.asarray(tr.log["coil_saturated"]))
    tr1 = follow_rollout(params, st, fp, path, rcfg, FollowConfig("model", coil_limits=False), key=jax.random.PRNGKey(2))
    np.testing.assert_allclose(tr1.position_m, tr.position_m, rtol=0, atol=1e-13)
    np.testing.assert_allclose(tr1.log["current_A"], tr.log["current_A"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(tr1.log["voltage_V"], tr.log["voltage_V"], rtol=1e-10, atol=1e-12)


def test_stack_by_sum_equals_stack_and_keeps_dtype():
    """kernels.stack_by_sum (the concatenation-free stack of the field's components) equals
    jnp.stack, broadcasts its components and keeps float32 under x64."""
    from helixjax import kernels as kc

    rng = np.random.default_rng(0)
    c = tuple(jnp.asarray(rng.normal(size=(4, 5))) for _ in range(3))
    np.testing.assert_array_equal(kc.stack_by_sum(c), jnp.stack(c))
    mixed = (jnp.ones((2, 1)), jnp.full((1, 3), 2.0), jnp.asarray(3.0))
    np.testing.assert_array_equal(kc.stack_by_sum(mixed), jnp.stack(jnp.broadcast_arrays(*mixed)))
    f32 = tuple(x.astype(jnp.float32) for x in c)
    assert kc.stack_by_sum(f32).dtype == jnp.float32


def test_unlimited_loop_logs_the_request_s_currents(shm):
    """With ``coil_limits=False`` the plant gets the unlimited field, and the frame's coil log
    holds that request's own currents and voltages (I = B/k, U = R I + L dI/dt at the frame
    start), flagged saturated with the scale the limits would apply — not the scaled currents
    of the limited field (which it logged before)."""
    from helixjax.control import scenarios as S
    from helixjax.control.actuation.sensing import Measurement
    from helixjax.control.closed_loop import FollowConfig, init_follow_state, make_follow_decision
    from helixjax.rotations import angles_from_axis, body_axes

    params, info = shm
    path = S.make_path("line")
    fp = S.default_follow_params(params, info)
    st = S.initial_states(path, 1, np.random.default_rng(0), delta_theta_i_rad=float(fp.law.delta_theta_i_rad))
    st1 = jax.tree_util.tree_map(lambda a: a[:, 0], st)
    coils = _coils()._replace(current_limit_A=jnp.array([0.3, 0.3, 0.3]))  # the request (~4 mT) exceeds these
    cfg = FollowConfig("model", coil_limits=False)
    decide, field_fn = make_follow_decision(path, cfg, 0.04, coils)
    td, ti = angles_from_axis(body_axes(st1.quat)[0])
    meas = Measurement(st1.position_m, td, ti, jnp.asarray(True))
    t = 0.2
    _, cmd, log = jax.jit(decide)(init_follow_state(st1, 0.01, cfg), fp, meas, t)
    B, dB = cl.field_and_rate(field_fn, cmd, t)
    k, R, L = coils.coil_constant_T_per_A, coils.resistance_ohm, coils.inductance_H
    np.testing.assert_allclose(log["current_A"], B / k, rtol=1e-12, atol=0)
    np.testing.assert_allclose(log["voltage_V"], R * B / k + L * dB / k, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(np.asarray(log["current_A"]))) > 0.3 and bool(log["coil_saturated"])
    assert 0.0 < float(log["coil_scale"]) < 1.0
