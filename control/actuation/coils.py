"""Three orthogonal Helmholtz coil pairs: field ↔ currents ↔ voltages, with limits.

This is Algorithm 1's ``tension_conversion``: the uniform field the controller asks for,
B_world (T, world axes x, y, z), is produced by one Helmholtz pair per world axis.  Per
axis i (no sum), quasi-static magnetics and a series R–L coil:

    I_i = B_i / k_i                                        (A)
    U_i = R_i I_i + L_i dI_i/dt = (R_i B_i + L_i dB_i/dt) / k_i   (V)

k_i the coil constant (T/A; for a pair of N-turn circular coils of radius a at the
Helmholtz spacing, k = (4/5)^{3/2} μ0 N / a), R_i the resistance (Ω), L_i the inductance
of the pair in series (H).  Mutual coupling between the orthogonal pairs is neglected
(zero by symmetry for ideal orthogonal pairs).

Saturation (:func:`apply_limits`).  The amplifier of each axis can give at most
``current_limit_A[i]`` and ``voltage_limit_V[i]`` (magnitudes).  When a requested field
would exceed any limit the *whole* field vector is scaled by one factor σ ∈ (0, 1],

    σ = 1 / max(1, max_i |I_i|/I_max,i, max_i |U_i|/U_max,i),

so the direction of B is preserved (the swimmer keeps turning about the same axis; only
its torque margin shrinks) and both I and U scale by σ (they are linear in (B, dB/dt),
and scaling the field program scales its rate by the same factor).  Afterwards every
current and voltage is within its limit.  ``smooth=True`` replaces the max by a
log-sum-exp (sharpness ``1/temperature``), an upper bound of the max, so the limits still
hold, σ is differentiable everywhere, and σ ≈ 1 to within ~e^{-(1-r)/temperature}
below saturation.

Units: T, A, V, Ω, H, s.  Vectors are component-first (3[, ...]) with trailing batch
axes; coil constants are per world axis, shape (3,).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Callable, NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from helixjax import kernels as kc
from helixjax.fields import FieldTable, RotatingField, field_and_rate_at, field_at, rotation_basis
from helixjax.floats import as_float, float_dtype

__all__ = [
    "HelmholtzCoils",
    "CoilLog",
    "helmholtz_coils",
    "default_coils",
    "currents_A",
    "voltages_V",
    "drive_A_V",
    "field_and_rate",
    "apply_limits",
    "limit_components",
    "field_table_and_rate",
    "frame_log",
    "limited_field_fn",
    "check_field_program",
    "AXIS_NAMES",
]

AXIS_NAMES = ("x", "y", "z")
MU0 = 4e-7 * math.pi  # T·m/A
COPPER_RESISTIVITY_OHM_M = 1.72e-8  # 20 °C


class HelmholtzCoils(NamedTuple):
    """Per-world-axis coil data (each leaf shape (3,), order x, y, z)."""

    coil_constant_T_per_A: jnp.ndarray  # k_i: field at the centre per ampere
    resistance_ohm: jnp.ndarray  # R_i of the pair in series
    inductance_H: jnp.ndarray  # L_i of the pair in series (self + mutual of the two coils)
    current_limit_A: jnp.ndarray  # |I_i| ≤ I_max,i (amplifier / thermal limit)
    voltage_limit_V: jnp.ndarray  # |U_i| ≤ U_max,i (amplifier rail)


class CoilLog(NamedTuple):
    """What :func:`apply_limits` did (leaves broadcast over the field's batch axes)."""

    scale: jnp.ndarray  # σ ∈ (0, 1]: applied field = σ · requested field
    saturated: jnp.ndarray  # bool: a limit was exceeded by the requested field (σ_hard < 1)
    max_ratio: jnp.ndarray  # max_i of |I_i|/I_max,i and |U_i|/U_max,i of the request
    current_A: jnp.ndarray  # (3, ...) currents after scaling
    voltage_V: jnp.ndarray  # (3, ...) voltages after scaling


def _helmholtz_mutual_factor():
    """M / (μ0 N² a) of two coaxial loops of radius a at distance a (Maxwell's formula).

    M = μ0 a [(2/k − k) K(k) − (2/k) E(k)], k² = 4a²/(4a² + d²) = 4/5 at d = a; K, E
    by the arithmetic–geometric mean (K = π / (2 AGM(1, k')), E from the Legendre sum).
    """
    k = math.sqrt(0.8)
    kp = math.sqrt(1.0 - k * k)
    # complete elliptic integrals by the AGM with the E series
    a, b, c2sum, pw = 1.0, kp, 0.5 * k * k, 0.5
    for _ in range(40):
        an, bn = 0.5 * (a + b), math.sqrt(a * b)
        cn = 0.5 * (a - b)
        pw *= 2.0
        c2sum += pw * cn * cn
        a, b = an, bn
    K = math.pi / (2.0 * a)
    E = K * (1.0 - c2sum)
    return (2.0 / k - k) * K - (2.0 / k) * E


def helmholtz_coils(
    radius_m=(0.10, 0.125, 0.15),
    turns=(200, 250, 300),
    *,
    wire_diameter_m=1.0e-3,
    current_limit_A=5.0,
    voltage_limit_V=60.0,
) -> HelmholtzCoils:
    """Coil data of three nested circular Helmholtz pairs from their geometry.

    Per axis: k = (4/5)^{3/2} μ0 N / a (T/A); R = ρ_Cu · 2N · 2πa / (π d²/4) (both coils
    in series, copper at 20 °C); L = 2 L_self + 2 M with the thin-ring self-inductance
    L_self = μ0 N² a (ln(8a/r_w) − 7/4) for a winding bundle of circular cross-section
    (radius r_w = d √N / 2) and the mutual M = 0.3932 μ0 N² a of coils at the Helmholtz
    spacing.  These are order-of-magnitude lab values (±20 % on L), documented so a user
    replaces them by the measured constants of their rig.

    The defaults (radii 10/12.5/15 cm, 200/250/300 turns of Ø1 mm copper, 5 A, 60 V) give
    k ≈ 1.80 mT/A on every axis (so 4 mT needs 2.2 A), R ≈ 5.5/8.6/12.4 Ω and
    L ≈ 34/68/121 mH: up to 9 mT per axis.
    """
    a = np.broadcast_to(np.asarray(radius_m, dtype=float), (3,))
    N = np.broadcast_to(np.asarray(turns, dtype=float), (3,))
    for name, v in (("radius_m", a), ("turns", N), ("wire_diameter_m", wire_diameter_m),
                    ("current_limit_A", current_limit_A), ("voltage_limit_V", voltage_limit_V)):
        v = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"helmholtz_coils: {name} must be finite and > 0; got {v}")
    d = float(wire_diameter_m)
    k = (0.8**1.5) * MU0 * N / a
    R = COPPER_RESISTIVITY_OHM_M * (2.0 * N * 2.0 * math.pi * a) / (math.pi * d * d / 4.0)
    rw = 0.5 * d * np.sqrt(N)
    L_self = MU0 * N**2 * a * (np.log(8.0 * a / rw) - 1.75)
    L = 2.0 * L_self + 2.0 * _helmholtz_mutual_factor() * MU0 * N**2 * a
    return HelmholtzCoils(
        jnp.asarray(k),
        jnp.asarray(R),
        jnp.asarray(L),
        jnp.asarray(np.broadcast_to(np.asarray(current_limit_A, dtype=float), (3,)).copy()),
        jnp.asarray(np.broadcast_to(np.asarray(voltage_limit_V, dtype=float), (3,)).copy()),
    )


