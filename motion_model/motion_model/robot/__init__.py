"""
The robot side, ROS-free: URDF kinematics, joint plans within limits, JTC-style following.

``kinematics`` reads a chain from a URDF (pinocchio, imported on first use); ``joint_plan``
turns a Cartesian plan of the hand into a joint trajectory and checks or retimes it against the
joint limits; ``joint_space`` is the executor's plan check on top of them (which rows are sent,
the seed, the re-timing verdict, the hold); ``interpolation`` checks and follows joint
trajectories as ros2_control's JointTrajectoryController does. The simulated arm's URDF is
``planar_arm_urdf()``.
"""

import pathlib

from motion_model.robot.errors import (ChainError, LimitError, ParameterError, RobotError,
                                       TrajectoryError, UnreachableError, URDFError)
from motion_model.robot.interpolation import (JointState, JointTrajectory,
                                              JointTrajectoryFollower, validate_trajectory)
from motion_model.robot.joint_plan import (check_limits, joint_torques, JointPlan,
                                           require_within, retime, to_joint_trajectory,
                                           Violation)
from motion_model.robot.joint_space import JointSpace, trajectory_rows
from motion_model.robot.kinematics import JointLimits, Kinematics

__all__ = ['RobotError', 'ParameterError', 'URDFError', 'ChainError', 'UnreachableError',
           'LimitError', 'TrajectoryError', 'JointLimits', 'Kinematics', 'JointPlan',
           'Violation', 'to_joint_trajectory', 'joint_torques', 'check_limits', 'require_within',
           'retime', 'JointSpace', 'trajectory_rows',
           'JointState', 'JointTrajectory', 'JointTrajectoryFollower', 'validate_trajectory',
           'planar_arm_urdf', 'PLANAR_ARM_BASE_LINK', 'PLANAR_ARM_TIP_LINK']

#: Base and tip links of the simulated arm's URDF.
PLANAR_ARM_BASE_LINK = 'base_link'
PLANAR_ARM_TIP_LINK = 'hand'


def planar_arm_urdf() -> pathlib.Path:
    """
    Path of the simulated planar arm's URDF (``share/motion_model/urdf/planar_arm.urdf``).

    Returns
    -------
    pathlib.Path
        The installed file when the package is installed with ament (found through the
        ament index), else the one in the source tree.

    Raises
    ------
    URDFError
        When neither exists.

    """
    candidates = []
    try:
        from ament_index_python.packages import (get_package_share_directory,
                                                 PackageNotFoundError)
        try:
            candidates.append(pathlib.Path(get_package_share_directory('motion_model'))
                              / 'urdf' / 'planar_arm.urdf')
        except PackageNotFoundError:
            pass        # not installed with ament: the source tree below
    except ImportError:
        pass            # no ament_index_python: plain Python use of the source tree
    candidates.append(pathlib.Path(__file__).resolve().parents[2] / 'urdf' / 'planar_arm.urdf')
    for path in candidates:
        if path.is_file():
            return path
    raise URDFError('planar_arm.urdf not found in ' + ', '.join(map(str, candidates)))
