"""Swimmer scale (helixjax.scale): the paper's swimmer is the unit, and the Brownian floor
is the transverse diffusion the plant itself produces over one camera period."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helixjax import presets, rotations as R, scale
from helixjax.fields import rotating_field
from helixjax.plant import PlantState
from helixjax.rollout import RolloutConfig, simulate_open_loop


def test_paper_swimmer_is_the_unit():
    _, info = presets.preset("shm")
    s = scale.swimmer_scale(info)
    assert s == scale.SwimmerScale(1.0, 1.0)  # snapped: the paper's settings exactly
    raw = scale.swimmer_scale(info, snap_rtol=0.0)
    assert raw.length == pytest.approx(1.0, rel=1e-3) and raw.time == pytest.approx(1.0, rel=1e-3)


def test_scale_follows_body_and_speed():
    """σ_L is the body-length ratio; σ_T the body-length travel time ratio (module docstring)."""
    _, info = presets.preset("abf")
    s = scale.swimmer_scale(info)
    L = scale.body_length_m(info)
    assert s.length == pytest.approx(L / scale.PAPER_BODY_LENGTH_M, rel=1e-12)
    assert s.speed == pytest.approx(info.propulsion_speed_m_s / scale.PAPER_SPEED_M_S, rel=1e-12)
    assert not s.is_paper()
    # a longer tail (more turns) lengthens the body by the added helix length
    _, info6 = presets.preset("abf", turns=6.0)
    assert scale.body_length_m(info6) - L == pytest.approx(3 * info.geometry["helix_length_m"] / 3.0, rel=1e-9)


def test_brownian_floor_is_the_plants_transverse_diffusion():
    """The floor equals the RMS transverse displacement of free abf swimmers over one period."""
    params, info = presets.preset("abf")
    params = params._replace(net_weight_N=jnp.asarray(0.0))
    n, period = 4000, 1.0 / info.camera_rate_Hz
    q = jnp.tile(R.quat_from_angles(0.0, 0.0, 0.0)[:, None], (1, n))
    cfg = RolloutConfig(dt_s=period / 40, substeps=40, n_frames=1, brownian=True)
    tr = simulate_open_loop(params, PlantState(jnp.zeros((3, n)), q), rotating_field(0.0, 0.0), cfg,
                            key=jax.random.PRNGKey(3))
    p = np.asarray(tr.position_m[-1])  # (3, n); the axis stays ≈ x (rotational diffusion ≪ 1 rad)
    rms_transverse = math.sqrt(np.mean(p[1] ** 2 + p[2] ** 2))
    A = np.asarray(params.mobility_ref)[:3, :3] * float(params.reference_viscosity_Pa_s / params.viscosity_Pa_s)
    floor = scale.brownian_floor_m(A, float(params.temperature_K), period)
    # sampling error of an RMS over n swimmers ≈ 1/sqrt(2n) ≈ 1.1 %
    assert rms_transverse == pytest.approx(floor, rel=0.05)


def test_bad_scale_input_is_named():
    _, info = presets.preset("shm")
    import dataclasses

    bad = dataclasses.replace(info, propulsion_speed_m_s=0.0)
    with pytest.raises(ValueError, match="propulsion speed"):
        scale.swimmer_scale(bad)
