"""Memory guard of the tuner: the estimated peak of one gradient against the available RAM."""

from __future__ import annotations

import os


__all__ = ["BYTES_PER_FRAME", "BYTES_PER_STEP", "BYTES_FIXED", "estimate_grad_bytes", "memory_limit_bytes"]

# Bytes per swimmer (float64) kept by the reverse pass, calibrated on
# compiled.memory_analysis() of the shm line rollout (benchmarks/tune_gradient.py):
# per camera frame (scan carry + controller/log residuals + true-error scan) and per physics
# step held inside one rematerialised frame (RKMK4 stages, field program, coil limits).
BYTES_PER_FRAME = 6_000
BYTES_PER_STEP = 12_000
BYTES_FIXED = 64 * 2**20


def estimate_grad_bytes(n_frames, substeps, batch, checkpoint=True, grad_mode="reverse", n_params=4):
    """Estimated peak bytes of one gradient of the closed-loop objective.

    reverse + checkpoint: frames × batch × BYTES_PER_FRAME + substeps × batch × BYTES_PER_STEP;
    reverse without checkpoint: every physics step's residuals are kept; forward (one jvp at
    a time): independent of the horizon but for the logged trajectory."""
    n_frames, substeps, batch = int(n_frames), int(substeps), int(batch)
    if grad_mode == "forward":
        return BYTES_FIXED + 2 * batch * (4 * BYTES_PER_FRAME + substeps * BYTES_PER_STEP // 4) + \
            n_frames * batch * 800
    if checkpoint:
        return BYTES_FIXED + n_frames * batch * BYTES_PER_FRAME + substeps * batch * BYTES_PER_STEP
    return BYTES_FIXED + n_frames * batch * (BYTES_PER_FRAME + substeps * BYTES_PER_STEP)


def memory_limit_bytes(fraction=0.5):
    """``fraction`` of the available RAM (MemAvailable, else total physical memory)."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            avail = 4 * 2**30
    return int(fraction * avail)
