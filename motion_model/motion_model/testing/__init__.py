"""Quality harnesses that run the package's executables for a long while: not runtime code.

:mod:`~motion_model.testing.soak`: ``motion-model soak`` (``make soak``), the simulated loop
with faults injected. Nothing in the runtime packages (core, tracker, sim, robot, training,
nodes, demo) imports this package.
"""

__all__ = ['soak']
