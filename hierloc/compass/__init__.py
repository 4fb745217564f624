"""Visual compass: align panoramas to one reference heading.

Implements the improved visual compass of Štivec, Jogan & Leonardis, Appendix A: A.1 (every
image scored at all its rotations against an incremental eigenspace of the images aligned so
far, eq. A.1, the best rotation kept and the rotated image added incrementally) and A.2 /
Procedure 1 (the first M images aligned by iterating until their set of rotations converges).
The incremental eigenspace and the robust coefficients are those of Jogan et al., Sections
3.2 and 3.3 (:mod:`hierloc.subspace`).

One module per stage:

* :mod:`hierloc.compass.score`: the shift/heading convention, the FFT scorer of all rotations
  (:class:`RotationScorer`, eq. A.1), column weights by the direction of travel, the
  sub-column refinement and the robust re-scoring of the best candidates;
* :mod:`hierloc.compass.procedure`: Procedure 1 and :func:`align_sequence` (the map's
  headings), :func:`align_to` (one query against an eigenspace);
* :mod:`hierloc.compass.tracking`: the heading tracking: the one-variable Kalman filter of the
  compass shift (:class:`ShiftKalman`, shared by the batch compass, the online mapper and the
  localizer's :class:`hierloc.bayes.HeadingFilter`), odometry increments, the frame-to-frame
  increments with the translational parallax taken out (:func:`vertical_scale`,
  :func:`parallax_flow`), loop closures and the batch fusion of the whole sequence;
* :mod:`hierloc.compass.params`: :class:`CompassParams` and :class:`CompassTrackingParams`;
* :mod:`hierloc.compass.io`: :func:`write_headings_csv`.

The query compass of the localizer (the rotation of a test view against the map's aspects:
``QueryAligner``, ``MatchCompass``, ``ViewMatcher``) lives in :mod:`hierloc.localize.align`
and uses this package's scorer and convention.  Angles and shifts are wrapped by
:mod:`hierloc.angles` (headings in ``[-pi, pi)``, shifts in ``(-W/2, W/2]``).
"""

from hierloc.angles import wrap_angle, wrap_shift
from hierloc.compass.io import write_headings_csv
from hierloc.compass.params import CompassParams, CompassTrackingParams, upgrade_compass_dict
from hierloc.compass.procedure import CompassResult, align_sequence, align_to
from hierloc.compass.score import (
    RotationScorer,
    best_shifts,
    column_weights,
    heading_from_shift,
    refine_shifts,
    rotation_residuals,
    rotation_residuals_batch,
    shift_from_heading,
    turn_columns,
    windowed_shift,
)
from hierloc.compass.tracking import (
    ShiftKalman,
    frame_increment,
    odometry_motion,
    parallax_flow,
    vertical_scale,
)

__all__ = [
    "CompassParams",
    "CompassResult",
    "CompassTrackingParams",
    "RotationScorer",
    "ShiftKalman",
    "align_sequence",
    "align_to",
    "best_shifts",
    "column_weights",
    "frame_increment",
    "heading_from_shift",
    "odometry_motion",
    "parallax_flow",
    "refine_shifts",
    "rotation_residuals",
    "rotation_residuals_batch",
    "shift_from_heading",
    "turn_columns",
    "vertical_scale",
    "upgrade_compass_dict",
    "windowed_shift",
    "wrap_angle",
    "wrap_shift",
    "write_headings_csv",
]
