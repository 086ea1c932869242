"""Test-only generator of random physical swimmers and their logs (issue 9, item 6).

Independent of helixjax's physics: the mobility comes from a resistive-force sum written
here (not :mod:`helixjax.rft` / :mod:`helixjax.presets`), and the log is written by
``scipy.integrate.solve_ivp`` (DOP853) of the Stokes ODE, not by the identifier's rollout.
Only the experiment design (``helixjax.identify.design_excitation``, what a lab would run)
and the :class:`helixjax.logs.Log` container are shared.

Swimmer (body frame: x_B the helix axis, head in front; y_B the magnetisation):

* helix centreline r(φ) = (p φ/2π − L/2, R cos(φ + φ₀), ±R sin(φ + φ₀)), φ ∈ [0, 2πN],
  L = N p, wound (``hand``) so that it advances along +x_B when turning positively about x_B; the phase φ₀ (random) sets the helix ends relative to the magnet,
  hence the sign of c13 and c12;
* local drag per unit length f = −(ξ_t t tᵀ + ξ_n (I − t tᵀ)) u (Gray–Hancock,
  ξ_t = 2πμ/(ln(2λ/b) − ½), ξ_n = 4πμ/(ln(2λ/b) + ½), λ = 0.09 × the contour per turn);
* spherical head of radius a centred at x_h = L/2 + a, possibly off the axis by a
  small random offset: Stokes drag 6πμa, 8πμa³;
* resistance about the reference point O_G (the centre of net weight, chosen anywhere
  between the tail's middle and the head, so the lever arm to the centre of mobility has
  either sign):  R = Σ ds [[K, −K[r]×], [[r]×K, −[r]×K[r]×]] (r relative to O_G);
  mobility M = R⁻¹ (SPD by construction);
* moment m = m₀ × U(0.3, 3) (log-uniform), net weight W = W₀ × U(0.3, 3), viscosity
  U(0.5, 1.5) Pa·s; field amplitude B0 ∈ [1, 8] mT putting step-out at 2.5–10 Hz.

ODE integrated (world frame, quaternion q body → world):
    [v_B; Ω_B] = M [Rᵀ(−W ẑ); m_B × Rᵀ B(t)],   ṗ = R v_B,   q̇ = ½ q ⊗ (0, Ω_B),
with B(t) the field samples linearly interpolated (log format v1's definition).
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.integrate import solve_ivp

MU0 = 4e-7 * math.pi
G_M_S2 = 9.81

__all__ = ["random_swimmer", "draw_swimmer", "random_micro_swimmer", "draw_micro_swimmer", "micro_noise_pos_m", "centre_of_mobility", "simulate_brownian", "design_for", "f_so_Hz", "min_hold_Hz", "resistance_helix_head", "simulate_ivp", "swimmer_log", "held_spin", "Swimmer"]


def _skew(r):
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def resistance_helix_head(mu, R, p, N, b, a, phase, head_offset, origin, hand=-1.0, n_seg=400):
    """6×6 resistance [F; T] = Res [v; Ω] about ``origin`` (body frame), SI.

    ``hand`` = −1 winds the helix so that it advances along +x_B when it turns positively
    about x_B (the body-frame convention), +1 the mirror image."""
    L = N * p
    phi = (np.arange(n_seg) + 0.5) * (2 * math.pi * N / n_seg)
    dphi = 2 * math.pi * N / n_seg
    pts = np.stack([p * phi / (2 * math.pi) - L / 2, R * np.cos(phi + phase), hand * R * np.sin(phi + phase)], 1)
    tan = np.stack([np.full_like(phi, p / (2 * math.pi)), -R * np.sin(phi + phase), hand * R * np.cos(phi + phase)], 1)
    ds = np.linalg.norm(tan, axis=1) * dphi
    t = tan / np.linalg.norm(tan, axis=1)[:, None]
    lam = 0.09 * math.hypot(p, 2 * math.pi * R)
    xi_t = 2 * math.pi * mu / (math.log(2 * lam / b) - 0.5)
    xi_n = 4 * math.pi * mu / (math.log(2 * lam / b) + 0.5)
    Res = np.zeros((6, 6))
    for r, tt, d in zip(pts - origin, t, ds):
        K = (xi_t * np.outer(tt, tt) + xi_n * (np.eye(3) - np.outer(tt, tt))) * d
        S = _skew(r)
        Res += np.block([[K, -K @ S], [S @ K, -S @ K @ S]])
    rh = np.array([L / 2 + a, head_offset[0], head_offset[1]]) - origin
    S = _skew(rh)
    kf, kt = 6 * math.pi * mu * a, 8 * math.pi * mu * a**3
    Res += np.block([[kf * np.eye(3), -kf * S], [kf * S, kt * np.eye(3) - kf * S @ S]])
    return 0.5 * (Res + Res.T)


def centre_of_mobility(M):
    """Body-frame point r_cm (relative to the point M is written about) where the coupling block
    is symmetric: D_P = D − [r]× C symmetric (3 antisymmetric equations, solved here)."""
    C0, D0 = M[3:, 3:], M[:3, 3:]
    Aop = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1.0
        X = -_skew(e) @ C0
        Aop[:, j] = [X[1, 2] - X[2, 1], X[2, 0] - X[0, 2], X[0, 1] - X[1, 0]]
    rhs = -np.array([D0[1, 2] - D0[2, 1], D0[2, 0] - D0[0, 2], D0[0, 1] - D0[1, 0]])
    return np.linalg.solve(Aop, rhs)


def _placed_mobility(rng, mu, R, p, N, b, a, phase, head_off, *, lever_arm_m=None, near_diagonal=False,
                     lever_range=(0.5e-3, None)):
    """(M about O_G, hand, x_G, r_cm): the helix wound to advance along +x_B, O_G placed on the
    axis ``lever_arm_m`` ahead of the centre of mobility (default random sign, |·| in
    ``lever_range`` — upper bound None: 0.35 × the helix length), or at it (``near_diagonal``)."""
    hand = -1.0
    M0 = np.linalg.inv(resistance_helix_head(mu, R, p, N, b, a, phase, head_off, np.zeros(3), hand))
    if held_spin(M0, 0.0)[0] < 0:  # wind it the other way so that it advances along +x_B
        hand = 1.0
        M0 = np.linalg.inv(resistance_helix_head(mu, R, p, N, b, a, phase, head_off, np.zeros(3), hand))
    r_cm = centre_of_mobility(M0)
    if near_diagonal:
        x_G = r_cm[0]
    elif lever_arm_m is not None:
        x_G = r_cm[0] + lever_arm_m
    else:
        hi = lever_range[1] if lever_range[1] is not None else 0.35 * N * p
        x_G = r_cm[0] + rng.choice([-1, 1]) * rng.uniform(lever_range[0], hi)
    origin = np.array([x_G, r_cm[1] if near_diagonal else 0.0, r_cm[2] if near_diagonal else 0.0])
    M = np.linalg.inv(resistance_helix_head(mu, R, p, N, b, a, phase, head_off, origin, hand))
    return 0.5 * (M + M.T), hand, x_G, r_cm


class Swimmer(dict):
    """A random swimmer: mobility (6×6 at viscosity, about O_G), moment, weight, B0, geometry."""

    __getattr__ = dict.__getitem__


def held_spin(M, W):
    """(k = (D C⁻¹)_xx m/rad, a′_∥, a′_⊥) of the held-axis spin (written here, not helixjax's)."""
    A, D, C = M[:3, :3], M[:3, 3:], M[3:, 3:]
    DCi = np.linalg.solve(C, D.T).T
    Ap = A - DCi @ D.T
    return DCi[0, 0], Ap[0, 0], 0.5 * (Ap[1, 1] + Ap[2, 2])


def min_hold_Hz(M, W):
    """Lowest frequency at which a roll-averaged held-axis swimmer can hold altitude (Hz)."""
    k, apar, aper = held_spin(M, W)
    u = np.linspace(1e-3, 1.0, 4000)
    return abs(W) * np.min((apar - aper) * u + aper / u) / (2 * math.pi * k)


def f_so_Hz(M, m, B0):
    C = M[3:, 3:]
    a, b, d = C[0, 0], C[0, 2], C[2, 2]
    return (0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)) * m * B0 / (2 * math.pi)


