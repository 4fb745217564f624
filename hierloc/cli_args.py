"""Converters of command-line option values for argparse, shared by every ``hierloc`` command.

Not a method of the papers: the input-checking convention of DESIGN.md (a bad option is one
clear message naming it, exit status 2).
"""

from __future__ import annotations

import argparse

__all__ = ["int_at_least", "float_above"]


def int_at_least(name: str, lo: int):
    """An argparse ``type`` for an integer option ``name`` that must be ``>= lo``."""
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{name} must be >= {lo}, got {v}")
        return v

    return conv


def float_above(name: str, lo: float):
    """An argparse ``type`` for a number option ``name`` that must be ``> lo``."""
    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not v > lo:
            raise argparse.ArgumentTypeError(f"{name} must be > {lo:g}, got {v:g}")
        return v

    return conv
