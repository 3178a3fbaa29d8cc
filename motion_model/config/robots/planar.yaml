# The package's planar two-link arm (urdf/planar_arm.urdf) in the vertical x-z plane of the task
# frame `world`, its shoulder at the origin: the juggling task as demonstrated, unscaled.
# Read by motion_model.demo.robots (`motion-model demo --robot planar`, juggling_sim.launch.py's
# `robot` argument, the tests); its node sections go on top of config/<node>.yaml.
robot: planar
urdf: package://motion_model/urdf/planar_arm.urdf
base_link: base_link
tip_link: hand
arm_sim:
  # The seed of the inverse kinematics of config/arm_sim.yaml's initial_position: elbow up.
  initial_joint_positions: [0.8, -1.8]
trajectory_server: {}
juggling_world: {}
