"""Parametrisation of the identified swimmer model: θ (unconstrained, dimensionless) → mobility.

Model identified (paper eq. 3, body frame, about O_G — the centre of net weight —, at the
reference viscosity μ_ref): [v_B; Ω_B] = (μ_ref/μ) M [F_B; T_B], M = [[A, D], [Dᵀ, C]].

**The whole 6×6 mobility, SPD by construction.**  With s = √diag(M₀) of the initial model
M₀ and the body components reordered as (Ω_x, Ω_z, v_x, v_y, v_z, Ω_y) (permutation P),

    M = S Pᵀ (L Lᵀ) P S,   S = diag(s),   L lower-triangular, L_ii = L₀,ii e^{θ_ii},
    L_ij = L₀,ij + θ_ij (i > j),

so θ = 0 is the initial model, every coordinate is O(1) (a log-scale or a correlation-like
entry of the diagonally scaled mobility), and any θ gives a symmetric positive definite M.
The order puts first what the magnetic torque (which lies in the body x–z plane) drives:
rows 0–1 are the C_xz block (c11, c13, c33), rows 2–4 the translational rows (their first two
columns the propulsion couplings D_{·x}, D_{·z}, the rest the translational mobility at held
rotation), row 5 Ω_y (c12, c23 and the gravitational couplings D_{·y}).  Its last diagonal
entry L₅₅ enters c22 only: T = m × B ⊥ m = m y_B has T_y ≡ 0, so c22 multiplies nothing and
is **not excited**; L₅₅ is held at its initial value, the physically neutral one where the
initial model is built from the log (:mod:`.initial`: c22 = c33, a helix's transverse
isotropy).  Everything else — D11 (propulsion), the antisymmetric D23/D32 pair of the lever
arm between O_G and the centre of mobility, A's transverse entries, c12, c23 — is fitted; what
the logs barely excite gets a large standard error (and a warning), never a silent value.

**Tracked point.** The log's position is the body point O_G + ℓ x_B on the axis (DESIGN.md
§8); ℓ = ℓ₀ + ℓ_s θ_ℓ is fitted (``tracked_offset``), ℓ₀ from meta.json
``tracked_point_offset_m`` (else 0), ℓ_s a length scale of the swimmer (m).

Known quantities (per log, from meta.json): viscosity μ, moment |m|, net weight W; each may be
freed as one factor shared by all logs (``log_viscosity``, ``log_moment``, ``log_weight``).
Only μ⁻¹·M, |m|·C, |m|·D and W·A appear in the dynamics, so those are not identifiable
together with the blocks they multiply; :mod:`.uncertainty` then warns.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import jax.numpy as jnp

__all__ = ["Parametrization", "BaseModel", "make_parametrization", "base_model", "theta_init", "mobility_from_theta",
           "tracked_offset_m", "known_factors", "physical_values", "perturbed_mobility", "mobility_values",
           "lever_arm_m", "lever_arm_x_m", "FREEABLE", "PHYSICAL_NAMES", "HEADLINE_NAMES", "PERM", "LABELS"]

FREEABLE = ("viscosity", "moment", "weight")
PERM = np.array([3, 5, 0, 1, 2, 4])  # body (v_x, v_y, v_z, Ω_x, Ω_y, Ω_z) → (Ω_x, Ω_z, v_x, v_y, v_z, Ω_y)
LABELS = ("wx", "wz", "vx", "vy", "vz", "wy")
_HELD = ((5, 5),)  # L₅₅: enters c22 only (never excited)


class BaseModel(NamedTuple):
    """Initial model (arrays; a dynamic pytree so a new init does not recompile)."""

    scale: jnp.ndarray  # (6,) √diag M₀, body order (m/(N·s))^½ and (1/(N·m·s))^½
    L0: jnp.ndarray  # (6, 6) Cholesky factor of the scaled, permuted M₀
    reference_viscosity_Pa_s: jnp.ndarray  # ()
    ell0_m: jnp.ndarray  # () initial tracked-point offset along x_B from O_G (m)
    ell_scale_m: jnp.ndarray  # () length scale of θ_ℓ (m)


@dataclasses.dataclass(frozen=True)
class Parametrization:
    """Static description of θ: its names (in order), the entries of L fitted, freed knowns."""

    names: tuple
    entries: tuple  # (i, j) of L for the first len(entries) coordinates
    fit_offset: bool = True
    free: tuple = ()

    @property
    def n(self) -> int:
        return len(self.names)

    def index(self, name) -> int:
        return self.names.index(name)


def _entry_name(i, j):
    return f"L_{LABELS[i]}_{LABELS[j]}" if i != j else f"logL_{LABELS[i]}"


def make_parametrization(free=(), fit_offset=True, hold=()):
    """θ names: the 20 fitted entries of L (``logL_wx`` …, ``L_wz_wx`` …), ``tracked_offset``
    (unless ``fit_offset`` is False), then the freed knowns (``log_viscosity`` …).

    ``hold`` — further entries (i, j) of L to hold at the initial model (e.g. the paper's
    structure); L₅₅ (c22) is always held."""
    free = tuple(free)
    for f in free:
        if f not in FREEABLE:
            raise ValueError(f"free: unknown quantity {f!r}; choose from {', '.join(FREEABLE)}")
    held = set(_HELD) | {tuple(h) for h in hold}
    entries = tuple((i, j) for i in range(6) for j in range(i + 1) if (i, j) not in held)
    names = [_entry_name(i, j) for i, j in entries] + (["tracked_offset"] if fit_offset else [])
    names += [f"log_{f}" for f in FREEABLE if f in free]
    return Parametrization(tuple(names), entries, bool(fit_offset), tuple(f for f in FREEABLE if f in free))


def base_model(mobility_ref, reference_viscosity_Pa_s, ell0_m=0.0, ell_scale_m=1e-3) -> BaseModel:
    """BaseModel from a 6×6 SPD mobility at μ_ref (numpy)."""
    M = np.asarray(mobility_ref, dtype=float)
    M = 0.5 * (M + M.T)
    s = np.sqrt(np.diag(M))
    N = (M / s[:, None] / s[None, :])[np.ix_(PERM, PERM)]
    L0 = np.linalg.cholesky(N)
    return BaseModel(jnp.asarray(s), jnp.asarray(L0), jnp.asarray(float(reference_viscosity_Pa_s)),
                     jnp.asarray(float(ell0_m)), jnp.asarray(float(ell_scale_m)))


def theta_init(par: Parametrization, base: BaseModel) -> np.ndarray:
    """θ reproducing the initial model exactly (all zeros)."""
    return np.zeros(par.n)


def _selection(par: Parametrization):
    """Constant (36, n_θ) and (6, n_θ) matrices placing θ's off-diagonal entries and log-diagonal
    scales in L (a product with a constant: the same code for jax.numpy and numpy)."""
    off, dg = np.zeros((36, par.n)), np.zeros((6, par.n))
    for k, (i, j) in enumerate(par.entries):
        if i == j:
            dg[i, k] = 1.0
        else:
            off[6 * i + j, k] = 1.0
    return off, dg


def _factor(par: Parametrization, theta, base: BaseModel, xp=jnp):
    off, dg = _selection(par)
    add = (xp.asarray(off) @ theta).reshape(6, 6)
    logd = xp.asarray(dg) @ theta
    L = xp.tril(xp.asarray(base.L0)) + add
    return L * xp.where(np.eye(6) > 0, xp.exp(logd)[:, None], 1.0)


def mobility_from_theta(par: Parametrization, theta, base: BaseModel, xp=jnp):
    """6×6 mobility [[A, D], [Dᵀ, C]] at μ_ref, body order (jit/grad-safe, SPD for any θ).
    ``xp`` — the array namespace (jax.numpy; numpy for host evaluations)."""
    L = _factor(par, theta, base, xp)
    Np = L @ L.T
    inv = np.argsort(PERM)
    N = Np[inv][:, inv]
    scale = xp.asarray(base.scale)
    return N * scale[:, None] * scale[None, :]


def tracked_offset_m(par: Parametrization, theta, base: BaseModel):
    """ℓ (m): the tracked point O_G + ℓ x_B."""
    if par.fit_offset:
        return base.ell0_m + base.ell_scale_m * theta[par.index("tracked_offset")]
    return base.ell0_m


def _get(par, theta, name, default):
    return theta[par.index(name)] if name in par.names else default


def known_factors(par: Parametrization, theta, xp=jnp):
    """Multiplicative factors (viscosity, moment, weight) applied to the logs' meta values."""
    return tuple(xp.exp(_get(par, theta, f"log_{f}", xp.zeros(()))) for f in FREEABLE)


