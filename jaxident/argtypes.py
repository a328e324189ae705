"""argparse value types shared by the ``jaxident`` subcommands."""

from __future__ import annotations

import argparse


def positive_int(s: str) -> int:
    """An integer > 0, or an argparse error naming the value."""
    v = int(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {s}")
    return v


def positive_float(s: str) -> float:
    """A float > 0, or an argparse error naming the value."""
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {s}")
    return v
