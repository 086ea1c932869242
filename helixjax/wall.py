"""Wall-aware mobility of pose: a table from the Stokes solver, interpolated smoothly.

The 6×6 body-frame mobility of a swimmer beside a plane wall depends on the gap g between
the wall and the body and on the wall normal seen from the body, n_B = Rᵀ n_W =
(cos β, sin β cos ψ, sin β sin ψ) (β: angle between x_B and the normal; ψ: roll of the
normal about x_B).  The table holds the roll-averaged wall correction in the frame rolled
with the normal,

    ΔM'(g, cos β) = ⟨ Q̂_ψᵀ [M(g, β, ψ) − M_free] Q̂_ψ ⟩_ψ,    Q̂_ψ = diag(Q_ψ, Q_ψ),

Q_ψ the rotation by ψ about x_B (ψ averaged over ``n_roll`` equally spaced rolls; the
rotating helix averages its roll dependence out within a turn), and the plant uses

    M_B(pose) = M_free + Σ_walls Q̂_ψ ΔM'(g, cos β) Q̂_ψᵀ      (superposed corrections).

Grid: u = 1/(1 + g/ℓ) uniform on [0, u_max] (u = 0 is the free swimmer, ΔM' = 0 exactly, so
the far field needs no cut-off) and cos β uniform on [−1, 1]; Catmull–Rom cubic
interpolation in both (C¹, jit/vmap/grad-safe).  g is the gap of the body's envelope
(:func:`envelope_gaps`): the head sphere and the tube of radius ρ + b around the tail
axis.  ℓ = ρ + b (or the head radius for a lone sphere).  Units: SI, mobility at the
geometry's viscosity (scale by μ_ref/μ as the plant does).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["WallBody", "WallTable", "body_from_geometry", "envelope_gaps", "build_wall_table", "wall_mobility",
           "roll_frame", "catmull_rom_weights"]


class WallBody(NamedTuple):
    """Envelope of the body (positions along x_B from O_G, m): tail tube and head sphere."""

    tail_back_x_m: jnp.ndarray
    tail_front_x_m: jnp.ndarray
    tail_radius_m: jnp.ndarray  # ρ, radius of the centreline's cylinder (0: no tail)
    filament_radius_m: jnp.ndarray  # b: the envelope is that cylinder grown by a ball of radius b
    head_centre_x_m: jnp.ndarray
    head_radius_m: jnp.ndarray  # 0: no head


class WallTable(NamedTuple):
    """Tabulated wall correction (module docstring)."""

    dM: jnp.ndarray  # (n_u, n_c, 6, 6) ΔM' at the table's viscosity
    M_free: jnp.ndarray  # (6, 6) the solver's free-space mobility at the table's viscosity (about O_G)
    u_max: jnp.ndarray  # largest u on the grid (smallest gap)
    length_m: jnp.ndarray  # ℓ in u = 1/(1 + g/ℓ)
    viscosity_Pa_s: jnp.ndarray
    body: WallBody


def body_from_geometry(geom) -> WallBody:
    """:class:`WallBody` of a :class:`helixjax.stokes_geometry.StokesGeometry` (relative to its reference point)."""
    half = 0.5 * geom.turns * geom.pitch_m
    tail_r = jnp.where(geom.turns > 0, geom.helix_radius_m, 0.0)
    return WallBody(-half - geom.reference_x_m, half - geom.reference_x_m, tail_r, geom.filament_radius_m,
                    geom.head_centre_x_m - geom.reference_x_m, geom.head_radius_m)


def envelope_gaps(body: WallBody, n_B, height_m):
    """Gaps (m) of the contact points of the envelope: (back end of tail, front end of tail, head),
    and the contact points in body coordinates relative to O_G, shape (3, 3).

    ``n_B`` the unit wall normal in the body frame (into the fluid), ``height_m`` the height of O_G
    above the wall.  The tail's envelope is the cylinder of radius ρ around the axis over the helix's
    axial extent, grown by a ball of radius b (it contains the filament tube and its end caps); its
    lowest point is at an end x_e: x_e x̂ − ρ w − b n with w = (n − n_x x̂)/|n − n_x x̂| (gap
    h + x_e n_x − ρ √(1 − n_x²) − b); the head's is x_h x̂ − a n.
    """
    nx = n_B[0]
    perp = n_B - nx * jnp.asarray([1.0, 0.0, 0.0], n_B.dtype)
    s2 = jnp.sum(perp * perp)
    s = jnp.sqrt(s2 + 1e-30)
    w = perp / s
    ex = jnp.asarray([1.0, 0.0, 0.0], n_B.dtype)
    pts = jnp.stack([body.tail_back_x_m * ex - body.tail_radius_m * w - body.filament_radius_m * n_B,
                     body.tail_front_x_m * ex - body.tail_radius_m * w - body.filament_radius_m * n_B,
                     body.head_centre_x_m * ex - body.head_radius_m * n_B])
    gaps = height_m + pts @ n_B
    return gaps, pts


def roll_frame(n_B):
    """Q_ψ (3×3) with n_B = Q_ψ (cos β, sin β, 0); identity where n_B ∥ x_B (ψ undefined, ΔM' axisymmetric there)."""
    ny, nz = n_B[1], n_B[2]
    s2 = ny * ny + nz * nz
    ok = s2 > 1e-24
    inv = 1.0 / jnp.sqrt(jnp.where(ok, s2, 1.0))
    c = jnp.where(ok, ny * inv, 1.0)
    s = jnp.where(ok, nz * inv, 0.0)
    o, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([one, o, o]), jnp.stack([o, c, -s]), jnp.stack([o, s, c])])


