"""Shared pieces of the evaluations (Štivec et al. Sec. 3.2; Jogan et al. Sec. 4): cached loading
of a
model and a dataset split inside a worker, frame selection, input checks, JSON hygiene and the
"what was plotted" record of a figure.

Tasks name the model and the dataset by path (so a task is small to ship to a process or a
Dask worker, which must see the same files); each worker loads them once.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError

__all__ = ["load_map", "load_split", "select_positions", "parse_levels", "parse_methods",
           "check_levels", "check_methods", "jsonable", "figure_data", "rng_of"]

_MAPS: dict = {}
_DATA: dict = {}


def _stamp(path: Path):
    st = path.stat()
    return (str(path.resolve()), st.st_mtime_ns, st.st_size)


def load_map(path):
    """The :class:`~hierloc.hmap.HierarchicalMap` at ``path``, loaded once per process."""
    from hierloc.hmap import HierarchicalMap

    path = Path(path)
    if not path.is_file():
        raise HierlocError(f"{path}: model file not found")
    key = _stamp(path)
    if key not in _MAPS:
        _MAPS.clear()
        _MAPS[key] = HierarchicalMap.load(path)
    return _MAPS[key]


def load_split(path, split: str, size):
    """One split of a dataset folder with its images at ``size``, loaded once per process."""
    from hierloc.data import read_dataset

    path = Path(path)
    if not (path / "frames.csv").is_file():
        raise HierlocError(f"{path}: not a dataset folder (no frames.csv)")
    key = (_stamp(path / "frames.csv"), split, tuple(size))
    if key not in _DATA:
        _DATA.clear()
        ds = read_dataset(path, size=tuple(size), split=split)
        if ds.poses is None:
            raise HierlocError(f"{path}: the evaluation needs ground-truth positions (x, y "
                               "columns; theta optional)")
        _DATA[key] = ds
    return _DATA[key]


def rng_of(seq: np.random.SeedSequence) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(seq))


def check_selection(limit: int | None = None, stride: int = 1) -> None:
    """Validate ``--limit`` and ``--stride`` (HierlocError naming the option)."""
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise HierlocError(f"--stride: expected a positive integer, got {stride!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer))
                              or limit < 1):
        raise HierlocError(f"--limit: expected a positive number of frames, got {limit!r}")


def select_positions(n: int, limit: int | None = None, stride: int = 1) -> np.ndarray:
    """Positions ``0, stride, 2 stride, ...`` of ``n`` frames, at most ``limit`` of them."""
    check_selection(limit, stride)
    stop = int(n) if limit is None else min(int(n), int(limit) * int(stride))
    pos = np.arange(0, stop, int(stride))
    if pos.size == 0:
        raise HierlocError("no frames selected to evaluate")
    return pos


def check_levels(levels) -> tuple[float, ...]:
    """Occlusion levels: a non-empty list of distinct fractions in [0, 1), sorted."""
    try:
        vals = [float(v) for v in levels]
    except (TypeError, ValueError):
        raise HierlocError(f"--levels: expected fractions in [0, 1), got {levels!r}") from None
    if not vals:
        raise HierlocError("--levels: the list of occlusion levels is empty; give e.g. "
                           "0,0.15,0.3,0.45,0.6,0.75")
    for v in vals:
        if not (math.isfinite(v) and 0.0 <= v < 1.0):
            raise HierlocError(f"--levels: every occlusion level must be a fraction in [0, 1), "
                               f"got {v:g}")
    if len(set(vals)) != len(vals):
        raise HierlocError(f"--levels: repeated level in {vals}")
    return tuple(sorted(vals))


def parse_levels(text: str) -> tuple[float, ...]:
    """``"0,0.15,0.3"`` -> (0.0, 0.15, 0.3) (checked by :func:`check_levels`)."""
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise HierlocError(f"--levels: expected comma-separated fractions such as "
                           f"0,0.15,0.3, got {text!r}") from None
    return check_levels(vals)


def check_methods(methods) -> tuple[str, ...]:
    from hierloc.localize import METHODS

    ms = tuple(methods)
    if not ms:
        raise HierlocError(f"--methods: the list is empty; choose from {', '.join(METHODS)}")
    for m in ms:
        if m not in METHODS:
            raise HierlocError(f"--methods: unknown method {m!r}; choose from "
                               f"{', '.join(METHODS)}")
    if len(set(ms)) != len(ms):
        raise HierlocError(f"--methods: repeated method in {', '.join(ms)}")
    return ms


def parse_methods(text: str) -> tuple[str, ...]:
    return check_methods([p.strip() for p in str(text).split(",") if p.strip()])


def jsonable(obj):
    """Plain JSON types; NaN and infinities become None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def figure_data(fig) -> dict:
    """What a matplotlib figure shows: per axes (by title), per labelled line, its x and y
    as drawn (``Line2D.get_data``), NaN as None."""
    out = {}
    for k, ax in enumerate(fig.axes):
        title = ax.get_title() or f"axes {k}"
        lines = {}
        for ln in ax.get_lines():
            lab = ln.get_label()
            if not lab or lab.startswith("_"):
                continue
            x, y = ln.get_data()
            lines[lab] = {"x": jsonable(np.asarray(x, float)), "y": jsonable(np.asarray(y, float))}
        if lines:
            out[title] = lines
    return out
