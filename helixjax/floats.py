"""Float types of the pipeline: computations keep the float type of their inputs.

The library computes in the type of the arrays it is given (float64 under ``jax_enable_x64``,
which the CLI switches on; float32 for the closed loop when ``helixjax follow --dtype float32``
asks for it).  Integers and Python scalars become the default float type; a float array
keeps its own, so a float32 rollout never promotes to float64 halfway.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["as_float", "float_dtype", "cast_floats", "tiny"]


def float_dtype(*xs):
    """The float type of ``xs`` (their promotion; the default float type for ints/Python scalars)."""
    dt = jnp.result_type(*xs) if xs else jnp.result_type(float)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(float)


def as_float(x):
    """``x`` as a float array: its own float type if it has one, else the default float type."""
    a = jnp.asarray(x)
    return a.astype(float_dtype(a))


def cast_floats(tree, dtype):
    """Every floating leaf of ``tree`` cast to ``dtype`` (integer, bool and key leaves unchanged)."""
    def f(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a
    return jax.tree_util.tree_map(f, tree)


def tiny(x, float64_value=1e-300):
    """A positive guard below every meaningful value of ``x``'s float type: ``float64_value``
    (default 1e-300) in float64, the smallest normal number in float32 (1.2e-38), where 1e-300
    would round to 0 and a guard ``a + 1e-300`` or ``1/max(a, 1e-300)`` would stop guarding."""
    return max(float(float64_value), float(jnp.finfo(float_dtype(x)).tiny))
