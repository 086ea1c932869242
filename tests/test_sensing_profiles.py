"""Camera model, frequency profiles (§5.2) and the open-loop baseline (§5.5)."""

import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from helixjax import paths  # noqa: E402
from helixjax.heading import disturbance_direction  # noqa: E402
from helixjax.fields import field_at, field_table, rotating_field  # noqa: E402
from helixjax.plant import PlantState  # noqa: E402
from helixjax.presets import preset  # noqa: E402
from helixjax.rollout import RolloutConfig, rollout, simulate_open_loop  # noqa: E402
from helixjax.rotations import angles_from_axis, axis_from_angles, quat_from_angles  # noqa: E402
from helixjax.control import open_loop as ol  # noqa: E402
from helixjax.control.actuation import profiles as pr  # noqa: E402
from helixjax.control.actuation import sensing as se  # noqa: E402
from helixjax.control import synthesis as sy  # noqa: E402


@pytest.fixture(scope="module")
def shm():
    return preset("shm")


def _state(td=0.4, ti=0.3, p=(1e-3, -2e-3, 5e-3)):
    return PlantState(jnp.asarray(p, dtype=float), quat_from_angles(td, ti, 0.7))


# ------------------------------------------------------------------ sensing


def test_noise_statistics():
    cfg = se.SensorConfig()
    st = _state()
    s0 = se.init_sensor(st, cfg)
    keys = jax.random.split(jax.random.PRNGKey(1), 20000)
    _, m = jax.jit(jax.vmap(lambda k: se.measure(s0, st, k, cfg)))(keys)
    true = se.true_measurement(st)
    dp = np.asarray(m.p_m) - np.asarray(true.p_m)
    np.testing.assert_allclose(dp.std(axis=0), 50e-6, rtol=0.10)
    assert np.all(np.abs(dp.mean(axis=0)) < 3e-6)
    for got, ref in ((m.theta_d_rad, true.theta_d_rad), (m.theta_i_rad, true.theta_i_rad)):
        d = np.asarray(got) - float(ref)
        np.testing.assert_allclose(d.std(), math.radians(1.0), rtol=0.10)
    assert np.all(np.asarray(m.valid))
    # independent coordinates
    assert abs(np.corrcoef(dp[:, 0], dp[:, 1])[0, 1]) < 0.05


def _trajectory(n=12):
    ts = np.arange(n)
    return [PlantState(jnp.array([1e-3 * k, 2e-3 * k, -1e-3 * k]), quat_from_angles(0.1 * k - 0.5, 0.05 * k, 0.3 * k))
            for k in ts]


@pytest.mark.parametrize("lat", [1, 2, 0])
def test_latency_exact(lat):
    cfg = se.SensorConfig(latency_frames=lat, position_noise_m=0.0, angle_noise_rad=0.0)
    traj = _trajectory()
    s = se.init_sensor(traj[0], cfg)
    key = jax.random.PRNGKey(0)
    for k, st in enumerate(traj):
        s, m = se.measure(s, st, jax.random.fold_in(key, k), cfg)
        ref = se.true_measurement(traj[max(k - lat, 0)])
        np.testing.assert_allclose(m.p_m, ref.p_m, atol=1e-15)
        np.testing.assert_allclose(m.theta_d_rad, ref.theta_d_rad, atol=1e-12)
        np.testing.assert_allclose(m.theta_i_rad, ref.theta_i_rad, atol=1e-12)


def test_dropped_frames_rate_and_hold():
    cfg = se.SensorConfig(drop_probability=0.3)
    st = _state()

    def step(s, k):
        s, m = se.measure(s, st, jax.random.fold_in(jax.random.PRNGKey(3), k), cfg)
        return s, m

    _, ms = jax.jit(lambda: jax.lax.scan(step, se.init_sensor(st, cfg), jnp.arange(20000)))()
    valid = np.asarray(ms.valid)
    assert abs((~valid).mean() - 0.3) < 0.015
    p = np.asarray(ms.p_m)
    idx = np.nonzero(~valid[1:])[0] + 1
    np.testing.assert_array_equal(p[idx], p[idx - 1])  # held: the previous delivered value
    assert np.all(np.diff(p[valid], axis=0)[:, 0] != 0)  # fresh noise on valid frames
    with pytest.raises(ValueError, match="drop_probability"):
        se.init_sensor(st, se.SensorConfig(drop_probability=1.0))
    with pytest.raises(ValueError, match="latency_frames"):
        se.init_sensor(st, se.SensorConfig(latency_frames=-1))


