"""The trajectory_server's parameters: one table, declared, fed to ExecutorConfig, documented.

A row with ``feeds='ExecutorConfig'`` sets the :class:`~motion_model.core.execution.ExecutorConfig`
field of its name, which validates it (at configure, and on every runtime change of one that is
not read only); the node reads the others itself.  ``make docs`` lists the table as declared.
"""

from __future__ import annotations

import math

from motion_model.core.replanning import DEFAULT_REPLAN_MODE, REPLAN_MODES
from motion_model.nodes._common import Param
from motion_model.nodes._robot_description import DESCRIPTION_PARAMETERS
from motion_model.robot import ORIENTATION_MODES

__all__ = ['EXECUTOR', 'JOINT_SPACE', 'OUTPUT_MODE', 'ORIENTATION', 'PARAMETERS']

#: The settings objects the parameters feed.
EXECUTOR = 'ExecutorConfig'
JOINT_SPACE = 'JointSpaceSettings'
_RESTART = ' (read only: restart to change)'

OUTPUT_MODE = Param(
    'output_mode', 'trajectory', "'trajectory': the joint_trajectory and cartesian_trajectory "
    "topics only; 'stream': also setpoint and setpoint_velocity at rate_hz, for Cartesian "
    'controllers that take a pose stream' + _RESTART, read_only=True,
    choices=('trajectory', 'stream'))

ORIENTATION = Param(
    'orientation', 'auto', "The hand's orientation in the plans: 'hold' keeps the one it has "
    "when a run starts, 'fixed' the orientation_quaternion, 'free' plans the position alone (the "
    "wrist follows the rest posture); 'auto': hold on a chain of six joints or more, else free"
    + _RESTART, read_only=True, choices=ORIENTATION_MODES, feeds=JOINT_SPACE)

