# arm_sim: a simulated arm of any URDF (motion_model.sim.serial_arm), here the package's planar
# two-link arm in the vertical x-z plane; the demo's --robot option and the launch files' robot
# arguments give it another (config/robots/).
/arm_sim:
  ros__parameters:
    # 'trajectory': follow joint_trajectory (and ~/follow_joint_trajectory where control_msgs is
    # installed) as a JointTrajectoryController; 'stream': follow setpoint/setpoint_velocity.
    input_mode: trajectory
    # The arm's URDF (XML text), or its file (a path or package://); both '': the
    # robot_description topic. Its inertias, damping and joint limits are the simulation's.
    robot_description: ''
    robot_description_file: package://motion_model/urdf/planar_arm.urdf
    # URDF links at the two ends of the chain.
    base_link: base_link
    tip_link: hand
    # The joints at rest at start [rad], here the seed of the inverse kinematics of
    # initial_position (elbow up).
    initial_joint_positions: [0.8, -1.8]
    # The hand at rest at start, [x, y, z] in frame_id [m]: where the bundled demonstrations
    # start the toss (the mean toss start.x, start.z of the model `motion-model train
    # data/juggling_demonstrations` makes; `motion-model inspect` shows it). Models trained on
    # other demonstrations: set it from their inspect output. `make demo` and
    # juggling_sim.launch.py both use this file.
    initial_position: [0.5829, 0.0, -0.011]
    # Pose of base_link in frame_id, [x, y, z, roll, pitch, yaw] [m, rad].
    base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # Simulation and publishing rate [Hz]; each tick simulates all the time elapsed since the
    # last, in sub-steps of internal_step_s.
    rate_hz: 250.0
    # Frame of `ee_pose` and `tracking_error`; setpoints are read in it.
    frame_id: world
    # Stream mode: use `setpoint_velocity` as feed-forward and to extrapolate between setpoints.
    use_velocity_feedforward: true
    # Stream mode: feed forward the acceleration estimated from successive setpoint_velocity
    # messages by their stamps (the arm's inverse dynamics, as trajectory mode feeds the plan's
    # accelerations forward); without it the hand overshoots the toss's speed by ~0.4 m/s and
    # the ball leaves ~9 % too fast.
    use_acceleration_feedforward: true
    # Stream mode: time constant of the low-pass on that estimate [s]; 0: the raw differences.
    acceleration_filter_s: 0.005
    # Stream mode: extrapolate a setpoint with its velocity for at most this long [s]: bridges
    # a late setpoint.
    max_extrapolation_s: 0.05
    # Stream mode: follow the setpoints' orientation too; auto: on six joints or more.
    track_orientation: auto
    # First-order lag from commanded to applied torque [s].
    actuator_time_constant_s: 0.005
    # Natural frequency of the joint PD loops [Hz]; sets kp and kd unless they are given.
    bandwidth_hz: 15.0
    # Damping ratio of the joint PD loops.
    damping_ratio: 0.9
    # Proportional and derivative gains per joint [N m/rad], [N m s/rad]; [0.0]: from
    # bandwidth_hz.
    kp: [0.0]
    kd: [0.0]
    # Add the model's gravity torque to the joint command where no feed-forward is given.
    gravity_compensation: true
    # Largest integration sub-step [s].
    internal_step_s: 0.001
