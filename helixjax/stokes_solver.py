"""6×6 resistance and mobility of a rigid helix + head from the Stokes equations.

Rigid motion (v, Ω) about the reference point P: every node moves at
u_m = v + Ω × (x_m − P), i.e. u = K [v; Ω] with K_m = [I, −[x_m − P]×].  The node forces
F (N, exerted on the fluid) solve the collocation system

    G F = K [v; Ω],   G = (1/8πμ) [G(x_m, x_n)]     (kernels of :mod:`helixjax.stokeslets`)

and the force and torque the body exerts on the fluid (= the applied load that drives the
motion) are Kᵀ F, so the resistance about P is

    R = Kᵀ G⁻¹ K     ([F; T] = R [v; Ω], N·s/m, N·s, N·m·s),

symmetric because G is (reciprocity), and the mobility is M = R⁻¹ ([v; Ω] = M [F; T],
eq. 3 of the paper, about P, body frame, SI).

Method ``"rs"``: regularized Stokeslets on the surface of the filament tube (or, the cheap
model, a line of blobs on its centreline) and on the head surface (Cortez 2005).  Lighthill's slender-body theory (cut-off δ = b√e/2) was tried as ``"sbt"``
and rejected: its discretised operator has spurious near-zero modes (R entries jumped by
factors of 2–6 between resolutions), see docs/hydrodynamics.md.  A plane wall (Blake's images) is given by its unit
normal n (body frame, pointing from the wall into the fluid) and the distance H of P from
it: the height of a node above the wall is H + n·(x − P).

jit: ``resistance`` is pure JAX with static ``res``/``method``; vmap over geometries
(same ``res``), grad with respect to every geometry leaf and to the wall pose.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .stokes_geometry import Resolution, StokesGeometry, body_nodes, default_resolution, helix_nodes
from .stokeslets import pair_matrix

__all__ = ["Wall", "resistance", "mobility", "resistance_jit", "mobility_jit", "wall_frame", "check_wall", "METHODS",
           "convergence", "spd_mobility", "scaled_change"]

METHODS = ("rs", "rft")


class Wall(NamedTuple):
    """Plane wall seen from the body: unit normal (3,) into the fluid (body frame), distance of P (m)."""

    normal_body: jnp.ndarray
    distance_m: jnp.ndarray


def _skew(r):
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


def wall_frame(normal):
    """Q = [e₁ e₂ n] (columns) for a unit normal n: an orthonormal completion (smooth away from n ∥ x̂)."""
    n = normal / jnp.linalg.norm(normal)
    helper = jnp.where(jnp.abs(n[0]) < 0.9, jnp.asarray([1.0, 0.0, 0.0], n.dtype), jnp.asarray([0.0, 1.0, 0.0], n.dtype))
    e1 = helper - jnp.dot(helper, n) * n
    e1 = e1 / jnp.linalg.norm(e1)
    e2 = jnp.cross(n, e1)
    return jnp.stack([e1, e2, n], -1)


def resistance(geom: StokesGeometry, res: Resolution, method: str = "rs", wall: Wall | None = None):
    """6×6 resistance [[R_FU, R_FΩ], [R_TU, R_TΩ]] about the reference point (body frame, SI)."""
    if method != "rs":
        raise ValueError(f"method must be 'rs' here (rft lives in helixjax.rft); got {method!r}")
    X, eps, _ = body_nodes(geom, res)
    wf = None
    if wall is not None:
        wf = (wall_frame(wall.normal_body), wall.distance_m)
    G = pair_matrix(X, eps, wf)
    G = G / (8.0 * jnp.pi * geom.viscosity_Pa_s)
    n = X.shape[0]
    K = jnp.concatenate([jnp.tile(jnp.eye(3, dtype=X.dtype), (n, 1)), -_skew(X).reshape(3 * n, 3)], 1)
    R = K.T @ jnp.linalg.solve(G, K)
    return 0.5 * (R + R.T)


def mobility(geom: StokesGeometry, res: Resolution, method: str = "rs", wall: Wall | None = None):
    """Mobility M = R⁻¹ (6×6, [[A, D], [Dᵀ, C]], body frame, about the reference point), with diagonal
    scaling (A and C differ by many decades), symmetrised.  jit/vmap/grad-safe."""
    R = resistance(geom, res, method, wall)
    s = 1.0 / jnp.sqrt(jnp.diag(R))
    Ms = jnp.linalg.inv(R * s[:, None] * s[None, :])
    M = Ms * s[:, None] * s[None, :]
    return 0.5 * (M + M.T)


def check_wall(geom: StokesGeometry, wall: Wall, res: Resolution | None = None) -> None:
    """ValueError when the wall cuts the body (any filament surface or head surface point at or below it),
    or when a node of the discretisation ``res`` (default: :func:`default_resolution`) comes closer to
    the wall than its blob size (singular images beside regularized blobs lose positive definiteness)."""
    n = np.asarray(wall.normal_body, dtype=float)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
        raise ValueError(f"wall_normal must be a non-zero finite 3-vector; got {n.tolist()}")
    n = n / np.linalg.norm(n)
    H = float(wall.distance_m)
    if not math.isfinite(H):
        raise ValueError(f"wall_distance_m must be finite; got {H}")
    low = []
    ref = np.array([float(geom.reference_x_m), 0.0, 0.0])
    if float(geom.turns) > 0:
        Xf, _, _ = helix_nodes(geom, 4096)
        low.append(float(((np.asarray(Xf) - ref) @ n).min()) - float(geom.filament_radius_m))
    if float(geom.head_radius_m) > 0:
        c = np.array([float(geom.head_centre_x_m), 0.0, 0.0]) - ref
        low.append(float(c @ n) - float(geom.head_radius_m))
    lowest = H + min(low)
    if lowest <= 0:
        raise ValueError(f"wall_distance_m={H:g} puts the wall through the body (lowest body point {lowest:g} m from the wall plane; "
                         f"it must be > 0)")
    res = default_resolution(geom) if res is None else res
    X, eps, _ = body_nodes(geom, res)
    clear = H + np.asarray(X) @ n - np.asarray(eps)
    if clear.min() <= 0:
        raise ValueError(f"wall_distance_m={H:g} is too close: a node comes {float((H + np.asarray(X) @ n)[clear.argmin()]):g} m from "
                         f"the wall, less than its blob size {float(np.asarray(eps)[clear.argmin()]):g} m (singular images beside "
                         f"regularized blobs lose positive definiteness)")


def spd_mobility(M) -> float:
    """Smallest eigenvalue of the diagonally scaled mobility (> 0 for SPD)."""
    M = np.asarray(M, dtype=float)
    d = 1.0 / np.sqrt(np.abs(np.diag(M)))
    return float(np.linalg.eigvalsh(M * d[:, None] * d[None, :]).min())


def scaled_change(R1, R2):
    """(max_ij |ΔR_ij| / √(R_ii R_jj),  ‖S ΔR S‖₂ / ‖S R₂ S‖₂) with S = diag(R₂)^{-1/2}, ΔR = R₁ − R₂: the
    entry-wise and the spectral-norm relative change of a 6×6 whose entries span many decades
    (the diagonal scaling makes both independent of units and of the reference point's scale)."""
    R1, R2 = np.asarray(R1, dtype=float), np.asarray(R2, dtype=float)
    s = 1.0 / np.sqrt(np.abs(np.diag(R2)))
    D = (R1 - R2) * s[:, None] * s[None, :]
    return float(np.abs(D).max()), float(np.linalg.norm(D, 2) / np.linalg.norm(R2 * s[:, None] * s[None, :], 2))


def convergence(geom: StokesGeometry, method: str = "rs", wall: Wall | None = None, factor: float = 2.0):
    """R at the default resolution and at ``factor`` × it (every spacing divided by ``factor``); the change
    max_ij |ΔR_ij| / √(R_ii R_jj) and the relative spectral norm of the scaled change (:func:`scaled_change`)."""
    r1, r2 = default_resolution(geom, 1.0, method), default_resolution(geom, factor, method)
    R1 = np.asarray(resistance(geom, r1, method, wall))
    R2 = np.asarray(resistance(geom, r2, method, wall))
    mx, nrm = scaled_change(R1, R2)
    return {"resolution": r1._asdict(), "refined_resolution": r2._asdict(), "max_scaled_change": mx,
            "norm_scaled_change": nrm,
            "diagonal_relative_change": (np.abs(np.diag(R1) - np.diag(R2)) / np.abs(np.diag(R2))).tolist(),
            "resistance": R1, "resistance_refined": R2}


resistance_jit = jax.jit(resistance, static_argnames=("res", "method"))
mobility_jit = jax.jit(mobility, static_argnames=("res", "method"))
