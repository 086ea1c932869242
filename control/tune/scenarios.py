"""Training and validation scenarios of the tuner (package docstring, "Scenarios"): random
starts, viscosity and disturbance spreads, camera noise; deterministic worst-case starts."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from .settings import DEFAULTS, DEG, TuneSettings, settings_length_scale
from ..closed_loop import chosen_point_offset_m
from ..scenarios import initial_states, start_poses

__all__ = ["Scenarios", "make_scenarios", "make_stress_scenarios"]

class Scenarios(NamedTuple):
    state0: object  # PlantState (3, N) / (4, N)
    plant: object  # SwimmerParams with per-swimmer viscosity (N,) and disturbance force (3, N)
    key: object  # PRNG key (camera noise)
    offset_m: np.ndarray
    heading_rad: np.ndarray


def make_scenarios(path, fp, true_params, info, n, seed, s: TuneSettings = DEFAULTS) -> Scenarios:
    """``n`` random scenarios (module docstring) from ``seed``."""
    if n < 1:
        raise ValueError(f"the scenario set is empty (batch {n}); need ≥ 1 scenario")
    rng = np.random.default_rng(seed)
    lo, hi = s.offset_range_m
    off = rng.uniform(lo, hi, n)
    head = rng.uniform(0.0, s.heading_max_rad, n)
    visc = float(info.viscosity_Pa_s) * rng.uniform(1.0 - s.viscosity_spread, 1.0 + s.viscosity_spread, n)
    u = rng.normal(size=(3, n))
    u /= np.linalg.norm(u, axis=0, keepdims=True)
    fmag = rng.uniform(0.0, s.disturbance_frac, n) * float(info.net_weight_N)
    state0 = initial_states(path, n, rng, offset_m=off, heading_error_rad=head,
                            delta_theta_i_rad=float(fp.law.delta_theta_i_rad),
                            reference_offset_m=float(chosen_point_offset_m(fp)), s_start_m=0.01 * settings_length_scale(s))
    plant = true_params._replace(viscosity_Pa_s=jnp.asarray(visc),
                                 disturbance_force_N=jnp.asarray(np.asarray(true_params.disturbance_force_N)[:, None] + u * fmag))
    return Scenarios(state0, plant, jax.random.PRNGKey(int(seed)), off, head)


def make_stress_scenarios(path, fp, true_params, info, n, seed, s: TuneSettings = DEFAULTS) -> Scenarios:
    """``n`` deterministic worst-case starts for the validation: the largest offset
    (``offset_range_m[1]``) below the path — directions spread over ±25° about −z_F — with the
    largest heading error (``heading_max_rad``) to alternating sides, nominal fluid, no
    disturbance force; the climb (T3) is hardest there."""
    if n < 1:
        raise ValueError(f"the scenario set is empty (batch {n}); need ≥ 1 scenario")
    s_start = 0.01 * settings_length_scale(s)
    ang = -0.5 * math.pi + (np.linspace(-25.0, 25.0, n) if n > 1 else np.zeros(1)) * DEG
    z0 = float(s.offset_range_m[1])
    side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    roll = np.random.default_rng(seed).uniform(0, 2 * np.pi, n)
    state0 = start_poses(path, s_start, ang, side, roll, z0, s.heading_max_rad, float(fp.law.delta_theta_i_rad),
                         float(chosen_point_offset_m(fp)))
    plant = true_params._replace(viscosity_Pa_s=jnp.asarray(np.full(n, float(info.viscosity_Pa_s))),
                                 disturbance_force_N=jnp.asarray(np.repeat(np.asarray(true_params.disturbance_force_N)[:, None], n, 1)))
    return Scenarios(state0, plant, jax.random.PRNGKey(int(seed)), np.full(n, z0), np.full(n, s.heading_max_rad))
