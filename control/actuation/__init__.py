"""Actuation and sensing around the law: the coils, the cameras, the frequency profiles.

* :mod:`.coils` — three Helmholtz pairs: field ↔ currents and voltages, limits (Algorithm 1's
  tension_conversion);
* :mod:`.sensing` — the camera model of the loop (latency, noise, dropped frames);
* :mod:`.profiles` — frequency (speed) profiles decoupled from the path (§5.2).
"""

from . import coils, profiles, sensing

__all__ = ["coils", "profiles", "sensing"]
