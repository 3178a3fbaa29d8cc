"""
The robot side, ROS-free: URDF kinematics, joint plans within limits, JTC-style following.

``kinematics`` reads a chain from a URDF (pinocchio, imported on first use);
``differential_ik`` turns a Cartesian plan of the hand (its position, and its orientation when
one is planned) into a joint trajectory, resolving a redundant arm's self-motion;
``joint_plan`` checks or retimes it against the joint limits; ``joint_space`` is the executor's
plan check on top of them (the task frame placed in the base, the hand's orientation, every row
and the controller's spline checked, the plan sent carried on, the hold); ``interpolation``
checks and follows joint trajectories as ros2_control's JointTrajectoryController does;
``calibration`` finds the tracker's frame in the robot's. The simulated planar arm's URDF is
``planar_arm_urdf()``; real arms' come from their ``robot_description``, or from
``descriptions.example_robot_data()``.
"""

import pathlib

from motion_model.robot.differential_ik import Orientation, Redundancy, to_joint_trajectory
from motion_model.robot.errors import (ChainError, LimitError, ParameterError, RobotError,
                                       TrajectoryError, UnreachableError, URDFError)
from motion_model.robot.interpolation import (JointState, JointTrajectory,
                                              JointTrajectoryFollower, spline_at,
                                              spline_samples,
                                              validate_trajectory)
from motion_model.robot.joint_plan import (check_limits, joint_torques, JointPlan,
                                           require_within, retime, Violation)
from motion_model.robot.joint_space import (CheckedPlan, JointSpace, JointSpaceSettings,
                                            ORIENTATION_MODES, trajectory_rows)
from motion_model.robot.kinematics import JointLimits, Kinematics

__all__ = ['RobotError', 'ParameterError', 'URDFError', 'ChainError', 'UnreachableError',
           'LimitError', 'TrajectoryError', 'JointLimits', 'Kinematics', 'JointPlan',
           'Violation', 'Orientation', 'Redundancy', 'to_joint_trajectory', 'joint_torques',
           'check_limits', 'require_within', 'retime', 'JointSpace', 'JointSpaceSettings',
           'CheckedPlan', 'ORIENTATION_MODES', 'trajectory_rows',
           'JointState', 'JointTrajectory', 'JointTrajectoryFollower', 'validate_trajectory',
           'spline_at', 'spline_samples',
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
