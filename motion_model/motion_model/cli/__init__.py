"""The `motion-model` command line: :mod:`.commands` (the parser; fit, generate, inspect), more.

:mod:`.train` is the train subcommand, :mod:`.arguments` the argument types they share; the
demo's and the soak's subcommands live with them (:mod:`motion_model.demo.run`,
:mod:`motion_model.testing.soak.run`).
"""

from motion_model.cli.commands import main

__all__ = ['main']