def random_swimmer(rng, *, lever_arm_m=None, weight_factor=None, near_diagonal=False, tracked_offset_m=0.0,
                   require_hold=True):
    """A random swimmer that a lab could identify: redrawn until it propels ≥ 0.15 mm per turn
    and (``require_hold``) can hold altitude below 0.6 f_so (see :func:`draw_swimmer`)."""
    for _ in range(200):
        sw = draw_swimmer(rng, lever_arm_m=lever_arm_m, weight_factor=weight_factor, near_diagonal=near_diagonal,
                          tracked_offset_m=tracked_offset_m)
        k = held_spin(sw.mobility, sw.net_weight_N)[0]
        if 2 * math.pi * k >= 0.15e-3 and (not require_hold or sw.min_hold_Hz < 0.6 * sw.f_so_Hz):
            return sw
    raise RuntimeError("generator: no acceptable swimmer in 200 draws")


def _draw_geometry(rng, mu, R, pitch_over_R, b, a):
    """(μ, R, p, N, b, a, phase, head offset): uniform draws in the given (low, high) ranges, pitch
    p = R × U(pitch_over_R), N U(2, 4) turns, helix-end phase U(0, 2π), head off the axis N(0, 0.15 a)."""
    mu_, R_ = rng.uniform(*mu), rng.uniform(*R)
    p_ = R_ * rng.uniform(*pitch_over_R)
    N_, b_, a_ = rng.uniform(2.0, 4.0), rng.uniform(*b), rng.uniform(*a)
    return mu_, R_, p_, N_, b_, a_, rng.uniform(0, 2 * math.pi), rng.normal(0.0, 0.15 * a_, 2)


