"""Compensation angles δθi, δθd of a model at an operating frequency (its steady state).

The paper's δθi, δθd (eq. 6, §5.6) are the angles between the helix axis and the total
velocity: δθi in the vertical plane (velocity below the axis: > 0), δθd in the horizontal
plane (velocity to the right of the axis seen from above: > 0) — the convention of
:func:`helixjax.heading.disturbance_direction`.  They are derived from the *fitted model*
by simulating its steady state with the core's rollout:

1. field rotating at the operating frequency f (the median field frequency of the logs)
   with the logs' median amplitude B0, about an axis at yaw 0 and inclination θ_h, the
   hold inclination of the roll-averaged model (:func:`helixjax.presets.hold_inclination_rad`,
   0 where no inclination holds altitude), so the swimmer moves nearly horizontally as on
   the paper's horizontal paths;
2. ``settle_s`` of transient, then the mean velocity v̄ = Δp/Δt over an integer number of
   field turns and the mean axis x̄ (the wobble averages out);
3. δθi = θi(x̄) − θi(v̄), δθd = θd(x̄) − θd(v̄) (eq. 32 angles).

Where no inclination holds altitude at the operating frequency (the swimmer is too heavy for
its propulsion there: f ≤ f_min), the angles do not exist: :func:`compensation_or_null` returns
None (null in model.json) with a warning naming altitude hold and f_min.

Standard errors follow by the delta method, Var δ = G Σ_θ Gᵀ, G = ∂δ/∂θ by central
differences (h = 1e-5 in θ) of the jit-compiled, vmapped steady-state rollout.
"""

from __future__ import annotations

import math

import numpy as np
import jax
import jax.numpy as jnp

from helixjax.compile_options import jit_fast_compile
from helixjax.fields import RotatingField
from helixjax.plant import PlantState
from helixjax.presets import f_step_out_Hz, hold_inclination_rad, min_hold_frequency_Hz
from helixjax.rollout import RolloutConfig, rollout
from helixjax.rotations import angles_from_axis, quat_from_angles, rotate
from helixjax.swimmer import make_swimmer

from .fit import FIT_COMPILE_OPTIONS
from .parametrization import known_factors, mobility_from_theta

__all__ = ["compensation_angles", "steady_state_angles", "compensation_or_null", "hold_limits"]


def steady_state_angles(mobility_ref, mu_ref, mu, moment, weight, freq_Hz, B0_T, axis_incl_rad,
                        *, dt_max_s=2e-3, settle_s=3.0, average_turns=None, integrator="qrk4"):
    """(δθd, δθi) in rad of the steady state — the order of helixjax.heading and the control
    law — (jnp; differentiable in the mobility and in ``axis_incl_rad``; ``freq_Hz`` is static —
    it sets the number of frames)."""
    f = float(freq_Hz)
    turns = average_turns or max(2, int(round(2.0 * f)))
    period = 1.0 / (20.0 * f)  # 20 frames per turn
    sub = int(math.ceil(period / dt_max_s))
    dt = period / sub
    n_settle = int(math.ceil(settle_s / period))
    n_avg = 20 * turns
    z3 = jnp.zeros(3)
    params = make_swimmer(mobility_ref, (0.0, 1.0, 0.0), reference_viscosity_Pa_s=mu_ref, validate=False)
    params = params._replace(viscosity_Pa_s=jnp.asarray(mu), moment_body_A_m2=jnp.stack([0.0 * moment, moment, 0.0 * moment]),
                             net_weight_N=jnp.asarray(weight), disturbance_force_N=z3, disturbance_torque_N_m=z3)
    incl = jnp.asarray(axis_incl_rad, dtype=float)
    n = jnp.stack([jnp.cos(incl), 0.0 * incl, jnp.sin(incl)])
    prog = RotatingField(np.float64(f), jnp.asarray(B0_T, dtype=float), n, np.float64(0.0), np.float64(0.0))
    cfg = RolloutConfig(dt_s=dt, substeps=sub, n_frames=n_settle + n_avg, integrator=integrator)
    state0 = PlantState(jnp.zeros(3), quat_from_angles(0.0, incl, 0.0))
    tr = rollout(params, state0, cfg, command=prog)
    v = (tr.position_m[-1] - tr.position_m[n_settle]) / (n_avg * period)
    q = tr.quat[n_settle:-1].T  # (4, n_avg)
    ex = jnp.stack([jnp.ones(n_avg), jnp.zeros(n_avg), jnp.zeros(n_avg)])
    xbar = jnp.mean(rotate(q, ex), axis=1)
    tdx, tix = angles_from_axis(xbar)
    tdv, tiv = angles_from_axis(v)
    dd = tdx - tdv
    return jnp.arctan2(jnp.sin(dd), jnp.cos(dd)), tix - tiv


