"""Parameters of the visual compass (:mod:`hierloc.compass`), grouped by stage.

:class:`CompassParams` holds Procedure 1, the A.1 scoring (column weights, robust re-scoring)
of Štivec et al., Appendix A; :class:`CompassTrackingParams` (``CompassParams.tracking``) the
heading tracking through the sequence: the motion window, the Kalman filter with the odometry
or the frame-to-frame increment, and the loop closures of the batch fusion
(:mod:`hierloc.compass.tracking`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hierloc._validate import Checker
from hierloc.subspace.robust import RobustParams

__all__ = ["CompassParams", "CompassTrackingParams", "upgrade_compass_dict"]


@dataclass(frozen=True)
class CompassTrackingParams:
    """Heading tracking of :func:`hierloc.compass.align_sequence` (not in the paper; module
    docstring of :mod:`hierloc.compass.tracking`).

    Attributes
    ----------
    enabled : bool, default True
        Track the heading through the sequence: the A.1 candidates are restricted to
        ``max_turn_deg`` around the heading predicted from the previous frame, the A.1
        measurement is fused with that prediction (forward Kalman filter) and the final
        headings are the batch fusion of the whole sequence.  False: every image takes the
        plain A.1 argmin over all rotations (eq. A.1 as in the paper).
    max_turn_deg : float, default 25
        Half-width of the candidate window around the predicted heading (degrees); a
        measurement whose best candidate lies on the window's edge is rejected.
    step_sigma_deg : float, default 0.15
        Standard deviation of the predicted heading increment per frame (degrees): of the
        odometry's ``dtheta`` when given, else of the frame-to-frame increment measured by the
        compass itself (image ``i`` against image ``i-1``).  Used by the forward filter; the
        batch fusion measures its own from the sequence.
    measurement_sigma_deg : float, default 3.75
        Standard deviation of one A.1 measurement against the incremental eigenspace
        (degrees); its errors come from parallax and vary from place to place, hence the
        large value.  Used as ``step_sigma_deg`` is.
    increment_weight_power : int, default 4
        Exponent of the travel weights (floor ``CompassParams.weight_floor``) of the
        frame-to-frame increment used when no odometry is given.
    loop_distance : float, default 1.5
        A frame pair is a loop closure when its rotation-invariant signatures are nearer than
        this many times the median distance of consecutive frames (scale-free in the
        capture's spacing).
    loop_neighbours : int, default 2
        At most this many loop partners per frame (its nearest earlier ones).
    """

    enabled: bool = True
    max_turn_deg: float = 25.0
    step_sigma_deg: float = 0.15
    measurement_sigma_deg: float = 3.75
    increment_weight_power: int = 4
    loop_distance: float = 1.5
    loop_neighbours: int = 2

    def __post_init__(self):
        c = Checker("CompassTrackingParams", self)
        c.boolean("enabled")
        c.number("max_turn_deg", 0.0, 180.0, lo_open=True)
        c.number("step_sigma_deg", 0.0, lo_open=True)
        c.number("measurement_sigma_deg", 0.0, lo_open=True)
        c.integer("increment_weight_power", 1)
        c.number("loop_distance", 0.0, lo_open=True)
        c.integer("loop_neighbours", 1)


@dataclass(frozen=True)
class CompassParams:
    """Parameters of the visual compass (Štivec et al., Appendix A).

    Attributes
    ----------
    m_initial : int, default 15
        M, the number of first images aligned jointly by Procedure 1 (A.2); the paper used 15.
    initial_dim : int or None, default None
        Dimension of the leave-one-out eigenspace in Procedure 1; None means full
        (``M - 2``, all the other images' affine span).
    max_dim : int or None, default 12
        Dimension cap of the incremental eigenspace of A.1 (keeps the cost per image flat);
        None means no cap.
    max_iter : int, default 30
        Cap on Procedure 1 sweeps (the paper reports 10 to 20).
    init : {"sequential", "zero"}, default "sequential"
        Deterministic start of Procedure 1: image ``i`` aligned against the images before it,
        or every shift zero.
    refine : bool, default True
        Refine the best shift below one column (parabolic interpolation).
    robust : bool, default False
        Re-score the best FFT candidates with robust coefficients (occlusion).
    n_candidates : int, default 8
        Number of FFT candidates (the deepest local minima of the plain residual) re-scored
        robustly; from the best of them the search walks to a neighbouring shift while that
        scores lower (at most 4 steps).
    robust_params : hierloc.subspace.robust.RobustParams or None, default None
        Parameters passed to ``robust_coefficients``; None means its defaults.
    weighting : {"uniform", "travel"}, default "travel"
        Column weights of the residual in the robot's frame
        (:func:`hierloc.compass.column_weights`): "uniform" is eq. A.1 as in the paper;
        "travel" favours the columns towards the direction of travel and its opposite, where
        a forward motion causes no parallax.
    weight_floor : float, default 0.05
        Smallest column weight of ``weighting="travel"``, in (0, 1].
    weight_power : int, default 1
        Exponent of the travel weights of the A.1 residual when the direction of travel is
        not given (weights centred on column 0, straight ahead; broad, because the robot need
        not move straight ahead).
    travel_weight_power : int, default 8
        The exponent when ``travel_azimuth`` is given (weights centred on the measured
        direction of travel, so they can be narrow).
    tracking : CompassTrackingParams
        The heading tracking through the sequence (:class:`CompassTrackingParams`).
    """

    m_initial: int = 15
    initial_dim: int | None = None
    max_dim: int | None = 12
    max_iter: int = 30
    init: str = "sequential"
    refine: bool = True
    robust: bool = False
    n_candidates: int = 8
    robust_params: Any = field(default=None, compare=False)
    weighting: str = "travel"
    weight_floor: float = 0.05
    weight_power: int = 1
    travel_weight_power: int = 8
    tracking: CompassTrackingParams = field(default_factory=CompassTrackingParams)

    def __post_init__(self):
        c = Checker("CompassParams", self)
        c.integer("m_initial", 1)
        c.integer("initial_dim", 0, optional=True)
        c.integer("max_dim", 1, optional=True)
        c.integer("max_iter", 1)
        c.choice("init", ("sequential", "zero"))
        c.boolean("refine")
        c.boolean("robust")
        c.integer("n_candidates", 1)
        c.instance("robust_params", RobustParams, optional=True)
        c.choice("weighting", ("uniform", "travel"))
        c.number("weight_floor", 0.0, 1.0, lo_open=True)
        c.integer("weight_power", 1)
        c.integer("travel_weight_power", 1)
        c.instance("tracking", CompassTrackingParams)


#: fields of CompassTrackingParams that were top-level CompassParams fields (old name -> new)
_TRACKING_KEYS = {"motion_prior": "enabled", "max_turn_deg": "max_turn_deg",
                  "step_sigma_deg": "step_sigma_deg",
                  "measurement_sigma_deg": "measurement_sigma_deg",
                  "increment_weight_power": "increment_weight_power",
                  "loop_distance": "loop_distance", "loop_neighbours": "loop_neighbours"}
#: switches with one setting, True (the batch fusion with measured noise and loop closures)
_FIXED_ON = ("smooth", "adapt_noise", "loop_closures")


def upgrade_compass_dict(d: dict) -> dict:
    """A stored ``CompassParams`` record (``params_dict``, e.g. a model file's ``params``) in
    the current layout: a record with the tracking fields at the top level gets them under
    ``"tracking"`` (``motion_prior`` as ``enabled``), and the switches ``smooth``,
    ``adapt_noise`` and ``loop_closures``, which have one setting (True), are dropped when True
    (a False is kept, the record of how that model was built).  Any other record is returned
    unchanged."""
    if not isinstance(d, dict) or "tracking" in d or "motion_prior" not in d:
        return d
    out = {k: v for k, v in d.items()
           if k not in _TRACKING_KEYS and not (k in _FIXED_ON and v is True)}
    out["tracking"] = {new: d[old] for old, new in _TRACKING_KEYS.items() if old in d}
    return out
