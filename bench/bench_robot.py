"""The robot side: a phase's joint plan from its Cartesian plan, and the follower's sampling.

Real arms: the trajectory server's whole check of a 0.5 s phase at 200 Hz (101 rows) on the
Franka Panda and the UR5 from their URDFs, the hand's orientation held: the second-order
differential inverse kinematics at the 50 Hz points, the joint limits (position, velocity,
effort) at every row of the controller's spline through them and on that spline at 1 kHz, the
hand on it half way between the points, and the re-timing's verdict (``JointSpace.check``);
and as a ratio to it, the same check solving the joints at every row, as the server did
before. Beside it, call for call, pink's differential IK (a QP per sample with
the daqp solver, the same frame and posture tasks; velocity-level only: no accelerations for
the controller's quintics, and its frame task tracks with a gain instead of exactly), when
pin-pink is installed (``make bench`` installs it).

Joint plan: a minimum-jerk line of the hand over 0.4 s at 200 Hz (81 samples, the trajectory
server's grid) through the planar arm's URDF: inverse kinematics warm-started sample by sample,
``J^+ v`` and ``J^+ (a - Jdot qd)``, then the limit check. Follower: ``set_trajectory`` of the
resulting quintic trajectory, and one ``sample`` per call (what a 1 kHz controller does each
tick). The machine may be shared, so each timing is also given as a ratio to a reference timed
alternately with it, call for call: the analytic two-link IK of the same points
(``motion_model.sim.arm.inverse_kinematics``) for the plan, PlanarArm's forward kinematics of
one joint vector for the sample. The ratio is of thread CPU times: a call of several
milliseconds is preempted more often than a short reference on a loaded machine, so a ratio of
wall times would grow with the load.
"""

from typing import Callable

from benchlib import paired, Row
from motion_model.core.execution_types import PlanView
from motion_model.robot import (check_limits, JointTrajectoryFollower, Kinematics,
                                planar_arm_urdf, to_joint_trajectory)
from motion_model.robot.descriptions import example_robot_data
from motion_model.robot.joint_space import JointSpace, JointSpaceSettings
from motion_model.sim.arm import forward_kinematics, inverse_kinematics
import numpy as np

