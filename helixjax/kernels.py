"""Component kernels: 3-vectors and quaternions as tuples of equal-shape arrays.

The hot loop of the rollout carries every component as its own array (shape
``batch``) instead of stacked ``(3, N)`` blocks.  Written this way, one physics
step is pure elementwise arithmetic that XLA fuses into a single loop over the
batch; stacking and slicing between operations would split it into hundreds of
small kernels (measured: ~10× slower on CPU).  ``rotations.py`` and ``plant.py``
wrap these kernels for the stacked public API, so the algebra exists once.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

__all__ = [
    "unstack", "stack", "stack_by_sum", "add", "sub", "scale", "axpy",
    "cross", "dot", "quat_mul", "quat_conj", "quat_normalize",
    "rotate", "rotate_inv", "quat_exp", "matvec", "quat_to_rows", "rows_apply", "rows_apply_t",
]


def unstack(a):
    """(k, ...) array → tuple of k arrays (a tuple passes through)."""
    if isinstance(a, tuple):
        return a
    return tuple(a[i] for i in range(a.shape[0]))


def stack(c):
    return jnp.stack(c)


def stack_by_sum(c):
    """The components ``c`` (k arrays, broadcast together) as one (k, ...) array, built by
    one-hot multiply–add instead of a concatenation.  Equal to ``jnp.stack`` for finite
    values; use it where the components come from a deep elementwise graph (a forward-mode
    derivative of a component kernel): XLA:CPU's fusion emitters compile a concatenation
    fused with such a graph to a program up to ~10³× slower (measured on the model field's
    dB/dt), a sum of broadcasts to one fused loop."""
    k = len(c)
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in c))
    eye = np.eye(k, dtype=jnp.result_type(*c)).reshape((k, k) + (1,) * len(shape))  # keeps the dtype
    out = eye[0] * c[0]
    for i in range(1, k):
        out = out + eye[i] * c[i]
    return out


def add(a, b):
    return tuple(x + y for x, y in zip(a, b))


def sub(a, b):
    return tuple(x - y for x, y in zip(a, b))


def scale(s, a):
    return tuple(s * x for x in a)


def axpy(s, a, b):
    """s·a + b."""
    return tuple(s * x + y for x, y in zip(a, b))


def cross(a, b):
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def quat_mul(a, b):
    """Hamilton product a ⊗ b, (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q):
    inv = 1.0 / jnp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return tuple(x * inv for x in q)


def rotate(q, v):
    """R(q) v via v + 2w(u×v) + 2u×(u×v), u = (x, y, z)."""
    u = q[1:]
    t = scale(2.0, cross(u, v))
    return add(add(v, scale(q[0], t)), cross(u, t))


def rotate_inv(q, v):
    return rotate(quat_conj(q), v)


def quat_exp(theta):
    """exp: so(3) → S³, NaN-free in value and gradient at θ = 0 (series branch)."""
    th2 = dot(theta, theta)
    small = th2 < 1e-8
    safe = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(safe)
    half = 0.5 * th
    s = jnp.where(small, 0.5 - th2 / 48.0 + th2 * th2 / 3840.0, jnp.sin(half) / th)
    c = jnp.where(small, 1.0 - th2 / 8.0 + th2 * th2 / 384.0, jnp.cos(half))
    return (c, s * theta[0], s * theta[1], s * theta[2])


def quat_to_rows(q):
    """Rows of R(q) (body → world) as a 3-tuple of 3-tuples (for repeated rotations).

    Exact for any non-zero q (uses s = 2/|q|²), so unnormalised RK stages are fine.
    """
    w, x, y, z = q
    s = 2.0 / (w * w + x * x + y * y + z * z)
    x2, y2, z2 = x * s, y * s, z * s
    xx, yy, zz = x * x2, y * y2, z * z2
    xy, xz, yz = x * y2, x * z2, y * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return (
        (1.0 - (yy + zz), xy - wz, xz + wy),
        (xy + wz, 1.0 - (xx + zz), yz - wx),
        (xz - wy, yz + wx, 1.0 - (xx + yy)),
    )


def rows_apply(R, v):
    """R v for R given by rows."""
    return tuple(r[0] * v[0] + r[1] * v[1] + r[2] * v[2] for r in R)


def rows_apply_t(R, v):
    """Rᵀ v for R given by rows."""
    return tuple(R[0][j] * v[0] + R[1][j] * v[1] + R[2][j] * v[2] for j in range(3))


def matvec(M, x):
    """Unrolled M x for M indexable as M[i][j] (arrays or nested tuples)."""
    n = len(x)
    out = []
    for i in range(len(M)):
        acc = M[i][0] * x[0]
        for j in range(1, n):
            acc = acc + M[i][j] * x[j]
        out.append(acc)
    return tuple(out)
