"""Swimmer scale: the factors that carry the paper's mm-scale settings to any swimmer.

The paper's experiments (§5) are set for its swimmer (the ``shm`` preset: a 20 mm body
swimming ≈ 3 mm/s at 2.3 Hz): 80 mm paths, starts 5 mm off, a 4 mm gain length, 50 µm
camera noise, a 0.5 mm convergence band.  Another swimmer follows *similar* experiments
when every length is scaled with its body and every time with its body-length travel
time (dynamic similarity of the kinematic loop, eq. 9 — driven by v, Ω_y, Ω_z — under

    length  ℓ → σ_L ℓ,        σ_L = L_body / L_body,paper
    time    t → σ_T t,        σ_T = (L_body / v) / (L_body / v)_paper

so speeds scale by σ_L/σ_T, rates (Ω_max, 1/filter times) by 1/σ_T, gains kd (1/m²) by
1/σ_L², kt (1/m) by 1/σ_L, the adaptation rate γ (1/(m·s)) by 1/(σ_L σ_T)).  For ``shm``
itself σ_L = σ_T = 1, so nothing changes; for ``abf`` (a 25 µm body at 16 µm/s)
σ_L ≈ 1.25·10⁻³, σ_T ≈ 0.24: the paper's line becomes 100 µm swum in ≈ 7 s.

``L_body`` is the body's extent along x_B (helix tail end to the head's nose) and ``v`` the
propulsion speed at the operating frequency (:class:`~helixjax.presets.PresetInfo`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .vision.render import geometry_from_info

__all__ = ["SwimmerScale", "PAPER_BODY_LENGTH_M", "PAPER_SPEED_M_S", "body_length_m", "swimmer_scale",
           "brownian_floor_m", "display_unit"]

# the paper's swimmer (shm preset, helixjax.presets): body extent and propulsion speed at 2.3 Hz
PAPER_BODY_LENGTH_M = 0.0200
PAPER_SPEED_M_S = 2.964e-3


class SwimmerScale(NamedTuple):
    """σ_L (m per paper-m) and σ_T (s per paper-s); see the module docstring."""

    length: float = 1.0
    time: float = 1.0

    @property
    def speed(self) -> float:
        """σ_L/σ_T: (m/s) per paper-(m/s)."""
        return self.length / self.time

    def is_paper(self, rtol: float = 0.05) -> bool:
        """Within ``rtol`` of the paper's scale in length and time."""
        return abs(math.log(self.length)) < rtol and abs(math.log(self.time)) < rtol


def body_length_m(info) -> float:
    """Body extent along x_B (m): helix tail end to the head's nose."""
    g = geometry_from_info(info)
    return float(g.head_centre_x_m + g.head_radius_m - g.tail_start_x_m)


def swimmer_scale(info, snap_rtol: float = 1e-3) -> SwimmerScale:
    """:class:`SwimmerScale` of a preset (``PresetInfo``) against the paper's swimmer.

    A swimmer within ``snap_rtol`` of the paper's in both factors gets exactly (1, 1): the
    paper's settings are used as they are, not perturbed in their sixth digit.

    Raises ``ValueError`` when the body length or the propulsion speed is not a positive
    finite number (a swimmer that does not swim at its operating frequency has no scale).
    """
    L = body_length_m(info)
    v = float(info.propulsion_speed_m_s)
    if not (math.isfinite(L) and L > 0):
        raise ValueError(f"preset {info.name!r}: body length {L!r} m must be > 0")
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"preset {info.name!r}: propulsion speed {v!r} m/s at {info.operating_frequency_Hz} Hz "
                         "must be > 0 to scale the experiments")
    sL = L / PAPER_BODY_LENGTH_M
    sT = (L / v) / (PAPER_BODY_LENGTH_M / PAPER_SPEED_M_S)
    sc = SwimmerScale(sL, sT)
    return SwimmerScale() if sc.is_paper(snap_rtol) else sc


def display_unit(length_m: float):
    """``(factor, name)`` to show lengths of the size of ``length_m``: mm from 1 mm up, µm below
    (figures and reports of the micro swimmer read in µm)."""
    return (1e3, "mm") if length_m >= 1e-3 else (1e6, "µm")


def brownian_floor_m(translational_mobility_m_per_N_s, temperature_K, period_s):
    """RMS distance to the path (m) that a perfect controller acting once per ``period_s``
    leaves under thermal motion: the transverse displacement diffused over one period,

        d_floor = sqrt(2 k_B T (A_yy + A_zz) Δt)

    (fluctuation–dissipation: ⟨δp_i²⟩ = 2 k_B T A_ii Δt per transverse body axis; the axial
    component moves along the path and does not count).  ``translational_mobility_m_per_N_s``
    is the 3×3 block A (body frame, x along the axis).
    """
    from .swimmer import BOLTZMANN_J_PER_K

    A = translational_mobility_m_per_N_s
    return math.sqrt(2.0 * BOLTZMANN_J_PER_K * float(temperature_K) * (float(A[1][1]) + float(A[2][2])) * float(period_s))
