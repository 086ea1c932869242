"""Files the controller reads and writes: gains.json and the identified model.json.

gains.json (written by ``helixjax tune``, read by ``follow``):
``{"format": "helixjax-gains", "version": 1, "kd1_per_m2": …, "kt1_per_m": …,
"kd2_per_m2": …, "kt2_per_m": …, "lam_T_s_per_rad": …, "heldout": {…}, …}`` —
extra keys allowed.  Gains kd in 1/m², kt in 1/m (arc-length scale, Prop. 4.1), λ in
T·s/rad (eq. 31).

model.json (format v1, ``helixjax identify``) as the swimmer model of the synthesis: the
controller's model (:class:`helixjax.swimmer.SwimmerParams`) takes the identified mobility [[A, D], [Dᵀ, C]] at its reference viscosity and the magnetic moment from
model.json; the fluid viscosity, net weight and disturbances come from the plant's
description (meta of the logs / the preset) because the controller runs in that fluid.
The compensation inclination is recomputed from the identified mobility at the run's
frequency (the file's δθi, valid at the logs' operating frequency, is reported only).
"""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np

from helixjax.model_file import model_to_mobility, read_model
from helixjax.swimmer import SwimmerParams

from .law import Gains

__all__ = ["read_gains", "write_gains", "GAIN_KEYS", "params_from_model_file"]

GAIN_KEYS = ("kd1_per_m2", "kt1_per_m", "kd2_per_m2", "kt2_per_m")


def read_gains(path):
    """:class:`helixjax.control.law.Gains` from a gains.json; ValueError naming the key."""
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read gains file ({exc})") from None
    if d.get("format") != "helixjax-gains" or d.get("version") != 1:
        raise ValueError(f"{path}: not a helixjax-gains version 1 file (keys 'format', 'version')")
    vals = {}
    for k in GAIN_KEYS:
        v = d.get(k)
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{path}: key {k!r} must be a finite number > 0; got {v!r}")
        vals[k] = float(v)
    lam = d.get("lam_T_s_per_rad")
    if lam is not None and (not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam <= 0):
        raise ValueError(f"{path}: key 'lam_T_s_per_rad' must be a finite number > 0; got {lam!r}")
    return Gains(**vals, lam_T_s_per_rad=None if lam is None else float(lam))


def write_gains(path, gains, **extra):
    d = {"format": "helixjax-gains", "version": 1}
    d.update({k: float(getattr(gains, k)) for k in GAIN_KEYS})
    if gains.lam_T_s_per_rad is not None:
        d["lam_T_s_per_rad"] = float(gains.lam_T_s_per_rad)
    d.update(extra)
    with open(path, "w") as f:
        json.dump(d, f, indent=2)
    return path


def params_from_model_file(path, base: SwimmerParams):
    """``(model_params, ModelFile)`` for the controller.

    The compensation inclination is *not* taken from the file: its δθi holds at the logs'
    own operating frequency, while the controller needs the identified model's hold angle at
    the frequency it runs at — :func:`helixjax.control.scenarios.default_follow_params` computes
    it from ``model_params`` (``delta_theta_i_rad=None``).  ``base`` provides the actual viscosity, net weight and disturbances; the moment keeps
    its direction in the body (along y_B) with the identified magnitude.
    """
    mf = read_model(path)
    M = np.asarray(model_to_mobility(mf), dtype=float)
    mom_dir = np.asarray(base.moment_body_A_m2, dtype=float)
    mom_dir = mom_dir / np.linalg.norm(mom_dir)
    params = base._replace(
        mobility_ref=jnp.asarray(M),
        reference_viscosity_Pa_s=jnp.asarray(float(mf.reference_viscosity_Pa_s)),
        moment_body_A_m2=jnp.asarray(mom_dir * float(mf.magnetic_moment_A_m2)),
    )
    return params, mf
