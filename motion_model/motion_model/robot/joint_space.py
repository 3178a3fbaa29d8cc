"""
The arm's joint space as the trajectory server sends plans in it: the executor's plan check.

:class:`JointSpace` turns the hand's plan (a :class:`~motion_model.core.execution_types.PlanView`,
in the task frame) into a joint trajectory through the arm's URDF and checks it against the
joint limits before anything is sent (:meth:`JointSpace.check`, a
:data:`~motion_model.core.execution_types.PlanCheck`):

- the task frame is placed in the robot's base frame by ``base_pose`` (the pose of the URDF's
  ``base_link`` in the task frame, as a static transform gives it);
- the hand's orientation is planned too (:data:`ORIENTATION_MODES`): held where the run
  started, fixed at a configured one, or left to the null space (a chain that cannot orient
  its hand, such as the planar arm);
- every row from the hand-off is converted and checked (what a setpoint stream sends), and
  the quintic spline a JointTrajectoryController plays between the points a trajectory carries
  (:func:`trajectory_rows`) is sampled at the controller's rate and checked as well.

It remembers the plan that went out: the next plan starts where it has the joints (positions
and velocities, so a redundant arm's self-motion carries on), and it gives the hold.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple, Sequence

from motion_model.core.execution_types import PlanVerdict, PlanView
from motion_model.core.rotations import quaternion_to_matrix, rotation_matrix
from motion_model.robot.differential_ik import Orientation, Redundancy, to_joint_trajectory
from motion_model.robot.errors import LimitError, ParameterError, RobotError
from motion_model.robot.interpolation import spline_at, spline_samples
from motion_model.robot.joint_plan import check_limits, JointPlan, retime, Violation
from motion_model.robot.kinematics import Kinematics
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['JointSpace', 'JointSpaceSettings', 'CheckedPlan', 'trajectory_rows',
           'ORIENTATION_MODES', 'RETIME_MARGIN', 'SPLINE_TOLERANCE_M', 'base_transform']

FloatArray = NDArray[np.float64]

#: How many limit violations a refusal's message names.
_NAMED_VIOLATIONS = 3
#: A plan is re-timed by what the limits need and this much more: at the exact scale the
#: binding joint meets its limit only to rounding, and the re-timed plan is checked again.
RETIME_MARGIN = 1.01
#: How far [m] the hand may leave the plan where the arm plays the spline between two points
#: (the joints are solved at the points only). A smooth plan at 50 Hz points stays within
#: micrometres; only points too sparse for the motion (``trajectory_rate_hz``) come near this.
SPLINE_TOLERANCE_M = 1e-4
#: How the hand's orientation is planned: ``auto`` holds it on a chain of six joints or more
#: and leaves it free on a shorter one; ``hold`` keeps the orientation the hand has when a
#: run starts; ``fixed`` the configured ``orientation``; ``free`` plans the position alone.
ORIENTATION_MODES = ('auto', 'hold', 'fixed', 'free')


def trajectory_rows(plan: PlanView, rate_hz: float) -> NDArray[np.intp]:
    """
    Return the plan rows a trajectory message carries: from the hand-off, at most `rate_hz`.

    Every k-th row and the last: with velocities and accelerations a controller interpolates
    quintic splines between the points, and a point every 20 ms of a smooth plan loses nothing
    of it (the spline between them is checked all the same), while the message costs per point.

    Parameters
    ----------
    plan : PlanView
        The running plan; its rows before ``plan.handoff`` are what the arm already has.
    rate_hz : float
        Most points per second [Hz], > 0.

    Returns
    -------
    ndarray of int, shape (m,)
        Row indices, increasing, the first ``plan.handoff``, the last the plan's last row.

    """
    count = plan.times.shape[0]
    step = 1
    if count > 1:
        step = max(1, int(round(1.0 / (rate_hz * float(plan.times[1] - plan.times[0])))))
    rows = np.arange(plan.handoff, count, step)
    if rows[-1] != count - 1:
        rows = np.append(rows, count - 1)
    return rows


def base_transform(base_pose: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """
    Return the rotation (3, 3) and translation (3,) of ``[x, y, z, roll, pitch, yaw]``.

    The pose of the robot's base link in the task frame [m, rad] (roll about x, then pitch
    about y, then yaw about z, as ``static_transform_publisher`` and URDF ``rpy`` read them).

    Raises
    ------
    ParameterError
        When it is not six finite numbers.
    """
    pose = np.asarray(base_pose, dtype=float)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise ParameterError(f'base_pose: expected [x, y, z, roll, pitch, yaw] (six finite '
                             f'numbers [m, rad]), got {np.asarray(base_pose).tolist()}')
    roll, pitch, yaw = pose[3:]
    rotation = (rotation_matrix([0.0, 0.0, yaw]) @ rotation_matrix([0.0, pitch, 0.0])
                @ rotation_matrix([roll, 0.0, 0.0]))
    return rotation, pose[:3].copy()


@dataclass(frozen=True)
class JointSpaceSettings:
    """
    How :class:`JointSpace` plans and checks (the trajectory server's parameters).

    Attributes
    ----------
    max_time_scale : float
        A plan may be re-timed at most this many times slower to meet the limits.
    rate_hz : float
        Points per second of the trajectories sent (:func:`trajectory_rows`) [Hz].
    controller_rate_hz : float
        The controller's update rate [Hz]: the spline between the points is checked at it.
    orientation : str
        One of :data:`ORIENTATION_MODES`.
    fixed_orientation : tuple of float
        The hand's orientation in the task frame for ``orientation: fixed``, ``[x, y, z, w]``.
    base_pose : tuple of float
        Pose of the base link in the task frame, ``[x, y, z, roll, pitch, yaw]`` [m, rad].
    check_effort : bool
        Check the rigid-body torques of every row against the URDF's effort limits too.
    redundancy : motion_model.robot.Redundancy, optional
        The null-space pulls and the singularity guard (None: the defaults, rest posture where
        each run starts).

    """

    max_time_scale: float = 4.0
    rate_hz: float = 50.0
    controller_rate_hz: float = 1000.0
    orientation: str = 'auto'
    fixed_orientation: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)   # 4 values: checked
    base_pose: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    check_effort: bool = True
    redundancy: Redundancy | None = None

    def __post_init__(self) -> None:
        """Check every field; :class:`ParameterError` names the first bad one."""
        for name in ('max_time_scale', 'rate_hz', 'controller_rate_hz'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'{name}: expected a number > 0, got {value}')
        if self.max_time_scale < 1.0:
            raise ParameterError(f'max_time_scale: expected >= 1, got {self.max_time_scale}')
        if self.orientation not in ORIENTATION_MODES:
            raise ParameterError(f'orientation: expected one of {", ".join(ORIENTATION_MODES)},'
                                 f' got {self.orientation!r}')
        quaternion = np.asarray(self.fixed_orientation, dtype=float)
        if quaternion.shape != (4,) or not np.all(np.isfinite(quaternion)) \
                or abs(float(np.linalg.norm(quaternion)) - 1.0) > 1e-3:
            raise ParameterError(f'orientation_quaternion: expected a unit quaternion [x, y, z, '
                                 f'w], got {list(self.fixed_orientation)}')
        base_transform(self.base_pose)


class CheckedPlan(NamedTuple):
    """
    A plan that passed the check, as the outputs send it.

    Attributes
    ----------
    points : JointPlan
        At the trajectory's points (:func:`trajectory_rows`): what a JointTrajectory carries.
    rows : JointPlan
        At every row from the hand-off: the quintic spline through the points, as the arm's
        controller plays them (where the next plan starts, what :meth:`JointSpace.hold` holds).
    rotations : ndarray, shape (k, 3, 3)
        The hand's planned axes in the task frame at every row (for a stream's orientation and
        the Cartesian trajectory), what the joints of ``rows`` give.

    """

    points: JointPlan
    rows: JointPlan
    rotations: FloatArray


class JointSpace:
    """
    The arm's joint space from its URDF: a Cartesian plan to joint trajectories, checked.

    The life of a plan: :meth:`check` converts it and checks it (the executor calls it with
    every new plan); :meth:`take_checked` hands out the plan that passed, once, and remembers
    it as the plan sent; :meth:`hold` says where that plan has the joints at a time. The next
    plan starts where the plan sent has the joints at the next plan's hand-off; a run's first
    plan starts at the :meth:`set_seed` joints (where the arm is), and with ``orientation``
    ``hold`` the hand keeps the orientation it has there for the whole run.

    Parameters
    ----------
    kinematics : Kinematics
        The arm's chain (its URDF read with :meth:`Kinematics.from_urdf`).
    settings : JointSpaceSettings, optional

    Raises
    ------
    ParameterError
        ``orientation`` ``hold`` or ``fixed`` on a chain of fewer than six joints, which
        cannot hold an orientation and a position at once.

    """

    def __init__(self, kinematics: Kinematics, settings: JointSpaceSettings | None = None
                 ) -> None:
        self.kinematics = kinematics
        self.settings = settings if settings is not None else JointSpaceSettings()
        mode = self.settings.orientation
        if mode == 'auto':
            mode = 'hold' if kinematics.size >= 6 else 'free'
        if mode in ('hold', 'fixed') and kinematics.size < 6:
            raise ParameterError(
                f'orientation {mode!r}: the chain {kinematics.base_link} -> '
                f'{kinematics.tip_link} has {kinematics.size} joints, too few to hold the '
                "hand's orientation and its position at once (at least 6): use 'free'")
        self.orientation_mode = mode
        self._base_rotation, self._base_translation = base_transform(self.settings.base_pose)
        # Task-frame vectors into the base frame: v_base = R^T v_task.
        self._to_base = self._base_rotation.T
        self._fixed = (self._to_base @ quaternion_to_matrix(self.settings.fixed_orientation)
                       if mode == 'fixed' else None)
        n = kinematics.size
        self._seed: FloatArray = np.zeros(n)
        self._seed_velocity: FloatArray = np.zeros(n)
        self._held: FloatArray | None = None        # the run's hand axes in the base frame
        self._new_run = True
        self._checked: CheckedPlan | None = None    # the last plan that passed check()
        self._sent: CheckedPlan | None = None       # the last plan sent, seeds the next
        self.last_violations: tuple[Violation, ...] = ()

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Return the joints in the trajectories' order."""
        return tuple(self.kinematics.joint_names)

    def set_seed(self, names: Sequence[str], positions: Sequence[float],
                 velocities: Sequence[float] = ()) -> None:
        """
        Take where the arm's joints are (a JointState's names, positions [rad], velocities).

        Raises
        ------
        ParameterError
            When a joint of the chain is missing or has no position (nothing is taken).

        """
        names = list(names)
        try:
            index = [names.index(n) for n in self.joint_names]
            seed = np.array([float(positions[i]) for i in index])
        except (ValueError, IndexError):
            raise ParameterError(f'joint states of {names}, expected '
                                 f'{list(self.joint_names)}') from None
        if not np.all(np.isfinite(seed)):
            raise ParameterError(f'joint states: positions {seed.tolist()} not finite')
        velocity = np.zeros_like(seed)
        if len(velocities) == len(names):
            velocity = np.array([float(velocities[i]) for i in index])
            if not np.all(np.isfinite(velocity)):
                velocity = np.zeros_like(seed)
        self._seed, self._seed_velocity = seed, velocity

    # -- frames -----------------------------------------------------------------------------
    def to_base(self, positions: FloatArray, vectors: Sequence[FloatArray]
                ) -> tuple[FloatArray, list[FloatArray]]:
        """Return task-frame points (k, 3) and vectors (velocities, ...) in the base frame."""
        points = (positions - self._base_translation) @ self._base_rotation
        return points, [v @ self._base_rotation for v in vectors]

    def rotations_in_task(self, rotations: FloatArray) -> FloatArray:
        """Return hand axes (k, 3, 3) in the base frame as axes in the task frame."""
        return self._base_rotation @ rotations

    # -- the check --------------------------------------------------------------------------
    def check(self, plan: PlanView) -> PlanVerdict:
        """
        Convert the plan from its hand-off on and check its limits (a PlanCheck).

        Returns
        -------
        PlanVerdict
            Ok (:meth:`take_checked` then has it); or not, with the re-timing that would pass
            (the scale the limits need times :data:`RETIME_MARGIN`) and the limit broken; or
            not and 1.0 when no re-timing within ``max_time_scale`` passes or the inverse
            kinematics fails.

        """
        self._checked = None
        self.last_violations = ()
        settings = self.settings
        first = plan.handoff
        # The inverse kinematics at the trajectory's points only: the arm plays the quintic
        # spline through them (its joints, rates and accelerations there), so every other row
        # is that spline's, which costs a fraction of a solve (4x fewer solves at 200 / 50 Hz).
        picked = trajectory_rows(plan, settings.rate_hz)
        positions, (velocities, accelerations) = self.to_base(
            np.asarray(plan.positions[picked]),
            [np.asarray(plan.velocities[picked]), np.asarray(plan.accelerations[picked])])
        times = np.asarray(plan.times[picked])
        q_seed, qd_seed, new_run = self._seed_for(plan)
        orientation = self._orientation(q_seed, new_run, times.shape[0])
        try:
            points = to_joint_trajectory(self.kinematics, times, positions, velocities,
                                         accelerations, q_seed, qd_seed, orientation=orientation,
                                         redundancy=settings.redundancy)
        except RobotError as error:
            return PlanVerdict(False, 1.0, str(error))
        rows = self._rows(points, np.asarray(plan.times[first:]), picked - first)
        spline = self._spline(points)
        limits = self.kinematics.limits
        effort = self.kinematics if settings.check_effort else None
        at_rows = check_limits(rows, limits, effort)
        between = [] if spline is None else check_limits(spline, limits)
        if at_rows or between:
            self.last_violations = tuple(at_rows + between)
            # The log line names the first few; last_violations keeps them all.
            parts = [str(v) for v in at_rows] + [
                f'between the points, as a controller at {settings.controller_rate_hz:g} Hz '
                f'plays them: {v}' for v in between]
            more = len(parts) - _NAMED_VIOLATIONS
            message = ('joint plan outside the limits: ' + '; '.join(parts[:_NAMED_VIOLATIONS])
                       + (f'; and {more} more' if more > 0 else ''))
            try:
                scale = max(retime(rows, limits, settings.max_time_scale, effort)[1],
                            1.0 if spline is None else
                            retime(spline, limits, settings.max_time_scale)[1])
            except LimitError as cannot:
                return PlanVerdict(False, 1.0, f'{message}; not re-timed: {cannot}')
            return PlanVerdict(False, float(scale) * RETIME_MARGIN, message)
        strayed = self._strayed(plan, rows, picked)
        if strayed is not None:
            return PlanVerdict(False, 1.0, strayed)
        # Held or fixed (one orientation throughout), the joints meet it to 1e-6 rad at the
        # points; free, it is theirs at every row.
        rows_k = rows.times.shape[0]
        rotations = (np.repeat(np.asarray(orientation.rotations)[:1], rows_k, axis=0)
                     if orientation is not None else
                     np.array([self.kinematics.forward_pose(q)[1] for q in rows.positions]))
        self._checked = CheckedPlan(points, rows, self.rotations_in_task(rotations))
        if new_run:
            # The run's first plan went through: later ones carry on from what is sent.
            self._new_run = False
            if self.orientation_mode == 'hold' and orientation is not None:
                self._held = orientation.rotations[0].copy()
        return PlanVerdict(True)

    def _orientation(self, q_seed: FloatArray, new_run: bool, k: int) -> Orientation | None:
        """Return the hand's orientation for a plan of ``k`` rows (None: position only)."""
        if self.orientation_mode == 'free':
            return None
        if self.orientation_mode == 'fixed':
            assert self._fixed is not None
            return Orientation.held(self._fixed, k)
        held = self._held
        if new_run or held is None:
            held = self.kinematics.forward_pose(q_seed)[1]
        return Orientation.held(held, k)

    @staticmethod
    def _rows(points: JointPlan, times: FloatArray, at: NDArray[np.intp]) -> JointPlan:
        """Return the spline through the points at the plan's rows `times` (the points at `at`)."""
        if points.times.shape[0] < 2:
            return points
        q, qd, qdd = spline_at(points.times, points.positions, points.velocities,
                               points.accelerations, times)
        # The points themselves where they are, not the spline's rounding of them.
        q[at], qd[at], qdd[at] = points.positions, points.velocities, points.accelerations
        return JointPlan(points.joint_names, times, q, qd, qdd)

    def _strayed(self, plan: PlanView, rows: JointPlan, picked: NDArray[np.intp]) -> str | None:
        """Return why the spline between the points leaves the plan's hand, or None if not.

        Half way between the points, where a quintic between exact ends strays most.
        """
        middle = (picked[:-1] + picked[1:]) // 2
        middle = middle[middle > picked[:-1]]           # segments with rows between the points
        if middle.shape[0] == 0:
            return None
        wanted, _ = self.to_base(np.asarray(plan.positions[middle]), [])
        q = np.asarray(rows.positions)[middle - plan.handoff]
        errors = np.array([np.linalg.norm(self.kinematics.forward(qi) - x)
                           for qi, x in zip(q, wanted)])
        worst = int(np.argmax(errors))
        if errors[worst] <= SPLINE_TOLERANCE_M:
            return None
        return (f'at t={float(plan.times[middle[worst]]):.4f} s the spline a controller plays '
                f'between the points leaves the plan by {1e3 * errors[worst]:.3g} mm (at most '
                f'{1e3 * SPLINE_TOLERANCE_M:g} mm): the points are too sparse for this motion '
                f'(trajectory_rate_hz {self.settings.rate_hz:g} Hz)')

    def _spline(self, points: JointPlan) -> JointPlan | None:
        """Return the controller's spline between the points, at its rate (None: one point)."""
        if points.times.shape[0] < 2:
            return None
        t, q, qd, qdd = spline_samples(points.times, points.positions, points.velocities,
                                       points.accelerations, self.settings.controller_rate_hz)
        return JointPlan(points.joint_names, t, q, qd, qdd)

    def take_checked(self) -> CheckedPlan | None:
        """
        Return the plan the last check passed, once; None if none.

        It is remembered as the plan sent: the next plan starts where it has the joints, and
        :meth:`hold` is read from it.

        """
        checked, self._checked = self._checked, None
        if checked is not None:
            self._sent = checked
        return checked

    def hold(self, t: float) -> FloatArray | None:
        """
        Return where the last plan sent puts the joints at time `t` [rad], shape (n,).

        Where the controller has them: the quintic spline it plays between the points sent
        (their first before their start, their last after their end); None before any plan
        was sent.

        """
        if self._sent is None:
            return None
        points = self._sent.points
        times = np.asarray(points.times)
        if t <= times[0] or times.shape[0] == 1:
            return np.array(points.positions[0])
        if t >= times[-1]:
            return np.array(points.positions[-1])
        q, _, _ = spline_at(times, points.positions, points.velocities, points.accelerations,
                            [t])
        held: FloatArray = q[0]
        return held

    def start_run(self) -> None:
        """Start a run: its first plan starts where the arm is (the :meth:`set_seed` joints).

        With ``orientation`` ``hold``, the hand keeps the orientation it has there.
        """
        self._new_run = True

    def rotation_at(self, t: float) -> FloatArray | None:
        """
        Return the hand's planned axes (3, 3) in the task frame at time `t` [s].

        Of the last plan sent, at its row nearest `t` (its first before its start, its last
        after its end); None before any plan was sent.

        """
        if self._sent is None:
            return None
        times = np.asarray(self._sent.rows.times)
        k = int(np.clip(np.searchsorted(times, t), 0, times.shape[0] - 1))
        if k > 0 and t - times[k - 1] < times[k] - t:
            k -= 1
        return np.asarray(self._sent.rotations[k])

    def _seed_for(self, plan: PlanView) -> tuple[FloatArray, FloatArray, bool]:
        """Return the sent plan's joints and velocities at `plan`'s hand-off, or the arm's."""
        sent = self._sent
        t0 = float(plan.times[plan.handoff])
        if self._new_run or sent is None or t0 < float(sent.rows.times[0]) - 1e-9:
            # A run's first plan, or one that starts before the plan sent (which it cannot
            # carry on from): from where the arm is.
            return self._seed, self._seed_velocity, True
        last = sent.rows
        k = min(int(np.searchsorted(last.times, t0 - 1e-9)), last.times.shape[0] - 1)
        if t0 > last.times[-1] + 1e-9:
            # After the plan's end: the arm holds its last point.
            return np.asarray(last.positions[-1]), np.zeros(self.kinematics.size), False
        return np.asarray(last.positions[k]), np.asarray(last.velocities[k]), False
