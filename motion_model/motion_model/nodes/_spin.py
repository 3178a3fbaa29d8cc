"""The main loop every node spins in: the executor, SIGINT and SIGTERM, the exit."""

from __future__ import annotations

from collections.abc import Callable
import os
import signal
import socket
import threading
import time
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

__all__ = ['default_executor', 'run_node']

# How long one spin_once may wait for work before run_node checks for shutdown [s].
_SPIN_TIMEOUT_S = 0.5


def default_executor(context: Context | None = None) -> Executor:
    """Return the executor the nodes spin on: rclpy's EventsExecutor where it exists.

    The EventsExecutor dispatches from C++ and costs about a quarter of the
    SingleThreadedExecutor per timer tick, and nothing per message beyond the callback (the
    SingleThreadedExecutor rebuilds its wait set in Python for every one).  But it resumes a
    pending coroutine (a Task that awaits something) without pause, a whole core for as long as
    it waits: a node on it keeps none pending (the trajectory_server's goals: see
    :mod:`motion_model.nodes._server_runs`).  ``MOTION_MODEL_EXECUTOR=single`` picks the
    SingleThreadedExecutor, the tested fallback, as do rclpy releases without
    ``rclpy.experimental.EventsExecutor``; ``events`` (the default) the EventsExecutor.
    """
    choice = os.environ.get('MOTION_MODEL_EXECUTOR', 'events')
    if choice not in ('events', 'single'):
        raise ValueError(f"MOTION_MODEL_EXECUTOR must be 'events' or 'single', got {choice!r}")
    if choice == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _is_shutdown_error(error: BaseException) -> bool:
    """Tell whether `error`, raised by rclpy, is the context shutting down under it."""
    if isinstance(error, (KeyboardInterrupt, ExternalShutdownException)):
        return True
    # The context can still be shut down under a callback that is publishing ("context is
    # invalid", an RCLError) or while the executor takes a message (take_message's "Unable to
    # convert call argument '0'", a RuntimeError): by another thread, or by rclpy's signal
    # handler where something installed it.  Those are the shutdown, not a failure.  The same
    # errors in a running node are real.
    return isinstance(error, (_rclpy.RCLError, RuntimeError)) and not rclpy.ok()


# How long a node's before_exit and what it waits for may take [s]: `ros2 launch` sends SIGTERM
# 5 s after SIGINT, and SIGKILL 5 s after that.
_BEFORE_EXIT_S = 2.0
# How often the wait after before_exit asks the node whether it is done [s], also when no
# callback ran meanwhile (what tells may change without one).
_BEFORE_EXIT_POLL_S = 0.01
# How long the node spins on once its before_exit is done [s]: a message published just before
# the process exits was lost when a reader had not taken it yet (Fast DDS's shared memory goes
# with the process). Measured on Jazzy beside four CPU hogs: the probe's last message lost in 12
# of 30 runs without this, none of 30 with 0.2 s. Waiting for the acknowledgements instead
# takes Fast DDS's heartbeat, 2-3 s across processes: more than the whole budget.
_LINGER_S = 0.2


def _nothing() -> None:
    """Do nothing: a task that makes spin_once return."""


class _StopSignals:
    """SIGINT and SIGTERM as a flag the main loop reads, the ROS context left valid.

    In place of rclpy's signal handler, which shuts the context down at once: after it nothing
    can be published, so a node could not tell an arm to stop.  CPython runs a Python signal
    handler in the main thread only, once it is back in Python, and spin_once may wait in C for
    its whole timeout; so CPython's C handler also writes the signal to a socket (the wakeup
    fd), and a thread reading it hands the executor an empty task: spin_once returns at once,
    also on an idle node, with either executor (the EventsExecutor has no guard conditions,
    and the SingleThreadedExecutor's own wake() only makes it wait again).
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._reader, self._writer = socket.socketpair()
        self._writer.setblocking(False)
        self._thread: threading.Thread | None = None
        signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: Any) -> None:
        # A second one (a terminal's Ctrl-C and `ros2 launch` each send SIGINT) changes nothing.
        if self.received is None:
            self.received = signum

    def wake(self, spinner: Executor) -> None:
        """Make every signal from now on (and one already received) wake `spinner`."""
        self._thread = threading.Thread(target=self._wake, args=(spinner,), daemon=True,
                                        name='run_node signals')
        self._thread.start()

    def _wake(self, spinner: Executor) -> None:
        while self._reader.recv(1):
            spinner.create_task(_nothing)

    def close(self) -> None:
        """Ignore SIGINT and SIGTERM from now on; end the thread."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        signal.set_wakeup_fd(-1)
        self._writer.close()        # the thread reads the end of the stream and returns
        if self._thread is not None:
            self._thread.join()
        self._reader.close()


