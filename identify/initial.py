"""A starting model estimated from the logs themselves (no preset): ``initial_models(logs)``.

Everything is a short least-squares fit to kinematics read off the log (numpy, no compile):

1. **Propulsion and sedimentation.** Over 0.5 s windows, the tracked point's mean velocity v̄,
   the mean axis x̄, the field frequency f and the net weight W (meta) fit the roll-averaged
   held-axis model (helixjax.presets docstring)

       v̄ = k (2π f) x̄ − W [a′_∥ x̄_z x̄ + a′_⊥ (ẑ − x̄_z x̄)]

   for k = (D C⁻¹)_xx (m/rad) and the translational mobilities at held rotation a′_∥, a′_⊥
   (m/(N·s)) — robust (Huber) least squares over the windows.
2. **Steering response and step-out.** The axis x turns towards the field's rotation axis n
   (n = B × Ḃ/|B × Ḃ|).  With the magnet following the field at the synchronous lag φ,
   sin φ = f/f_so, the component of the torque m × B that tilts x (from B's component along
   x, rectified by the rotation) averages to ½ m B sin α cos φ, so the angle α between x and
   n closes at

       −dα/dt = κ(f) sin α,   κ(f) = ½ c⊥ m B √(1 − (f/f_so)²),

   c⊥ the transverse rotational mobility.  A fit of κ² = κ₀² − (κ₀/f_so)² f² over the
   frequency levels of the log gives c⊥ = 2κ₀/(m B) and f_so, hence the axial mobility
   c11 ≈ 2π f_so/(m B) (when the levels do not resolve f_so, starts with
   c11/c⊥ ∈ {3, 9} are tried: the ratio of slender helices with a head).  In every start
   c11 is at least 1.2 × 2π f_sync/(m B), f_sync the highest frequency at which the log shows
   synchronous propulsion (:func:`synchronous_max_frequency_Hz`): a start past step-out where
   the swimmer was not would put the model in the asynchronous regime (a rugged loss).
3. **Lever arm.** The weight acts at O_G; r (O_G ahead of the centre of mobility) tilts the
   steady axis below the field axis by Δθi, sin Δθi ≈ −W r cos θi/(m B cos φ)
   (:func:`fit_lever_arm`, calibrated).
4. **The starting mobility** at the log's viscosity (μ_ref = μ of the first log), about the
   centre of mobility: C = diag(c11, c⊥, c⊥) (c22 = c33, a helix's transverse isotropy: the
   neutral value of the unexcited c22), D_c = diag(k c11, 0, 0),
   A_c = diag(a′_∥ + k² c11, a′_⊥, a′_⊥) (so A − D C⁻¹ Dᵀ = diag(a′_∥, a′_⊥, a′_⊥)), then
   moved to O_G by the rigid transfer M_G = Eᵀ M_c E (:func:`transfer`; D_G = D_c − [r]× C
   carries the antisymmetric D23/D32 pair) — symmetric positive definite.  Where the weight is
   too small to resolve sedimentation (|W| a′ below the noise of v̄) a′_⊥ = 1/(6πμ · 10 · 2πk)
   (a sphere as large as ten propulsion lengths per turn, the shm preset's ratio) and
   a′_∥ = a′_⊥ are used.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["InitialModel", "initial_models", "log_kinematics", "field_rotation_at", "fit_propulsion", "fit_steering",
           "fit_lever_arm", "synchronous_max_frequency_Hz",
           "transfer"]


class InitialModel(NamedTuple):
    """A starting model and how it was estimated."""

    mobility: np.ndarray  # (6, 6) at reference_viscosity_Pa_s, body frame about O_G
    reference_viscosity_Pa_s: float
    label: str  # e.g. "data (f_so from the steering response)", "data, c11/c33 = 3"
    estimates: dict  # k_m_per_rad, a_par, a_perp, c_perp, f_so_Hz, c11 (SI, at μ_ref)


def _field_rotation(lg):
    """(t (m−1,), ω_f (m−1, 3) rad/s, |B| (m−1,)) of the sampled field, per sample interval."""
    ft, B = lg.field_t_s, lg.field_B_T
    b0, b1 = B[:-1], B[1:]
    cr = np.cross(b0, b1)
    ang = np.arctan2(np.linalg.norm(cr, axis=1), np.sum(b0 * b1, axis=1))
    nrm = np.linalg.norm(cr, axis=1)
    axis = cr / np.where(nrm > 0, nrm, 1.0)[:, None]
    om = axis * (ang / np.diff(ft))[:, None]
    return 0.5 * (ft[1:] + ft[:-1]), om, 0.5 * (np.linalg.norm(b0, axis=1) + np.linalg.norm(b1, axis=1))


def log_kinematics(lg, ell_m=0.0):
    """Per-frame kinematics of one log (valid frames): t, p (tracked point − ℓ x: O_G), x, ω_f, |B|."""
    v = lg.valid
    t = lg.t_s[v]
    td, ti = lg.theta_d_rad[v], lg.theta_i_rad[v]
    x = np.stack([np.cos(ti) * np.cos(td), np.cos(ti) * np.sin(td), np.sin(ti)], 1)
    p = np.stack([lg.x_m[v], lg.y_m[v], lg.z_m[v]], 1) - ell_m * x
    omf, bm = field_rotation_at(lg, t)
    return t, p, x, omf, bm


def field_rotation_at(lg, t_s):
    """(ω_f (len(t), 3) rad/s, |B| (len(t),) T): the field's angular velocity vector (along its
    rotation axis B × dB/dt) and magnitude at the times ``t_s``, interpolated from the sample
    intervals of :func:`_field_rotation`."""
    tm, om, bm = _field_rotation(lg)
    return np.stack([np.interp(t_s, tm, om[:, k]) for k in range(3)], 1), np.interp(t_s, tm, bm)


def _huber_lstsq(X, y, n_iter=8):
    w = np.ones(len(y))
    beta = np.zeros(X.shape[1])
    for _ in range(n_iter):
        sw = np.sqrt(w)
        beta = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
        r = y - X @ beta
        s = 1.4826 * np.median(np.abs(r)) + 1e-300
        w = np.minimum(1.0, 2.0 * s / np.maximum(np.abs(r), 1e-300))
    cov = np.linalg.pinv((X * w[:, None]).T @ X) * (1.4826 * np.median(np.abs(y - X @ beta))) ** 2
    return beta, np.sqrt(np.clip(np.diag(cov), 0, None))


def _windows(kin, window_s, min_frames=6):
    """Windows of ``window_s`` over one log's kinematics with ≥ ``min_frames`` frames: yields
    (slice, mean velocity (m/s, least-squares slope), mean unit axis x̄, mean field angular
    velocity vector (rad/s))."""
    t, p, x, omf = kin[:4]
    edges = np.arange(t[0], t[-1] + window_s, window_s)
    idx = np.searchsorted(t, edges)
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a < min_frames:
            continue
        tt = t[a:b] - t[a:b].mean()
        vel = (tt @ (p[a:b] - p[a:b].mean(0))) / (tt @ tt)
        xb = x[a:b].mean(0)
        yield slice(a, b), vel, xb / np.linalg.norm(xb), omf[a:b].mean(0)


def fit_propulsion(kins, weights_N, window_s=0.5):
    """(k, a′_∥, a′_⊥, their standard errors) from windowed mean velocities (see the module docstring)."""
    rows, ys = [], []
    for kin, W in zip(kins, weights_N):
        for _, vel, xb, om in _windows(kin, window_s):
            w = float(np.linalg.norm(om))
            ez = np.array([0.0, 0.0, 1.0])
            X = np.stack([w * xb, -W * xb[2] * xb, -W * (ez - xb[2] * xb)], 1)  # (3, 3)
            rows.append(X)
            ys.append(vel)
    if len(rows) < 3:
        raise ValueError("too few windows with 6 valid frames to estimate the propulsion")
    X = np.concatenate(rows)
    y = np.concatenate(ys)
    sc = np.abs(X).max(0) + 1e-300
    beta, se = _huber_lstsq(X / sc, y)
    return beta / sc, se / sc


def synchronous_max_frequency_Hz(kins, k, window_s=0.5):
    """Highest field frequency (Hz, 95th percentile over windows) at which the swimmer still
    propels synchronously: axial speed ≥ 70 % of 2πf k (a swimmer past step-out slips and slows)."""
    fs = []
    for kin in kins:
        for _, vel, xb, om in _windows(kin, window_s):
            w = float(np.linalg.norm(om))
            if w > 0 and vel @ xb >= 0.7 * w * k:
                fs.append(w / (2 * math.pi))
    return float(np.percentile(fs, 95)) if len(fs) >= 3 else 0.0


def fit_steering(kins, moments_A_m2, lag=2, min_angle_rad=math.radians(3.5)):
    """(κ₀ (1/s), f_so (Hz) or NaN, per-level (f, κ) table) from the axis turning toward the field axis."""
    fs, rates, sins, mbs = [], [], [], []
    for (t, p, x, omf, bm), m in zip(kins, moments_A_m2):
        if len(t) <= 2 * lag:
            continue
        xd = (x[2 * lag:] - x[:-2 * lag]) / (t[2 * lag:] - t[:-2 * lag])[:, None]
        xc = x[lag:-lag]
        om = omf[lag:-lag]
        w = np.linalg.norm(om, axis=1)
        n = om / np.where(w > 0, w, 1.0)[:, None]
        perp = n - np.sum(n * xc, 1)[:, None] * xc
        sa = np.linalg.norm(perp, axis=1)
        ok = (sa > math.sin(min_angle_rad)) & (w > 0) & (np.sum(n * xc, 1) > 0)
        u = perp[ok] / sa[ok, None]
        rates.append(np.sum(xd[ok] * u, 1))  # rate at which x turns toward n = −dα/dt ≈ κ sin α (cos α ≈ 1 terms dropped)
        sins.append(sa[ok])
        fs.append(w[ok] / (2 * math.pi))
        mbs.append(m * bm[lag:-lag][ok])
    if not rates or sum(len(r) for r in rates) < 10:
        return float("nan"), float("nan"), []
    r, s, f, mb = (np.concatenate(a) for a in (rates, sins, fs, mbs))
    # κ per frequency level (levels: clusters of f within 5 %)
    order = np.argsort(f)
    levels, cur = [], [order[0]]
    for i in order[1:]:
        if f[i] <= 1.05 * f[cur[0]]:
            cur.append(i)
        else:
            levels.append(cur)
            cur = [i]
    levels.append(cur)
    table = []
    for lv in levels:
        lv = np.asarray(lv)
        if len(lv) < 5:
            continue
        kap = float(np.sum(r[lv] * s[lv]) / np.sum(s[lv] ** 2))
        table.append((float(np.median(f[lv])), kap / float(np.median(mb[lv])), len(lv)))
    if not table:
        return float("nan"), float("nan"), []
    F = np.array([x[0] for x in table])
    K = np.array([x[1] for x in table])  # κ per unit m B
    wts = np.array([x[2] for x in table], dtype=float)
    if len(table) >= 3 and np.ptp(F) > 0.3 * F.max():
        X = np.stack([np.ones_like(F), -F**2], 1)
        sw = np.sqrt(wts)
        beta = np.linalg.lstsq(X * sw[:, None], np.clip(K, 0, None) ** 2 * sw, rcond=None)[0]
        if beta[0] > 0 and beta[1] > 0:
            return math.sqrt(beta[0]), math.sqrt(beta[0] / beta[1]), table
    kap0 = float(np.sum(K * wts) / np.sum(wts))
    return kap0, float("nan"), table


def fit_lever_arm(kins, weights_N, moments_A_m2, f_so_Hz, window_s=0.5, max_angle_rad=math.radians(25.0)):
    """r (m): O_G ahead (+) of the centre of mobility, from the steady pitch of the axis below the
    field axis.  The weight, applied at O_G, turns the body about the centre of mobility at
    c⊥ r W cos θi (nose down for r > 0); a steering response ∝ c⊥ m B cos φ sin Δ balances it,
    so in steady windows

        r = −m B cos φ sin Δθi / (W cos θi),   Δθi = θi(x̄) − θi(n̄),  cos φ = √(1 − (f/f_so)²)

    (c⊥ cancels; the factor is calibrated on the independent swimmers of
    tests/swimmer_generator.py, where the ½ of the rectified tilting torque alone gave r/2 —
    the start only needs the right sign and size).  Median over windows whose axis is within ``max_angle_rad`` of the field
    axis; 0 (neutral) when the weight is too small for the pitch to show."""
    vals = []
    for kin, W, m in zip(kins, weights_N, moments_A_m2):
        x, bm = kin[2], kin[4]
        for win, _, xb, om in (_windows(kin, window_s) if W != 0 else ()):
            a, b = win.start, win.stop
            w = np.linalg.norm(om)
            if w <= 0:
                continue
            n = om / w
            if np.arccos(np.clip(xb @ n, -1, 1)) > max_angle_rad or np.std(x[a:b], axis=0).max() > 0.05:
                continue
            f = w / (2 * math.pi)
            cphi = math.sqrt(max(1.0 - (f / f_so_Hz) ** 2, 0.05)) if math.isfinite(f_so_Hz) else 0.8
            d = math.asin(float(np.clip(xb[2], -1, 1))) - math.asin(float(np.clip(n[2], -1, 1)))
            ti = math.asin(float(np.clip(xb[2], -1, 1)))
            vals.append(-m * float(np.median(bm[a:b])) * cphi * math.sin(d) / (W * math.cos(ti)))
    if len(vals) < 5:
        return 0.0
    return float(np.median(vals))


def transfer(M_c, r):
    """Mobility about O_G from the one about the centre of mobility, O_G = centre + r (body frame):
    M_G = Eᵀ M_c E, E = [[I, 0], [[r]×, I]] — D_G = D_c − [r]× C, A_G = A_c + D_c[r]× − [r]×D_cᵀ
    − [r]×C[r]× (a congruence: SPD is kept; (D C⁻¹)_xx and A − D C⁻¹ Dᵀ are unchanged)."""
    S = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    E = np.block([[np.eye(3), np.zeros((3, 3))], [S, np.eye(3)]])
    return E.T @ M_c @ E


def initial_models(logs, ell_m=0.0):
    """Starting models (list of :class:`InitialModel`, best guess first) from ``logs``."""
    mu_ref = float(logs[0].meta["viscosity_Pa_s"])
    kins = [log_kinematics(lg, ell_m) for lg in logs]
    Ws = [float(lg.meta["net_weight_N"]) * mu_ref / float(lg.meta["viscosity_Pa_s"]) for lg in logs]
    ms = [float(lg.meta["magnetic_moment_A_m2"]) * mu_ref / float(lg.meta["viscosity_Pa_s"]) for lg in logs]
    # (scaling the known W and m by μ_ref/μ expresses each log's mobility at μ_ref)
    (k, apar, aper), se = fit_propulsion(kins, Ws)
    if not k > 0:
        raise ValueError("the logs show no forward propulsion along the axis (k = (D C⁻¹)_xx ≤ 0 from the "
                         "velocities): is the swimmer driven by this field, past step-out, or is θd/θi reversed?")
    a_fb = 1.0 / (6 * math.pi * mu_ref * 10 * 2 * math.pi * k)
    note = []
    if not (aper > 3 * se[2] and aper > 0):
        aper = a_fb
        note.append("a′_⊥ unresolved")
    if not (apar > 3 * se[1] and apar > 0):
        apar = aper
        note.append("a′_∥ unresolved")
    kap0, fso, table = fit_steering(kins, ms)
    if not kap0 > 0:
        raise ValueError("the logs do not show the axis following the field's rotation axis (no steering "
                         "response): the swimmer may be past step-out (asynchronous), or the field axis never "
                         "moves; cannot estimate the rotational mobility — give --init MODEL or log axis steps")
    cperp = 2.0 * kap0
    mB = float(np.median(np.concatenate([m * kn[4] for m, kn in zip(ms, kins)])))
    # a start past step-out at frequencies the log shows synchronous would put the model in the
    # asynchronous regime there (a rugged loss): keep f_so ≥ 1.2 × the highest synchronous frequency
    f_sync = synchronous_max_frequency_Hz(kins, k)
    c11_min = 1.2 * 2 * math.pi * f_sync / mB
    out = []
    ratios = []
    if math.isfinite(fso) and 2 * math.pi * fso / mB > 1.2 * cperp:
        ratios.append(("data (f_so from the steering response)", 2 * math.pi * fso / mB / cperp))
    ratios += [(f"data, c11/c⊥ = {r:g}", r) for r in (3.0, 9.0)]
    r = fit_lever_arm(kins, Ws, ms, fso if math.isfinite(fso) else 2 * math.pi * float("nan"))
    for label, ratio in ratios:
        c11 = max(ratio * cperp, c11_min)
        C = np.diag([c11, cperp, cperp])
        D = np.diag([k * c11, 0.0, 0.0])
        A = np.diag([apar + k * k * c11, aper, aper])
        M = transfer(np.block([[A, D], [D.T, C]]), np.array([r, 0.0, 0.0]))
        est = dict(k_m_per_rad=k, a_par=apar, a_perp=aper, c_perp=cperp, c11=c11, f_so_Hz=fso, ratio=ratio,
                   lever_arm_m=r, f_sync_max_Hz=f_sync, steering_levels=table, notes=note)
        out.append(InitialModel(M, mu_ref, label, est))
    return out