def default_coils() -> HelmholtzCoils:
    """The documented default rig of :func:`helmholtz_coils` (≈ 1.8 mT/A, 5 A, 60 V)."""
    return helmholtz_coils()


def _col(a, ref):
    """Per-axis (3,) leaf shaped to broadcast against a (3, ...) array."""
    a = jnp.asarray(a)
    return a.reshape((3,) + (1,) * (jnp.ndim(ref) - 1))


def currents_A(coils: HelmholtzCoils, B_world_T):
    """Coil currents I_i = B_i / k_i (A), shape of ``B_world_T`` (3[, ...])."""
    B = jnp.asarray(B_world_T)
    return B / _col(coils.coil_constant_T_per_A, B)


def voltages_V(coils: HelmholtzCoils, current_A, dcurrent_dt_A_s):
    """Coil voltages U_i = R_i I_i + L_i dI_i/dt (V), shape (3[, ...])."""
    I = jnp.asarray(current_A)
    return _col(coils.resistance_ohm, I) * I + _col(coils.inductance_H, I) * jnp.asarray(dcurrent_dt_A_s)


def drive_A_V(coils: HelmholtzCoils, B_world_T, dB_dt_T_s):
    """``(I, U)``: the currents I = B/k (A) and voltages U = R I + L Ḃ/k (V) that make the field
    ``B_world_T`` with rate ``dB_dt_T_s`` (T, T/s; (3[, ...]) arrays), no limits applied."""
    I = currents_A(coils, B_world_T)
    return I, voltages_V(coils, I, currents_A(coils, dB_dt_T_s))


