"""The chosen body point on the path (issue: the swimmer itself on the path).

The accuracy checks read only the files a user gets (trajectory.csv, reference.csv) and
measure distances with their own polyline geometry, not the controller's error code.
"""

import csv
import json
import math
import os

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from helixjax import paths
from helixjax.heading import axis_from_disturbance
from helixjax.steering_path import steering_path
from helixjax.control import follow as F
from helixjax.control import scenarios as S
from helixjax.control.on_path import body_extent_m, chosen_offset_m

jax.config.update("jax_enable_x64", True)


# ----------------------------------------------------------------------------------
# geometry of the steering path (SP1–SP2)
# ----------------------------------------------------------------------------------
def test_line_steering_path_is_the_line_shifted_by_the_tilted_axis():
    line = paths.line((0.0, 0.0, 0.0), (1.0, 0.2, 0.1), 0.08)
    di, lever = 0.8, 8.5e-3
    sp = steering_path(line, lever, 0.0, di)
    x = np.asarray(axis_from_disturbance(jnp.asarray(line.params["direction"]), 0.0, di))
    assert sp.path.kind == "line"
    np.testing.assert_allclose(np.asarray(sp.path.params["start"]), -lever * x, atol=1e-15)
    np.testing.assert_allclose(sp.axis_steady, np.broadcast_to(x, sp.axis_steady.shape), atol=1e-14)
    np.testing.assert_allclose(sp.theta_steady_rad, 0.0, atol=1e-9)


@pytest.mark.parametrize("lever", [5e-3, -5e-3])
def test_circle_tractrix_steady_radius(lever):
    """A circle of radius R, δ = 0: the steering point trails (or leads) on the circle of
    radius √(R² − Δ²), with the axis turned by asin(Δ/R) from the tangent (closed form)."""
    R = 0.02
    circle = paths.helix((0.0, 0.0, 0.0), R, 0.0, 2.0)
    sp = steering_path(circle, lever, 0.0, 0.0)
    k = len(sp.s_ref_m) // 2 if lever > 0 else len(sp.s_ref_m) // 8  # far from the start of the relaxation
    sl = slice(k, None) if lever > 0 else slice(0, k)
    radius = np.hypot(sp.steer_point_m[sl, 0], sp.steer_point_m[sl, 1])
    np.testing.assert_allclose(radius, math.sqrt(R * R - lever * lever), rtol=2e-6)
    np.testing.assert_allclose(np.abs(sp.theta_steady_rad[sl, 0]), math.asin(abs(lever) / R), atol=2e-6)


def test_steering_point_moving_along_its_path_keeps_the_chosen_point_on_the_reference():
    """Independent of the integrator: walk the steering path's own spline, axis = the
    δ-tilted tangent of that spline, and measure the chosen point's distance to the sinusoid."""
    ref = S.make_path("sinusoid")
    lever, dd, di = 8.5e-3, 0.05, 0.8
    sp = steering_path(ref, lever, dd, di)
    Lc = float(paths.length_m(sp.path))
    ss = jnp.linspace(0.05 * Lc, 0.98 * Lc, 200)
    fr = jax.vmap(lambda s: paths.frame_at(sp.path, s))(ss)
    x = jax.vmap(lambda t: axis_from_disturbance(t, dd, di))(fr.x_F)
    chosen = np.asarray(fr.point + lever * x)
    dense = np.asarray(paths.sample(ref, 8001))
    dist, _ = _polyline_distance(chosen, dense)
    assert dist.max() < 2e-6, dist.max()


# ----------------------------------------------------------------------------------
# closed loop on the magnetic plant, judged from the output files
# ----------------------------------------------------------------------------------
def _read_csv(fn):
    with open(fn) as f:
        rows = list(csv.reader(f))
    header = rows[0]
    data = np.array(rows[1:], dtype=float)
    return {h: data[:, i] for i, h in enumerate(header)}


