"""Argument types that several ``motion-model`` subcommands share (argparse ``type=``)."""

import argparse
from typing import Any

from motion_model.core.regression import RIDGE_METHODS

__all__ = ['ridge_argument']


def ridge_argument(text: str) -> Any:
    """Parse a ridge option: 'auto', a method name or a number (``fit`` and ``train``)."""
    if text == 'auto' or text in RIDGE_METHODS:
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number, 'auto' or one of {', '.join(RIDGE_METHODS)}; got {text!r}"
        ) from None
