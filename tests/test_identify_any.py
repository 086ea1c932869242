"""Identify swimmers helixjax did not design (issue 9).

Logs come from tests/swimmer_generator.py: its own resistive-force mobility (no helixjax.rft /
presets) and scipy solve_ivp (not the identifier's rollout).  The 20-swimmer study is
benchmarks/identify_any.py; here three swimmers of the issue's kinds, the parametrisation's
invariants, the starting-model estimates and the bad-input contract.
"""

import json
import math

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import swimmer_generator as G
from helixjax.cli import main
from helixjax.control.closed_loop import centre_of_mobility_offset_m
from helixjax.logs import write_log
from helixjax.swimmer import make_swimmer
from helixjax.identify import FitConfig
from helixjax.identify.initial import initial_models, transfer
from helixjax.identify.parametrization import (base_model, lever_arm_x_m, make_parametrization, mobility_from_theta,
                                              mobility_values)

DUR = 30.0  # s: shorter than the study's 60 s so the tests stay fast


def _true_delta_theta_i(sw, f_Hz, B0_T):
    """δθi of the true swimmer at f (steady state of the core plant, axis at its hold inclination)."""
    from helixjax.identify.compensation import steady_state_angles
    from helixjax.presets import hold_inclination_rad

    M = jnp.asarray(sw.mobility)
    p = make_swimmer(M, (0.0, sw.magnetic_moment_A_m2, 0.0), reference_viscosity_Pa_s=sw.viscosity_Pa_s,
                     net_weight_N=sw.net_weight_N)
    th = float(hold_inclination_rad(p, f_Hz))
    _, di = jax.jit(lambda a: steady_state_angles(M, sw.viscosity_Pa_s, sw.viscosity_Pa_s, sw.magnetic_moment_A_m2,
                                                  sw.net_weight_N, f_Hz, B0_T, a, dt_max_s=2e-3))(th)
    return float(di)


# ----------------------------------------------------------------------------- generator and parametrisation

def test_generator_agrees_with_core_plant():
    """The independent solve_ivp log equals the core rollout of the same swimmer to < 1 µm (same physics)."""
    from helixjax.identify import simulate_log

    sw = G.random_swimmer(np.random.default_rng(7))
    prog = G.design_for(sw, 3.0, 1)
    lg = G.swimmer_log(sw, prog, duration_s=3.0, noise_pos_m=0.0, noise_angle_rad=0.0, lost_fraction=0.0)
    p = make_swimmer(jnp.asarray(sw.mobility), (0.0, sw.magnetic_moment_A_m2, 0.0),
                     reference_viscosity_Pa_s=sw.viscosity_Pa_s, net_weight_N=sw.net_weight_N)
    ref = simulate_log(p, prog, duration_s=3.0, rate_Hz=30.0, field_rate_Hz=float(1 / np.median(np.diff(lg.field_t_s))),
                       noise_pos_m=0.0, noise_angle_rad=0.0, dt_max_s=5e-4)
    travel = np.ptp(lg.x_m) + np.ptp(lg.y_m) + np.ptp(lg.z_m)
    assert travel > 1e-3  # it moved
    for a, b in ((lg.x_m, ref.x_m), (lg.y_m, ref.y_m), (lg.z_m, ref.z_m)):
        assert np.max(np.abs(a - b)) < 1e-6
    assert np.max(np.abs(lg.theta_i_rad - ref.theta_i_rad)) < 1e-5


def test_generator_is_outside_the_preset_family():
    """Lever arms of both signs, c13 of both signs, step-out 2.5–10 Hz, mobility SPD."""
    sws = [G.random_swimmer(np.random.default_rng(s)) for s in range(12)]
    levers = np.array([s.lever_arm_m for s in sws])
    c13 = np.array([s.mobility[3, 5] for s in sws])
    assert (levers > 0).any() and (levers < 0).any()
    assert (c13 > 0).any() and (c13 < 0).any()
    for s in sws:
        assert 2.0 < s.f_so_Hz < 12.0
        d = np.sqrt(np.diag(s.mobility))
        assert np.linalg.eigvalsh(s.mobility / d[:, None] / d[None, :]).min() > 0


