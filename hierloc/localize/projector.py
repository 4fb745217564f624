"""The query projector: the visual compass of a query and its robust projections into every
aspect, jointly over the candidate rotations (Štivec et al. Appendix A and Sect. 3.2; Jogan et
al. Sect. 3.2).

:class:`QueryProjector` is what ``hierarchy`` and the filter (:mod:`hierloc.localize.tracker`)
share: :meth:`~QueryProjector.align_and_project` returns the winning rotation, the projection
result and the errors the aspects are compared by, and keeps the winning aligned view in
:attr:`~QueryProjector.last_aligned`.  The aspects are compared by the mean squared residual
over the pixels that are inliers in every aspect
(:func:`~hierloc.subspace.robust_fast.common_inlier_errors`): each aspect's robust fit has its
own compatibility threshold, and only pixels that every aspect accepts are comparable.
"""

from __future__ import annotations

import functools

import numpy as np

from hierloc.compass import heading_from_shift, wrap_shift
from hierloc.localize.align import MatchCompass, roll_columns
from hierloc.localize.model import MapModel, global_templates
from hierloc.localize.params import LocalizeParams
from hierloc.subspace.robust_fast import (
    AveragedProjection,
    common_inlier_errors,
    robust_project,
)

__all__ = ["QueryProjector", "result_errors"]


def result_errors(res) -> np.ndarray:
    """The errors (A,) of a projection result that the aspects are compared by: the mean
    squared residual over the pixels that are inliers in every aspect
    (:func:`~hierloc.subspace.robust_fast.common_inlier_errors`)."""
    return common_inlier_errors(res.residual, res.thetas)


