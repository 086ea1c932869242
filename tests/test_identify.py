"""helixjax identify: recovery, robustness, gradient, coverage, hand-written log, bad input.

Shapes are shared on purpose so the compiled fit is reused: the 60 s logs (60 windows)
share one compilation, the 10 s logs (coverage study, hand-written log) another.
"""

import dataclasses
import json
import math
import time

import numpy as np
import pytest
import jax
import jax.numpy as jnp

from helixjax.cli import main
from helixjax.logs import read_log, write_log
from helixjax.presets import preset
from helixjax.identify import FitConfig, design_excitation, fit_logs, fit_windows_batch, simulate_log
from helixjax.identify import fit as F
from helixjax.identify.api import prepare
from helixjax.identify.parametrization import mobility_values, perturbed_mobility

EXCITED = ("C11", "C13", "C33", "D11", "A11", "A22_A33")


def _truth():
    """shm preset with C ×1.2 (c13 ×1.8), propulsion D ×0.9, A11 ×1.1, A22 = A33 ×0.95."""
    p, info = preset("shm")
    M = perturbed_mobility(p.mobility_ref, info.reference_viscosity_Pa_s, C_scale=1.2, c13_scale=1.8, D_scale=0.9,
                           A11_scale=1.1, Aperp_scale=0.95)
    return p._replace(mobility_ref=jnp.asarray(M)), info, M


def _true_values(M):
    return {k: v for k, v in mobility_values(M).items() if k in EXCITED}


@pytest.fixture(scope="module")
def truth():
    return _truth()


@pytest.fixture(scope="module")
def program60(truth):
    p, info, _ = truth
    return design_excitation(preset("shm")[0], B0_T=info.B0_T, duration_s=60.0, seed=1)


@pytest.fixture(scope="module")
def program10(truth):
    p, info, _ = truth
    return design_excitation(preset("shm")[0], B0_T=info.B0_T, duration_s=10.0, seed=2)


def test_recovery_60s(truth, program60, tmp_path):
    p, info, M = truth
    lg = simulate_log(p, program60, duration_s=60.0, rate_Hz=30.0, seed=3)
    write_log(tmp_path / "log", lg)
    t0 = time.perf_counter()
    res = fit_logs([tmp_path / "log"], FitConfig(progress=False))
    wall = time.perf_counter() - t0
    print(f"\nfit of one 60 s, 30 Hz log: {wall:.1f} s wall (compilation included)")
    tv = _true_values(M)
    for n in EXCITED:
        v, s = res.values[n], res.std[n]
        assert s is not None and n in res.excited, n
        print(f"  {n}: rel err {(v - tv[n]) / tv[n]:+.2e}, {(v - tv[n]) / s:+.2f} σ")
        assert abs(v - tv[n]) <= 0.03 * abs(tv[n]), n
        assert abs(v - tv[n]) <= 3.0 * s, n
    # c22 is not excited by a magnetic torque: no std and a warning
    assert res.std["C22"] is None and any("C22" in w for w in res.warnings)
    assert res.quality["converged"] and res.model.fit["converged"]
    # compensation angles: finite, with standard errors, in the model file
    assert res.std["delta_theta_i_rad"] is not None and 0.2 < res.values["delta_theta_i_rad"] < 1.4
    m = res.model
    assert m.fit["n_windows"] == 60 and m.fit["outliers_flagged"] == 0
    assert "C11" in m.fitted and m.std["C11"] > 0
    assert abs(m.operating_frequency_Hz - 0.6 * info.step_out_Hz) < 0.35 * info.step_out_Hz


def test_lost_frames_and_outliers(truth, program60):
    p, info, M = truth
    lg = simulate_log(p, program60, duration_s=60.0, rate_Hz=30.0, seed=4, lost_fraction=0.10, outlier_fraction=0.01)
    res = fit_logs([lg], FitConfig(progress=False, compensation=False))
    tv = _true_values(M)
    for n in EXCITED:
        assert abs(res.values[n] - tv[n]) <= 0.05 * abs(tv[n]), (n, res.values[n], tv[n])
    n_out = len(lg.meta["outlier_frames"])
    assert res.quality["outliers_flagged"] >= 0.8 * n_out


