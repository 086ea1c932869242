"""The paper's §5.4 (boundary effects) in simulation, one concept per module.

* :mod:`.setup` — operating point (B0, f, δθi), constants, the wall table, :class:`Setup`.
* :mod:`.loop` — the closed loop (controller, memory, errors of O_G) and its jitted runners.
* :mod:`.contact_mode` — the contact-aware wrapper of the controller (lift-off torque bound).
* :mod:`.line` — Fig. 9: a line at distance δ from a vertical wall.
* :mod:`.contact` — Figs. 10–11: contact starts on the bottom and against the side wall.
* :mod:`.figures` — the two figures.

Entry point: ``python -m helixjax.experiments.wall_study`` (:mod:`helixjax.experiments.wall_study`).
"""