def compensation_angles(par, theta, base, knowns, freq_Hz, B0_T, *, dt_max_s=2e-3, settle_s=3.0, directions=None):
    """((δθd, δθi), G = ∂(δθd, δθi)/∂θ (2, n_θ), θ_h, note) of the model θ at ``freq_Hz``.

    G by central differences (h = 1e-5 in θ) of the steady state along the columns u_k of
    ``directions`` (n_θ, m) — orthonormal; default the identity — G ≈ Σ_k (∂δ/∂u_k) u_kᵀ.
    With the m leading eigenvectors of Σ_θ, G Σ_θ Gᵀ keeps the variance along them (the
    delta method's dominant terms) for 2m + 1 instead of 2 n_θ + 1 rollouts.  All
    evaluations in one vmapped rollout, the field axis at the hold inclination θ_h of the
    model θ, in one compiled program cached per (parametrisation, frequency) — a forward-mode
    jacfwd of this long rollout compiles for minutes on CPU, and the steady state is smooth
    in θ (h = 1e-5 gives ~1e-9)."""
    mu, m, W = knowns
    h = 1e-5
    n = theta.shape[0]
    U = np.eye(n) if directions is None else np.asarray(directions, dtype=float)
    m_dir = U.shape[1]
    theta = jnp.asarray(theta)
    pts = jnp.concatenate([theta[None], theta[None] + h * jnp.asarray(U.T), theta[None] - h * jnp.asarray(U.T)])
    fn = _steady_fn(par, float(freq_Hz), float(dt_max_s), float(settle_s))
    out, th = fn(pts, base, jnp.asarray(float(B0_T)), jnp.asarray(float(mu)), jnp.asarray(float(m)), jnp.asarray(float(W)))
    out = np.asarray(out)
    th = float(th)
    note = ""
    if not np.isfinite(th):
        th, note = 0.0, (f"no inclination holds altitude at {float(freq_Hz):.3g} Hz: compensation angles "
                         "evaluated with the field axis horizontal")
    G = ((out[1:m_dir + 1] - out[m_dir + 1:]).T / (2 * h)) @ U.T
    return out[0], G, th, note


_CACHE = {}


def _steady_fn(par, freq_Hz, dt_max_s, settle_s):
    """jit(θ points → steady-state angles at each point's hold inclination, θ_h of point 0)."""
    key = (par, freq_Hz, dt_max_s, settle_s)
    if key not in _CACHE:
        def hold(t, base, mu, m, W):
            a, b, c = known_factors(par, t)
            p = make_swimmer(mobility_from_theta(par, t, base), jnp.stack([0.0 * m, m * b, 0.0 * m]),
                             reference_viscosity_Pa_s=base.reference_viscosity_Pa_s, viscosity_Pa_s=mu * a,
                             net_weight_N=W * c, validate=False)
            return hold_inclination_rad(p, freq_Hz)  # NaN where none holds → horizontal axis

        def one(t, th_axis, base, B0, mu, m, W):
            a, b, c = known_factors(par, t)
            dd, di = steady_state_angles(mobility_from_theta(par, t, base), base.reference_viscosity_Pa_s, mu * a, m * b,
                                         W * c, freq_Hz, B0, th_axis, dt_max_s=dt_max_s, settle_s=settle_s)
            return jnp.stack([dd, di])

        def many(pts, base, B0, mu, m, W):
            # the field axis is held at the hold inclination of the central model (point 0) for
            # every point: δθi, δθd are the angles at that operating point, and G does not load
            # on parameters that only move the roll-averaged hold angle (c22)
            th = hold(pts[0], base, mu, m, W)
            th_axis = jnp.where(jnp.isfinite(th), th, 0.0)
            out = jax.vmap(one, in_axes=(0, None, None, None, None, None, None))(pts, th_axis, base, B0, mu, m, W)
            return out, th

        _CACHE[key] = jit_fast_compile(many, FIT_COMPILE_OPTIONS)
    return _CACHE[key]


