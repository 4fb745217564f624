"""Parameters of the online mapper (Jogan et al., Section 3.3; Štivec et al., Sections 2.1-2.3).

The growth thresholds and the MDL weights are those of the batch multiple eigenspaces
(:class:`hierloc.aspects.AspectParams`: ``theta1``, ``theta2``, ``max_dim``, ``k1``, ``k2``,
``k3``, same meaning, in units of the noise variance ``sigma^2``), the layouts use the batch
force model (:class:`hierloc.topology.ForceParams`, :class:`hierloc.topology.LoopParams`), the
compass the batch compass parameters (:class:`hierloc.compass.CompassParams`) and the robust
projection the localizer's (:class:`hierloc.subspace.robust_fast.ProjectionParams`).  The
online stages have their own groups: :class:`GlobalSpaceParams` (the global incremental
eigenspace and the compass against it) and :class:`RevisitParams` (the recognition of a place
visited before).

    from dataclasses import replace
    p = OnlineParams()
    p = replace(p, revisit=replace(p.revisit, gap=20))
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hierloc._util import params_dict
from hierloc._validate import Checker
from hierloc.aspects import AspectParams
from hierloc.compass import CompassParams
from hierloc.subspace.robust_fast import ProjectionParams
from hierloc.topology import ForceParams, LoopParams

__all__ = ["GlobalSpaceParams", "OnlineParams", "RevisitParams"]

_STORE = ("float16", "float32", "float64")


@dataclass(frozen=True)
class GlobalSpaceParams:
    """The global incremental eigenspace of all aligned frames: the compass reference, the
    space in which candidates and revisits are screened, and the map's global eigenspace.

    dim : its dimension (default 60): revisits are recognized by distances in it, and a
        space of too few dimensions makes different places of a large world look alike.
    compass_dim : eigenimages the compass scores rotations against (default 12, as the batch
        compass).
    compass_refresh : the compass's FFT tables of the global eigenspace are rebuilt every this
        many frames (default 10; 1 = every frame as in Štivec et al., Appendix A.1).
    stored_dim : eigenimages written into the model (default 6, for the model to stay under a
        quarter of the raw pixels; the localizer's query alignment and the global baselines
        then run with 6 dimensions).
    """

    dim: int = 60
    compass_dim: int = 12
    compass_refresh: int = 10
    stored_dim: int = 6

    def __post_init__(self):
        c = Checker("GlobalSpaceParams", self)
        for name in ("dim", "compass_dim", "compass_refresh", "stored_dim"):
            c.integer(name, 1)
        if self.compass_dim > self.dim:
            c.fail("compass_dim", f"<= dim ({self.dim})")
        if self.stored_dim > self.dim:
            c.fail("stored_dim", f"<= dim ({self.dim})")


@dataclass(frozen=True)
class RevisitParams:
    """The recognition of a revisit: a frame is recognized as an earlier frame when their
    global coefficients are about as close as those of frames a short pass apart are, at the
    rotation that aligns them; the revisit's rotation is a heading measurement, and the frame
    is learned into the revisited frame's aspect when that explains it (the loop closing of
    Štivec et al., Sect. 2.3, done while mapping).

    gap : the earlier frame must be more than this many frames older (the recent window;
        default 60).
    radius : the reference distance is that of the frame to the point this far back along
        the track by odometric path length (interpolated between the frames around it),
        median of the last ``window`` frames, here and at the revisited frame (default
        0.35 m: a pass in the opposite direction or 0.2-0.45 m to the side is farther than
        consecutive frames at 0.1-0.2 m spacing are) ...
    lag : ... that point is this many frames back when there is no odometry (default 3) ...
    factor, factor_max : ... that reference clipped to between these many times the
        consecutive distance (defaults 1.25 and 2.5: the floor accepts a match as alike as
        consecutive frames where the view hardly changes over ``radius``, the cap keeps the
        test strict where the view changes so quickly that frames that far apart look
        unrelated) ...
    window : ... all medians of the last this many frames (default 10).
    shift_window : the revisit is searched over the rotations within this many columns of the
        compass's shift (default 8, 15 degrees at W = 192): the compass drifts between visits,
        and a search over all rotations matches more wrong places.
    heading_sigma_deg : the revisit's rotation, a heading measurement against the revisited
        frame, is fused into the compass with this standard deviation (degrees; default 1.0).
    theta_scale : a recognized revisit is learned into the revisited frame's aspect when that
        explains it with ``theta1`` and ``theta2`` multiplied by this (or can be raised to),
        before the current aspect and the other candidates are considered (default 2.0): a
        revisit is evidence of the place beyond its reconstruction error, so that the passes
        of one place share an aspect.
    """

    gap: int = 60
    radius: float = 0.35
    lag: int = 3
    factor: float = 1.25
    factor_max: float = 2.5
    window: int = 10
    shift_window: int = 8
    heading_sigma_deg: float = 1.0
    theta_scale: float = 2.0

    def __post_init__(self):
        c = Checker("RevisitParams", self)
        for name, lo in (("gap", 1), ("lag", 1), ("window", 1), ("shift_window", 0)):
            c.integer(name, lo)
        for name in ("radius", "factor", "factor_max", "heading_sigma_deg", "theta_scale"):
            c.number(name, 0, lo_open=True)
        if self.factor_max < self.factor:
            c.fail("factor_max", f">= factor ({self.factor})")


@dataclass(frozen=True)
class OnlineParams:
    """Parameters of :class:`hierloc.online.OnlineMapper` (documented defaults).

    compass, aspects, force, loop, projection : the batch stages' parameter sets (module
        docstring).
    global_space : the global incremental eigenspace, a :class:`GlobalSpaceParams`.
    revisit : the recognition of revisits, a :class:`RevisitParams`.
    guard_dim : extra eigenimages every aspect's incremental eigenspace keeps beyond its model
        dimension, so that the members' energy in the next direction is known when the
        dimension is to be raised (default 1).
    screen_k : nearest frames (global coefficients) whose aspects are candidates (default 8).
    n_candidates : at most this many candidate aspects are robust-projected per frame, the
        current aspect always among them (default 3); the frame is localized among them by its
        robust errors, while the growth tests use the plain reconstruction error (as the batch
        growth).
    noise_window : consecutive-frame differences kept for the noise estimate ``sigma^2`` (half
        their median per-pixel squared difference, as the batch ``"sequence"`` estimate of
        :class:`hierloc.aspects.NoiseScaleParams`; default 200).
    merge_every : besides at every aspect change, try merging the current aspect with its
        candidates every this many frames (default 25).
    relayout_every : re-anneal the bottom-level layouts of the aspects that changed every this
        many frames (0: only when the map is written; default 0).
    calibration_every : every this many frames (default 2) the frame's robust errors in its
        ``calibration_aspects`` nearest aspects are recorded (the calibration of the Bayesian
        layer; other aspects get the plain error of the frame's reconstruction).
    calibration_aspects : default 8.
    max_gap : largest frame gap joined by a bottom-level edge (default 3, as the batch).
    store_dtype : dtype of the mean images and eigenimages written into the model: "float16"
        (default; 8-bit input pixels are coarser than its resolution), "float32", "float64".
    """

    compass: CompassParams = field(default_factory=CompassParams)
    aspects: AspectParams = field(default_factory=AspectParams)
    force: ForceParams = field(default_factory=ForceParams)
    loop: LoopParams = field(default_factory=LoopParams)
    projection: ProjectionParams = field(default_factory=ProjectionParams)
    global_space: GlobalSpaceParams = field(default_factory=GlobalSpaceParams)
    revisit: RevisitParams = field(default_factory=RevisitParams)
    guard_dim: int = 1
    screen_k: int = 8
    n_candidates: int = 3
    noise_window: int = 200
    merge_every: int = 25
    relayout_every: int = 0
    calibration_every: int = 2
    calibration_aspects: int = 8
    max_gap: int = 3
    store_dtype: str = "float16"

    def __post_init__(self):
        c = Checker("OnlineParams", self)
        for name, typ in (("compass", CompassParams), ("aspects", AspectParams),
                          ("force", ForceParams), ("loop", LoopParams),
                          ("projection", ProjectionParams),
                          ("global_space", GlobalSpaceParams), ("revisit", RevisitParams)):
            c.instance(name, typ)
        for name, lo in (("guard_dim", 0), ("screen_k", 1), ("n_candidates", 1),
                         ("noise_window", 2), ("merge_every", 1), ("relayout_every", 0),
                         ("calibration_every", 1), ("calibration_aspects", 1),
                         ("max_gap", 1)):
            c.integer(name, lo)
        c.choice("store_dtype", _STORE)

    def to_dict(self) -> dict:
        return params_dict(self)