def field_and_rate(field_fn: Callable, command, t_s):
    """(B, dB/dt) of a field program at ``t_s`` (T, T/s): the program's own closed form where
    it has one (``field_fn.and_rate``, or :func:`helixjax.fields.field_and_rate_at` for
    ``field_at``), else forward mode in time."""
    if field_fn is field_at:
        return field_and_rate_at(command, t_s)
    own = getattr(field_fn, "and_rate", None)
    if own is not None:
        return own(command, t_s)
    t = as_float(t_s)
    return jax.jvp(lambda tt: field_fn(command, tt), (t,), (jnp.ones_like(t),))


def limit_components(coils: HelmholtzCoils, B_world_T, dB_dt_T_s, *, smooth=False, temperature=0.02):
    """:func:`apply_limits` in component form: ``B_world_T``, ``dB_dt_T_s`` are 3-tuples of
    equal-shape arrays (helixjax.kernels).  Returns ``(B_applied, CoilLog)`` with the applied
    field a 3-tuple and the log's currents and voltages 3-tuples."""
    dt = float_dtype(*B_world_T, *dB_dt_T_s)  # the coil data in the field's float type
    k, R, L, I_max, U_max = (jnp.asarray(a, dt) for a in (coils.coil_constant_T_per_A, coils.resistance_ohm,
                                                          coils.inductance_H, coils.current_limit_A, coils.voltage_limit_V))
    I = tuple(B_world_T[i] / k[i] for i in range(3))
    U = tuple(R[i] * I[i] + L[i] * (dB_dt_T_s[i] / k[i]) for i in range(3))
    ratios = [jnp.abs(I[i]) / I_max[i] for i in range(3)]
    ratios += [jnp.abs(U[i]) / U_max[i] for i in range(3)]
    r_max = ratios[0]
    for r in ratios[1:]:
        r_max = jnp.maximum(r_max, r)
    if smooth:
        tau = float(temperature)
        top = jnp.maximum(r_max, 1.0)  # τ·logsumexp({1, r_i}/τ), shifted by its largest term
        acc = jnp.exp((1.0 - top) / tau)
        for r in ratios:
            acc = acc + jnp.exp((r - top) / tau)
        denom = top + tau * jnp.log(acc)
    else:
        denom = jnp.maximum(1.0, r_max)
    scale = 1.0 / denom
    log = CoilLog(scale=scale, saturated=r_max > 1.0, max_ratio=r_max,
                  current_A=tuple(i * scale for i in I), voltage_V=tuple(u * scale for u in U))
    return tuple(b * scale for b in B_world_T), log