def _before_exit(node: Node, spinner: Executor, signum: int) -> None:
    """Call the node's ``before_exit()``, then spin until what it returns tells it is done.

    And until what the node's callbacks queued meanwhile has run (an action server's result
    response), then _LINGER_S more, for the readers to take what was published last.  At most
    _BEFORE_EXIT_S in all; a warning says when that was not enough.
    """
    hook = getattr(node, 'before_exit', None)
    if hook is None:
        return
    name = signal.Signals(signum).name
    deadline = time.monotonic() + _BEFORE_EXIT_S
    node.get_logger().info(f'{name}: stopping')
    done = hook()
    # Two empty tasks, the second made once the first has run: every task made before the first
    # has run by then.  rclpy runs tasks in the order they were made (Kilted) or, in Humble and
    # Jazzy, the newest first but a round's tasks before those of the next round.
    markers: list[Future] = []
    while len(markers) < 2 or not markers[-1].done():
        if markers[-1].done() if markers else done():
            markers.append(spinner.create_task(_nothing))
            continue
        left = deadline - time.monotonic()
        if left <= 0.0 or not rclpy.ok():
            node.get_logger().warning(f'{name}: exiting before what was sent was handled '
                                      f'(waited {_BEFORE_EXIT_S:g} s)')
            return
        spinner.spin_once(timeout_sec=min(left, _BEFORE_EXIT_POLL_S))
    linger = min(deadline, time.monotonic() + _LINGER_S)
    while (left := linger - time.monotonic()) > 0.0 and rclpy.ok():
        spinner.spin_once(timeout_sec=min(left, _BEFORE_EXIT_POLL_S))


def run_node(factory: Callable[[], Node], args: list[str] | None = None,
             executor: Callable[[], Executor] = default_executor) -> None:
    """Init rclpy, spin the node `factory()` builds until SIGINT, SIGTERM or shutdown, clean up.

    `executor` builds the executor after ``rclpy.init`` (a MultiThreadedExecutor cannot be
    built before).  SIGINT and SIGTERM end the spinning within a tick, also while the node is
    idle, with the context still valid (not rclpy's signal handler, which shuts it down at
    once): a node with a ``before_exit()`` method gets it called then.  It does what must
    happen before the process exits (the trajectory_server holds the arm) and returns a
    callable that tells when that is done; run_node spins the node until it says so and what
    its callbacks queued meanwhile has run, for at most 2 s, so that the node hears the
    answers to what it sent and its action server's results go out.  A KeyboardInterrupt or
    an ExternalShutdownException ends the node too, as in ros2/demos, and so does an rclpy
    error raised because the context was shut down meanwhile.  A further signal changes
    nothing during ``before_exit``, and SIGINT and SIGTERM are ignored during the clean-up:
    Ctrl-C in a terminal signals the whole process group and ``ros2 launch`` forwards it
    again, so a node gets SIGINT twice, and the second must not interrupt
    ``destroy_node()``.  The process is ending then; run_node leaves them ignored.  Works the
    same on Humble, Jazzy and Kilted.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = _StopSignals()
    node = None
    try:
        node = factory()
        spinner = executor()
        spinner.add_node(node)
        node.get_logger().info(f'spinning on the {type(spinner).__name__}')
        signals.wake(spinner)
        # Not spinner.spin(): rclpy's EventsExecutor.spin() (Kilted 10.0) never fires a timer;
        # its spin_once() does.
        while rclpy.ok() and signals.received is None:
            spinner.spin_once(timeout_sec=_SPIN_TIMEOUT_S)
        if signals.received is not None and rclpy.ok():
            _before_exit(node, spinner, signals.received)
    except BaseException as error:
        if not _is_shutdown_error(error):
            raise
    finally:
        signals.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
