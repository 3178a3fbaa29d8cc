"""The pictures of a juggling run: its paths over the demonstrations (Fig. 3) and a GIF.

:func:`plot_trajectories` draws the robot's trajectories over the demonstrations, like Fig. 3
of the paper; :func:`animate_run` an animated GIF of the arm juggling, seen from the side (any
arm: its joints as the arm reported them, through its URDF's forward kinematics). Both read a
:class:`motion_model.demo.run_log.RunLog`. matplotlib is imported only when a picture is drawn:
importing it takes 0.8 s (on a busy 2-core EPYC, where all of `motion-model --help` takes 3 s),
which `motion-model --help` (it imports the demo) and a `--no-pictures` run would pay for
nothing.
"""

from __future__ import annotations

from collections.abc import Callable
import math
import pathlib
from typing import Dict, List, Mapping, Sequence

from motion_model.demo.metrics import phase_intervals
from motion_model.demo.run_log import AnalysisError, RunLog
from motion_model.demo.shape import Demonstration
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['plot_trajectories', 'animate_run', 'arm_points']

FloatArray = NDArray[np.float64]
PathLike = str | pathlib.Path
# One colour per phase, in task order (matplotlib's tab10: readable on white and in a GIF).
_PHASE_COLOURS = ('#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b')


# -- pictures ----------------------------------------------------------------------------------
def _colours(phase_order: Sequence[str]) -> Dict[str, str]:
    return {p: _PHASE_COLOURS[i % len(_PHASE_COLOURS)] for i, p in enumerate(phase_order)}


def plot_trajectories(path: PathLike, demonstrations: Mapping[str, Sequence[Demonstration]],
                      log: RunLog, phase_order: Sequence[str],
                      title: str | None = None) -> None:
    """
    Draw the robot's trajectories over the demonstrations, like Fig. 3 of the paper (PNG).

    Left: the demonstrations of every phase (the performer). Right: the same in grey with the
    hand paths the robot executed, phase by phase, the releases (toss events, triangles) and
    the catches (circles).

    Parameters
    ----------
    path : str or path-like
        The PNG to write.
    demonstrations : mapping of str to sequence of (times (m,), positions (m, 2))
        Per phase, its demonstrations as ``[x, z]`` paths [m].
    log : RunLog
        The run.
    phase_order : sequence of str
        Phase names in task order (the first one starts a cycle); sets the colours.
    title : str, optional
        Figure title.

    """
    # Imported here: see the module docstring.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    colours = _colours(phase_order)
    fig = Figure(figsize=(10.0, 5.5), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    n_demos = 0
    for phase in phase_order:
        for _, y in demonstrations.get(phase, ()):
            arr = np.asarray(y, dtype=float)
            n_demos += 1
            axes[0].plot(arr[:, 0], arr[:, 1], color=colours[phase], lw=0.7, alpha=0.6)
            axes[1].plot(arr[:, 0], arr[:, 1], color='0.8', lw=0.7)
    intervals = phase_intervals(log, phase_order[0]) if phase_order else []
    for interval in intervals:
        hand = log.ee.between(interval.start, interval.end)
        if hand.times.size:
            axes[1].plot(hand.values[:, 0], hand.values[:, 1],
                         color=colours.get(interval.phase, 'k'), lw=1.0, alpha=0.85)
    for event in log.events:
        if event.name == 'toss':
            axes[1].plot(*event.position, marker='^', ms=5, color='k', ls='none')
        elif event.name == 'catch':
            axes[1].plot(*event.position, marker='o', ms=5, mfc='none', color='k', ls='none')
        elif event.name == 'drop':
            axes[1].plot(*event.position, marker='x', ms=7, color='r', ls='none')
    # Frame the demonstrations and the hand; a ball dropped far away may fall outside.
    drawn = [np.asarray(y, dtype=float) for phase in phase_order
             for _, y in demonstrations.get(phase, ())]
    drawn += [log.ee.between(i.start, i.end).values for i in intervals]
    drawn = [d for d in drawn if d.size]
    if drawn:
        extent = np.concatenate(drawn)
        low, high = extent.min(axis=0) - 0.03, extent.max(axis=0) + 0.03
        axes[0].set_xlim(low[0], high[0])
        axes[0].set_ylim(low[1], high[1])
    n_cycles = max((i.cycle for i in intervals), default=0)
    axes[0].set_title(f'demonstrations ({n_demos} segments)')
    axes[1].set_title(f'robot: {n_cycles} cycles over the demonstrations')
    handles = [Line2D([], [], color=colours[p], lw=2, label=p) for p in phase_order]
    handles += [Line2D([], [], marker='^', color='k', ls='none', label='release'),
                Line2D([], [], marker='o', mfc='none', color='k', ls='none', label='catch')]
    axes[1].legend(handles=handles, loc='best', fontsize=8, framealpha=0.8)
    for ax in axes:
        ax.set_xlabel('x [m]')
        ax.set_aspect('equal', adjustable='box')
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0].set_ylabel('z [m]')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)


