"""Quality harnesses that run the package's executables for a long while: not runtime code.

:mod:`~motion_model.testing.soak`: ``motion-model soak`` (``make soak``), the simulated loop
with faults injected. :mod:`~motion_model.testing.records`: the results files the README and
docs/ quote their figures from, and :mod:`~motion_model.testing.record_runs`
(``motion-model record``), which writes them from demo runs. Nothing in the runtime packages
(core, tracker, sim, robot, training, nodes, demo) imports this package.
"""

__all__ = ['record_runs', 'records', 'soak']
