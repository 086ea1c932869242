"""helixjax.identify — fit the swimmer model (mobility C, D, A; compensation angles) to logs.

Installed as ``helixjax.identify`` (pyproject package-dir).  Modules, one concept each:

* :mod:`.parametrization` — θ ↦ mobility (log-Cholesky C, scaled A and D), known quantities.
* :mod:`.windows` — multiple shooting: logs cut into windows starting at the observed pose.
* :mod:`.loss` — windowed residuals through the core rollout, robust (Huber/Cauchy) loss.
* :mod:`.fit` — Adam warm-up (optax) and Levenberg–Marquardt with a Schur complement.
* :mod:`.uncertainty` — standard errors, correlations, identifiability warnings.
* :mod:`.compensation` — δθi, δθd from the fitted model's steady state.
* :mod:`.api` — ``fit_logs(logs, config) -> FitResult``.
* :mod:`.excite` — experiment design, simulation of a log, program.csv.
* :mod:`.cli` — ``helixjax identify`` and ``helixjax excite``.
"""

from .api import FitConfig, FitResult, check_follows_field, fit_logs, fit_windows_batch, operating_point, prepare
from .excite import design_excitation, read_program, simulate_log, truth_dict, write_program
from .parametrization import (PHYSICAL_NAMES, make_parametrization, mobility_from_theta, mobility_values,
                              perturbed_mobility, physical_values)

__all__ = [
    "FitConfig", "FitResult", "fit_logs", "fit_windows_batch", "prepare", "check_follows_field", "operating_point",
    "design_excitation", "simulate_log", "write_program", "read_program", "truth_dict",
    "make_parametrization", "mobility_from_theta", "physical_values", "perturbed_mobility", "mobility_values",
    "PHYSICAL_NAMES",
]