def arm_points(joint_positions: ArrayLike, chain: Callable[[FloatArray], FloatArray]
               ) -> FloatArray:
    """
    Return the arm's joints in the x-z plane of the task frame, to draw it from the side.

    Parameters
    ----------
    joint_positions : array_like, shape (n,) or (k, n)
        Joint positions [rad].
    chain : callable
        ``chain(q)`` returns the base, each joint and the hand, shape (m, 3) [m] in the task
        frame (e.g. a :meth:`motion_model.robot.Kinematics.chain_points` moved by the base's
        pose).

    Returns
    -------
    ndarray, shape (m, 2) or (k, m, 2)
        ``[x, z]`` from the base to the hand [m].

    """
    q = np.asarray(joint_positions, dtype=float)
    single = q.ndim == 1
    points = np.array([chain(row)[:, [0, 2]] for row in np.atleast_2d(q)])
    return points[0] if single else points


def _phase_at(log: RunLog, t: float) -> str:
    """Return the phase running at ``t`` ('' before the first start or after an end)."""
    current = ''
    for mark in log.phases:
        if mark.time > t:
            break
        current = mark.phase if mark.kind == 'start' else ''
    return current


def animate_run(path: PathLike, log: RunLog, chain: Callable[[FloatArray], FloatArray],
                start: float, end: float, fps: int = 12, trail_s: float = 0.6,
                size_px: int = 300, phase_order: Sequence[str] = ()) -> int:
    """
    Write an animated GIF of the arm juggling between ``start`` and ``end``.

    The arm is drawn from the joint states, the ball from its topic, the setpoint as a cross,
    the hand's recent path as a trail coloured by the running phase.

    Parameters
    ----------
    path : str or path-like
        The GIF to write.
    log : RunLog
        The run; needs joint states.
    chain : callable
        The arm's points from its joints (see :func:`arm_points`).
    start, end : float
        Time span to show [s] (on the log's clock).
    fps : int
        Frames per second of the GIF (and of simulated time: it plays in real time).
    trail_s : float
        Length of the hand's trail [s].
    size_px : int
        Width and height of the picture [px].
    phase_order : sequence of str
        Phase names in task order, for the trail's colours.

    Returns
    -------
    int
        Number of frames written.

    """
    # Imported here: see the module docstring.
    from matplotlib.animation import PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if log.joints.times.size == 0:
        raise AnalysisError('animate_run: the log has no joint states to draw the arm from')
    if not (math.isfinite(start) and math.isfinite(end) and end > start):
        raise AnalysisError(f'animate_run: expected start < end, got {start} and {end}')
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= 50:
        raise AnalysisError(f'animate_run: fps must be an integer in 1 .. 50, got {fps!r}')
    colours = _colours(phase_order)
    dpi = 100
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    frames = np.arange(start, end, 1.0 / fps)
    # Frame everything that moves in the shown span (arm, ball), on a square canvas.
    arms = arm_points(log.joints.at(frames), chain)
    drawn = [arms.reshape(-1, 2)]
    if log.ball.times.size:
        drawn.append(log.ball.at(frames))
    extent = np.concatenate(drawn)
    # A ball thrown far out would shrink the arm to nothing: stay near what the arm spans.
    base = arms[0, 0]
    reach = float(np.max(np.linalg.norm(arms - base, axis=2))) + 0.1
    low = np.maximum(extent.min(axis=0) - 0.06, base - reach)
    high = np.minimum(extent.max(axis=0) + 0.06, base + reach)
    half = 0.5 * float(np.max(high - low))
    centre = 0.5 * (low + high)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect('equal')
    ax.set_axis_off()
    ax.plot([base[0]], [base[1]], marker='^', ms=10, color='0.5', zorder=1)
    arm_line, = ax.plot([], [], color='0.3', lw=4, solid_capstyle='round', marker='o', ms=4,
                        mfc='0.1')
    trail = [ax.plot([], [], color=colours.get(p, 'k'), lw=1.2)[0] for p in phase_order]
    ball_dot, = ax.plot([], [], 'o', color='#d62728', ms=7)
    setpoint_mark, = ax.plot([], [], '+', color='#1f77b4', ms=8, mew=1.5)
    label = ax.text(0.03, 0.96, '', transform=ax.transAxes, va='top', fontsize=9)
    intervals = phase_intervals(log, phase_order[0]) if phase_order else []
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for t in frames:
            points = arm_points(log.joints.at(t), chain)
            arm_line.set_data(points[:, 0], points[:, 1])
            for line, phase in zip(trail, phase_order):
                xs: List[float] = []
                zs: List[float] = []
                for interval in intervals:
                    if interval.phase != phase or interval.end < t - trail_s or \
                            interval.start > t:
                        continue
                    seg = log.ee.between(max(interval.start, t - trail_s), min(interval.end, t))
                    xs += list(seg.values[:, 0]) + [math.nan]
                    zs += list(seg.values[:, 1]) + [math.nan]
                line.set_data(xs, zs)
            if log.ball.times.size:
                ball = log.ball.at(t)
                ball_dot.set_data([ball[0]], [ball[1]])
            if log.setpoint.times.size:
                sp = log.setpoint.at(t)
                setpoint_mark.set_data([sp[0]], [sp[1]])
            label.set_text(f't = {t - start:4.1f} s  {_phase_at(log, t)}')
            writer.grab_frame()
    return int(frames.size)