def _swimmer(M, hand, x_G, r_cm, mu, m, W, B0, geometry, **extra):
    return Swimmer(mobility=M, viscosity_Pa_s=mu, magnetic_moment_A_m2=m, net_weight_N=W, B0_T=B0,
                   f_so_Hz=f_so_Hz(M, m, B0), min_hold_Hz=min_hold_Hz(M, W), lever_arm_m=x_G - r_cm[0],
                   geometry=dict(hand=hand, **geometry, origin_x_m=x_G), **extra)


def draw_swimmer(rng, *, lever_arm_m=None, weight_factor=None, near_diagonal=False, tracked_offset_m=0.0):
    """Draw a physical swimmer outside the preset family (see the module docstring).

    ``lever_arm_m`` — put O_G this far ahead (+x) of the centre of mobility (default: random,
    either sign); ``near_diagonal`` — O_G at the centre of mobility (D nearly diagonal);
    ``weight_factor`` — W = W₀ × factor (default log-uniform 0.3–3)."""
    mu, R, p, N, b, a, phase, head_off = _draw_geometry(rng, (0.5, 1.5), (1.0e-3, 3.0e-3), (1.5, 4.0),
                                                        (0.25e-3, 0.6e-3), (1.5e-3, 3.5e-3))
    M, hand, x_G, r_cm = _placed_mobility(rng, mu, R, p, N, b, a, phase, head_off, lever_arm_m=lever_arm_m,
                                         near_diagonal=near_diagonal)
    # NdFeB magnet Ø 1.2a × 0.8a in the head (Br 1.2 T), tail resin in glycerol-like fluid
    V_mag = math.pi * (1.2 * a) ** 2 / 4 * (0.8 * a)
    m0 = 1.2 * V_mag / MU0
    V_tail = math.pi * b * b * N * math.hypot(p, 2 * math.pi * R)
    V_head = 4 / 3 * math.pi * a**3
    W0 = G_M_S2 * ((1180 - 1260) * (V_tail + V_head - V_mag) + (7500 - 1260) * V_mag)
    m = m0 * math.exp(rng.uniform(math.log(0.3), math.log(3.0)))
    W = W0 * (weight_factor if weight_factor is not None else math.exp(rng.uniform(math.log(0.3), math.log(3.0))))
    # field amplitude: a step-out between 2.5 and 10 Hz (log-uniform; a lab drives well below its
    # 30 Hz camera), within 1–8 mT
    fso_target = math.exp(rng.uniform(math.log(2.5), math.log(10.0)))
    B0 = float(np.clip(fso_target / f_so_Hz(M, m, 1.0), 1e-3, 8e-3))
    k, _, _ = held_spin(M, W)
    if k <= 0:
        raise RuntimeError("generator: the helix should advance along +x_B")
    return _swimmer(M, hand, x_G, r_cm, mu, m, W, B0, dict(
        helix_radius_m=R, pitch_m=p, turns=N, filament_radius_m=b, head_radius_m=a, phase_rad=phase,
        head_offset_m=head_off.tolist()), tracked_offset_m=float(tracked_offset_m))


