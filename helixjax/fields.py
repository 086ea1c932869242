"""Field programs: the uniform coil field B(t) as a pure function of time (T).

A rotating field of frequency f, amplitude B0 and rotation axis n, with an
optional component along n (the paper's B⊥ (30) + B∥ (31) split):

    B(t) = B0 (cos φ(t) e1 + sin φ(t) e2) + B∥ n,   φ(t) = φ0 + 2π ∫₀ᵗ f dt'

with (e1, e2, n) right-handed, e1 = normalize(ẑ × n) (horizontal; world x̂ × n
when n is vertical), so the field turns positively (right-handed) about n.
Arrays are component-first with optional trailing batch axes (one program per
swimmer), see ``docs/architecture.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from .rotations import cross, dot
from .floats import as_float

__all__ = [
    "RotatingField",
    "FieldTable",
    "rotating_field",
    "field_table",
    "field_at",
    "field_and_rate_at",
    "field_table_and_rate_at",
    "rotation_basis",
]


class RotatingField(NamedTuple):
    """Constant-frequency rotating field (all leaves differentiable)."""

    freq_Hz: jnp.ndarray  # () or (N,)
    amplitude_T: jnp.ndarray  # () or (N,)
    axis: jnp.ndarray  # (3[, N]) rotation axis n (normalised on use)
    parallel_T: jnp.ndarray  # () or (N,) component along n
    phase0_rad: jnp.ndarray  # () or (N,)


class FieldTable(NamedTuple):
    """Piecewise-linear program f(t), B0(t), n(t), B∥(t) on shared knots t_s.

    Values have the knot axis after the component axis: ``freq_Hz`` (K[, N]),
    ``axis`` (3, K[, N]).  Outside [t_s[0], t_s[-1]] values are held constant.
    The phase integrates the piecewise-linear frequency exactly.
    """

    t_s: jnp.ndarray  # (K,)
    freq_Hz: jnp.ndarray  # (K[, N])
    amplitude_T: jnp.ndarray  # (K[, N])
    axis: jnp.ndarray  # (3, K[, N])
    parallel_T: jnp.ndarray  # (K[, N])
    phase_knots_rad: jnp.ndarray  # (K[, N]) phase at the knots (precomputed)


def rotating_field(freq_Hz, amplitude_T, axis=(1.0, 0.0, 0.0), parallel_T=0.0, phase0_rad=0.0) -> RotatingField:
    """Build a :class:`RotatingField`; ValueError for non-finite input or a zero axis."""
    axis = jnp.asarray(axis, dtype=float)
    for name, val in (("freq_Hz", freq_Hz), ("amplitude_T", amplitude_T), ("axis", axis), ("parallel_T", parallel_T)):
        if not np.all(np.isfinite(np.asarray(val, dtype=float))):
            raise ValueError(f"rotating_field: {name} must be finite")
    if np.any(np.linalg.norm(np.asarray(axis), axis=0) == 0):
        raise ValueError("rotating_field: axis must be a non-zero vector")
    if np.any(np.asarray(amplitude_T) < 0):
        raise ValueError("rotating_field: amplitude_T must be ≥ 0 T")
    return RotatingField(
        jnp.asarray(freq_Hz, dtype=float),
        jnp.asarray(amplitude_T, dtype=float),
        axis,
        jnp.asarray(parallel_T, dtype=float),
        jnp.asarray(phase0_rad, dtype=float),
    )


def field_table(t_s, freq_Hz, amplitude_T, axis, parallel_T=None, phase0_rad=0.0) -> FieldTable:
    """Build a :class:`FieldTable` from knots (numpy, static checks).

    ``t_s`` strictly increasing (K,); ``freq_Hz``/``amplitude_T`` (K,) or
    broadcastable; ``axis`` (3,) or (3, K).  The phase at the knots is the exact
    integral of the piecewise-linear frequency (trapezoid rule).
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise ValueError("field_table: t_s must be a finite, strictly increasing 1-D array of ≥ 2 knots")
    K = t.size
    f = np.broadcast_to(np.asarray(freq_Hz, dtype=float), (K,) + np.shape(freq_Hz)[1:] if np.ndim(freq_Hz) else (K,))
    b0 = np.broadcast_to(np.asarray(amplitude_T, dtype=float), f.shape)
    ax = np.asarray(axis, dtype=float)
    if ax.ndim == 1:
        ax = np.repeat(ax[:, None], K, axis=1)
    if ax.shape[:2] != (3, K):
        raise ValueError(f"field_table: axis must have shape (3,) or (3, {K}); got {ax.shape}")
    if np.any(np.linalg.norm(ax, axis=0) == 0):
        raise ValueError("field_table: axis must be non-zero at every knot")
    bp = np.zeros_like(f) if parallel_T is None else np.broadcast_to(np.asarray(parallel_T, dtype=float), f.shape)
    for name, val in (("freq_Hz", f), ("amplitude_T", b0), ("axis", ax), ("parallel_T", bp)):
        if not np.all(np.isfinite(val)):
            raise ValueError(f"field_table: {name} must be finite")
    dt = np.diff(t).reshape((-1,) + (1,) * (f.ndim - 1))
    incr = np.pi * (f[1:] + f[:-1]) * dt
    phase = np.concatenate([np.zeros((1,) + f.shape[1:]), np.cumsum(incr, axis=0)], axis=0) + phase0_rad
    return FieldTable(*(jnp.asarray(a) for a in (t, f, b0, ax, bp, phase)))


