# The Franka Emika Panda from its real URDF (example-robot-data's panda_description, Apache-2.0:
# franka_ros), juggling in the vertical x-z plane in front of it, the cup facing up.
# Read by motion_model.demo.robots (`motion-model demo --robot panda`, juggling_sim.launch.py's
# `robot` argument, the tests); its node sections go on top of config/<node>.yaml.
robot: panda
urdf: example-robot-data:panda_description/urdf/panda.urdf
base_link: panda_link0
tip_link: panda_hand_tcp
# The person's juggling scaled onto the Panda (motion_model.core.retarget). The demonstrated
# hand leaves at ~3 m/s and stops at ~6 g; Franka quotes 1.7 m/s for the hand, and at any
# Froude scale (gravity kept) the toss needs 2.3-2.8 times the joints' torque limits. So speeds
# scale by 0.28 and accelerations by 0.25: the toss is 0.31 times the person's, 1.12 times
# slower, in a world whose gravity is a quarter of Earth's (dynamically similar to the
# person's: the ball flies for as long, relative to the movement, as it did for them). The
# person's mean toss start (`motion-model inspect`: start.x, start.z) lands 0.55 m in front of
# the base, 0.45 m up.
retarget:
  velocity_scale: 0.28
  acceleration_scale: 0.25
  origin: [0.5829, 0.0, -0.011]
  to: [0.55, 0.0, 0.45]
arm_sim:
  # A posture with the hand at `to`, the cup up (the TCP's z axis along +z), 0.19 of each
  # joint's range from its limits.
  initial_joint_positions: [-1.11, 1.11, 1.11, -2.08, 1.81, 0.97, 0.0]
  # [0.0]: the joints above as they are (config/arm_sim.yaml's is the planar arm's hand).
  initial_position: [0.0]
trajectory_server:
  orientation: hold
  # Franka's published joint velocity limits are the URDF's (2.175 rad/s for joints 1-4, 2.61
  # for 5-7: Franka Control Interface, "Robot and interface specifications").
juggling_world: {}
