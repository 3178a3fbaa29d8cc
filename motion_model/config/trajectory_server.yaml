# trajectory_server: a trained task model as a live setpoint stream, replanned when the target
# moves or the arm lags (motion_model.core.execution.TaskExecutor).
/trajectory_server:
  ros__parameters:
    # Task model file (JSON, from `motion-model train`) loaded at start; '': none, wait for
    # ~/load_model. Read only (restart to change; ~/load_model replaces the model at runtime).
    model_file: ''
    # Task file (YAML: phases, conditions, constraints, end criteria); '': the installed
    # package's config/juggling_task.yaml. Read only.
    task_file: ''
    # Setpoint rate [Hz], 1..2000. Read only.
    rate_hz: 200.0
    # Frame of setpoints, plans and conditions; ee_pose, target and tracking_error in another
    # frame are ignored. Read only.
    frame_id: world
    # Replanning (eq. 10): 'smooth' (the change of least acceleration energy over the rest of
    # the phase: 1.0-1.3x the plan's peak acceleration for a 5 cm move at tau <= 0.6, against
    # up to 10x and 11x for the other two; bench/bench_replan.py), 'minimal' (the printed
    # formula: minimum-norm change of P) or 'hyperplane' (Delta P = F Delta Q, as the paper's
    # text asks).
    replan_mode: smooth
    # Keep the velocity at the hand-off of a replan unchanged (no kink in the setpoints).
    velocity_continuity: true
    # A tracking error (desired minus actual) above this restarts the plan from the arm [m].
    tracking_error_threshold_m: 0.1
    # After a tracking-error replan, ignore tracking errors this long: the arm needs time to
    # respond to the new plan [s].
    replan_min_interval_s: 0.1
    # No replan when less than this is left of the phase (eq. 10 degenerates at tau = 1) [s].
    min_replan_horizon_s: 0.05
    # A target this close to the planned end (and a reach time within one period) changes
    # nothing [m].
    target_deadband_m: 0.0001
    # Without an ee_pose for this long the end criteria see the setpoints instead [s]: bridges
    # a short gap; at most half pose_silence_stop_s.
    pose_timeout_s: 0.1
    # Safe stop: a run whose ee_pose (once heard) is silent this long stops and holds the last
    # setpoint with zero velocity, and waits for a new goal [s]; 0: off, else at least twice
    # pose_timeout_s.
    pose_silence_stop_s: 0.5
    # Safe stop: a tracking error above this for tracking_error_stop_s stops the run and holds
    # [m]; 0: off, else above tracking_error_threshold_m (which replans from the arm).
    tracking_error_stop_m: 0.25
    # How long the tracking error must stay above tracking_error_stop_m [s].
    tracking_error_stop_s: 0.2
    # Lifecycle: configure and activate when the node starts (the simulator, the tests); false:
    # stay unconfigured for a lifecycle manager or `ros2 lifecycle set` (robot.launch.py).
    # Read only.
    autostart: true
    # Start a run of `cycles` cycles at every activation (needs a model). Read only.
    run_on_activate: false
    # Cycles a run_on_activate run makes; 0: until stopped (the ~/execute_task action sets its
    # own). Read only.
    cycles: 1
    # Period of /diagnostics [s]. Read only.
    diagnostics_period_s: 1.0
    # A run (run_on_activate or an execute_task goal) starts once the arm listens (a subscriber on
    # setpoint) and reports (an ee_pose within pose_timeout_s), or after this long without them,
    # with a warning [s]; 0: at once.
    start_wait_s: 5.0
    # Seed of the random targets (training distribution) and durations (observed range).
    # Read only.
    seed: 0
    # 'trajectory': send each phase's plan whole (joint_trajectory, cartesian_trajectory) at
    # its start and after every replan; 'stream': also setpoint and setpoint_velocity at
    # rate_hz, for Cartesian controllers that take a pose stream. Read only.
    output_mode: trajectory
    # A replan takes over this far ahead of now [s]: the arm keeps executing what it has until
    # then, and the trajectory sent after the replan starts there (longer than the replan and
    # the inverse kinematics take, or the arm gets the trajectory after its start).
    handoff_lead_s: 0.05
    # The tick in trajectory mode [Hz] (at most rate_hz; 'stream' ticks at rate_hz): the arm
    # has the whole plan, so the tick only stands in for a silent ee_pose (the end criteria
    # see the plan's rows then), stops a run and waits for the arm. Read only.
    trajectory_tick_hz: 50.0
    # Points per second of the trajectories sent: every k-th plan row (at most rate_hz) and
    # the last; the controller interpolates quintic splines between them. Read only.
    trajectory_rate_hz: 50.0
    # The arm's URDF as XML text (as robot_state_publisher and ros2_control take it); '': read
    # robot_description_file; both '': the robot_description topic (transient local, as
    # robot_state_publisher publishes it). There is no default arm: without one the server does
    # not configure (the simulated launch and `make demo` pass the planar arm's). Read only.
    robot_description: ''
    robot_description_file: ''
    # URDF link at the root of the chain and the link that follows the plan (required). Read
    # only.
    base_link: base_link
    tip_link: ''
    # The chain's joints in the order the trajectories list them; ['']: the URDF chain order.
    # Read only.
    joint_names: ['']
    # Joint acceleration limits [rad/s^2] in joint_names order (a URDF has none: e.g. the
    # manufacturer's); [0.0]: none. Read only.
    acceleration_limits: [0.0]
    # Check every row's rigid-body torques (the URDF's inertias) against its effort limits.
    # Read only.
    check_effort: true
    # The arm controller's update rate [Hz]: the quintic spline it plays between the points of
    # a trajectory is sampled at it and checked against the joint limits. Read only.
    controller_rate_hz: 1000.0
    # The hand's orientation in the plans: hold (the one it has when a run starts), fixed
    # (orientation_quaternion, in frame_id), free (the position alone), auto (hold on six
    # joints or more, else free). Read only.
    orientation: auto
    orientation_quaternion: [0.0, 0.0, 0.0, 1.0]
    # Pose of base_link in frame_id [x, y, z, roll, pitch, yaw] [m, rad]: where the
    # demonstrated task is in front of the robot. Read only.
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # The self-motion of a redundant arm pulls towards this posture [rad] ([0.0]: where each
    # run starts) at posture_gain [1/s], in the null space only. Read only.
    rest_posture: [0.0]
    posture_gain: 1.0
    # A plan whose weakest direction the hand can move along at less than this with every
    # joint at its speed limit is refused as too near a singularity [m/s]. Read only.
    singularity_guard_mps: 0.02
    # A plan that breaks a joint limit or the hand's max_velocity or max_acceleration is
    # re-timed at most this many times slower (a replan: the rest of the phase), else refused
    # (never sent). Read only.
    max_time_scale: 4.0
    # The hand's limits in every plan sent: speed [m/s] and acceleration [m/s^2]; 0: none. A
    # plan or replan beyond them is re-timed slower; in the catch (its end is the ball's
    # arrival) a plan or replan keeps the share of its move that fits, logged, or is refused.
    # The bundled model's plans for the mean training conditions peak at 3.9 m/s and 82 m/s^2
    # (toss and down at their shortest demonstrated durations): these leave them room (a catch
    # after a toss released too fast needed 5.75 m/s) and stop a replan that would be far
    # beyond (bench/bench_replan.py: up to 200 m/s^2).
    max_velocity: 6.0
    max_acceleration: 120.0
    # The workspace: the box [x, y, z] [m] in frame_id a target must lie in (faces included); a
    # target outside it, or not finite, is refused and counted on /diagnostics, and nothing is
    # planned toward it. -.inf / .inf: no bound on that axis (the node's default: none). This
    # is the simulated planar arm's juggling box: the demonstrations' points span x 0.31..0.62
    # m, z -0.30..0.26 m; the arm reaches 0.95 m from its shoulder at the origin; y = 0 in the
    # x-z plane; nothing below the juggling world's floor (-0.5 m).
    workspace_min: [0.15, -0.05, -0.45]
    workspace_max: [0.85, 0.05, 0.4]
    # Also publish the running phase's 95% predictive band (plan -+ t_0.975 std per
    # coordinate, the std at the conditions the phase was planned for) on planned_band_lower
    # and planned_band_upper (nav_msgs/Path, latched, with planned_path), for RViz. Read only.
    publish_band: false
    # control_msgs/FollowJointTrajectory action that gets each joint trajectory as a goal
    # (e.g. /arm_controller/follow_joint_trajectory); '': off. Needs control_msgs. Read only.
    follow_joint_trajectory_action: ''