def rotation_basis(n):
    """Right-handed basis (e1, e2) ⊥ unit n: e1 = normalize(ẑ × n), e2 = n × e1."""
    zhat = jnp.stack([jnp.zeros_like(n[0]), jnp.zeros_like(n[0]), jnp.ones_like(n[0])])
    xhat = jnp.stack([jnp.ones_like(n[0]), jnp.zeros_like(n[0]), jnp.zeros_like(n[0])])
    a = cross(zhat, n)
    a2 = dot(a, a)
    vertical = a2 < 1e-20
    b = cross(xhat, n)
    e1 = jnp.where(vertical, b, a)
    e1 = e1 / jnp.sqrt(jnp.where(vertical, dot(b, b), a2))
    e2 = cross(n, e1)
    return e1, e2


def _compose(phase, amplitude, axis, parallel):
    scal = jnp.broadcast_shapes(jnp.shape(phase), jnp.shape(amplitude), jnp.shape(parallel))
    extra = len(scal) - (axis.ndim - 1)
    if extra > 0:  # a shared axis against per-swimmer scalars
        axis = axis.reshape(axis.shape + (1,) * extra)
    n = axis / jnp.sqrt(dot(axis, axis))
    e1, e2 = rotation_basis(n)
    return amplitude * (jnp.cos(phase) * e1 + jnp.sin(phase) * e2) + parallel * n


def _compose_rate(phase, rate, amplitude, axis, parallel):
    """(B, dB/dt) of a rotating field with φ̇ = ``rate`` (rad/s) and constant B0, n, B∥."""
    scal = jnp.broadcast_shapes(jnp.shape(phase), jnp.shape(amplitude), jnp.shape(parallel), jnp.shape(rate))
    extra = len(scal) - (axis.ndim - 1)
    if extra > 0:
        axis = axis.reshape(axis.shape + (1,) * extra)
    n = axis / jnp.sqrt(dot(axis, axis))
    e1, e2 = rotation_basis(n)
    c, s = jnp.cos(phase), jnp.sin(phase)
    B = amplitude * (c * e1 + s * e2) + parallel * n
    return B, (amplitude * rate) * (c * e2 - s * e1)