def test_coverage_20_seeds(truth, program10):
    """20 noise seeds of 10 s logs (short logs so the study fits the test budget)."""
    p, info, M = truth
    tv = _true_values(M)
    hits = {n: 0 for n in EXCITED}
    cfg = FitConfig(progress=False, compensation=False, n_adam=0, max_iter=12, refine_iter=4)
    for seed in range(20):
        lg = simulate_log(p, program10, duration_s=10.0, rate_Hz=30.0, seed=100 + seed)
        res = fit_logs([lg], cfg)
        for n in EXCITED:
            if abs(res.values[n] - tv[n]) <= 1.96 * res.std[n]:
                hits[n] += 1
    print("\n95 % interval coverage over 20 seeds:", hits)
    for n in EXCITED:
        assert hits[n] >= 18, (n, hits[n])


def test_batched_fit_equals_single_fits(truth, program10):
    """fit_windows_batch (normal equations vmapped over logs) == fit_logs on each log."""
    import jax

    from helixjax.model_file import model_from_mobility

    p, info, M = truth
    cfg = FitConfig(progress=False, compensation=False, max_iter=20, refine_iter=10, loss_tol=1e-9)
    logs = [simulate_log(p, program10, duration_s=10.0, rate_Hz=30.0, seed=s) for s in (31, 32)]
    # one start for all (the batch has one θ0): the first log's data-driven start, given as --init
    _, par0, base0, *_ = prepare([logs[0]], cfg)
    from helixjax.identify.parametrization import mobility_from_theta
    init = model_from_mobility(np.asarray(mobility_from_theta(par0, jnp.zeros(par0.n), base0)),
                               reference_viscosity_Pa_s=float(base0.reference_viscosity_Pa_s),
                               magnetic_moment_A_m2=float(logs[0].meta["magnetic_moment_A_m2"]), operating_frequency_Hz=1.0)
    import dataclasses
    cfg = dataclasses.replace(cfg, init=init)
    singles = [fit_logs([lg], cfg) for lg in logs]
    preps = [prepare([lg], cfg) for lg in logs]
    _, par, base, _, spec, th0, Z0, _ = preps[0]
    datas = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[pp[3] for pp in preps])
    th_b, std_b, ident, _ = fit_windows_batch(datas, par, base, spec, th0, Z0, cfg)
    for b, res in enumerate(singles):
        std1 = np.sqrt(np.diag(res.theta_cov))
        ok = ident & np.isfinite(std1)
        assert ok.sum() >= 6
        np.testing.assert_allclose(th_b[b][ok], res.theta[ok], rtol=0, atol=1e-2 * float(np.min(std1[ok])) + 1e-12)
        np.testing.assert_allclose(std_b[b][ok], std1[ok], rtol=1e-4)
    assert not np.allclose(th_b[0], th_b[1])  # two different noise draws, two different fits