def _polyline_distance(points, ref):
    """Distance of each point (K, 3) to the polyline ``ref`` (M, 3), and its arc length."""
    a, b = ref[:-1], ref[1:]
    ab = b - a
    seg = np.linalg.norm(ab, axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.clip(np.einsum("kmi,mi->km", points[:, None] - a[None], ab) / seg**2, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(points[:, None] - foot, axis=2)
    j = np.argmin(d, axis=1)
    return d[np.arange(len(points)), j], s0[j] + t[np.arange(len(points)), j] * seg[j]


def steady_rms_from_files(out, columns=("x_m", "y_m", "z_m")):
    """RMS distance of the chosen point over the steady part (arc length ≥ half the path,
    ≥ 2 mm before its end), pooled over swimmers, from trajectory.csv and reference.csv."""
    tr = _read_csv(os.path.join(out, "trajectory.csv"))
    ref_c = _read_csv(os.path.join(out, "reference.csv"))
    ref = np.stack([ref_c["x_m"], ref_c["y_m"], ref_c["z_m"]], axis=1)
    assert np.max(np.diff(ref_c["s_m"])) <= 0.5e-3 + 1e-12
    L = ref_c["s_m"][-1]
    P = np.stack([tr[c] for c in columns], axis=1)
    d, s = _polyline_distance(P, ref)
    steady = (s >= 0.5 * L) & (s <= L - 2e-3)
    assert steady.sum() > 50
    return float(np.sqrt(np.mean(d[steady] ** 2))), d, s


TUNED = dict(kd1_per_m2=1.54e5, kt1_per_m=871.0, kd2_per_m2=5.48e4, kt2_per_m=423.0)  # the demo's tuned set


@pytest.fixture(scope="module")
def tuned_gains_file(tmp_path_factory):
    fn = tmp_path_factory.mktemp("gains") / "gains.json"
    fn.write_text(json.dumps({"format": "helixjax-gains", "version": 1, **TUNED}))
    return str(fn)


@pytest.mark.parametrize("path_name", ["line", "helix", "sinusoid"])
def test_tracked_point_on_the_reference_default_gains(path_name, tmp_path):
    """From 5 mm and 30° off, the shm swimmer converges and its tracked point follows the path:
    steady RMS distance ≤ 0.2 mm, from trajectory.csv and reference.csv."""
    out = str(tmp_path / path_name)
    s, r = F.run_follow(path_name, batch=2, seed=3, out=out)
    rms, d, _ = steady_rms_from_files(out)
    assert rms <= 0.2e-3, rms
    assert s["rms_d_y_m"] <= 0.2e-3 and s["rms_d_z_m"] <= 0.2e-3, s
    q = r["qtrue"]
    np.testing.assert_allclose(np.hypot(q[0, 1], q[0, 3]), 5e-3, rtol=1e-6)  # the start is 5 mm off
    assert np.all(q[-1, 0] > 0.9 * s["path_length_m"])  # and it travelled the path
    assert s["steady_frames"] > 100 and s["converged_fraction"] == 1.0
    # the measured-pose figures exist and are of the size of the sensing noise or above
    assert s["measured_rms_d_y_m"] > 0.5 * s["rms_d_y_m"]
    assert s["on_path"]["offset_from_O_G_m"] == 0.0 and abs(s["on_path"]["lever_m"]) > 5e-3
    # the summary's Table 2 distance is the same point's (not the internal steering point's)
    assert math.hypot(s["rms_d_y_m"], s["rms_d_z_m"]) == pytest.approx(rms, rel=0.15)


def test_tracked_point_on_the_helix_with_tuned_gains_and_an_identified_model(tuned_gains_file, tmp_path):
    model = os.path.join(os.path.dirname(__file__), "..", "experiments", "results", "c_study_model.json")
    out = str(tmp_path / "helix_tuned_model")
    # that model is identified from the demo's truth (C 15 % off the preset simulated here):
    # `follow` says so, and the loop still holds the helix within 0.2 mm with it
    with pytest.warns(UserWarning, match="differs from the simulated plant's"):
        s, _ = F.run_follow("helix", batch=2, seed=4, out=out, gains_file=tuned_gains_file, model_file=model)
    assert 0.1 < s["model_plant_C_rel_diff"] < 0.2
    rms, _, _ = steady_rms_from_files(out)
    assert rms <= 0.2e-3, rms


@pytest.mark.parametrize("on_path", ["centre-of-mobility", "nose"])
def test_other_points_on_the_line(on_path, tuned_gains_file, tmp_path):
    from helixjax import presets

    _, info = presets.preset("shm")
    spec = f"{body_extent_m(info)[1]:.6f}" if on_path == "nose" else on_path
    out = str(tmp_path / on_path)
    s, _ = F.run_follow("line", batch=2, seed=5, out=out, on_path=spec, gains_file=tuned_gains_file)
    assert s["on_path"]["offset_from_O_G_m"] != 0.0
    rms, _, _ = steady_rms_from_files(out, ("on_path_x_m", "on_path_y_m", "on_path_z_m"))
    assert rms <= 0.2e-3, rms
    # and O_G itself is then visibly off the line: |o| sin(tilt of the axis) away (1.5 mm for the
    # nose 2.2 mm ahead of O_G, 6 mm for the centre of mobility 8.5 mm behind it)
    rms_og, _, _ = steady_rms_from_files(out)
    assert rms_og > max(5.0 * rms, 0.5 * abs(s["on_path"]["offset_from_O_G_m"]) * math.sin(s["delta_theta_i_rad"]))


def test_on_path_bad_input():
    from helixjax import presets

    _, info = presets.preset("shm")
    rear, nose = body_extent_m(info)
    assert rear < 0 < nose
    with pytest.raises(ValueError, match="outside the swimmer's body"):
        chosen_offset_m(str(nose + 1e-3), info, -8e-3)
    with pytest.raises(ValueError, match="finite"):
        chosen_offset_m("nan", info, -8e-3)
    with pytest.raises(ValueError, match="--on-path must be"):
        chosen_offset_m("head", info, -8e-3)
    assert chosen_offset_m("centre-of-mobility", info, -8e-3) == -8e-3
    assert chosen_offset_m("tracked", info, -8e-3) == 0.0
