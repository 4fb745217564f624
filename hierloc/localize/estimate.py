"""What a localizer reports for one frame, and the checks and conversions every method shares.

:class:`Estimate` is one frame's localization (Štivec et al. Sect. 3.2: the aspect on the top
level, the matched training frame and its layout position on the bottom level, the heading
from the visual compass); :class:`Recognized` a query found among the map's own training
views; :func:`odometry_increments` the odometry a :class:`~hierloc.localize.Localizer` steps
with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError
from hierloc.angles import wrap_angle
from hierloc.localize.align import ViewMatch
from hierloc.localize.params import METHODS

__all__ = ["Estimate", "Recognized", "check_method", "odometry_increments"]


@dataclass(frozen=True, eq=False)
class Estimate:
    """One frame's localization.

    aspect : the visual aspect (top level).
    aspect_posterior : (A,) belief over aspects (``filter``), else None.
    matched_frame : the matched training frame (a row of the map's dataset, frames.csv).
    heading : the robot's heading in the map's reference frame (radians, compass).
    position : (2,) position in the aspect's bottom-level layout (layout units).
    kidnapped : the tracker reports a kidnapping at this frame (``filter``; by default one
        frame after it became probable, once the next frame confirmed it:
        ``TeleportParams.confirm``); always False for the other methods.
    confidence : in [0, 1]; ``filter``: posterior of the reported aspect; ``hierarchy``: the
        calibrated aspect likelihood normalized over aspects (uniform prior); ``global*``:
        ``1 - d1 / d2``, d1 the distance to the matched training projection, d2 to the
        nearest one of another aspect.
    """

    aspect: int
    aspect_posterior: np.ndarray | None
    matched_frame: int
    heading: float
    position: np.ndarray
    kidnapped: bool
    confidence: float


@dataclass(frozen=True, eq=False)
class Recognized:
    """A query recognized as one of the map's training views
    (:meth:`~hierloc.localize.model.MapModel.recognize`).

    frame : the training frame (position in the map's frame list).
    aligned : (D,) the query rolled to the training view's alignment (by the compass's
        rotation when ``by_compass``, else by :attr:`ViewMatch.shift`, ``rotation`` below).
    shift : the query's compass shift.  For the training image itself (turned by whole
        columns, :attr:`ViewMatch.identical`) ``rotation + (t_j - round(t_j))`` with ``t_j``
        the training frame's own shift (its map heading in columns), the training view being
        ``np.roll(image_j, round(t_j))``: the frame's heading plus the turn, exactly.  For
        another view the compass's shift (:class:`~hierloc.localize.align.QueryAligner`),
        which must lie within a column of the frame's heading plus the rotation between the
        views (``rotation + offset``, :attr:`ViewMatch.offset`; the compass's reference is
        the global eigenspace of all frames, the frame's heading carries that frame's own
        compass error), or the view is not recognized.
    heading : ``heading_from_shift(shift, W)``, the frame's map heading plus the turn.
    aspect : the frame's aspect; for a transitional frame (between aspects, Štivec et al.
        Sect. 2.2) that of the nearest non-transitional frame by the view distances.
    member : the position (frame list) of the nearest member of ``aspect`` by the view
        distances: the frame itself unless it is transitional.
    match : the :class:`~hierloc.localize.align.ViewMatch` (distances to every frame).
    by_compass : the rotation is the compass's (every recognized view but the training image
        itself).
    """

    frame: int
    aspect: int
    member: int
    aligned: np.ndarray
    shift: float
    heading: float
    match: ViewMatch
    by_compass: bool


def check_method(method) -> str:
    if method not in METHODS:
        raise HierlocError(f"unknown localization method {method!r}; expected one of "
                           f"{', '.join(METHODS)}")
    return str(method)


def odometry_increments(odometry) -> np.ndarray:
    """(n, 3) increments into every frame in the robot frame of the previous one:
    ``R(-theta[k-1]) (xy[k] - xy[k-1])`` and ``wrap(theta[k] - theta[k-1])``; row 0 is zero."""
    od = np.asarray(odometry, dtype=np.float64)
    if od.ndim != 2 or od.shape[1] != 3:
        raise HierlocError(f"odometry: expected (n, 3) odom_x, odom_y, odom_theta, got shape "
                           f"{od.shape}")
    out = np.zeros_like(od)
    if od.shape[0] < 2:
        return out
    d = np.diff(od[:, :2], axis=0)
    th = od[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    out[1:, 0] = c * d[:, 0] + s * d[:, 1]
    out[1:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[1:, 2] = wrap_angle(np.diff(od[:, 2]))
    return out
