"""The soak's faults, injected: one method per kind of :data:`~.schedule.FAULT_KINDS`.

``target_within_reach`` / ``target_beyond_reach``
    a point published on ``target`` near the juggling workspace, or beyond the arm's reach.
``tracking_error_burst``
    0.1-0.5 s of ``tracking_error`` messages above the server's replanning threshold.
``ee_pose_silence``
    arm_sim stopped (SIGSTOP) for 0.05-2 s, then continued: ``ee_pose`` and ``joint_states``
    go silent and the arm's simulation falls behind, as a stalled controller does.
``model_reload_good`` / ``model_reload_corrupt``
    ``~/load_model`` in the middle of a phase, with the model file, or with a truncated, a
    garbage or a phase-less copy of it, which must be refused while the run goes on.
``arm_restart``
    arm_sim killed (SIGKILL) and started again.
``tracker_replug``
    the simulated tracker unplugged for 0.2-2 s (its control socket's ``hangup``) while the
    driver streams and the segmenter watches.
``goal_cancel`` / ``goal_preempt``
    the running goal cancelled, or a second goal sent while it runs.

:class:`FaultInjector` injects them through the run (:class:`Loop`, what
:class:`motion_model.testing.soak.run.Soak` is) and fills in what happened.
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from typing import Callable, List, Protocol, Tuple, TYPE_CHECKING

from motion_model.testing.soak.processes import SoakNodes
from motion_model.testing.soak.schedule import Fault
from motion_model.tracker import send_control
from motion_model.tracker.errors import TrackerError
import numpy as np

if TYPE_CHECKING:
    from motion_model.testing.soak.goals import Goals
    from motion_model.testing.soak.watcher import Watcher
    from rclpy.action.client import ClientGoalHandle

__all__ = ['Loop', 'FaultInjector', 'corrupt_copies']


class Loop(Protocol):
    """What faults are injected through: the run's nodes, its watcher and goals, its clock."""

    nodes: SoakNodes

    @property
    def watcher(self) -> Watcher:
        """Return the soak's node."""

    @property
    def goals(self) -> Goals:
        """Return the goals kept running."""

    def clock(self) -> float:
        """Return the seconds since the run started."""

    def spin_for(self, seconds: float) -> None:
        """Spin the watcher for `seconds`, maintaining the run."""

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until `predicate()` or `timeout` seconds passed; return whether it held."""


def corrupt_copies(model_path: pathlib.Path, out: pathlib.Path, seed: int
                   ) -> List[pathlib.Path]:
    """Write three broken copies of a model file into `out`: truncated, garbage, a phase less."""
    text = model_path.read_text()
    truncated = out / 'corrupt_truncated.json'
    truncated.write_text(text[:len(text) // 2])
    garbage = out / 'corrupt_garbage.json'
    garbage.write_bytes(np.random.default_rng(seed).bytes(4096))
    data = json.loads(text)
    data['phases'] = data['phases'][:-1]
    phaseless = out / 'corrupt_phase_missing.json'
    phaseless.write_text(json.dumps(data))
    return [truncated, garbage, phaseless]


class FaultInjector:
    """Inject faults into a soak's run.

    Parameters
    ----------
    loop : Loop
        The run.
    rng : numpy.random.Generator
        Draws each fault's size and length.
    model_path : pathlib.Path
        The model the server runs (reloaded as the good model).
    corrupt : list of pathlib.Path
        Broken model files (:func:`corrupt_copies`), one drawn per corrupt reload.
    home : ndarray, shape (2,)
        Where the arm's hand starts ``[x, z]`` [m]: targets within reach are drawn near it.
    reach : tuple of float
        The arm's smallest and largest reach from the shoulder [m].
    """

    def __init__(self, loop: Loop, rng: np.random.Generator, model_path: pathlib.Path,
                 corrupt: List[pathlib.Path], home: np.ndarray,
                 reach: Tuple[float, float]) -> None:
        self.loop = loop
        self.rng = rng
        self.model_path = model_path
        self.corrupt = corrupt
        self.home = home
        self.reach = reach

    def inject(self, fault: Fault) -> None:
        """Inject `fault` (blocking while it lasts); fill in what happened."""
        fault.started_s = self.loop.clock()
        getattr(self, f'_fault_{fault.kind}')(fault)
        if math.isnan(fault.ended_s):
            fault.ended_s = self.loop.clock()
        print(f'soak: {fault.started_s:7.1f} s {fault.kind}: {fault.detail}'
              + ('' if fault.expected else ' (NOT as expected)')
              + ('' if fault.injected else ' (not injected)'), flush=True)

    # -- the loop's inputs -------------------------------------------------------------------
    def _publish_target(self, fault: Fault, point: np.ndarray) -> None:
        self.loop.watcher.publish_target(float(point[0]), float(point[1]))
        fault.injected = True
        fault.detail = (f'target ({point[0]:.3f}, {point[1]:.3f}) m, '
                        f'{np.linalg.norm(point):.3f} m from the shoulder (reach '
                        f'{self.reach[0]:.3f}..{self.reach[1]:.3f} m)')

    def _fault_target_within_reach(self, fault: Fault) -> None:
        while True:
            point = self.home + self.rng.uniform([-0.15, -0.25], [0.1, 0.1])
            if self.reach[0] + 0.02 < np.linalg.norm(point) < self.reach[1] - 0.02:
                break
        self._publish_target(fault, point)

    def _fault_target_beyond_reach(self, fault: Fault) -> None:
        angle = self.rng.uniform(-math.pi, math.pi)
        radius = self.reach[1] * self.rng.uniform(1.1, 2.0)
        self._publish_target(fault, radius * np.array([math.cos(angle), math.sin(angle)]))

    def _fault_tracking_error_burst(self, fault: Fault) -> None:
        duration = float(self.rng.uniform(0.1, 0.5))
        size = float(self.rng.uniform(0.15, 0.5))
        angle = self.rng.uniform(-math.pi, math.pi)
        end = time.monotonic() + duration
        sent = 0
        while time.monotonic() < end:
            self.loop.watcher.publish_tracking_error(size * math.cos(angle),
                                                     size * math.sin(angle))
            sent += 1
            self.loop.spin_for(0.01)
        fault.injected = True
        fault.detail = f'{sent} tracking errors of {size:.3f} m over {duration:.2f} s'

    # -- the arm -----------------------------------------------------------------------------
    def _fault_ee_pose_silence(self, fault: Fault) -> None:
        seconds = float(self.rng.uniform(0.05, 2.0))
        if not self.loop.nodes.pause('arm_sim'):
            fault.detail = 'arm_sim not running'
            return
        try:
            self.loop.spin_for(seconds)      # also takes what the arm sent before it stopped
            before = self.loop.watcher.ee_poses
        finally:
            self.loop.nodes.resume()
        fault.injected = True
        fault.detail = f'arm_sim stopped for {seconds:.2f} s'
        self._arm_reports(fault, before)

    def _fault_arm_restart(self, fault: Fault) -> None:
        self.loop.nodes.kill('arm_sim')
        # Takes what the arm sent before it died: the next ee_pose is the new arm's.
        self.loop.spin_for(0.2)
        before = self.loop.watcher.ee_poses
        self.loop.nodes.start('arm_sim')
        fault.injected = True
        fault.detail = 'arm_sim killed (SIGKILL) and started again'
        self._arm_reports(fault, before)

    def _arm_reports(self, fault: Fault, before: int) -> None:
        """End `fault` at the arm's next ee_pose after `before` of them (or fail after 30 s)."""
        watcher = self.loop.watcher
        if self.loop.wait(lambda: watcher.ee_poses > before, 30.0):
            fault.ended_s = self.loop.clock()
            fault.detail += f'; ee_pose again {fault.ended_s - fault.started_s:.2f} s after'
        else:
            fault.expected = False
            fault.detail += '; no ee_pose within 30 s after'

    # -- the server's model ------------------------------------------------------------------
    def _reload(self, fault: Fault, path: pathlib.Path, good: bool) -> None:
        watcher = self.loop.watcher
        mid_phase = self.loop.wait(lambda: watcher.phase_running, 5.0)
        future = watcher.load_model(path)
        if not self.loop.wait(future.done, 15.0):
            fault.expected = False
            fault.injected = True
            fault.detail = f'{path.name}: no answer from ~/load_model within 15 s'
            return
        response = future.result()
        fault.injected = True
        fault.expected = bool(response.success) == good
        fault.detail = (f"{path.name}{' mid-phase' if mid_phase else ''}: "
                        f"{'loaded' if response.success else 'refused'}: {response.message}")

    def _fault_model_reload_good(self, fault: Fault) -> None:
        self._reload(fault, self.model_path, True)

    def _fault_model_reload_corrupt(self, fault: Fault) -> None:
        self._reload(fault, self.corrupt[int(self.rng.integers(len(self.corrupt)))], False)

    # -- the recording set-up ----------------------------------------------------------------
    def _fault_tracker_replug(self, fault: Fault) -> None:
        seconds = float(self.rng.uniform(0.2, 2.0))
        try:
            reply = send_control(self.loop.nodes.control, f'hangup {seconds:.2f} same')
        except TrackerError as error:
            fault.detail = f'control socket: {error}'
            return
        fault.injected = reply.startswith('ok')
        fault.expected = fault.injected
        fault.detail = f'unplugged for {seconds:.2f} s ({reply})'
        fault.ended_s = self.loop.clock() + seconds
        self.loop.watcher.tracker_waiting.append(fault)

    # -- the goals ---------------------------------------------------------------------------
    def _goal_running(self, fault: Fault) -> ClientGoalHandle | None:
        """Return the running goal, waiting up to 10 s for one (None: none, said in `fault`)."""
        goals = self.loop.goals
        if not self.loop.wait(lambda: goals.active is not None, 10.0):
            fault.detail = 'no goal running within 10 s'
            return None
        return goals.active

    def _fault_goal_cancel(self, fault: Fault) -> None:
        running = self._goal_running(fault)
        if running is None:
            return
        future = running.cancel_goal_async()
        answered = self.loop.wait(future.done, 10.0)
        fault.injected = True
        response = future.result() if answered else None
        fault.expected = response is not None and len(response.goals_canceling) == 1
        fault.detail = 'cancel ' + ('accepted' if fault.expected else 'not accepted')

    def _fault_goal_preempt(self, fault: Fault) -> None:
        goals = self.loop.goals
        before = self._goal_running(fault)
        if before is None:
            return
        answers: List[bool] = []
        goals.send(answers.append)
        fault.injected = True
        if not self.loop.wait(lambda: bool(answers), 10.0):
            fault.expected = False
            fault.detail = 'no answer to the second goal within 10 s'
            return
        if answers[0]:
            # A server that pre-empts: the first goal must end (aborted or canceled).
            fault.expected = self.loop.wait(lambda: goals.ended(before), 10.0)
            fault.detail = 'second goal accepted; the first ' + (
                'ended' if fault.expected else 'did not end within 10 s')
        else:
            # One goal at a time (the server's contract): the first goes on, unless its
            # cycles happen to be done meanwhile.
            self.loop.spin_for(0.5)
            done = goals.succeeded(before)
            fault.expected = goals.active is before or done
            fault.detail = 'second goal rejected while the first runs; the first ' + (
                'goes on' if goals.active is before else
                'succeeded meanwhile' if done else f'ended (status {before.status})')