def test_parametrization_spd_identity_and_gradients():
    """θ = 0 is the start exactly; any θ gives an SPD mobility; gradients are finite."""
    sw = G.random_swimmer(np.random.default_rng(3))
    par = make_parametrization()
    base = base_model(sw.mobility, sw.viscosity_Pa_s)
    th0 = jnp.zeros(par.n)
    np.testing.assert_allclose(np.asarray(mobility_from_theta(par, th0, base)), sw.mobility, rtol=1e-12,
                               atol=1e-12 * np.abs(sw.mobility).max())
    rng = np.random.default_rng(0)
    for _ in range(20):
        th = jnp.asarray(rng.normal(0, 1.5, par.n))
        M = np.asarray(mobility_from_theta(par, th, base))
        np.testing.assert_allclose(M, M.T, rtol=1e-12, atol=1e-14 * np.abs(M).max())
        d = np.sqrt(np.diag(M))
        assert np.linalg.eigvalsh(M / d[:, None] / d[None, :]).min() > 0
    g = jax.grad(lambda t: jnp.sum(mobility_from_theta(par, t, base)[3:, 3:]) / sw.mobility[3, 3])(th0)
    assert np.all(np.isfinite(np.asarray(g))) and np.abs(np.asarray(g)).max() > 0
    # c22 (L₅₅) is not a coordinate: the torque m × B never excites it
    assert "logL_wy" not in par.names and "tracked_offset" in par.names


def test_transfer_and_lever_arm():
    """M_G = Eᵀ M_c E moves the reference point: D_G = D_c − [r]× C; lever_arm_x_m recovers r."""
    sw = G.random_swimmer(np.random.default_rng(5), near_diagonal=True)
    Mc = sw.mobility
    r = 3.2e-3
    MG = transfer(Mc, np.array([r, 0.0, 0.0]))
    S = np.array([[0, 0, 0], [0, 0, -r], [0, r, 0]])
    np.testing.assert_allclose(MG[:3, 3:], Mc[:3, 3:] - S @ Mc[3:, 3:], rtol=1e-10, atol=1e-10 * np.abs(MG[:3, 3:]).max())
    # the lever arm D23/c33 moves with the reference point exactly (D23 → D23 + r c33), whatever
    # the transverse anisotropy of C (the former (D23 − D32)/(2 c33) only to c22/c33 − 1)
    assert abs(lever_arm_x_m(MG) - r - lever_arm_x_m(Mc)) <= 1e-9 * r
    # and it is the loop's steering point with the sign flipped (magnet along y_B)
    p = make_swimmer(MG, [0.0, sw.magnetic_moment_A_m2, 0.0], reference_viscosity_Pa_s=sw.viscosity_Pa_s)
    assert float(centre_of_mobility_offset_m(p)) == pytest.approx(-lever_arm_x_m(MG), rel=1e-12)
    # and the generator's own lever arm (centre of mobility found independently)
    sw2 = G.random_swimmer(np.random.default_rng(6))
    assert abs(mobility_values(sw2.mobility)["lever_arm_m"] - sw2.lever_arm_m) < 0.1 * abs(sw2.lever_arm_m) + 1e-4


@pytest.fixture(scope="module")
def three():
    """The issue's three kinds: near-diagonal D; a lever arm of a few mm with c13 < 0; too heavy to hold altitude."""
    out = {}
    sw1 = G.random_swimmer(np.random.default_rng(11), near_diagonal=True)
    sw2 = G.random_swimmer(np.random.default_rng(21), lever_arm_m=3.5e-3)
    rng = np.random.default_rng(31)
    sw3 = None
    for _ in range(50):  # heavy: at the log's median frequency no inclination holds altitude
        cand = G.draw_swimmer(rng, weight_factor=8.0)
        if cand.min_hold_Hz > 0.8 * cand.f_so_Hz and 2 * math.pi * G.held_spin(cand.mobility, 0)[0] > 0.15e-3:
            sw3 = cand
            break
    assert sw3 is not None
    for name, sw, seed in (("diag", sw1, 1), ("lever", sw2, 2), ("heavy", sw3, 3)):
        prog = G.design_for(sw, DUR, seed)
        out[name] = (sw, G.swimmer_log(sw, prog, duration_s=DUR, rate_Hz=30.0, seed=seed, lost_fraction=0.05))
    return out


def test_starting_model_from_the_log(three):
    """Propulsion, sedimentation, steering and step-out estimated from the log alone."""
    sw, lg = three["lever"]
    est = initial_models([lg])[0].estimates
    k, apar, aper = G.held_spin(sw.mobility, sw.net_weight_N)
    assert abs(est["k_m_per_rad"] / k - 1) < 0.1
    if "a′_⊥ unresolved" in est["notes"]:  # a light swimmer: sedimentation below the noise, size-based guess
        assert 1 / 3 < est["a_perp"] / aper < 3
    else:
        assert abs(est["a_perp"] / aper - 1) < 0.3
    assert 0.3 < est["c_perp"] / sw.mobility[5, 5] < 2.0
    assert abs(est["c11"] / sw.mobility[3, 3] - 1) < 0.3
    assert np.sign(est["lever_arm_m"]) == np.sign(sw.lever_arm_m)


