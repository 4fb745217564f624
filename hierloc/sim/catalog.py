"""The catalogue of simulated worlds: the hand-built ones by name, the generated families by
name and number.

``get_world`` joins :mod:`hierloc.sim.world` (the named worlds) and
:mod:`hierloc.sim.families` (``indoor-N``, ``outdoor-N``, ``mixed-N``); it lives in its own
module so that the families, which build on the named worlds' pieces, and the named worlds do
not import each other.
"""

from __future__ import annotations

from hierloc._util import HierlocError
from hierloc.sim.families import family_world, parse_world_name
from hierloc.sim.world import _BUILDERS, WORLD_NAMES, World

__all__ = ["get_world", "world_names"]

_CACHE: dict = {}


def world_names() -> list[str]:
    """Names of the built-in worlds: ``office``, ``outdoor``, ``campus``, ``rooms``."""
    return list(WORLD_NAMES)


def get_world(name: str | World, seed: int = 0) -> World:
    """A built-in world by name (``office``, ``outdoor``, ``campus``, ``rooms``), a generated
    one by family and number (``indoor-3``, ``outdoor-105``, ``mixed--2``; see
    ``hierloc.sim.families``), or ``name`` itself if it is already a ``World``.

    seed: texture and layout seed of a named world; a family world is fixed by its number,
    so ``seed`` must stay 0 for it.  Built worlds are cached per (name, seed).
    """
    if isinstance(name, World):
        return name
    if name not in _BUILDERS:
        family, number = parse_world_name(name)
        if int(seed) != 0:
            raise HierlocError(
                f"world {name!r}: a family world is fixed by its number; pass seed=0 "
                f"(got seed={seed}) and pick another number instead")
        key = (f"{family}-{number}", 0)
        if key not in _CACHE:
            _CACHE[key] = family_world(family, number)
        return _CACHE[key]
    key = (name, int(seed))
    if key not in _CACHE:
        _CACHE[key] = _BUILDERS[name](int(seed))
    return _CACHE[key]

