"""Velocity (field-frequency) profiles, decoupled from the path (paper §5.2).

The path-following law steers; the speed along the path is set separately by the field
frequency f(t), since the propulsion speed is v_p = f · (v_p/f) (``presets``).  §5.2 tests
a constant profile, a rectangular signal (Fig. 7a) and a continuous arbitrary signal
(Fig. 7b), and notes that path following is unaffected as long as

    f_min < f(t) < f_cut-off,

f_min the lowest frequency whose propulsion can hold altitude against the net weight
(``presets.min_hold_frequency_Hz``) and f_cut-off the step-out frequency
(``presets.f_step_out_Hz``: the swimmer stops following the field above it).  Every profile
here is a pure function ``frequency_at(profile, t_s)`` whose value is clipped to
[f_min, f_max], f_max = f_so − margin (:class:`FrequencyLimits`).

Profiles are NamedTuple pytrees (jit/vmap/grad-safe in time and in their parameters);
constructors check their input statically and raise ValueError naming the argument.
Units: Hz, s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import jax.numpy as jnp

from helixjax.presets import f_step_out_Hz, min_hold_frequency_Hz
from helixjax.floats import as_float

__all__ = [
    "FrequencyLimits",
    "ConstantProfile",
    "RectangularProfile",
    "SineSumProfile",
    "frequency_limits",
    "constant_profile",
    "rectangular_profile",
    "sine_sum_profile",
    "smooth_random_profile",
    "frequency_at",
    "check_profile",
    "profile_knots",
]


class FrequencyLimits(NamedTuple):
    """Admissible band of field frequencies (Hz)."""
    f_min_Hz: float  # altitude-holding minimum (or user value)
    f_max_Hz: float  # step_out_Hz − margin_Hz
    step_out_Hz: float
    margin_Hz: float


class ConstantProfile(NamedTuple):
    freq_Hz: jnp.ndarray
    limits: FrequencyLimits


class RectangularProfile(NamedTuple):
    """``high_Hz`` for the first ``duty`` fraction of each period (from ``t0_s``), else ``low_Hz``."""
    low_Hz: jnp.ndarray
    high_Hz: jnp.ndarray
    period_s: jnp.ndarray
    duty: jnp.ndarray
    t0_s: jnp.ndarray
    limits: FrequencyLimits


class SineSumProfile(NamedTuple):
    """f(t) = mean + Σ_k a_k sin(2π ν_k t + φ_k) (smooth, arbitrary)."""
    mean_Hz: jnp.ndarray
    amplitude_Hz: jnp.ndarray  # (K,)
    rate_Hz: jnp.ndarray  # (K,) ν_k, how fast the frequency varies
    phase_rad: jnp.ndarray  # (K,)
    limits: FrequencyLimits


def _finite(name, v, *, positive=False, nonneg=False):
    a = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite; got {v!r}")
    if positive and np.any(a <= 0):
        raise ValueError(f"{name} must be > 0; got {v!r}")
    if nonneg and np.any(a < 0):
        raise ValueError(f"{name} must be ≥ 0; got {v!r}")
    return a


def frequency_limits(params=None, B0_T=None, *, f_min_Hz=None, step_out_Hz=None, margin_Hz=None,
                     margin_fraction=0.1) -> FrequencyLimits:
    """[f_min, f_so − margin] from a swimmer model and field amplitude, or given values.

    ``f_min_Hz`` defaults to ``presets.min_hold_frequency_Hz(params)``, ``step_out_Hz`` to
    ``presets.f_step_out_Hz(params, B0_T)``; ``margin_Hz`` defaults to
    ``margin_fraction · step_out_Hz`` (10 %: the model's step-out is uncertain by RFT's
    20–30 % and the field lag grows steeply near it).  Single swimmer (scalar limits).
    """
    if step_out_Hz is None:
        if params is None or B0_T is None:
            raise ValueError("frequency_limits: give step_out_Hz, or params and B0_T")
        step_out_Hz = float(f_step_out_Hz(params, B0_T))
    if f_min_Hz is None:
        if params is None:
            raise ValueError("frequency_limits: give f_min_Hz, or params")
        f_min_Hz = float(min_hold_frequency_Hz(params))
    fso = float(_finite("step_out_Hz", step_out_Hz, positive=True))
    fmin = float(_finite("f_min_Hz", f_min_Hz, nonneg=True))
    if margin_Hz is None:
        margin = float(_finite("margin_fraction", margin_fraction, nonneg=True)) * fso
    else:
        margin = float(_finite("margin_Hz", margin_Hz, nonneg=True))
    fmax = fso - margin
    if not fmin < fmax:
        raise ValueError(f"frequency_limits: f_min_Hz = {fmin:.4g} Hz is not below the step-out frequency "
                         f"{fso:.4g} Hz minus the margin {margin:.4g} Hz: no admissible frequency")
    return FrequencyLimits(fmin, fmax, fso, margin)


def _check_level(name, f, limits: FrequencyLimits):
    f = float(_finite(name, f))
    if f > limits.f_max_Hz:
        raise ValueError(
            f"{name} = {f:.4g} Hz is above the usable maximum {limits.f_max_Hz:.4g} Hz (step-out frequency "
            f"{limits.step_out_Hz:.4g} Hz minus margin {limits.margin_Hz:.4g} Hz): the swimmer would step out")
    if f < limits.f_min_Hz:
        raise ValueError(
            f"{name} = {f:.4g} Hz is below f_min = {limits.f_min_Hz:.4g} Hz, the lowest frequency that "
            f"holds altitude against the weight")
    return f


def constant_profile(freq_Hz, limits: FrequencyLimits) -> ConstantProfile:
    """Constant frequency; ValueError if outside [f_min, f_so − margin]."""
    _check_level("freq_Hz", freq_Hz, limits)
    return ConstantProfile(jnp.asarray(freq_Hz, dtype=float), limits)


def rectangular_profile(low_Hz, high_Hz, period_s, limits: FrequencyLimits, *, duty=0.5, t0_s=0.0) -> RectangularProfile:
    """Rectangular signal between two levels (Fig. 7a); both levels must be admissible."""
    _check_level("low_Hz", low_Hz, limits)
    _check_level("high_Hz", high_Hz, limits)
    _finite("period_s", period_s, positive=True)
    d = float(_finite("duty", duty))
    if not 0.0 < d < 1.0:
        raise ValueError(f"duty must be in (0, 1); got {duty!r}")
    _finite("t0_s", t0_s)
    a = lambda v: jnp.asarray(v, dtype=float)  # noqa: E731
    return RectangularProfile(a(low_Hz), a(high_Hz), a(period_s), a(duty), a(t0_s), limits)


def sine_sum_profile(mean_Hz, amplitudes_Hz, rates_Hz, phases_rad, limits: FrequencyLimits) -> SineSumProfile:
    """f(t) = mean + Σ a_k sin(2π ν_k t + φ_k), clipped to the limits (Fig. 7b)."""
    _check_level("mean_Hz", mean_Hz, limits)
    a = _finite("amplitudes_Hz", np.atleast_1d(amplitudes_Hz), nonneg=True)
    r = _finite("rates_Hz", np.atleast_1d(rates_Hz), nonneg=True)
    p = _finite("phases_rad", np.atleast_1d(phases_rad))
    if not (a.shape == r.shape == p.shape) or a.ndim != 1:
        raise ValueError(f"amplitudes_Hz, rates_Hz, phases_rad must be 1-D of one length; got {a.shape}, {r.shape}, {p.shape}")
    return SineSumProfile(jnp.asarray(float(mean_Hz)), jnp.asarray(a), jnp.asarray(r), jnp.asarray(p), limits)


def smooth_random_profile(seed: int, limits: FrequencyLimits, *, mean_Hz=None, std_Hz=None, bandwidth_Hz=0.2,
                          n_modes=8) -> SineSumProfile:
    """A smooth random frequency signal with a seed: ``n_modes`` sines of random rates in
    (0, ``bandwidth_Hz``], random phases and weights, scaled to the standard deviation
    ``std_Hz`` (default: a sixth of the admissible band); mean default mid-band."""
    if int(n_modes) < 1:
        raise ValueError(f"n_modes must be ≥ 1; got {n_modes!r}")
    _finite("bandwidth_Hz", bandwidth_Hz, positive=True)
    band = limits.f_max_Hz - limits.f_min_Hz
    mean = 0.5 * (limits.f_min_Hz + limits.f_max_Hz) if mean_Hz is None else float(mean_Hz)
    std = band / 6.0 if std_Hz is None else float(_finite("std_Hz", std_Hz, nonneg=True))
    rng = np.random.default_rng(int(seed))
    K = int(n_modes)
    rates = rng.uniform(0.05, 1.0, K) * float(bandwidth_Hz)
    phases = rng.uniform(0.0, 2.0 * math.pi, K)
    w = rng.uniform(0.5, 1.0, K)
    amps = std * math.sqrt(2.0) * w / np.sqrt(np.sum(w**2))  # Σ a²/2 = std²
    return sine_sum_profile(mean, amps, rates, phases, limits)


def _raw_frequency(profile, t):
    if isinstance(profile, ConstantProfile):
        return profile.freq_Hz + 0.0 * t
    if isinstance(profile, RectangularProfile):
        u = (t - profile.t0_s) / profile.period_s
        frac = u - jnp.floor(u)
        return jnp.where(frac < profile.duty, profile.high_Hz, profile.low_Hz)
    if isinstance(profile, SineSumProfile):
        arg = 2.0 * jnp.pi * profile.rate_Hz * jnp.expand_dims(t, -1) + profile.phase_rad
        return profile.mean_Hz + jnp.sum(profile.amplitude_Hz * jnp.sin(arg), axis=-1)
    raise TypeError(f"frequency_at: unsupported profile type {type(profile).__name__}")


def frequency_at(profile, t_s):
    """f(t) (Hz), clipped to [limits.f_min_Hz, limits.f_max_Hz]; elementwise over ``t_s``."""
    t = as_float(t_s)
    return jnp.clip(_raw_frequency(profile, t), profile.limits.f_min_Hz, profile.limits.f_max_Hz)


def check_profile(profile, name: str = "profile") -> None:
    """Static checks of a profile's parameters (ValueError naming the field); None if fine."""
    if not isinstance(profile, (ConstantProfile, RectangularProfile, SineSumProfile)):
        raise ValueError(f"{name} must be a ConstantProfile, RectangularProfile or SineSumProfile; got {type(profile).__name__}")
    lim = profile.limits
    if not (lim.f_min_Hz < lim.f_max_Hz <= lim.step_out_Hz):
        raise ValueError(f"{name}.limits: need f_min_Hz < f_max_Hz ≤ step_out_Hz; got {tuple(lim)}")
    if isinstance(profile, ConstantProfile):
        _check_level(f"{name}.freq_Hz", profile.freq_Hz, lim)
    elif isinstance(profile, RectangularProfile):
        _check_level(f"{name}.low_Hz", profile.low_Hz, lim)
        _check_level(f"{name}.high_Hz", profile.high_Hz, lim)
        _finite(f"{name}.period_s", profile.period_s, positive=True)
        if not 0.0 < float(profile.duty) < 1.0:
            raise ValueError(f"{name}.duty must be in (0, 1); got {float(profile.duty)}")
    else:
        _check_level(f"{name}.mean_Hz", profile.mean_Hz, lim)
        _finite(f"{name}.amplitude_Hz", profile.amplitude_Hz, nonneg=True)
        _finite(f"{name}.rate_Hz", profile.rate_Hz, nonneg=True)
        _finite(f"{name}.phase_rad", profile.phase_rad)


def profile_knots(profile, t_end_s, dt_s, t0_s=0.0):
    """Knots (t_s (K,), f (K,)) sampling the profile every ``dt_s`` on [t0, t_end] (for a
    :class:`~helixjax.fields.FieldTable`; a rectangular edge is then a ramp of one dt)."""
    _finite("dt_s", dt_s, positive=True)
    if not float(t_end_s) > float(t0_s):
        raise ValueError(f"t_end_s must be > t0_s; got {t_end_s!r} ≤ {t0_s!r}")
    n = int(math.ceil((float(t_end_s) - float(t0_s)) / float(dt_s))) + 1
    t = float(t0_s) + float(dt_s) * jnp.arange(n)
    return t, frequency_at(profile, t)
