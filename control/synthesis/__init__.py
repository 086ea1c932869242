"""Field synthesis: from commanded steering rates (Ω_y, Ω_z) to the coil field of a frame.

Two syntheses, both returning a *command* held for one camera frame and evaluated by a
``field_fn(command, t_s) -> B_world (T)`` inside :func:`helixjax.rollout.rollout`.

Heading basis.  The roll of the body about its axis x_B is not observed (the cameras give
θd, θi only, eq. 32), so the plane ⊥ x_B is spanned by the heading basis
``y_H = normalize(ẑ × x_B)``, ``z_H = x_B × y_H`` — exactly the basis (e1, e2) that
:func:`helixjax.fields.field_at` uses for a rotating field about ``axis = x_B``.  The
*field phase* φ is the angle of the rotating part in that basis; it advances by 2πf per
second and is kept continuous across frames in the controller memory
(:class:`SynthesisState`, :func:`advance_phase`).

Modules: :mod:`.paper` (eqs. 30–31 as written), :mod:`.model` (the model-based synthesis),
:mod:`.common` (phase, smooth sign), :mod:`.interface` (the one dispatch on the name:
:func:`frame_command`, :func:`synthesis_field_fn`, :func:`rate_controller`).  A new synthesis
is a module with a command builder and its field_fn, and one branch in :mod:`.interface`.

Units: T, s, rad, rad/s, N, N·m, A·m².  Per-swimmer functions (one point; vmapped by the
rollout); :func:`model_field_at` also accepts commands with one trailing batch axis.
"""
from . import common, interface, model, paper
from .common import (
    COS_MIN, SynthesisState, TWO_PI, advance_phase, init_synthesis, magnet_rotation, mobility_blocks, normalize,
    safe_norm,
    smooth_sign,
)
from .interface import SYNTHESES, check_synthesis, frame_command, rate_controller, synthesis_field_fn
from .model import (
    ModelFieldCommand, axial_mobility, lag_angle_rad, model_field, model_field_and_rate, model_field_at,
    model_field_components, model_field_components_and_rate, model_field_table, synchronous_quat,
)
from .paper import paper_field, paper_gain_T_s_per_rad, paper_parallel_field

__all__ = [
    "common", "interface", "model", "paper", "COS_MIN", "ModelFieldCommand", "SYNTHESES", "SynthesisState",
    "TWO_PI", "advance_phase", "axial_mobility", "check_synthesis", "frame_command", "init_synthesis",
    "lag_angle_rad", "magnet_rotation", "mobility_blocks", "model_field", "model_field_and_rate", "model_field_at",
    "model_field_components", "model_field_components_and_rate", "model_field_table", "normalize",
    "paper_field", "paper_gain_T_s_per_rad", "paper_parallel_field", "rate_controller", "safe_norm",
    "smooth_sign", "synchronous_quat", "synthesis_field_fn",
]
