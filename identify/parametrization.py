"""Parametrisation of the identified swimmer model: θ (unconstrained, dimensionless) → mobility.

Model identified (paper eq. 3, body frame, about O_G, at the reference viscosity μ_ref):
[v_B; Ω_B] = (μ_ref/μ) [[A, D], [Dᵀ, C]] [F_B; T_B].  Every coordinate of θ is an
offset of order one from the initial model (M₀ = [[A₀, D₀], [D₀ᵀ, C₀]]), so Adam and
Levenberg–Marquardt see a well-scaled problem.

Rotational block C — symmetric positive definite by construction (log-Cholesky).  With
the body axes reordered as (x, z, y) and s₀ = c11 of the initial model,

    C_(xzy) = s₀ L Lᵀ,   L = [[e^{a}, 0, 0], [b, e^{c}, 0], [e₁, e₂, e^{d}]]

so c11 = s₀e^{2a}, c13 = s₀ b e^{a}, c33 = s₀(b² + e^{2c}), c22 = s₀(e₁² + e₂² + e^{2d}),
c12 = s₀ e₁ e^{a}, c23 = s₀(e₁ b + e₂ e^{c}).  The paper's structure (c11, c13 = c31, c22,
c33) fits (a, b, c, d) and holds (e₁, e₂) at the initial model's values (zero for a model
with c12 = c23 = 0; the shm preset has |c12|, |c23| < 1 % of √(c_ii c_jj)); ``full_C``
fits e₁, e₂ too (a full symmetric C).

Translational block A — A = S A₀ S with S = diag(√σ₁₁, √σ⊥, √σ⊥), σ = e^{θ}: A11 and the
transverse pair A22, A33 (one factor: the paper's A22 = A33 structure, the small
anisotropy of A₀ kept) are fitted; the off-diagonal entries keep their correlation, so A
stays positive definite.

Coupling block D — D = e^{θ_D} D₀: the propulsion coupling D11 (and with it every entry
of D, whose pattern is the helix geometry's) is fitted through one factor; reported as
D11.

Known quantities (per log, from meta.json): viscosity μ, moment |m|, net weight W; each
may be freed as one factor shared by all logs (``log_viscosity``, ``log_moment``,
``log_weight``: μ → e^{θ}μ, …).  Only μ⁻¹·M, |m|·C, |m|·D and W·A appear in the
dynamics, so these are not identifiable together with the blocks they multiply; the
identifiability check of :mod:`.uncertainty` then warns.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import jax.numpy as jnp

__all__ = ["Parametrization", "BaseModel", "make_parametrization", "mobility_from_theta",
           "physical_values", "perturbed_mobility", "mobility_values", "FREEABLE", "PHYSICAL_NAMES"]

FREEABLE = ("viscosity", "moment", "weight")
_PERM = np.array([0, 2, 1])  # body (x, y, z) → (x, z, y) ordering of the Cholesky factor


class BaseModel(NamedTuple):
    """Initial model (arrays; a dynamic pytree so a new init does not recompile)."""

    A0: jnp.ndarray  # (3, 3) m/(N·s) at μ_ref
    D0: jnp.ndarray  # (3, 3) 1/(N·s)
    s0: jnp.ndarray  # () c11 of the initial model, 1/(N·m·s)
    L0: jnp.ndarray  # (3, 3) normalised Cholesky factor of C₀/s₀ in (x, z, y) order
    reference_viscosity_Pa_s: jnp.ndarray  # ()


@dataclasses.dataclass(frozen=True)
class Parametrization:
    """Static description of θ: its names (in order) and which groups are fitted."""

    names: tuple
    full_C: bool = False
    free: tuple = ()

    @property
    def n(self) -> int:
        return len(self.names)

    def index(self, name) -> int:
        return self.names.index(name)


def make_parametrization(full_C=False, free=()):
    """θ names: C (c_a, c_b, c_c, c_d[, c_e1, c_e2]), D_log, A11_log, Aperp_log, then freed knowns."""
    free = tuple(free)
    for f in free:
        if f not in FREEABLE:
            raise ValueError(f"free: unknown quantity {f!r}; choose from {', '.join(FREEABLE)}")
    names = ["c_a", "c_b", "c_c", "c_d"] + (["c_e1", "c_e2"] if full_C else []) + ["D_log", "A11_log", "Aperp_log"]
    names += [f"log_{f}" for f in FREEABLE if f in free]
    return Parametrization(tuple(names), bool(full_C), tuple(f for f in FREEABLE if f in free))


def base_model(mobility_ref, reference_viscosity_Pa_s) -> BaseModel:
    """BaseModel from a 6×6 mobility at μ_ref (numpy; C must be SPD)."""
    M = np.asarray(mobility_ref, dtype=float)
    C = 0.5 * (M[3:, 3:] + M[3:, 3:].T)
    s0 = float(C[0, 0])
    Cp = C[np.ix_(_PERM, _PERM)] / s0
    L0 = np.linalg.cholesky(Cp)
    return BaseModel(jnp.asarray(M[:3, :3]), jnp.asarray(M[:3, 3:]), jnp.asarray(s0), jnp.asarray(L0),
                     jnp.asarray(float(reference_viscosity_Pa_s)))


def theta_init(par: Parametrization, base: BaseModel) -> np.ndarray:
    """θ reproducing the initial model exactly (zeros except the Cholesky coordinates)."""
    L0 = np.asarray(base.L0)
    th = np.zeros(par.n)
    vals = {"c_a": np.log(L0[0, 0]), "c_b": L0[1, 0], "c_c": np.log(L0[1, 1]), "c_d": np.log(L0[2, 2]),
            "c_e1": L0[2, 0], "c_e2": L0[2, 1]}
    for i, nm in enumerate(par.names):
        th[i] = vals.get(nm, 0.0)
    return th


def _get(par, theta, name, default):
    return theta[par.index(name)] if name in par.names else default


def c_matrix(par: Parametrization, theta, base: BaseModel):
    """C (3, 3) at μ_ref from θ (log-Cholesky, SPD by construction)."""
    L0 = base.L0
    a, b, c, d = (theta[par.index(n)] for n in ("c_a", "c_b", "c_c", "c_d"))
    e1 = _get(par, theta, "c_e1", L0[2, 0])
    e2 = _get(par, theta, "c_e2", L0[2, 1])
    z = jnp.zeros_like(a)
    L = jnp.stack([jnp.stack([jnp.exp(a), z, z]), jnp.stack([b, jnp.exp(c), z]), jnp.stack([e1, e2, jnp.exp(d)])])
    Cp = base.s0 * (L @ L.T)
    inv = np.argsort(_PERM)
    return Cp[jnp.asarray(inv)][:, jnp.asarray(inv)]


def mobility_from_theta(par: Parametrization, theta, base: BaseModel):
    """6×6 mobility [[A, D], [Dᵀ, C]] at μ_ref (jit/grad-safe)."""
    C = c_matrix(par, theta, base)
    D = jnp.exp(theta[par.index("D_log")]) * base.D0
    s11 = jnp.exp(0.5 * theta[par.index("A11_log")])
    sp = jnp.exp(0.5 * theta[par.index("Aperp_log")])
    S = jnp.stack([s11, sp, sp])
    A = base.A0 * S[:, None] * S[None, :]
    return jnp.concatenate([jnp.concatenate([A, D], axis=1), jnp.concatenate([D.T, C], axis=1)], axis=0)


def known_factors(par: Parametrization, theta):
    """Multiplicative factors (viscosity, moment, weight) applied to the logs' meta values."""
    return tuple(jnp.exp(_get(par, theta, f"log_{f}", jnp.zeros(()))) for f in FREEABLE)