#: name: (URDF under example-robot-data, base link, tip link, start posture [rad])
REAL_ARMS = {
    'Panda': ('panda_description/urdf/panda.urdf', 'panda_link0', 'panda_hand_tcp',
              [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
    'UR5': ('ur_description/urdf/ur5_robot.urdf', 'base_link', 'tool0',
            [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]),
}
PHASE_S = 0.5

DURATION_S = 0.4
RATE_HZ = 200.0
LENGTHS = (0.50, 0.45)


def line(duration: float, rate_hz: float) -> tuple[np.ndarray, ...]:
    """Return times, positions, velocities, accelerations (k, 3) of a minimum-jerk line."""
    t = np.arange(round(duration * rate_hz) + 1) / rate_hz
    s = t / duration
    p0, p1 = np.array([0.30, 0.0, -0.20]), np.array([0.65, 0.0, 0.25])
    d = p1 - p0
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    rate = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
    curve = (60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2
    return t, p0 + np.outer(shape, d), np.outer(rate, d), np.outer(curve, d)


def real_arm_rows() -> list[Row]:
    """Return the rows of the server's check of a phase on the Panda and the UR5."""
    rows = []
    for name, (path, base, tip, posture) in REAL_ARMS.items():
        kinematics = Kinematics.from_urdf(example_robot_data(path), base, tip)
        start = np.array(posture)
        p0 = kinematics.forward(start)
        t, x, v, a = line(PHASE_S, RATE_HZ)
        x = p0 + (x - x[0]) * 0.25      # 14 cm: within both arms' limits, orientation held
        v, a = 0.25 * v, 0.25 * a
        plan = PlanView('reach', t, x, v, t / PHASE_S, 0, PHASE_S, np.zeros((8, 3)),
                        np.zeros(4), a, 0, False)
        # The server's (joints solved at the 50 Hz points) and one solving every 200 Hz row.
        check, every_row = (_checker(name, kinematics, start, plan, rate)
                            for rate in (JointSpaceSettings().rate_hz, RATE_HZ))
        reference = _pink_reference(path, base, tip, start, x)
        timing = paired(check, reference or (lambda: None), repeat=21, warmup=2)
        note = (timing.cpu_note('pink, a QP per sample') if reference is not None
                else f'CPU time {timing.cpu * 1e-6:.3g} ms (pink not installed)')
        rows.append(Row('robot', f"{name}: the server's check of a {PHASE_S:g} s phase at "
                        f'{RATE_HZ:g} Hz, orientation held (IK, limits, spline, re-timing)',
                        timing.wall * 1e-6, 'ms', '<= 20', note))
        both = paired(every_row, check, repeat=21, warmup=2)
        rows.append(Row('robot', f'{name}: the same check solving the joints at every '
                        f'{RATE_HZ:g} Hz row, not at the points', both.cpu / both.reference_cpu,
                        'x', None, f"CPU time {both.cpu * 1e-6:.3g} ms against the server's "
                        f'{both.reference_cpu * 1e-6:.3g} ms, alternately (same run)'))
    return rows


def _checker(name: str, kinematics: Kinematics, start: np.ndarray, plan: PlanView,
             rate_hz: float) -> Callable[[], None]:
    """Return a call of JointSpace.check on `plan`, its trajectory points at `rate_hz`."""
    joints = JointSpace(kinematics, JointSpaceSettings(rate_hz=rate_hz))
    joints.set_seed(list(joints.joint_names), start)

    def check() -> None:
        joints.start_run()
        verdict = joints.check(plan)
        if not verdict.ok:
            raise RuntimeError(f'{name}: the benchmark plan was refused: {verdict.reason}')
    return check


def _pink_reference(path: str, base: str, tip: str, start: np.ndarray, x: np.ndarray):
    """Return pink's differential IK along the same points, or None without pin-pink."""
    try:
        import pink
        import pinocchio
    except ImportError:
        return None
    full = pinocchio.buildModelFromUrdf(str(example_robot_data(path)))
    chain = Kinematics.from_urdf(example_robot_data(path), base, tip).joint_names
    locked = [full.getJointId(n) for n in list(full.names)[1:] if n not in chain]
    model = pinocchio.buildReducedModel(full, locked, pinocchio.neutral(full))
    data = model.createData()
    dt = 1.0 / RATE_HZ
    frame = pink.tasks.FrameTask(tip, position_cost=1.0, orientation_cost=1.0)
    posture = pink.tasks.PostureTask(cost=1e-3)
    posture.set_target(start)

    def run_pink() -> None:
        configuration = pink.Configuration(model, data, start)
        frame.set_target_from_configuration(configuration)
        first = configuration.get_transform_frame_to_world(tip)
        for point in x:
            target = first.copy()
            target.translation = point
            frame.set_target(target)
            velocity = pink.solve_ik(configuration, [frame, posture], dt, solver='daqp')
            configuration = pink.Configuration(model, data,
                                               configuration.integrate(velocity, dt))
    return run_pink


def run() -> list[Row]:
    """Return the robot rows of the benchmark table."""
    arm = Kinematics.from_urdf(planar_arm_urdf(), 'base_link', 'hand')
    t, x, v, a = line(DURATION_S, RATE_HZ)
    seed = inverse_kinematics(x[0, [0, 2]], LENGTHS, 'up')
    xz = np.ascontiguousarray(x[:, [0, 2]])

    def plan() -> object:
        joint = to_joint_trajectory(arm, t, x, v, a, seed)
        return check_limits(joint, arm.limits)

    def analytic() -> None:
        for point in xz:
            inverse_kinematics(point, LENGTHS, 'up')

    joint = to_joint_trajectory(arm, t, x, v, a, seed)
    timing = paired(plan, analytic, repeat=40, warmup=3)
    k = t.shape[0]

    follower = JointTrajectoryFollower(arm.joint_names, initial_positions=seed)

    def load() -> None:
        follower.set_trajectory(0.0, t, joint.positions, joint.velocities,
                                joint.accelerations, now=10.0)

    load()
    instants = iter(np.tile(10.0 + np.linspace(0.0, DURATION_S, 1001), 200))

    def sample() -> None:
        follower.sample(next(instants))

    q = joint.positions[40]

    def fk() -> None:
        forward_kinematics(q, LENGTHS)

    load_timing = paired(load, analytic, repeat=200, warmup=10)
    sample_timing = paired(sample, fk, repeat=20000, warmup=200)
    us, ms = 1e-3, 1e-6
    return [
        Row('robot', f'joint plan + limit check, {DURATION_S:g} s phase at {RATE_HZ:g} Hz '
            f'({k} samples)', timing.wall * ms, 'ms', None,
            timing.cpu_note(f'analytic IK of the {k} points') + f'; CPU '
            f'{100.0 * timing.cpu * 1e-9 / DURATION_S:.2g} % of the phase'),
        Row('robot', 'joint plan, CPU time per sample', timing.cpu * us / k, 'us'),
        Row('robot', f'follower.set_trajectory, {k} quintic points', load_timing.wall * us,
            'us', None, load_timing.cpu_note(f'analytic IK of {k} points')),
        Row('robot', 'follower.sample, one call', sample_timing.wall * us, 'us', None,
            sample_timing.cpu_note('PlanarArm forward kinematics') + f'; CPU '
            f'{100.0 * sample_timing.cpu * 1e-9 * 1000.0:.2g} % of a 1 kHz tick'),
    ] + real_arm_rows()
