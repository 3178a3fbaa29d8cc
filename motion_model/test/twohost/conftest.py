"""Fixtures of the two-host tests: the node tests' model (the same loop, on two hosts)."""

from nodes.conftest import model_file  # noqa: F401  (fixture)
