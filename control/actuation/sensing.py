"""Camera model: what the controller sees of the swimmer at each camera frame.

The rig's two cameras (top and side) give, once per frame (default 25 Hz, one controller
call per frame of :func:`helixjax.rollout.rollout`), the position of O_G and the axis
angles (θd, θi) of eq. (32).  The roll about the axis is not observed.  Model, per frame k:

* latency: the measurement available at frame k is the pose of frame k − ℓ
  (ℓ = ``latency_frames``, default 1: image transfer + tracking take one period);
* noise: p̂ = p + N(0, σ_p² I), θ̂d = wrap(θd + N(0, σ_a²)), θ̂i = clip(θi + N(0, σ_a²), ±π/2)
  (σ_p = 50 µm, σ_a = 1° by default; independent draws per frame and coordinate);
* dropped frames: with probability ``drop_probability`` the tracker loses the swimmer; the
  last delivered measurement is held and ``valid`` is False (the log's `valid` column).

Randomness: the draws of one frame are a (6[, N]) array (:func:`draw_noise`: five standard
normals — p, θd, θi — and one uniform for the drop), drawn once per frame for a whole batch
(the rollout's ``draw_batch`` hook) or from a per-swimmer key; :func:`measure` takes either.

Everything is a pure function of (sensor_state, true_state, key): jit-, vmap- and
grad-safe (the gradient flows through the held/delayed values; the noise is additive).
Shapes: one swimmer, position (3,), quaternion (4,); vmap for batches.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from helixjax.plant import PlantState
from helixjax.rotations import angles_from_axis, axis_from_angles, rotate
from helixjax.vision.camera_model import observe

__all__ = ["SensorConfig", "SensorState", "Measurement", "true_measurement", "init_sensor", "measure",
           "check_sensor_config", "draw_noise", "NOISE_SIZE"]

NOISE_SIZE = 6  # draws per swimmer and frame: 3 position + 2 angle normals, 1 drop uniform


def draw_noise(key, batch_shape=(), dtype=None):
    """One frame's draws, shape (6, *batch_shape): rows 0–4 standard normal, row 5 uniform [0, 1)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    kn, ku = jax.random.split(key)
    z = jax.random.normal(kn, (5, *batch_shape), dtype=dtype)
    u = jax.random.uniform(ku, (1, *batch_shape), dtype=dtype)
    return jnp.concatenate([z, u], axis=0)


class SensorConfig(NamedTuple):
    """Static camera-model settings (hashable; never traced)."""
    camera_rate_Hz: float = 25.0  # one measurement (and one controller call) per frame
    latency_frames: int = 1  # ℓ: measurement at frame k is the pose of frame k − ℓ
    position_noise_m: float = 50e-6  # σ_p per coordinate
    angle_noise_rad: float = math.radians(1.0)  # σ_a on θd and θi
    drop_probability: float = 0.0  # probability that a frame is lost (hold + valid=False)
    model: str = "gaussian"  # "gaussian" (this module's noise) or "camera" (helixjax.vision.camera_model)

    def scaled(self, length_scale: float) -> "SensorConfig":
        """The same camera for a swimmer σ_L times the paper's: position noise × σ_L (helixjax.scale)."""
        return self._replace(position_noise_m=self.position_noise_m * float(length_scale))

    @property
    def frame_period_s(self) -> float:
        return 1.0 / self.camera_rate_Hz


class Measurement(NamedTuple):
    """One camera measurement (what a log v1 row holds)."""
    p_m: jnp.ndarray  # (3,) position of O_G (m)
    theta_d_rad: jnp.ndarray  # yaw θd ∈ (−π, π]
    theta_i_rad: jnp.ndarray  # inclination θi ∈ [−π/2, π/2]
    valid: jnp.ndarray  # bool: False on a dropped frame (values held from the last valid one)


class SensorState(NamedTuple):
    """Sensor memory: the last ℓ true poses (oldest first) and the last delivered measurement."""
    buffer: Measurement  # leaves with a leading axis of size max(ℓ, 1)
    last: Measurement  # last delivered (noisy) measurement, held on a dropped frame


def check_sensor_config(config: SensorConfig) -> SensorConfig:
    """ValueError naming the field for a bad configuration; returns the config."""
    if not isinstance(config, SensorConfig):
        raise ValueError("config must be a SensorConfig")
    if not (config.camera_rate_Hz > 0 and math.isfinite(config.camera_rate_Hz)):
        raise ValueError(f"config.camera_rate_Hz must be > 0; got {config.camera_rate_Hz}")
    if int(config.latency_frames) != config.latency_frames or config.latency_frames < 0:
        raise ValueError(f"config.latency_frames must be an integer ≥ 0; got {config.latency_frames}")
    for name in ("position_noise_m", "angle_noise_rad"):
        v = getattr(config, name)
        if not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"config.{name} must be finite and ≥ 0; got {v}")
    if config.model not in ("gaussian", "camera"):
        raise ValueError(f"config.model (--sensing) must be 'gaussian' or 'camera'; got {config.model!r}")
    if not (0.0 <= config.drop_probability < 1.0):
        raise ValueError(f"config.drop_probability must be in [0, 1); got {config.drop_probability}")
    return config


