"""Planted image structure for tests and benchmarks: smooth random panoramic patterns.

Not a world of the simulator; a generator of images that lie near a known low-dimensional
affine subspace (the structure Jogan et al. Sec. 2.2 and 3.1-3.3 model with eigenspaces), so
that eigenspace methods can be held against what was planted.
"""

from __future__ import annotations

import numpy as np

__all__ = ["smooth_patterns"]


def smooth_patterns(rng: np.random.Generator, count: int, shape=(48, 192), terms: int = 6,
                    max_freq: int = 5, amplitude: float = 0.1) -> np.ndarray:
    """``count`` smooth patterns (count, H*W) around grey 0.5: each a sum of ``terms``
    separable cosines, column frequency in [1, max_freq) cycles per turn (so they wrap in
    azimuth), row frequency in {0, 1/2, 1}, random phases and N(0, amplitude) weights."""
    h, w = shape
    r = np.arange(h)[:, None] / h
    c = np.arange(w)[None, :] / w
    out = np.empty((count, h * w))
    for i in range(count):
        img = np.full((h, w), 0.5)
        for _ in range(terms):
            fx, fy = rng.integers(1, max_freq), rng.integers(0, 3)
            ph = rng.uniform(0, 2 * np.pi, 2)
            img = img + rng.normal(0, amplitude) * np.cos(2 * np.pi * fx * c + ph[0]) \
                * np.cos(np.pi * fy * r + ph[1])
        out[i] = img.ravel()
    return out