PHYSICAL_NAMES = ("C11", "C13", "C22", "C33", "C12", "C23", "D11", "A11", "A22_A33",
                  "viscosity_Pa_s", "magnetic_moment_A_m2", "net_weight_N")


def physical_values(par: Parametrization, theta, base: BaseModel, knowns):
    """Reported physical values as a dict of jnp scalars (for the delta method).

    ``knowns`` = (viscosity, moment, weight) meta values (of the first log) that the free
    factors multiply.
    """
    M = mobility_from_theta(par, theta, base)
    out = {"C11": M[3, 3], "C13": M[3, 5], "C22": M[4, 4], "C33": M[5, 5]}
    if par.full_C:
        out.update(C12=M[3, 4], C23=M[4, 5])
    out.update(D11=M[0, 3], A11=M[0, 0], A22_A33=0.5 * (M[1, 1] + M[2, 2]))
    fac = known_factors(par, theta)
    for f, key, k0, fa in zip(FREEABLE, PHYSICAL_NAMES[-3:], knowns, fac):
        if f in par.free:
            out[key] = k0 * fa
    return out


def perturbed_mobility(mobility_ref, reference_viscosity_Pa_s, *, C_scale=1.0, c13_scale=1.0, D_scale=1.0,
                       A11_scale=1.0, Aperp_scale=1.0) -> np.ndarray:
    """A "true" 6×6 mobility that is not the initial model (for recovery studies).

    Built in θ coordinates around ``mobility_ref``: C → C_scale·C (a, c, d shifted by
    ½ log C_scale) with the Cholesky coupling b (∝ c13) a further ×``c13_scale``, D →
    D_scale·D, A11 → A11_scale·A11, A22 = A33 → Aperp_scale·A22 — every identified
    coordinate moves, the structure (SPD C, D's helix pattern) is kept."""
    par = make_parametrization()
    base = base_model(np.asarray(mobility_ref), reference_viscosity_Pa_s)
    th = theta_init(par, base)
    for n in ("c_a", "c_c", "c_d"):
        th[par.index(n)] += 0.5 * np.log(C_scale)
    th[par.index("c_b")] *= c13_scale
    th[par.index("D_log")] = np.log(D_scale)
    th[par.index("A11_log")] = np.log(A11_scale)
    th[par.index("Aperp_log")] = np.log(Aperp_scale)
    return np.asarray(mobility_from_theta(par, jnp.asarray(th), base))


def mobility_values(M) -> dict:
    """The identified physical values (paper structure) read off a 6×6 mobility M."""
    M = np.asarray(M)
    return {"C11": M[3, 3], "C13": M[3, 5], "C22": M[4, 4], "C33": M[5, 5], "D11": M[0, 3], "A11": M[0, 0],
            "A22_A33": 0.5 * (M[1, 1] + M[2, 2])}