PARAMETERS: tuple[Param, ...] = DESCRIPTION_PARAMETERS + (
    Param('model_file', '', 'Task model file (JSON, from `motion-model train`) loaded at start; '
          "'': none, wait for ~/load_model" + _RESTART, read_only=True),
    Param('task_file', '', "Task file (YAML) with the phases and end criteria; '': the "
          "installed package's config/juggling_task.yaml" + _RESTART, read_only=True),
    Param('rate_hz', 200.0, 'Setpoint rate [Hz]' + _RESTART, (1.0, 2000.0), read_only=True,
          feeds=EXECUTOR),
    Param('frame_id', 'world', 'Frame of setpoints, plans and conditions; incoming poses and '
          'targets must be in it' + _RESTART, read_only=True),
    Param('replan_mode', DEFAULT_REPLAN_MODE, "Replanning (eq. 10): 'smooth' (the change with "
          "the least acceleration energy over the rest of the phase), 'minimal' (the printed "
          "formula, minimum-norm change of P) or 'hyperplane' (Delta P = F Delta Q, as the "
          "paper's text asks).", choices=REPLAN_MODES, feeds=EXECUTOR),
    Param('velocity_continuity', True, 'Keep the velocity at the hand-off of a replan unchanged '
          '(no kink).', feeds=EXECUTOR),
    Param('tracking_error_threshold_m', 0.1, 'A tracking error above this [m] restarts the plan '
          'from the arm.', (1e-6, 10.0), feeds=EXECUTOR),
    Param('replan_min_interval_s', 0.1, 'After a tracking-error replan, ignore tracking errors '
          'this long [s].', (0.0, 3600.0), feeds=EXECUTOR),
    Param('min_replan_horizon_s', 0.05, 'No replan when less than this is left of the phase '
          '[s].', (0.0, 3600.0), feeds=EXECUTOR),
    Param('target_deadband_m', 1e-4, 'A target this close to the planned end changes nothing '
          '[m].', (0.0, 10.0), feeds=EXECUTOR),
    Param('pose_timeout_s', 0.1, 'Without an ee_pose for this long [s], the end criteria see '
          'the setpoints (a short gap); at most half pose_silence_stop_s.', (1e-4, 3600.0),
          feeds=EXECUTOR),
    Param('pose_silence_stop_s', 0.5, 'Safe stop: a run whose ee_pose, once heard, is silent '
          'this long [s] stops and holds the last setpoint with zero velocity; 0: off, else at '
          'least twice pose_timeout_s.', (0.0, 3600.0), feeds=EXECUTOR),
    Param('tracking_error_stop_m', 0.25, 'Safe stop: a tracking error above this [m] for '
          'tracking_error_stop_s stops the run and holds; 0: off, else above '
          'tracking_error_threshold_m.', (0.0, 10.0), feeds=EXECUTOR),
    Param('tracking_error_stop_s', 0.2, 'How long the tracking error must stay above '
          'tracking_error_stop_m for a safe stop [s].', (0.0, 3600.0), feeds=EXECUTOR),
    Param('autostart', True, 'Configure and activate when the node starts; false: wait for a '
          'lifecycle manager (~/change_state)' + _RESTART, read_only=True),
    Param('run_on_activate', False, 'Start a run of `cycles` cycles at every activation (needs '
          'a model)' + _RESTART, read_only=True),
    Param('diagnostics_period_s', 1.0, 'Period of /diagnostics [s]' + _RESTART, (0.05, 60.0),
          read_only=True),
    Param('cycles', 1, 'Cycles a run_on_activate run makes; 0: until stopped' + _RESTART,
          (0, 10 ** 9), read_only=True),
    Param('start_wait_s', 5.0, 'A run (run_on_activate or an execute_task goal) starts once the '
          'arm listens (a subscriber on setpoint) and reports (an ee_pose within '
          'pose_timeout_s), or after this long [s] without them, with a warning; 0: at once.',
          (0.0, 3600.0)),
    Param('seed', 0, 'Seed of the random targets and durations' + _RESTART, read_only=True,
          feeds=EXECUTOR),
    OUTPUT_MODE,
    Param('handoff_lead_s', 0.05, 'A replan takes over this far ahead of now [s]: the arm keeps '
          'what it executes until then, and the trajectory sent after a replan starts there.',
          (0.0, 10.0), feeds=EXECUTOR),
    Param('trajectory_tick_hz', 50.0, "The tick's rate in trajectory output mode [Hz] (at most "
          "rate_hz; 'stream' ticks at rate_hz): the arm has the whole plan, and the tick only "
          'stands in for a silent ee_pose, stops a run, and waits for the arm' + _RESTART,
          (1.0, 2000.0), read_only=True),
    Param('trajectory_rate_hz', 50.0, 'Points per second of the trajectories sent (every k-th '
          'row of the plan, at most rate_hz, and its last row)' + _RESTART, (1.0, 2000.0),
          read_only=True),
    Param('controller_rate_hz', 1000.0, "The arm controller's update rate [Hz]: the spline it "
          'plays between the points of a trajectory is checked against the joint limits at it'
          + _RESTART, (1.0, 100000.0), read_only=True, feeds=JOINT_SPACE),
    Param('acceleration_limits', [0.0], 'Joint acceleration limits [rad/s^2] in joint_names '
          "order (a URDF has none; e.g. the manufacturer's); [0.0] or []: none" + _RESTART,
          read_only=True),
    Param('check_effort', True, "Check every row's rigid-body torques against the URDF's effort "
          'limits too' + _RESTART, read_only=True, feeds=JOINT_SPACE),
    ORIENTATION,
    Param('orientation_quaternion', [0.0, 0.0, 0.0, 1.0], "The hand's orientation in frame_id "
          "for orientation 'fixed', [x, y, z, w]" + _RESTART, read_only=True),
    Param('base_pose', [0.0] * 6, 'Pose of base_link in frame_id, [x, y, z, roll, pitch, yaw] '
          '[m, rad] (as a static transform gives it): where the task is in front of the robot'
          + _RESTART, read_only=True),
    Param('rest_posture', [0.0], "Joint positions the arm's self-motion pulls towards [rad]; "
          '[0.0] or []: where each run starts' + _RESTART, read_only=True),
    Param('posture_gain', 1.0, 'Rate of that pull [1/s], in the null space only' + _RESTART,
          (0.0, 100.0), read_only=True),
    Param('singularity_guard_mps', 0.02, 'A plan whose weakest direction the hand can move '
          'along at less than this with every joint at its speed limit is refused [m/s]'
          + _RESTART, (0.0, 10.0), read_only=True),
    Param('max_time_scale', 4.0, "A plan that breaks a joint limit or the hand's max_velocity "
          'or max_acceleration is re-timed at most this many times slower (the rest of the '
          "phase, from a replan's hand-off); beyond that it is refused" + _RESTART,
          (1.0, 100.0), read_only=True, feeds=EXECUTOR),
    Param('max_velocity', 0.0, 'Largest speed of the hand in any plan sent [m/s]; 0: no limit. '
          'A plan or replan beyond it is re-timed slower; in the phase whose end the world '
          'sets it keeps the share of its move that fits (logged); else it is refused.',
          (0.0, 1000.0), feeds=EXECUTOR),
    Param('max_acceleration', 0.0, 'Largest acceleration of the hand in any plan sent [m/s^2]; '
          '0: no limit. As max_velocity.', (0.0, 100000.0), feeds=EXECUTOR),
    Param('workspace_min', [-math.inf] * 3, 'Corner [x, y, z] [m] in frame_id of the box a '
          'target must lie in (its faces included): a target outside it, or not finite, is '
          'refused and counted on /diagnostics, and nothing is planned toward it; -inf: no '
          'bound on that axis.', feeds=EXECUTOR),
    Param('workspace_max', [math.inf] * 3, 'The opposite corner [x, y, z] [m]; inf: no bound on '
          'that axis.', feeds=EXECUTOR),
    Param('publish_band', False, "Also publish the running phase's 95% predictive band on "
          'planned_band_lower and planned_band_upper (nav_msgs/Path, with planned_path), for '
          'RViz' + _RESTART, read_only=True),
    Param('follow_joint_trajectory_action', '', 'control_msgs/FollowJointTrajectory action to '
          'send each joint trajectory to as a goal (e.g. '
          "/arm_controller/follow_joint_trajectory); '': off" + _RESTART, read_only=True),
)