def test_sensing_vmap_equals_loop_and_jit_equals_eager():
    cfg = se.SensorConfig(drop_probability=0.2)
    states = [_state(0.1 * i, 0.2 - 0.05 * i, (1e-3 * i, 0.0, 0.0)) for i in range(4)]
    batch = PlantState(jnp.stack([s.position_m for s in states]), jnp.stack([s.quat for s in states]))
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    s0 = jax.vmap(lambda s: se.init_sensor(s, cfg))(batch)
    sb, mb = jax.vmap(lambda s, x, k: se.measure(s, x, k, cfg))(s0, batch, keys)
    mj = jax.jit(lambda s, x, k: se.measure(s, x, k, cfg))
    for i, st in enumerate(states):
        si = se.init_sensor(st, cfg)
        s_e, m_e = se.measure(si, st, keys[i], cfg)
        s_j, m_j = mj(si, st, keys[i])
        for a, b, c in zip(jax.tree_util.tree_leaves(m_e), jax.tree_util.tree_leaves(m_j),
                           jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda l: l[i], mb))):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-13, atol=1e-16)
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(c, float), rtol=1e-13, atol=1e-16)


def test_sensing_inside_rollout_latency(shm):
    """In a closed-loop rollout the controller sees at frame k the pose of frame k − 1."""
    params, info = shm
    cfg_s = se.SensorConfig(position_noise_m=0.0, angle_noise_rad=0.0)
    prog = rotating_field(2.3, info.B0_T, axis_from_angles(0.2, info.delta_theta_i_hold_rad))
    q0 = sy.synchronous_quat(params, prog.axis, 0.0, 2.3, info.B0_T)
    state0 = PlantState(jnp.zeros(3), q0)

    def controller(s, x, t, key):
        s, m = se.measure(s, x, key, cfg_s)
        return s, prog, m

    cfg = RolloutConfig(dt_s=0.002, substeps=20, n_frames=8)
    tr = rollout(params, state0, cfg, controller=controller, ctrl_state=se.init_sensor(state0, cfg_s))
    np.testing.assert_allclose(tr.log.p_m[1:], tr.position_m[:-2], atol=1e-15)
    np.testing.assert_allclose(tr.log.p_m[0], tr.position_m[0], atol=1e-15)


# ------------------------------------------------------------------ profiles


def test_profiles_within_limits(shm):
    params, info = shm
    lim = pr.frequency_limits(params, info.B0_T)
    assert lim.f_max_Hz < lim.step_out_Hz and lim.f_min_Hz > 0
    t = jnp.linspace(0.0, 60.0, 6001)
    profs = [
        pr.constant_profile(2.3, lim),
        pr.rectangular_profile(2.0, 3.0, 4.0, lim, duty=0.25),
        pr.sine_sum_profile(3.0, [2.0, 1.0], [0.1, 0.37], [0.0, 1.0], lim),  # deliberately overshooting: clipped
        pr.smooth_random_profile(5, lim),
    ]
    for prof in profs:
        pr.check_profile(prof)
        f = np.asarray(jax.jit(pr.frequency_at)(prof, t))
        assert np.all(f >= lim.f_min_Hz) and np.all(f <= lim.f_max_Hz) and np.all(f < lim.step_out_Hz)
        np.testing.assert_allclose(f, pr.frequency_at(prof, t), rtol=1e-14)
    f_rect = np.asarray(pr.frequency_at(profs[1], t))
    assert set(np.unique(f_rect)) == {2.0, 3.0}
    assert abs((f_rect == 3.0).mean() - 0.25) < 0.01
    f_sin = np.asarray(pr.frequency_at(profs[2], t))
    assert f_sin.max() == lim.f_max_Hz and f_sin.min() == lim.f_min_Hz  # clipping active
    # seeded random profile: reproducible, seed-dependent, smooth, with the requested spread
    a = np.asarray(pr.frequency_at(pr.smooth_random_profile(5, lim), t))
    b = np.asarray(pr.frequency_at(pr.smooth_random_profile(6, lim), t))
    np.testing.assert_array_equal(a, np.asarray(pr.frequency_at(profs[3], t)))
    assert np.abs(a - b).max() > 0.1
    assert np.abs(np.diff(a)).max() < 0.05  # 10 ms steps: no jumps
    assert 0.3 * (lim.f_max_Hz - lim.f_min_Hz) / 6 < a.std() < 2.0 * (lim.f_max_Hz - lim.f_min_Hz) / 6
    # gradient with respect to a profile parameter
    g = jax.grad(lambda m: pr.frequency_at(profs[2]._replace(mean_Hz=m), 0.3))(3.0)
    assert np.isfinite(float(g))


def test_profile_bad_input(shm):
    params, info = shm
    lim = pr.frequency_limits(params, info.B0_T)
    with pytest.raises(ValueError, match=r"freq_Hz = 7 Hz.*step-out frequency 5\.\d+ Hz"):
        pr.constant_profile(7.0, lim)
    with pytest.raises(ValueError, match="freq_Hz.*below f_min"):
        pr.constant_profile(0.5, lim)
    with pytest.raises(ValueError, match="high_Hz"):
        pr.rectangular_profile(2.0, 9.0, 4.0, lim)
    with pytest.raises(ValueError, match="duty"):
        pr.rectangular_profile(2.0, 3.0, 4.0, lim, duty=1.0)
    with pytest.raises(ValueError, match="period_s"):
        pr.rectangular_profile(2.0, 3.0, 0.0, lim)
    with pytest.raises(ValueError, match="profile.freq_Hz"):
        pr.check_profile(pr.ConstantProfile(jnp.asarray(6.0), lim))
    with pytest.raises(ValueError, match="f_min_Hz"):
        pr.frequency_limits(step_out_Hz=3.0, f_min_Hz=2.9)
    with pytest.raises(ValueError, match="amplitudes_Hz"):
        pr.sine_sum_profile(3.0, [1.0, -1.0], [0.1, 0.2], [0.0, 0.0], lim)


