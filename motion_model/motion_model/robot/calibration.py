"""Where the tracker's world is in the robot's base frame: a least-squares fit of point pairs.

As a lab does it: the tracker's sensor goes on the robot's hand, the arm is driven to a few joint
configurations, and at each the tracker's position of the sensor and the forward kinematics'
position of the hand are recorded. :func:`calibrate` finds the rigid transform (optionally with
a scale, Umeyama 1991) that maps the tracker's points onto the robot's by least squares (Kabsch's
SVD), and reports the residual of every point. A point set that cannot fix a rotation (fewer
than three points, or all of them on one line) is refused with what is wrong with it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from motion_model.core.rotations import matrix_to_quaternion, rotation_vector
from motion_model.robot.errors import ParameterError
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['Calibration', 'calibrate']

FloatArray = NDArray[np.float64]


class Calibration(NamedTuple):
    """
    The tracker's frame in the robot's: ``p_robot = scale * rotation @ p_tracker + translation``.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3)
    translation : ndarray, shape (3,) [m]
    scale : float
        1 unless fitted.
    residuals : ndarray, shape (k,)
        Distance of each mapped tracker point from its robot point [m].
    left_out : ndarray, shape (k,)
        The same distance with the transform fitted to the other points [m] (NaN where the
        others cannot fix one): least squares spreads one bad point's error over all the
        residuals, this shows it where it is.

    """

    rotation: FloatArray
    translation: FloatArray
    scale: float
    residuals: FloatArray
    left_out: FloatArray

    @property
    def rms(self) -> float:
        """Return the root-mean-square residual [m]."""
        return float(np.sqrt(np.mean(self.residuals ** 2)))

    def apply(self, points: ArrayLike) -> FloatArray:
        """Map tracker points (..., 3) into the robot's frame [m]."""
        return self.scale * np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def base_pose(self) -> list[float]:
        """
        Return the robot base's pose in the tracker's frame, ``[x, y, z, roll, pitch, yaw]``.

        What the trajectory server's ``base_pose`` takes when its task frame is the tracker's
        (a fitted scale is not part of a pose: it belongs in the task's retargeting).
        """
        inverse = self.rotation.T
        origin = -inverse @ self.translation / self.scale
        r = inverse
        pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
        roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
        return [float(v) for v in origin] + [roll, pitch, yaw]

    def describe(self) -> list[str]:
        """Return report lines: the transform and each point's residual."""
        angle = math.degrees(float(np.linalg.norm(rotation_vector(self.rotation))))
        quaternion = np.round(matrix_to_quaternion(self.rotation), 6).tolist()
        lines = [f'rotation (x, y, z, w) {quaternion} ({angle:.2f} deg), translation '
                 f'{np.round(self.translation, 5).tolist()} m, scale {self.scale:.6g}',
                 f'residual rms {1e3 * self.rms:.3f} mm, worst {1e3 * self.residuals.max():.3f} '
                 f'mm (point {int(np.argmax(self.residuals))})']
        lines += [f'  point {i}: {1e3 * r:.3f} mm, {1e3 * o:.3f} mm fitted without it'
                  for i, (r, o) in enumerate(zip(self.residuals, self.left_out))]
        return lines


def calibrate(tracker_points: ArrayLike, robot_points: ArrayLike, with_scale: bool = False,
              min_spread_m: float = 0.02) -> Calibration:
    """
    Fit the transform that maps tracker points onto robot points, by least squares.

    Parameters
    ----------
    tracker_points, robot_points : array_like, shape (k, 3)
        The same k positions of the sensor, measured by the tracker and by the robot's forward
        kinematics [m].
    with_scale : bool
        Fit a scale too (Umeyama); default rigid.
    min_spread_m : float
        The points must spread at least this far off their best line [m] (the second singular
        value of the centred set over sqrt(k)), or the rotation about that line is unknown.

    Returns
    -------
    Calibration

    Raises
    ------
    ParameterError
        Shapes that differ or are not (k, 3), values not finite, fewer than three points,
        points (nearly) on one line, or coincident.
    """
    rotation, translation, scale = _fit(tracker_points, robot_points, with_scale, min_spread_m)
    a = np.asarray(tracker_points, dtype=float)
    b = np.asarray(robot_points, dtype=float)
    residuals = np.linalg.norm(scale * a @ rotation.T + translation - b, axis=1)
    left_out = np.full(a.shape[0], math.nan)
    for i in range(a.shape[0]):
        others = np.arange(a.shape[0]) != i
        try:
            r, t, c = _fit(a[others], b[others], with_scale, min_spread_m)
        except ParameterError:
            continue
        left_out[i] = float(np.linalg.norm(c * r @ a[i] + t - b[i]))
    return Calibration(rotation, translation, scale, residuals, left_out)


def _fit(tracker_points: ArrayLike, robot_points: ArrayLike, with_scale: bool,
         min_spread_m: float) -> tuple[FloatArray, FloatArray, float]:
    """Return the least-squares rotation, translation and scale (see :func:`calibrate`)."""
    a = np.asarray(tracker_points, dtype=float)
    b = np.asarray(robot_points, dtype=float)
    if a.ndim != 2 or a.shape[1:] != (3,) or b.shape != a.shape:
        raise ParameterError(f'calibration: expected two (k, 3) point sets of the same size, got '
                             f'{a.shape} and {b.shape}')
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ParameterError('calibration: a point is not finite')
    k = a.shape[0]
    if k < 3:
        raise ParameterError(f'calibration: {k} point pairs, need at least 3 (not on one line) '
                             'to fix a rotation')
    a_mean, b_mean = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - a_mean, b - b_mean
    for name, centred in (('tracker', a0), ('robot', b0)):
        spread = np.linalg.svd(centred, compute_uv=False) / math.sqrt(k)
        if spread[0] < min_spread_m:
            raise ParameterError(f'calibration: the {name} points are all within '
                                 f'{1e3 * spread[0]:.3g} mm of one point: move the arm between '
                                 'them')
        if spread[1] < min_spread_m:
            raise ParameterError(
                f'calibration: the {name} points lie on one line (they spread '
                f'{1e3 * spread[1]:.3g} mm off it, need {1e3 * min_spread_m:.3g} mm): the '
                'rotation about it is unknown; add configurations off that line')
    u, sigma, vt = np.linalg.svd(b0.T @ a0 / k)
    sign = np.diag([1.0, 1.0, 1.0 if np.linalg.det(u @ vt) > 0.0 else -1.0])
    rotation = u @ sign @ vt
    scale = float(np.trace(np.diag(sigma) @ sign) / np.mean(np.sum(a0 ** 2, axis=1))) \
        if with_scale else 1.0
    return rotation, b_mean - scale * rotation @ a_mean, scale