def apply_limits(coils: HelmholtzCoils, B_world_T, dB_dt_T_s, *, smooth=False, temperature=0.02):
    """Scale the requested field uniformly so every coil current and voltage is in limits.

    Returns ``(B_applied, CoilLog)``.  σ = 1/max(1, r_max) with r_max the largest of
    |I_i|/I_max,i and |U_i|/U_max,i of the request (module docstring); the direction of B
    is kept.  ``smooth=True``: r_max → τ·logsumexp({1, r_i}/τ) (τ = ``temperature``), an
    upper bound, so the limits hold and σ is smooth (for gradients).  NaN-free for any
    finite input, including B = 0 (σ = 1).  ``saturated`` is r_max > 1 (never smoothed).
    ``B_world_T``, ``dB_dt_T_s``: (3[, ...]) arrays.
    """
    B, log = limit_components(coils, tuple(jnp.asarray(B_world_T)), tuple(jnp.asarray(dB_dt_T_s)), smooth=smooth,
                              temperature=temperature)
    st = kc.stack_by_sum
    return st(B), log._replace(current_A=st(log.current_A), voltage_V=st(log.voltage_V))


def field_table_and_rate(field_fn: Callable, command, ts_s):
    """(B, dB/dt) of a field program at the times ``ts_s`` (nodes,) as 3-tuples of arrays
    (nodes[, ...]) (T, T/s): the program's own table where it has one
    (``field_fn.table_and_rate``), else :func:`field_and_rate` mapped over the times."""
    own = getattr(field_fn, "table_and_rate", None)
    if own is not None:
        return own(command, ts_s)
    B, dB = jax.vmap(lambda t: field_and_rate(field_fn, command, t))(jnp.asarray(ts_s))
    return tuple(B[:, i] for i in range(3)), tuple(dB[:, i] for i in range(3))


def frame_log(log: CoilLog, node=0):
    """The coil entries of a closed-loop frame log (currents, voltages, saturation and scale at
    one node of a frame table from :func:`limit_components`)."""
    at = lambda a: a[node]  # noqa: E731
    return dict(current_A=jnp.stack([at(c) for c in log.current_A]), voltage_V=jnp.stack([at(c) for c in log.voltage_V]),
                coil_saturated=at(log.saturated), coil_scale=at(log.scale))


def limited_field_fn(field_fn: Callable = field_at, coils: HelmholtzCoils | None = None, *, smooth=False,
                     temperature=0.02) -> Callable:
    """Wrap ``field_fn(command, t)`` so the coils' limits are applied at every instant.

    The result is a ``field_fn`` for :func:`helixjax.rollout.rollout` (pass the same
    function object every call so jit does not recompile).  dB/dt comes from the program's
    closed form or a jvp in t.  Its ``table(command, ts)`` gives the limited field at all the
    nodes of a frame at once (3-tuple of (nodes[, N]) arrays) and the coil log at the first
    node (:func:`frame_log`): the rollout's frame table, and the coil log from the same evaluation.
    """
    coils = default_coils() if coils is None else coils

    def fn(command, t_s):
        B, dB = field_and_rate(field_fn, command, t_s)
        return apply_limits(coils, B, dB, smooth=smooth, temperature=temperature)[0]

    def table(command, ts_s):
        B, dB = field_table_and_rate(field_fn, command, ts_s)
        Bl, _ = limit_components(coils, B, dB, smooth=smooth, temperature=temperature)
        # the log from the first node's slice (cheaper than slicing the whole table's currents)
        _, log0 = limit_components(coils, tuple(b[:1] for b in B), tuple(d[:1] for d in dB), smooth=smooth,
                                   temperature=temperature)
        return Bl, frame_log(log0)

    fn.table = table
    return fn


# --------------------------------------------------------------------------------------
# Static check of a whole field program
# --------------------------------------------------------------------------------------


def _peaks_rotating(coils, prog: RotatingField):
    """Exact peak |I_i| and |U_i| of a constant rotating field (numpy, (3, ...)).

    B_i = B0 (cos φ e1_i + sin φ e2_i) + B∥ n_i, φ̇ = ω = 2πf:
    max|I_i| = (|B∥ n_i| + B0 √(e1_i² + e2_i²)) / k_i and
    max|U_i| = (R_i |B∥ n_i| + B0 √(R_i² + ω² L_i²) √(e1_i² + e2_i²)) / k_i.
    """
    n = jnp.asarray(prog.axis, dtype=float)
    n = n / jnp.linalg.norm(n, axis=0)
    e1, e2 = rotation_basis(n)
    amp = np.sqrt(np.asarray(e1) ** 2 + np.asarray(e2) ** 2)
    n = np.asarray(n)
    B0 = np.asarray(prog.amplitude_T, dtype=float)
    Bp = np.abs(np.asarray(prog.parallel_T, dtype=float) * n)
    w = 2 * math.pi * np.abs(np.asarray(prog.freq_Hz, dtype=float))
    col = lambda a: np.asarray(a, dtype=float).reshape((3,) + (1,) * (n.ndim - 1))  # noqa: E731
    k, R, L = col(coils.coil_constant_T_per_A), col(coils.resistance_ohm), col(coils.inductance_H)
    I_pk = (Bp + B0 * amp) / k
    U_pk = (R * Bp + B0 * np.sqrt(R**2 + (w * L) ** 2) * amp) / k
    return I_pk, U_pk


