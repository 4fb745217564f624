"""Perturbations of query images for evaluations: occlusion and lighting.

Štivec et al. (Sect. 3.2, Fig. 15-17) localize test views covered by random rectangles; Jogan
et al. (Sect. 4) test under occlusion and changed illumination.  The localizer itself knows
nothing of this: :meth:`hierloc.localize.Localizer.run` takes ``perturb``, a function
``(frame index, image) -> image``, and the evaluations (``hierloc localize --occlusion``,
``hierloc evaluate occlusion``, the evaluation scripts) build it here from the simulator's
:func:`hierloc.sim.occlude` and :func:`hierloc.sim.illuminate`.

    from hierloc.evaluate.perturb import Occlusion
    est = Localizer(hmap, "filter", rng=0).run(ds, perturb=Occlusion(0.3, "const", rng=1))
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.sim import occlude

__all__ = ["FILLS", "Occlusion", "check_fill", "check_occlusion", "occlusion"]

#: occlusion fills of :func:`hierloc.sim.occlude`
FILLS = ("const", "noise")


def check_occlusion(occlusion) -> float:
    """The occluded fraction as a float in [0, 1), or ``HierlocError``."""
    try:
        f = float(occlusion)
    except (TypeError, ValueError):
        raise HierlocError(f"occlusion: expected a fraction in [0, 1), got {occlusion!r}") \
            from None
    if not (np.isfinite(f) and 0.0 <= f < 1.0):
        raise HierlocError(f"occlusion: expected a fraction in [0, 1), got {occlusion!r}")
    return f


def check_fill(fill) -> str:
    if fill not in FILLS:
        raise HierlocError(f"fill: expected one of {', '.join(FILLS)}, got {fill!r}")
    return str(fill)


class Occlusion:
    """``fraction`` of every query covered by random rectangles (:func:`hierloc.sim.occlude`,
    ``fill`` "const": one random grey per rectangle, "noise": random pixels), drawn from one
    stream seeded by ``rng`` (a seed or a numpy Generator), frame after frame.  A fraction of
    0 returns the image unchanged and draws nothing."""

    def __init__(self, fraction: float, fill: str = "const", rng=None):
        self.fraction = check_occlusion(fraction)
        self.fill = check_fill(fill)
        self.rng = as_generator(rng)

    def __call__(self, k: int, image: np.ndarray) -> np.ndarray:
        if self.fraction <= 0:
            return image
        out, _ = occlude(image, self.fraction, self.rng, self.fill)
        return out


def occlusion(fraction: float, fill: str = "const", rng=None) -> Occlusion | None:
    """An :class:`Occlusion`, or None for a fraction of 0 (nothing to perturb); validated
    either way."""
    o = Occlusion(fraction, fill, rng)
    return o if o.fraction > 0 else None
