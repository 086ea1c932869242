"""Which body point is put on the path: ``--on-path tracked|centre-of-mobility|OFFSET_M``.

The law steers the centre of mobility P_c = O_G + ℓ x_B (ℓ =
:func:`~helixjax.control.closed_loop.centre_of_mobility_offset_m` of the model), where the
kinematic model of eq. 9 holds.  The user chooses the body point on the axis that must lie
on the reference — by default the tracked point the cameras and the log report (O_G, the
centre of net weight, for the simulated presets; DESIGN §8).  With the chosen point at
offset o from O_G along x_B, the lever Δ = o − ℓ, and the steering point follows the
displaced reference of :func:`helixjax.steering_path.steering_path` (eqs. SP1–SP2), so
that in steady state the chosen point is on the reference.  Every accuracy figure
(summary.json, the tuner's objective, the figures) is that of the chosen point on the
user's reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from helixjax.steering_path import SteeringPath, steering_path
from helixjax.vision.render import geometry_from_info

__all__ = ["OnPath", "ON_PATH_NAMES", "body_extent_m", "chosen_offset_m", "on_path_setup", "describe_point",
           "scaled_steering_path"]

ON_PATH_NAMES = ("tracked", "centre-of-mobility")


class OnPath(NamedTuple):
    """The chosen point and the steering path of a run."""

    spec: str  # as given: "tracked", "centre-of-mobility" or the offset in metres
    offset_m: float  # o: chosen point = O_G + o x_B
    steering_offset_m: float  # ℓ: steering point = O_G + ℓ x_B (centre of mobility of the model)
    steering: SteeringPath  # steering.path is what the controller follows; lever Δ = o − ℓ


def body_extent_m(info):
    """(rear, nose) of the body along x_B from O_G (m), from a preset's geometry: the helix
    spans ±L/2 about its midpoint, the head sphere ends at head_centre_x + head_radius."""
    g = geometry_from_info(info)
    return float(g.tail_start_x_m), float(g.head_centre_x_m + g.head_radius_m)


def chosen_offset_m(spec, info, steering_offset_m, tracked_offset_m=0.0):
    """o (m) for ``spec``: "tracked" → the tracked point (O_G unless the log/model says
    otherwise), "centre-of-mobility" → ℓ, or a number (metres along x_B from O_G) that must
    lie on the body (:func:`body_extent_m`)."""
    if isinstance(spec, str) and spec.strip().lower() in ("tracked", "centre-of-mobility", "center-of-mobility"):
        return float(tracked_offset_m) if spec.strip().lower() == "tracked" else float(steering_offset_m)
    try:
        o = float(spec)
    except (TypeError, ValueError):
        raise ValueError(f"--on-path must be 'tracked', 'centre-of-mobility' or an offset in metres along x_B "
                         f"from O_G; got {spec!r}") from None
    if not math.isfinite(o):
        raise ValueError(f"--on-path offset must be a finite number of metres; got {spec!r}")
    rear, nose = body_extent_m(info)
    if not rear - 1e-12 <= o <= nose + 1e-12:
        raise ValueError(f"--on-path offset {o:g} m is outside the swimmer's body, which spans "
                         f"[{rear:.4g}, {nose:.4g}] m along x_B from O_G (tail end to nose)")
    return o


def scaled_steering_path(path, lever_m, delta_theta_d_rad, delta_theta_i_rad, length_scale=1.0) -> SteeringPath:
    """:func:`helixjax.steering_path.steering_path` with its tractrix step and waypoint spacing
    (0.1 mm and 1 mm for the paper's swimmer) × σ_L (``length_scale``, helixjax.scale)."""
    return steering_path(path, float(lever_m), float(delta_theta_d_rad), float(delta_theta_i_rad),
                         step_m=1e-4 * length_scale, waypoint_spacing_m=1e-3 * length_scale)


def on_path_setup(path, fp, spec, info, tracked_offset_m=0.0, length_scale=1.0):
    """``(fp, OnPath)``: FollowParams with the lever Δ set, and the steering path for ``path``
    (built with the law's compensation angles, which the loop corrects online)."""
    ell = float(fp.reference_offset_m)
    o = chosen_offset_m(spec, info, ell, tracked_offset_m)
    sp = scaled_steering_path(path, o - ell, fp.law.delta_theta_d_rad, fp.law.delta_theta_i_rad, length_scale)
    return fp._replace(lever_m=jnp.asarray(sp.lever_m)), OnPath(str(spec), o, ell, sp)


def describe_point(on: OnPath):
    """Legend/summary text naming the chosen point."""
    s = on.spec.strip().lower()
    if s == "tracked":
        name = "tracked point (O_G)" if abs(on.offset_m) < 1e-12 else "tracked point"
    elif s.startswith("cent"):
        name = "centre of mobility"
    else:
        name = "body point"
    return f"{name}, {_fmt_length(on.offset_m)} from O_G along x_B"


def _fmt_length(x_m: float) -> str:
    """Signed length in mm or µm, whichever reads naturally (the micro swimmer's are µm)."""
    if x_m == 0.0:
        return "0"
    return f"{x_m * 1e3:+.2f} mm" if abs(x_m) >= 1e-4 else f"{x_m * 1e6:+.2f} µm"
