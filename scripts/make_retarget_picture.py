"""Draw docs/retargeting.png: the person's juggling, and the same task retargeted onto the Panda.

    python scripts/make_retarget_picture.py [docs/retargeting.png]

Left, the task frame of the demonstrations (the tracker's world, x forward, z up): the virtual
performer's hand over three cycles and the demonstrated toss start (the retargeting's
``origin``). Right, the Panda's base frame: the same hand path mapped by
``config/robots/panda.yaml``'s retargeting (``to + scale (p - origin)``), the arm drawn at its
initial joint positions, and ``to``. Both in the x-z plane, in metres, on the same scale.
"""

from __future__ import annotations

import pathlib
import sys

from motion_model.demo.robots import load_robot
from motion_model.robot import Kinematics
from motion_model.sim.demonstrator import VirtualDemonstrator
import numpy as np


def main(argv: list[str]) -> int:
    """Write the picture; return 0."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = pathlib.Path(argv[0] if argv else 'docs/retargeting.png')
    panda = load_robot('panda')
    retarget = panda.retarget
    assert retarget is not None
    hand = VirtualDemonstrator(seed=0).juggle(3).positions
    mapped = retarget.positions(hand)
    kinematics = Kinematics.from_urdf(panda.urdf, panda.base_link, panda.tip_link)
    q = np.array(panda.node_parameters('arm_sim')['initial_joint_positions'], dtype=float)
    chain = kinematics.chain_points(q)

    figure = Figure(figsize=(10, 4.6))
    FigureCanvasAgg(figure)
    left, right = figure.subplots(1, 2, sharex=True, sharey=True)
    left.plot(hand[:, 0], hand[:, 2], color='tab:blue', lw=1.0, label="the person's hand")
    left.plot(*np.array(retarget.origin)[[0, 2]], 'o', color='tab:red', label='origin')
    left.plot(0.0, 0.0, '+', color='k', ms=12, label="the task frame's origin (shoulder)")
    left.set_title("demonstrated: the tracker's world", fontsize=10)
    right.plot(mapped[:, 0], mapped[:, 2], color='tab:blue', lw=1.0, label='the task, retargeted')
    right.plot(chain[:, 0], chain[:, 2], '-o', color='0.3', lw=3, ms=3,
               label='the Panda at its initial joints')
    right.plot(*np.array(retarget.to)[[0, 2]], 'o', color='tab:red', label='to')
    right.plot(0.0, 0.0, '^', color='k', ms=10, label='panda_link0')
    right.set_title(f'on the Panda: lengths x{retarget.scale:.3g}, durations '
                    f'x{retarget.time_scale:.3g}\n(speeds x{retarget.velocity_scale:.2g}, '
                    f'accelerations x{retarget.acceleration_scale:.2g})', fontsize=10)
    for axes in (left, right):
        axes.set_aspect('equal')
        axes.set_xlabel('x [m]')
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8, loc='lower left')
    left.set_ylabel('z [m]')
    figure.tight_layout()
    figure.savefig(str(out), dpi=100)
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
