"""Decision variables of the gain tuner and the climb bound (``helixjax tune``).

θ per axis is (log ωn, logit ζ) of Proposition 4.1's error dynamics z'' + kt z' + kd z = 0
(arc length; eqs. 25–27): kd = ωn² (1/m²), kt = 2 ζ ωn (1/m), ζ = ζ_min + (ζ_max − ζ_min) σ(ζ̃)
(T1) — positive gains, damping in its box by construction.  The climb bound (T2)–(T3)
keeps the vertical law from tilting the heavy swimmer's axis past the vertical: the peak
slope of the error from a start z0 is z0 ωn g(ζ), g(ζ) = exp(−ζ acos ζ/√(1 − ζ²)).  The
equations and their derivation are in :mod:`helixjax.control.tune`'s docstring and
docs/tuning.md.  ``s`` is a :class:`helixjax.control.tune.settings.TuneSettings`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from helixjax import paths

if TYPE_CHECKING:  # annotations only (settings imports this module)
    from .settings import TuneSettings

__all__ = ["theta_names", "theta_from_params", "apply_theta", "log_gain_names", "log_gains_from_params",
           "log_gains_from_theta", "theta_from_log_gains", "apply_log_gains", "peak_slope_factor",
           "climb_limit_log_wn2", "ClimbBound", "climb_bound", "project_theta", "gains_summary",
           "check_initial_gains", "tune_lam", "zeta_of_gains", "zeta_logit", "ZETA_LOGIT_MAX"]

ZETA_LOGIT_MAX = 8.0  # |ζ̃| bound (σ' > 3e-4 there: the iterate can come back from a box edge)

# ----------------------------------------------------------------------------------
# parameters: decision variables θ (T1) and log-gains φ
# ----------------------------------------------------------------------------------
def tune_lam(s: TuneSettings) -> bool:
    return (s.synthesis == "paper") if s.tune_lam is None else bool(s.tune_lam)


def _tail_names(s: TuneSettings):
    names = []
    if tune_lam(s):
        names.append("log_lam")
    if s.tune_angles:
        names += ["delta_theta_d_rad", "delta_theta_i_rad"]
    return names


def theta_names(s: TuneSettings):
    """Names of the decision variables θ (T1)."""
    return tuple(["log_wn1_per_m", "zeta1_logit", "log_wn2_per_m", "zeta2_logit"] + _tail_names(s))


def log_gain_names(s: TuneSettings):
    """Names of the log-gain vector φ (what the rollout takes; the evaluation's input)."""
    return tuple(["log_kd1", "log_kt1", "log_kd2", "log_kt2"] + _tail_names(s))


def _zeta(u, box, xp):
    lo, hi = box
    return lo + (hi - lo) / (1.0 + xp.exp(-u))


def zeta_logit(z, box):
    """ζ̃ with ζ = ζ_min + (ζ_max − ζ_min) σ(ζ̃) (the inverse of (T1)'s map; numpy scalar),
    clamped 1e-12 inside the box edges."""
    lo, hi = box
    return math.log(max(z - lo, 1e-12) / max(hi - z, 1e-12))


def log_gains_from_theta(theta, s: TuneSettings):
    """φ = (log kd1, log kt1, log kd2, log kt2, …) of θ by (T1); numpy or jax arrays, θ (P[, N])."""
    xp = np if isinstance(theta, np.ndarray) else jnp
    lw1, u1, lw2, u2 = theta[0], theta[1], theta[2], theta[3]
    z1, z2 = _zeta(u1, s.zeta_box, xp), _zeta(u2, s.zeta_box, xp)
    head = [2.0 * lw1, xp.log(2.0 * z1) + lw1, 2.0 * lw2, xp.log(2.0 * z2) + lw2]
    return xp.stack(head + [theta[i] for i in range(4, theta.shape[0])])


def zeta_of_gains(kd, kt):
    return kt / (2.0 * math.sqrt(kd))


def theta_from_log_gains(phi, s: TuneSettings):
    """θ of φ (numpy, unbatched); ValueError if a damping ratio lies outside ``zeta_box``."""
    phi = np.asarray(phi, dtype=np.float64)
    lo, hi = s.zeta_box
    th = []
    for ax, (ikd, ikt) in enumerate(((0, 1), (2, 3)), start=1):
        kd, kt = math.exp(phi[ikd]), math.exp(phi[ikt])
        z = zeta_of_gains(kd, kt)
        if not lo < z < hi:
            raise ValueError(f"initial gains: damping ratio ζ{ax} = kt{ax}/(2√kd{ax}) = {z:.3g} is outside zeta_box "
                             f"({lo}, {hi}) (kd{ax} = {kd:.4g} /m², kt{ax} = {kt:.4g} /m); choose kt{ax} = 2ζ√kd{ax} "
                             f"inside the box or widen zeta_box")
        th += [0.5 * phi[ikd], zeta_logit(z, s.zeta_box)]
    return np.asarray(th + list(phi[4:]), dtype=np.float64)


def log_gains_from_params(fp, s: TuneSettings):
    """φ0 (numpy) from FollowParams ``fp``."""
    law = fp.law
    ph = [math.log(float(law.kd1_per_m2)), math.log(float(law.kt1_per_m)), math.log(float(law.kd2_per_m2)),
          math.log(float(law.kt2_per_m))]
    if tune_lam(s):
        ph.append(math.log(float(fp.lam_T_s_per_rad)))
    if s.tune_angles:
        ph += [float(law.delta_theta_d_rad), float(law.delta_theta_i_rad)]
    return np.asarray(ph, dtype=np.float64)


def theta_from_params(fp, s: TuneSettings):
    """θ0 (numpy) from FollowParams ``fp`` (not yet projected on the climb bound)."""
    return theta_from_log_gains(log_gains_from_params(fp, s), s)


def apply_log_gains(fp, phi, s: TuneSettings):
    """FollowParams with the log-gain vector φ substituted (φ may carry a trailing batch axis)."""
    ex = {n: phi[i] for i, n in enumerate(log_gain_names(s))}
    law = fp.law._replace(kd1_per_m2=jnp.exp(ex["log_kd1"]), kt1_per_m=jnp.exp(ex["log_kt1"]),
                          kd2_per_m2=jnp.exp(ex["log_kd2"]), kt2_per_m=jnp.exp(ex["log_kt2"]))
    if s.tune_angles:
        law = law._replace(delta_theta_d_rad=ex["delta_theta_d_rad"], delta_theta_i_rad=ex["delta_theta_i_rad"])
    fp = fp._replace(law=law)
    if "log_lam" in ex:
        fp = fp._replace(lam_T_s_per_rad=jnp.exp(ex["log_lam"]))
    return fp


def apply_theta(fp, theta, s: TuneSettings):
    """FollowParams with θ substituted through (T1) (θ may carry a trailing batch axis, θ (P[, N]))."""
    return apply_log_gains(fp, log_gains_from_theta(jnp.asarray(theta), s), s)


def check_initial_gains(gains):
    for k in ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m", "lam_T_s_per_rad"):
        v = getattr(gains, k)
        if v is None and k == "lam_T_s_per_rad":
            continue
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"initial gain {k} must be a number; got {v!r}") from None
        if not math.isfinite(f) or f <= 0:
            raise ValueError(f"initial gain {k} must be finite and > 0 (the log-gains are optimised); got {v!r}")


