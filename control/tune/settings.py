"""Settings of a tuning run (recorded in gains.json), their scaling to another swimmer, the
physics step and frame counts they imply, and their checks (before anything compiles)."""

from __future__ import annotations

import math
from typing import NamedTuple

from helixjax.scale import swimmer_scale

from .memory import BYTES_FIXED, estimate_grad_bytes, memory_limit_bytes
from .params import check_initial_gains, theta_names, zeta_of_gains
from ..scenarios import FRAME_RATE_HZ, closed_loop_physics_step
from ..synthesis import check_synthesis

__all__ = ["TuneSettings", "DEFAULTS", "DEG", "scaled_settings", "settings_length_scale", "physics_step", "training_frames", "evaluation_frames", "rollout_checkpoint", "check_settings"]

DEG = math.pi / 180.0


class TuneSettings(NamedTuple):
    """Everything that defines a tuning run (recorded in gains.json)."""
    preset: str = "shm"
    model_file: str | None = None
    path: str = "line"
    on_path: str = "tracked"  # the body point whose distance the objective measures (control/on_path.py)
    synthesis: str = "model"
    steps: int = 12  # Adam steps (each one gradient of `batch` rollouts)
    batch: int = 4  # training scenarios
    seed: int = 0
    horizon_s: float = 10.0  # simulated time per training rollout (convergence + start of the steady phase)
    lr: float = 0.12  # Adam step (θ units: log ωn, logit ζ)
    log_box: float = math.log(20.0)  # |log kd − log kd0| ≤ log_box (|log ωn − log ωn0| ≤ log_box/2)
    tune_lam: bool | None = None  # None: tune λ only with synthesis="paper" (the only one using it)
    tune_angles: bool = False
    w_settle: float = 1.0
    settle_frac: float = 0.5
    w_effort: float = 0.05
    w_sat: float = 1.0
    offset_range_m: tuple = (1e-3, 5e-3)
    heading_max_rad: float = 30.0 * DEG
    viscosity_spread: float = 0.10
    disturbance_frac: float = 0.02  # max |F_dist| / net weight
    heldout_chunks: int = 2  # held-out scenarios = heldout_chunks × batch (other seed)
    random_search_factor: float = math.log(3.0)  # kd log-uniform ×/÷ e^factor around the start, ζ uniform in the box
    grad_mode: str = "forward"  # "forward" (batched tangents; faster to compile and run here) or "reverse"
    checkpoint: bool = True  # reverse mode: rematerialise each frame's substeps (forward mode keeps nothing)
    dt_s: float | None = None  # physics step; None: dt_scale × the preset's recommended
    memory_fraction: float = 0.5  # estimated peak must stay below this fraction of available RAM
    zeta_box: tuple = (0.7, 2.0)  # damping-ratio range of (T1)
    climb_bound: bool = True  # keep (T3)
    climb_margin_rad: float = 0.12  # margin to the vertical in (T3): the measured overshoot of (T2) is 0.04–0.09 rad
    validate_horizon_s: float = 20.0  # true-controller evaluation horizon (random search, validation, held-out)
    dt_scale: float | None = None  # dt_s = None: dt_scale × preset recommended step (None: follow's, scenarios.closed_loop_physics_step)
    length_unit_m: float = 1e-3  # the objective's distance unit: the paper's mm (× σ_L for another swimmer)
    predict_latency: float | None = None  # FollowConfig.predict_latency; None: follow's default for the swimmer


DEFAULTS = TuneSettings()

# settings in metres and seconds that are the paper swimmer's: carried to another swimmer
# (helixjax.scale) when left at their defaults
_SCALED_LENGTHS = ("offset_range_m",)
_SCALED_TIMES = ("horizon_s", "validate_horizon_s")


def scaled_settings(s: TuneSettings, info) -> TuneSettings:
    """``s`` for the swimmer of ``info``: the default start offsets × σ_L, the default horizons
    × σ_T and the objective's unit (mm) × σ_L (helixjax.scale; the paper's swimmer: unchanged).
    Settings the user changed from the defaults are physical values and kept."""
    sc = swimmer_scale(info)
    if sc.is_paper(0.0) or s.length_unit_m != DEFAULTS.length_unit_m:
        return s
    rep = {"length_unit_m": DEFAULTS.length_unit_m * sc.length}
    for nm in _SCALED_LENGTHS:
        if getattr(s, nm) == getattr(DEFAULTS, nm):
            rep[nm] = tuple(float(v) * sc.length for v in getattr(s, nm))
    for nm in _SCALED_TIMES:
        if getattr(s, nm) == getattr(DEFAULTS, nm):
            rep[nm] = float(getattr(s, nm)) * sc.time
    return s._replace(**rep)


def settings_length_scale(s: TuneSettings) -> float:
    """σ_L of the settings (their objective unit against the paper's mm)."""
    return float(s.length_unit_m) / DEFAULTS.length_unit_m


def physics_step(s: TuneSettings, info):
    """(dt, substeps): an integer number of physics steps per camera frame."""
    return closed_loop_physics_step(info, FRAME_RATE_HZ, s.dt_scale, s.dt_s)


