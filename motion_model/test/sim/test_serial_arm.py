"""The URDF-generic simulated arm: the planar arm's own dynamics, and a Panda that tracks a plan.

The planar arm's URDF run through pinocchio must move as the analytic two-link model of
``motion_model.sim.arm`` does (the same inertias, damping, gains and actuator lag), and a Franka
Panda from its real URDF must follow a joint plan of the differential inverse kinematics within
a few millimetres, within its velocity and effort limits, and follow a Cartesian setpoint
stream with the hand's orientation.
"""

from motion_model.core.rotations import angle_between
from motion_model.robot import (Kinematics, Orientation, planar_arm_urdf, to_joint_trajectory)
from motion_model.robot.descriptions import example_robot_data
from motion_model.robot.interpolation import JointTrajectoryFollower
from motion_model.sim.arm import ArmParams, PlanarArm
from motion_model.sim.errors import ParameterError
from motion_model.sim.serial_arm import SerialArm, SerialArmParams
import numpy as np
import pytest

PANDA_REST = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope='module')
def panda():
    return Kinematics.from_urdf(example_robot_data('panda_description/urdf/panda.urdf'),
                                'panda_link0', 'panda_hand_tcp')


def sine(q0, amplitude, hz):
    w = 2.0 * np.pi * hz

    def reference(t):
        return (q0 + amplitude * np.sin(w * t), amplitude * w * np.cos(w * t),
                -amplitude * w * w * np.sin(w * t))
    return reference


def test_the_planar_urdf_moves_as_the_analytic_planar_arm():
    planar = PlanarArm(ArmParams())
    serial = SerialArm(Kinematics.from_urdf(planar_arm_urdf(), 'base_link', 'hand'),
                       planar.joint_positions)
    np.testing.assert_allclose(serial.kp, planar.kp, rtol=1e-5)
    np.testing.assert_allclose(serial.kd, planar.kd, rtol=1e-5)
    reference = sine(planar.joint_positions, np.array([0.4, -0.4]), 1.5)
    t = 0.0
    for _ in range(250):
        planar.track(0.004, lambda s: reference(t + s))
        serial.track(0.004, lambda s: reference(t + s))
        t += 0.004
    # The URDF's rods carry 1e-6 kg m^2 about their own axis that the analytic model lacks.
    np.testing.assert_allclose(serial.joint_positions, planar.joint_positions, atol=1e-6)
    np.testing.assert_allclose(serial.joint_torques, planar.joint_torques, rtol=1e-4,
                               atol=1e-3)
    np.testing.assert_allclose(serial.ee_position[[0, 2]], planar.ee_position, atol=1e-6)


def test_the_panda_follows_a_joint_plan_within_millimetres(panda):
    p0, r0 = panda.forward_pose(PANDA_REST)
    t = np.arange(161) / 200.0
    s = t / 0.8
    d = np.array([0.15, 0.1, 0.15])
    x = p0 + np.outer(10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5, d)
    v = np.outer((30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / 0.8, d)
    a = np.outer((60 * s - 180 * s ** 2 + 120 * s ** 3) / 0.64, d)
    plan = to_joint_trajectory(panda, t, x, v, a, PANDA_REST,
                               orientation=Orientation.held(r0, t.size))
    follower = JointTrajectoryFollower(panda.joint_names, initial_positions=PANDA_REST)
    rows = np.arange(0, t.size, 4)              # 50 Hz points, as the server sends them
    follower.set_trajectory(0.0, t[rows], plan.positions[rows], plan.velocities[rows],
                            plan.accelerations[rows], now=0.0)
    arm = SerialArm(panda, PANDA_REST)
    errors, angles = [], []
    now = 0.0
    for _ in range(250):                         # 1 s at 250 Hz
        arm.track(0.004, lambda s: follower.sample(now + s))
        now += 0.004
        position, axes = arm.ee_pose
        expected = np.array([np.interp(now, t, x[:, i]) for i in range(3)])
        errors.append(np.linalg.norm(position - expected))
        angles.append(angle_between(axes, r0))
        assert np.all(np.abs(arm.joint_velocities) <= panda.limits.velocity)
        assert np.all(np.abs(arm.joint_torques) <= panda.limits.effort + 1e-9)
    assert max(errors) < 3e-3              # a PD loop with feed-forward: millimetres
    assert max(angles) < np.radians(1.0)
    assert not arm.setpoint_clamped


def test_a_reference_beyond_the_limits_is_clamped_and_said(panda):
    arm = SerialArm(panda, PANDA_REST)
    fast = sine(PANDA_REST, np.full(7, 0.3), 3.0)          # 5.7 rad/s: beyond 2.175
    arm.track(0.02, fast)
    assert arm.setpoint_clamped
    assert np.all(np.abs(arm.joint_velocities) <= panda.limits.velocity)


def test_the_panda_follows_a_setpoint_stream_with_its_orientation(panda):
    arm = SerialArm(panda, PANDA_REST)
    p0, r0 = panda.forward_pose(PANDA_REST)
    for k in range(1, 201):
        s = min(1.0, k / 150.0)
        target = p0 + np.array([0.1, 0.0, 0.05]) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        arm.step(0.004, target, rotation=r0)
    position, axes = arm.ee_pose
    assert np.linalg.norm(position - (p0 + [0.1, 0.0, 0.05])) < 2e-3
    assert angle_between(axes, r0) < np.radians(0.5)
    arm.step(0.004, p0 + [3.0, 0.0, 0.0], rotation=r0)      # out of reach: clamped, said
    assert arm.setpoint_clamped


def test_bad_parameters_are_named(panda):
    with pytest.raises(ParameterError, match='initial_positions .* outside the joint limits'):
        SerialArm(panda, PANDA_REST + [0, 0, 0, 3.0, 0, 0, 0])
    with pytest.raises(ParameterError, match=r'SerialArmParams.kp: expected 7 gains'):
        SerialArm(panda, PANDA_REST, SerialArmParams(kp=(1.0, 2.0)))
    with pytest.raises(ParameterError, match='bandwidth_hz: expected > 0'):
        SerialArmParams(bandwidth_hz=0.0)
