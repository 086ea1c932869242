"""The path the steering point must follow so that a chosen body point lies on the reference.

The controller steers the centre of mobility P_c (where steering turns the swimmer without
sweeping it sideways, so the kinematic model of eq. 9 holds: ṗ_c = v x_d).  The user wants
another body point on the axis — by default the tracked point the cameras report — on the
reference r(s).  With the chosen point p = p_c + Δ x_B (Δ in metres along x_B), p on r at
arc length s for all time gives (docs/derivations.md, "The chosen point on the path"):

    ṡ x_F = v x_d + Δ ẋ_B,   and with ẋ_B ⊥ x_B:   v = ṡ (x_F·x_B) / (x_d·x_B)

    dx_B/ds = [x_F(s) − x_d(x_B) (x_F·x_B)/(x_d·x_B)] / Δ                          (SP1)
    r_c(s)  = r(s) − Δ x_B(s)                                                     (SP2)

where x_d(x_B) = heading.disturbance_direction(x_B, δθd, δθi) (the velocity points δθi
below and δθd to the right of the axis).  (SP1) is the kinematics of a trailer: for Δ > 0
(the chosen point ahead of the steering point) it is stable forwards in s — x_B relaxes
onto the steady attitude over a length ~Δ — so it is integrated from s = 0 with the
straight-line steady state x_B = axis_from_disturbance(x_F(0), δθd, δθi); for Δ < 0 it is
integrated backwards from s = L.  Every solution of (SP1)–(SP2) puts the chosen point
exactly on r while the steering point follows r_c with its velocity along r_c's tangent;
the law drives the steering point onto r_c and its axis to the δ-tilted tangent of r_c,
so in steady state the chosen point is on the reference.

On a straight line the steady attitude is constant and r_c is the line shifted by −Δ x_B;
on a curve of curvature c the steady axis is turned by ≈ atan(Δ c) from the tilted
tangent (a 20 mm helix and Δ = 8.5 mm: 0.38 rad), which is why the simple shift of the
tilted tangent (the first-order guess) is not enough.

Units: m, rad.  Built once per run in numpy/jit at setup (not traced inside the loop);
:func:`steering_path` returns a :class:`helixjax.paths.Path` and the table of the steady
attitude along the reference for the report's angle errors.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from . import paths
from .error_kinematics import errors_from_pose
from .heading import axis_from_disturbance, disturbance_direction

__all__ = ["SteeringPath", "steering_path", "steady_axis_rk4", "steady_angle_errors", "LEVER_TOL_M"]

MIN_WAYPOINTS = 161
LEVER_TOL_M = 1e-9  # |Δ| below this: the chosen point is the steering point (no displacement)


class SteeringPath(NamedTuple):
    """Result of :func:`steering_path` (numpy tables are on the reference's arc length)."""

    path: object  # helixjax.paths.Path followed by the steering point
    lever_m: float  # Δ: chosen point = steering point + Δ x_B
    s_ref_m: np.ndarray  # (K,) arc length along the reference
    axis_steady: np.ndarray  # (K, 3) steady axis x_B with the chosen point at r(s)
    steer_point_m: np.ndarray  # (K, 3) r_c(s) = r(s) − Δ x_B(s)
    theta_steady_rad: np.ndarray  # (K, 2) (θde, θie) of eq. 6 of the steady axis against r's frame


@jax.jit
def _steady_angles_jit(frames, s_ref, axes, dd, di):
    q = jax.vmap(lambda fr, s, x: jnp.stack(errors_from_pose(fr, s, fr.point, x, dd, di)))(frames, s_ref, axes)
    return q[:, jnp.array([2, 4])]


def _steady_angles(frames, s_ref, axes, dd, di):
    return np.asarray(_steady_angles_jit(frames, jnp.asarray(s_ref), jnp.asarray(axes), dd, di))


# the δ-tilted tangent A(x_F; δθd, δθi) of each row of x_F (K, 3), one compiled program
_tilted_axes = jax.jit(jax.vmap(axis_from_disturbance, in_axes=(0, None, None)))


def _rhs(x_B, x_F, lever_m, dd, di):
    x_d = disturbance_direction(x_B, dd, di)
    return (x_F - x_d * (jnp.dot(x_F, x_B) / jnp.dot(x_d, x_B))) / lever_m


@jax.jit
def steady_axis_rk4(x_F_nodes, x_B0, h_m, lever_m, dd, di):
    """Integrate (SP1) with classical RK4 over a uniform grid of step ``h_m`` (signed).

    ``x_F_nodes`` (2K−1, 3): the reference tangent at the grid points and midpoints, in
    the direction of integration.  Returns x_B at the K grid points (K, 3), renormalised
    after each step (the flow keeps |x_B| = 1; the projection removes round-off drift).
    """
    xf = x_F_nodes[:-1].reshape(-1, 2, 3)
    xf_next = x_F_nodes[2::2]

    def step(x, nodes):
        (a, m), b = (nodes[0][0], nodes[0][1]), nodes[1]
        k1 = _rhs(x, a, lever_m, dd, di)
        k2 = _rhs(x + 0.5 * h_m * k1, m, lever_m, dd, di)
        k3 = _rhs(x + 0.5 * h_m * k2, m, lever_m, dd, di)
        k4 = _rhs(x + h_m * k3, b, lever_m, dd, di)
        x = x + h_m / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x = x / jnp.linalg.norm(x)
        return x, x

    _, xs = jax.lax.scan(step, x_B0, (xf, xf_next))
    return jnp.concatenate([x_B0[None], xs], axis=0)


def steering_path(path, lever_m, delta_theta_d_rad, delta_theta_i_rad, *, step_m=1e-4,
                  waypoint_spacing_m=1e-3) -> SteeringPath:
    """The steering point's path r_c for a chosen point Δ = ``lever_m`` ahead of it on x_B.

    ``delta_theta_d_rad``, ``delta_theta_i_rad``: the compensation angles the law uses (the
    steady axis is the δ-tilted tangent of r_c).  |Δ| < ``LEVER_TOL_M`` returns the
    reference itself.  A straight line gives the shifted line (exact); other paths a quintic
    spline through r_c sampled every ``waypoint_spacing_m`` (x_B integrated at ``step_m``).
    """
    lever = float(lever_m)
    dd, di = float(delta_theta_d_rad), float(delta_theta_i_rad)
    if not (np.isfinite(lever) and np.isfinite(dd) and np.isfinite(di)):
        raise ValueError(f"steering_path: lever_m, delta angles must be finite; got {lever}, {dd}, {di}")
    L = float(paths.length_m(path))
    n = max(int(np.ceil(L / step_m)), 8)
    s_nodes = np.linspace(0.0, L, 2 * n + 1)
    frames = paths.frames_along(path, jnp.asarray(s_nodes))
    r_nodes, x_F_nodes = np.asarray(frames.point), np.asarray(frames.x_F)
    s_ref, r = s_nodes[::2], r_nodes[::2]
    grid = jax.tree_util.tree_map(lambda a: a[::2], frames)
    if abs(lever) < LEVER_TOL_M:
        axes = np.asarray(_tilted_axes(jnp.asarray(x_F_nodes[::2]), dd, di))
        return SteeringPath(path, 0.0, s_ref, axes, r, _steady_angles(grid, s_ref, axes, dd, di))
    forward = lever > 0
    xf = x_F_nodes if forward else x_F_nodes[::-1]
    x0 = _tilted_axes(jnp.asarray(xf[:1]), dd, di)[0]
    h = (L / n) * (1.0 if forward else -1.0)
    axes = np.asarray(steady_axis_rk4(jnp.asarray(xf), x0, h, lever, dd, di))
    if not forward:
        axes = axes[::-1]
    steer = r - lever * axes
    if path.kind == "line":
        d = np.asarray(path.params["direction"])
        new = paths.line(steer[0], d, L)
    else:
        # a fixed waypoint count for paths up to 160 spacings long, so that runs on different
        # curved paths share one compiled loop (the spline tables have the same shapes)
        k = max(MIN_WAYPOINTS, int(np.ceil(L / waypoint_spacing_m)) + 1)
        idx = np.unique(np.round(np.linspace(0, len(s_ref) - 1, k)).astype(int))
        new = paths.spline(steer[idx])
    return SteeringPath(new, lever, s_ref, axes, steer, _steady_angles(grid, s_ref, axes, dd, di))


def steady_angle_errors(q, sp: SteeringPath):
    """Angle errors against the steady attitude: ``q`` (T, 5[, N]) errors of eq. 6 of the
    chosen point on the reference (numpy); returns a copy with θde, θie minus the steady
    attitude's own (θde, θie) at the same s (zero on a line; on curves the steady axis is
    turned from the tangent by ≈ atan(Δ c), which is geometry, not an error)."""
    q = np.array(q, dtype=float, copy=True)
    s = np.clip(q[:, 0], sp.s_ref_m[0], sp.s_ref_m[-1])
    q[:, 2] -= np.interp(s, sp.s_ref_m, sp.theta_steady_rad[:, 0])
    q[:, 4] -= np.interp(s, sp.s_ref_m, sp.theta_steady_rad[:, 1])
    return q
