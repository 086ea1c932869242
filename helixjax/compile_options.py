"""Compile time: XLA options for the large differentiated programs, persistent cache.

On XLA:CPU the compile of a differentiated rollout is a large part of a cold run.  Two
options shorten it without a measurable run-time cost:

* ``xla_cpu_use_fusion_emitters = False`` (:data:`FAST_COMPILE_OPTIONS`, the default of
  :func:`jit_fast_compile`) — the classic loop-fusion emitters instead of the newer MLIR
  fusion emitters: −25 … −30 % compile time of the identification Jacobian
  (docs/identify.md, benchmarks/identify_fit.py);
* ``xla_llvm_disable_expensive_passes = True`` — skips LLVM's costliest passes; the gain
  tuner's choice (control/tune/ ``COMPILER_OPTIONS``, benchmarks/tune_gradient.py).

The options are only used where this jaxlib knows them (checked once by compiling a
trivial program): an unknown option is an error in XLA, so an older/newer jaxlib falls
back to the default compile.  GPU backends ignore them (they are CPU flags).
"""

from __future__ import annotations

import functools

import jax

__all__ = ["FAST_COMPILE_OPTIONS", "fast_compile_options", "jit_fast_compile", "enable_persistent_cache"]

FAST_COMPILE_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.lru_cache(maxsize=None)
def _supported(items: tuple) -> bool:
    if jax.default_backend() != "cpu":
        return False
    try:
        jax.jit(lambda x: x + 1.0, compiler_options=dict(items)).lower(1.0).compile()
        return True
    except Exception:  # noqa: BLE001 — any refusal of the options means: do not use them
        return False


def fast_compile_options(options=None) -> dict:
    """``options`` (default :data:`FAST_COMPILE_OPTIONS`) when this backend accepts them, else {}."""
    opts = dict(FAST_COMPILE_OPTIONS if options is None else options)
    return opts if opts and _supported(tuple(sorted(opts.items()))) else {}


def jit_fast_compile(fun, options=None, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)`` with :func:`fast_compile_options`, decided at the
    first call (so importing a module does not initialise the backend)."""
    compiled = {}

    @functools.wraps(fun)
    def call(*args, **kwargs):
        if "f" not in compiled:
            compiled["f"] = jax.jit(fun, compiler_options=fast_compile_options(options) or None, **jit_kwargs)
        return compiled["f"](*args, **kwargs)

    return call


def enable_persistent_cache(min_compile_time_s: float = 1.0):
    """Keep compiled programs on disk between runs of the ``helixjax`` command.

    JAX's persistent compilation cache (keyed by the program, the compile options and the
    jax/jaxlib version) in ``$HELIXJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/helixjax/xla``
    (default ``~/.cache/helixjax/xla``); programs that compiled in under
    ``min_compile_time_s`` are not stored.  A second ``helixjax identify`` of a log of the
    same layout then skips the ~5 s compile of the Jacobian; the first run on a machine
    still compiles everything.  Off with ``HELIXJAX_COMPILE_CACHE=0``; a cache directory
    the user chose through ``JAX_COMPILATION_CACHE_DIR`` is kept.  Returns the directory
    used, or None (off, or not writable: never an error)."""
    import os

    if os.environ.get("HELIXJAX_COMPILE_CACHE", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    d = os.environ.get("HELIXJAX_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "helixjax", "xla")
    try:
        os.makedirs(d, exist_ok=True)
        if not os.access(d, os.W_OK):
            return None
        jax.config.update("jax_compilation_cache_dir", d)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    except Exception:  # noqa: BLE001 — a cache is an optimisation, never a failure
        return None
    return d