def true_measurement(state: PlantState) -> Measurement:
    """Noise-free (p, θd, θi) of a pose (eq. 32 inverted), valid = True."""
    q = jnp.asarray(state.quat)
    x = rotate(q, jnp.array([1.0, 0.0, 0.0], dtype=q.dtype))
    td, ti = angles_from_axis(x)
    return Measurement(jnp.asarray(state.position_m), td, ti, jnp.asarray(True))


def init_sensor(state0: PlantState, config: SensorConfig = SensorConfig()) -> SensorState:
    """Sensor memory before frame 0: the buffer and the held value are the initial pose
    (so the first ℓ measurements report the pose at t0, and a drop before any delivered
    frame holds the noise-free initial pose)."""
    check_sensor_config(config)
    m = true_measurement(state0)
    n = max(int(config.latency_frames), 1)
    buf = jax.tree_util.tree_map(lambda a: jnp.repeat(jnp.asarray(a)[None], n, axis=0), m)
    return SensorState(buf, m)


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def measure(sensor_state: SensorState, true_state: PlantState, key, config: SensorConfig = SensorConfig(),
            camera=None):
    """One camera frame: ``(sensor_state, Measurement)`` (module docstring).

    ``true_state`` is the pose at the current frame; the returned measurement is that of
    ``config.latency_frames`` frames earlier, with noise, or the held one on a drop.
    ``key``: a PRNG key, or (Gaussian model) this swimmer's (6,) draws of :func:`draw_noise`.
    ``config.model == "camera"``: the pose seen through the two calibrated cameras ``camera``
    (:class:`helixjax.vision.camera_model.CameraParams`: the body projected into both views,
    pixel detection noise, quantisation, degenerate views lost, triangulation back to O_G
    and the axis), instead of the Gaussian noise; a lost frame holds the last measurement.
    """
    now = true_measurement(true_state)
    lat = int(config.latency_frames)
    if lat == 0:
        delayed, buf = now, sensor_state.buffer
    else:
        delayed = jax.tree_util.tree_map(lambda b: b[0], sensor_state.buffer)
        buf = jax.tree_util.tree_map(lambda b, v: jnp.concatenate([b[1:], jnp.asarray(v, b.dtype)[None]], axis=0),
                                     sensor_state.buffer, now)
    if config.model == "camera":
        kp, _, kd = jax.random.split(key, 3)
        return _measure_camera(sensor_state, buf, delayed, kp, kd, config, camera)
    p = delayed.p_m
    z = key if jnp.issubdtype(jnp.result_type(key), jnp.floating) else draw_noise(key, (), p.dtype)
    z = z.astype(p.dtype)
    noise_p = config.position_noise_m * z[:3]
    noise_a = config.angle_noise_rad * z[3:5]
    td = _wrap(delayed.theta_d_rad + noise_a[0])
    ti = jnp.clip(delayed.theta_i_rad + noise_a[1], -jnp.pi / 2, jnp.pi / 2)
    dropped = z[5] < config.drop_probability
    last = sensor_state.last
    out = Measurement(
        jnp.where(dropped, last.p_m, p + noise_p),
        jnp.where(dropped, last.theta_d_rad, td),
        jnp.where(dropped, last.theta_i_rad, ti),
        jnp.logical_not(dropped),
    )
    held = Measurement(out.p_m, out.theta_d_rad, out.theta_i_rad, jnp.asarray(True))
    return SensorState(buf, held), out


def _measure_camera(sensor_state, buf, delayed, k_obs, k_drop, config, camera):
    if camera is None:
        raise ValueError("camera sensing needs the cameras (--cameras cameras.json)")
    x_B = axis_from_angles(delayed.theta_d_rad, delayed.theta_i_rad)
    p, td, ti, seen = observe(camera, delayed.p_m, x_B, k_obs, point="origin")
    dropped = jnp.logical_or(jnp.logical_not(seen), jax.random.uniform(k_drop) < config.drop_probability)
    last = sensor_state.last
    out = Measurement(jnp.where(dropped, last.p_m, p), jnp.where(dropped, last.theta_d_rad, td),
                      jnp.where(dropped, last.theta_i_rad, ti), jnp.logical_not(dropped))
    return SensorState(buf, Measurement(out.p_m, out.theta_d_rad, out.theta_i_rad, jnp.asarray(True))), out
