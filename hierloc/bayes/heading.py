"""A Kalman filter of the panorama's rotation (the visual compass) fused with odometry turns.

Štivec et al., Appendix A gives every view its heading by the visual compass, one frame at a time;
Jogan et al. (Sections 2 and 3.2) names "short range readings from the odometry" as the way to a
"probabilistic function for the momentary positional estimate" and leaves it as future work.
This module is this project's design of that function for the heading: a Kalman filter while
the robot is tracked (:class:`HeadingFilter`) and a vote over all rotations for the first
frames, when it has no heading yet (:class:`HeadingVote`).

The state is the compass shift ``h`` in columns on the circle of the panorama's width ``W``
(the rotation ``np.roll(image, h)`` that aligns the view with the map).  Per frame:

* predict with the odometry turn ``u`` (radians): ``h <- h + u W / (2 pi)``,
  ``P <- P + q``; ``q`` covers the odometry's turn error and the slow drift of the map's own
  headings along the path (both measured: ``HeadingParams``);
* update with the compass's shift ``z`` and its variance ``r`` (``r`` is small for a view the
  map explains like a training image, large for an occluded one): the innovation
  ``v = wrap(z - h)`` is taken on the circle; if ``v^2 <= g^2 (P + r)`` (``g`` sigmas) the
  usual scalar update ``K = P / (P + r)``, ``h <- wrap(h + K v)``, ``P <- (1 - K) P``;
  otherwise the measurement is an outlier and the state is kept, and after ``resets_after``
  outliers in a row the filter restarts at the measurement (the prediction has gone wrong:
  a teleport, or a wrong first heading).

Where filterpy fits: ``filterpy.kalman.KalmanFilter`` (2.0.0) with ``dim_x = dim_z = 1`` does
the same predict and update (the tests check the two agree on a sequence that does not
wrap), but it has no notion of a circle, so the innovation would have to be unwrapped by hand
before every update, and no gate.  For one scalar the two formulas are clearer than that
wrapping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError, is_positive_number
from hierloc.compass import ShiftKalman, turn_columns

__all__ = ["HeadingFilter", "HeadingParams", "HeadingVote"]


@dataclass(frozen=True)
class HeadingParams:
    """Settings of :class:`HeadingFilter` (variances in columns squared).

    process_var : ``q``, added per frame (default 0.03).  Measured on the seed-0 maps of office,
        outdoor and campus: the map's heading minus the true heading changes between
        consecutive training frames by 0.06 to 0.09 columns (std; 95% within 0.15); the
        simulated odometry's turn error per frame is below 0.02 columns.
    noise_var : ``r`` for a view the map does not explain like a training image (occluded;
        default 4.0).  Measured, the filter's compass error on the test runs at 60% occlusion
        (inliers within 5 columns): mean square 2.9 columns^2 on office, 1.3 on campus.
    clean_var : ``r`` for a clean view (default 0.5; measured 0.34 to 0.47 at 0% occlusion).
    gate : an innovation beyond ``gate`` standard deviations of ``P + r`` is an outlier
        (default 3.0).
    resets_after : this many outliers in a row restart the filter at the measurement
        (default 2).
    subcolumn : the tracker projects the view at the filtered, fractional shift (linear
        interpolation between the two neighbouring columns) instead of the nearest whole
        column (default True).
    """

    process_var: float = 0.03
    noise_var: float = 4.0
    clean_var: float = 0.5
    gate: float = 3.0
    resets_after: int = 2
    subcolumn: bool = True

    def __post_init__(self):
        for name in ("process_var", "noise_var", "clean_var", "gate"):
            v = getattr(self, name)
            if not is_positive_number(v):
                raise HierlocError(f"HeadingParams: {name} must be a finite number > 0, got "
                                   f"{v!r}")
        r = self.resets_after
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise HierlocError(f"HeadingParams: resets_after must be an integer >= 1, got {r!r}")
        if not isinstance(self.subcolumn, bool):
            raise HierlocError(f"HeadingParams: subcolumn must be True or False, got "
                               f"{self.subcolumn!r}")


class HeadingFilter:
    """Scalar Kalman filter of the compass shift on a circle of ``width`` columns (module
    docstring): the compass's :class:`hierloc.compass.ShiftKalman` (wrapped to
    ``(-W/2, W/2]``) with the gate and the restarts.  ``mean`` is None until the first
    :meth:`reset`."""

    def __init__(self, width: int, params: HeadingParams | None = None):
        if isinstance(width, bool) or not isinstance(width, int) or width < 2:
            raise HierlocError(f"HeadingFilter: width must be an integer >= 2, got {width!r}")
        self.width = width
        self.params = HeadingParams() if params is None else params
        self.kalman = ShiftKalman(width, circular=True)
        self.outliers = 0

    @property
    def mean(self) -> float | None:
        """The filtered shift (columns in ``(-W/2, W/2]``), None before the first reset."""
        return self.kalman.mean

    @property
    def var(self) -> float:
        """Its variance (columns squared)."""
        return self.kalman.var

    @property
    def ready(self) -> bool:
        return self.mean is not None

    def clear(self) -> None:
        """Forget the state (the next measurement starts it again)."""
        self.kalman.clear()
        self.outliers = 0

    def reset(self, z: float, r: float) -> None:
        """Start at the measurement ``z`` with its variance ``r``."""
        self.kalman.reset(z, r)
        self.outliers = 0

    def predict(self, turn: float) -> float:
        """Move by the odometry turn (radians); returns the predicted shift (columns)."""
        if self.mean is None:
            raise HierlocError("HeadingFilter.predict: the filter has not been started")
        return self.kalman.predict(turn_columns(turn, self.width), self.params.process_var)[0]

    def _gated(self, z: float, r: float) -> tuple[float, float] | None:
        """The (mean, variance) after taking the measurement ``z`` (variance ``r``), or None
        if the gate refuses it (``v^2 > g^2 (P + r)`` for the innovation ``v`` on the
        circle); the state is not changed."""
        v = self.kalman.innovation(z)
        if v * v > self.params.gate ** 2 * (self.var + float(r)):
            return None
        return self.kalman.updated(v, float(r))

    def peek(self, z: float, r: float) -> float | None:
        """The mean :meth:`update` would give for the measurement ``z`` if it takes it, None
        if it would refuse it; the state is not changed."""
        if self.mean is None:
            return None
        got = self._gated(z, r)
        return None if got is None else got[0]

    def update(self, z: float, r: float) -> bool:
        """Fuse the measured shift ``z`` (variance ``r``).  True if it was taken (an inlier);
        False if it was refused as an outlier (the ``resets_after``-th refusal in a row
        restarts the filter at ``z``), or if it started a filter that had no state."""
        if self.mean is None:
            self.reset(z, r)
            return False
        got = self._gated(z, r)
        if got is None:
            self.outliers += 1
            if self.outliers >= self.params.resets_after:
                self.reset(z, r)
            return False
        self.kalman.mean, self.kalman.var = got
        self.outliers = 0
        return True


class HeadingVote:
    """A vote over all ``W`` rotations of the panorama, summed over the first frames along the
    odometry turns: the heading of a robot that has none yet (the first frames of a run).

    The tracker's first heading comes from one view.  Under heavy occlusion that view's best
    rotation can be half a turn off (office at 60%: 4 of 48 runs started 17 to 171 degrees
    off), and the Kalman filter then gates every later view around it.  Every frame adds its
    per-rotation score (e.g. :meth:`hierloc.localize.align.MatchCompass.best_scores`, higher
    is better), standardized over the rotations (zero mean, unit deviation: the vote has no
    scale to set), at the columns the frame's rotations have in the first frame's reference
    (``s - u W / (2 pi)`` for the odometry turn ``u`` since then).  Occluders differ from frame
    to frame and the right rotation does not, so its sum grows fastest; measured on office at
    60%, the vote's best rotation was within a column of the truth by the third frame in
    three of those four runs, and within two by the sixth in the fourth.
    """

    def __init__(self, width: int):
        if isinstance(width, bool) or not isinstance(width, int) or width < 1:
            raise HierlocError(f"HeadingVote: width must be a positive integer, got {width!r}")
        self.width = width
        self.total: np.ndarray | None = None
        self.turn = 0.0          # columns turned since the first frame
        self.frames = 0
        self.peak = 0.0          # the highest standardized score any one frame gave

    def add(self, scores, turn: float = 0.0) -> None:
        """Add one frame's (W,) scores; ``turn``: the odometry turn (radians) since the
        previous frame (ignored on the first)."""
        sc = np.asarray(scores, dtype=np.float64).reshape(-1)
        if sc.size != self.width or not np.all(np.isfinite(sc)):
            raise HierlocError(f"HeadingVote.add: expected {self.width} finite scores")
        if self.total is not None:
            self.turn += turn_columns(turn, self.width)
        z = (sc - sc.mean()) / (sc.std() + 1e-12)
        z = np.roll(z, -int(round(self.turn)))
        self.total = z if self.total is None else self.total + z
        self.frames += 1
        self.peak = max(self.peak, float(z.max()))

    def _voted(self, what: str) -> np.ndarray:
        if self.total is None:
            raise HierlocError(f"HeadingVote.{what}: no frame has been added")
        return self.total

    def best(self) -> float:
        """The winning rotation (columns, in the current frame's reference, ``[0, W)``)."""
        total = self._voted("best")
        return float((int(np.argmax(total)) + int(round(self.turn))) % self.width)

    def lead(self, shift: float) -> float:
        """How far the vote's best rotation leads the rotation ``shift`` (columns, current
        frame), in summed standardized scores."""
        total = self._voted("lead")
        k = int(round(float(shift) - round(self.turn))) % self.width
        return float(total.max() - total[k])

    def decisive(self, shift: float) -> bool:
        """True if the vote outvotes ``shift`` by more than any one frame could: its lead over
        ``shift`` exceeds the highest standardized score of any frame so far (so that no
        single view, however clear and however misleading, decides)."""
        return self.lead(shift) > self.peak
