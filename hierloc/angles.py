"""Angles and compass shifts on the circle: the one wrapping convention of hierloc.

Headings are radians counterclockwise; every heading, heading difference and pose angle the
package computes is wrapped by :func:`wrap_angle` to the half-open range ``[-pi, pi)``::

    wrap_angle(a) = ((a + pi) mod 2 pi) - pi          # numpy's floor modulo; pi -> -pi

This is the formula of the simulator's poses and odometry (:mod:`hierloc.sim.paths`), so the
datasets it writes and the maps built from them depend on exactly these floating-point
operations; the same expression everywhere keeps them reproducible to the last bit.

Compass shifts are columns of a panorama ``W`` columns wide (the rotation
``np.roll(image, shift, axis=1)``, :mod:`hierloc.compass`).  :func:`wrap_shift` wraps them to
``(-W/2, W/2]``::

    wrap_shift(s, W) = W/2 - ((W/2 - s) mod W)

The two ranges differ only at the half turn itself: the shift ``+W/2`` (the same image as
``-W/2``) keeps its sign, which the heading filter's state and the compass's candidate windows
rely on, while its heading is ``-pi``.  Both functions return a Python float for a scalar and
an array otherwise.
"""

from __future__ import annotations

import numpy as np

__all__ = ["wrap_angle", "wrap_shift"]


def _out(v):
    return float(v) if np.ndim(v) == 0 else v


def wrap_angle(a):
    """Angles (radians) wrapped to ``[-pi, pi)`` by ``((a + pi) mod 2 pi) - pi``.

    A value a rounding error below ``-pi`` (mod ``2 pi``) makes the modulo round up to
    ``2 pi``; that one result, ``+pi``, is returned as ``-pi``."""
    out = (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi
    return _out(np.where(out >= np.pi, out - 2 * np.pi, out))


def wrap_shift(shift, width: int):
    """Shifts (columns of a panorama ``width`` wide) wrapped to ``(-W/2, W/2]`` by
    ``W/2 - ((W/2 - s) mod W)`` (the one result ``-W/2``, of a modulo rounded up to ``W``,
    returned as ``+W/2``)."""
    w = float(width)
    out = w / 2.0 - np.mod(w / 2.0 - np.asarray(shift, dtype=np.float64), w)
    return _out(np.where(out <= -w / 2.0, out + w, out))