# ------------------------------------------------------------------ open loop (§5.5)


def line_dir(yaw):
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


def test_open_loop_straight_line(shm):
    params, info = shm
    yaw = 0.3
    line = paths.line((0.0, 0.0, 0.0), (math.cos(yaw), math.sin(yaw), 0.0), 0.05)
    dd = 0.1
    plan = ol.open_loop_program(line, params, info.B0_T, 2.3, 4.0, delta_theta_d_rad=dd)
    # the velocity direction of the tilted axis (heading.py's disturbance frame) is the tangent
    xd = jax.vmap(lambda n: disturbance_direction(n, dd, info.delta_theta_i_hold_rad), in_axes=1)(plan.axis)
    np.testing.assert_allclose(xd, np.broadcast_to(line_dir(yaw), xd.shape), atol=1e-12)
    # without δθd: axis = tangent tilted straight up by δθi (the hold inclination at 2.3 Hz)
    plan0 = ol.open_loop_program(line, params, info.B0_T, 2.3, 4.0)
    td, ti = jax.vmap(angles_from_axis, in_axes=1)(plan0.axis)
    np.testing.assert_allclose(td, yaw, atol=1e-12)
    np.testing.assert_allclose(ti, info.delta_theta_i_hold_rad, atol=1e-12)
    # planned speed: the nominal held-axis model (= PresetInfo.hold_speed_m_s)
    np.testing.assert_allclose(plan0.speed_m_s, info.hold_speed_m_s, rtol=1e-9)
    np.testing.assert_allclose(plan0.s_m, info.hold_speed_m_s * plan0.t_s, rtol=1e-9)
    # the FieldTable equals fields.field_table built from the same knots
    ref = field_table(np.asarray(plan.t_s), np.asarray(plan.freq_Hz), info.B0_T, np.asarray(plan.axis))
    for a, b in zip(plan.program, ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)
    # the field rotates in the plane ⊥ the tilted axis with amplitude B0
    for t in (0.0, 0.13, 1.7):
        B = field_at(plan0.program, t)
        n = axis_from_angles(yaw, info.delta_theta_i_hold_rad)
        assert abs(float(jnp.dot(B, n))) < 1e-15
        np.testing.assert_allclose(jnp.linalg.norm(B), info.B0_T, rtol=1e-12)


def test_open_loop_inclined_line_and_profile(shm):
    params, info = shm
    lim = pr.frequency_limits(params, info.B0_T)
    prof = pr.rectangular_profile(2.0, 3.0, 1.0, lim)
    d = np.array([1.0, 1.0, 0.4])
    line = paths.line((0.0, 0.0, 0.0), d, 0.02)
    plan = ol.open_loop_program(line, params, info.B0_T, prof, 3.0, delta_theta_i_rad=0.5, dt_s=0.02)
    _, ti = jax.vmap(angles_from_axis, in_axes=1)(plan.axis)
    np.testing.assert_allclose(ti, math.atan2(0.4, math.sqrt(2.0)) + 0.5, atol=1e-12)
    assert np.all(np.diff(np.asarray(plan.s_m)) >= 0) and float(plan.s_m[-1]) <= 0.02 + 1e-15
    # faster where the frequency is higher
    sp = np.asarray(plan.speed_m_s)
    f = np.asarray(plan.freq_Hz)
    assert sp[f == 3.0].mean() > sp[f == 2.0].mean()


def test_open_loop_rollout_advances_and_drifts(shm):
    """Played on the true plant the program moves the swimmer along the line, with the
    drift the paper reports for the open loop (Fig. 12): the model ignores the axis offset."""
    params, info = shm
    yaw = 0.3
    direc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    line = paths.line((0.0, 0.0, 0.0), direc, 0.05)
    plan = ol.open_loop_program(line, params, info.B0_T, 2.3, 3.0)
    q0 = sy.synchronous_quat(params, plan.axis[:, 0], 0.0, 2.3, info.B0_T)
    cfg = RolloutConfig(dt_s=0.002, substeps=20, n_frames=75)
    tr = simulate_open_loop(params, PlantState(jnp.zeros(3), q0), plan.program, cfg)
    p = np.asarray(tr.position_m[-1])
    progress = float(p @ direc)
    assert np.all(np.isfinite(np.asarray(tr.position_m)))
    assert 0.5 * float(plan.s_m[-1]) < progress < 2.0 * float(plan.s_m[-1])
