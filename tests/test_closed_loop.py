"""Closed-loop path following on the magnetic plant (issue: controller, DESIGN §5–6)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helixjax import presets
from helixjax.control import follow as F
from helixjax.control.law import Gains
from helixjax.control import scenarios as S
from helixjax.control.closed_loop import FollowConfig, follow_rollout
from helixjax.floats import cast_floats
from helixjax.rollout import RolloutConfig


# The convergence-and-follow check of the three paths on the magnetic plant (5 mm and 30° off,
# steady RMS ≤ 0.2 mm, the path travelled) is tests/test_on_path.py::
# test_tracked_point_on_the_reference_default_gains, judged there from the output files.


_FOLLOW_JIT = jax.jit(follow_rollout, static_argnames=("rollout_config", "config"))


def _gradient_plant(p):
    """A field gradient of 0.1 T/m: ∇(m·B) pushes the magnet, unknown to the open-loop program."""
    G = np.zeros((3, 3))
    G[2, 2] = 0.1
    G[0, 0] = G[1, 1] = -0.05  # ∇·B = 0
    return p._replace(field_gradient_T_per_m=jnp.asarray(G))


def _mobility_error_plant(p):
    return p._replace(mobility_ref=p.mobility_ref * 1.2)


@pytest.mark.parametrize("plant_fn", [_gradient_plant, _mobility_error_plant], ids=["gradient", "mobility+20%"])
def test_closed_loop_beats_open_loop(plant_fn):
    """§5.5: on the straight line with an unmodelled disturbance, closed loop ≥ 5× better in RMS distance."""
    kw = dict(batch=1, seed=2, write=False, plant_params_fn=plant_fn)
    closed, _ = F.run_follow("line", **kw)
    opened, _ = F.run_follow("line", open_loop=True, physics_steps=10, **kw)  # `--physics-steps` reaches the rollout
    assert (closed["physics_steps_per_frame"], closed["physics_step_s"]) == (5, pytest.approx(0.008, rel=1e-12))
    assert (opened["physics_steps_per_frame"], opened["physics_step_s"]) == (10, pytest.approx(0.004, rel=1e-12))
    rms = lambda s: math.hypot(s["rms_d_y_m"], s["rms_d_z_m"])  # noqa: E731
    assert rms(opened) >= 5.0 * rms(closed), (rms(opened), rms(closed))


def test_batch_of_1024_matches_single_runs():
    params, info = presets.preset("shm")
    path = S.make_path("line")
    fp = S.default_follow_params(params, info)
    rng = np.random.default_rng(3)
    n = 1024
    st = S.initial_states(path, n, rng, delta_theta_i_rad=float(fp.law.delta_theta_i_rad),
                          reference_offset_m=float(fp.reference_offset_m))
    visc = jnp.asarray(info.viscosity_Pa_s * rng.uniform(0.9, 1.1, n))
    cfg = RolloutConfig(dt_s=0.002, substeps=20, n_frames=12)
    # noise off, so that a swimmer alone sees exactly what it sees in the batch
    cfg0 = FollowConfig("model", sensor=FollowConfig().sensor._replace(position_noise_m=0.0, angle_noise_rad=0.0))
    run0 = jax.jit(lambda p, s: follow_rollout(p, s, fp, path, cfg, cfg0))
    batched0 = run0(params._replace(viscosity_Pa_s=visc), st)
    assert np.all(np.isfinite(np.asarray(batched0.position_m)))
    for i in (0, 511, 1023):
        one = jax.tree_util.tree_map(lambda a: a[:, i:i + 1], st)
        single = run0(params._replace(viscosity_Pa_s=visc[i:i + 1]), one)
        np.testing.assert_allclose(single.position_m[..., 0], batched0.position_m[..., i], rtol=1e-9, atol=1e-12)


def test_follow_in_pieces_is_one_rollout():
    """follow's closed loop runs as a chain of compiled pieces (carry and frame index handed on):
    the same frames, noise draws and logs as one rollout — here 2 pieces, the last one cut."""
    params, info = presets.preset("shm")
    path = S.make_path("helix")
    fp = S.default_follow_params(params, info)
    st = S.initial_states(path, 2, np.random.default_rng(0), delta_theta_i_rad=float(fp.law.delta_theta_i_rad))
    cfg = RolloutConfig(dt_s=0.008, substeps=5, n_frames=F.FRAMES_PER_PIECE + 7)
    fcfg, key = FollowConfig("model"), jax.random.PRNGKey(3)
    ref = _FOLLOW_JIT(params, st, fp, path, rollout_config=cfg, config=fcfg, key=key)
    got = F._closed_loop(params, st, fp, path, cfg, fcfg, key)
    np.testing.assert_array_equal(got.t_s, ref.t_s)
    np.testing.assert_allclose(got.position_m, ref.position_m, rtol=0, atol=1e-12)  # m (round-off: ~1e-17)
    np.testing.assert_allclose(got.quat, ref.quat, rtol=0, atol=1e-11)
    assert set(got.log) == set(ref.log)
    for k in ref.log:  # noise draws included: the measured poses agree to round-off
        a, b = np.asarray(ref.log[k], dtype=float), np.asarray(got.log[k], dtype=float)
        assert a.shape == b.shape, k
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12, err_msg=k)


def test_float32_loop_stays_within_1um_of_float64():
    """The closed loop in the float type of its inputs (helixjax.floats): the model synthesis in
    float32 (what `helixjax follow --dtype auto` runs for shm) stays float32 end to end (a
    float64 leak into the plant's substep carry is a TypeError) and ends within 1 µm of the same
    run in float64 — same start, same noise draws (drawn in the default type, cast) — on the
    helix, whose steering spline, projection and frame exercise the tabulated path code."""
    params, info = presets.preset("shm")
    path = S.make_path("helix")
    fp = S.default_follow_params(params, info)
    # the program of test_follow_in_pieces_is_one_rollout (its float64 compile is shared)
    st = S.initial_states(path, 2, np.random.default_rng(0), delta_theta_i_rad=float(fp.law.delta_theta_i_rad))
    cfg = RolloutConfig(dt_s=0.008, substeps=5, n_frames=F.FRAMES_PER_PIECE + 7)
    out = {}
    for dt in (jnp.float64, jnp.float32):
        P, fpd, std, pathd = cast_floats((params, fp, st, path), dt)
        traj = _FOLLOW_JIT(P, std, fpd, pathd, rollout_config=cfg, config=FollowConfig("model"), key=jax.random.PRNGKey(3))
        assert traj.position_m.dtype == dt and traj.quat.dtype == dt
        out[dt] = np.asarray(traj.position_m, dtype=np.float64)
    assert np.all(np.isfinite(out[jnp.float32]))
    moved = np.linalg.norm(out[jnp.float64][-1] - out[jnp.float64][0], axis=0)
    assert np.all(moved > 1e-3)  # the swimmers travelled (≈ 2.3 s of swimming)
    dev = np.linalg.norm(out[jnp.float32][-1] - out[jnp.float64][-1], axis=0)
    assert np.max(dev) <= 1e-6, dev


def test_guards_keep_guarding_in_float32():
    """floats.tiny: 1e-300 in float64 (the values the law always used), float32's smallest normal
    in float32, where 1e-300 rounds to 0: the law's conditioning ratio and the climb bound's
    speed √(v² + tiny) stay finite, with finite gradients, at G = 0 and v = 0 in both types."""
    from helixjax.floats import tiny

    assert tiny(jnp.zeros(2)) == 1e-300
    assert tiny(jnp.zeros(2, jnp.float32)) == float(jnp.finfo(jnp.float32).tiny)
    assert float(jnp.float32(1e-300)) == 0.0  # what the old guard was in float32
    for dt in (jnp.float64, jnp.float32):
        G = jnp.zeros((2, 2), dt)
        rcond = jnp.abs(G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]) / (0.5 * jnp.sum(G * G) + tiny(G))
        assert rcond.dtype == dt and float(rcond) == 0.0
        speed = lambda v: jnp.sqrt(v * v + tiny(v))  # noqa: E731
        g = jax.grad(speed)(jnp.zeros((), dt))
        assert np.isfinite(float(speed(jnp.zeros((), dt)))) and np.isfinite(float(g)), (dt, g)


def test_closed_loop_dtype_rule():
    """`--dtype auto`: float32 for the model synthesis of a swimmer whose SI magnitudes fit it
    (shm), float64 for the paper synthesis (round-off decides its sign switches), Brownian
    micro swimmers (C ~ 1e21: c11·c33 overflows float32) and camera sensing; a float32 request
    a swimmer cannot hold is an error naming --dtype."""
    shm, _ = presets.preset("shm")
    abf, _ = presets.preset("abf")
    assert S.closed_loop_dtype("auto", "model", shm.mobility_ref) == "float32"
    assert S.closed_loop_dtype("auto", "paper", shm.mobility_ref) == "float64"
    assert S.closed_loop_dtype("auto", "model", shm.mobility_ref, sensing="camera") == "float64"
    assert S.closed_loop_dtype("auto", "model", abf.mobility_ref, brownian=True) == "float64"
    assert S.closed_loop_dtype("float64", "model", shm.mobility_ref) == "float64"
    assert S.closed_loop_dtype("float32", "paper", shm.mobility_ref) == "float32"
    with pytest.raises(ValueError, match="--dtype float32"):
        S.closed_loop_dtype("float32", "model", abf.mobility_ref)
    with pytest.raises(ValueError, match="--dtype float32 runs with the Gaussian sensing"):
        S.closed_loop_dtype("float32", "model", shm.mobility_ref, sensing="camera")
    with pytest.raises(ValueError, match="--dtype must be one of"):
        S.closed_loop_dtype("half", "model", shm.mobility_ref)


def test_steering_point_is_not_swept_sideways_and_ignores_the_undriven_entries():
    """The steering point O_G + ℓ x_B (closed_loop.centre_of_mobility_offset_m): the field's
    steering torque (about z_B, ⊥ the moment along y_B) moves it along the axis only, for
    swimmers of the independent generator (helix + head, not transversely isotropic, O_G either
    side of the centre of mobility) through the plant's eq. 3; and ℓ does not depend on C_yy and
    D_zy, which the field never drives (an identified model can hold them anywhere: the abf
    demo's came out C_yy 4.6× the truth, D_zy of the wrong sign)."""
    import swimmer_generator as G
    from helixjax.plant import PlantState, twist_body
    from helixjax.swimmer import make_swimmer
    from helixjax.control.closed_loop import centre_of_mobility_offset_m

    rng = np.random.default_rng(7)
    for lever in (None, -3e-3, 2e-3):
        sw = G.random_swimmer(rng, lever_arm_m=lever)
        M = np.asarray(sw.mobility)
        assert abs(M[4, 4] / M[5, 5] - 1) > 1e-3  # not transversely isotropic
        p = make_swimmer(M, [0.0, sw.magnetic_moment_A_m2, 0.0], reference_viscosity_Pa_s=sw.viscosity_Pa_s)
        ell = float(centre_of_mobility_offset_m(p))
        state = PlantState(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]))
        # B along x_W = x_B: torque m y_B × B x_B = −m B z_B, a pure steering torque
        v, w = (np.asarray(a) for a in twist_body(p, state, jnp.array([1e-3, 0.0, 0.0])))
        v_point = v + np.cross(w, [ell, 0.0, 0.0])
        assert abs(v_point[1]) < 1e-9 * abs(v[1]), (v, w, ell)  # O_G itself is swept sideways
        assert abs(ell + sw.lever_arm_m) < 0.3 * abs(sw.lever_arm_m)  # about the centre of mobility
        M2 = M.copy()
        M2[4, 4] *= 4.6
        M2[2, 4] = M2[4, 2] = -M[2, 4]
        assert np.linalg.eigvalsh(M2).min() > 0
        p2 = p._replace(mobility_ref=jnp.asarray(M2))
        assert float(centre_of_mobility_offset_m(p2)) == pytest.approx(ell, rel=1e-12)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="--path must be one of"):
        S.make_path("spiral")
    with pytest.raises(ValueError, match="name must be one of"):
        F.run_follow("line", preset="nanobot", write=False)
    with pytest.raises(ValueError, match=r"--synthesis must be one of \('paper', 'model'\); got 'bogus'"):
        F.run_follow("line", synthesis="bogus", write=False)  # before any setup work
    for bad in (0, 2.5, -3):
        with pytest.raises(ValueError, match=r"--physics-steps: RK4 steps per camera frame"):
            F.run_follow("line", physics_steps=bad, write=False)
    params, info = presets.preset("shm")
    with pytest.raises(ValueError, match="kd1_per_m2"):
        S.default_follow_params(params, info, gains=Gains(kd1_per_m2=-1.0))
    with pytest.raises(ValueError, match="step-out"):
        S.default_follow_params(params, info, freq_Hz=2.0 * info.step_out_Hz)
    from helixjax.control.actuation.coils import check_field_program, default_coils
    from helixjax.fields import rotating_field

    with pytest.raises(ValueError, match="limit"):
        check_field_program(default_coils(), rotating_field(2.3, 0.05, axis=(1.0, 0.0, 0.0)))