def field_and_rate_at(program, t_s):
    """(B(t), dB/dt) in world coordinates (T, T/s).  A :class:`RotatingField` in closed form,
    dB/dt = 2πf B0 (cos φ e2 − sin φ e1) (B0, n, B∥ constant); other programs by forward
    mode in t."""
    if isinstance(program, RotatingField):
        phase = program.phase0_rad + 2.0 * jnp.pi * program.freq_Hz * t_s
        return _compose_rate(phase, 2.0 * jnp.pi * program.freq_Hz, program.amplitude_T, program.axis,
                             program.parallel_T)
    t = as_float(t_s)
    return jax.jvp(lambda tt: field_at(program, tt), (t,), (jnp.ones_like(t),))


def field_table_and_rate_at(program, ts_s):
    """(B, dB/dt) at the times ``ts_s`` (nodes,) as 3-tuples of arrays (nodes[, ...]) (T, T/s).

    A :class:`RotatingField` in closed form with its basis (e1, e2, n) computed once and only
    cos φ, sin φ per node (the frame table of :func:`helixjax.rollout.rollout`); other
    programs: :func:`field_and_rate_at` mapped over the times."""
    ts = as_float(ts_s)
    if not isinstance(program, RotatingField):
        B, dB = jax.vmap(lambda t: field_and_rate_at(program, t))(ts)
        return tuple(B[:, i] for i in range(3)), tuple(dB[:, i] for i in range(3))
    axis = jnp.asarray(program.axis)
    n = axis / jnp.sqrt(dot(axis, axis))
    e1, e2 = rotation_basis(n)
    scal = jnp.broadcast_shapes(jnp.shape(program.phase0_rad), jnp.shape(program.freq_Hz), jnp.shape(program.amplitude_T),
                                jnp.shape(program.parallel_T), n.shape[1:])
    t = ts.reshape(ts.shape + (1,) * len(scal))
    rate = 2.0 * jnp.pi * program.freq_Hz
    phase = program.phase0_rad + rate * t
    c, s = jnp.cos(phase), jnp.sin(phase)
    A, par = program.amplitude_T, program.parallel_T
    B = tuple(A * (c * e1[i] + s * e2[i]) + par * n[i] for i in range(3))
    dB = tuple((A * rate) * (c * e2[i] - s * e1[i]) for i in range(3))
    return B, dB


def field_at(program, t_s):
    """Field B(t) in world coordinates (T), shape (3[, N]) — pure, jit/vmap/grad-safe."""
    if isinstance(program, RotatingField):
        phase = program.phase0_rad + 2.0 * jnp.pi * program.freq_Hz * t_s
        return _compose(phase, program.amplitude_T, program.axis, program.parallel_T)
    if isinstance(program, FieldTable):
        tk = program.t_s
        tc = jnp.clip(t_s, tk[0], tk[-1])
        i = jnp.clip(jnp.searchsorted(tk, tc, side="right") - 1, 0, tk.shape[0] - 2)
        h = tk[i + 1] - tk[i]
        w = (tc - tk[i]) / h
        f0, f1 = program.freq_Hz[i], program.freq_Hz[i + 1]
        # exact phase of a linear frequency ramp inside the interval, constant f outside
        tau = tc - tk[i]
        phase = program.phase_knots_rad[i] + 2.0 * jnp.pi * (f0 * tau + 0.5 * (f1 - f0) * tau * w)
        f_end = jnp.where(t_s > tk[-1], program.freq_Hz[-1], jnp.where(t_s < tk[0], program.freq_Hz[0], 0.0))
        phase = phase + 2.0 * jnp.pi * f_end * (t_s - tc)
        lerp = lambda a: a[i] * (1.0 - w) + a[i + 1] * w  # noqa: E731
        axis = program.axis[:, i] * (1.0 - w) + program.axis[:, i + 1] * w
        return _compose(phase, lerp(program.amplitude_T), axis, lerp(program.parallel_T))
    raise TypeError(f"field_at: unsupported program type {type(program).__name__}")


field_at.table_and_rate = field_table_and_rate_at  # used by control.coils.limited_field_fn
