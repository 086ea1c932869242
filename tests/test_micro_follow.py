"""Following at the micro scale (issue 14): the paper's experiment carried to the ``abf``
swimmer by helixjax.scale, with Brownian motion in the plant."""

import math

import numpy as np
import pytest

from helixjax import paths, presets
from helixjax.control.scenarios import PAPER_PATHS, make_path
from helixjax.control.law import Gains
from helixjax.control.follow import run_follow
from helixjax.scale import swimmer_scale


@pytest.mark.parametrize("name", PAPER_PATHS)
def test_scaled_paths_are_similar(name):
    """Every length of a path scales by σ_L: its length and its curvature × σ_L."""
    k = 1.25e-3
    P0, P1 = make_path(name), make_path(name, k)
    assert float(paths.length_m(P1)) == pytest.approx(k * float(paths.length_m(P0)), rel=1e-9)
    s = np.linspace(0.1, 0.9, 5) * float(paths.length_m(P0))
    for si in s:
        a = paths.frame_at(P0, si)
        b = paths.frame_at(P1, k * si)
        np.testing.assert_allclose(np.asarray(b.point), k * np.asarray(a.point), atol=1e-9 * k)
        np.testing.assert_allclose(np.asarray(b.x_F), np.asarray(a.x_F), atol=1e-7)
    with pytest.raises(ValueError, match="length_scale"):
        make_path(name, 0.0)


def test_gains_scale_keeps_the_loop_length():
    g = Gains().scaled(1e-3)
    assert 1.0 / math.sqrt(g.kd1_per_m2) == pytest.approx(1e-3 / math.sqrt(Gains().kd1_per_m2), rel=1e-12)
    assert g.kt1_per_m / math.sqrt(g.kd1_per_m2) == pytest.approx(Gains().kt1_per_m / math.sqrt(Gains().kd1_per_m2))


def test_abf_follows_the_scaled_line_near_the_brownian_floor():
    """abf on the 100 µm line, Brownian plant, 25 Hz camera: converges, RMS ≤ 3× the floor."""
    _, info = presets.preset("abf")
    sc = swimmer_scale(info)
    s, _ = run_follow("line", "abf", batch=2, seed=1, write=False, progress=False)
    assert s["path_length_m"] == pytest.approx(0.08 * sc.length, rel=1e-9)
    assert s["duration_s"] < 15.0  # a few body-length travel times, not the 80 mm path's 5 000 s
    assert s["nan_swimmers"] == 0 and s["converged_fraction"] == 1.0
    assert 0.0 < s["brownian_floor_m"] < s["rms_distance_m"] <= 3.0 * s["brownian_floor_m"]


def test_latency_predictor_brings_the_abf_sinusoid_towards_the_floor():
    """The abf sinusoid at 25 Hz (its camera 4.2× slower than the paper's in the swimmer's time):
    steering on the stale pose it stays ~7× the Brownian floor and never converges; with the
    pose carried over the latency by the last command (abf's default) it converges and the RMS
    halves.  Both runs share seed and noise; the line is not made worse (test above, default on)."""
    from helixjax.control.scenarios import default_predict_latency

    _, info = presets.preset("abf")
    assert default_predict_latency(swimmer_scale(info).time) > 0 and default_predict_latency(1.0) == 0.0
    on, _ = run_follow("sinusoid", "abf", batch=2, seed=0, write=False, progress=False)
    off, _ = run_follow("sinusoid", "abf", batch=2, seed=0, write=False, progress=False, predict_latency=0.0)
    assert on["predict_latency"] > 0 and off["predict_latency"] == 0.0
    assert on["nan_swimmers"] == 0 and on["converged_fraction"] == 1.0
    assert on["rms_distance_m"] < 0.7 * off["rms_distance_m"]
    assert on["rms_distance_m"] < 4.0 * on["brownian_floor_m"]


def test_tune_settings_carry_to_the_swimmer():
    """The tuner's default offsets/horizons/unit scale with the swimmer; user-set values are kept;
    the paper's swimmer is unchanged."""
    from helixjax.control import tune as T

    _, shm = presets.preset("shm")
    assert T.scaled_settings(T.DEFAULTS, shm) == T.DEFAULTS
    _, abf = presets.preset("abf")
    sc = swimmer_scale(abf)
    s = T.scaled_settings(T.DEFAULTS, abf)
    assert s.length_unit_m == pytest.approx(1e-3 * sc.length)
    assert s.offset_range_m == pytest.approx(tuple(v * sc.length for v in T.DEFAULTS.offset_range_m))
    assert s.horizon_s == pytest.approx(T.DEFAULTS.horizon_s * sc.time)
    assert T.scaled_settings(s, abf) == s  # idempotent
    user = T.scaled_settings(T.DEFAULTS._replace(horizon_s=3.0), abf)
    assert user.horizon_s == 3.0 and user.validate_horizon_s == pytest.approx(T.DEFAULTS.validate_horizon_s * sc.time)