# ----------------------------------------------------------------------------------
# climb bound (T2)–(T3)
# ----------------------------------------------------------------------------------
def peak_slope_factor(zeta):
    """g(ζ) of (T2): max_s |z'(s)| / (z0 ωn) for z'' + 2ζωn z' + ωn² z = 0, z(0) = z0, z'(0) = 0."""
    z = float(zeta)
    if not z > 0:
        raise ValueError(f"zeta must be > 0; got {zeta!r}")
    if abs(z - 1.0) < 1e-6:
        return math.exp(-1.0)
    if z < 1.0:
        return math.exp(-z * math.acos(z) / math.sqrt(1.0 - z * z))
    return math.exp(-z * math.acosh(z) / math.sqrt(z * z - 1.0))


class ClimbBound(NamedTuple):
    """Data of (T3): the available climb angle, the worst start offset, the resulting bound on
    the peak slope z_max ωn2 g(ζ2), and what they came from."""
    margin_rad: float  # π/2 − δθi − path inclination − climb_margin_rad
    z_max_m: float
    hold_inclination_rad: float  # δθi of the controller's model at the run's frequency
    path_inclination_rad: float  # max over the path of its tangent's inclination
    start_slope: float  # z_max ωn2 g(ζ2) of the initial gains
    max_slope: float  # the bound: max(tan(margin_rad), start_slope)


