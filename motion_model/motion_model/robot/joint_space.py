"""
The arm's joint space as the trajectory server sends plans in it: the executor's plan check.

:class:`JointSpace` turns the hand's plan (a :class:`~motion_model.core.execution_types.PlanView`)
into a joint trajectory through the arm's URDF and checks it against the joint limits before
anything is sent (:meth:`JointSpace.check`, a
:data:`~motion_model.core.execution_types.PlanCheck`); it remembers the plan that went out,
which seeds the next one's inverse kinematics and gives the hold. :func:`trajectory_rows` picks
the rows of a plan that a trajectory message carries (and that are checked). Nothing here
depends on the number of joints.

"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

from motion_model.core.execution_types import PlanVerdict, PlanView
from motion_model.robot.errors import LimitError, ParameterError, RobotError
from motion_model.robot.joint_plan import JointPlan, require_within, retime, to_joint_trajectory
from motion_model.robot.kinematics import Kinematics
import numpy as np
from numpy.typing import NDArray

__all__ = ['JointSpace', 'trajectory_rows', 'RETIME_MARGIN']

FloatArray = NDArray[np.float64]

#: A plan is re-timed by what the limits need and this much more: at the exact scale the
#: binding joint meets its limit only to rounding, and the re-timed plan is checked again.
RETIME_MARGIN = 1.01


def trajectory_rows(plan: PlanView, rate_hz: float) -> NDArray[np.intp]:
    """
    Return the plan rows a trajectory message carries: from the hand-off, at most `rate_hz`.

    Every k-th row and the last: with velocities and accelerations a controller interpolates
    quintic splines between the points, and a point every 20 ms of a smooth plan loses nothing
    of it, while the inverse kinematics and the message cost per point.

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


class JointSpace:
    """
    The arm's joint space from its URDF: a Cartesian plan to joint trajectories, checked.

    The life of a plan: :meth:`check` converts it and checks it (the executor calls it with
    every new plan); :meth:`take_checked` hands out the joint trajectory of the plan that
    passed, once, and remembers it as the plan sent; :meth:`hold` says where that plan has the
    joints at a time.  The next plan's inverse kinematics starts where the plan sent has the
    joints at the next plan's hand-off; a run's first plan starts at the :meth:`set_seed`
    joints (where the arm is).

    Parameters
    ----------
    urdf : str
        The URDF's XML text or file path.
    base_link, tip_link : str
        The chain the plan's positions are for (the plan is in the base link's frame).
    joint_names : sequence of str
        The chain's joints in the trajectory's order; empty: the URDF's chain order.
    max_time_scale : float
        A plan may be re-timed at most this many times slower to meet the limits.
    rate_hz : float
        Points per second of the trajectories (:func:`trajectory_rows`) [Hz].

    Raises
    ------
    motion_model.robot.RobotError
        When the URDF lacks a link or a joint, or cannot be read (the message names it).

    """

    def __init__(self, urdf: str, base_link: str, tip_link: str, joint_names: Sequence[str],
                 max_time_scale: float, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.max_time_scale = max_time_scale
        self.kinematics = Kinematics.from_urdf(urdf, base_link, tip_link,
                                               list(joint_names) or None)
        # Where the arm is [rad]: the inverse kinematics' seed for a run's first phase.
        self._seed: FloatArray = np.zeros(len(self.joint_names))
        self._checked: Optional[JointPlan] = None   # the last plan that passed check()
        self._sent: Optional[JointPlan] = None      # the last plan sent, seeds the next

    @property
    def joint_names(self) -> Tuple[str, ...]:
        """Return the joints in the trajectories' order."""
        return tuple(self.kinematics.joint_names)

    def set_seed(self, names: Sequence[str], positions: Sequence[float]) -> None:
        """
        Take where the arm's joints are (a JointState's names and positions [rad]).

        Raises
        ------
        ParameterError
            When a joint of the chain is missing or has no position (nothing is taken).

        """
        names = list(names)
        try:
            seed = np.array([float(positions[names.index(n)]) for n in self.joint_names])
        except (ValueError, IndexError):
            raise ParameterError(f'joint states of {names}, expected '
                                 f'{list(self.joint_names)}') from None
        self._seed = seed

    def check(self, plan: PlanView) -> PlanVerdict:
        """
        Convert the plan from its hand-off on and check its limits (a PlanCheck).

        Returns
        -------
        PlanVerdict
            Ok (:meth:`take_checked` then has its joint trajectory); or not, with the re-timing
            that would pass (the scale the limits need times :data:`RETIME_MARGIN`) and the
            limit broken; or not and 1.0 when no re-timing within ``max_time_scale`` passes or
            the inverse kinematics fails.

        """
        self._checked = None
        rows = trajectory_rows(plan, self.rate_hz)
        try:
            joint = to_joint_trajectory(
                self.kinematics, plan.times[rows], plan.positions[rows],
                plan.velocities[rows], plan.accelerations[rows], self._seed_for(plan))
        except RobotError as error:
            return PlanVerdict(False, 1.0, str(error))
        limits = self.kinematics.limits
        try:
            require_within(joint, limits)
        except LimitError as error:
            try:
                _, scale = retime(joint, limits, self.max_time_scale)
            except LimitError as cannot:
                return PlanVerdict(False, 1.0, f'{error}; not re-timed: {cannot}')
            return PlanVerdict(False, float(scale) * RETIME_MARGIN, str(error))
        self._checked = joint
        return PlanVerdict(True)

    def take_checked(self) -> Optional[JointPlan]:
        """
        Return the joint trajectory of the plan the last check passed, once; None if none.

        It is remembered as the plan sent: the next plan starts where it has the joints, and
        :meth:`hold` is read from it.

        """
        joint, self._checked = self._checked, None
        if joint is not None:
            self._sent = joint
        return joint

    def hold(self, t: float) -> Optional[FloatArray]:
        """
        Return where the last plan sent puts the joints at time `t` [rad], shape (n,).

        Interpolated between its points (its first before its start, its last after its end);
        None before any plan was sent.

        """
        last = self._sent
        if last is None:
            return None
        times = np.asarray(last.times)
        positions = np.asarray(last.positions)
        return np.array([np.interp(t, times, positions[:, j])
                         for j in range(positions.shape[1])])

    def _seed_for(self, plan: PlanView) -> FloatArray:
        """Return the sent plan's joints at `plan`'s hand-off, or the arm's before any plan."""
        last = self._sent
        t0 = float(plan.times[plan.handoff])
        if last is not None and last.times[0] <= t0 + 1e-9:
            k = min(int(np.searchsorted(last.times, t0 - 1e-9)), last.times.shape[0] - 1)
            return np.asarray(last.positions[k])
        return self._seed