def test_follow_cli_kinematic_plant(tmp_path):
    """`helixjax follow --plant kinematic` (eq. 9 driven by v, Ω_y, Ω_z): converges to ~0 error, files written."""
    from helixjax.cli import main

    assert main(["follow", "--path", "helix", "--plant", "kinematic", "--batch", "1", "--out", str(tmp_path)]) == 0
    import json

    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["rms_d_y_m"] < 1e-5 and s["rms_d_z_m"] < 1e-5
    assert (tmp_path / "paths.png").stat().st_size > 10_000
    assert (tmp_path / "trajectory.csv").read_text().startswith("swimmer,t_s,x_m")


def test_follow_warns_when_the_model_file_is_another_swimmer(tmp_path):
    """`follow --model` with a model of another swimmer (the demo's truth: C ×1.15, c13 ×1.4 more)
    than the simulated preset: a warning naming the file and summary.json's
    ``model_plant_C_rel_diff`` (‖ΔC‖_F / ‖C‖_F); the same model against its own swimmer: none."""
    import json
    import warnings

    from helixjax.experiments.demo import true_swimmer
    from helixjax.model_file import model_from_mobility, write_model

    truth, info = true_swimmer("shm")
    path = tmp_path / "model.json"
    write_model(path, model_from_mobility(np.asarray(truth.mobility_ref), reference_viscosity_Pa_s=info.reference_viscosity_Pa_s,
                                          magnetic_moment_A_m2=info.magnetic_moment_A_m2, operating_frequency_Hz=2.3))
    kw = dict(plant="kinematic", batch=1, duration_s=0.2, write=False, progress=False, model_file=str(path))
    with pytest.warns(UserWarning, match=r"model\.json: its rotational mobility C differs .* by 1[5-9]%"):
        s, _ = F.run_follow("line", "shm", **kw)
    C0, C1 = np.asarray(presets.preset("shm")[0].mobility_ref)[3:, 3:], np.asarray(truth.mobility_ref)[3:, 3:]
    assert s["model_plant_C_rel_diff"] == pytest.approx(np.linalg.norm(C1 - C0) / np.linalg.norm(C0), rel=1e-9)
    assert 0.15 < s["model_plant_C_rel_diff"] < 0.2
    json.dumps(s)  # summary.json stays serialisable
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s, _ = F.run_follow("line", "shm", plant_params_fn=lambda p: p._replace(mobility_ref=truth.mobility_ref), **kw)
    assert s["model_plant_C_rel_diff"] == pytest.approx(0.0, abs=1e-12)
