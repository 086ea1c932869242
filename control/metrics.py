"""Path-following measures of the paper's Table 2 over the steady part, and convergence.

Errors ``q`` (T, 5, N): (s, d_y, θde, d_z, θie) of eq. 6 per frame and swimmer.  Steady part:
arc length ≥ ``STEADY_FROM`` · L and ≥ ``STEADY_END_MARGIN_M`` (× σ_L) before the path's
end.  A swimmer has converged when its distance |d| stays below ``CONVERGED_TOL_M`` (× σ_L)
over the second half of its frames in the steady part.  Units: m, rad.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from helixjax.rotations import body_axes
from helixjax.steering_path import steady_angle_errors

from .closed_loop import point_errors

__all__ = ["STEADY_FROM", "CONVERGED_TOL_M", "STEADY_END_MARGIN_M", "convergence_counts", "summarize_errors",
           "chosen_point_errors", "axes_of_quats"]

STEADY_FROM = 0.5  # steady part: arc length ≥ half the path (convergence from 5 mm takes ~4 length scales)
CONVERGED_TOL_M = 0.5e-3


STEADY_END_MARGIN_M = 2e-3  # the steady part ends this far before the path's end (× σ_L)


def convergence_counts(q, L_m, tol_m=CONVERGED_TOL_M, end_margin_m=STEADY_END_MARGIN_M):
    """``(swimmers_in_steady_part, converged)`` for errors ``q`` (T, 5, N): a swimmer is in the
    steady part once its arc length reaches STEADY_FROM · L; it has converged when its distance
    |d| stays below ``tol_m`` over the second half of its frames in the steady part (the end
    of the run, before it leaves the path's end)."""
    s = q[:, 0]
    dist = np.hypot(q[:, 1], q[:, 3])
    steady = (s >= STEADY_FROM * L_m) & (s <= L_m - end_margin_m)
    reached = np.asarray(s.max(axis=0) >= STEADY_FROM * L_m)
    ok = np.zeros(q.shape[-1], dtype=bool)
    for i in np.nonzero(reached & steady.any(axis=0))[0]:
        idx = np.nonzero(steady[:, i])[0]
        late = idx[len(idx) // 2:]
        ok[i] = bool(np.all(dist[late, i] < tol_m)) and bool(np.all(np.isfinite(q[late, :, i])))
    return int(reached.sum()), int(ok.sum())


def summarize_errors(q, L_m, prefix="", end_margin_m=STEADY_END_MARGIN_M):
    """Table 2 measures over the steady part; ``q`` an (T, 5, N) array (s, d_y, θde, d_z, θie)."""
    s = q[:, 0]
    steady = (s >= STEADY_FROM * L_m) & (s <= L_m - end_margin_m)
    out = {}
    for name, k in (("d_y_m", 1), ("d_z_m", 3), ("theta_de_rad", 2), ("theta_ie_rad", 4)):
        vals = q[:, k][steady]
        out[f"{prefix}rms_{name}"] = float(np.sqrt(np.mean(vals**2))) if vals.size else float("nan")
        out[f"{prefix}sd_{name}"] = float(np.std(vals)) if vals.size else float("nan")
    out[f"{prefix}steady_frames"] = int(steady.sum())
    return out


@jax.jit
def axes_of_quats(quat):
    """x_B (T, 3, N) of the quaternions (T, 4, N)."""
    return jnp.moveaxis(body_axes(jnp.moveaxis(quat, 1, 0))[0], 0, 1)


@jax.jit
def _point_errors_batch(path, p, x, dd, di):
    return jax.vmap(lambda p_, x_: jnp.stack(point_errors(path, p_, x_, dd, di), axis=1), in_axes=(-1, -1),
                    out_axes=-1)(p, x)


def chosen_point_errors(path, on, P, X, dd, di):
    """(T, 5, N) errors of the chosen point O_G + o x_B (``on``: :class:`.on_path.OnPath`) on
    the reference ``path`` for positions ``P`` and axes ``X`` (T, 3, N) (numpy), the angles
    against the steady attitude (:func:`helixjax.steering_path.steady_angle_errors`)."""
    q = _point_errors_batch(path, jnp.asarray(P + on.offset_m * X), jnp.asarray(X), dd, di)
    return steady_angle_errors(np.asarray(q), on.steering)
