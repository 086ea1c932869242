"""The path-following law: error kinematics in chained form, the feedback, its gains.

* :mod:`.chained_form` — Lemmas 4.1–4.2: the chained state z, the inputs (u1, u2, u3) and the
  steering map G, in closed form (the autodiff form kept as the test oracle);
* :mod:`.feedback` — Proposition 4.1, eqs. (25)–(29): the saturated law ``control_law`` and
  its parameters ``LawParams`` (``make_gains``), the kinematic closed loop;
* :mod:`.gains` — ``Gains`` in SI units (kd 1/m², kt 1/m, λ T·s/rad) and their scaling.

To change the law, edit :mod:`.feedback`; the loop (:mod:`helixjax.control.closed_loop`)
calls only ``control_law``.
"""

from . import chained_form, feedback, gains
from .feedback import KinematicRun, LawOutput, LawParams, control_law, make_gains, simulate_kinematic, steering_command
from .gains import Gains

__all__ = ["chained_form", "feedback", "gains", "Gains", "KinematicRun", "LawOutput", "LawParams", "control_law",
           "make_gains", "simulate_kinematic", "steering_command"]
