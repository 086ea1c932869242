"""Static argument checks shared by the entry points (plain ValueError naming the argument)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["scalar", "output_path", "require_float64"]


def scalar(name, x, *, positive=False, nonneg=False):
    """``float(x)`` for a finite real scalar; ValueError naming ``name`` otherwise."""
    if x is None:
        raise ValueError(f"{name} is required")
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a number") from e
    if a.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {a.shape}")
    v = float(a)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if positive and not v > 0.0:
        raise ValueError(f"{name} must be > 0 (strictly positive), got {v}")
    if nonneg and not v >= 0.0:
        raise ValueError(f"{name} must be >= 0, got {v}")
    return v


def output_path(path, option, *, folder=False, default_name=None):
    """The output ``path`` checked before any long computation (ValueError naming ``option``):
    no existing ancestor may be a file, the first existing one must be writable, and an
    existing target must be of the right kind (a folder for ``folder=True``, else a file; a
    file option given an existing folder writes ``default_name`` inside it).  Returns a Path."""
    p = Path(path)
    if folder:
        if p.exists() and not p.is_dir():
            raise ValueError(f"{option} {path}: exists and is not a folder")
    else:
        if p.is_dir() and default_name:
            p = p / default_name
        if p.exists() and not p.is_file():
            raise ValueError(f"{option} {path}: exists and is not a file")
    anc = p if (folder and p.exists()) else p.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{option} {path}: {anc} is a file, not a folder; choose another output path")
    if not os.access(anc, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"{option} {path}: {p if p.exists() else anc} is not writable")
    return p


def require_float64(what: str) -> None:
    """ValueError unless JAX computes in float64 (``jax_enable_x64``): the closed loop, the tuner
    and the fits are float64 programs, and a silent float32 run would give other numbers.  The
    ``helixjax`` subcommands switch it on; a library caller does so once, before any JAX work."""
    import jax

    if not jax.config.read("jax_enable_x64"):
        raise ValueError(f"{what} computes in float64: call jax.config.update('jax_enable_x64', True) before any "
                         "JAX computation (the helixjax command does this)")
