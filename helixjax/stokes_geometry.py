"""Swimmer geometry for the Stokes solver: helix + spherical head, its nodes, its checks.

Body frame of DESIGN.md: x_B along the helix axis; x measured from the helix's axial
midpoint.  Helical centreline (as in :mod:`helixjax.rft`), φ ∈ [−πN, πN]:

    r(φ) = (p φ / 2π,  ρ cos φ,  χ ρ sin φ),     χ = +1 right-handed, −1 left-handed,

ρ = ``helix_radius_m``, p = ``pitch_m``, N = ``turns``, b = ``filament_radius_m``; arc
length Λ_arc = N √(p² + (2πρ)²).  Head: a sphere of radius a = ``head_radius_m`` centred on
the axis at x = ``head_centre_x_m``.  The matrices refer to the axis point
x = ``reference_x_m``.

Nodes (static counts in :class:`Resolution`, positions traced, so a geometry can be
jit-compiled, vmapped and differentiated):

* filament, default (``n_around`` > 0): nodes on the surface of the filament tube (radius b
  around the centreline), ``n_around`` per ring in the centreline's Frenet plane, rings
  staggered by half a node, ``n_filament`` rings at equal arc spacing Δs on the cylinder
  part, closed by two hemispherical caps of ``n_cap`` Fibonacci nodes each (the caps are
  centred b inside the arc ends, so the tube's tip-to-tip length is the arc length
  Λ_arc).  Spacing h = √(Δs 2πb / n_around), blob and shrink as for the head (below).  A
  surface discretisation with a blob proportional to its spacing has a continuum limit
  (the single-layer Stokes equation on the body's surface), so refining it converges
  (docs/hydrodynamics.md, "Convergence").
* filament, line of blobs (``n_around`` = 0): ``n_filament`` nodes at the midpoints of equal
  arc-length cells on the centreline; blob ε_f = √e · b (the line of Cortez blobs whose
  local expansion equals Johnson/Keller–Rubinow slender-body theory for a filament of radius
  b: ∫S^ε ds = 2 ln(2ℓ/ε) + 2 normal, 4 ln(2ℓ/ε) tangential, matching 2 ln(2ℓ/b) + 1 and
  4 ln(2ℓ/b) − 2 for ε = b e^{1/2}); spacing ε_f / 2.  A line of fixed-ε blobs is a
  first-kind equation with a smooth kernel and no continuum limit: halving its spacing
  changes the rotation entries by ~2 % per halving without end; kept as the cheap model for
  long filaments (``default_resolution(..., filament="line")``).
* head: ``n_head`` Fibonacci-lattice nodes on a sphere of radius a (1 − κ h/a), spacing
  h = a √(4π / n_head), blob ε_h = c h with c = 0.55, κ = 0.131.  These two constants of
  the discretisation make the translation and rotation resistance of a lone sphere agree
  with 6πμa and 8πμa³ to < 0.4 % for 300–1200 nodes (tests/test_stokes.py); the wall
  factors of benchmarks/stokes.py then check it independently.  The filament tube uses the
  same two constants (a blob per spacing is a property of the surface quadrature, not of
  the body).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import jax.numpy as jnp

__all__ = [
    "StokesGeometry",
    "Resolution",
    "geometry_from_dict",
    "default_resolution",
    "helix_nodes",
    "head_nodes",
    "body_nodes",
    "check_geometry",
    "HEAD_BLOB_PER_SPACING",
    "HEAD_SHRINK_PER_SPACING",
    "FILAMENT_BLOB_PER_RADIUS",
    "TUBE_NODES_AROUND",
    "min_wall_gap_m",
    "tube_nodes",
    "tube_spacing_m",
]

FILAMENT_BLOB_PER_RADIUS = math.sqrt(math.e)  # ε_f / b
HEAD_BLOB_PER_SPACING = 0.55  # ε_h / h
HEAD_SHRINK_PER_SPACING = 0.131  # (a − a_nodes) / h
TUBE_NODES_AROUND = 6  # filament-tube nodes per ring at the default resolution
TUBE_SHRINK_PER_SPACING = 0.16  # (b − b_nodes) / h: calibrated (module docstring)


class StokesGeometry(NamedTuple):
    """Helix + head geometry (SI; every leaf a float array, so it is a differentiable pytree)."""

    helix_radius_m: jnp.ndarray
    pitch_m: jnp.ndarray
    turns: jnp.ndarray
    filament_radius_m: jnp.ndarray
    chirality: jnp.ndarray  # +1 right-handed, −1 left-handed
    head_radius_m: jnp.ndarray  # 0: no head
    head_centre_x_m: jnp.ndarray
    reference_x_m: jnp.ndarray
    viscosity_Pa_s: jnp.ndarray


class Resolution(NamedTuple):
    """Static node counts (never traced): 0 filament nodes = sphere alone, 0 head nodes = no head.

    ``n_around`` > 0: the filament is a tube surface of ``n_filament`` rings × ``n_around`` nodes
    plus two caps of ``n_cap`` nodes; ``n_around`` = 0: a line of ``n_filament`` blobs."""

    n_filament: int
    n_head: int
    n_around: int = 0
    n_cap: int = 0


def _num(d, key, where):
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}{key} must be a finite number; got {v!r}")
    return float(v)


def _pos(d, key, where=""):
    v = _num(d, key, where)
    if v <= 0:
        raise ValueError(f"{where}{key} must be > 0; got {v!r}")
    return v


_KEYS = {"helix_radius_m", "pitch_m", "turns", "axial_length_m", "filament_radius_m", "handedness",
         "head", "sphere_radius_m", "reference_point_x_m", "viscosity_Pa_s", "format", "version", "notes"}


def geometry_from_dict(d: dict) -> StokesGeometry:
    """GEOMETRY.json (a dict) → :class:`StokesGeometry`; ValueError naming the key on bad input.

    Keys: ``helix_radius_m``, ``pitch_m``, ``turns`` or ``axial_length_m`` (= N p),
    ``filament_radius_m``, ``handedness`` ("right" | "left", default right), optional
    ``head`` = {``sphere_radius_m``, ``centre_x_m``}; or ``sphere_radius_m`` alone (a lone
    sphere centred at x = 0); ``reference_point_x_m`` (default 0: the helix's axial
    midpoint, or the sphere's centre); ``viscosity_Pa_s`` (default 1).
    """
    if not isinstance(d, dict):
        raise ValueError("geometry must be a JSON object")
    unknown = sorted(set(d) - _KEYS)
    if unknown:
        raise ValueError(f"unknown geometry key {unknown[0]!r}; valid keys: {sorted(_KEYS)}")
    mu = _pos(d, "viscosity_Pa_s") if "viscosity_Pa_s" in d else 1.0
    ref = _num(d, "reference_point_x_m", "") if "reference_point_x_m" in d else 0.0
    if "helix_radius_m" not in d:
        if "sphere_radius_m" not in d:
            raise ValueError("geometry needs helix_radius_m (a helix) or sphere_radius_m (a sphere)")
        a = _pos(d, "sphere_radius_m")
        g = (0.0, 1.0, 0.0, 0.0, 1.0, a, 0.0, ref, mu)
        return StokesGeometry(*(jnp.asarray(x, dtype=float) for x in g))
    if "sphere_radius_m" in d:
        raise ValueError("sphere_radius_m is for a lone sphere; a helix's head goes in head.sphere_radius_m")
    rho = _pos(d, "helix_radius_m")
    p = _pos(d, "pitch_m")
    b = _pos(d, "filament_radius_m")
    if "turns" in d and "axial_length_m" in d:
        raise ValueError("give turns or axial_length_m, not both")
    if "turns" in d:
        N = _pos(d, "turns")
    elif "axial_length_m" in d:
        N = _pos(d, "axial_length_m") / p
    else:
        raise ValueError("geometry needs turns or axial_length_m")
    hand = d.get("handedness", "right")
    if hand not in ("right", "left"):
        raise ValueError(f"handedness must be 'right' or 'left'; got {hand!r}")
    a, xh = 0.0, 0.0
    if "head" in d:
        h = d["head"]
        if not isinstance(h, dict):
            raise ValueError("head must be an object {sphere_radius_m, centre_x_m}")
        bad = sorted(set(h) - {"sphere_radius_m", "centre_x_m"})
        if bad:
            raise ValueError(f"unknown head key {bad[0]!r}; valid: ['centre_x_m', 'sphere_radius_m']")
        for k in ("sphere_radius_m", "centre_x_m"):
            if k not in h:
                raise ValueError(f"head.{k} is required")
        a = _pos(h, "sphere_radius_m", "head.")
        xh = _num(h, "centre_x_m", "head.")
    g = (rho, p, N, b, 1.0 if hand == "right" else -1.0, a, xh, ref, mu)
    geom = StokesGeometry(*(jnp.asarray(x, dtype=float) for x in g))
    check_geometry(geom)
    return geom


def check_geometry(geom: StokesGeometry) -> None:
    """Static checks (concrete values): ValueError naming the key.

    The filament must fit: b < ρ (the tube would cross the axis otherwise) and 2b less
    than the distance between neighbouring turns measured normal to the filament,
    p cos ψ (tan ψ = 2πρ/p); the head sphere must not overlap the filament tube
    (distance from its centre to every centreline point ≥ a + b).
    """
    g = {k: float(np.asarray(v)) for k, v in geom._asdict().items()}
    if g["turns"] == 0:
        return
    rho, p, b, N = g["helix_radius_m"], g["pitch_m"], g["filament_radius_m"], g["turns"]
    for k in ("helix_radius_m", "pitch_m", "turns", "filament_radius_m", "viscosity_Pa_s"):
        if not g[k] > 0:
            raise ValueError(f"{k} must be > 0; got {g[k]!r}")
    if b >= rho:
        raise ValueError(f"filament_radius_m={b:g} must be smaller than helix_radius_m={rho:g}")
    gap = p * math.cos(math.atan2(2 * math.pi * rho, p))
    if 2 * b >= gap:
        raise ValueError(f"filament_radius_m={b:g} is too thick: neighbouring turns overlap (2b ≥ p cos ψ = {gap:g} m)")
    arc = N * math.hypot(p, 2 * math.pi * rho)
    if arc <= 2 * b:
        raise ValueError(f"turns={N:g} is too few: the filament's arc length {arc:g} m must exceed its diameter 2b")
    a = g["head_radius_m"]
    if a > 0:
        phi = np.linspace(-math.pi * N, math.pi * N, 2001)
        r = np.stack([p * phi / (2 * math.pi) - g["head_centre_x_m"], rho * np.cos(phi), rho * np.sin(phi)])
        dmin = float(np.sqrt((r * r).sum(0)).min())
        if dmin < a + b:
            raise ValueError(f"head.sphere_radius_m={a:g} at head.centre_x_m={g['head_centre_x_m']:g} overlaps the filament "
                             f"(closest centreline point {dmin:g} m < a + b)")


def _arc_m(geom) -> float:
    return float(geom.turns) * math.hypot(float(geom.pitch_m), 2 * math.pi * float(geom.helix_radius_m))


def default_resolution(geom: StokesGeometry, factor: float = 1.0, method: str = "rs", filament: str = "tube") -> Resolution:
    """Node counts from concrete geometry values; ``factor`` divides every spacing (``factor`` = 2:
    twice the resolution).

    ``filament="tube"`` (default): ``round(6 factor)`` nodes around (at least 3), ring spacing
    (2πb/n_around)(√3/2) (equilateral staggered lattice), caps of the same area per node;
    head: ``round(400 factor²)`` nodes.  ``filament="line"``: a line of blobs at spacing
    ε_f/(2 factor)."""
    if filament not in ("tube", "line"):
        raise ValueError(f"filament must be 'tube' or 'line'; got {filament!r}")
    N, b, a = (float(np.asarray(x)) for x in (geom.turns, geom.filament_radius_m, geom.head_radius_m))
    nh = int(round(400 * factor * factor)) if a > 0 else 0
    if N <= 0:
        return Resolution(0, nh)
    arc = _arc_m(geom)
    if filament == "line":
        ds = FILAMENT_BLOB_PER_RADIUS * b / 2.0
        return Resolution(max(8, int(math.ceil(factor * arc / ds))), nh)
    m = max(3, int(round(TUBE_NODES_AROUND * factor)))
    w = 2 * math.pi * b / m  # spacing around
    ds = w * math.sqrt(3.0) / 2.0
    rings = max(2, int(math.ceil((arc - 2 * b) / ds)))
    n_cap = max(1, int(round(2 * math.pi * b * b / (w * ds))))
    return Resolution(rings, nh, m, n_cap)


def tube_spacing_m(geom: StokesGeometry, res: Resolution):
    """Spacing h = √(Δs 2πb / n_around) of the filament tube's nodes (m; traced)."""
    speed = jnp.sqrt((geom.pitch_m / (2.0 * jnp.pi)) ** 2 + geom.helix_radius_m**2)
    arc = 2.0 * jnp.pi * geom.turns * speed
    ds = (arc - 2.0 * geom.filament_radius_m) / res.n_filament
    return jnp.sqrt(ds * 2.0 * jnp.pi * geom.filament_radius_m / res.n_around)


def min_wall_gap_m(geom: StokesGeometry, res: Resolution) -> float:
    """Smallest envelope gap (m) at which every node stays at least its blob size above a wall
    (singular images beside regularized blobs lose positive definiteness closer): (c − κ) h for a
    surface (tube, head; the head's κ = 0.131 for both, conservative for the tube's 0.16), ε_f − b for
    the line of blobs."""
    g = 0.0
    if res.n_filament > 0:
        if res.n_around > 0:
            g = max(g, (HEAD_BLOB_PER_SPACING - HEAD_SHRINK_PER_SPACING) * float(tube_spacing_m(geom, res)))
        else:
            g = max(g, (FILAMENT_BLOB_PER_RADIUS - 1.0) * float(geom.filament_radius_m))
    if res.n_head > 0:
        h = float(geom.head_radius_m) * math.sqrt(4.0 * math.pi / res.n_head)
        g = max(g, (HEAD_BLOB_PER_SPACING - HEAD_SHRINK_PER_SPACING) * h)
    return g


def helix_nodes(geom: StokesGeometry, n: int):
    """Filament nodes (n, 3) (m), unit tangents (n, 3) and cell arc length Δs (m)."""
    k = jnp.arange(n, dtype=geom.pitch_m.dtype)
    phi = jnp.pi * geom.turns * (-1.0 + (2.0 * k + 1.0) / n)
    c = geom.pitch_m / (2.0 * jnp.pi)
    rho, chi = geom.helix_radius_m, geom.chirality
    X = jnp.stack([c * phi, rho * jnp.cos(phi), chi * rho * jnp.sin(phi)], -1)
    speed = jnp.sqrt(c * c + rho * rho)
    T = jnp.stack([jnp.broadcast_to(c, phi.shape), -rho * jnp.sin(phi), chi * rho * jnp.cos(phi)], -1) / speed
    ds = 2.0 * jnp.pi * geom.turns * speed / n
    return X, T, ds


def _helix_frame(geom: StokesGeometry, s_m):
    """Centreline point, tangent, normal (towards the axis) and χ × binormal at arc lengths ``s_m`` from the back end
    (the chirality χ in the last makes a left-handed helix's nodes the exact mirror image of the right-handed one's)."""
    c = geom.pitch_m / (2.0 * jnp.pi)
    rho, chi = geom.helix_radius_m, geom.chirality
    speed = jnp.sqrt(c * c + rho * rho)
    phi = -jnp.pi * geom.turns + s_m / speed
    X = jnp.stack([c * phi, rho * jnp.cos(phi), chi * rho * jnp.sin(phi)], -1)
    T = jnp.stack([jnp.broadcast_to(c, phi.shape), -rho * jnp.sin(phi), chi * rho * jnp.cos(phi)], -1) / speed
    N = jnp.stack([0.0 * phi, -jnp.cos(phi), -chi * jnp.sin(phi)], -1)
    return X, T, N, chi * jnp.cross(T, N)


def tube_nodes(geom: StokesGeometry, res: Resolution):
    """Filament-tube nodes (n_filament n_around + 2 n_cap, 3) (m) and their blob ε_t = c h (m) (module docstring)."""
    b = geom.filament_radius_m
    speed = jnp.sqrt((geom.pitch_m / (2.0 * jnp.pi)) ** 2 + geom.helix_radius_m**2)
    arc = 2.0 * jnp.pi * geom.turns * speed
    h = tube_spacing_m(geom, res)
    r = b - TUBE_SHRINK_PER_SPACING * h
    k = jnp.arange(res.n_filament, dtype=b.dtype)
    X, _, N, B = _helix_frame(geom, b + (k + 0.5) * (arc - 2.0 * b) / res.n_filament)
    j = np.arange(res.n_around)[None, :] + 0.5 * (np.arange(res.n_filament)[:, None] % 2)
    al = jnp.asarray(2.0 * np.pi * j / res.n_around, dtype=b.dtype)
    P = X[:, None, :] + r * (jnp.cos(al)[..., None] * N[:, None, :] + jnp.sin(al)[..., None] * B[:, None, :])
    parts = [P.reshape(-1, 3)]
    U = jnp.asarray(_fibonacci(2 * res.n_cap)[: res.n_cap], dtype=b.dtype)  # the z > 0 half
    for s_c, sign in ((b, -1.0), (arc - b, 1.0)):
        Xc, Tc, Nc, Bc = _helix_frame(geom, jnp.reshape(s_c, (1,)))
        parts.append(Xc + r * (U[:, 0:1] * Nc + U[:, 1:2] * Bc + sign * U[:, 2:3] * Tc))
    return jnp.concatenate(parts, 0), HEAD_BLOB_PER_SPACING * h


def _fibonacci(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    ph = math.pi * (1.0 + math.sqrt(5.0)) * k
    s = np.sqrt(1.0 - z * z)
    return np.stack([s * np.cos(ph), s * np.sin(ph), z], -1)


def head_nodes(geom: StokesGeometry, n: int):
    """Head nodes (n, 3) (m) and their blob size ε_h (m) (module docstring)."""
    a = geom.head_radius_m
    h = a * math.sqrt(4.0 * math.pi / n)
    U = jnp.asarray(_fibonacci(n), dtype=a.dtype)
    centre = jnp.stack([geom.head_centre_x_m, 0.0 * a, 0.0 * a])
    return centre + (a - HEAD_SHRINK_PER_SPACING * h) * U, HEAD_BLOB_PER_SPACING * h


def body_nodes(geom: StokesGeometry, res: Resolution):
    """All nodes: positions (n, 3) relative to the reference point, blobs (n,), and, for the line of
    blobs, the filament part (X_f, T_f, Δs) (None for the tube; filament nodes come first)."""
    parts, eps = [], []
    fil = None
    ref = jnp.stack([geom.reference_x_m, 0.0 * geom.reference_x_m, 0.0 * geom.reference_x_m])
    if res.n_filament > 0 and res.n_around > 0:
        Xt, et = tube_nodes(geom, res)
        parts.append(Xt - ref)
        eps.append(jnp.broadcast_to(et, (Xt.shape[0],)))
    elif res.n_filament > 0:
        Xf, Tf, ds = helix_nodes(geom, res.n_filament)
        parts.append(Xf - ref)
        eps.append(jnp.broadcast_to(FILAMENT_BLOB_PER_RADIUS * geom.filament_radius_m, (res.n_filament,)))
        fil = (Xf - ref, Tf, ds)
    if res.n_head > 0:
        Xh, eh = head_nodes(geom, res.n_head)
        parts.append(Xh - ref)
        eps.append(jnp.broadcast_to(eh, (res.n_head,)))
    if not parts:
        raise ValueError("resolution has no nodes (n_filament = n_head = 0)")
    return jnp.concatenate(parts, 0), jnp.concatenate(eps, 0), fil