def training_frames(s: TuneSettings, info):
    _, substeps = physics_step(s, info)
    n_frames = int(math.ceil(s.horizon_s * FRAME_RATE_HZ - 1e-9))
    return n_frames, substeps


def evaluation_frames(s: TuneSettings):
    return int(math.ceil(max(s.validate_horizon_s, s.horizon_s) * FRAME_RATE_HZ - 1e-9))


def rollout_checkpoint(s: TuneSettings):
    """The training rollout's checkpoint policy: reverse mode with ``checkpoint`` rematerialises
    each frame's substeps ("physics", the controller's residuals kept per frame); forward mode
    stores no residuals, and a checkpoint there only costs (its remat boundary survives the jvp
    and XLA does not fuse across it: 0.54 s against 0.36 s per gradient, docs/tuning.md)."""
    return "physics" if s.checkpoint and s.grad_mode == "reverse" else False


def check_settings(s: TuneSettings, info=None, gains=None):
    """ValueError for bad settings, before anything is compiled (the memory check needs ``info``)."""
    check_synthesis(s.synthesis, "--synthesis")
    if s.grad_mode not in ("reverse", "forward"):
        raise ValueError(f"grad_mode must be 'reverse' or 'forward'; got {s.grad_mode!r}")
    if int(s.batch) < 1:
        raise ValueError(f"--batch must be ≥ 1 (the scenario set is empty with batch {s.batch})")
    if int(s.steps) < 1:
        raise ValueError(f"--steps must be ≥ 1; got {s.steps}")
    if int(s.heldout_chunks) < 1:
        raise ValueError(f"heldout_chunks must be ≥ 1; got {s.heldout_chunks}")
    for nm in ("horizon_s", "lr", "log_box", "random_search_factor", "validate_horizon_s", "dt_scale"):
        v = getattr(s, nm)
        if nm == "dt_scale" and v is None:
            continue
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{nm} must be a finite number > 0; got {v!r}")
    if s.validate_horizon_s < s.horizon_s:
        raise ValueError(f"validate_horizon_s ({s.validate_horizon_s} s) must be ≥ horizon_s ({s.horizon_s} s)")
    if s.dt_s is not None and not (math.isfinite(s.dt_s) and s.dt_s > 0):
        raise ValueError(f"dt_s must be > 0; got {s.dt_s!r}")
    for nm in ("w_settle", "w_effort", "w_sat", "disturbance_frac", "viscosity_spread", "climb_margin_rad"):
        v = getattr(s, nm)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{nm} must be a finite number ≥ 0; got {v!r}")
    if not 0.0 <= s.settle_frac < 1.0:
        raise ValueError(f"settle_frac must be in [0, 1); got {s.settle_frac}")
    if s.viscosity_spread >= 1.0:
        raise ValueError("viscosity_spread must be < 1")
    lo, hi = s.offset_range_m
    if not 0 <= lo <= hi:
        raise ValueError(f"offset_range_m must be 0 ≤ lo ≤ hi; got {s.offset_range_m}")
    zlo, zhi = s.zeta_box
    if not (math.isfinite(zlo) and math.isfinite(zhi) and 0 < zlo < zhi):
        raise ValueError(f"zeta_box must be (ζ_min, ζ_max) with 0 < ζ_min < ζ_max; got {s.zeta_box}")
    if gains is not None:
        check_initial_gains(gains)
        for ax, kd, kt in ((1, gains.kd1_per_m2, gains.kt1_per_m), (2, gains.kd2_per_m2, gains.kt2_per_m)):
            z = zeta_of_gains(float(kd), float(kt))
            if not zlo < z < zhi:
                raise ValueError(f"initial gains: damping ratio ζ{ax} = kt{ax}/(2√kd{ax}) = {z:.3g} is outside "
                                 f"zeta_box ({zlo}, {zhi}); choose kt{ax} = 2ζ√kd{ax} inside it or widen zeta_box")
    if info is not None:
        n_frames, substeps = training_frames(s, info)
        need = estimate_grad_bytes(n_frames, substeps, s.batch, s.checkpoint, s.grad_mode, len(theta_names(s)))
        limit = memory_limit_bytes(s.memory_fraction)
        if need > limit:
            raise ValueError(
                f"the gradient of {s.batch} rollouts × {n_frames} frames × {substeps} steps "
                f"({s.grad_mode} mode{', checkpointed' if rollout_checkpoint(s) else ''}) needs ~{need / 2**30:.2f} GiB, above the "
                f"limit {limit / 2**30:.2f} GiB ({s.memory_fraction:.0%} of available RAM): shorten --horizon-s or "
                f"reduce --batch" + ("" if s.checkpoint or s.grad_mode == "forward" else ", or enable checkpointing"))
        # the evaluation keeps the whole logged trajectory (≈ 2 kB per frame·swimmer)
        need_eval = BYTES_FIXED + evaluation_frames(s) * s.batch * 2_000
        if need_eval > limit:
            raise ValueError(f"the evaluation of {s.batch} rollouts × {evaluation_frames(s)} frames needs "
                             f"~{need_eval / 2**30:.2f} GiB, above the limit {limit / 2**30:.2f} GiB: shorten "
                             f"--validate-horizon-s or reduce --batch")
        return n_frames, substeps
    return None
