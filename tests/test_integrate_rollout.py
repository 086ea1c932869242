"""Integrator order, rollout transformations (jit, vmap, grad, no recompilation), bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helixjax import integrate, presets, rotations as R
from helixjax import kernels as k
from helixjax.fields import field_at, rotating_field
from helixjax.plant import PlantState, plant_kernel
from helixjax.rollout import RolloutConfig, rollout, simulate_open_loop
from helixjax.swimmer import make_swimmer, mobility_at


@pytest.fixture(scope="module")
def shm():
    return presets.preset("shm")


def _state(n=None, td=0.2, ti=0.7, roll=0.3):
    q = R.quat_from_angles(td, ti, roll)
    if n is None:
        return PlantState(jnp.zeros(3), q)
    return PlantState(jnp.zeros((3, n)), jnp.tile(q[:, None], (1, n)))


@pytest.fixture(scope="module")
def integrate_to(shm):
    """Integrate 1 s of the shm swimmer with n fixed steps (one compile per integrator)."""
    params, info = shm
    prog = rotating_field(2.3, info.B0_T, axis=(0.6, 0.1, 0.79))
    pk = plant_kernel(params)
    s0 = _state()

    def make(name):
        step = integrate.INTEGRATORS[name]

        @jax.jit
        def run(n):
            dt = 1.0 / n
            rates = integrate.plant_rates(pk, lambda t: k.unstack(field_at(prog, t)))

            def body(i, c):
                return step(rates, i * dt, c[0], c[1], dt)

            p, q = jax.lax.fori_loop(0, n, body, (k.unstack(s0.position_m), k.unstack(s0.quat)))
            return jnp.stack(p), jnp.stack(q)

        return run

    return make


@pytest.mark.parametrize("name,order", [("rkmk4", 4), ("qrk4", 4), ("lie_euler", 1)])
def test_integrator_convergence_order(integrate_to, name, order):
    run = integrate_to(name)
    p_ref, q_ref = run(8000) if order == 1 else run(1600)
    ns = [40, 80, 160, 320] if order == 4 else [500, 1000, 2000, 4000]
    errs = []
    for n in ns:
        p, q = run(n)
        errs.append(float(jnp.linalg.norm(p - p_ref)))
        # stays on SO(3): unit quaternion to round-off
        assert abs(float(jnp.linalg.norm(q)) - 1.0) < 1e-13
    slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    if order == 1:  # reference is itself first order: Richardson-corrected slope
        slope = -np.polyfit(np.log(ns[:3]), np.log(np.abs(np.diff(errs))), 1)[0]
    assert order - 0.25 < slope < order + 0.5, (name, slope, errs)


def _loss_setup(shm, T=2.0):
    params, info = shm
    prog = rotating_field(2.3, info.B0_T, axis=(0.6, 0.0, 0.8))
    cfg = RolloutConfig(dt_s=0.005, substeps=10, n_frames=int(T / 0.05))
    return params, prog, cfg


def test_jit_equals_eager_and_no_recompile(shm):
    params, prog, cfg = _loss_setup(shm, T=0.5)
    traces = []

    def f(p, s, c):
        traces.append(1)
        return rollout(p, s, cfg, command=c)

    jf = jax.jit(f)
    a = jf(params, _state(), prog)
    b = rollout(params, _state(), cfg, command=prog)
    np.testing.assert_allclose(a.position_m, b.position_m, rtol=1e-12, atol=1e-15)
    n0 = len(traces)
    jf(params._replace(viscosity_Pa_s=params.viscosity_Pa_s * 0.9), _state(td=0.4), prog._replace(freq_Hz=prog.freq_Hz * 0.8))
    assert len(traces) == n0  # new values, same shapes: no retrace


def test_batch_axis_equals_vmap_equals_loop(shm):
    params, prog, cfg = _loss_setup(shm, T=0.5)
    visc = jnp.array([1.0, 1.2, 1.412, 1.6])
    td = jnp.array([0.0, 0.5, -0.4, 1.0])
    qs = R.quat_from_angles(td, 0.6 * jnp.ones(4), jnp.zeros(4))
    batched = rollout(params._replace(viscosity_Pa_s=visc), PlantState(jnp.zeros((3, 4)), qs), cfg, command=prog)

    def one(v, q):
        return rollout(params._replace(viscosity_Pa_s=v), PlantState(jnp.zeros(3), q), cfg, command=prog).position_m

    vm = jax.vmap(one, in_axes=(0, 1), out_axes=-1)(visc, qs)
    jone = jax.jit(one)
    loop = np.stack([jone(visc[i], qs[:, i]) for i in range(4)], axis=-1)
    np.testing.assert_allclose(batched.position_m, loop, rtol=1e-11, atol=1e-15)
    np.testing.assert_allclose(vm, loop, rtol=1e-11, atol=1e-15)


def test_grad_wrt_C_matches_central_differences(shm):
    params, prog, cfg = _loss_setup(shm, T=2.0)
    M0 = np.asarray(params.mobility_ref)
    target = jnp.array([3e-3, 1e-3, 2e-3])

    def loss(cvec):
        C = jnp.array([[cvec[0], 0.0, cvec[1]], [0.0, cvec[2], 0.0], [cvec[1], 0.0, cvec[3]]])
        M = jnp.asarray(M0).at[3:, 3:].set(C)
        tr = rollout(params._replace(mobility_ref=M), _state(), cfg, command=prog)
        return jnp.sum((tr.position_m[-1] - target) ** 2) * 1e6

    c0 = jnp.array([M0[3, 3], M0[3, 5], M0[4, 4], M0[5, 5]])
    g = jax.jit(jax.grad(loss))(c0)
    jl = jax.jit(loss)
    for i in range(4):
        h = 1e-4 * abs(float(c0[i]))
        e = jnp.zeros(4).at[i].set(h)
        fd = (jl(c0 + e) - jl(c0 - e)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-8 * float(jnp.abs(g).max()))


def test_no_nan_gradient_at_zero_angular_rate(shm):
    params, _, cfg = _loss_setup(shm, T=0.5)
    still = params._replace(net_weight_N=jnp.asarray(0.0))
    prog0 = rotating_field(0.0, 0.0, axis=(1.0, 0.0, 0.0))

    def loss(p):
        tr = rollout(p, _state(), cfg, command=prog0)
        return jnp.sum(tr.position_m[-1] ** 2) + jnp.sum(tr.quat[-1])

    g = jax.jit(jax.grad(loss))(still)
    for name, leaf in zip(still._fields, g):
        assert np.all(np.isfinite(np.asarray(leaf))), name


def test_axial_spin_keeps_axis_without_coupling(shm):
    """Invariant: a diagonal-C swimmer without weight spun about x_B keeps its axis."""
    params, info = shm
    M = np.diag(np.diag(np.asarray(params.mobility_ref)))
    p = params._replace(mobility_ref=jnp.asarray(M), net_weight_N=jnp.asarray(0.0))
    x = R.axis_from_angles(0.3, 0.4)
    prog = rotating_field(2.0, info.B0_T, axis=x)
    s0 = PlantState(jnp.zeros(3), R.quat_from_angles(0.3, 0.4, 0.0))
    tr = simulate_open_loop(p, s0, prog, RolloutConfig(dt_s=0.002, substeps=25, n_frames=100))
    xb = R.body_axes(tr.quat[-1])[0]
    np.testing.assert_allclose(xb, x, atol=1e-10)


def test_bad_input_errors(shm):
    params, prog, cfg = _loss_setup(shm, T=0.1)
    M = np.asarray(params.mobility_ref)
    with pytest.raises(ValueError, match="mobility_ref.*non-finite"):
        make_swimmer(np.where(np.eye(6) > 0, np.nan, M), (0, 1e-3, 0), reference_viscosity_Pa_s=1.0)
    bad = M.copy()
    bad[3, 3] = -bad[3, 3]
    with pytest.raises(ValueError, match="mobility_ref.*positive definite"):
        make_swimmer(bad, (0, 1e-3, 0), reference_viscosity_Pa_s=1.0)
    asym = M.copy()
    asym[3, 5] *= 2
    with pytest.raises(ValueError, match="mobility_ref.*symmetric"):
        make_swimmer(asym, (0, 1e-3, 0), reference_viscosity_Pa_s=1.0)
    with pytest.raises(ValueError, match="viscosity_Pa_s"):
        make_swimmer(M, (0, 1e-3, 0), reference_viscosity_Pa_s=1.0, viscosity_Pa_s=0.0)
    with pytest.raises(ValueError, match="moment_body_A_m2.*perpendicular"):
        make_swimmer(M, (1e-3, 1e-3, 0), reference_viscosity_Pa_s=1.0)
    with pytest.raises(ValueError, match="params.viscosity_Pa_s has batch shape"):
        rollout(params._replace(viscosity_Pa_s=jnp.ones(3)), _state(4), cfg, command=prog)
    with pytest.raises(ValueError, match="state.quat batch shape"):
        rollout(params, PlantState(jnp.zeros((3, 4)), jnp.zeros((4, 5))), cfg, command=prog)
    with pytest.raises(ValueError, match="dt_s"):
        rollout(params, _state(), cfg._replace(dt_s=0.0), command=prog)
    with pytest.raises(ValueError, match="integrator"):
        rollout(params, _state(), cfg._replace(integrator="euler2"), command=prog)
    with pytest.raises(ValueError, match="name must be one of"):
        presets.preset("bacterium")
    with pytest.raises(ValueError, match="axis"):
        rotating_field(1.0, 1e-3, axis=(0, 0, 0))


def test_mobility_scales_inverse_viscosity(shm):
    params, _ = shm
    p2 = params._replace(viscosity_Pa_s=2.0 * params.reference_viscosity_Pa_s)
    np.testing.assert_allclose(mobility_at(p2), 0.5 * np.asarray(params.mobility_ref), rtol=1e-14)


@pytest.mark.parametrize("integrator", ["rkmk4", "qrk4", "lie_euler"])
def test_field_planned_per_frame_equals_field_inside_the_steps(integrator):
    """The rollout tabulates the field at the integrator's nodes once per frame (outside the
    substep loop); stepping with the field evaluated inside every stage gives the same states."""
    from helixjax import kernels as kc
    from helixjax.fields import field_at
    from helixjax.integrate import INTEGRATORS, plant_rates
    from helixjax.plant import plant_kernel
    from helixjax.rollout import expand_shared
    from helixjax.swimmer import mobility_at

    params, info = presets.preset("shm")
    prog = rotating_field(2.3, info.B0_T, axis=R.axis_from_angles(0.3, 0.95))
    n, dt, sub, frames = 3, 2e-3, 7, 9
    q0 = R.quat_from_angles(jnp.array([0.0, 1.0, 2.0]), jnp.array([0.8, 0.5, -0.2]), jnp.array([0.0, 0.4, 2.0]))
    state = PlantState(jnp.zeros((3, n)), q0)
    tr = simulate_open_loop(params, state, prog, RolloutConfig(dt_s=dt, substeps=sub, n_frames=frames, integrator=integrator))
    pb = expand_shared(params, (n,))
    pk = plant_kernel(pb, mobility_at(pb), 1.0 + 0.0 * state.position_m[0])
    rates = plant_rates(pk, lambda t: kc.unstack(field_at(prog, t)[:, None] * jnp.ones((1, n))))
    p, q = kc.unstack(state.position_m), kc.unstack(state.quat)
    step = jax.jit(lambda t, p, q: INTEGRATORS[integrator](rates, t, p, q, dt))
    for i in range(sub * frames):
        p, q = step(i * dt, p, q)
    np.testing.assert_allclose(np.stack(p), tr.position_m[-1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.stack(q), tr.quat[-1], rtol=0, atol=1e-13)


def test_checkpoint_policies_give_the_same_gradient(shm):
    """Reverse mode through a closed loop: no checkpoint, whole frames rematerialised and the
    substeps rematerialised (controller residuals kept) give one gradient; a bad policy is a
    clear error."""
    params, prog, _ = _loss_setup(shm, T=0.2)

    def controller(c, state, t, key):  # a field axis that follows the swimmer's position
        cmd = prog._replace(axis=prog.axis + c * state.position_m)
        return c, cmd, None

    def loss(gain, policy):
        cfg = RolloutConfig(dt_s=4e-3, substeps=5, n_frames=5, checkpoint=policy)
        tr = rollout(params, _state(), cfg, controller=controller, ctrl_state=gain, command=prog)
        return jnp.sum(tr.position_m[-1] ** 2) * 1e6

    g0 = jax.jit(jax.grad(lambda c: loss(c, False)))(30.0)
    assert np.isfinite(float(g0)) and float(g0) != 0.0
    for policy in (True, "physics"):
        g = jax.jit(jax.grad(lambda c: loss(c, policy)))(30.0)
        assert float(g) == pytest.approx(float(g0), rel=1e-12)
    with pytest.raises(ValueError, match="checkpoint"):
        loss(30.0, "everything")


def test_batched_draw_hook_hands_each_swimmer_its_column(shm):
    """controller.draw_batch(key, n): one draw per frame for the batch, swimmer i gets column i."""
    params, prog, _ = _loss_setup(shm, T=0.1)
    n = 3

    def controller(c, state, t, z):
        return c, prog, dict(z=z)

    controller.draw_batch = lambda key, m: jax.random.normal(key, (2, m))
    cfg = RolloutConfig(dt_s=4e-3, substeps=2, n_frames=3)
    tr = rollout(params, _state(n), cfg, controller=controller, ctrl_state=jnp.zeros(n), command=prog,
                 key=jax.random.PRNGKey(5))
    assert tr.log["z"].shape == (3, 2, n)
    k_frame = jax.random.fold_in(jax.random.PRNGKey(5), 1)
    k_ctrl, _ = jax.random.split(k_frame)
    np.testing.assert_array_equal(tr.log["z"][1], jax.random.normal(k_ctrl, (2, n)))