@pytest.mark.parametrize("kind", ["diag", "lever"])
def test_identifies_swimmer_from_default_start(kind, three, tmp_path):
    sw, lg = three[kind]
    write_log(tmp_path / "log", lg)
    out = tmp_path / "model.json"
    rc = main(["identify", str(tmp_path / "log"), "-o", str(out), "--no-progress"])
    obj = json.loads(out.read_text())
    assert rc == 0 and obj["fit"]["converged"] is True
    assert (tmp_path / "model_fit.png").is_file()
    M = sw.mobility
    for n, t in (("C11", M[3, 3]), ("C13", M[3, 5]), ("C33", M[5, 5])):
        v, s = obj["fit"]["values"][n], obj["std"][n]
        print(f"{kind} {n}: rel {(v - t) / t:+.3%}, {(v - t) / s:+.2f} σ")
        assert abs(v - t) <= 0.05 * abs(t), n
        assert abs(v - t) <= 3.5 * s, n
    f_op = obj["operating_frequency_Hz"]
    di_true = _true_delta_theta_i(sw, f_op, obj["fit"]["operating_B0_T"])
    print(f"{kind} δθi {obj['delta_theta_i_rad']:.4f} true {di_true:.4f}")
    assert abs(obj["delta_theta_i_rad"] - di_true) < math.radians(2.0)
    if kind == "lever":  # the lever arm is a fitted physical quantity
        la = obj["fit"]["values"]["lever_arm_m"]
        assert abs(la - sw.lever_arm_m) < 0.15 * abs(sw.lever_arm_m)


def test_too_heavy_to_hold_altitude_writes_null_angles(three, tmp_path):
    sw, lg = three["heavy"]
    write_log(tmp_path / "log", lg)
    out = tmp_path / "model.json"
    rc = main(["identify", str(tmp_path / "log"), "-o", str(out), "--no-progress"])
    obj = json.loads(out.read_text())
    assert obj["delta_theta_i_rad"] is None and obj["delta_theta_d_rad"] is None
    assert any("altitude hold" in w for w in obj["fit"]["warnings"])
    fmin = obj["fit"]["min_hold_frequency_Hz"]
    assert fmin is not None and fmin > obj["operating_frequency_Hz"]
    assert abs(fmin / sw.min_hold_Hz - 1) < 0.2
    M = sw.mobility
    assert abs(obj["fit"]["values"]["C11"] / M[3, 3] - 1) < 0.05 and rc in (0, 3)
    # the reader and the controller's model reader accept it
    from helixjax.control.io import params_from_model_file
    from helixjax.model_file import read_model

    m = read_model(out)
    assert m.delta_theta_i_rad is None
    base = make_swimmer(M, (0.0, 1.0, 0.0), reference_viscosity_Pa_s=1.0, net_weight_N=sw.net_weight_N)
    params, _ = params_from_model_file(out, base)
    np.testing.assert_allclose(np.asarray(params.mobility_ref)[3:, 3:], np.asarray(m.C))


# ----------------------------------------------------------------------------- bad input and failed fits

@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    sw = G.random_swimmer(np.random.default_rng(2))
    lg = G.swimmer_log(sw, G.design_for(sw, 4.0, 0), duration_s=4.0, seed=0)
    d = tmp_path_factory.mktemp("small") / "log"
    write_log(d, lg)
    return d


def _no_fit(monkeypatch):
    import helixjax.identify.api as api

    def boom(*a, **k):
        raise AssertionError("the fit started before the bad input was reported")

    monkeypatch.setattr(api, "fit_logs", boom)


@pytest.mark.parametrize("opts, needle", [
    (["--sigma-pos-m", "0"], "--sigma-pos-m"), (["--sigma-pos-m", "nan"], "--sigma-pos-m"),
    (["--sigma-angle-rad", "-1"], "--sigma-angle-rad"), (["--robust-k", "0"], "--robust-k"),
    (["--robust-k", "nan"], "--robust-k"), (["--max-iter", "-1"], "--max-iter"),
    (["--adam-steps", "-2"], "--adam-steps"), (["--window-s", "nan"], "--window-s")])
def test_bad_options_fail_before_the_fit(opts, needle, small_log, tmp_path, capsys, monkeypatch):
    _no_fit(monkeypatch)
    rc = main(["identify", str(small_log), "-o", str(tmp_path / "m.json"), "--no-progress"] + opts)
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err