def _skew(r):
    z = jnp.zeros_like(r[0])
    return jnp.stack([jnp.stack([z, -r[2], r[1]]), jnp.stack([r[2], z, -r[0]]), jnp.stack([-r[1], r[0], z])])


def lever_arm_m(M):
    """r (3,) m: position of O_G relative to the centre of mobility, the point where the
    coupling block is symmetric.  D_G = D_c − [r]× C with D_c symmetric, so the antisymmetric
    part of D_G is that of −[r]× C: three linear equations (jnp; differentiable)."""
    D, C = M[:3, 3:], M[3:, 3:]

    def asym(X):
        return jnp.stack([X[1, 2] - X[2, 1], X[2, 0] - X[0, 2], X[0, 1] - X[1, 0]])

    E = jnp.eye(3)
    Aop = jnp.stack([asym(-_skew(E[j]) @ C) for j in range(3)], axis=1)
    return jnp.linalg.solve(Aop, asym(D))


def lever_arm_x_m(M):
    """r_x (m), O_G ahead (+) of the centre of mobility along the axis, from D23 alone:
    D_G = D_c − [r]× C gives D23 = (D_c)23 + r_x c33, and (D_c)23 = 0 for a transversely
    isotropic swimmer (a helix), so r_x = D23 / c33 — minus the steering point ℓ = −D_yz/C_zz
    of the loop (control/closed_loop.py).  D23 and c33 are driven by the field's steering
    torque (T_z → sideways velocity, rate); the antisymmetric pair's D32 would need a torque
    along the moment, which m × B never makes (it is seen through the weight alone), so the
    former (D23 − D32)/(2 c33) carried D32's scatter (abf demo: 2.5 ± 5.2 µm against the
    truth's 6.3; D23/c33: 5.7)."""
    return M[1, 5] / M[5, 5]


