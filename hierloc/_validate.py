"""Validation of parameter values, shared by every parameter dataclass of hierloc.

Each check returns nothing and raises :class:`hierloc._util.HierlocError` with one message
naming the class, the field, what it must be and what it got, e.g.
``LocalizeParams.align.compass_dim must be an integer >= 1, got 0``.  Booleans are not numbers
here (``True`` is not accepted as the integer 1), NumPy scalars are.

    from hierloc._validate import Checker
    c = Checker("FilterParams", self)
    c.integer("n_particles", 1)
    c.number("outlier", 0, 1, hi_open=True)
    c.choice("fill", ("const", "noise"))
"""

from __future__ import annotations

import math

import numpy as np

from hierloc._util import HierlocError

__all__ = ["Checker", "is_int", "is_num"]


def is_int(v) -> bool:
    """True for Python and NumPy integers, False for booleans and everything else."""
    return not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, np.integer))


def is_num(v) -> bool:
    """True for finite or infinite real numbers (Python or NumPy), False for booleans."""
    return not isinstance(v, (bool, np.bool_)) and isinstance(
        v, (int, float, np.integer, np.floating))


class Checker:
    """Checks of the fields of one parameter object ``obj``, reported as ``who.field``."""

    def __init__(self, who: str, obj):
        self.who = who
        self.obj = obj

    def fail(self, name: str, want: str):
        v = getattr(self.obj, name)
        raise HierlocError(f"{self.who}.{name} must be {want}, got {v!r}")

    def integer(self, name: str, lo: int | None = None, hi: int | None = None,
                optional: bool = False) -> None:
        v = getattr(self.obj, name)
        if optional and v is None:
            return
        ok = is_int(v) and (lo is None or v >= lo) and (hi is None or v <= hi)
        if not ok:
            rng = (f" >= {lo}" if hi is None else f" in [{lo}, {hi}]") if lo is not None else ""
            self.fail(name, f"an integer{rng}" + (" or None" if optional else ""))

    def number(self, name: str, lo: float | None = None, hi: float | None = None, *,
               lo_open: bool = False, hi_open: bool = False, optional: bool = False,
               finite: bool = True) -> None:
        v = getattr(self.obj, name)
        if optional and v is None:
            return
        ok = is_num(v) and not math.isnan(float(v)) and (not finite or math.isfinite(float(v)))
        if ok and lo is not None:
            ok = v > lo if lo_open else v >= lo
        if ok and hi is not None:
            ok = v < hi if hi_open else v <= hi
        if not ok:
            if lo is not None and hi is not None:
                want = f"a number in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
            elif lo is not None:
                want = f"a number {'>' if lo_open else '>='} {lo}"
            elif hi is not None:
                want = f"a number {'<' if hi_open else '<='} {hi}"
            else:
                want = "a finite number" if finite else "a number"
            self.fail(name, want + (" or None" if optional else ""))

    def boolean(self, name: str) -> None:
        if not isinstance(getattr(self.obj, name), (bool, np.bool_)):
            self.fail(name, "True or False")

    def choice(self, name: str, choices) -> None:
        if getattr(self.obj, name) not in tuple(choices):
            self.fail(name, "one of " + ", ".join(repr(c) for c in choices))

    def instance(self, name: str, cls, optional: bool = False) -> None:
        v = getattr(self.obj, name)
        if optional and v is None:
            return
        if not isinstance(v, cls):
            raise HierlocError(f"{self.who}.{name} must be a {cls.__name__}"
                               + (" or None" if optional else "")
                               + f", got {type(v).__name__}")
