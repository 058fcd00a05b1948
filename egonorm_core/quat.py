"""Quaternion kernels, (w, x, y, z) order, unit length (see conventions).

Scalar kernels (``q*_s``) take and return plain floats so jitted per-frame code can call
them without allocating; array kernels write into caller buffers; the public numpy-level
functions at the bottom allocate and are for set-up and tests only.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._jit import njit, njit_inline

_AXES = {"X": 0, "Y": 1, "Z": 2}


@njit_inline
def qmul_s(aw: float, ax: float, ay: float, az: float,
           bw: float, bx: float, by: float, bz: float) -> tuple[float, float, float, float]:
    """Hamilton product a*b of two quaternions given as scalars."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit_inline
def qrot_s(w: float, x: float, y: float, z: float,
           vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """Rotate vector v by unit quaternion q (q v q*)."""
    # t = 2 * cross(q.xyz, v); v' = v + w t + cross(q.xyz, t)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


@njit
def qnormalize_s(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """Unit quaternion in the direction of q; identity for a (near) zero q."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-300:
        return 1.0, 0.0, 0.0, 0.0
    return w / n, x / n, y / n, z / n


@njit
def qfrom_axis_angle_s(ax: float, ay: float, az: float,
                       angle: float) -> tuple[float, float, float, float]:
    """Rotation of ``angle`` radians about the axis (ax, ay, az) (normalised here)."""
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n < 1e-300:
        return 1.0, 0.0, 0.0, 0.0
    s = math.sin(0.5 * angle) / n
    return math.cos(0.5 * angle), ax * s, ay * s, az * s


@njit
def qbetween_s(ax: float, ay: float, az: float,
               bx: float, by: float, bz: float) -> tuple[float, float, float, float]:
    """Shortest-arc rotation carrying direction a onto direction b (need not be unit).

    For opposite directions a half turn about an axis orthogonal to a is returned; for a
    zero vector the identity.
    """
    na = math.sqrt(ax * ax + ay * ay + az * az)
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    if na < 1e-300 or nb < 1e-300:
        return 1.0, 0.0, 0.0, 0.0
    ax /= na
    ay /= na
    az /= na
    bx /= nb
    by /= nb
    bz /= nb
    d = ax * bx + ay * by + az * bz
    if d < -1.0 + 1e-12:
        # orthogonal axis: cross with the least aligned basis vector
        if abs(ax) < 0.9:
            cx, cy, cz = 0.0, az, -ay
        else:
            cx, cy, cz = -az, 0.0, ax
        return qnormalize_s(0.0, cx, cy, cz)
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    return qnormalize_s(1.0 + d, cx, cy, cz)


@njit
def qmul_into(a: NDArray[np.float64], b: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """out[i] = a[i] * b[i] for (N, 4) arrays (out may alias a or b)."""
    for i in range(a.shape[0]):
        w, x, y, z = qmul_s(a[i, 0], a[i, 1], a[i, 2], a[i, 3], b[i, 0], b[i, 1], b[i, 2], b[i, 3])
        out[i, 0] = w
        out[i, 1] = x
        out[i, 2] = y
        out[i, 3] = z


@njit
def qrot_into(q: NDArray[np.float64], v: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """out[i] = q[i] rotating v[i] for (N, 4) q and (N, 3) v (out may alias v)."""
    for i in range(q.shape[0]):
        x, y, z = qrot_s(q[i, 0], q[i, 1], q[i, 2], q[i, 3], v[i, 0], v[i, 1], v[i, 2])
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = z


# ---------------------------------------------------------------- numpy-level (set-up, tests)

def _as_q(q: ArrayLike) -> NDArray[np.float64]:
    a = np.asarray(q, dtype=np.float64)
    if a.shape[-1] != 4:
        raise ValueError(f"quaternions need a last axis of 4, got shape {a.shape}")
    return a


def mul(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product, broadcasting over leading axes: (..., 4) x (..., 4) -> (..., 4)."""
    qa, qb = np.broadcast_arrays(_as_q(a), _as_q(b))
    shape = qa.shape
    out = np.empty(shape)
    qmul_into(np.ascontiguousarray(qa.reshape(-1, 4)), np.ascontiguousarray(qb.reshape(-1, 4)),
              out.reshape(-1, 4))
    return out


def conj(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate (the inverse of a unit quaternion), (..., 4)."""
    out = np.array(_as_q(q), dtype=np.float64, copy=True)
    out[..., 1:] *= -1.0
    return out


def rotate(q: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Rotate vectors (..., 3) by quaternions (..., 4), broadcasting."""
    qq = _as_q(q)
    vv = np.asarray(v, dtype=np.float64)
    shape = np.broadcast_shapes(qq.shape[:-1], vv.shape[:-1])
    qb = np.ascontiguousarray(np.broadcast_to(qq, shape + (4,)).reshape(-1, 4))
    vb = np.ascontiguousarray(np.broadcast_to(vv, shape + (3,)).reshape(-1, 3))
    out = np.empty_like(vb)
    qrot_into(qb, vb, out)
    return out.reshape(shape + (3,))


def normalize(q: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternions, (..., 4); zero quaternions become the identity."""
    a = _as_q(q)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    out = np.where(n > 1e-300, a / np.where(n > 1e-300, n, 1.0), 0.0)
    out[..., 0] = np.where(n[..., 0] > 1e-300, out[..., 0], 1.0)
    return out


def identity(*shape: int) -> NDArray[np.float64]:
    """Identity quaternions of shape ``shape + (4,)``."""
    out = np.zeros(shape + (4,))
    out[..., 0] = 1.0
    return out


def from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> NDArray[np.float64]:
    """Rotations by ``angle`` radians (...,) about unit ``axis`` (..., 3) -> (..., 4)."""
    ax = np.asarray(axis, dtype=np.float64)
    an = np.asarray(angle, dtype=np.float64)
    n = np.linalg.norm(ax, axis=-1, keepdims=True)
    u = ax / np.where(n > 1e-300, n, 1.0)
    half = 0.5 * an[..., None]
    return np.concatenate([np.cos(half), u * np.sin(half)], axis=-1)


def _check_order(order: str) -> str:
    o = order.upper()
    if len(o) != 3 or any(c not in _AXES for c in o):
        raise ValueError(f"rotation order must be 3 letters of X, Y, Z, got {order!r}")
    return o


def from_euler(angles: ArrayLike, order: str) -> NDArray[np.float64]:
    """Intrinsic Euler angles to quaternions.

    Args:
        angles: radians, (..., 3), in the listed order (angles[..., 0] about order[0]).
        order: e.g. ``"ZYX"``: R = R_Z(a0) R_Y(a1) R_X(a2) (BVH channel order).

    Returns:
        (..., 4) unit quaternions.
    """
    o = _check_order(order)
    a = np.asarray(angles, dtype=np.float64)
    if a.shape[-1] != 3:
        raise ValueError(f"angles need a last axis of 3, got shape {a.shape}")
    out = identity(*a.shape[:-1])
    for k in range(3):
        axis = np.zeros(3)
        axis[_AXES[o[k]]] = 1.0
        out = mul(out, from_axis_angle(axis, a[..., k]))
    return out


def to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    a = _as_q(q)
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    m = np.empty(a.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def from_matrix(m: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternions (..., 4) with w >= 0 of rotation matrices (..., 3, 3)."""
    r = np.asarray(m, dtype=np.float64)
    shape = r.shape[:-2]
    r = r.reshape(-1, 3, 3)
    out = np.empty((r.shape[0], 4))
    for i in range(r.shape[0]):
        a = r[i]
        tr = a[0, 0] + a[1, 1] + a[2, 2]
        if tr > 0:
            s = 2.0 * math.sqrt(tr + 1.0)
            q = (0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s,
                 (a[1, 0] - a[0, 1]) / s)
        elif a[0, 0] > a[1, 1] and a[0, 0] > a[2, 2]:
            s = 2.0 * math.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2])
            q = ((a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s,
                 (a[0, 2] + a[2, 0]) / s)
        elif a[1, 1] > a[2, 2]:
            s = 2.0 * math.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2])
            q = ((a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s,
                 (a[1, 2] + a[2, 1]) / s)
        else:
            s = 2.0 * math.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1])
            q = ((a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s,
                 0.25 * s)
        out[i] = q
    out = normalize(out)
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    return out.reshape(shape + (4,))


def to_euler(q: ArrayLike, order: str) -> NDArray[np.float64]:
    """Intrinsic Euler angles (radians, (..., 3), listed order) of quaternions (..., 4).

    Inverse of :func:`from_euler`: ``from_euler(to_euler(q, o), o)`` equals ``q`` up to sign.
    The middle angle lies in [-pi/2, pi/2] for Tait-Bryan orders; at gimbal lock the first
    angle absorbs the rotation and the last is zero.
    """
    o = _check_order(order)
    if len(set(o)) != 3:
        raise ValueError(f"to_euler supports Tait-Bryan orders (3 distinct axes), got {order!r}")
    m = to_matrix(normalize(q))
    i, j, k = (_AXES[c] for c in o)
    # R = R_i(a) R_j(b) R_k(c); with parity sign e = +1 for cyclic (i,j,k)
    e = 1.0 if (j - i) % 3 == 1 else -1.0
    sb = np.clip(e * m[..., i, k], -1.0, 1.0)
    cb = np.hypot(m[..., i, i], m[..., i, j])
    b = np.arctan2(sb, cb)  # better conditioned than arcsin near +-90 degrees
    a = np.arctan2(-e * m[..., j, k], m[..., k, k])
    c = np.arctan2(-e * m[..., i, j], m[..., i, i])
    lock = cb < 1e-9
    if np.any(lock):
        # c := 0; then R = R_i(a) R_j(b): a from the (k, j)/(j, j) entries
        a_l = np.arctan2(e * m[..., k, j], m[..., j, j])
        a = np.where(lock, a_l, a)
        c = np.where(lock, 0.0, c)
    return np.stack([a, b, c], axis=-1)
