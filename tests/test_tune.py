"""Gain tuning (control/tune/): gradient vs finite differences on the smooth surrogate,
the (ωn, ζ) parametrisation (T1) and the climb bound (T2)–(T3) against the second-order
error dynamics of Proposition 4.1, a short run lowers the training objective, the validated
result does not raise the late-time RMS over the start, bad inputs fail before compiling,
gains.json round trip through control.io and `follow`.

Kept small (2 scenarios, 0.6 s training horizon, 1 s evaluation) — one gradient compile
shared by the tests (Tuner cache), the paper synthesis (smaller program than the
model-based one).
"""

import json
import math
import time

import numpy as np
import pytest

jax = pytest.importorskip("jax")
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from helixjax.control import tune as T  # noqa: E402
from helixjax.control.law import Gains  # noqa: E402

SMALL = T.DEFAULTS._replace(synthesis="paper", batch=2, horizon_s=0.6, steps=3, heldout_chunks=1, lr=0.2,
                            validate_horizon_s=1.0)


@pytest.fixture(scope="module")
def setup_small():
    path, fp0, tp, info = T.setup(SMALL)
    tuner = T.get_tuner(SMALL, None, (path, fp0, info))
    scen = T.make_scenarios(path, fp0, tp, info, SMALL.batch, 3, SMALL)
    return tuner, T.theta_from_params(fp0, SMALL), scen


def test_gradient_matches_central_differences(setup_small):
    tuner, th0, scen = setup_small
    assert T.theta_names(SMALL)[-1] == "log_lam"  # λ is tuned with the paper synthesis
    J0, _, g = tuner.loss_and_grad(th0, scen)
    g = np.asarray(g)
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    h = 1e-4
    for i in (0, 3, 4):  # log ωn1, logit ζ2, log λ
        e = np.zeros_like(th0)
        e[i] = h
        Jp = float(tuner.loss_and_grad(th0 + e, scen)[0])
        Jm = float(tuner.loss_and_grad(th0 - e, scen)[0])
        fd = (Jp - Jm) / (2 * h)
        assert abs(fd - g[i]) <= 1e-3 * np.max(np.abs(g)) + 2e-3 * abs(fd), (i, fd, g[i])


def test_batched_and_single_tangent_gradients_agree(setup_small):
    # the batched-tangent forward mode (one program) equals one jvp per direction
    tuner, th0, scen = setup_small
    _, _, g = tuner.loss_and_grad(th0, scen)
    eye = np.eye(th0.shape[0])
    single = [float(tuner._jvp(th0, eye[i], scen.state0, scen.plant, scen.key)[2]) for i in range(th0.shape[0])]
    np.testing.assert_allclose(np.asarray(g), single, rtol=1e-9, atol=1e-12)


def test_zeta_parametrisation_round_trip_and_box():
    s = SMALL
    rng = np.random.default_rng(0)
    lo, hi = s.zeta_box
    for _ in range(20):
        th = np.concatenate([rng.normal(5.5, 1.0, 1), rng.normal(0, 3, 1), rng.normal(5.5, 1.0, 1), rng.normal(0, 3, 1),
                             rng.normal(0, 1, 1)])
        phi = T.log_gains_from_theta(th, s)
        kd1, kt1, kd2, kt2 = np.exp(phi[:4])
        g = T.gains_summary(phi, s)
        assert lo < g["zeta1"] < hi and lo < g["zeta2"] < hi
        assert g["wn1_per_m"] == pytest.approx(math.exp(th[0]), rel=1e-12)  # kd = ωn²
        assert kt2 == pytest.approx(2 * g["zeta2"] * math.sqrt(kd2), rel=1e-12)  # kt = 2ζωn
        np.testing.assert_allclose(T.theta_from_log_gains(phi, s), th, rtol=1e-9, atol=1e-9)
    # extreme logits stay in the box; the defaults (ζ = 1) map to a finite θ
    phi = T.log_gains_from_theta(np.array([5.0, 40.0, 5.0, -40.0, 0.0]), s)
    g = T.gains_summary(phi, s)
    assert lo - 1e-12 <= g["zeta2"] < g["zeta1"] <= hi + 1e-12
    th0 = T.theta_from_log_gains(np.log([62500.0, 500.0, 62500.0, 500.0, 1.0]), s)
    assert np.all(np.isfinite(th0)) and th0[0] == pytest.approx(math.log(250.0))


