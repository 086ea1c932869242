"""Swimmer presets: ``preset("shm" | "abf", **overrides) -> (SwimmerParams, PresetInfo)``.

The mobility comes from :mod:`helixjax.rft` (Lighthill RFT tail + Stokes sphere head,
about O_G), the magnetic moment from the magnet volume, the net weight from the
densities.  Derived operating numbers are computed with the helpers below and
stored in :class:`PresetInfo`.

Body origin O_G.  The presets put O_G at the *centre of net weight*
x_W = Σ (ρ_i − ρ_f) V_i x_i / Σ (ρ_i − ρ_f) V_i (tail, head shell, magnet): gravity and
buoyancy then reduce exactly to the pure force F = −W ẑ at O_G with no torque, which is
the plant's model (SwimmerParams has a net weight but no gravitational torque).  The
paper calls O_G the centre of mass; in Stokes flow inertia is absent, so the mass centre
plays no role and the net-weight centre is the point that makes the model exact.

Model equations of the helpers (body frame, mobility at the actual viscosity
M = [[A, D], [Dᵀ, C]] = mobility_at(params)):

* Synchronous spin with the axis held (steering supplies the transverse torque):
  Ω_B = ω x_B, ω = 2πf.  Eliminating T from [v; Ω] = M [F; T] gives
  T = C⁻¹(Ω − Dᵀ F) and

      v_B = (A − D C⁻¹ Dᵀ) F + D C⁻¹ Ω = A′ F + ω (D C⁻¹) e_x.

  The propulsion speed is v_p = ω (D C⁻¹)_xx (the force-free swimming speed at the
  prescribed spin; the transverse part of ω D C⁻¹ e_x rotates with the roll and
  averages out — the wobble).  A′ = (R_FU)⁻¹ is the translational mobility at fixed
  rotation.  Averaged over the roll (the body turns about x_B once per field turn, the
  world weight turns in body coordinates), A′ acts as a′_∥ x xᵀ + a′_⊥ (I − x xᵀ) with
  a′_∥ = A′_xx, a′_⊥ = (A′_yy + A′_zz)/2.
* Hold inclination (weight compensation, paper §5.6).  With the axis θ above the
  horizontal and F = −W ẑ, the roll-averaged vertical velocity is

      v_z(θ) = v_p sin θ − W (a′_∥ sin²θ + a′_⊥ cos²θ),

  and v_z = 0 at u = sin θ = 2 a′_⊥ W / (v_p + √(v_p² − 4 (a′_∥ − a′_⊥) a′_⊥ W²))
  (the smaller root).  The velocity is then horizontal, so δθi (angle between the axis
  and the velocity) equals θ.  Hold is possible only above
  f_min = W min_u [(a′_∥ − a′_⊥) u + a′_⊥/u] / (2π (D C⁻¹)_xx), u ∈ (0, 1].
  Neglected: the y_B (along m) component of T = C⁻¹(Ω − DᵀF), which a torque m × B
  cannot supply; PresetInfo reports its size relative to m B0 (it is small).
* Step-out.  A torque m × B is ⊥ m = m y_B, i.e. lies in the body x–z plane.  Spinning
  synchronously about x_B with no precession (Ω_x = ω, Ω_z = 0, force-free) needs
  T_xz = C_xz⁻¹ (ω, 0)ᵀ with C_xz = [[c11, c13], [c31, c33]]; the field supplies at most
  |T| = m B0, so

      f_so = m B0 / (2π ‖C_xz⁻¹ e_x‖)  (= c11 m B0 / 2π when c13 = 0; ≤ λ_max(C_xz) m B0 / 2π).

Units: SI throughout (m, s, kg, N, T, A·m², Pa·s).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import jax
import jax.numpy as jnp

from .rft import helix_mobility, rft_coefficients
from .swimmer import SwimmerParams, make_swimmer, mobility_at

__all__ = [
    "PresetInfo",
    "preset",
    "preset_names",
    "f_step_out_Hz",
    "hold_inclination_rad",
    "propulsion_speed_per_Hz",
    "held_spin_terms",
    "sedimentation_speeds_m_s",
    "min_hold_frequency_Hz",
    "MU0",
    "GRAVITY_M_S2",
]

MU0 = 4e-7 * math.pi  # vacuum permeability, T·m/A
GRAVITY_M_S2 = 9.81


@dataclasses.dataclass(frozen=True)
class PresetInfo:
    """Static description of a preset and its derived operating numbers (SI).

    Derived numbers are evaluated at ``viscosity_Pa_s`` (the actual fluid) and
    ``operating_frequency_Hz`` unless the field name says otherwise.
    """

    name: str
    description: str
    reference_viscosity_Pa_s: float
    viscosity_Pa_s: float
    temperature_K: float
    B0_T: float
    operating_frequency_Hz: float
    delta_theta_i_hold_rad: float  # axis inclination (= δθi) holding altitude at the operating frequency
    step_out_Hz: float  # f_so at viscosity_Pa_s and B0_T
    step_out_Hz_simple: float  # c11 m B0 / 2π (ignores c13)
    propulsion_speed_per_Hz_m: float  # v_p / f along x_B (m per field turn)
    propulsion_speed_m_s: float  # v_p at the operating frequency
    sedimentation_speed_m_s: float  # torque-free, axis horizontal, roll-averaged: W (A_yy + A_zz)/2
    sedimentation_speed_axial_m_s: float  # torque-free, axis vertical: W A_xx
    hold_speed_m_s: float  # horizontal speed while holding altitude at the operating frequency
    min_hold_frequency_Hz: float  # below it no inclination holds altitude
    unsupplied_torque_fraction: float  # max over roll of |T_y| / (m B0) in the held-axis model
    hold_torque_fraction: float  # max over roll of |T| / (m B0) needed to spin and hold the axis (< 1 to be feasible)
    recommended_dt_s: float
    camera_rate_Hz: float
    brownian: bool
    net_weight_N: float
    magnetic_moment_A_m2: float
    mobility_structure: dict  # relative sizes of the off-pattern entries (c12, c23, ...)
    geometry: dict  # every assumed input, SI
    table3: tuple = ()  # shm: derived numbers at the paper's Table 3 (viscosity, frequency) pairs
    notes: str = ""


# --------------------------------------------------------------------------------------
# Default geometries (every key can be overridden through ``preset(name, key=value)``).
# --------------------------------------------------------------------------------------

_SHM = dict(
    # fluid: glycerol 99.99 %, 20 °C (paper Table 3)
    reference_viscosity_Pa_s=1.412,
    viscosity_Pa_s=1.412,
    fluid_density_kg_m3=1.26e3,
    temperature_K=293.15,
    # helical tail, 3D printed (VisiJet M3-black acrylate photopolymer, cured ~1.18 g/cm³)
    helix_radius_m=2.0e-3,
    pitch_m=5.0e-3,
    turns=3.0,
    filament_radius_m=0.5e-3,
    body_density_kg_m3=1.18e3,
    # head: printed resin sphere holding a cylindrical NdFeB magnet, magnetised ⊥ axis (+y_B)
    head_radius_m=2.5e-3,
    magnet_diameter_m=3.0e-3,
    magnet_length_m=2.0e-3,
    magnet_remanence_T=1.2,
    magnet_density_kg_m3=7.5e3,
    # actuation and observation
    B0_T=4.0e-3,
    operating_frequency_Hz=2.3,
    camera_rate_Hz=25.0,
    brownian=False,
)

_ABF = dict(
    # fluid: water, 20 °C
    reference_viscosity_Pa_s=1.0e-3,
    viscosity_Pa_s=1.0e-3,
    fluid_density_kg_m3=0.998e3,
    temperature_K=293.0,
    # ~30 µm artificial bacterial flagellum (Zhang et al. 2009 scale): helical ribbon
    # modelled as a round filament of equal drag scale
    helix_radius_m=1.5e-6,
    pitch_m=7.0e-6,
    turns=3.0,
    filament_radius_m=0.3e-6,
    body_density_kg_m3=1.05e3,  # polymer helix with thin magnetic coating: nearly buoyant
    # soft-magnetic head (Ni/Cr plate) modelled as a sphere; its in-plane shape anisotropy
    # magnetisation ⊥ axis treated as a permanent moment of order 1e-13 A·m²
    head_radius_m=2.0e-6,
    head_density_kg_m3=1.05e3,
    magnetic_moment_A_m2=1.0e-13,
    B0_T=2.0e-3,
    operating_frequency_Hz=10.0,
    camera_rate_Hz=25.0,
    brownian=True,
)

_PRESETS = {"shm": _SHM, "abf": _ABF}

_TABLE3 = ((1.412, 2.3), (1.150, 2.5), (0.939, 3.0))  # paper Table 3 (Pa·s, Hz), 20 °C


def preset_names() -> tuple[str, ...]:
    return tuple(_PRESETS)


# --------------------------------------------------------------------------------------
# Helpers on SwimmerParams (single swimmer or trailing batch axes)
# --------------------------------------------------------------------------------------


def _blocks(params: SwimmerParams):
    """A, D, C at the actual viscosity with batch axes moved first: (..., 3, 3)."""
    M = jnp.moveaxis(jnp.asarray(mobility_at(params)), (0, 1), (-2, -1))
    return M[..., :3, :3], M[..., :3, 3:], M[..., 3:, 3:]


def held_spin_terms(params: SwimmerParams):
    """(D C⁻¹)_xx (m/rad), a′_∥, a′_⊥ (m/(N·s)) of the held-axis spin model (module docstring):
    A′ = A − D C⁻¹ Dᵀ, a′_∥ = A′_xx, a′_⊥ = (A′_yy + A′_zz)/2, at the swimmer's viscosity; batch
    axes of the parameters carried.  The one home of these terms (open loop, excitation, follow)."""
    A, D, C = _blocks(params)
    DCi = jnp.swapaxes(jnp.linalg.solve(C, jnp.swapaxes(D, -1, -2)), -1, -2)  # D C⁻¹ (C symmetric)
    Ap = A - DCi @ jnp.swapaxes(D, -1, -2)
    return DCi[..., 0, 0], Ap[..., 0, 0], 0.5 * (Ap[..., 1, 1] + Ap[..., 2, 2])


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def propulsion_speed_per_Hz(params: SwimmerParams):
    """v_p / f = 2π (D C⁻¹)_xx in m per field turn (positive: forward along +x_B)."""
    k, _, _ = held_spin_terms(params)
    return 2.0 * jnp.pi * k


def sedimentation_speeds_m_s(params: SwimmerParams):
    """Torque-free sedimentation speeds (horizontal axis: W (A_yy + A_zz)/2; vertical axis: W A_xx)."""
    A, _, _ = _blocks(params)
    W = jnp.asarray(params.net_weight_N)
    return W * 0.5 * (A[..., 1, 1] + A[..., 2, 2]), W * A[..., 0, 0]


def hold_inclination_rad(params: SwimmerParams, freq_Hz):
    """Axis inclination θ (= δθi) at which a swimmer spinning at ``freq_Hz`` holds altitude.

    Roll-averaged held-axis model (module docstring):
    u = sin θ = 2 a′_⊥ W / (v_p + √(v_p² − 4 (a′_∥ − a′_⊥) a′_⊥ W²)), v_p = 2πf (D C⁻¹)_xx.
    Zero weight gives 0; a buoyant swimmer (W < 0) gets a negative (nose-down) angle.  Where no inclination holds altitude (f below
    :func:`min_hold_frequency_Hz`) the result is NaN; an eager (non-traced) call raises
    ValueError instead.  jit/grad-safe; batch axes of ``params`` are kept.
    """
    k, apar, aper = held_spin_terms(params)
    W = jnp.asarray(params.net_weight_N)
    vp = 2.0 * jnp.pi * jnp.asarray(freq_Hz) * k
    disc = vp * vp - 4.0 * (apar - aper) * aper * W * W
    ok = (disc >= 0) & (vp > 0)
    den = vp + jnp.sqrt(jnp.where(ok, disc, 1.0))
    u = jnp.where(ok, 2.0 * aper * W / jnp.where(ok, den, 1.0), jnp.nan)
    ok = ok & (jnp.abs(u) <= 1.0)
    theta = jnp.where(ok, jnp.arcsin(jnp.clip(u, -1.0, 1.0)), jnp.nan)
    if _is_concrete(theta) and bool(jnp.any(jnp.isnan(theta))):
        raise ValueError(
            f"freq_Hz={np.asarray(freq_Hz)} is too low: no inclination holds altitude "
            f"(see min_hold_frequency_Hz) or the propulsion is not forward"
        )
    return theta


def min_hold_frequency_Hz(params: SwimmerParams):
    """f_min = |W| min_{u∈(0,1]} [(a′_∥ − a′_⊥) u + a′_⊥/u] / (2π (D C⁻¹)_xx) (Hz)."""
    k, apar, aper = held_spin_terms(params)
    W = jnp.asarray(params.net_weight_N)
    d = apar - aper
    ustar = jnp.sqrt(jnp.where(d > 0, aper / jnp.where(d > 0, d, 1.0), 4.0))
    g = jnp.where(ustar < 1.0, 2.0 * jnp.sqrt(jnp.abs(aper * d)), apar)
    return jnp.abs(W) * g / (2.0 * jnp.pi * k)


def f_step_out_Hz(params: SwimmerParams, B0_T):
    """Step-out frequency f_so = λ_max(C_xz) m B0 / 2π, C at the actual viscosity (Hz).

    C_xz = [[c11, c13], [c31, c33]]: the magnetic torque m × B lies in the body x–z
    plane (⊥ m), so a steady synchronous rotation ω u has ω u = C_xz T with |T| ≤ m B0
    and u in that plane; the fastest reachable rate is m B0 times the largest
    eigenvalue of the symmetric C_xz, reached when the body spins about the
    corresponding eigenvector (tilted from x_B by the wobble angle ≈ c13/(c11 − c33)).
    Equals c11 m B0 / 2π when c13 = 0.  Checked against the full plant in
    tests/test_physics.py::test_step_out_frequency_matches_plant.
    """
    _, _, C = _blocks(params)
    a, b, d = C[..., 0, 0], 0.5 * (C[..., 0, 2] + C[..., 2, 0]), C[..., 2, 2]
    lam = 0.5 * (a + d) + jnp.sqrt(0.25 * (a - d) ** 2 + b * b)
    m = jnp.linalg.norm(jnp.asarray(params.moment_body_A_m2), axis=0)
    return lam * m * jnp.asarray(B0_T) / (2.0 * jnp.pi)


# --------------------------------------------------------------------------------------
# Preset construction
# --------------------------------------------------------------------------------------


def _nice_floor(x: float) -> float:
    """Largest value ≤ x of the form {1, 2, 5} × 10^k."""
    e = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**e <= x * (1 + 1e-12):
            return m * 10.0**e
    return 10.0 ** (e - 1) * 5.0


def _build(name: str, g: dict):
    for key, v in g.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if not math.isfinite(v) or v < 0 or (v == 0 and key != "temperature_K"):
            raise ValueError(f"preset {name!r}: {key} must be a finite number > 0; got {v!r}")
    rho_f = g["fluid_density_kg_m3"]
    N, p, R, b, a = g["turns"], g["pitch_m"], g["helix_radius_m"], g["filament_radius_m"], g["head_radius_m"]
    L = N * p
    x_head = 0.5 * L + a  # head sphere touches the end plane of the helix, in front (+x_B)
    V_tail = math.pi * b * b * N * math.hypot(p, 2 * math.pi * R)
    V_head = 4.0 / 3.0 * math.pi * a**3
    parts = [("tail", V_tail, g["body_density_kg_m3"], 0.0)]
    if "magnet_diameter_m" in g:  # permanent magnet: m = Br V / μ0
        V_mag = math.pi * g["magnet_diameter_m"] ** 2 / 4.0 * g["magnet_length_m"]
        if V_mag >= V_head:
            raise ValueError(f"preset {name!r}: the magnet ({V_mag:g} m³) does not fit in the head sphere ({V_head:g} m³)")
        moment = g["magnet_remanence_T"] * V_mag / MU0
        parts += [("head_shell", V_head - V_mag, g["body_density_kg_m3"], x_head),
                  ("magnet", V_mag, g["magnet_density_kg_m3"], x_head)]
    else:
        moment = g["magnetic_moment_A_m2"]
        parts += [("head", V_head, g.get("head_density_kg_m3", g["body_density_kg_m3"]), x_head)]
    w = [(rho - rho_f) * GRAVITY_M_S2 * V for _, V, rho, _ in parts]
    W = sum(w)
    mass = sum(V * rho for _, V, rho, _ in parts)
    x_mass = sum(V * rho * x for _, V, rho, x in parts) / mass
    x_origin = sum(wi * x for wi, (_, _, _, x) in zip(w, parts)) / W if abs(W) > 1e-300 else x_mass
    mu_ref = g["reference_viscosity_Pa_s"]
    M = helix_mobility(mu_ref, R, p, N, b, a, x_head, origin_offset_m=x_origin, n_quad=g.get("n_quad", 32))
    params = make_swimmer(
        M,
        (0.0, moment, 0.0),
        reference_viscosity_Pa_s=mu_ref,
        viscosity_Pa_s=g["viscosity_Pa_s"],
        net_weight_N=W,
        temperature_K=g["temperature_K"],
    )
    geometry = dict(g)
    xi_t, xi_n = rft_coefficients(mu_ref, R, p, b)
    geometry.update(
        helix_length_m=L,
        pitch_angle_rad=math.atan2(2 * math.pi * R, p),
        head_centre_x_m=x_head,
        origin_x_m=x_origin,
        centre_of_mass_x_m=x_mass,
        positions_note="x along the axis from the helix midpoint; O_G = centre of net weight",
        volumes_m3={k: V for k, V, _, _ in parts},
        mass_kg=mass,
        net_weight_N=W,
        magnetic_moment_A_m2=moment,
        rft_xi_t_ref=xi_t,
        rft_xi_n_ref=xi_n,
        drag_model="lighthill RFT tail + Stokes sphere head, no head–tail interaction",
    )
    return params, geometry, moment, W


def _structure(M):
    """Off-pattern entries of C (paper form: c12 = c23 = 0) relative to the diagonal scale."""
    C = M[3:, 3:]
    s = np.sqrt(np.abs(np.diag(C)))
    Cn = C / s[:, None] / s[None, :]
    A = M[:3, :3]
    sa = np.sqrt(np.abs(np.diag(A)))
    An = A / sa[:, None] / sa[None, :]
    return {"c12_rel": float(Cn[0, 1]), "c13_rel": float(Cn[0, 2]), "c23_rel": float(Cn[1, 2]),
            "a12_rel": float(An[0, 1]), "a13_rel": float(An[0, 2]), "a23_rel": float(An[1, 2])}


def _held_torque_fractions(params, freq_Hz, B0_T, theta):
    """max over roll of |T_y| / (m B0) and of |T| / (m B0), T = C⁻¹(Ω − Dᵀ F), Ω = ω e_x, F = −W ẑ (body)."""
    A, D, C = (np.asarray(x) for x in _blocks(params))
    W = float(params.net_weight_N)
    m = float(np.linalg.norm(np.asarray(params.moment_body_A_m2)))
    om = 2 * math.pi * freq_Hz
    psi = np.linspace(0, 2 * math.pi, 73)
    # world up in body coords for axis inclined by θ and roll ψ
    up = np.stack([np.full_like(psi, math.sin(theta)), -math.cos(theta) * np.sin(psi), math.cos(theta) * np.cos(psi)])
    F = -W * up
    T = np.linalg.solve(C, om * np.array([1.0, 0, 0])[:, None] - D.T @ F)
    return float(np.abs(T[1]).max() / (m * B0_T)), float(np.linalg.norm(T, axis=0).max() / (m * B0_T))


def _derive(params, g, moment, W):
    f, B0 = g["operating_frequency_Hz"], g["B0_T"]
    M = np.asarray(mobility_at(params))
    vpf = float(propulsion_speed_per_Hz(params))
    sed_h, sed_v = (float(x) for x in sedimentation_speeds_m_s(params))
    fmin = float(min_hold_frequency_Hz(params))
    if f > fmin:
        theta = float(hold_inclination_rad(params, f))
        _, apar, aper = (float(x) for x in held_spin_terms(params))
        vp = vpf * f
        hold_speed = (vp - apar * W * math.sin(theta)) * math.cos(theta) + aper * W * math.sin(theta) * math.cos(theta)
    else:
        theta, hold_speed = float("nan"), float("nan")
    fso = float(f_step_out_Hz(params, B0))
    C = M[3:, 3:]
    fso_simple = C[0, 0] * moment * B0 / (2 * math.pi)
    # dt: ≥ 40 steps per field turn and ≤ 0.1 / (fastest magnetic alignment rate m B0 λmax(C))
    k_mag = moment * B0 * float(np.linalg.eigvalsh(C).max())
    dt = _nice_floor(min(1.0 / (40.0 * f), 0.1 / k_mag))
    untorque, holdtorque = _held_torque_fractions(params, f, B0, theta if math.isfinite(theta) else 0.0)
    return dict(
        delta_theta_i_hold_rad=theta,
        step_out_Hz=fso,
        step_out_Hz_simple=fso_simple,
        propulsion_speed_per_Hz_m=vpf,
        propulsion_speed_m_s=vpf * f,
        sedimentation_speed_m_s=sed_h,
        sedimentation_speed_axial_m_s=sed_v,
        hold_speed_m_s=hold_speed,
        min_hold_frequency_Hz=fmin,
        unsupplied_torque_fraction=untorque,
        hold_torque_fraction=holdtorque,
        recommended_dt_s=dt,
        mobility_structure=_structure(M),
    )


_DESCRIPTIONS = {
    "shm": (
        "Scaled-up helical microswimmer in glycerol (paper §2, §5): 3D-printed right-handed helix "
        "(radius 2 mm, pitch 5 mm, 3 turns, filament Ø1 mm, VisiJet M3-black ~1.18e3 kg/m³) with a "
        "resin sphere head (Ø5 mm) holding a Ø3×2 mm NdFeB magnet (Br 1.2 T, 7.5e3 kg/m³) magnetised "
        "⊥ axis; glycerol 1.412 Pa·s, 1.26e3 kg/m³, 20 °C; Helmholtz field B0 = 4 mT at 2.3 Hz. "
        "Geometry chosen (the paper gives none) so that δθi at 2.3 Hz lies in the paper's 40–60° "
        "band and step-out is well above every Table 3 frequency."
    ),
    "abf": (
        "~30 µm artificial bacterial flagellum in water (1e-3 Pa·s, 293 K): right-handed helix radius "
        "1.5 µm, pitch 7 µm, 3 turns, filament radius 0.3 µm, spherical soft-magnetic head radius 2 µm "
        "treated as a permanent moment 1e-13 A·m² ⊥ axis; body density 1.05e3 kg/m³ (nearly neutrally "
        "buoyant); B0 = 2 mT at 10 Hz; Brownian motion matters (brownian=True)."
    ),
}


def preset(name: str, **overrides: Any) -> tuple[SwimmerParams, PresetInfo]:
    """Build a named swimmer: ``(SwimmerParams, PresetInfo)``.

    ``name``: ``"shm"`` or ``"abf"``.  ``overrides``: any geometry/operating key of the preset
    (see ``PresetInfo.geometry``), e.g. ``viscosity_Pa_s=0.939`` (the mobility stays at the
    reference viscosity; ``SwimmerParams.viscosity_Pa_s`` and the derived numbers use the new
    one), ``operating_frequency_Hz=3.0``, ``B0_T=5e-3``, ``turns=4``; ``mobility_method="rs"`` takes
    the mobility from the regularized-Stokeslet solver instead of RFT (needs float64; the default
    stays ``"rft"``).  Raises ValueError for an
    unknown name or override key, or a non-positive value.

    Assumed geometries (the paper gives none; all right-handed, head in front at +x_B,
    m along +y_B, O_G at the centre of net weight):

    ========  ==========================================  ======================================
    preset    tail (radius, pitch, turns, filament r)      head / magnet / operating point
    ========  ==========================================  ======================================
    shm       2 mm, 5 mm, 3, 0.5 mm; resin 1.18e3 kg/m³    resin sphere r 2.5 mm holding NdFeB
              glycerol 1.412 Pa·s, 1.26e3 kg/m³, 20 °C     Ø3×2 mm (Br 1.2 T → m = Br V/μ0 =
                                                            0.0135 A·m², 7.5e3 kg/m³); 4 mT, 2.3 Hz
    abf       1.5 µm, 7 µm, 3, 0.3 µm; 1.05e3 kg/m³        sphere r 2 µm, m = 1e-13 A·m²
              water 1e-3 Pa·s, 0.998e3 kg/m³, 293 K        (soft magnet as permanent); 2 mT, 10 Hz
    ========  ==========================================  ======================================
    """
    if not isinstance(name, str) or name.lower() not in _PRESETS:
        raise ValueError(f"name must be one of {sorted(_PRESETS)}; got {name!r}")
    name = name.lower()
    g = dict(_PRESETS[name])
    allowed = set(g) | {"n_quad"}
    overrides = dict(overrides)
    mobility_method = overrides.pop("mobility_method", "rft")
    if mobility_method not in ("rft", "rs"):
        raise ValueError(f"preset {name!r}: mobility_method must be 'rft' (default) or 'rs'; got {mobility_method!r}")
    for key, val in overrides.items():
        if key not in allowed:
            raise ValueError(f"preset {name!r}: unknown override {key!r}; valid keys: {sorted(allowed)}")
        g[key] = val if isinstance(val, (bool, str)) else float(val) if key != "n_quad" else int(val)
    params, geometry, moment, W = _build(name, g)
    if mobility_method == "rs":  # regularized-Stokeslet mobility of the same geometry (helixjax.stokes_solver)
        from .stokes_geometry import StokesGeometry, default_resolution
        from .stokes_solver import mobility as _rs_mobility

        sg = StokesGeometry(*(jnp.asarray(float(x), dtype=jnp.float64) for x in (
            g["helix_radius_m"], g["pitch_m"], g["turns"], g["filament_radius_m"], 1.0, g["head_radius_m"],
            geometry["head_centre_x_m"], geometry["origin_x_m"], g["reference_viscosity_Pa_s"])))
        M_rs = np.asarray(_rs_mobility(sg, default_resolution(sg)), dtype=float)
        params = params._replace(mobility_ref=jnp.asarray(M_rs))
        geometry["drag_model"] = "regularized Stokeslets (helixjax.stokes_solver): filament-tube surface + head surface"
    d = _derive(params, g, moment, W)
    table3 = ()
    if name == "shm":
        rows = []
        for mu, f in _TABLE3:
            pv = params._replace(viscosity_Pa_s=jnp.asarray(mu))
            try:
                th = float(hold_inclination_rad(pv, f))
            except ValueError:
                th = float("nan")
            rows.append(dict(viscosity_Pa_s=mu, frequency_Hz=f, delta_theta_i_hold_rad=th,
                             step_out_Hz=float(f_step_out_Hz(pv, g["B0_T"])),
                             propulsion_speed_m_s=float(propulsion_speed_per_Hz(pv)) * f))
        table3 = tuple(rows)
    info = PresetInfo(
        name=name,
        description=_DESCRIPTIONS[name] + (f" Overrides: {overrides}." if overrides else ""),
        reference_viscosity_Pa_s=float(g["reference_viscosity_Pa_s"]),
        viscosity_Pa_s=float(g["viscosity_Pa_s"]),
        temperature_K=float(g["temperature_K"]),
        B0_T=float(g["B0_T"]),
        operating_frequency_Hz=float(g["operating_frequency_Hz"]),
        camera_rate_Hz=float(g["camera_rate_Hz"]),
        brownian=bool(g["brownian"]),
        net_weight_N=float(W),
        magnetic_moment_A_m2=float(moment),
        geometry=geometry,
        table3=table3,
        notes=(
            "Derived numbers use the roll-averaged held-axis spin model and "
            "f_so = m B0 / (2π ‖C_xz⁻¹ e_x‖) (helixjax.presets docstring). RFT neglects head–tail and "
            "turn–turn hydrodynamic interaction: against the regularized-Stokeslet solver (mobility_method='rs') "
            "its shm mobility is off by up to 3.5× (A_xx), see docs/hydrodynamics.md."
        ),
        **d,
    )
    return params, info
