"""Gains of the control law (25)–(29) in SI units, and their similarity scaling.

kd in 1/m², kt in 1/m (the law is written in arc length; Prop. 4.1: each chained subsystem
is critically damped for kt² = 4 kd); λ in T·s/rad (the paper synthesis' eq. 31 gain).
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Gains"]


class Gains(NamedTuple):
    """Gains of the law (25)–(29): critically damped with a 4 mm length scale (the paper's swimmer)."""

    kd1_per_m2: float = 1.0 / 0.004**2
    kt1_per_m: float = 2.0 / 0.004
    kd2_per_m2: float = 1.0 / 0.004**2
    kt2_per_m: float = 2.0 / 0.004
    lam_T_s_per_rad: float | None = None  # None: λ* of synthesis.paper_gain_T_s_per_rad

    def scaled(self, length_scale: float) -> "Gains":
        """The same loop for a swimmer σ_L times the paper's (kd/σ_L², kt/σ_L; helixjax.scale)."""
        k = float(length_scale)
        return self._replace(kd1_per_m2=self.kd1_per_m2 / k**2, kt1_per_m=self.kt1_per_m / k,
                             kd2_per_m2=self.kd2_per_m2 / k**2, kt2_per_m=self.kt2_per_m / k)