def draw_micro_swimmer(rng):
    """A random micro swimmer (ABF scale, outside the ``abf`` preset's family): the same
    helix + head resistive-force sum at µm sizes in water (μ = 1e-3 × U(0.8, 1.2) Pa·s, 293 K):
    R U(1, 2.5) µm, pitch R × U(3, 6), U(2, 4) turns, filament U(0.2, 0.4) µm, head radius
    U(1.5, 3) µm off the axis by N(0, 0.15 a); O_G 0.5 µm–0.35 L from the centre of mobility,
    either side; moment 1e-13 A·m² × (a / 2 µm)³ × logU(0.3, 3) (a soft-magnetic head);
    near-buoyant (body 20–150 kg/m³ denser than water); B0 putting step-out at logU(20, 60) Hz
    within 0.5–10 mT."""
    mu, R, p, N, b, a, phase, head_off = _draw_geometry(rng, (0.8e-3, 1.2e-3), (1.0e-6, 2.5e-6), (3.0, 6.0),
                                                        (0.2e-6, 0.4e-6), (1.5e-6, 3.0e-6))
    M, hand, x_G, r_cm = _placed_mobility(rng, mu, R, p, N, b, a, phase, head_off, lever_range=(0.5e-6, None))
    m = 1e-13 * (a / 2e-6) ** 3 * math.exp(rng.uniform(math.log(0.3), math.log(3.0)))
    V = math.pi * b * b * N * math.hypot(p, 2 * math.pi * R) + 4 / 3 * math.pi * a**3
    W = G_M_S2 * rng.uniform(20.0, 150.0) * V
    fso_target = math.exp(rng.uniform(math.log(20.0), math.log(60.0)))
    B0 = float(np.clip(fso_target / f_so_Hz(M, m, 1.0), 0.5e-3, 10e-3))
    return _swimmer(M, hand, x_G, r_cm, mu, m, W, B0, dict(
        helix_radius_m=R, pitch_m=p, turns=N, filament_radius_m=b, head_radius_m=a, phase_rad=phase,
        head_offset_m=head_off.tolist()), tracked_offset_m=0.0, temperature_K=293.0,
        centre_of_mobility_m=(r_cm - np.array([x_G, 0.0, 0.0])).tolist())


def micro_noise_pos_m(sw):
    """Position tracking noise of ``excite``'s scale-aware default for ``sw``: 4 % of the
    propulsion per turn 2π (D C⁻¹)_xx, within 0.5–50 µm (written here)."""
    return float(np.clip(0.04 * 2 * math.pi * abs(held_spin(sw.mobility, sw.net_weight_N)[0]), 0.5e-6, 50e-6))


def random_micro_swimmer(rng):
    """:func:`draw_micro_swimmer` redrawn until it propels ≥ 1 µm per turn and holds altitude below
    0.6 f_so."""
    for _ in range(200):
        sw = draw_micro_swimmer(rng)
        if 2 * math.pi * held_spin(sw.mobility, sw.net_weight_N)[0] >= 1e-6 and sw.min_hold_Hz < 0.6 * sw.f_so_Hz:
            return sw
    raise RuntimeError("generator: no acceptable micro swimmer in 200 draws")


def _rot_rows(w, x, y, z):
    """Rows of the rotation matrix of the unit quaternion (w, x, y, z), as tuples of floats."""
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def _quat_rot(q):
    return np.array(_rot_rows(*q))