def test_output_parent_is_a_file(small_log, tmp_path, capsys, monkeypatch):
    _no_fit(monkeypatch)
    (tmp_path / "afile").write_text("x")
    rc = main(["identify", str(small_log), "-o", str(tmp_path / "afile" / "model.json"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "-o/--output" in err and "is a file" in err, err


@pytest.mark.parametrize("case", ["noise_negative", "noise_string", "not_utf8", "huge_weight"])
def test_bad_meta(case, small_log, tmp_path, capsys):
    import shutil

    d = tmp_path / "log"
    shutil.copytree(small_log, d)
    meta = json.loads((d / "meta.json").read_text())
    if case == "noise_negative":
        meta["tracking_noise_position_m"] = -5e-5
    elif case == "noise_string":
        meta["tracking_noise_angle_rad"] = "1 deg"
    elif case == "huge_weight":
        meta["net_weight_N"] = 1e9
    (d / "meta.json").write_text(json.dumps(meta))
    if case == "not_utf8":
        raw = (d / "frames.csv").read_bytes()
        (d / "frames.csv").write_bytes(raw[:200] + "é".encode("latin-1") + raw[200:])
    out = tmp_path / "m.json"
    rc = main(["identify", str(d), "-o", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists() and len(err.strip().splitlines()) == 1, err
    expect = {"noise_negative": "tracking_noise_position_m", "noise_string": "tracking_noise_angle_rad",
              "not_utf8": "frames.csv", "huge_weight": "net_weight_N"}[case]
    assert expect in err and str(d) in err, err


def test_no_window_names_the_log(small_log, tmp_path, capsys):
    rc = main(["identify", str(small_log), "-o", str(tmp_path / "m.json"), "--no-progress", "--window-s", "0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and str(small_log) in err and "5 valid frames" in err, err


def test_same_log_twice_warns_and_failed_fit_is_written(small_log, tmp_path, capsys):
    """The same folder twice is warned about; a fit whose residuals are 10× the stated tracking noise
    (the log has 50 µm, the option says 5 µm) still writes model.json with fit.converged false,
    exits 3 and says why."""
    out = tmp_path / "m.json"
    rc = main(["identify", str(small_log), str(small_log), "-o", str(out), "--no-progress", "--sigma-pos-m", "5e-6"])
    err = capsys.readouterr().err
    assert "given twice" in err
    obj = json.loads(out.read_text())
    assert rc == 3 and obj["fit"]["converged"] is False and "did not converge" in err
    assert any("did not converge" in w and "position residuals" in w for w in obj["fit"]["warnings"])
    assert (tmp_path / "m_fit.png").is_file()
    # no start converged, so every distinct data-driven start was tried (duplicates once) and the best is named
    from helixjax.identify.api import starts_for
    from helixjax.logs import read_log

    n_distinct = len(starts_for([read_log(small_log)] * 2, FitConfig(progress=False)))  # the folder given twice
    tried = obj["fit"]["starts_tried"]
    assert len(tried) == n_distinct and not any(t["converged"] for t in tried)
    assert len({t["start"] for t in tried}) == len(tried)
    assert obj["fit"]["start"] == min(tried, key=lambda t: t["score"])["start"]


def test_convergence_verdict():
    """Runaway (a factor 100 in a mobility coordinate; 20 propulsion lengths for the offset), the
    iteration limit and residuals above the stated noise each fail the verdict, with the reason."""
    from helixjax.identify.convergence import verdict

    names = ["logL_wx", "tracked_offset"]
    sig = (50e-6, 0.0175)
    assert verdict(names, [0.5, -4.8], [0, 0], 10.0, "tol", sig, sig).converged
    v = verdict(names, [5.0, 0.0], [0, 0], 10.0, "tol", sig, sig)
    assert not v.converged and "logL_wx moved +5" in v.message
    assert not verdict(names, [0.0, 25.0], [0, 0], 10.0, "tol", sig, sig).converged
    assert "iteration limit" in verdict(names, [0, 0], [0, 0], 10.0, "max_iter", sig, sig).message
    v = verdict(names, [0, 0], [0, 0], 10.0, "tol", (4 * sig[0], sig[1]), sig)
    assert not v.converged and "position residuals" in v.message
    # noise not stated (default σ): large residuals alone do not fail it
    assert verdict(names, [0, 0], [0, 0], 10.0, "tol", (4 * sig[0], sig[1]), (None, None)).converged
    assert not verdict(names, [np.nan, 0], [0, 0], 10.0, "tol", sig, sig).converged
