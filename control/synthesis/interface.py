"""One interface to the syntheses: the frame's field command from the commanded rates.

``SYNTHESES`` names them; :func:`frame_command` is the only place that dispatches on the name
(the closed loop and :func:`rate_controller` call it); :func:`synthesis_field_fn` gives the
field_fn that evaluates a command inside :func:`helixjax.rollout.rollout`.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp

from helixjax.fields import field_at, rotation_basis
from helixjax.plant import PlantState
from helixjax.rotations import rotate

from .common import SynthesisState, advance_phase
from .model import model_field, model_field_at
from .paper import paper_field, paper_gain_T_s_per_rad

__all__ = ["SYNTHESES", "check_synthesis", "frame_command", "synthesis_field_fn", "rate_controller"]



SYNTHESES = ("paper", "model")  # eqs. (30)–(31) as written; the model-based synthesis


def check_synthesis(method: str, argument: str = "synthesis") -> str:
    """``method`` if it names a synthesis, else a ValueError naming ``argument``."""
    if method not in SYNTHESES:
        raise ValueError(f"{argument} must be one of {SYNTHESES}; got {method!r}")
    return method


def synthesis_field_fn(method: str) -> Callable:
    """The field_fn evaluating the commands of ``method``: ``field_at`` (paper) or ``model_field_at``."""
    return field_at if check_synthesis(method, "method") == "paper" else model_field_at


def frame_command(method: str, x_B, freq_Hz, B0_T, Omega_y_rad_s, Omega_z_rad_s, phase_rad, t_s, *, model=None,
                  lam_T_s_per_rad=None, smooth_width=None, include_force=True, predict_axis=True):
    """The field command of one camera frame for the steering rates (Ω_y, Ω_z) (rad/s) about
    the heading basis of the measured axis ``x_B``, field phase ``phase_rad`` at ``t_s``.

    "paper": eqs. (30)–(31) with gain ``lam_T_s_per_rad`` (T·s/rad; ``smooth_width``: the
    tanh sign for gradients) → a RotatingField.  "model": :func:`.model.model_field` with the
    swimmer ``model`` (SwimmerParams) → a ModelFieldCommand.  ``method`` is static.
    """
    if check_synthesis(method, "method") == "paper":
        e1, e2 = rotation_basis(x_B)
        return paper_field(x_B, freq_Hz, B0_T, Omega_y_rad_s * e1 + Omega_z_rad_s * e2, lam_T_s_per_rad, phase_rad,
                           t_s, smooth_width=smooth_width)
    return model_field(model, x_B, freq_Hz, B0_T, Omega_y_rad_s, Omega_z_rad_s, phase_rad, t_s,
                       include_force=include_force, predict_axis=predict_axis)


def rate_controller(rates_fn: Callable, *, freq_Hz, B0_T, frame_period_s, method="model", params=None,
                    lam_T_s_per_rad=None, smooth_width=None, include_force=True, predict_axis=True):
    """Controller for :func:`helixjax.rollout.rollout` that commands steering rates.

    ``rates_fn(state, t_s) -> (Ω_y, Ω_z)`` (rad/s) from the true single-swimmer state.
    ctrl_state is :class:`SynthesisState` (phase at the frame start).  ``method``:
    "paper" (eqs. 30–31, gain ``lam_T_s_per_rad``, default :func:`paper_gain_T_s_per_rad`) or
    "model" (:func:`model_field`, needs ``params``).  Use with ``field_fn =
    synthesis_field_fn(method)``.  Log: dict(Omega_y_cmd, Omega_z_cmd, phase_rad).
    """
    check_synthesis(method, "method")
    if params is None and (method == "model" or lam_T_s_per_rad is None):
        raise ValueError("rate_controller: params is required for method='model' or a default λ")
    lam = paper_gain_T_s_per_rad(params) if (method == "paper" and lam_T_s_per_rad is None) else lam_T_s_per_rad
    Tf = float(frame_period_s)

    def controller(c: SynthesisState, state: PlantState, t_s, key):
        x = rotate(state.quat, jnp.array([1.0, 0.0, 0.0], dtype=state.quat.dtype))
        Oy, Oz = rates_fn(state, t_s)
        cmd = frame_command(method, x, freq_Hz, B0_T, Oy, Oz, c.phase_rad, t_s, model=params, lam_T_s_per_rad=lam,
                            smooth_width=smooth_width, include_force=include_force, predict_axis=predict_axis)
        new = SynthesisState(advance_phase(c.phase_rad, freq_Hz, Tf))
        return new, cmd, dict(Omega_y_cmd=jnp.asarray(Oy), Omega_z_cmd=jnp.asarray(Oz), phase_rad=c.phase_rad)

    return controller