PHYSICAL_NAMES = ("C11", "C13", "C33", "C12", "C23", "C22", "D11", "D22", "D33", "D23", "D32", "D12", "D13", "D21",
                  "D31", "A11", "A22_A33", "A22", "A33", "A12", "A13", "A23", "lever_arm_m", "tracked_point_offset_m",
                  "viscosity_Pa_s", "magnetic_moment_A_m2", "net_weight_N")
# the values a user reads first; relative-error warnings are limited to them
HEADLINE_NAMES = ("C11", "C13", "C33", "D11", "A11", "A22_A33", "lever_arm_m", "tracked_point_offset_m")
_IDX = {"C11": (3, 3), "C13": (3, 5), "C33": (5, 5), "C12": (3, 4), "C23": (4, 5), "C22": (4, 4), "D11": (0, 3),
        "D22": (1, 4), "D33": (2, 5), "D23": (1, 5), "D32": (2, 4), "D12": (0, 4), "D13": (0, 5), "D21": (1, 3),
        "D31": (2, 3), "A11": (0, 0), "A22": (1, 1), "A33": (2, 2), "A12": (0, 1), "A13": (0, 2), "A23": (1, 2)}


def physical_values(par: Parametrization, theta, base: BaseModel, knowns, xp=jnp):
    """Reported physical values as a dict of jnp scalars (for the delta method).

    Mobility entries (SI, at μ_ref, body frame about O_G), ``lever_arm_m`` (:func:`lever_arm_x_m`,
    O_G ahead of the centre of mobility: > 0), the tracked-point offset
    ℓ, and the freed knowns (``knowns`` = (viscosity, moment, weight) meta values of the first
    log, which the free factors multiply).  ``xp`` the array namespace (numpy with a numpy
    ``base`` for host evaluations)."""
    M = mobility_from_theta(par, theta, base, xp)
    out = {}
    for n in PHYSICAL_NAMES[:22]:
        if n == "A22_A33":
            out[n] = 0.5 * (M[1, 1] + M[2, 2])
        else:
            out[n] = M[_IDX[n]]
    out["lever_arm_m"] = lever_arm_x_m(M)
    out["tracked_point_offset_m"] = tracked_offset_m(par, theta, base)
    fac = known_factors(par, theta, xp)
    for f, key, k0, fa in zip(FREEABLE, PHYSICAL_NAMES[-3:], knowns, fac):
        if f in par.free:
            out[key] = k0 * fa
    return out


def perturbed_mobility(mobility_ref, reference_viscosity_Pa_s, *, C_scale=1.0, c13_scale=1.0, D_scale=1.0,
                       A11_scale=1.0, Aperp_scale=1.0) -> np.ndarray:
    """A "true" 6×6 mobility near ``mobility_ref`` (for recovery studies of the preset family).

    C → C_scale·C with its (x, z) Cholesky coupling (∝ c13) a further ×``c13_scale``
    (C_(xzy) = s₀ L Lᵀ, L₁₀ → c13_scale L₁₀), D → D_scale·D, A → S A S with
    S = diag(√A11_scale, √Aperp_scale, √Aperp_scale); the result is checked SPD."""
    M = np.array(mobility_ref, dtype=float)
    perm = np.array([0, 2, 1])
    C = 0.5 * (M[3:, 3:] + M[3:, 3:].T)[np.ix_(perm, perm)]
    L = np.linalg.cholesky(C)
    L[1, 0] *= c13_scale
    Cn = (L @ L.T)[np.ix_(np.argsort(perm), np.argsort(perm))] * C_scale
    S = np.sqrt(np.array([A11_scale, Aperp_scale, Aperp_scale]))
    out = M.copy()
    out[3:, 3:] = Cn
    out[:3, 3:] = D_scale * M[:3, 3:]
    out[3:, :3] = out[:3, 3:].T
    out[:3, :3] = M[:3, :3] * S[:, None] * S[None, :]
    np.linalg.cholesky(out / np.sqrt(np.outer(np.diag(out), np.diag(out))))  # SPD or LinAlgError
    return out


def mobility_values(M) -> dict:
    """The headline mobility values read off a 6×6 mobility M (body frame, about O_G)."""
    M = np.asarray(M)
    out = {n: float(M[_IDX[n]]) for n in _IDX}
    out["A22_A33"] = 0.5 * (M[1, 1] + M[2, 2])
    out["lever_arm_m"] = float(lever_arm_x_m(M))
    return out
