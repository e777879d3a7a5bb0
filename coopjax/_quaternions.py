"""MJX's quaternion helpers in a compact form, for the programs coopjax traces.

``mujoco.mjx._src.math`` writes a quaternion product, a rotation and a quaternion's rotation
matrix as one scalar expression per component: a product of two quaternions traces to
about forty JAX operations (an index, a multiply or an add each).  MJX's kinematics makes
such products for every joint and body of the tree, so on this scene (17 bodies, 27 joints)
every program's trace, lowering and XLA compile grow with the operation count.

The same polynomials as contractions with constant coefficient tensors (the Hamilton
product as a bilinear form, the rotation matrix as a quadratic form in the quaternion's
components: two or three small matrix products each) trace to a handful of operations.
Each result is the same sum of the same products, so it agrees with MJX's to rounding (the
tests); the programs compile sooner and run faster (docs/speed.md has the counts and
times).

`compact_quaternions` puts them in place of MJX's own for the duration of a call (a
context manager and a decorator).  The plant's two functions whose MJX calls use the helpers
(`coopjax.plant.kinematics` and the physics step; MJX's mass matrix, velocities, RNE and
Jacobians do not) trace with it, so MJX code outside coopjax is untouched.
``COOPJAX_MJX_QUATERNIONS=mjx`` keeps MJX's own (for a side-by-side measurement).

Quaternions are [w, x, y, z], as MuJoCo's.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading

import jax.numpy as jnp
import numpy as np

from coopjax._xla import import_mjx

import_mjx()  # MJX's import prints its optional backends; keep that quiet
from mujoco.mjx._src import math as _mjx_math  # noqa: E402

#: The MJX helpers replaced, by name, with MJX's own kept for other shapes and for restoring.
MJX_OWN = {name: getattr(_mjx_math, name) for name in ("quat_mul", "quat_to_mat", "rotate", "axis_angle_to_quat")}

def _product_coefficients() -> np.ndarray:
    """(4, 16) P with u v = (u @ P).reshape(4, 4) @ v: the Hamilton product as a bilinear form.
    Row i of the (4, 4) matrix of u is sign[i, j] u[index[i, j]] (the terms of
    `mjx._src.math.quat_mul`)."""
    index = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
    sign = np.array([[1, -1, -1, -1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, 1, 1]], dtype=float)
    p = np.zeros((4, 4, 4))
    for i in range(4):
        for j in range(4):
            p[index[i, j], i, j] = sign[i, j]
    return p.reshape(4, 16)


_PRODUCT = _product_coefficients()


def _rotation_coefficients() -> np.ndarray:
    """(16, 9) C with R(q).ravel() = (q q^T).ravel() @ C: the rotation matrix of q as a
    quadratic form in its components (the same terms as `mjx._src.math.quat_to_mat`)."""
    c = np.zeros((4, 4, 3, 3))
    terms = {
        (0, 0): [(1, 0, 0), (1, 1, 1), (-1, 2, 2), (-1, 3, 3)],
        (0, 1): [(2, 1, 2), (-2, 0, 3)], (0, 2): [(2, 1, 3), (2, 0, 2)],
        (1, 0): [(2, 1, 2), (2, 0, 3)], (1, 1): [(1, 0, 0), (-1, 1, 1), (1, 2, 2), (-1, 3, 3)],
        (1, 2): [(2, 2, 3), (-2, 0, 1)], (2, 0): [(2, 1, 3), (-2, 0, 2)],
        (2, 1): [(2, 2, 3), (2, 0, 1)], (2, 2): [(1, 0, 0), (-1, 1, 1), (-1, 2, 2), (1, 3, 3)],
    }
    for (i, j), entries in terms.items():
        for coefficient, a, b in entries:
            c[a, b, i, j] += coefficient
    return c.reshape(16, 9)


_ROTATION = _rotation_coefficients()


def quat_mul(u, v):
    """(4,) the Hamilton product u v of two (4,) quaternions."""
    if u.shape != (4,) or v.shape != (4,):
        return MJX_OWN["quat_mul"](u, v)
    return (u @ jnp.asarray(_PRODUCT, u.dtype)).reshape(4, 4) @ v


def quat_to_mat(q):
    """(3, 3) the rotation matrix of a (4,) unit quaternion q."""
    if q.shape != (4,):
        return MJX_OWN["quat_to_mat"](q)
    return ((q[:, None] * q[None, :]).reshape(16) @ jnp.asarray(_ROTATION, q.dtype)).reshape(3, 3)


def rotate(vec, quat):
    """(3,) the vector vec (3,) rotated by the unit quaternion quat (4,)."""
    if vec.shape != (3,) or quat.shape != (4,):
        return MJX_OWN["rotate"](vec, quat)
    return quat_to_mat(quat) @ vec


def axis_angle_to_quat(axis, angle):
    """(4,) the quaternion [cos(angle/2), sin(angle/2) axis] of a rotation by `angle` (rad)
    about the unit `axis` (3,)."""
    if axis.shape != (3,) or jnp.shape(angle) != ():
        return MJX_OWN["axis_angle_to_quat"](axis, angle)
    half = angle * 0.5
    return jnp.concatenate([jnp.cos(half)[None], axis * jnp.sin(half)])


COMPACT = {"quat_mul": quat_mul, "quat_to_mat": quat_to_mat, "rotate": rotate,
           "axis_angle_to_quat": axis_angle_to_quat}

_lock = threading.Lock()
_depth = 0


def enabled() -> bool:
    """Whether `compact_quaternions` replaces MJX's helpers (``COOPJAX_MJX_QUATERNIONS``:
    ``compact``, the default, or ``mjx``)."""
    choice = os.environ.get("COOPJAX_MJX_QUATERNIONS", "compact")
    if choice not in ("compact", "mjx"):
        raise ValueError(f"COOPJAX_MJX_QUATERNIONS must be 'compact' or 'mjx', got {choice!r}")
    return choice == "compact"


@contextlib.contextmanager
def _swapped():
    global _depth
    with _lock:
        if _depth == 0:
            for name, fn in COMPACT.items():
                setattr(_mjx_math, name, fn)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for name, fn in MJX_OWN.items():
                    setattr(_mjx_math, name, fn)


def compact_quaternions(fn=None):
    """Run with the compact helpers in MJX's place: as a context manager
    (``with compact_quaternions(): ...``) or a decorator (``@compact_quaternions``).
    Re-entrant and thread-safe; MJX's own are back when the outermost use ends."""
    if fn is None:
        return _swapped() if enabled() else contextlib.nullcontext()

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with compact_quaternions():
            return fn(*args, **kwargs)

    return wrapper
