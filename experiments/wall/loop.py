"""The closed loop of the §5.4 study: controller, controller memory, errors of O_G, jitted runners.

The controller is :func:`helixjax.control.closed_loop.make_follow_controller` (model synthesis,
the true model) on the steering path of :func:`helixjax.control.on_path.on_path_setup`, so that
the tracked point O_G lies on the reference; optionally wrapped by the contact mode of
:mod:`helixjax.experiments.wall.contact_mode`.  Errors (eq. 6) are those of O_G on the user's
reference (:func:`helixjax.control.closed_loop.point_errors`).
"""

from __future__ import annotations

from .setup import COIL_LIMITS, FRAME_RATE_HZ, Setup

__all__ = ["make_loop", "ctrl_state", "point_errors_of", "wall_runner", "free_runner"]

def _x_axis(q):
    from helixjax.rotations import body_axes

    return body_axes(q)[0]


def make_loop(setup: Setup, path, synthesis="model"):
    """(controller, field_fn, FollowConfig, FollowParams, steering path) for ``path`` (eager: the
    steering path is built from concrete numbers)."""
    from helixjax.control.closed_loop import FollowConfig, make_follow_controller
    from helixjax.control.on_path import on_path_setup

    fp, on = on_path_setup(path, setup.fp, "tracked", setup.info)
    cfg = FollowConfig(synthesis=synthesis) if setup.sensor is None else FollowConfig(synthesis=synthesis, sensor=setup.sensor)
    from helixjax.control.actuation.coils import helmholtz_coils

    controller, field_fn = make_follow_controller(on.steering.path, cfg, 1.0 / FRAME_RATE_HZ, helmholtz_coils(**COIL_LIMITS))
    return controller, field_fn, cfg, fp, on.steering.path


def ctrl_state(loop, path, state0):
    """Controller memory for a batch ``state0`` (3, N)/(4, N) (traceable)."""
    import jax
    import jax.numpy as jnp

    from helixjax import paths
    from helixjax.control.closed_loop import init_follow_state

    _, _, cfg, fp, steer = loop
    n = state0.position_m.shape[1]
    p_ref = state0.position_m + fp.reference_offset_m * jax.vmap(_x_axis, in_axes=-1, out_axes=-1)(state0.quat)
    # a straight line: the closest point's arc length is the projection on the direction
    s0 = jax.vmap(lambda p: paths.project(steer, p, jnp.dot(p - path.params["start"], path.params["direction"])),
                  in_axes=-1)(p_ref)
    fs0 = jax.vmap(lambda st, s: init_follow_state(st, s, cfg), in_axes=(-1, 0), out_axes=-1)(state0, s0)
    fpb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a)[..., None], jnp.shape(a) + (n,)), fp)
    return fs0, fpb


def point_errors_of(path, P, Q, di):
    """Errors (T+1, 5, N) of O_G on ``path`` (eq. 6, δθd = 0, δθi = di)."""
    import jax
    import jax.numpy as jnp

    from helixjax.control.closed_loop import point_errors

    def one(p, q):
        x = jax.vmap(_x_axis)(q)
        return jnp.stack(point_errors(path, p, x, 0.0, di), axis=1)

    return jax.vmap(one, in_axes=(-1, -1), out_axes=-1)(P, Q)


def wall_runner(setup: Setup, path, n_frames, contact_mode: bool = True):
    """jit-compiled closed-loop wall-plant rollout: (model, state0, key) -> (P, Q, gaps, errors, saturated).

    ``contact_mode``: wrap the controller with :func:`helixjax.experiments.wall.contact_mode.with_contact_mode`
    for the walls of ``model`` (False: the plain controller, which never lifts off the bottom)."""
    import jax
    import jax.numpy as jnp

    from helixjax import wall_plant

    from .contact_mode import contact_mode_from, with_contact_mode

    loop = make_loop(setup, path)
    controller, field_fn = loop[:2]

    @jax.jit
    def run(model, state0, key):
        c0 = ctrl_state(loop, path, state0)
        ctrl = with_contact_mode(controller, contact_mode_from(model, setup.info.net_weight_N)) if contact_mode else controller
        P, Q, G, logs = wall_plant.rollout(model, setup.params, state0, setup.dt_s, setup.substeps, n_frames,
                                           controller=ctrl, ctrl_state=c0, key=key, field_fn=field_fn)
        q = point_errors_of(path, P, Q, setup.delta_theta_i_rad)
        return P, Q, G, q, jnp.any(logs["coil_saturated"], axis=0)

    return run


def free_runner(setup: Setup, path, n_frames):
    """The same closed loop in the free plant (helixjax.rollout.rollout)."""
    import jax

    from helixjax.rollout import RolloutConfig, rollout

    cfg = RolloutConfig(dt_s=setup.dt_s, substeps=setup.substeps, n_frames=n_frames)

    loop = make_loop(setup, path)
    controller, field_fn = loop[:2]

    @jax.jit
    def run(state0, key):
        c0 = ctrl_state(loop, path, state0)
        tr = rollout(setup.params, state0, cfg, field_fn=field_fn, controller=controller, ctrl_state=c0, key=key)
        return tr.position_m, tr.quat, point_errors_of(path, tr.position_m, tr.quat, setup.delta_theta_i_rad)

    return run