@pytest.mark.parametrize("zeta", [0.3, 0.7, 1.0, 1.0 + 1e-7, 1.5, 2.0])
def test_peak_slope_factor_matches_second_order_dynamics(zeta):
    # z'' + 2ζωn z' + ωn² z = 0 (Prop. 4.1 in arc length), z(0) = z0, z'(0) = 0: max |z'| = z0 ωn g(ζ)  (T2)
    wn, z0 = 250.0, 5e-3
    h = 1e-3 / wn
    y = np.array([z0, 0.0])

    def f(y):
        return np.array([y[1], -2 * zeta * wn * y[1] - wn**2 * y[0]])

    peak = 0.0
    for _ in range(int(12 / (wn * h))):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        peak = max(peak, abs(y[1]))
    assert peak / (z0 * wn) == pytest.approx(T.peak_slope_factor(zeta), rel=1e-4)


def test_projection_keeps_climb_bound_and_boxes(setup_small):
    tuner, th0, _ = setup_small
    s = SMALL
    # a swimmer holding its axis at 1.1 rad: the climb bound binds (and the start exceeds it)
    cb0 = tuner.climb
    kd2, kt2 = 62500.0, 500.0
    start = cb0.z_max_m * math.sqrt(kd2) * T.peak_slope_factor(kt2 / (2 * math.sqrt(kd2)))
    margin = 0.5 * math.pi - 1.1 - cb0.path_inclination_rad - s.climb_margin_rad
    cb = cb0._replace(margin_rad=margin, hold_inclination_rad=1.1, start_slope=start,
                      max_slope=max(math.tan(margin), start))
    assert cb.max_slope == pytest.approx(start)  # beyond (T3): never more aggressive than the start
    assert cb0.max_slope == pytest.approx(math.tan(cb0.margin_rad)) and cb0.max_slope > cb0.start_slope
    rng = np.random.default_rng(1)
    for bound in (cb0, cb):
        for _ in range(20):
            th = th0 + rng.normal(0, 2.0, th0.shape)
            p = T.project_theta(th, th0, s, bound)
            g = T.gains_summary(T.log_gains_from_theta(p, s), s, bound)
            assert g["climb_ratio"] <= 1 + 1e-9
            assert abs(p[0] - th0[0]) <= 0.5 * s.log_box + 1e-12 and abs(p[2] - th0[2]) <= 0.5 * s.log_box + 1e-12
            assert abs(p[4] - th0[4]) <= s.log_box + 1e-12


def test_short_tuning_reduces_objective(setup_small):
    tuner, th0, scen = setup_small
    best, hist = T.tune(tuner, th0, scen, progress=False)
    assert len(hist) == SMALL.steps
    J = [h["J"] for h in hist]
    assert all(math.isfinite(x) for x in J) and all(h["finite"] for h in hist)
    assert min(J[1:]) < J[0]
    assert np.all(np.abs(best[[0, 2]] - th0[[0, 2]]) <= 0.5 * SMALL.log_box + 1e-12)
    lo, hi = SMALL.zeta_box
    assert all(lo < z < hi for h in hist for z in h["zeta"])


@pytest.mark.parametrize("kw, match", [
    (dict(batch=0), "empty"),
    (dict(steps=0), "steps"),
    (dict(horizon_s=-1.0), "horizon_s"),
    (dict(horizon_s=1e6, validate_horizon_s=1e6), "GiB"),
    (dict(validate_horizon_s=0.3), "validate_horizon_s"),
    (dict(zeta_box=(1.2, 0.7)), "zeta_box"),
    (dict(synthesis="bogus"), "synthesis"),
])
def test_bad_settings_fail_fast(kw, match):
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=match):
        T.run_tune(SMALL._replace(**kw), out=None, progress=False)
    assert time.perf_counter() - t0 < 5.0  # before any compilation


@pytest.mark.parametrize("gains, match", [
    (Gains(kd1_per_m2=-1.0), "initial gain"), (Gains(kt2_per_m=float("nan")), "initial gain"),
    (Gains(kd2_per_m2=0.0), "initial gain"), (Gains(lam_T_s_per_rad=float("inf")), "initial gain"),
    (Gains(kt2_per_m=100.0), "damping ratio ζ2"),  # ζ2 = 0.2, outside the box
])
def test_bad_initial_gains_fail_fast(gains, match):
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=match):
        T.run_tune(SMALL, out=None, gains=gains, progress=False)
    assert time.perf_counter() - t0 < 5.0