def catmull_rom_weights(t, n):
    """Indices (4,) and weights (4,) of Catmull–Rom interpolation at t ∈ [0, n − 1] on a uniform grid (clamped)."""
    t = jnp.clip(t, 0.0, n - 1.0)
    i = jnp.clip(jnp.floor(t), 0, n - 2).astype(jnp.int32)
    f = t - i
    w = jnp.stack([(-f + 2 * f * f - f**3) / 2, (2 - 5 * f * f + 3 * f**3) / 2, (f + 4 * f * f - 3 * f**3) / 2, (-f * f + f**3) / 2])
    idx = jnp.clip(i + jnp.arange(-1, 3), 0, n - 1)
    return idx, w


def _dense_weights(t, n):
    """Catmull–Rom weights on all n grid nodes (zeros off the 4-point stencil), shape (n,)."""
    idx, w = catmull_rom_weights(t, n)
    return jnp.sum(w[:, None] * (idx[:, None] == jnp.arange(n)[None, :]), axis=0)


def _min_gap(gaps, body):
    big = 1e30
    g = jnp.where(body.tail_radius_m > 0, jnp.minimum(gaps[0], gaps[1]), big)
    return jnp.minimum(g, jnp.where(body.head_radius_m > 0, gaps[2], big))


def wall_mobility(table: WallTable, n_B, height_m):
    """ΔM_B (6, 6) of one wall for one swimmer: Q̂_ψ ΔM'(g, cos β) Q̂_ψᵀ at the table's viscosity."""
    gaps, _ = envelope_gaps(table.body, n_B, height_m)
    g = jnp.maximum(_min_gap(gaps, table.body), 0.0)
    nu, nc = table.dM.shape[:2]
    u = 1.0 / (1.0 + g / table.length_m)
    wu = _dense_weights(u / table.u_max * (nu - 1), nu)
    wc = _dense_weights((jnp.clip(n_B[0], -1.0, 1.0) + 1.0) * 0.5 * (nc - 1), nc)
    dMp = jnp.einsum("a,b,abij->ij", wu, wc, table.dM)  # dense contraction: no gathers in the hot loop
    Q = roll_frame(n_B)
    Z = jnp.zeros_like(Q)
    Qh = jnp.concatenate([jnp.concatenate([Q, Z], 1), jnp.concatenate([Z, Q], 1)], 0)
    return Qh @ dMp @ Qh.T