def _cross(a, b):
    """a × b of two 3-vectors (np.cross costs ~50 µs a call here: most of the generator's time)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def simulate_ivp(sw, field_t_s, field_B_T, t_frames, q0, rtol=1e-9):
    """Positions of O_G (n, 3) and quaternions (n, 4) at ``t_frames`` (solve_ivp, DOP853)."""
    M = sw["mobility"]
    ft, FB = np.asarray(field_t_s), np.asarray(field_B_T)
    ft_list, FB_list, n_ft = ft.tolist(), FB.tolist(), len(ft)
    m_y, W = float(sw["magnetic_moment_A_m2"]), float(sw["net_weight_N"])  # m = (0, m_y, 0) body, F = (0, 0, −W) world

    def rhs(t, y):
        # scalar arithmetic (small numpy arrays cost ~1 µs an operation: most of the solve's time)
        w, x, yq, z = (float(v) for v in y[3:])
        inv = 1.0 / math.sqrt(w * w + x * x + yq * yq + z * z)
        w, x, yq, z = w * inv, x * inv, yq * inv, z * inv
        Rm = _rot_rows(w, x, yq, z)
        i = min(max(bisect.bisect_left(ft_list, t) - 1, 0), n_ft - 2)
        s = (t - ft_list[i]) / (ft_list[i + 1] - ft_list[i])
        B = [FB_list[i][k] * (1 - s) + FB_list[i + 1][k] * s for k in range(3)]
        Bb = [Rm[0][k] * B[0] + Rm[1][k] * B[1] + Rm[2][k] * B[2] for k in range(3)]  # Rᵀ B
        # wrench: Rᵀ(0, 0, −W) and m × Bb with m = (0, m_y, 0)
        wrench = np.array([-W * Rm[2][0], -W * Rm[2][1], -W * Rm[2][2], m_y * Bb[2], 0.0, -m_y * Bb[0]])
        vx, vy, vz, ox, oy, oz = (M @ wrench).tolist()
        return np.array([Rm[0][0] * vx + Rm[0][1] * vy + Rm[0][2] * vz,
                         Rm[1][0] * vx + Rm[1][1] * vy + Rm[1][2] * vz,
                         Rm[2][0] * vx + Rm[2][1] * vy + Rm[2][2] * vz,
                         0.5 * (-x * ox - yq * oy - z * oz), 0.5 * (w * ox + yq * oz - z * oy),
                         0.5 * (w * oy + z * ox - x * oz), 0.5 * (w * oz + x * oy - yq * ox)])

    dt_field = float(np.median(np.diff(ft)))
    sol = solve_ivp(rhs, (t_frames[0], t_frames[-1]), np.concatenate([np.zeros(3), q0]), method="DOP853",
                    t_eval=t_frames, rtol=rtol, atol=1e-12, max_step=dt_field)
    if not sol.success:
        raise RuntimeError(sol.message)
    q = sol.y[3:].T
    return sol.y[:3].T, q / np.linalg.norm(q, axis=1)[:, None]


BOLTZMANN_J_PER_K = 1.380649e-23


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_exp(phi):
    """Unit quaternion of the rotation vector ``phi`` (rad)."""
    a = float(np.linalg.norm(phi))
    if a < 1e-12:
        return np.array([1.0, *(0.5 * phi)])
    return np.array([math.cos(a / 2), *(math.sin(a / 2) / a * phi)])


def simulate_brownian(sw, field_t_s, field_B_T, t_frames, q0, *, temperature_K, dt_s, seed):
    """Positions of O_G (n, 3) and quaternions (n, 4) at ``t_frames`` under thermal noise: an
    Euler–Maruyama scheme written here (not :mod:`helixjax.integrate`), on the *centre of
    mobility* P (body offset d from O_G, :func:`centre_of_mobility`), where the coupling block is
    symmetric and the Itô drift kT ∇·M of the rigid body vanishes (Delong, Balboa Usabiaga &
    Donev, J. Chem. Phys. 143, 144107 (2015)); O_G = P − R d then carries the rotational
    diffusion's own drift towards P.

    Step (dt ≤ ``dt_s``, a divisor of the frame period): the deterministic twist
    M_P [Rᵀ F_w; m × RᵀB − d × RᵀF_w] by the midpoint rule, plus the kick ξ = chol(2 k_B T M_P dt) z
    in the body frame: x_P += R (v dt + ξ_v), q ← q ⊗ exp((Ω dt + ξ_Ω)/2).  M_P = J M Jᵀ,
    J = [[I, −[d]×], [0, I]] (v_P = v_G + Ω × d, T_P = T_G − d × F)."""
    M = np.asarray(sw["mobility"], dtype=float)
    d = centre_of_mobility(M)
    J = np.block([[np.eye(3), -_skew(d)], [np.zeros((3, 3)), np.eye(3)]])
    MP = J @ M @ J.T
    MP = 0.5 * (MP + MP.T)
    m_b = np.array([0.0, sw["magnetic_moment_A_m2"], 0.0])
    Fw = np.array([0.0, 0.0, -sw["net_weight_N"]])
    ft, FB = np.asarray(field_t_s), np.asarray(field_B_T)
    frame_dt = float(t_frames[1] - t_frames[0])
    sub = max(1, int(math.ceil(frame_dt / dt_s - 1e-9)))
    h = frame_dt / sub
    Lk = np.sqrt(2.0 * BOLTZMANN_J_PER_K * temperature_K * h) * np.linalg.cholesky(MP)
    rng = np.random.default_rng(seed)

    def field(t):
        return np.array([np.interp(t, ft, FB[:, k]) for k in range(3)])

    def twist(t, q):
        Rm = _quat_rot(q)
        Fb = Rm.T @ Fw
        return MP @ np.concatenate([Fb, _cross(m_b, Rm.T @ field(t)) - _cross(d, Fb)]), Rm

    q = np.asarray(q0, dtype=float)
    x = _quat_rot(q) @ d
    pos, quats = [x - _quat_rot(q) @ d], [q]
    t = float(t_frames[0])
    for _ in range(len(t_frames) - 1):
        for _ in range(sub):
            tw0, R0 = twist(t, q)
            qm = _quat_mul(q, _quat_exp(0.5 * h * tw0[3:]))
            twm, Rmid = twist(t + 0.5 * h, qm)
            xi = Lk @ rng.standard_normal(6)
            x = x + Rmid @ twm[:3] * h + R0 @ xi[:3]
            q = _quat_mul(q, _quat_exp(h * twm[3:] + xi[3:]))
            q = q / np.linalg.norm(q)
            t += h
        pos.append(x - _quat_rot(q) @ d)
        quats.append(q)
    return np.array(pos), np.array(quats)


def swimmer_log(sw, program, *, duration_s=60.0, rate_Hz=30.0, seed=0, noise_pos_m=50e-6,
                noise_angle_rad=math.radians(1.0), lost_fraction=0.05, reference_viscosity_Pa_s=None,
                brownian=False, dt_s=None):
    """A noisy :class:`helixjax.logs.Log` of ``sw`` under ``program`` (a FieldTable): solve_ivp, or
    with ``brownian`` (temperature ``sw.temperature_K``) :func:`simulate_brownian` at steps
    ≤ ``dt_s`` (default 1/(40 f_max) and ≤ 0.1 / (m B0 c_max))."""
    from helixjax.fields import field_at  # the programmed field (what the coils play)
    from helixjax.logs import Log
    import jax.numpy as jnp

    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_Hz)) + 1
    t = np.arange(n) / rate_Hz
    fmax = float(np.max(np.asarray(program.freq_Hz)))
    field_rate = max(200.0, 40.0 * fmax)
    ft = np.arange(0.0, t[-1] + 2.0 / field_rate, 1.0 / field_rate)
    FB = np.asarray(field_at(program, jnp.asarray(ft))).T  # (m, 3)
    ax0 = np.asarray(program.axis)[:, 0]
    ax0 = ax0 / np.linalg.norm(ax0)
    td0, ti0 = math.atan2(ax0[1], ax0[0]), math.asin(ax0[2])
    # initial quaternion: yaw td0, pitch −ti0 (nose up), roll with y_B along the field ⊥ axis
    cy, sy, cp, sp = math.cos(td0 / 2), math.sin(td0 / 2), math.cos(-ti0 / 2), math.sin(-ti0 / 2)
    q_yp = np.array([cy * cp, -sy * sp, cy * sp, sy * cp])
    Rm = _quat_rot(q_yp)
    b = FB[0] - (FB[0] @ Rm[:, 0]) * Rm[:, 0]
    roll = math.atan2(b @ Rm[:, 2], b @ Rm[:, 1])
    qr = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    w1, x1, y1, z1 = q_yp
    w2, x2, y2, z2 = qr
    q0 = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                   w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    if brownian:
        c_max = float(np.linalg.eigvalsh(np.asarray(sw["mobility"])[3:, 3:]).max())
        bmax = float(np.max(np.linalg.norm(FB, axis=1)))
        h = dt_s or min(1.0 / (40.0 * fmax), 0.1 / (sw["magnetic_moment_A_m2"] * bmax * c_max))
        pos, q = simulate_brownian(sw, ft, FB, t, q0, temperature_K=float(sw["temperature_K"]), dt_s=h,
                                   seed=seed + 7919)
    else:
        pos, q = simulate_ivp(sw, ft, FB, t, q0)
    xb = np.array([_quat_rot(qq)[:, 0] for qq in q])
    pos = pos + sw.get("tracked_offset_m", 0.0) * xb
    td = np.arctan2(xb[:, 1], xb[:, 0]) + rng.normal(0, noise_angle_rad, n)
    ti = np.arcsin(np.clip(xb[:, 2], -1, 1)) + rng.normal(0, noise_angle_rad, n)
    P = pos + rng.normal(0, noise_pos_m, (n, 3))
    valid = rng.random(n) >= lost_fraction
    valid[:2] = True
    nan = np.where(valid, 1.0, np.nan)
    mu_ref = reference_viscosity_Pa_s or sw["viscosity_Pa_s"]
    meta = {"format": "helixjax-log", "version": 1, "viscosity_Pa_s": float(sw["viscosity_Pa_s"]),
            "magnetic_moment_A_m2": float(sw["magnetic_moment_A_m2"]), "net_weight_N": float(sw["net_weight_N"]),
            "camera_rate_Hz": float(rate_Hz), "tracking_noise_position_m": float(noise_pos_m),
            "tracking_noise_angle_rad": float(noise_angle_rad),
            "generator": "tests/swimmer_generator.py (" + ("Euler–Maruyama at the centre of mobility" if brownian
                                                           else "solve_ivp") + ")",
            "truth": {"reference_viscosity_Pa_s": float(mu_ref), "lever_arm_m": float(sw["lever_arm_m"]),
                      "mobility_6x6": (np.asarray(sw["mobility"]) * sw["viscosity_Pa_s"] / mu_ref).tolist()}}
    if brownian:
        meta["temperature_K"] = float(sw["temperature_K"])
    td = np.arctan2(np.sin(td), np.cos(td))
    ti = np.clip(ti, -math.pi / 2, math.pi / 2)
    return Log(meta=meta, t_s=t, x_m=P[:, 0] * nan, y_m=P[:, 1] * nan, z_m=P[:, 2] * nan, theta_d_rad=td * nan,
               theta_i_rad=ti * nan, valid=valid, field_t_s=ft, field_B_T=FB)


def design_for(sw, duration_s, seed):
    """The identification program a lab would run for ``sw`` (helixjax.identify.design_excitation)."""
    import jax.numpy as jnp
    from helixjax.identify import design_excitation
    from helixjax.swimmer import make_swimmer

    p = make_swimmer(jnp.asarray(sw["mobility"]), (0.0, sw["magnetic_moment_A_m2"], 0.0),
                     reference_viscosity_Pa_s=sw["viscosity_Pa_s"], net_weight_N=sw["net_weight_N"])
    return design_excitation(p, B0_T=sw["B0_T"], duration_s=duration_s, seed=seed)