def test_memory_estimate_checkpoint_bounded():
    # 10^4 physics steps (20 s at 2 ms) of a batch of 8 fit with checkpointing, and the
    # estimate without it is far larger
    with_ck = T.estimate_grad_bytes(500, 20, 8, checkpoint=True)
    without = T.estimate_grad_bytes(500, 20, 8, checkpoint=False)
    assert with_ck < 2**30 < without * 2
    assert without > 10 * with_ck


def test_empty_scenario_set():
    with pytest.raises(ValueError, match="empty"):
        T.make_scenarios(None, None, None, None, 0, 0)


def test_gains_json_round_trip_validated_and_follow(setup_small, tmp_path):
    from helixjax.control.follow import run_follow
    from helixjax.control.io import read_gains

    tuner, _, _ = setup_small
    out = tmp_path / "gains.json"
    rec = T.run_tune(SMALL._replace(steps=2), out=str(out), progress=False)
    d = json.loads(out.read_text())
    h = d["heldout"]
    for k in ("default_rms_m", "tuned_rms_m", "random_search_rms_m"):
        assert math.isfinite(h[k]) and 0 < h[k] < 0.02
    assert h["rollouts"] == 2 * SMALL.batch and d["seed"] == SMALL.seed
    # the safety net: the kept gains do not raise the late-time RMS over the start on the
    # validation sets (training scenarios and worst-case starts), checked independently here
    path, fp0, tp, info = T.setup(SMALL)
    sets = {"training": T.make_scenarios(path, fp0, tp, info, SMALL.batch, SMALL.seed, SMALL),
            "stress": T.make_stress_scenarios(path, fp0, tp, info, SMALL.batch, SMALL.seed + 20_011, SMALL)}
    phi_t, phi0 = np.asarray(d["log_gains_tuned"]), np.asarray(d["log_gains_default"])
    for sc in sets.values():
        late_t = math.sqrt(float(np.mean(tuner.evaluate_shared_log_gains(phi_t, sc)["ms_late"])))
        late_0 = math.sqrt(float(np.mean(tuner.evaluate_shared_log_gains(phi0, sc)["ms_late"])))
        assert late_t <= late_0 * (1 + 1e-12)
    g = read_gains(str(out))
    assert g == rec["gains"]
    assert g.lam_T_s_per_rad is not None and g.lam_T_s_per_rad > 0
    lo, hi = SMALL.zeta_box
    assert lo < d["damping"]["tuned"]["zeta2"] < hi and d["damping"]["tuned"]["climb_ratio"] <= 1 + 1e-9
    s, _ = run_follow("line", batch=1, gains_file=str(out), duration_s=0.2, write=False, progress=False)
    assert s["gains"]["kd1_per_m2"] == pytest.approx(g.kd1_per_m2)
    assert s["lam_T_s_per_rad"] == pytest.approx(g.lam_T_s_per_rad)


def test_progress_length_reads_at_the_swimmer_s_scale():
    """The tune bar's RMS in mm for the paper's swimmer and in µm for a micro swimmer (it read 0.000 mm)."""
    from helixjax.control.tune.search import _length_str

    assert _length_str(1.34e-4) == "0.134 mm" and _length_str(2.3e-3) == "2.300 mm"
    assert _length_str(1.2e-6) == "1.20 µm" and _length_str(9.9e-5) == "99.00 µm"


def test_theta_tangent_anchor_keeps_the_state_to_the_bit():
    # the tuner ties the initial state to θ (so the loop's scan is traced once under jvp/vmap):
    # values, signed zeros and dtypes unchanged, its derivative in θ exactly zero
    from helixjax.control.tune.objective import _carry_theta_tangent
    from helixjax.plant import PlantState

    st = PlantState(jnp.asarray([[-0.0, 0.0], [1e-300, -2.5], [np.inf, 3.0]]),
                    jnp.asarray([[1.0, -0.0], [0.0, 0.5], [-0.0, 0.5], [0.0, 0.7]], dtype=jnp.float32))
    for th in (jnp.asarray([-1.5, 2.0]), jnp.asarray([0.0, 1.0]), jnp.asarray([-0.0, 1.0])):
        out = _carry_theta_tangent(st, th)
        for a, b in zip(out, st):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            np.testing.assert_array_equal(np.signbit(np.asarray(a)), np.signbit(np.asarray(b)))
        _, tan = jax.jvp(lambda t: _carry_theta_tangent(st, t), (th,), (jnp.ones(2),))
        assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in tan)