def build_wall_table(geom, res, n_u: int = 8, n_c: int = 9, n_roll: int = 4, min_gap_m=None):
    """Compute a :class:`WallTable` with the regularized-Stokeslet solver (``res`` static node counts).

    n_u gap nodes (u = 1/(1 + g/ℓ) from 0 to u_max, u_max at ``min_gap_m``, default
    max(0.05 ℓ, 1.5 g_blob), g_blob the gap below which a node of ``res`` comes closer to the wall
    than its blob (:func:`helixjax.stokes_geometry.min_wall_gap_m`): closer, the table holds its last value) ×
    n_c values of cos β × n_roll rolls: (n_u − 1) n_c n_roll solves, run with ``lax.map``.
    """
    from .stokes_geometry import min_wall_gap_m
    from .stokes_solver import Wall, mobility

    body = body_from_geometry(geom)
    ell = float(body.tail_radius_m + body.filament_radius_m) if float(body.tail_radius_m) > 0 else float(body.head_radius_m)
    # singular images beside regularized blobs stay positive definite only for nodes at heights ≳ their blob:
    # below 1.5 × that gap the table is held at its last value (u clipped at u_max)
    g_min = max(0.05 * ell, 1.5 * min_wall_gap_m(geom, res)) if min_gap_m is None else float(min_gap_m)
    u_max = 1.0 / (1.0 + g_min / ell)
    u = np.linspace(0.0, u_max, n_u)[1:]
    c = np.linspace(-1.0, 1.0, n_c)
    psi = 2 * np.pi * np.arange(n_roll) / n_roll
    U, C, P = np.meshgrid(u, c, psi, indexing="ij")
    sb = np.sqrt(np.clip(1 - C**2, 0, None))
    nB = np.stack([C, sb * np.cos(P), sb * np.sin(P)], -1).reshape(-1, 3)
    gap = (ell * (1.0 / U - 1.0)).reshape(-1)
    M0 = mobility(geom, res)

    def one(args):
        n, g = args
        gaps, _ = envelope_gaps(body, n, 0.0)
        H = g - _min_gap(gaps, body)  # O_G height that puts the envelope's lowest point at gap g
        dM = mobility(geom, res, "rs", Wall(n, H)) - M0
        Q = roll_frame(n)
        Z = jnp.zeros_like(Q)
        Qh = jnp.concatenate([jnp.concatenate([Q, Z], 1), jnp.concatenate([Z, Q], 1)], 0)
        return Qh.T @ dM @ Qh

    dM = jax.lax.map(one, (jnp.asarray(nB), jnp.asarray(gap)))
    dM = dM.reshape(n_u - 1, n_c, n_roll, 6, 6).mean(axis=2)
    dM = jnp.concatenate([jnp.zeros((1, n_c, 6, 6), dM.dtype), dM], 0)
    return WallTable(dM, M0, jnp.asarray(u_max), jnp.asarray(ell), geom.viscosity_Pa_s, body)


def save_table(path, table: WallTable):
    """Write a table to ``.npz`` (arrays in SI)."""
    np.savez(path, dM=np.asarray(table.dM), M_free=np.asarray(table.M_free), u_max=float(table.u_max), length_m=float(table.length_m),
             viscosity_Pa_s=float(table.viscosity_Pa_s), body=np.asarray([float(x) for x in table.body]))


def load_table(path) -> WallTable:
    """Read a table written by :func:`save_table`."""
    d = np.load(path)
    return WallTable(jnp.asarray(d["dM"]), jnp.asarray(d["M_free"]), jnp.asarray(float(d["u_max"])), jnp.asarray(float(d["length_m"])),
                     jnp.asarray(float(d["viscosity_Pa_s"])), WallBody(*(jnp.asarray(x) for x in d["body"])))


def solver_params(params, table: WallTable):
    """``params`` with ``mobility_ref`` replaced by the table's free mobility (rescaled to params' reference
    viscosity): the wall correction is only consistent with the solver's own free mobility (RFT's
    translational drag of a compact helix is up to ~3.5× the solver's, docs/hydrodynamics.md)."""
    return params._replace(mobility_ref=table.M_free * (table.viscosity_Pa_s / params.reference_viscosity_Pa_s))


__all__ += ["save_table", "load_table", "solver_params"]
