"""Parameters of localization in the hierarchical map (Štivec et al. Sect. 3.2; Jogan et al. Sect.
3.2).

One frozen dataclass, :class:`LocalizeParams`, with documented defaults, validated on
construction (:class:`hierloc._util.HierlocError` on bad values).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hierloc._util import HierlocError
from hierloc.bayes import HeadingParams, KidnapParams, MotionNoise
from hierloc.subspace.robust_fast import ProjectionParams

__all__ = ["METHODS", "FILLS", "LocalizeParams"]

#: the localization methods (Štivec et al. Sect. 3.2 and the Bayesian tracker)
METHODS = ("global", "global-robust", "hierarchy", "filter")
#: occlusion fills of hierloc.sim.occlude
FILLS = ("const", "noise")
#: ways of comparing the aspects' robust residuals (LocalizeParams.aspect_error)
ASPECT_ERRORS = ("common", "truncated", "inlier")
#: kidnap tests of the filter (LocalizeParams.kidnap_test)
KIDNAP_TESTS = ("posterior", "augmented")


@dataclass(frozen=True)
class LocalizeParams:
    """Parameters of :class:`hierloc.localize.Localizer`.

    Query alignment (visual compass against the global eigenspace):
    compass_dim : eigenimages of the global eigenspace used to score rotations (default 12).
    align_robust : re-score the FFT candidate rotations by a trimmed fit (default True).
    align_candidates : FFT candidates re-scored (default 6).
    global_candidates : ``global-robust`` without templates (``global_templates=0``):
        rotations besides the compass's that are robustly projected into the global
        eigenspace, the deepest local minima of the compass's trimmed score over all
        rotations (default 4; 0: the compass alone).  Figures in
        ``Localizer._global_robust``.
    global_templates : ``global-robust``: the rotation is the one with the most compatible
        pixels against one of this many training views, the global eigenspace's
        reconstructions of training frames at regular steps of capture order (a
        :class:`~hierloc.localize.align.MatchCompass` over the global model alone, no aspect;
        ``hierarchy``'s matches the aspects' means) (default 128; 0: the compass and
        ``global_candidates``).  Given the true heading, ``global-robust`` gets 88.9 / 56.2%
        at 45 / 60% on office (every other frame), ``hierarchy`` 89.6 / 62.5%: the rotation,
        not the robust projection, was what broke it first.  Correct aspect at 30 / 45 / 60%
        for 16, 64 and 128 templates and the figures without them: in
        ``Localizer._global_robust``.  128 templates hold about 38 MB of spectra (single
        precision) and take about 3 ms per query (8 in double precision).  ``hierarchy``
        tries that rotation too (one more MatchCompass candidate) for a view that its
        compass's rotation does not explain like a training frame
        (:meth:`_MapModel.is_clean_anywhere`; clean views skip it, so clean-frame speed
        stays).  ``hierarchy``, seed 0, 0 / 30 / 45 / 60% occlusion, without / with:
        office 98.6 / 96.2 / 91.0 / 68.4 and 98.6 / 95.5 / 92.4 / 75.3%, outdoor 99.2 / 97.3 /
        91.8 / 79.4 and 99.2 / 97.8 / 94.0 / 83.2%, campus 98.0 / 96.2 / 89.9 / 67.2 and
        98.0 / 96.9 / 93.1 / 77.3%.  Not for ``filter``, whose heading was already within 10
        degrees for 97% of office's frames at 60%: its rotations compete by their evidence
        under the predicted belief, and the extra candidate moved office (seed 0) at 30 /
        60% from 96.2 / 89.6 to 94.8 / 92.4%.
    heading_window : filter only: columns either side of the heading predicted from the last
        heading and the odometry turn that are always re-scored (default 2; 0 disables).
    heading_gate : filter only: while tracking (no kidnap flagged for ``gate_release`` frames)
        a compass heading further than ``heading_gate`` columns from the prediction is not
        believed unless it scores below ``gate_margin`` times the best rotation inside the
        window (default 6 columns; None disables).
    gate_margin : default 0.65.  A hard gate (0) locked the compass onto the old heading
        after a teleport the detector missed (up to 105 frames to re-localize on office,
        97 on campus, with --kidnaps 4); no gate lost the occluded queries (filter at 45%
        occlusion on office: 63% correct against 83% gated).  With 0.65: 83% at 45%, 58% at
        60%, and every teleport on office, outdoor and campus recovered within 6 frames.
    gate_release : frames after a kidnap flag during which the gate is open (default 5).
    match_candidates : ``hierarchy`` and ``filter``: rotations proposed by
        :class:`~hierloc.localize.align.MatchCompass` (grey-level matches against the aspects'
        mean images) besides the compass's own; each is robustly projected into every aspect
        and the (rotation, aspect) of least error wins (default 2; 0: the compass alone).
    match_bins : grey-level bins of the MatchCompass (default 16).
    match_accept : the compass's rotation is kept without looking at the MatchCompass ones when
        its best aspect's inlier error is below this quantile of the training images' own
        errors (the map's ``aspect_errors``; default 0.9: a view explained as well as a
        training image needs no other rotation; clean queries cost nothing extra).  None:
        always look.
    match_outside_gate : ``filter``: a MatchCompass rotation outside the heading gate wins
        only when its least error is below this fraction of the best error so far (default
        0.6).  The gate holds the filter's predicted heading, and the MatchCompass is the way
        out when that prediction has gone wrong; a hard gate kept the filter locked on a
        wrong heading (outdoor, 60% occlusion: 61% correct aspect; office 77%), no gate let
        look-alike rotations in (office 69%, outdoor 91%); 0.6: office 80%, outdoor 90%.

    Robust coefficients:
    projection : :class:`~hierloc.subspace.robust_fast.ProjectionParams` of the robust
        projections into the aspects' eigenspaces (``hierarchy``, ``filter``) and into the
        global eigenspace (``global-robust``).
    aspect_error : how ``hierarchy`` compares the aspects' robust residuals: ``"common"``
        (default; :func:`~hierloc.subspace.robust_fast.common_inlier_errors`, the mean squared
        residual over the pixels that are inliers in every aspect), ``"truncated"`` (the
        truncated quadratic with the smallest threshold) or ``"inlier"`` (each aspect over its
        own inliers).
    plain_match : ``hierarchy`` and ``filter``: the nearest training projection inside the
        chosen aspect uses the query's plain projection when its plain error is at most this
        quantile of the aspect's members' own plain errors (the map's ``own_errors``: a view
        explained like a clean training image), the robust coefficients otherwise (default
        0.99; None: always robust; a map without ``own_errors`` always uses robust).  The same
        quantile of all training frames' own errors is the level of
        :meth:`~hierloc.localize.localizer._MapModel.is_clean_anywhere`.  On a clean view the
        robust fit leaves out ~13% of the pixels, the ones that change most with position;
        measured on the seed-0 maps at 0% occlusion the median position error of
        ``hierarchy`` fell from 0.18 / 0.22 / 0.29 m to 0.13 / 0.16 / 0.18 m (office / outdoor
        / campus), occluded queries unchanged (they fail the test).  0.99 against 0.95, on the
        maps with consistent final clusters: correct aspect at 0% hierarchy 97.6 / 98.1 / 97.7
        -> 98.6 / 99.2 / 98.0%, filter 97.2 / 97.3 / 97.1 -> 98.3 / 99.2 / 98.5%, frames right
        away from teleports 96.8 / 96.0 / 94.3 -> 97.6 / 98.8 / 97.2%; at 30 and 60% within
        0.1 points (occluded views fail either level).  ``hierarchy`` matches a clean view to
        the member of least lower-bound image distance
        (:meth:`~hierloc.localize.align.ViewMatcher.member_distances`: the plain coefficients
        and residual norm in the aspect, and the global coefficients, which hold more of the
        image than a low-dimensional aspect and tell apart the members of an aspect of
        dimension 0); an occluded view in an aspect of dimension 0 by its robust coefficients
        in the global eigenspace.  Median position error of ``hierarchy`` at 0% occlusion,
        seed 0, ``recognize=False``, by the plain coefficients / by the bound: office 0.122 /
        0.076 m, and on the 24x96 maps of the tune worlds ``indoor-0`` 0.089 / 0.081,
        ``outdoor-1`` 0.197 / 0.165, ``mixed-2`` 0.168 / 0.131 m, the correct aspect the same.

    Filter (``method="filter"``):
    n_particles : particles inside the MAP aspect (default 300).
    inject_fraction : fraction of the particles re-drawn around the frames the view matches at
        every frame (default 0: off; the relocalization mixture ``relocalize`` draws them
        when the particles have lost the place instead).
    transition_floor : :class:`~hierloc.bayes.TransitionModel` floor (default 1e-3).
    outlier : outlier probability of :class:`~hierloc.bayes.ErrorLikelihood` (default 0.01).
    occluded_outlier : the outlier probability for a frame explained worse than
        ``relocalize_surprise`` of the training images by their own aspect (default 0.2;
        None: ``outlier``).  At 0.01 one heavily occluded frame could rule the right aspect
        out by a factor of about 800 and overturn a prior of 0.97 on it, while the best aspect
        of such frames is wrong for about a quarter of them (office, 60%).  Clean frames,
        and with them kidnap detection at 0%, keep ``outlier``.
    prior_width : prior width of its temperature calibration (default 1.0).
    motion : :class:`~hierloc.bayes.MotionNoise` of the particles.
    kidnap : :class:`~hierloc.bayes.KidnapParams` of the augmented-MCL detector, used with
        ``kidnap_test="augmented"`` only (default: its defaults with ``threshold=0.1``,
        ``patience=3``).
    filter_error : ``"inlier"`` (default): the likelihood sees the mean squared residual over
        each aspect's inliers, the measure of the map's ``aspect_errors`` it is calibrated on;
        ``"truncated"``: the error of ``hierarchy`` (``aspect_error``).
    temper : the filter's aspect likelihood is
        :meth:`~hierloc.bayes.ErrorLikelihood.tempered_log_likelihood` (temperature scaled by
        the frame's best error over the training images' median own error; default True), so
        that a heavily occluded frame does not rule aspects out as a clean one would.
    implausible : ``kidnap_test="augmented"`` only: ``ErrorLikelihood.surprise`` above this
        marks a frame implausible for the detector (default None: off; occluded frames are all
        "surprising").
    kidnap_test : ``"posterior"`` (default): a kidnapping is flagged when the posterior
        probability that the robot reached its aspect through the transition floor within the
        last ``kidnap_window`` frames exceeds ``kidnap_level``
        (:class:`~hierloc.bayes.KidnapPosterior`; the floor is the filter's model of a
        teleport, so this is the filter's own belief that it was kidnapped); the aspect belief
        is not flattened (it already is that model's posterior), fresh particles are injected
        only if the flag does not come with a new MAP aspect (which reseeds them anyway), and
        the compass gate opens for ``gate_release`` frames.  ``"augmented"``: the augmented-MCL
        averages of :class:`~hierloc.bayes.KidnapDetector` on the summed aspect and particle
        evidence (flatten + inject on a flag).  Measured on the seed-0 simulated test runs
        (office / outdoor / campus, 0% occlusion, no teleports): "augmented" flagged 3 / 2 / 11
        frames, all where the particle cloud had drifted off the true place inside the right
        aspect, and none of the 12 teleports of the ``--kidnaps 4`` runs; "posterior" flags
        none of the plain frames (its largest value on them: 0.19) and 11 of the 12 teleports,
        at the teleport or the frame after it (the 12th is a teleport inside the aspect the
        belief is in, invisible on the top level; the particles' ``relocalize`` mixture
        recovers it at once); the estimates report each one frame later (``kidnap_confirm``).
    kidnap_window : frames an arrival through the floor counts as recent (default 3).  The
        posterior after a teleport is about 0.4-0.7 at its first frame (one frame's evidence is
        bounded by the likelihood's outlier probability) and above 0.99 at the second; 1 would
        miss teleports, more only delays the end of an excursion.
    kidnap_level : the posterior above which a kidnapping is flagged, once per excursion
        (default 0.5: more probable than not).
    kidnap_confirm : ``kidnap_test="posterior"``: the estimate reports ``kidnapped`` one frame
        after the posterior first exceeds ``kidnap_level``, if the posterior of an arrival in
        that frame's window, given the next frame too, still exceeds the level (default True;
        False reports at once; :class:`~hierloc.bayes.KidnapPosterior`).  The recovery (gate,
        particles) still starts at the first frame; only the report waits.  Over 24 seeds on
        each world at 45 and 60% occlusion without teleports, the posterior crossed the level
        once (campus, 60%, seed 10), for one odd frame, which is no longer reported; on the
        ``--kidnaps 4`` runs every report comes one frame after the first frame above the
        level.
    relocalize : probability per frame that the robot is somewhere inside its aspect the
        particles did not predict (default 1e-3, the transition floor's share of one aspect):
        the particles' prediction is the mixture of themselves and a uniform arrival over the
        aspect's frames, and when the posterior of the arrival part exceeds
        ``relocalize_level`` that fraction of the particles is redrawn where the view matches
        (:meth:`~hierloc.bayes.ParticleFilter.update` with ``arrival``).  This repairs the
        particle clouds that drift off the true place on a distorted layout (the frames the
        old detector flagged) and a teleport inside the aspect; it is not a kidnapping flag.
        Right-place rate at 0% occlusion (3 seeds) with / without: office 82.1 / 76.2%,
        outdoor 88.5 / 83.2%, campus 84.0 / 84.9%.  0 disables.
    relocalize_level : default 0.5 (see ``relocalize``).
    overlap_reach : ``filter``: what the filter reports as aspect and matched frame where
        aspects overlap in space (a path that passes a place more than once, often learned as
        different aspects on the passes, and the boundaries between consecutive aspects).  The
        particles live in the MAP aspect only, so their matched frame is the nearest one of
        that aspect, while the place's nearest training frame may belong to the other pass.
        For a clean view (explained by the plain projection like a training image, in the
        MAP aspect or in the candidate's) the filter reports the frame nearest to the query
        in the map's global eigenspace among the frames co-located with the particles' frame
        k: ``|g_j - g_k| <= overlap_reach * |g(query) - g_k|``
        (:meth:`~hierloc.localize.localizer._MapModel.overlap_match`); the aspect belief and
        the particles are not changed.  Default 2.0: by the triangle inequality every frame
        nearer to the query than k is a candidate.  0 disables (the particles' frame in the
        MAP aspect, as before).  Measured on the seed-0 maps (before the consistent final
        clusters) at 0% occlusion, correct aspect
        office / outdoor / campus: 85.1 / 92.9 / 93.5% without, 94.4 / 97.0 / 94.2% with 2.0
        (89.9 / 95.9 / 94.8% with 1.0); occluded views are not clean and keep the filter's
        frame (a masked global distance over the pixels that are inliers of the best aspects
        gained at most 1-2% at 30% occlusion and nothing at 60%, not adopted).
    relocalize_surprise : the particles relocalize only on frames whose
        :meth:`~hierloc.bayes.ErrorLikelihood.surprise` is at most this (default 0.99): the
        appearance likelihood is calibrated on training images, and a frame explained worse
        than 99% of them by their own aspect (heavy occlusion: every frame at 60%, about half
        at 30%) may not move the particles to a new place.  Measured (3 seeds, 60%
        occlusion): without this rule the relocalizations there lowered campus's right-place
        rate (right aspect, matched frame within 0.5 m) to 70.6% from 73.9% and office's
        correct aspect to 75.7% from 77.2%.  1 disables.
    direction_floor : ``filter``: the particle-informed transition row sends the belief in a
        training frame forwards along the training path with the share
        ``0.5 (1 + cos(robot's direction of travel - the path's))``, clipped to
        ``[direction_floor, 1 - direction_floor]``, backwards with the rest.  Both directions
        are in the map frame: the compass heading plus the direction of the odometry step
        (:func:`~hierloc.localize.tracker.path_directions`).  Default 0.05; 0.5 gives half
        each, the row before this option, which could not let more than half the belief
        leave an aspect at its boundary.
    particle_hop : ``filter``: probability per step that a particle moves to a co-located frame
        of the same aspect (``ParticleParams.hop_rate``; default 0.1).  The force model
        closes loops only between images "far more alike than any two consecutive images",
        so an aspect's layout can hold two passes through one place apart; the particles on
        the wrong one then stop at its end.
    off_path : ``filter``: ``ParticleParams.off_path`` in frame spacings (default 2.0).
    rotation_evidence : ``filter``, while the heading gate is on: the candidate rotations of
        the query compete by ``log sum_a p'_a exp(-e_a / T)`` (the predicted belief ``p'``,
        the rotation's errors ``e`` in every aspect, one temperature per frame) instead of
        by their least error, and the best rotation inside the gate is a candidate whenever
        the compass's lies outside it.  Default True.  Under heavy occlusion a rotation half a
        turn off sometimes fits some aspect better than the right one fits the right aspect:
        on office at 60% the heading was more than 20 degrees off on 11.5% of the frames,
        and the aspect wrong on 45% of those.  With the evidence: 2.1% of the frames.

        The five options above were measured together on the seed-0 maps, filter, correct
        aspect at 30 / 60% occlusion, mean of 3 seeds, office / outdoor / campus:
        all on 96.5 / 92.5, 97.3 / 96.2, 96.3 / 95.9% (no kidnap flag); all off 95.6 / 89.1
        (11 flags at 60%), 95.8 / 94.0, 96.3 / 93.1% (30 flags).  One off at a time, 60%:
        ``direction_floor=0.5`` 91.2 / 94.6 / 94.6; ``occluded_outlier=None`` 92.8 / 96.2 /
        95.1 (13 flags on campus); ``particle_hop=0`` 92.0 / 95.6 / 95.0; ``off_path=None``
        92.2 / 95.5 / 95.2; ``rotation_evidence=False`` 90.0 / 95.3 / 95.4.  Also moving half of
        the belief along the other passes through a place in the transition row changed
        nothing by more than 0.4 points and was not kept.
    heading_filter : ``filter``: a :class:`~hierloc.bayes.HeadingParams` (default
        ``HeadingParams()``) or None.  While tracking (odometry, and no kidnap flagged for
        ``gate_release`` frames) the compass shift is Kalman-filtered with the odometry turns
        (:class:`~hierloc.bayes.HeadingFilter`): the filter's prediction is the one the
        compass is gated and windowed around, and for a compass shift the filter takes, the
        view is robustly projected into every aspect at the filtered, fractional shift
        (``HeadingParams.subcolumn``) instead of at the compass's rotation; a shift it refuses
        keeps the compass's rotation for the frame (two refusals in a row restart the filter
        there).  The MatchCompass candidates then compete as before, and the winner is what
        the filter is updated with.  None: the prediction is the last measured shift plus the
        turn, as before.  Without odometry or after a flag the filter restarts at every
        measurement (the turn is unknown, or the robot may face anywhere).  Under heavy
        occlusion the compass's error per frame is several columns (mean square 2.9
        columns^2 on office at 60%); the
        heading filter lifted the filter's correct aspect there from 92.6 to 94.3% (means of
        12 seeds; ``evaluation/README.md``, "The filter's heading").
    clean_full_error : ``hierarchy``: for a clean view (its best plain error within the level
        of the training frames', :meth:`~hierloc.localize.localizer._MapModel.is_clean_anywhere`)
        the aspect is the one of least full reconstruction error of the robust coefficients,
        ``mean_i r_i^2`` over all pixels (Štivec et al. Sect. 3.2's
        ``argmin_i ||y - E_{U_i} w^{U_i}(y)||``); other views keep the truncated error, which
        caps what an occluded pixel can cost.  On a clean view the truncation only drops the
        pixels that tell neighbouring aspects apart.  Default True.  Measured on the seed-0 maps
        at 0% occlusion, office / outdoor / campus: 96.2 / 97.8 / 97.5% without, 97.6 / 98.1 /
        97.7% with; at 30% no view is clean, so nothing changes.
    clean_plain : ``hierarchy``: a view clean at the compass's rotation
        (:meth:`~hierloc.localize.localizer._MapModel.is_clean_anywhere`) is localized by
        the plain projection alone: the aspect of least plain (full) reconstruction error,
        the training frame nearest to its plain coefficients there, the confidence from the
        errors of :func:`~hierloc.subspace.robust_fast.plain_project`.  The robust
        projection, which exists for outlying pixels, and the MatchCompass rotations are
        skipped (default True).  Measured at 0% occlusion on the full test runs, 3 seeds
        (``python evaluation/localize_accuracy.py --methods hierarchy --occlusions 0
        --repeats 3``), office / outdoor / campus: correct aspect 98.15 / 99.08 / 97.92% ->
        98.73 / 99.08 / 98.10%, median position error 0.122-0.127 / 0.169 / 0.184 m -> 0.122
        / 0.156 / 0.173 m, 2 to 2.3 times the frames per second; office at 30% (12 seeds)
        95.49 -> 95.57% (a view that passes the test under occlusion changes the random
        stream of the later frames, nothing more).
    error_repeats : ``filter``: a view that is not clean
        (:meth:`~hierloc.localize.localizer._MapModel.is_clean_anywhere`) is robustly
        projected this many times at every rotation it tries, each projection with its own
        random hypotheses; the likelihood, the rotations' evidence and their comparisons use
        the mean of their errors, the coefficients are the first one's
        (:class:`~hierloc.subspace.robust_fast.AveragedProjection`; default 3, 1: one
        projection).  Under heavy occlusion one projection's errors vary with the random
        subsets it drew, and the mean of independent draws is steadier.  Office at 60%
        (``python evaluation/localize_accuracy.py --methods filter --occlusions 0.6 --seed S
        --repeats K``), paired with 1: seeds 0 to 23 +0.54 ± 0.19, 24 to 95 +0.44 ± 0.16
        (2 repeats: +0.09, 4: +0.52 on seeds 0 to 23); 24 seeds elsewhere: office 30 / 45%
        +0.14 / +0.32, office 0% -0.03, outdoor 30 / 60% +0.21 / -0.05, campus 30 / 60% -0.02 /
        +0.60 ± 0.12; no kidnapping reported on any of these runs.
    track_coefficients : ``filter``: while tracking, the previous frame's robust coefficients
        in every aspect are one more hypothesis of every robust projection of the frame
        (``robust_project(init=...)``), next to the random ones (default True).  Consecutive
        views lie 0.1 m apart and their coefficients nearly agree; under heavy occlusion
        none of the 6 random point subsets may be clean, while the last fit still is.
        Office at 60%, means of 96 seeds: 94.61% without, 94.94% with it, 94.97% with the
        ``heading_vote`` too (paired difference +0.35 +- 0.13); outdoor at 60% (48 seeds)
        96.50 -> 96.83%; at 0 / 30 / 45% and on campus the changes stay within 0.1 points
        (``evaluation/README.md``, "Tracking the coefficients").
    heading_vote : ``filter``: frames of the startup heading vote (default 6; 0: off).  The
        first frames add their MatchCompass scores over all rotations along the odometry
        turns (:class:`~hierloc.bayes.HeadingVote`).  From the second frame on, when the
        vote's rotation lies outside the heading gate of the rotation the frame was given and
        outvotes it by more than any one frame could (:meth:`HeadingVote.decisive`), the
        heading the tracker started from is taken as wrong: at the next frame the aspect
        belief, the particles and the teleport posterior start again, at the vote's rotation.
        It repairs a run whose first view gave a heading half a turn off, which the gate then
        holds (office at 60%, seed 39: 141 degrees off, the wrong aspect on seven frames,
        then a recovery reported as a kidnapping on a run without one; with the vote five
        wrong frames and no report).  A first heading that was right, or that the compass
        left by itself, is not touched.  No effect without a heading gate, or without
        MatchCompass (``match_candidates=0``).
    recognize : every method first looks for the query among the map's own training views
        (:meth:`~hierloc.localize.localizer._MapModel.recognize`,
        :class:`~hierloc.localize.align.ViewMatcher`: all rotations against all training
        frames by lower bounds on the image distance from the stored projections and
        residuals; default True).  A view within half the gap from a training frame to its
        nearest other frame is that frame: it is reported as it, at its map heading plus the
        rotation between the two views, in its aspect (a transitional frame: the aspect of the
        nearest labelled frame).  A training panorama turned by any whole number of columns is
        always recognized as itself, also on maps of few, unlike views (a sparse capture, a
        tour, a single aspect of dimension 0), where the compasses, which score rotations
        against models of the images, miss its rotation and a low-dimensional aspect's
        coefficients cannot tell its members apart.  Re-identification of every training
        frame, turned by a random number of columns
        (:func:`hierloc.localize.evaluate.reidentify`: the same frame and the heading within
        one column), 24x96, the ``indoor-0`` / ``outdoor-1`` / ``mixed-2`` tours: 100% by
        every method (off: ``global`` 67 / 78 / 54%, ``global-robust`` 17 / 22 / 13%,
        ``hierarchy`` 67 / 78 / 50%, ``filter`` 67 / 72 / 50%); their sparse captures 100%
        (off: 81 to 96%).  Off, a map's own views go through the methods as any other view
        (the tests of the other options use them so).
    """

    compass_dim: int = 12
    global_candidates: int = 4
    global_templates: int = 128
    align_robust: bool = True
    align_candidates: int = 6
    heading_window: int = 2
    heading_gate: float | None = 6.0
    gate_margin: float = 0.65
    gate_release: int = 5
    match_candidates: int = 2
    match_bins: int = 16
    match_accept: float | None = 0.9
    match_outside_gate: float = 0.6
    projection: ProjectionParams = field(default_factory=ProjectionParams)
    aspect_error: str = "common"
    plain_match: float | None = 0.99
    n_particles: int = 300
    inject_fraction: float = 0.0
    transition_floor: float = 1e-3
    outlier: float = 0.01
    occluded_outlier: float | None = 0.2
    prior_width: float = 1.0
    motion: MotionNoise = field(default_factory=MotionNoise)
    kidnap: KidnapParams = field(default_factory=lambda: KidnapParams(threshold=0.1,
                                                                      patience=3))
    filter_error: str = "inlier"
    temper: bool = True
    implausible: float | None = None
    kidnap_test: str = "posterior"
    kidnap_window: int = 3
    kidnap_level: float = 0.5
    kidnap_confirm: bool = True
    relocalize: float = 1e-3
    relocalize_level: float = 0.5
    relocalize_surprise: float = 0.99
    overlap_reach: float = 2.0
    direction_floor: float = 0.05
    particle_hop: float = 0.1
    off_path: float | None = 2.0
    rotation_evidence: bool = True
    heading_filter: HeadingParams | None = field(default_factory=HeadingParams)
    clean_full_error: bool = True
    heading_vote: int = 6
    track_coefficients: bool = True
    clean_plain: bool = True
    error_repeats: int = 3
    recognize: bool = True

    def __post_init__(self):
        def bad(msg):
            raise HierlocError(f"LocalizeParams: {msg}")

        def is_int(v, lo):
            return not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= lo

        def is_num(v):
            return not isinstance(v, bool) and isinstance(v, (int, float, np.floating,
                                                             np.integer))

        for name, lo in (("compass_dim", 1), ("align_candidates", 1), ("heading_window", 0),
                         ("global_candidates", 0), ("global_templates", 0),
                         ("kidnap_window", 1),
                         ("gate_release", 0), ("n_particles", 1), ("match_candidates", 0),
                         ("error_repeats", 1),
                         ("match_bins", 2), ("heading_vote", 0)):
            if not is_int(getattr(self, name), lo):
                bad(f"{name} must be an integer >= {lo}, got {getattr(self, name)!r}")
        for name in ("align_robust", "kidnap_confirm", "track_coefficients",
                     "clean_full_error", "temper", "rotation_evidence", "clean_plain",
                     "recognize"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                bad(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.heading_gate is not None and not (np.isfinite(self.heading_gate)
                                                  and self.heading_gate >= 0):
            bad(f"heading_gate must be a number of columns >= 0 or None, got "
                f"{self.heading_gate!r}")
        if not 0 <= self.inject_fraction <= 1:
            bad(f"inject_fraction must be in [0, 1], got {self.inject_fraction!r}")
        if not (np.isfinite(self.transition_floor) and self.transition_floor >= 0):
            bad(f"transition_floor must be >= 0, got {self.transition_floor!r}")
        if not 0 <= self.outlier < 1:
            bad(f"outlier must be in [0, 1), got {self.outlier!r}")
        if not (np.isfinite(self.prior_width) and self.prior_width > 0):
            bad(f"prior_width must be > 0, got {self.prior_width!r}")
        if not 0 <= self.match_outside_gate <= 1:
            bad(f"match_outside_gate must be in [0, 1], got {self.match_outside_gate!r}")
        if self.match_accept is not None and not 0 <= self.match_accept <= 1:
            bad(f"match_accept must be in [0, 1] or None, got {self.match_accept!r}")
        if self.plain_match is not None and (not is_num(self.plain_match)
                                             or not 0 <= self.plain_match <= 1):
            bad(f"plain_match must be a quantile in [0, 1] or None, got {self.plain_match!r}")
        if self.aspect_error not in ASPECT_ERRORS:
            bad(f"aspect_error must be one of {', '.join(ASPECT_ERRORS)}, got "
                f"{self.aspect_error!r}")
        if self.filter_error not in ("inlier", "truncated"):
            bad(f"filter_error must be 'inlier' or 'truncated', got {self.filter_error!r}")
        if self.kidnap_test not in KIDNAP_TESTS:
            bad(f"kidnap_test must be one of {', '.join(KIDNAP_TESTS)}, got "
                f"{self.kidnap_test!r}")
        if not is_num(self.direction_floor) or not 0 <= self.direction_floor <= 0.5:
            bad(f"direction_floor must be in [0, 0.5], got {self.direction_floor!r}")
        if not is_num(self.particle_hop) or not 0 <= self.particle_hop <= 1:
            bad(f"particle_hop must be a number in [0, 1], got {self.particle_hop!r}")
        if self.off_path is not None and (
                not is_num(self.off_path) or not (np.isfinite(self.off_path)
                                                  and self.off_path > 0)):
            bad(f"off_path must be a positive number of frame spacings or None, got "
                f"{self.off_path!r}")
        v = self.occluded_outlier
        if v is not None and (not is_num(v) or not 0 <= v < 1):
            bad(f"occluded_outlier must be a probability in [0, 1) or None, got {v!r}")
        for name in ("kidnap_level", "relocalize", "relocalize_level"):
            v = getattr(self, name)
            if not is_num(v) or not (0 < v < 1 if name == "kidnap_level" else 0 <= v < 1):
                rng_txt = "(0, 1)" if name == "kidnap_level" else "[0, 1)"
                bad(f"{name} must be a probability in {rng_txt}, got {v!r}")
        if not is_num(self.relocalize_surprise) or not 0 <= self.relocalize_surprise <= 1:
            bad(f"relocalize_surprise must be in [0, 1], got {self.relocalize_surprise!r}")
        if not is_num(self.overlap_reach) or not (np.isfinite(self.overlap_reach)
                                                  and self.overlap_reach >= 0):
            bad(f"overlap_reach must be a finite number >= 0, got {self.overlap_reach!r}")
        if self.implausible is not None and not 0 < self.implausible <= 1:
            bad(f"implausible must be in (0, 1] or None, got {self.implausible!r}")
        for name, cls in (("projection", ProjectionParams), ("motion", MotionNoise),
                          ("kidnap", KidnapParams)):
            if not isinstance(getattr(self, name), cls):
                bad(f"{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.heading_filter is not None and not isinstance(self.heading_filter, HeadingParams):
            bad(f"heading_filter must be a HeadingParams or None, got "
                f"{type(self.heading_filter).__name__}")
