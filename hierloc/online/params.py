"""Parameters of the online mapper (Jogan et al., Section 3.3; Štivec et al., Sections 2.1-2.3).

The growth thresholds and the MDL weights are those of the batch multiple eigenspaces
(:class:`hierloc.aspects.AspectParams`: ``theta1``, ``theta2``, ``max_dim``, ``k1``, ``k2``,
``k3``, same meaning, in units of the noise variance ``sigma^2``), the layouts use the batch
force model (:class:`hierloc.topology.ForceParams`, :class:`hierloc.topology.LoopParams`), the
compass the batch compass parameters (:class:`hierloc.compass.CompassParams`) and the robust
projection the localizer's (:class:`hierloc.subspace.robust_fast.ProjectionParams`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hierloc._util import HierlocError, is_positive_number, params_dict
from hierloc.aspects import AspectParams
from hierloc.compass import CompassParams
from hierloc.subspace.robust_fast import ProjectionParams
from hierloc.topology import ForceParams, LoopParams

__all__ = ["OnlineParams"]

_STORE = ("float16", "float32", "float64")


@dataclass(frozen=True)
class OnlineParams:
    """Parameters of :class:`hierloc.online.OnlineMapper` (documented defaults).

    compass, aspects, force, loop, projection : the batch stages' parameter sets (above).
    global_dim : dimension of the global incremental eigenspace of all aligned frames: the
        compass reference, the space in which candidates and revisits are screened, and the
        map's global eigenspace (default 60; measured revisit precision / recall at factor 1.5:
        outdoor 1.0 / 0.75 with 20, 1.0 / 0.985 with 40; campus 0.85 / 0.32 with 40, 0.955 /
        0.94 with 60).
    compass_dim : eigenimages of the global eigenspace the compass scores rotations against
        (default 12, as the batch compass).
    compass_refresh : the compass's FFT tables of the global eigenspace are rebuilt every this
        many frames (default 10; 1 = every frame as in Appendix A.1).
    stored_global_dim : eigenimages of the global eigenspace written into the model
        (default 6, for the model to stay under a quarter of the raw pixels; the localizer's
        query alignment and the global baselines then run with 6 dimensions).
    guard_dim : extra eigenimages every aspect's incremental eigenspace keeps beyond its model
        dimension, so that the members' energy in the next direction is known when the
        dimension is to be raised (default 1).
    screen_k : nearest frames (global coefficients) whose aspects are candidates (default 8).
    n_candidates : at most this many candidate aspects are robust-projected per frame, the
        current aspect always among them (default 3).
    robust : localize each frame among the candidates by robust errors (default True); the
        growth tests always use the plain reconstruction error (as the batch growth).
    revisit_gap : a frame may be recognized as an earlier frame only if that one is more than
        this many frames older (the recent window; default 60).
    revisit_radius : ... and only if it is about as far (global coefficients) as the frames of
        a pass this many metres apart are, here and at the revisited frame: the distance of a
        frame to the point this far back along the track by odometric path length
        (interpolated between the frames around it), median of the last ``revisit_window``
        frames (default 0.35 m: a pass in the opposite direction or 0.2-0.45 m to the side
        is farther than consecutive frames at 0.1-0.2 m spacing are; chosen on the tune worlds
        indoor/outdoor/mixed-0..2) ...
    revisit_lag : ... that point is this many frames back when there is no odometry
        (default 3) ...
    revisit_factor, revisit_factor_max : ... that reference clipped to between these many
        times the consecutive distance (defaults 1.25 and 2.5: the floor accepts a match as
        alike as consecutive frames where the view hardly changes over ``revisit_radius``, the
        cap keeps the test strict where the view changes so quickly that frames that far
        apart look unrelated) ...
    revisit_window : ... all medians of the last this many frames (default 10).
    revisit_shift_window : the revisit is searched over the rotations within this many columns
        of the compass's shift (default 8, 15 degrees at W = 192: the compass drifts between
        visits; on the tune worlds indoor/outdoor/mixed-0..3 the rotation aligning each
        missed revisit with its true earlier frame lay inside it, and a search over all
        rotations matched more wrong places: indoor-0 precision 0.92 instead of 0.96 at the
        same acceptance), and ...
    revisit_heading_sigma_deg : ... its rotation, a heading measurement against the revisited
        frame, is fused into the compass with this standard deviation (degrees; default 1.0;
        None: not used).
    revisit_priority : a recognized revisit is learned into the revisited frame's aspect when
        that explains it by the growth measures (or can be raised to), before the current
        aspect and the other candidates are considered (default True).
    revisit_theta_scale : for that, theta1 and theta2 are multiplied by this (default 2.0;
        measured on outdoor: revisit pairs in one aspect 0.73 -> 0.86, hierarchy aspect accuracy
        0.893 -> 0.923).
    noise_window : consecutive-frame differences kept for the noise estimate ``sigma^2`` (half
        their median per-pixel squared difference, as ``AspectParams.noise="sequence"``;
        default 200).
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
    global_dim: int = 60
    compass_dim: int = 12
    compass_refresh: int = 10
    stored_global_dim: int = 6
    guard_dim: int = 1
    screen_k: int = 8
    n_candidates: int = 3
    robust: bool = True
    revisit_gap: int = 60
    revisit_radius: float = 0.35
    revisit_lag: int = 3
    revisit_factor: float = 1.25
    revisit_factor_max: float = 2.5
    revisit_window: int = 10
    revisit_priority: bool = True
    revisit_shift_window: int = 8
    revisit_heading_sigma_deg: float | None = 1.0
    revisit_theta_scale: float = 2.0
    noise_window: int = 200
    merge_every: int = 25
    relayout_every: int = 0
    calibration_every: int = 2
    calibration_aspects: int = 8
    max_gap: int = 3
    store_dtype: str = "float16"

    def __post_init__(self):
        def bad(name, want):
            raise HierlocError(f"OnlineParams: {name} must be {want}, got "
                               f"{getattr(self, name)!r}")

        for name, typ in (("compass", CompassParams), ("aspects", AspectParams),
                          ("force", ForceParams), ("loop", LoopParams),
                          ("projection", ProjectionParams)):
            if not isinstance(getattr(self, name), typ):
                bad(name, f"a {typ.__name__}")
        for name, lo in (("global_dim", 1), ("compass_dim", 1), ("compass_refresh", 1),
                         ("stored_global_dim", 1),
                         ("guard_dim", 0), ("screen_k", 1), ("n_candidates", 1),
                         ("revisit_gap", 1), ("revisit_window", 1), ("revisit_lag", 1),
                         ("revisit_shift_window", 0),
                         ("noise_window", 2), ("merge_every", 1),
                         ("relayout_every", 0), ("calibration_every", 1),
                         ("calibration_aspects", 1), ("max_gap", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                bad(name, f"an integer >= {lo}")
        if is_positive_number(self.revisit_factor) and \
                is_positive_number(self.revisit_factor_max) and \
                self.revisit_factor_max < self.revisit_factor:
            bad("revisit_factor_max", f">= revisit_factor ({self.revisit_factor})")
        if self.compass_dim > self.global_dim:
            bad("compass_dim", f"<= global_dim ({self.global_dim})")
        if self.stored_global_dim > self.global_dim:
            bad("stored_global_dim", f"<= global_dim ({self.global_dim})")
        for name in ("revisit_factor", "revisit_factor_max", "revisit_radius",
                     "revisit_theta_scale"):
            if not is_positive_number(getattr(self, name)):
                bad(name, "a finite number > 0")
        v = self.revisit_heading_sigma_deg
        if v is not None and not is_positive_number(v):
            bad("revisit_heading_sigma_deg", "None or a finite number > 0")
        for name in ("robust", "revisit_priority"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                bad(name, "True or False")
        if self.store_dtype not in _STORE:
            bad("store_dtype", f"one of {_STORE}")

    def to_dict(self) -> dict:
        return params_dict(self)
