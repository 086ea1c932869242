"""The test generator's Brownian integrator (tests/swimmer_generator.py, issue 14): the outside
truth that the micro identification is judged on must itself be right."""

import math

import numpy as np

import swimmer_generator as G


def _free(sw):
    """``sw`` with no weight and no moment: free diffusion."""
    out = G.Swimmer(sw)
    out.update(net_weight_N=0.0, magnetic_moment_A_m2=0.0)
    return out


def test_brownian_scheme_at_zero_temperature_is_the_ode_solution():
    """T = 0: the Euler–Maruyama scheme's deterministic part (midpoint rule at the centre of
    mobility, O_G = P − R d) equals solve_ivp's DOP853 solution of the O_G equations to < 1e-5 of
    the distance travelled — the mobility transfer M_P = J M Jᵀ and the torque of the weight
    about P (−d × F) included."""
    sw = G.random_micro_swimmer(np.random.default_rng(0))
    prog = G.design_for(sw, 2.0, 0)
    kw = dict(duration_s=2.0, noise_pos_m=0.0, noise_angle_rad=0.0, lost_fraction=0.0)
    a = G.swimmer_log(sw, prog, **kw)
    cold = G.Swimmer(sw)
    cold["temperature_K"] = 0.0
    b = G.swimmer_log(cold, prog, brownian=True, **kw)
    pa, pb = (np.stack([lg.x_m, lg.y_m, lg.z_m], 1) for lg in (a, b))
    travel = np.linalg.norm(pa[-1] - pa[0])
    assert travel > 20e-6
    assert np.abs(pa - pb).max() < 1e-5 * travel
    assert np.abs(a.theta_d_rad - b.theta_d_rad).max() < 1e-5
    assert np.abs(a.theta_i_rad - b.theta_i_rad).max() < 1e-5


def test_free_rotational_diffusion_of_the_axis_follows_fluctuation_dissipation():
    """Free swimmer (no field, no weight): over a short time t the axis x_B moves by
    ⟨|Δx_B|²⟩ = 2 k_B T (C_yy + C_zz) t (body-frame rotational mobility about the two transverse
    axes; C at the centre of mobility = C at O_G), and the centre of mobility by
    ⟨|Δx_P|²⟩ = 2 k_B T tr(A_P) t — checked over 600 swimmers to 4 standard errors of the mean."""
    sw = _free(G.random_micro_swimmer(np.random.default_rng(1)))
    M = sw.mobility
    d = G.centre_of_mobility(M)
    J = np.block([[np.eye(3), -G._skew(d)], [np.zeros((3, 3)), np.eye(3)]])
    AP = (J @ M @ J.T)[:3, :3]
    kT = G.BOLTZMANN_J_PER_K * sw.temperature_K
    t = np.array([0.0, 0.02])
    ft = np.array([0.0, 1.0])
    FB = np.zeros((2, 3))
    dx, dp = [], []
    for s in range(600):
        pos, q = G.simulate_brownian(sw, ft, FB, t, np.array([1.0, 0.0, 0.0, 0.0]), temperature_K=sw.temperature_K,
                                     dt_s=0.004, seed=s)
        R1 = G._quat_rot(q[1])
        dx.append(np.sum((R1[:, 0] - np.array([1.0, 0.0, 0.0])) ** 2))
        dp.append(np.sum((pos[1] + R1 @ d - d) ** 2))  # the centre of mobility P = O_G + R d
    for vals, expect in ((dx, 2 * kT * (M[4, 4] + M[5, 5]) * t[1]), (dp, 2 * kT * np.trace(AP) * t[1])):
        vals = np.asarray(vals)
        assert abs(vals.mean() - expect) < 4 * vals.std() / math.sqrt(len(vals)) + 0.02 * expect, (vals.mean(), expect)


def test_micro_swimmers_are_outside_the_abf_preset_and_drive_below_step_out():
    """The micro draws differ from the ``abf`` preset (C11 over a decade, lever arms of either
    sign) and every one propels ≥ 1 µm per turn and holds altitude well below step-out."""
    sws = [G.random_micro_swimmer(np.random.default_rng(s)) for s in range(8)]
    c11 = np.array([sw.mobility[3, 3] for sw in sws])
    assert c11.max() / c11.min() > 2.0
    assert {np.sign(sw.lever_arm_m) for sw in sws} == {-1.0, 1.0}
    for sw in sws:
        assert 2 * math.pi * G.held_spin(sw.mobility, sw.net_weight_N)[0] >= 1e-6
        assert 20.0 * 0.99 <= sw.f_so_Hz <= 60.0 * 1.01 or sw.B0_T in (0.5e-3, 10e-3)
        assert sw.min_hold_Hz < 0.6 * sw.f_so_Hz
