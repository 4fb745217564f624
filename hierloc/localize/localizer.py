"""Localization in the hierarchical map: four methods behind one interface.

Štivec et al., Section 3.2 (Fig. 15-17) compares three ways to localize a momentary view ``y``
(after aligning it to the map's reference heading with the visual compass, Appendix A):

``global``
    one global eigenspace of all training images, of total dimension = the sum of the aspects'
    dimensions; plain projection ``w_y = V^T (y - mean)``; the nearest training projection
    gives the matched frame, its aspect the top-level location (the aspect of the nearest
    non-transitional training projection when the match is transitional).
``global-robust``
    the same eigenspace, robust coefficients (Leonardis & Bischof; Jogan et al. Sect. 3.2), at
    the rotation with the most compatible pixels against one of the global templates,
    training views reconstructed from the same eigenspace (``AlignParams.global_templates``:
    under heavy occlusion the rotation, more than the robust projection, decides this method).
``hierarchy``
    robust projections ``w^{U_i}(y)`` into every aspect's eigenspace (one
    :class:`~hierloc.subspace.robust.EigenspaceStack`), the aspect of least reconstruction
    error ``U = argmin_i ||y - E_{U_i} w^{U_i}(y)||``, then the nearest training projection
    inside that aspect (the bottom level).  The error must be comparable across aspects, and
    each aspect's robust fit has its own compatibility threshold; so the error here is the
    truncated quadratic ``mean_i min(r_i^2, theta^2)`` with ONE threshold for all aspects,
    ``theta = min_a theta_a`` (the threshold of the best-fitting aspect): an occluded or
    unexplained pixel costs ``theta^2`` in every aspect, and the aspect that explains most of
    the image closely wins (the MDL savings ``K1 |C| - K2 xi / theta^2`` of Sect. 3.2 with
    K1 = K2 = 1, up to sign and constants).  A clean view (explained like a training frame,
    ``HierarchyParams.clean_full_error``) is judged by the full error over all pixels instead,
    the formula above: there the truncation only drops the pixels that tell neighbouring
    aspects apart.  A view clean already at the compass's rotation skips the robust
    projection: with no outlying pixels to reject, the least-squares fit over every pixel is the
    estimate (``HierarchyParams.clean_plain``).
``filter``
    the Bayesian tracker (:mod:`hierloc.localize.tracker`): Jogan et al.'s "probabilistic function
    for the momentary positional estimate" from short-range odometry.
``spinning``
    the eigenspace of spinning images (Jogan et al. Sect. 3.1, :mod:`hierloc.localize.spinning`):
    no compass; the query's coefficients against every training view at every rotation, the
    heading from the rotation of the best match; a distance robust to occluded blocks of the
    image for a view that its plain match leaves partly unexplained.  It needs the map's
    ``spinning`` arrays (``hierloc build``).

Before any of them, a query is looked up among the map's own training views
(:meth:`~hierloc.localize.model.MapModel.recognize`, ``LocalizeParams.recognize``): every rotation
of the query against every training frame by lower bounds on the image distance from the projections
and residuals the map stores (:class:`~hierloc.localize.align.ViewMatcher`).  A view within half the
gap from a training frame to its nearest other frame is that frame, reported by every method at its
map heading plus the rotation between the views.  A map's own panorama, turned by any whole number
of columns, is so found again on a sparse capture or a tour too, where the compasses (which score
rotations against the eigenspaces and the aspects' means) miss its rotation, an aspect of low
dimension cannot tell its members apart, and a transitional frame is no member of any aspect.
``hierarchy`` matches a clean view that is not recognized to the member of least lower-bound
distance at its rotation (``LocalizeParams.plain_match``).

:class:`Localizer` is the API planners use: ``step(image, odometry)`` per frame,
``reset()``, and ``run(dataset, ...)`` over a dataset.  The stages live in their own modules:
:mod:`.model` (what is derived from the map once), :mod:`.projector` (compass and robust
projections of a query), :mod:`.tracker` (the filter), :mod:`.estimate` (what is reported).
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, as_generator, one_blas_thread
from hierloc.compass import heading_from_shift, refine_shifts, wrap_shift
from hierloc.localize.align import ViewProjections, deepest_minima
from hierloc.localize.estimate import Estimate, Recognized, check_method, odometry_increments
from hierloc.localize.model import MapModel, whole_column_turn
from hierloc.localize.params import LocalizeParams
from hierloc.localize.projector import QueryProjector, result_errors
from hierloc.localize.tracker import Tracker
from hierloc.subspace.robust_fast import (
    plain_errors_many,
    plain_project,
    robust_project,
    truncated_errors,
)

__all__ = ["Localizer"]


class Localizer:
    """Localize query panoramas in a :class:`~hierloc.hmap.HierarchicalMap`.

    Parameters
    ----------
    map : HierarchicalMap
    method : one of ``global``, ``global-robust``, ``hierarchy``, ``filter``, ``spinning``.
    rng : seed or numpy Generator (robust hypotheses, particles).  With a seed (or None),
        :meth:`reset` restarts the same stream, so two runs give the same result.
    params : :class:`LocalizeParams`.
    illumination : ``none``, ``filtered``, or None / ``model`` (default: what the map records,
        ``hierloc build --illumination``): ``filtered`` divides every view by its light's
        factor, fitted robustly on the filtered view (:mod:`hierloc.localize.illumination`;
        Jogan et al. Sect. 3.2), before the method sees it.

    ``warning`` is None or a message (e.g. the filter running without odometry).
    """

    def __init__(self, map, method: str = "hierarchy", rng=None,
                 params: LocalizeParams | None = None, illumination: str | None = None):
        from hierloc.hmap import HierarchicalMap

        if not isinstance(map, HierarchicalMap):
            raise HierlocError(f"Localizer: expected a HierarchicalMap, got "
                               f"{type(map).__name__}")
        self.method = check_method(method)
        self.params = LocalizeParams() if params is None else params
        if not isinstance(self.params, LocalizeParams):
            raise HierlocError(f"params: expected LocalizeParams, got "
                               f"{type(self.params).__name__}")
        self.map = map
        self.model = MapModel(map, self.params)
        self.projector = QueryProjector(
            self.model, self.params,
            repeats=self.params.filter.error_repeats if self.method == "filter" else 1,
            templates=self.method in ("global-robust", "hierarchy"),
            templates_too=self.method == "hierarchy")
        if self.method == "filter" and self.model.lik is None:
            raise HierlocError("the filter needs the map's aspect_errors (calibration of the "
                               "aspect likelihood); rebuild the map with `hierloc build`")
        self._seed = rng if not isinstance(rng, np.random.Generator) else None
        self._given = rng if isinstance(rng, np.random.Generator) else None
        self.warning: str | None = None
        self._tracker = None
        self._spinning = self._spinning_query() if self.method == "spinning" else None
        from hierloc.localize.illumination import corrector_for

        self._light = corrector_for(map, illumination)
        self.reset()

    @property
    def shape(self) -> tuple[int, int]:
        return self.model.shape

    def reset(self) -> None:
        """Forget the state (the filter's beliefs); restart the random stream of a seed."""
        self.rng = self._given if self._given is not None else as_generator(self._seed)
        # the light's fit draws from its own stream: the method's stays that of a plain run
        self._light_rng = np.random.default_rng(
            [0 if isinstance(self._seed, (type(None), np.random.Generator)) else int(self._seed),
             2803])
        self.warning = None
        # the last view step() localized, after the lighting correction: what the methods saw
        # (a homing robot compares it with its goal, hierloc.evaluate.homing.GoalView)
        self.view: np.ndarray | None = None
        self.projector.rng = self.rng
        self.projector.last_aligned = None
        if self.method == "filter":
            self._tracker = Tracker(self.model, self.params.filter, self.rng, self.projector)

    @property
    def last_aligned(self) -> np.ndarray | None:
        """The last query as aligned to the map's reference heading, a (D,) vector."""
        return self.projector.last_aligned

    # ------------------------------------------------------------------ checks
    def check_image(self, image) -> np.ndarray:
        img = np.asarray(image)
        if img.ndim != 2 or tuple(img.shape) != self.shape:
            raise HierlocError(f"query image has shape {tuple(img.shape)}, the map's panoramas "
                               f"are {self.shape[0]}x{self.shape[1]} (H x W); resize it "
                               "(e.g. read_dataset(..., size=map.image_shape))")
        if not np.issubdtype(img.dtype, np.number) or np.iscomplexobj(img):
            raise HierlocError(f"query image: expected real numbers, got dtype {img.dtype}")
        img = img.astype(np.float32, copy=False)
        if not np.all(np.isfinite(img)):
            raise HierlocError("query image contains NaN or infinite pixels")
        return img

    @staticmethod
    def check_odometry(odometry) -> np.ndarray | None:
        if odometry is None:
            return None
        od = np.asarray(odometry, dtype=np.float64).reshape(-1)
        if od.shape != (3,) or not np.all(np.isfinite(od)):
            raise HierlocError(f"odometry: expected the increment (dx, dy, dtheta) since the "
                               f"last frame in the robot frame, got {odometry!r}")
        return od

    # ------------------------------------------------------------------ one frame
    def step(self, image, odometry=None) -> Estimate:
        """Localize one query panorama ``(H, W)``.

        ``odometry``: the increment ``(dx, dy, dtheta)`` since the previous frame, in the
        robot frame of the previous frame (metres, radians; see :func:`odometry_increments`),
        or None.  Only the filter uses it.
        """
        img = self.check_image(image)
        od = self.check_odometry(odometry)
        if self._light is not None:
            img = self._light.correct(img, self._light_rng)
        self.view = img
        with self.model.frame():
            return self._step(img, od)

    def _step(self, img: np.ndarray, od: np.ndarray | None) -> Estimate:
        if self.method == "filter":
            est = self._tracker.step(img, od)
            if self._tracker.warning is not None:
                self.warning = self._tracker.warning
            return est
        if self.method == "spinning":
            return self._spin(img)
        return self._step_known(img, False)

    def _spinning_query(self):
        """The map's eigenspace of spinning images, ready for queries."""
        from hierloc.localize.spinning import SpinningModel, SpinningQuery

        sm = SpinningModel.from_arrays(self.map.spinning or {}, self.map.image_shape,
                                       int(self.map.frames.size))
        if sm is None:
            raise HierlocError("this map has no eigenspace of spinning images (an online map, "
                               "or one built before maps stored it); rebuild it with `hierloc "
                               "build` to use --method spinning")
        return SpinningQuery(sm)

    def _spin(self, img: np.ndarray) -> Estimate:
        """``spinning``'s estimate (:class:`~hierloc.localize.spinning.SpinningQuery`): the
        nearest training view over all rotations, its aspect (the nearest non-transitional
        view's for a transitional one) and layout position, the heading from the rotation;
        confidence ``1 - d1 / d2`` as ``global``'s."""
        m = self.model
        j, shift, d, _ = self._spinning.localize(img)
        self.projector.last_aligned = np.roll(img, int(round(shift)), axis=1).reshape(-1)
        nt = m.nontrans
        k = j if m.aof[j] >= 0 else int(nt[np.argmin(d[nt])])
        a = int(m.aof[k])
        other = m.aof != a
        d1, d2 = float(np.sqrt(d[j])), float(np.sqrt(d[other].min())) if other.any() else np.inf
        conf = 1.0 - d1 / d2 if np.isfinite(d2) and d2 > 0 else 1.0
        return Estimate(a, None, int(m.map.frames[j]),
                        float(heading_from_shift(shift, self.shape[1])),
                        m.layout[a][m.local[k]].copy(), False, float(np.clip(conf, 0.0, 1.0)))

    def _global_robust(self, img: np.ndarray) -> tuple[np.ndarray, float]:
        """Robust coefficients in the global eigenspace and the heading.

        The rotation: with ``global_templates`` (the default), the one at which the query has
        the most compatible pixels with one of the global templates, the global eigenspace's
        reconstructions of spread training frames (:func:`global_templates`,
        :class:`~hierloc.localize.align.MatchCompass`; the ``K1 |C|`` term of Jogan et al.'s MDL
        savings with a training view as the model), to a fraction of a column by a parabola
        through the neighbouring scores.  An occluded pixel there simply does not count,
        where in a least-squares fit it pulls the coefficients.  Without templates: the
        compass's rotation and the ``global_candidates`` deepest local minima of its trimmed
        score are robustly projected, and the one whose recognized training view explains
        the query best wins (the truncated error, one common threshold, of the query against
        ``mean + V g_j``, the reconstruction of its nearest training projection j; Štivec et al.
        Appendix A: the rotation of least reconstruction error).  Then the robust projection
        at that rotation."""
        m = self.model
        w = self.shape[1]
        gm = self.projector.global_matcher
        if gm is not None:
            best = gm.best_scores(img)                # (W,) compatible pixels
            s = int(np.argmax(best))
            off = float(refine_shifts(-best, s)[0])                      # a maximum: negated
            r = robust_project(np.roll(img, s, axis=1).reshape(-1), m.g_stack, self.rng,
                               self.params.projection)
            return r.coeffs[0], float(heading_from_shift(wrap_shift(s + off, w), w))
        _, shift, heading = m.aligner.align(img)
        base = int(round(shift)) % w
        sc, _ = m.aligner.robust_scores(img, np.arange(w))
        cand = [base] + [int(c) for c in deepest_minima(sc, self.params.align.global_candidates)
                         if int(c) != base]
        xs = [np.roll(img, c, axis=1).reshape(-1) for c in cand]
        results = [robust_project(x, m.g_stack, self.rng, self.params.projection) for x in xs]
        theta = float(min(float(r.thetas[0]) for r in results))
        err = []
        for x, r in zip(xs, results, strict=True):
            j, _ = m.nearest(r.coeffs[0], m.g_coeffs, m.g_sq)
            rec = m.g_mean + m.g_basis @ m.g_coeffs[j].astype(np.float32)
            err.append(float(truncated_errors((x.astype(np.float32) - rec)[None], theta)[0]))
        k = int(np.argmin(err))
        if k == 0:
            return results[0].coeffs[0], heading
        return results[k].coeffs[0], float(heading_from_shift(cand[k], w))

    def _recognized(self, rec: Recognized) -> Estimate:
        """The estimate of a recognized view (:meth:`MapModel.recognize
        <hierloc.localize.model.MapModel.recognize>`): the matched frame is the recognized one and
        the heading its map heading plus the turn, whatever the method, in the frame's aspect
        (:attr:`Recognized.aspect`) at the layout position of :attr:`Recognized.member`.  The
        confidence is the method's: ``hierarchy`` from the plain projection's errors, ``global*``
        from the global coefficients' distances."""
        m = self.model
        x = rec.aligned
        self.projector.last_aligned = x
        if self.method == "hierarchy":
            res = plain_project(x, m.stack, self.params.projection)
            return self._hierarchy_estimate(rec.aspect, None, result_errors(res),
                                            rec.heading, frame=rec)
        c = ((x.astype(np.float32) - m.g_mean) @ m.g_basis).astype(np.float64)
        return self._global(c, rec.heading, frame=rec)

    def _global(self, c: np.ndarray, heading: float, frame: Recognized | None = None
                ) -> Estimate:
        """``global*``'s estimate from the global coefficients ``c``: the nearest training
        projection and its aspect, or the recognized view ``frame``'s."""
        m = self.model
        k, d = m.nearest(c, m.g_coeffs, m.g_sq)
        if frame is not None:
            k = frame.frame
        nt = m.nontrans
        j = k if m.aof[k] >= 0 else int(nt[np.argmin(d[nt])])
        if frame is not None:
            j = frame.member
        a = int(m.aof[j])
        other = m.aof != a
        d2 = float(d[other].min()) if other.any() else np.inf
        conf = 1.0 - float(d[k]) / d2 if np.isfinite(d2) and d2 > 0 else 1.0
        pos = m.layout[a][m.local[j]]
        return Estimate(a, None, int(m.map.frames[k]), heading, pos.copy(), False,
                        float(np.clip(conf, 0.0, 1.0)))

    def _hierarchy(self, img: np.ndarray, compass=None, plain=None) -> Estimate:
        """``hierarchy``'s estimate of ``img`` (the module docstring) given the compass's
        ``aligner.align(img)`` if known; ``plain``: ``(aspect, coefficients, errors, (member,
        confidence) or None)`` of the clean branch for that compass's view, computed for many
        frames at once (:meth:`_clean_plain_many`)."""
        m = self.model
        if self.params.hierarchy.clean_plain:
            compass = m.aligner.align(img) if compass is None else compass
            x = compass[0].reshape(-1)
            if plain is not None:
                self.projector.last_aligned = x
                return self._hierarchy_estimate(plain[0], plain[1], plain[2], compass[2],
                                                x=x, clean=True, known=plain[3])
            if m.is_clean_anywhere(x):
                # a clean view at the compass's rotation: the plain projection and its full
                # reconstruction error, no robust projection (HierarchyParams.clean_plain)
                self.projector.last_aligned = x
                res = plain_project(x, m.stack, self.params.projection)
                a = self._least_full_error(res)
                return self._hierarchy_estimate(a, res.coeffs[a, : m.dims[a]],
                                                result_errors(res), compass[2], x=x,
                                                clean=True)
        _, heading, res, err = self.projector.align_and_project(img, compass=compass)
        a = int(np.argmin(err))
        x = self.last_aligned
        if self.params.hierarchy.clean_full_error and m.is_clean_anywhere(x):
            a = self._least_full_error(res)
        return self._hierarchy_estimate(a, m.match_coeffs(a, res, x), err, heading, x=x,
                                        clean=m.is_clean(a, x))

    @staticmethod
    def _least_full_error(res) -> int:
        """The aspect of least full reconstruction error ``sum_i r_i^2`` over all pixels
        (Štivec et al. Sect. 3.2's ``argmin_i ||y - E_{U_i} w^{U_i}(y)||``), for a clean view."""
        r = res.residual
        return int(np.argmin(np.einsum("ad,ad->a", r, r, dtype=np.float64)))

    def _hierarchy_estimate(self, a: int, c: np.ndarray | None, err: np.ndarray,
                            heading: float, frame: Recognized | None = None,
                            x: np.ndarray | None = None, clean: bool = False,
                            known: tuple | None = None) -> Estimate:
        """``hierarchy``'s estimate: aspect ``a``, the member nearest to the aligned view ``x``
        (:meth:`MapModel.match_member <hierloc.localize.model.MapModel.match_member>`: by the
        lower-bound image distance for a ``clean`` view, else by the coefficients ``c``), the
        confidence from the errors ``err`` (A,).
        With a recognized view ``frame``: that training frame, at the layout position of
        :attr:`Recognized.member`.  ``known``: ``(member, confidence)`` when computed already
        (many frames at once, :meth:`_clean_plain_many`)."""
        m = self.model
        if known is not None:
            loc, conf = known
            matched = int(m.map.aspects[a].members[loc])
        else:
            if frame is None:
                loc = m.match_member(a, c, x, clean, self.rng, self.params.projection)
                matched = int(m.map.aspects[a].members[loc])
            else:
                loc = int(m.local[frame.member])
                matched = int(m.map.frames[frame.frame])
            conf = self._confidences(a, err)
        return Estimate(a, None, matched, heading, m.layout[a][loc].copy(), False,
                        float(np.clip(conf, 0.0, 1.0)))

    def _confidences(self, a, err: np.ndarray):
        """``hierarchy``'s confidence in aspect ``a`` from the errors ``err`` (A,) (or of many
        frames, ``a`` (F,), ``err`` (F, A)): the calibrated likelihood's posterior share
        ``p_a / sum_b p_b`` with ``p = exp(ll - max ll)``, or without calibration
        ``1 - e_(1) / e_(2)`` of the two least errors (1 if the second is 0 or missing)."""
        m = self.model
        one = np.ndim(err) == 1
        err = np.atleast_2d(err)
        a = np.atleast_1d(a)
        i = np.arange(err.shape[0])
        if m.lik is not None:
            ll = m.lik.log_likelihood(err)
            p = np.exp(ll - ll.max(axis=1, keepdims=True))
            conf = p[i, a] / p.sum(axis=1)
        elif err.shape[1] > 1:
            s = np.sort(err, axis=1)
            conf = np.ones(err.shape[0])
            ok = s[:, 1] > 0
            conf[ok] = 1.0 - s[ok, 0] / s[ok, 1]
        else:
            conf = np.ones(err.shape[0])
        return float(conf[0]) if one else conf

    # ------------------------------------------------------------------ a dataset
    def run(self, dataset, limit: int | None = None, progress: bool = False,
            perturb=None, batch: bool = False) -> list[Estimate]:
        """Localize every frame of ``dataset`` (a :class:`hierloc.data.Dataset` with images) in
        order, after :meth:`reset`.

        Odometry increments come from the dataset's odom_* columns (none: the filter runs on
        appearance alone and sets ``warning``).  ``limit``: only the first frames.
        ``perturb``: None, or a function ``(frame index, image) -> image`` applied to every
        query before it is localized (the evaluation's occlusion or lighting,
        :mod:`hierloc.evaluate.perturb`).  ``batch`` (``hierarchy`` and ``global*``, whose
        frames do not depend on each other): blocks of :attr:`BATCH` frames are localized
        together: the compass's FFT residuals of the block at once
        (:meth:`~hierloc.localize.align.QueryAligner.align_many`), the projections of every
        rotation of every frame as one product per column frequency and the recognition of
        the map's own views for all of them
        (:meth:`~hierloc.localize.align.ViewMatcher.recognition_many`), each frame's plain
        errors and member distances from those products, and ``hierarchy``'s clean branch
        for every clean frame of the block (:meth:`_clean_plain_many`); then every frame as
        :meth:`step` does, in order (the random streams are drawn in the same order), with
        the same estimates (to rounding: sums of products taken in another order).  The
        filter and ``spinning`` ignore it.
        """
        if getattr(dataset, "images", None) is None:
            raise HierlocError("run: the dataset has no images loaded")
        imgs = dataset.images
        if imgs.ndim != 3 or tuple(imgs.shape[1:]) != self.shape:
            raise HierlocError(f"run: the dataset's panoramas are {tuple(imgs.shape[1:])}, the "
                               f"map's are {self.shape}; read it with size={self.shape}")
        if perturb is not None and not callable(perturb):
            raise HierlocError(f"run: perturb must be a function (k, image) -> image or None, "
                               f"got {type(perturb).__name__}")
        n = len(imgs)
        if limit is not None:
            if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
                raise HierlocError(f"limit: expected a positive number of frames, got {limit!r}")
            n = min(n, int(limit))
        inc = None if dataset.odometry is None else odometry_increments(dataset.odometry)
        self.reset()
        out = []
        it = range(n)
        if progress:
            it = tqdm(it, desc=f"localize ({self.method})", unit="frame", leave=False)
        with one_blas_thread():
            if batch and self.method not in ("filter", "spinning"):
                return self._run_batch(imgs, list(it), perturb)
            for k in it:
                img = imgs[k] if perturb is None else perturb(k, imgs[k])
                out.append(self.step(img, None if inc is None or k == 0 else inc[k]))
        return out

    def run_batch(self, dataset, limit: int | None = None, progress: bool = False,
                  perturb=None) -> list[Estimate]:
        """:meth:`run` with ``batch=True``."""
        return self.run(dataset, limit, progress, perturb, batch=True)

    BATCH = 256   # frames localized together by run(batch=True)

    def _run_batch(self, imgs, frames: list, perturb) -> list[Estimate]:
        m = self.model
        out: list[Estimate] = []
        for a in range(0, len(frames), self.BATCH):
            block = frames[a:a + self.BATCH]
            q = [self.check_image(imgs[k] if perturb is None else perturb(k, imgs[k]))
                 for k in block]
            if self._light is not None:        # in frame order, as step() draws them
                q = [self._light.correct(img, self._light_rng) for img in q]
            Q = np.stack(q)
            # every frame's compass (the FFT residuals at once), which the recognition away
            # from the training images and the methods need; no random numbers are drawn
            compasses = m.aligner.align_many(Q)
            prep = m.views.prepare_many(Q) if m.recognize_views else None
            recs = [None] * len(q) if prep is None else \
                m.views.recognition_many(Q, near=[c[1] for c in compasses], prepared=prep)
            pe = None
            if prep is None and m.plain_level is not None:
                pe = m.plain_errors_many(np.stack([c[0].reshape(-1) for c in compasses]))
            rows = views = None
            if prep is not None:
                rows = self._compass_rows(Q, compasses)
                views = m.views.take(prep[0], rows)            # the compass views'
            plain = self._clean_plain_many(compasses, views, pe)
            for b, (img, vm) in enumerate(zip(q, recs, strict=True)):
                with m.frame():
                    # what the batch knows of the frame: its projections at every
                    # rotation (the recognition's products) and which of them is its
                    # compass view, or its compass view's plain errors
                    if prep is not None:
                        m.remember_frame(img, prep[0], b, len(q))
                        m.remember_view(compasses[b][0].reshape(-1), view=ViewProjections(
                            views[0][b], [c[b] for c in views[1]], views[2][b]))
                    elif pe is not None:
                        m.remember_view(compasses[b][0].reshape(-1), errors=pe[b])
                    out.append(self._step_known(img, vm, compasses[b], plain.get(b)))
        return out

    def _compass_rows(self, Q: np.ndarray, compasses: list) -> np.ndarray:
        """(B,) the row of every frame's compass view ``roll(Q[b], s)`` among the rotations
        of the block's stacked projections (:meth:`~hierloc.localize.align.ViewMatcher.
        prepare_many`: row ``s B + b``), ``s`` found on the images as
        :meth:`MapModel.view_of <hierloc.localize.model.MapModel.view_of>` finds it
        (:func:`~hierloc.localize.model.whole_column_turn`)."""
        B = len(Q)
        s = np.array([whole_column_turn(al, img) or 0
                      for img, (al, _, _) in zip(Q, compasses, strict=True)], dtype=np.int64)
        return s * B + np.arange(B)

    def _clean_plain_many(self, compasses: list, views, pe) -> dict:
        """``hierarchy``'s clean branch (``HierarchyParams.clean_plain``) for every frame of a
        block whose compass view is clean (:meth:`MapModel.is_clean_anywhere
        <hierloc.localize.model.MapModel.is_clean_anywhere>`), all at once: the plain
        projections into every aspect, their thresholds and common-inlier errors
        (:func:`~hierloc.subspace.robust_fast.plain_errors_many`), the aspect of least full
        error ``||x - m_a||^2 - ||c_a||^2`` (orthonormal bases) and the confidence there
        (:meth:`_confidences`), from the coefficients and residual norms of the compass views
        (``views``, ``(g, cs, e, cat)`` of :meth:`~hierloc.localize.align.ViewMatcher.take`
        at their rows of the recognition's FFT products) or from the compass views' plain
        errors ``pe``; with ``views`` the member of least lower-bound distance too
        (:meth:`~hierloc.localize.align.ViewMatcher.member_match_many`).  Returns ``{frame in
        block: (aspect, coefficients there, errors (A,), (member, confidence) or None)}``,
        what :meth:`_hierarchy` computes for such a frame (to the rounding of the products
        taken in another order)."""
        m = self.model
        if self.method != "hierarchy" or not self.params.hierarchy.clean_plain or \
                m.plain_level is None or (views is None and pe is None):
            return {}
        X = np.stack([c[0].reshape(-1) for c in compasses])
        full = views[2] if views is not None else pe * m.D                 # (B, A)
        sel = np.flatnonzero(full.min(axis=1) / m.D <= m.clean_level)
        if sel.size == 0:
            return {}
        coeffs = None
        if views is not None:
            off = m.views._off
            coeffs = np.zeros((sel.size, m.A, m.stack.pmax))
            for a in range(m.A):
                coeffs[:, a, : m.dims[a]] = views[3][sel, off[a]: off[a + 1]]
        c, _, err = plain_errors_many(X[sel], m.stack, self.params.projection, coeffs)
        a = np.argmin(full[sel], axis=1)
        known = [None] * sel.size
        if views is not None:
            loc = m.views.member_match_many(views[0][sel], [v[sel] for v in views[1]],
                                            views[2][sel], a)
            known = list(zip(loc.tolist(), self._confidences(a, err).tolist(), strict=True))
        return {int(b): (int(a[i]), c[i, a[i], : m.dims[a[i]]], err[i], known[i])
                for i, b in enumerate(sel)}

    def _step_known(self, img: np.ndarray, vm, compass=None, plain=None) -> Estimate:
        """:meth:`step` of ``hierarchy`` / ``global*`` with the view's recognition ``vm``
        already found (False: find it) and the compass's ``aligner.align(img)`` if known:
        the compass the recognition needed serves the method too.  ``plain``: what
        ``hierarchy``'s clean branch computes for that compass's view, if known
        (:meth:`_clean_plain_many`)."""
        m = self.model
        rec, compass = m.recognize_with_compass(img, match=vm, compass=compass)
        if rec is not None:
            return self._recognized(rec)
        if self.method == "hierarchy":
            return self._hierarchy(img, compass, plain)
        if self.method == "global":
            aligned, _, heading = m.aligner.align(img) if compass is None else compass
            x = aligned.reshape(-1)
            c = ((x - m.g_mean) @ m.g_basis).astype(np.float64)
        else:
            c, heading = self._global_robust(img)
        return self._global(c, heading)
