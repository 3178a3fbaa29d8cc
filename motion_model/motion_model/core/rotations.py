"""Rotations as quaternions, matrices and rotation vectors, vectorised over leading axes.

Quaternions are ``[x, y, z, w]`` (the order of geometry_msgs/Quaternion); a rotation vector is
the axis times the angle [rad], the logarithm of the rotation (|r| <= pi). Every function takes
one rotation or an array of them along leading axes.
"""

from __future__ import annotations

import math
from typing import Callable, Tuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError

__all__ = ['quaternion_to_matrix', 'matrix_to_quaternion', 'rotation_vector', 'rotation_matrix',
           'normalized_quaternion', 'angle_between']

FloatArray = NDArray[np.float64]
# One of Shepperd's four cases: the quaternion's parts, times 2 s, from s.
_Parts = Callable[[FloatArray], Tuple[FloatArray, FloatArray, FloatArray, FloatArray]]


def normalized_quaternion(quaternion: ArrayLike, name: str = 'quaternion') -> FloatArray:
    """
    Return unit quaternions ``[x, y, z, w]``, shape (..., 4).

    Raises
    ------
    InputError
        When the last axis is not 4 long, a value is not finite, or a norm is below 1e-6
        (an unset quaternion, all zeros, says nothing about the orientation).
    """
    q = np.asarray(quaternion, dtype=float)
    if q.shape[-1:] != (4,):
        raise InputError(f'{name}: expected [x, y, z, w] (last axis 4), got shape {q.shape}')
    if not np.all(np.isfinite(q)):
        raise InputError(f'{name}: expected finite values, got {q.tolist()}')
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-6):
        raise InputError(f'{name}: a quaternion of norm {float(np.min(norm)):.3g} is no rotation'
                         ' (expected norm 1)')
    unit: FloatArray = q / norm
    return unit


def quaternion_to_matrix(quaternion: ArrayLike) -> FloatArray:
    """
    Rotation matrices of quaternions ``[x, y, z, w]`` (normalised first).

    Parameters
    ----------
    quaternion : array_like, shape (..., 4)
        ``[x, y, z, w]``, any norm but zero.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    x, y, z, w = np.moveaxis(normalized_quaternion(quaternion), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quaternion(matrix: ArrayLike) -> FloatArray:
    """
    Quaternions ``[x, y, z, w]`` with ``w >= 0`` of rotation matrices.

    Shepperd's method: from the largest of the four diagonal combinations, so that no
    division by a small number occurs at any angle.

    Parameters
    ----------
    matrix : array_like, shape (..., 3, 3)
        Rotation matrices (orthonormal, determinant 1).

    Returns
    -------
    ndarray, shape (..., 4)
    """
    r = np.asarray(matrix, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise InputError(f'rotation matrix: expected shape (..., 3, 3), got {r.shape}')
    if r.ndim == 2:
        return _one_matrix_to_quaternion(r)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = m00 + m11 + m22
    candidates = np.stack([trace, m00, m11, m22], -1)
    pick = np.argmax(candidates, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    cases: Tuple[Tuple[int, _Parts], ...] = (
        (0, lambda s: (r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                       r[..., 1, 0] - r[..., 0, 1], s * s)),
        (1, lambda s: (s * s, r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0],
                       r[..., 2, 1] - r[..., 1, 2])),
        (2, lambda s: (r[..., 0, 1] + r[..., 1, 0], s * s, r[..., 1, 2] + r[..., 2, 1],
                       r[..., 0, 2] - r[..., 2, 0])),
        (3, lambda s: (r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1], s * s,
                       r[..., 1, 0] - r[..., 0, 1])),
    )
    for case, parts in cases:
        where = pick == case
        if not np.any(where):
            continue
        if case == 0:
            s = np.sqrt(np.maximum(1.0 + trace, 1e-300))
        else:
            diag = (m00, m11, m22)[case - 1]
            s = np.sqrt(np.maximum(1.0 + 2.0 * diag - trace, 1e-300))
        values = np.stack(parts(s), -1) / (2.0 * s)[..., None]
        q[where] = values[where]
    q *= np.where(q[..., 3:] < 0.0, -1.0, 1.0)
    unit: FloatArray = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return unit


def _one_matrix_to_quaternion(r: FloatArray) -> FloatArray:
    """Return :func:`matrix_to_quaternion` of one matrix, in Python floats.

    The same cases and the same arithmetic as the vectorised path; an arm publishing its pose
    at 250 Hz converts one matrix at a time, where numpy's per-call cost is 30 times this.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = r.tolist()
    trace = m00 + m11 + m22
    candidates = (trace, m00, m11, m22)
    case = candidates.index(max(candidates))
    if case == 0:
        s = math.sqrt(max(1.0 + trace, 1e-300))
        parts = (m21 - m12, m02 - m20, m10 - m01, s * s)
    else:
        s = math.sqrt(max(1.0 + 2.0 * candidates[case] - trace, 1e-300))
        parts = ((s * s, m01 + m10, m02 + m20, m21 - m12) if case == 1
                 else (m01 + m10, s * s, m12 + m21, m02 - m20) if case == 2
                 else (m02 + m20, m12 + m21, s * s, m10 - m01))
    q = [part / (2.0 * s) for part in parts]
    if q[3] < 0.0:
        q = [-part for part in q]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([part / norm for part in q])