def test_gradient_matches_finite_differences(truth, program10):
    """∇L = Jᵀ W r (what LM uses) against central differences of L; the fit's central-difference
    Jacobian against the forward-mode (autodiff) one."""
    p, info, M = truth
    lg = simulate_log(p, program10, duration_s=10.0, rate_Hz=30.0, seed=7)
    logs, par, base, data, spec, th, Z, _ = prepare([lg], FitConfig())
    th = th + 0.02 * jnp.arange(1, th.shape[0] + 1) / th.shape[0]
    fw = data.mask
    ne = F.normal_jit(par, spec, th, Z, data, base, fw, 3.0, "huber")
    gg, gz = ne.gg, ne.gz
    assert abs(float(ne.cost) - float(F.cost_jit(par, spec, 3.0, "huber", th, Z, data, base, fw))) <= 1e-9 * float(ne.cost)
    for i in (0, 1, 2, par.index("L_vx_wx"), par.index("logL_vx"), par.index("L_vy_wz"), par.index("tracked_offset")):
        h = 1e-6
        e = jnp.zeros_like(th).at[i].set(h)
        fd = (F.cost_jit(par, spec, 3.0, "huber", th + e, Z, data, base, fw)
              - F.cost_jit(par, spec, 3.0, "huber", th - e, Z, data, base, fw)) / (2 * h)
        assert float(jnp.abs(gg[i] - fd)) <= 1e-5 * max(1.0, float(jnp.abs(fd))), (i, gg[i], fd)
    # nuisance gradient (window 0, each component)
    for c in range(6):
        h = 1e-6
        e = jnp.zeros_like(Z).at[c, 0].set(h)
        fd = (F.cost_jit(par, spec, 3.0, "huber", th, Z + e, data, base, fw)
              - F.cost_jit(par, spec, 3.0, "huber", th, Z - e, data, base, fw)) / (2 * h)
        assert float(jnp.abs(gz[c, 0] - fd)) <= 1e-5 * max(1.0, float(jnp.abs(fd))), (c, gz[c, 0], fd)
    # the Jacobian itself: central differences (the fit's) = forward-mode jvp, each coordinate's
    # column to 1e-7 of its largest entry (FD error O(h²) + O(ε|r|/h) at h = 1e-5)
    jc = jax.jit(lambda t, z: F.jacobian_central(par, spec, t, z, data, base))(th, Z)
    jf = jax.jit(lambda t, z: F.jacobian(par, spec, t, z, data, base))(th, Z)
    np.testing.assert_allclose(np.asarray(jc[0]), np.asarray(jf[0]), rtol=0, atol=1e-9 * float(np.abs(jf[0]).max()))
    for a, b in ((jc[2], jf[2]), (jc[3], jf[3])):
        a, b = np.asarray(a), np.asarray(b)
        scale = np.abs(b).reshape(b.shape[0], -1).max(axis=1)
        assert np.all(scale > 0)
        err = np.abs(a - b).reshape(b.shape[0], -1).max(axis=1) / scale
        assert err.max() < 1e-7, err


def test_hand_written_log_is_read_and_fitted(truth, program10, tmp_path):
    """A log typed as literal text (no write_log), DESIGN.md §4 to the letter."""
    p, info, M = truth
    sim = simulate_log(p, program10, duration_s=10.0, rate_Hz=30.0, seed=11)
    d = tmp_path / "hand"
    d.mkdir()
    (d / "meta.json").write_text(
        '{"format": "helixjax-log", "version": 1, "viscosity_Pa_s": %r, "magnetic_moment_A_m2": %r, '
        '"net_weight_N": %r, "camera_rate_Hz": 30.0, "notes": "typed by hand"}\n'
        % (float(sim.meta["viscosity_Pa_s"]), float(sim.meta["magnetic_moment_A_m2"]), float(sim.meta["net_weight_N"])))
    lines = ["t_s,x_m,y_m,z_m,theta_d_rad,theta_i_rad,valid"]
    for i in range(sim.n_frames):
        if i == 5:  # one lost frame, its cells empty
            lines.append(f"{sim.t_s[i]:.6f},,,,,,0")
            continue
        lines.append(f"{sim.t_s[i]:.6f},{sim.x_m[i]:.7e},{sim.y_m[i]:.7e},{sim.z_m[i]:.7e},"
                     f"{sim.theta_d_rad[i]:.6f},{sim.theta_i_rad[i]:.6f},1")
    (d / "frames.csv").write_text("\n".join(lines) + "\n")
    g = ["t_s,Bx_T,By_T,Bz_T"] + [f"{t:.6f},{b[0]:.6e},{b[1]:.6e},{b[2]:.6e}" for t, b in zip(sim.field_t_s, sim.field_B_T)]
    (d / "field.csv").write_text("\n".join(g) + "\n")
    lg = read_log(d)
    assert lg.n_frames == sim.n_frames and not lg.valid[5]
    out = tmp_path / "model.json"
    rc = main(["identify", str(d), "-o", str(out), "--no-progress", "--max-iter", "12", "--adam-steps", "0"])
    assert rc == 0 and out.is_file()
    obj = json.loads(out.read_text())
    assert obj["format"] == "helixjax-model" and "C11" in obj["fitted"]
    assert abs(obj["mobility"]["C"][0][0] - M[3, 3]) < 0.05 * M[3, 3]