def climb_bound(path, fp, s: TuneSettings):
    """:class:`ClimbBound` of a setting (``fp`` carries the initial gains), or None with
    ``climb_bound=False``.  Where the initial gains already exceed (T3) (the identified shm
    model holds its axis at δθi ≈ 1 rad: the defaults do), the bound is their own peak slope:
    the tuning never makes the climb more aggressive than its start."""
    if not s.climb_bound:
        return None

    L = float(paths.length_m(path))
    xs = jax.vmap(lambda q: paths.frame_at(path, q).x_F)(jnp.linspace(0.0, L, 257))
    incl = float(np.max(np.arcsin(np.clip(np.asarray(xs)[:, 2], -1.0, 1.0))))
    di = float(fp.law.delta_theta_i_rad)
    margin = 0.5 * math.pi - di - max(incl, 0.0) - float(s.climb_margin_rad)
    z_max = float(s.offset_range_m[1])
    kd2, kt2 = float(fp.law.kd2_per_m2), float(fp.law.kt2_per_m)
    start = z_max * math.sqrt(kd2) * peak_slope_factor(zeta_of_gains(kd2, kt2))
    return ClimbBound(margin, z_max, di, incl, start, max(math.tan(max(margin, 0.0)), start))


def climb_limit_log_wn2(zeta2, cb: ClimbBound):
    """Largest log ωn2 allowed by (T3) at damping ratio ``zeta2``."""
    return math.log(cb.max_slope / (cb.z_max_m * peak_slope_factor(zeta2)))


def project_theta(theta, theta0, s: TuneSettings, cb: ClimbBound | None):
    """θ (numpy) projected on the feasible set: the boxes around θ0, |ζ̃| ≤ ZETA_LOGIT_MAX,
    then log ωn2 ≤ the climb limit (T3) at the iterate's ζ2."""
    th = np.array(theta, dtype=np.float64)
    th0 = np.asarray(theta0, dtype=np.float64)
    for i in (0, 2):
        th[i] = np.clip(th[i], th0[i] - 0.5 * s.log_box, th0[i] + 0.5 * s.log_box)
    for i in (1, 3):
        th[i] = np.clip(th[i], -ZETA_LOGIT_MAX, ZETA_LOGIT_MAX)
    if th.shape[0] > 4:
        th[4:] = np.clip(th[4:], th0[4:] - s.log_box, th0[4:] + s.log_box)
    if cb is not None:
        z2 = float(_zeta(th[3], s.zeta_box, np))
        th[2] = min(th[2], climb_limit_log_wn2(z2, cb))
    return th


def gains_summary(phi, s: TuneSettings, cb: ClimbBound | None = None):
    """kd, kt, ωn, ζ per axis of a log-gain vector (and the climb ratio of (T3): ≤ 1 inside)."""
    phi = np.asarray(phi, dtype=np.float64)
    out = {}
    for ax, (ikd, ikt) in enumerate(((0, 1), (2, 3)), start=1):
        kd, kt = math.exp(phi[ikd]), math.exp(phi[ikt])
        out[f"kd{ax}_per_m2"], out[f"kt{ax}_per_m"] = kd, kt
        out[f"wn{ax}_per_m"], out[f"zeta{ax}"] = math.sqrt(kd), zeta_of_gains(kd, kt)
    if cb is not None:
        slope = cb.z_max_m * out["wn2_per_m"] * peak_slope_factor(out["zeta2"])
        out["climb_slope"] = slope
        out["climb_ratio"] = slope / cb.max_slope  # ≤ 1 inside (T3)
    return out