def rotation_vector(matrix: ArrayLike) -> FloatArray:
    """
    Rotation vectors (axis times angle, |r| <= pi) of rotation matrices: the logarithm map.

    Through the quaternion, so that it is exact at every angle, pi included.

    Parameters
    ----------
    matrix : array_like, shape (..., 3, 3)
        Rotation matrices (orthonormal, determinant 1).

    Returns
    -------
    ndarray, shape (..., 3) [rad]
    """
    q = matrix_to_quaternion(matrix)
    vector = q[..., :3]
    sine = np.linalg.norm(vector, axis=-1)
    angle = 2.0 * np.arctan2(sine, q[..., 3])
    # angle / sin(angle / 2) -> 2 as the angle -> 0 (its series: 2 + angle^2 / 12).
    with np.errstate(invalid='ignore', divide='ignore'):
        factor = np.where(sine > 1e-8, angle / np.where(sine > 1e-8, sine, 1.0),
                          2.0 + angle * angle / 12.0)
    log: FloatArray = vector * factor[..., None]
    return log


def rotation_matrix(vector: ArrayLike) -> FloatArray:
    """
    Rotation matrices of rotation vectors (Rodrigues): the exponential map.

    Parameters
    ----------
    vector : array_like, shape (..., 3) [rad]
        Axis times angle.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    r = np.asarray(vector, dtype=float)
    if r.shape[-1:] != (3,):
        raise InputError(f'rotation vector: expected last axis 3, got shape {r.shape}')
    angle = np.linalg.norm(r, axis=-1)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    # sin(a)/a and (1 - cos(a))/a^2, with their series where a is tiny.
    a = np.where(small, 1.0 - angle ** 2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle ** 2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    x, y, z = np.moveaxis(r, -1, 0)
    zero = np.zeros_like(x)
    skew = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1),
                     np.stack([-y, x, zero], -1)], -2)
    identity = np.broadcast_to(np.eye(3), skew.shape)
    exp: FloatArray = identity + a[..., None, None] * skew + b[..., None, None] * (skew @ skew)
    return exp


def angle_between(first: ArrayLike, second: ArrayLike) -> FloatArray:
    """
    Angle of the rotation from ``first`` to ``second`` (rotation matrices) [rad], 0..pi.

    Parameters
    ----------
    first, second : array_like, shape (..., 3, 3)
        Rotation matrices.

    Returns
    -------
    ndarray, shape (...)
    """
    relative = np.swapaxes(np.asarray(first, dtype=float), -1, -2) @ np.asarray(second,
                                                                                dtype=float)
    angle: FloatArray = np.linalg.norm(rotation_vector(relative), axis=-1)
    return angle