class QueryProjector:
    """Compass and robust projections of queries into a :class:`MapModel`'s aspects.

    model, params : the map model and the :class:`LocalizeParams`.
    repeats : robust projections averaged for a view that is not clean (the filter's
        ``FilterParams.error_repeats``; 1 for ``hierarchy``).
    templates : build the global MatchCompass (``AlignParams.global_templates``) for
        ``global-robust`` and ``hierarchy``.
    templates_too : ``hierarchy``: a view that is not clean at the compass's rotation also
        tries the rotation of most compatible pixels against a global template.
    ``rng`` (a numpy Generator) is set by the owner before use and may be replaced on reset.
    """

    def __init__(self, model: MapModel, params: LocalizeParams, repeats: int = 1,
                 templates: bool = False, templates_too: bool = False):
        self.m = model
        self.params = params
        self.repeats = int(repeats)
        self.templates = bool(templates)
        self.templates_too = bool(templates_too)
        self.rng = None
        self.last_aligned: np.ndarray | None = None

    @functools.cached_property
    def global_matcher(self) -> MatchCompass | None:
        """The MatchCompass over the global templates (``AlignParams.global_templates``),
        built on first use (about 0.2 s and 38 MB for 128 templates, single precision); None
        when not asked for or without templates."""
        k = self.params.align.global_templates
        if not self.templates or k < 1:
            return None
        return MatchCompass(global_templates(self.m, k), n_bins=self.params.align.match_bins,
                            single=True)

    def aspect_errors(self, x: np.ndarray, init=None):
        """Robust projection of an aligned image vector into every aspect and its errors
        (:func:`result_errors`): ``(ProjectionResult, errors (A,))``.  ``init``: extra
        hypotheses' coefficients (:func:`~hierloc.subspace.robust_fast.robust_project`).  A
        view that is not clean is projected ``repeats`` times
        (:class:`~hierloc.subspace.robust_fast.AveragedProjection`)."""
        m = self.m
        res = robust_project(x, m.stack, self.rng, self.params.projection, init)
        k = self.repeats
        if k <= 1 or m.is_clean_anywhere(x):
            return res, result_errors(res)
        # the filter, an occluded view: k independent projections, their errors averaged
        # (FilterParams.error_repeats)
        more = [res] + [robust_project(x, m.stack, self.rng, self.params.projection, init)
                        for _ in range(k - 1)]
        err = np.mean([result_errors(r) for r in more], axis=0)
        return AveragedProjection.of(more), err

    def align_and_project(self, img: np.ndarray, predicted=None, window: int = 0, gate=None,
                          gate_margin: float = 0.0, select=None, fuse=None,
                          subcolumn: bool = False, init=None, compass=None,
                          fixed: bool = False):
        """Compass, then robust projection into every aspect, jointly over the rotations.

        The compass's rotation (:class:`QueryAligner`, with the filter's prediction and gate)
        and the ``match_candidates`` rotations of :class:`MatchCompass` are each robustly
        projected into every aspect; the rotation whose best aspect has the least error wins
        (Štivec et al. Appendix A: the rotation of least reconstruction error; Sect. 3.2: the
        aspect of least robust error).  A compass rotation whose best aspect explains the view
        as well as the training images are explained (``match_accept``) is kept as it is; a
        candidate outside the filter's heading gate has to be clearly better
        (``match_outside_gate``).

        ``select`` (the filter): a function ``(ProjectionResult, errors) -> score`` (higher is
        better, e.g. the evidence of the rotation under the predicted aspect belief).  The
        rotations then compete by it instead of by their least error, and when the compass's
        rotation lies outside the gate the best rotation inside it competes too.
        ``fuse`` (the filter's heading filter): a function ``(compass shift, aligned vector) ->
        shift or None``; a shift it returns replaces the compass's as the first candidate, the
        view rotated there (by a fraction of a column too with ``subcolumn``, see
        :func:`~hierloc.localize.align.roll_columns`).
        ``init`` (the filter, while tracking): the previous frame's robust coefficients in
        every aspect, one more hypothesis of every rotation's robust projection.
        ``compass``: the compass's ``(aligned, shift, heading)`` for this image and these
        arguments if the caller already has it.  ``fixed``: that rotation is final (a
        recognized view, :meth:`_MapModel.recognize`): no other rotation competes.
        Returns ``(shift, heading, ProjectionResult, errors)``; the winning rotation of the
        query, as a (D,) vector, is kept in ``last_aligned``.
        """
        m = self.m
        w = m.shape[1]
        aligned, shift, heading = m.aligner.align(img, predicted, window, gate, gate_margin) \
            if compass is None else compass
        base = int(round(shift)) % w
        x = aligned.reshape(-1)
        if fuse is not None:
            h = fuse(shift, x)
            if h is not None:
                x = roll_columns(img, h, subcolumn).reshape(-1)
                shift, heading = float(h), float(heading_from_shift(h, w))
        res, err = self.aspect_errors(x, init)
        cands = [(shift, heading, res, err, x)]
        if fixed:
            self.last_aligned = x
            return shift, heading, res, err
        if select is not None and gate is not None and predicted is not None and \
                abs(wrap_shift(shift - float(predicted), w)) > gate:
            a2, s2, h2 = m.aligner.align(img, predicted, window, gate, 0.0)
            r2, e2 = self.aspect_errors(a2.reshape(-1), init)
            cands.append((s2, h2, r2, e2, a2.reshape(-1)))
        accepted = m.matcher is None or (
            m.match_level is not None and
            float(np.min(res.inlier_errors)) <= m.match_level)
        if not accepted:
            best = float(np.min(err))
            more = list(m.matcher.candidates(img, self.params.align.match_candidates))
            if self.templates_too and not m.is_clean_anywhere(x) and \
                    self.global_matcher is not None:
                # hierarchy, a view not explained like a training frame at the compass's
                # rotation: also the rotation of most compatible pixels against a global
                # template (AlignParams.global_templates); the view is tested before the
                # templates are asked for, so that clean views never build them
                g = int(np.argmax(self.global_matcher.best_scores(img)))
                more = [g] + [c for c in more if int(c) != g]
            for c in more:
                c = int(c)
                if min((c - base) % w, (base - c) % w) <= 1:
                    continue
                need = 1.0
                if gate is not None and predicted is not None:
                    d = abs(wrap_shift(c - float(predicted), w))
                    if d > gate:
                        need = self.params.filter.heading.match_outside_gate
                        if need <= 0:
                            continue
                x2 = np.roll(img, c, axis=1).reshape(-1)
                r2, e2 = self.aspect_errors(x2, init)
                if select is not None:
                    if need >= 1.0 or float(np.min(e2)) < best * need:
                        cands.append((float(c), float(heading_from_shift(c, w)), r2, e2, x2))
                elif float(np.min(e2)) < best * need:
                    best = float(np.min(e2))
                    cands.append((float(c), float(heading_from_shift(c, w)), r2, e2, x2))
        if select is None:
            win = cands[-1]
        else:
            win = cands[int(np.argmax([select(c[2], c[3]) for c in cands]))] \
                if len(cands) > 1 else cands[0]
        shift, heading, res, err, self.last_aligned = win
        return shift, heading, res, err
