# The Universal Robots UR5 from its real URDF (example-robot-data's ur_description, BSD-3),
# juggling in the vertical x-z plane in front of it as the Panda does, the tool facing up.
# Read by motion_model.demo.robots; its node sections go on top of config/<node>.yaml.
robot: ur5
urdf: example-robot-data:ur_description/urdf/ur5_robot.urdf
base_link: base_link
tip_link: tool0
retarget:
  velocity_scale: 0.28
  acceleration_scale: 0.25
  origin: [0.5829, 0.0, -0.011]
  to: [0.45, 0.0, 0.35]
arm_sim:
  initial_joint_positions: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
  initial_position: [0.45, 0.0, 0.35]
trajectory_server:
  orientation: hold
juggling_world: {}
