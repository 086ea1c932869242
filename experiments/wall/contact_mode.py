"""Contact mode of the §5.4 controller: a lift-off torque bound, and no integral action in contact.

Why (docs/hydrodynamics.md, "Figs. 10–11").  Lying on the bottom, the swimmer can pitch up only
by pivoting about its lowest point and lifting its net weight W at the lever L from that point
to O_G: a torque ≈ W L (0.8 mN × 17.8 mm ≈ 14 µN·m for shm, pivoting on the tail's back end).  The model synthesis asks for the
torque the law's rate needs in free space, |Ω| / C_⊥ (a few µN·m), so the body never lifted
(θi stayed within ±3° of horizontal while 53° was commanded).
Second, while a wall holds the body, the distances are steady, so the online compensation-angle
correction (an integral action gated on steadiness) winds up against the wall and must unwind
after the detachment.

The mode, from the *measured* pose and the known beaker walls (a user knows the beaker):

* the envelope gap to each wall, ĝ_k, of the measured O_G and axis (the envelope is
  axisymmetric, so the roll is not needed; :func:`helixjax.wall.envelope_gaps`), and a contact
  weight w = 1 / (1 + exp((min_k ĝ_k − g_c) / w_g)) (g_c = :data:`CONTACT_GAP_M`);
* the steering rates scaled up to the pivot torque bound: Ω' = Ω (1 + w (s − 1)),
  s = max(1, C_⊥ T_pivot / max(|Ω|, Ω_floor)), T_pivot = k W L (k = :data:`PIVOT_SAFETY`),
  C_⊥ the model's transverse rotational mobility, and the model-based field re-synthesised
  for Ω' (:func:`helixjax.control.synthesis.model_field`, the law's rate limit not applied);
* the compensation-angle correction and the lever-arm shift held at their previous values
  in proportion to w (new = old + (1 − w)(new − old)).

Away from the walls (w → 0) the controller is unchanged.  In the study (docs/hydrodynamics.md,
"Figs. 10–11") the mode alone lifts the uncalibrated controller off the bottom but does not make
it converge; the compensation inclination calibrated in the beaker
(:func:`helixjax.experiments.wall.contact.calibrated_in_beaker`) is what makes both contact
starts converge, and with it the mode is a safeguard.  This belongs in the controller itself
(control/ is outside this module's scope; see the report of issue 12).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["ContactMode", "contact_mode_from", "with_contact_mode", "CONTACT_GAP_M", "CONTACT_GAP_WIDTH_M",
           "PIVOT_SAFETY", "OMEGA_FLOOR_RAD_S"]

CONTACT_GAP_M = 1.0e-3  # estimated envelope gap below which the body counts as touching a wall (m)
CONTACT_GAP_WIDTH_M = 0.2e-3  # width of the contact weight's logistic step (m)
PIVOT_SAFETY = 2.0  # torque bound = PIVOT_SAFETY × W × L
OMEGA_FLOOR_RAD_S = 0.2  # rates below this are scaled as if they were this (no division by ~0)


class ContactMode(NamedTuple):
    """Walls the controller knows (world normals (K, 3) into the fluid, offsets (K,)), the body's envelope,
    and the pivot torque bound T_pivot (N·m)."""

    normal_world: jnp.ndarray
    offset_m: jnp.ndarray
    body: object  # helixjax.wall.WallBody
    pivot_torque_N_m: jnp.ndarray


def contact_mode_from(model, net_weight_N: float, safety: float = PIVOT_SAFETY) -> ContactMode:
    """:class:`ContactMode` for the walls of a :class:`helixjax.wall_plant.WallModel`: T_pivot = safety W L,
    L the larger distance from O_G to an end of the envelope along the axis."""
    b = model.table.body
    lever = jnp.maximum(jnp.abs(b.tail_back_x_m), jnp.maximum(jnp.abs(b.tail_front_x_m), jnp.abs(b.head_centre_x_m) + b.head_radius_m))
    return ContactMode(model.walls.normal_world, model.walls.offset_m, b, safety * net_weight_N * lever)


def estimated_gap_m(mode: ContactMode, p_m, x_B):
    """Smallest envelope gap (m) over the walls for a measured O_G ``p_m`` (3,) and axis ``x_B`` (3,)."""
    from helixjax.wall import envelope_gaps

    gaps = []
    for k in range(mode.normal_world.shape[0]):
        n = mode.normal_world[k]
        nx = jnp.clip(jnp.dot(n, x_B), -1.0, 1.0)
        n_B = jnp.stack([nx, jnp.sqrt(jnp.maximum(1.0 - nx * nx, 0.0)), 0.0 * nx])
        gaps.append(jnp.min(envelope_gaps(mode.body, n_B, jnp.dot(n, p_m) - mode.offset_m[k])[0]))
    return jnp.min(jnp.stack(gaps))


def with_contact_mode(controller, mode: ContactMode):
    """Wrap a :func:`helixjax.control.closed_loop.make_follow_controller` controller (model synthesis)
    with the contact mode (module docstring).  Same signature; the log gains ``contact_weight``."""
    from helixjax.control.synthesis import model_field
    from helixjax.swimmer import mobility_at

    def wrapped(carry, true_state, t_s, key):
        fs, fp = carry
        (new, fp2), cmd, log = controller(carry, true_state, t_s, key)
        x_B, p = log["measured_axis"], log["measured_position_m"]
        g = estimated_gap_m(mode, p, x_B)
        w = jax.nn.sigmoid((CONTACT_GAP_M - g) / CONTACT_GAP_WIDTH_M)
        Oy, Oz = log["Omega_y_cmd"], log["Omega_z_cmd"]
        Om = jnp.sqrt(Oy * Oy + Oz * Oz)
        M = mobility_at(fp.model)
        C_perp = 0.5 * (M[4, 4] + M[5, 5])
        s = jnp.maximum(1.0, C_perp * mode.pivot_torque_N_m / jnp.maximum(Om, OMEGA_FLOOR_RAD_S))
        k = 1.0 + w * (s - 1.0)
        cmd = model_field(fp.model, x_B, fp.freq_Hz, fp.B0_T, k * Oy, k * Oz, fs.phase_rad, t_s)

        def hold(old, nw):
            return old + (1.0 - w) * (nw - old)

        new = new._replace(delta_correction_rad=hold(fs.delta_correction_rad, new.delta_correction_rad),
                           lever_shift_m=hold(fs.lever_shift_m, new.lever_shift_m),
                           lever_shift_world_m=hold(fs.lever_shift_world_m, new.lever_shift_world_m))
        log = dict(log, contact_weight=w, Omega_y_cmd=k * Oy, Omega_z_cmd=k * Oz)
        return (new, fp2), cmd, log

    return wrapped