# ----------------------------------------------------------------------------- bad input

@pytest.fixture(scope="module")
def small_log():
    p, info = preset("shm")
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=3.0, seed=0)
    return simulate_log(p, prog, duration_s=3.0, rate_Hz=30.0, seed=0)


def _edit(folder, fname, fn):
    path = folder / fname
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _cell(lines, row, col, value):
    cells = lines[row].split(",")
    cells[col] = value
    lines[row] = ",".join(cells)
    return lines


BAD = {
    "missing_file": lambda d: (d / "field.csv").unlink(),
    "missing_column": lambda d: _edit(d, "frames.csv", lambda L: [",".join(x.split(",")[:3] + x.split(",")[4:]) for x in L]),
    "non_monotonic": lambda d: _edit(d, "frames.csv", lambda L: L[:5] + [L[6], L[5]] + L[7:]),
    "duplicate_time": lambda d: _edit(d, "frames.csv", lambda L: _cell(L, 6, 0, L[5].split(",")[0])),
    "nan_row": lambda d: _edit(d, "frames.csv", lambda L: _cell(L, 4, 1, "nan")),
    "positions_mm": lambda d: _edit(d, "frames.csv", lambda L: [L[0]] + [",".join([x.split(",")[0]] + [repr(float(c) * 1000 + 2000) for c in x.split(",")[1:4]] + x.split(",")[4:]) for x in L[1:]]),
    "angles_deg": lambda d: _edit(d, "frames.csv", lambda L: [L[0]] + [",".join(x.split(",")[:4] + [repr(math.degrees(float(c)) + 200) for c in x.split(",")[4:6]] + x.split(",")[6:]) for x in L[1:]]),
    "field_short": lambda d: _edit(d, "field.csv", lambda L: L[: len(L) // 2]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_without_model(case, small_log, tmp_path, capsys):
    lg = write_log(tmp_path / "good", small_log)
    BAD[case](lg.path)
    out = tmp_path / "model.json"
    rc = main(["identify", str(lg.path), "-o", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert "error" in err and str(lg.path) in err, err


def test_missing_log_folder(tmp_path, capsys):
    rc = main(["identify", str(tmp_path / "nope"), "-o", str(tmp_path / "m.json")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_past_step_out_whole_log_is_refused(tmp_path, capsys):
    from helixjax.fields import field_table

    p, info = preset("shm")
    f = 1.6 * info.step_out_Hz
    prog = field_table([0.0, 12.0], [f, f], [info.B0_T, info.B0_T], (1.0, 0.0, 0.0))
    lg = simulate_log(p, prog, duration_s=6.0, rate_Hz=30.0, field_rate_Hz=40 * f, seed=0)
    write_log(tmp_path / "so", lg)
    out = tmp_path / "model.json"
    # default start (estimated from the log): a log past step-out shows no steering response
    rc = main(["identify", str(tmp_path / "so"), "-o", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists() and "step-out" in err, err
    # with a model (--init), the check against its step-out frequency
    from helixjax.model_file import model_from_mobility, write_model
    write_model(tmp_path / "init.json", model_from_mobility(p.mobility_ref, reference_viscosity_Pa_s=info.reference_viscosity_Pa_s,
                                                            magnetic_moment_A_m2=info.magnetic_moment_A_m2,
                                                            operating_frequency_Hz=info.operating_frequency_Hz))
    rc = main(["identify", str(tmp_path / "so"), "-o", str(out), "--no-progress", "--init", str(tmp_path / "init.json")])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists() and "step-out" in err, err


def test_numpy_axes_match_rotations():
    """windows.axes_at_zero_roll (numpy, for the roll references) == rotations.body_axes."""
    from helixjax.identify.windows import axes_at_zero_roll
    from helixjax.rotations import body_axes, quat_from_angles

    rng = np.random.default_rng(0)
    td, ti = rng.uniform(-np.pi, np.pi, 7), rng.uniform(-1.5, 1.5, 7)
    ref = body_axes(quat_from_angles(jnp.asarray(td), jnp.asarray(ti), jnp.zeros(7)))
    for a, b in zip(axes_at_zero_roll(td, ti), ref):
        np.testing.assert_allclose(a, np.asarray(b).T, atol=1e-13)


def test_tail_first_along_the_tracked_axis_is_synchronous_and_warned():
    """check_follows_field judges the propulsion along the tracked axis with the sign the field's
    rotation axis gives it: the log with its tracked axis reversed throughout (head and tail
    swapped: θd + π, −θi) is refused with an error naming the axis, not as "past step-out" — unless
    the log's thermal diffusion can turn the swimmer round within a window; reversed for part of
    the log (a swimmer that turned round) it is synchronous — warned; a log past step-out is still
    refused."""
    import warnings
    from helixjax.identify import check_follows_field
    from helixjax.swimmer import BOLTZMANN_J_PER_K

    p, info = preset("shm")
    prog = design_excitation(p, B0_T=info.B0_T, duration_s=6.0, seed=0)
    lg = simulate_log(p, prog, duration_s=6.0, rate_Hz=30.0, seed=1)
    M, mu = np.asarray(p.mobility_ref), info.reference_viscosity_Pa_s
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the log as tracked: no warning
        check_follows_field(lg, M, mu)
    rev = dataclasses.replace(lg, theta_d_rad=np.arctan2(np.sin(lg.theta_d_rad + np.pi), np.cos(lg.theta_d_rad + np.pi)),
                              theta_i_rad=-lg.theta_i_rad)
    with pytest.raises(ValueError, match=r"reversed: the tracked axis points against .* reverse it"):
        check_follows_field(rev, M, mu, name="reversed")
    # the same log with a thermal rotational diffusion of ~1 rad per 1 s window (meta.json
    # temperature_K): a swimmer may turn round before the first window ends — warned, not refused
    T_flip = 1.0 / (2 * BOLTZMANN_J_PER_K * float(np.max(np.diag(M)[4:])))
    hot = dataclasses.replace(rev, meta={**rev.meta, "temperature_K": T_flip})
    with pytest.warns(UserWarning, match=r"in 6 of 6 1 s windows: the swimmer turned round"):
        check_follows_field(hot, M, mu, name="hot")
    # reversed from 2 s on (the swimmer turned round, or the tracker swapped there): warned, fitted
    late = lg.t_s >= 2.0
    part = dataclasses.replace(lg, theta_d_rad=np.where(late, rev.theta_d_rad, lg.theta_d_rad),
                               theta_i_rad=np.where(late, rev.theta_i_rad, lg.theta_i_rad))
    with pytest.warns(UserWarning, match=r"in 4 of 6 1 s windows: the swimmer turned round"):
        check_follows_field(part, M, mu, name="part")
    for bad in ("hot", -1.0):  # meta.json temperature_K: a clear error naming the log and the key
        with pytest.raises(ValueError, match=r"bad/meta.json, key 'temperature_K'"):
            check_follows_field(dataclasses.replace(lg, meta={**lg.meta, "temperature_K": bad}), M, mu, name="bad")
    from helixjax.fields import field_table
    f = 1.6 * info.step_out_Hz
    so = simulate_log(p, field_table([0.0, 12.0], [f, f], [info.B0_T, info.B0_T], (1.0, 0.0, 0.0)), duration_s=6.0,
                      rate_Hz=30.0, field_rate_Hz=40 * f, seed=0)
    with pytest.raises(ValueError, match="step-out"):
        check_follows_field(so, M, mu)