_HOLD_CACHE = {}


def hold_limits(par, theta, base, knowns, B0_T):
    """(lowest frequency holding altitude (Hz), step-out frequency (Hz)) of the model θ
    (roll-averaged held-axis model of :mod:`helixjax.presets`; one compiled call)."""
    if par not in _HOLD_CACHE:
        def f(t, base, mu, m, W, B0):
            a, b, c = known_factors(par, t)
            p = make_swimmer(mobility_from_theta(par, t, base), jnp.stack([0.0 * m, m * b, 0.0 * m]),
                             reference_viscosity_Pa_s=base.reference_viscosity_Pa_s, viscosity_Pa_s=mu * a,
                             net_weight_N=W * c, validate=False)
            return min_hold_frequency_Hz(p), f_step_out_Hz(p, B0)

        _HOLD_CACHE[par] = jit_fast_compile(f, FIT_COMPILE_OPTIONS)
    mu, m, W = knowns
    fmin, fso = _HOLD_CACHE[par](jnp.asarray(theta), base, *(jnp.asarray(float(x)) for x in (mu, m, W, B0_T)))
    return float(fmin), float(fso)


def compensation_or_null(par, theta, base, knowns, freq_Hz, B0_T, *, dt_max_s=2e-3, directions=None):
    """Compensation angles where they exist: a dict with ``delta`` ((δθd, δθi) rad or None),
    ``G`` (2, n_θ) or None, ``warning`` (str or None), ``min_hold_frequency_Hz``,
    ``step_out_Hz``.

    None (null in model.json) with a warning naming altitude hold when the model cannot hold
    altitude at ``freq_Hz`` (f ≤ f_min of :func:`helixjax.presets.min_hold_frequency_Hz`), or
    when the steady state does not give angles within ±π/2; any failure of this derived
    quantity is reported, never raised — the fitted mobility is kept."""
    out = dict(delta=None, G=None, warning=None, min_hold_frequency_Hz=None, step_out_Hz=None)
    try:
        fmin, fso = hold_limits(par, theta, base, knowns, B0_T)
        out.update(min_hold_frequency_Hz=fmin if np.isfinite(fmin) else None, step_out_Hz=fso)
        if not (np.isfinite(fmin) and fmin < freq_Hz):
            where = (f"the lowest frequency at which it can hold altitude is {fmin:.3g} Hz "
                     "(fit.min_hold_frequency_Hz)" if np.isfinite(fmin) else "it cannot hold altitude at any frequency")
            if np.isfinite(fmin) and fmin >= fso:
                where += f", above its step-out frequency {fso:.3g} Hz: it cannot hold altitude at any frequency"
            out["warning"] = (f"altitude hold: the identified swimmer cannot hold altitude at the operating frequency "
                              f"{freq_Hz:.3g} Hz (it sinks at every inclination); {where}. delta_theta_i_rad and "
                              "delta_theta_d_rad are null in model.json; follow/tune compute them at their own "
                              "frequency")
            return out
        d, G, _, note = compensation_angles(par, jnp.asarray(theta), base, knowns, freq_Hz, B0_T, dt_max_s=dt_max_s,
                                            directions=directions)
        if not (np.all(np.isfinite(d)) and np.all(np.abs(d) <= np.pi / 2)):
            out["warning"] = (f"altitude hold: the steady state at {freq_Hz:.3g} Hz gives compensation angles "
                              f"(δθd, δθi) = {np.round(np.asarray(d), 3).tolist()} rad (not within ±π/2): null in model.json")
            return out
        out.update(delta=(float(d[0]), float(d[1])), G=np.asarray(G))
        if note:
            out["warning"] = note
    except Exception as e:  # a derived quantity never discards the fit
        out["warning"] = f"compensation angles not computed ({type(e).__name__}: {e}): null in model.json"
    return out