@partial(jax.jit, static_argnums=0)
def _sample_program(field_fn, program, ts):
    return jax.vmap(lambda t: field_and_rate(field_fn, program, t))(ts)


def check_field_program(coils: HelmholtzCoils, program, *, field_fn: Callable = field_at, t_span_s=None,
                        samples_per_s=2000.0) -> None:
    """Raise ValueError (naming the coil axis and the limit) if ``program`` exceeds the coils.

    * :class:`~helixjax.fields.RotatingField`: exact peaks (see ``_peaks_rotating``).
    * :class:`~helixjax.fields.FieldTable`: sampled over its knot span (plus 0.1 s) at
      ``samples_per_s`` (and ≥ 64 samples per field turn of the fastest knot), dB/dt by jvp.
    * anything else: sampled with ``field_fn`` over ``t_span_s = (t0, t1)`` (required).

    Every violated (axis, limit) pair is listed in the message.  Static (numpy) check for
    entry points, not for use under jit.  Returns None.
    """
    if isinstance(program, RotatingField):
        I_pk, U_pk = _peaks_rotating(coils, program)
    else:
        if isinstance(program, FieldTable):
            tk = np.asarray(program.t_s, dtype=float)
            t0, t1 = float(tk[0]), float(tk[-1]) + 0.1
            fmax = float(np.max(np.abs(np.asarray(program.freq_Hz))))
        else:
            if t_span_s is None:
                raise ValueError("check_field_program: t_span_s=(t0, t1) is required for a "
                                 f"{type(program).__name__} program")
            t0, t1 = (float(x) for x in t_span_s)
            if not (t1 > t0):
                raise ValueError(f"check_field_program: t_span_s must be increasing; got {t_span_s}")
            fmax = 0.0
        n = int(min(2e6, max(64, samples_per_s * (t1 - t0), 64 * fmax * (t1 - t0))))
        B, dB = _sample_program(field_fn, program, jnp.linspace(t0, t1, n))
        I, U = (np.asarray(a) for a in drive_A_V(coils, jnp.moveaxis(B, 0, -1), jnp.moveaxis(dB, 0, -1)))
        I_pk, U_pk = np.abs(I).max(axis=-1), np.abs(U).max(axis=-1)
    if not (np.all(np.isfinite(I_pk)) and np.all(np.isfinite(U_pk))):
        raise ValueError("check_field_program: the field program is not finite")
    I_max = np.asarray(coils.current_limit_A, dtype=float)
    U_max = np.asarray(coils.voltage_limit_V, dtype=float)
    problems = []
    for i, ax in enumerate(AXIS_NAMES):
        ip, up = float(np.max(I_pk[i])), float(np.max(U_pk[i]))
        if ip > I_max[i] * (1 + 1e-12):
            problems.append(
                f"coil axis {ax!r} needs a peak current of {ip:.4g} A > current_limit_A[{i}] = {I_max[i]:.4g} A "
                f"(peak field {ip * float(coils.coil_constant_T_per_A[i]):.4g} T)")
        if up > U_max[i] * (1 + 1e-12):
            problems.append(
                f"coil axis {ax!r} needs a peak voltage of {up:.4g} V > voltage_limit_V[{i}] = {U_max[i]:.4g} V "
                f"(R I + L dI/dt; lower the frequency or amplitude)")
    if problems:
        raise ValueError("check_field_program: " + "; ".join(problems))
