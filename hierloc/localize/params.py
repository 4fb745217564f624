"""Parameters of localization in the hierarchical map (Štivec et al. Sect. 3.2; Jogan et al.
Sect. 3.2), grouped by the stage that uses them.

:class:`LocalizeParams` holds what every method shares (the robust projection, the
recognition of the map's own views, the plain-match level) and one group per stage:

- :class:`AlignParams`: the query alignment (the visual compass of the query and the
  MatchCompass rotations, :mod:`hierloc.localize.align`);
- :class:`HierarchyParams`: ``hierarchy`` (Štivec et al. Sect. 3.2);
- :class:`FilterParams`: ``filter``, the Bayesian tracker (:mod:`hierloc.localize.tracker`),
  which nests :class:`HeadingTrackParams` (the heading gate, its Kalman filter and the startup
  vote), :class:`TeleportParams` (the kidnapping test) and the particles' motion noise
  (:class:`hierloc.bayes.MotionNoise`).

Every class is frozen and validated on construction (:class:`hierloc._util.HierlocError` on a
bad value).  A default chosen by measurement names its ablation folder,
``evaluation/ablations/<option>/``, which holds the question, the command and the table.

    from dataclasses import replace
    p = LocalizeParams()
    p = replace(p, filter=replace(p.filter, n_particles=500))
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hierloc._validate import Checker
from hierloc.bayes import HeadingParams, MotionNoise
from hierloc.subspace.robust_fast import ProjectionParams

__all__ = ["METHODS", "AlignParams", "HierarchyParams", "HeadingTrackParams", "TeleportParams",
           "FilterParams", "LocalizeParams"]

#: the localization methods (Štivec et al. Sect. 3.2, the Bayesian tracker, and the eigenspace
#: of spinning images of Jogan et al. Sect. 3.1)
METHODS = ("global", "global-robust", "hierarchy", "filter", "spinning")


@dataclass(frozen=True)
class AlignParams:
    """The query alignment: the rotation (heading) at which a query panorama is compared with
    the map (:class:`~hierloc.localize.align.QueryAligner`,
    :class:`~hierloc.localize.align.MatchCompass`).

    compass_dim : eigenimages of the global eigenspace that score the rotations by their
        reconstruction error (Štivec et al. Appendix A; default 12).
    align_robust : re-score the compass's best FFT candidates by a trimmed fit, so that
        occluded pixels do not decide the rotation (default True).
    align_candidates : FFT candidates re-scored (default 6).
    global_templates : ``global-robust``: the rotation is the one with the most compatible
        pixels against one of this many training views (the global eigenspace's
        reconstructions of training frames at regular steps of capture order); ``hierarchy``
        tries that rotation too for a view its compass's rotation does not explain like a
        training frame (default 128; 0: none).  An occluded pixel does not count in a
        compatibility count, where in a least-squares score it pulls.  Chosen in
        ``evaluation/ablations/global_templates/``.
    global_candidates : ``global-robust`` without templates: rotations besides the compass's,
        the deepest local minima of its trimmed score, that are robustly projected; the one
        whose recognized training view explains the query best wins (default 4; 0: the
        compass alone; ``evaluation/ablations/global_candidates/``).
    match_candidates : ``hierarchy`` and ``filter``: rotations proposed by the MatchCompass
        (grey-level matches against the aspects' mean images) besides the compass's; each is
        robustly projected into every aspect and the (rotation, aspect) of least error wins
        (default 2; 0: the compass alone).
    match_bins : grey-level bins of the MatchCompass (default 16).
    match_accept : the compass's rotation is kept without the MatchCompass ones when its best
        aspect's inlier error is below this quantile of the training images' own errors
        (default 0.9; None: always look): a view explained as well as a training image needs
        no other rotation.
    """

    compass_dim: int = 12
    align_robust: bool = True
    align_candidates: int = 6
    global_templates: int = 128
    global_candidates: int = 4
    match_candidates: int = 2
    match_bins: int = 16
    match_accept: float | None = 0.9

    def __post_init__(self):
        c = Checker("AlignParams", self)
        c.integer("compass_dim", 1)
        c.boolean("align_robust")
        c.integer("align_candidates", 1)
        c.integer("global_templates", 0)
        c.integer("global_candidates", 0)
        c.integer("match_candidates", 0)
        c.integer("match_bins", 2)
        c.number("match_accept", 0, 1, optional=True)


@dataclass(frozen=True)
class HierarchyParams:
    """``hierarchy``: the aspect of least robust reconstruction error, then the nearest
    training view in it (Štivec et al. Sect. 3.2).

    clean_plain : a view explained at the compass's rotation like a training image (its plain
        error within the level of the training frames',
        :meth:`~hierloc.localize.model.MapModel.is_clean_anywhere`) is localized by the plain
        projection alone: the aspect of least full reconstruction error and the training frame
        nearest to its plain coefficients there (default True).  The robust projection exists
        for outlying pixels, which a clean view does not have; on it, the robust fit drops the
        pixels that change most with position.  ``evaluation/ablations/clean_plain/``.
    clean_full_error : with the robust projection, a clean view's aspect is the one of least
        full reconstruction error ``mean_i r_i^2`` over all pixels (Štivec et al. Sect. 3.2's
        ``argmin_i ||y - E_{U_i} w^{U_i}(y)||``); other views keep the truncated error, which
        caps what an occluded pixel can cost (default True;
        ``evaluation/ablations/clean_full_error/``).
    """

    clean_plain: bool = True
    clean_full_error: bool = True

    def __post_init__(self):
        c = Checker("HierarchyParams", self)
        c.boolean("clean_plain")
        c.boolean("clean_full_error")


@dataclass(frozen=True)
class HeadingTrackParams:
    """The filter's heading while it tracks (odometry, and no kidnapping flagged for
    ``gate_release`` frames): the prediction from the last heading and the odometry turn, the
    gate around it, the Kalman filter of the compass shift and the startup vote.

    window : columns either side of the predicted heading that are always re-scored
        (default 2; 0: none).
    gate : a compass heading further than this many columns from the prediction is not
        believed unless it scores below ``gate_margin`` times the best rotation inside the
        window (default 6.0; None: no gate; ``evaluation/ablations/gate_margin/``).
    gate_margin : default 0.65.  A hard gate (0) can never leave a heading that has gone
        wrong (a teleport the detector missed); no gate lets look-alike rotations of occluded
        views in.  ``evaluation/ablations/gate_margin/``.
    gate_release : frames after a kidnapping flag during which the gate is open (default 5).
    match_outside_gate : a MatchCompass rotation outside the gate wins only when its least
        error is below this fraction of the best error so far (default 0.6;
        ``evaluation/ablations/match_outside_gate/``): the gate holds the prediction, and the
        MatchCompass is the way out when the prediction has gone wrong.
    kalman : a :class:`~hierloc.bayes.HeadingParams` (default ``HeadingParams()``) or None.
        The compass shift is Kalman-filtered with the odometry turns
        (:class:`~hierloc.bayes.HeadingFilter`); the gate and window sit around its
        prediction, and the view is projected at the filtered, fractional shift
        (``HeadingParams.subcolumn``) when the filter takes the compass's shift (two refusals
        in a row restart it).  Under heavy occlusion the compass's error per frame is several
        columns, which one frame's measurement alone passes on.  None: the prediction is the
        last measured shift plus the turn.  ``evaluation/ablations/heading_filter/``.
    vote : frames of the startup heading vote (default 6; 0: off).  The first frames add
        their MatchCompass scores over all rotations along the odometry turns
        (:class:`~hierloc.bayes.HeadingVote`); when the vote's rotation lies outside the gate
        of the rotation a frame was given and outvotes it by more than any one frame could,
        the tracker starts again at the vote's rotation: a first heading half a turn off,
        which the gate would hold, is repaired.  ``evaluation/ablations/heading_vote/``.
    """

    window: int = 2
    gate: float | None = 6.0
    gate_margin: float = 0.65
    gate_release: int = 5
    match_outside_gate: float = 0.6
    kalman: HeadingParams | None = field(default_factory=HeadingParams)
    vote: int = 6

    def __post_init__(self):
        c = Checker("HeadingTrackParams", self)
        c.integer("window", 0)
        c.number("gate", 0, optional=True)
        c.number("gate_margin", 0, 1)
        c.integer("gate_release", 0)
        c.number("match_outside_gate", 0, 1)
        c.instance("kalman", HeadingParams, optional=True)
        c.integer("vote", 0)


@dataclass(frozen=True)
class TeleportParams:
    """The filter's kidnapping test (:class:`~hierloc.bayes.KidnapPosterior`): the posterior
    probability that the robot reached its aspect through the transition floor (the filter's
    model of a teleport) within the last ``window`` frames.

    window : frames an arrival through the floor counts as recent (default 3): the posterior
        after a teleport is about 0.4-0.7 at its first frame (one frame's evidence is bounded
        by the likelihood's outlier probability) and near 1 at the second
        (``evaluation/ablations/kidnap_window/``).
    level : the posterior above which a kidnapping is flagged, once per excursion (default
        0.5: more probable than not; ``evaluation/ablations/kidnap_level/``).
    confirm : report ``kidnapped`` one frame after the posterior first exceeds ``level``, if
        the posterior of an arrival in that frame's window, given the next frame too, still
        exceeds it (default True; False: report at once).  The recovery (gate, particles)
        starts at the first frame; only the report waits, so that one odd frame is not
        reported.  ``evaluation/ablations/kidnap_confirm/``.
    """

    window: int = 3
    level: float = 0.5
    confirm: bool = True

    def __post_init__(self):
        c = Checker("TeleportParams", self)
        c.integer("window", 1)
        c.number("level", 0, 1, lo_open=True, hi_open=True)
        c.boolean("confirm")


@dataclass(frozen=True)
class FilterParams:
    """``filter``: a discrete Bayes filter over the aspects fusing the robust subspace
    likelihoods with short-range odometry, a particle filter inside the MAP aspect, and the
    kidnapping test (Štivec et al. Sect. 3.2; :mod:`hierloc.localize.tracker`).

    n_particles : particles inside the MAP aspect (default 300).
    transition_floor : :class:`~hierloc.bayes.TransitionModel` floor, the prior probability
        per frame of arriving anywhere (default 1e-3).
    outlier : outlier probability of :class:`~hierloc.bayes.ErrorLikelihood` (default 0.01).
        The aspect likelihood is tempered (temperature scaled by the frame's best error over
        the training images' median own error,
        :meth:`~hierloc.bayes.ErrorLikelihood.tempered_log_likelihood`), so that a heavily
        occluded frame does not rule aspects out as a clean one would.
    occluded_outlier : the outlier probability of a frame explained worse than
        ``relocalize_surprise`` of the training images by their own aspect (default 0.2;
        None: ``outlier``): the best aspect of such a frame is often wrong, and at 0.01 one
        of them could overturn a confident belief.
        ``evaluation/ablations/occluded_outlier/``.
    prior_width : prior width of the likelihood's temperature calibration (default 1.0).
    motion : :class:`~hierloc.bayes.MotionNoise` of the particles.
    relocalize : probability per frame that the robot is somewhere in its aspect the particles
        did not predict (default 1e-3, the floor's share of one aspect): the particles'
        prediction is a mixture of themselves and a uniform arrival over the aspect's frames;
        when the arrival part's posterior exceeds ``relocalize_level`` that fraction of the
        particles is redrawn where the view matches.  It repairs clouds that drift off the
        true place on a distorted layout.  0 disables.  ``evaluation/ablations/relocalize/``.
    relocalize_level : default 0.5 (see ``relocalize``).
    relocalize_surprise : the particles relocalize only on frames whose
        :meth:`~hierloc.bayes.ErrorLikelihood.surprise` is at most this (default 0.99): a frame
        explained worse than 99% of the training images by their own aspect (heavy occlusion)
        may not move the particles to a new place.  1 disables.
        ``evaluation/ablations/relocalize_surprise/``.
    overlap_reach : where aspects overlap in space (passes of a place learned as different
        aspects, the boundaries between consecutive aspects), a clean view is reported at the
        frame nearest to it in the global eigenspace among the frames co-located with the
        particles' frame k: ``|g_j - g_k| <= overlap_reach * |g(query) - g_k|``
        (:meth:`~hierloc.localize.model.MapModel.overlap_match`); the belief and the particles
        are not changed.  Default 2.0: by the triangle inequality every frame nearer to the
        query than k is a candidate.  0 disables.  ``evaluation/ablations/overlap_reach/``.
    direction_floor : the particle-informed transition row sends the belief in a training frame
        forwards along the training path with the share
        ``0.5 (1 + cos(robot's direction of travel - the path's))``, clipped to
        ``[direction_floor, 1 - direction_floor]``, backwards with the rest (default 0.05;
        0.5: half each; ``evaluation/ablations/direction_floor/``).
    particle_hop : probability per step that a particle moves to a co-located frame of the same
        aspect (``ParticleParams.hop_rate``; default 0.1): an aspect's layout can hold two
        passes through one place apart, and the particles on the wrong one stop at its end.
        ``evaluation/ablations/particle_hop/``.
    off_path : ``ParticleParams.off_path`` in frame spacings (default 2.0; None: off;
        ``evaluation/ablations/off_path/``).
    error_repeats : a view that is not clean is robustly projected this many times at every
        rotation it tries, each projection with its own random hypotheses; the likelihood and
        the rotations' comparisons use the mean of their errors
        (:class:`~hierloc.subspace.robust_fast.AveragedProjection`; default 3; 1: one): under
        heavy occlusion one projection's errors vary with the random subsets it drew.
        ``evaluation/ablations/error_repeats/``.
    track_coefficients : while tracking, the previous frame's robust coefficients in every
        aspect are one more hypothesis of every robust projection (default True): consecutive
        views nearly share their coefficients, and under heavy occlusion none of the random
        point subsets may be clean while the last fit still is.
        ``evaluation/ablations/track_coefficients/``.
    heading : :class:`HeadingTrackParams`.
    kidnap : :class:`TeleportParams`.
    """

    n_particles: int = 300
    transition_floor: float = 1e-3
    outlier: float = 0.01
    occluded_outlier: float | None = 0.2
    prior_width: float = 1.0
    motion: MotionNoise = field(default_factory=MotionNoise)
    relocalize: float = 1e-3
    relocalize_level: float = 0.5
    relocalize_surprise: float = 0.99
    overlap_reach: float = 2.0
    direction_floor: float = 0.05
    particle_hop: float = 0.1
    off_path: float | None = 2.0
    error_repeats: int = 3
    track_coefficients: bool = True
    heading: HeadingTrackParams = field(default_factory=HeadingTrackParams)
    kidnap: TeleportParams = field(default_factory=TeleportParams)

    def __post_init__(self):
        c = Checker("FilterParams", self)
        c.integer("n_particles", 1)
        c.number("transition_floor", 0)
        c.number("outlier", 0, 1, hi_open=True)
        c.number("occluded_outlier", 0, 1, hi_open=True, optional=True)
        c.number("prior_width", 0, lo_open=True)
        c.instance("motion", MotionNoise)
        c.number("relocalize", 0, 1, hi_open=True)
        c.number("relocalize_level", 0, 1, hi_open=True)
        c.number("relocalize_surprise", 0, 1)
        c.number("overlap_reach", 0)
        c.number("direction_floor", 0, 0.5)
        c.number("particle_hop", 0, 1)
        c.number("off_path", 0, lo_open=True, optional=True)
        c.integer("error_repeats", 1)
        c.boolean("track_coefficients")
        c.instance("heading", HeadingTrackParams)
        c.instance("kidnap", TeleportParams)


@dataclass(frozen=True)
class LocalizeParams:
    """Parameters of :class:`hierloc.localize.Localizer`.

    projection : :class:`~hierloc.subspace.robust_fast.ProjectionParams` of the robust
        projections into the aspects' eigenspaces (``hierarchy``, ``filter``) and into the
        global eigenspace (``global-robust``) (Jogan et al. Sect. 3.2; Leonardis & Bischof).
    plain_match : ``hierarchy`` and ``filter``: the nearest training projection inside the
        chosen aspect uses the query's plain projection when its plain error is at most this
        quantile of the aspect's members' own plain errors (a view explained like a clean
        training image), the robust coefficients otherwise (default 0.99; None: always
        robust).  The same quantile over all training frames is the level of
        :meth:`~hierloc.localize.model.MapModel.is_clean_anywhere`.  On a clean view the
        robust fit leaves out the pixels that change most with position.
        ``evaluation/ablations/plain_match/``.
    recognize : every method first looks for the query among the map's own training views
        (:meth:`~hierloc.localize.model.MapModel.recognize`,
        :class:`~hierloc.localize.align.ViewMatcher`: all rotations against all training
        frames by lower bounds on the image distance; default True).  A view within half the
        gap from a training frame to its nearest other frame is that frame, at its map heading
        plus the rotation between the two views.  Compasses, which score rotations against
        models of the images, can miss the rotation of a training view on a map of few,
        unlike views (a sparse capture, a tour); recognition cannot.
    align : :class:`AlignParams`.
    hierarchy : :class:`HierarchyParams`.
    filter : :class:`FilterParams`.
    """

    projection: ProjectionParams = field(default_factory=ProjectionParams)
    plain_match: float | None = 0.99
    recognize: bool = True
    align: AlignParams = field(default_factory=AlignParams)
    hierarchy: HierarchyParams = field(default_factory=HierarchyParams)
    filter: FilterParams = field(default_factory=FilterParams)

    def __post_init__(self):
        c = Checker("LocalizeParams", self)
        c.instance("projection", ProjectionParams)
        c.number("plain_match", 0, 1, optional=True)
        c.boolean("recognize")
        c.instance("align", AlignParams)
        c.instance("hierarchy", HierarchyParams)
        c.instance("filter", FilterParams)
