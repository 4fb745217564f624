"""Everything a localizer derives from a map once: the eigenspaces stacked for the robust
projections, the compasses, the calibrated likelihoods, the clean-view levels and the
recognition of the map's own views (Štivec et al. Sect. 3.2; Jogan et al. Sect. 3.2).

:class:`MapModel` is shared by the methods of :class:`~hierloc.localize.Localizer`, the
projector (:class:`~hierloc.localize.projector.QueryProjector`) and the filter
(:class:`~hierloc.localize.tracker.Tracker`).
"""

from __future__ import annotations

import contextlib

import numpy as np

from hierloc._util import HierlocError
from hierloc.bayes import AppearanceLikelihood, ErrorLikelihood
from hierloc.compass import heading_from_shift, shift_from_heading, wrap_shift
from hierloc.localize.align import MatchCompass, QueryAligner, ViewMatcher, ViewProjections
from hierloc.localize.estimate import Recognized
from hierloc.localize.params import LocalizeParams
from hierloc.subspace.robust import EigenspaceStack, pad_bases
from hierloc.subspace.robust_fast import robust_project

__all__ = ["MapModel", "global_templates"]


def _memo_key(x):
    """What identifies the values of an array while nothing writes to it: its memory and
    layout (every view of the same memory with the same shape and strides holds them), or
    None for anything else."""
    if not isinstance(x, np.ndarray):
        return None
    return (x.__array_interface__["data"][0], x.shape, x.strides, x.dtype.str)


def whole_column_turn(x: np.ndarray, img: np.ndarray) -> int | None:
    """The whole-column rotation ``s`` (0 <= s < W) with ``x == np.roll(img, s, axis=1)``
    (both (H, W)), the first in column order when several fit, or None: the columns of
    ``img`` equal to the first column of ``x`` are the candidates (``roll(img, s)`` starts
    with ``img``'s column ``-s``)."""
    w = img.shape[1]
    for c in np.flatnonzero((img == x[:, :1]).all(axis=0)):
        s = int(-c) % w
        if np.array_equal(x, np.roll(img, s, axis=1)):
            return s
    return None


def global_templates(model, k: int) -> np.ndarray:
    """(min(k, n), H, W) training views for the global MatchCompass of ``global-robust`` and
    ``hierarchy`` (:attr:`~hierloc.localize.projector.QueryProjector.global_matcher`): the
    global eigenspace's reconstructions ``mean + V g_j`` of the training frames j at regular
    steps of capture order, first and last included (``AlignParams.global_templates``)."""
    n = model.g_coeffs.shape[0]
    idx = np.unique(np.linspace(0, n - 1, max(1, min(int(k), n))).round().astype(np.int64))
    rec = model.g_mean.astype(np.float64) + model.g_coeffs[idx] @ \
        model.g_basis.astype(np.float64).T
    return rec.reshape(idx.size, *model.shape)


class MapModel:
    """Everything derived from the map ``hmap`` once for the parameters ``params``."""

    def __init__(self, hmap, params: LocalizeParams):
        self.map = hmap
        # tables other stages derive from the map once, built on first use (the tracker's
        # path and co-location tables, hierloc.localize.tracker.map_tables)
        self.tables: dict = {}
        self._memo: dict | None = None      # what one frame's views are known to be (frame())
        self.shape = tuple(int(v) for v in hmap.image_shape)
        self.D = self.shape[0] * self.shape[1]
        n = int(hmap.frames.size)
        self.n = n
        self.A = hmap.n_aspects
        if self.A < 1:
            raise HierlocError("the map has no visual aspect to localize in")
        self.aof = np.asarray(hmap.aspect_of_frame, dtype=np.int64)
        self.nontrans = np.flatnonzero(self.aof >= 0)
        if self.nontrans.size == 0:
            raise HierlocError("every training frame of the map is transitional")
        pos_of_row = {int(r): i for i, r in enumerate(hmap.frames)}
        # members of every aspect as positions in the map's frame list (capture order)
        self.members_pos = []
        self.local = np.full(n, -1, dtype=np.int64)
        for a, asp in enumerate(hmap.aspects):
            try:
                pos = np.array([pos_of_row[int(r)] for r in asp.members], dtype=np.int64)
            except KeyError as exc:
                raise HierlocError(f"aspect {a} names frame {exc} that is not a training frame "
                                   "of the map") from None
            self.members_pos.append(pos)
            self.local[pos] = np.arange(pos.size)
        # compass
        al = params.align
        self.aligner = QueryAligner(hmap.global_mean, hmap.global_basis, self.shape,
                                    dim=al.compass_dim, robust=al.align_robust,
                                    n_candidates=al.align_candidates)
        # global eigenspace (baselines)
        self.g_mean = np.asarray(hmap.global_mean, dtype=np.float32)
        self.g_basis = np.ascontiguousarray(hmap.global_basis, dtype=np.float32)
        self.g_coeffs = np.asarray(hmap.global_coeffs, dtype=np.float64)
        self.g_sq = np.einsum("ij,ij->i", self.g_coeffs, self.g_coeffs)
        P = self.g_basis.shape[1]
        self.g_stack = EigenspaceStack(self.g_mean[None], self.g_basis[None], np.array([P]))
        # aspects
        B, dims = pad_bases([a.basis for a in hmap.aspects])
        self.stack = EigenspaceStack(np.stack([a.mean for a in hmap.aspects]), B, dims)
        self.dims = dims
        self.matcher = None
        if params.align.match_candidates > 0:
            self.matcher = MatchCompass(self.stack.means.reshape(self.A, *self.shape),
                                        n_bins=params.align.match_bins)
        self.match_level = None     # inlier error level of MatchCompass acceptance
        self.a_coeffs = [np.asarray(a.coeffs, dtype=np.float64).reshape(a.members.size, -1)
                         for a in hmap.aspects]
        self.a_sq = [np.einsum("ij,ij->i", c, c) for c in self.a_coeffs]
        # plain projection for the nearest training projection of clean views: the level of
        # each aspect's members' own plain errors (the map's own_errors) a query must meet
        self.plain_level = None
        if params.plain_match is not None and hmap.own_errors is not None:
            e = np.asarray(hmap.own_errors, dtype=np.float64)
            if e.shape != (n,):
                raise HierlocError(f"map own_errors has shape {e.shape}, expected ({n},)")
            lev = np.full(self.A, -np.inf)
            for a, pos in enumerate(self.members_pos):
                v = e[pos][np.isfinite(e[pos])]
                if v.size:
                    lev[a] = float(np.quantile(v, params.plain_match))
            self.plain_level = lev
            # between aspects: the level of every training frame's error in its aspect, or
            # (transitional frames; NaN in older maps) in the aspect that explains it best
            v = e[np.isfinite(e)]
            self.clean_level = float(np.quantile(v, params.plain_match)) if v.size else -np.inf
            # float64 copies for the plain projections, all aspects at once, stacked
            # (A + A pmax, D) so that plain_errors is one matrix-vector product
            # (||x - m||^2 - ||U^T (x - m)||^2 expanded); a_mean64 (A, D) and a_basis64
            # (A, pmax, D, zero beyond each aspect's dimension) are views of it
            basis = pad_bases([a.basis for a in hmap.aspects], np.float64)[0]
            self._plain_rows = np.concatenate(
                [np.stack([np.asarray(a.mean, dtype=np.float64) for a in hmap.aspects]),
                 basis.transpose(0, 2, 1).reshape(-1, self.D)])
            self.a_mean64 = self._plain_rows[: self.A]
            self.a_basis64 = self._plain_rows[self.A:].reshape(self.A, -1, self.D)
            self._plain_um = np.einsum("apd,ad->ap", self.a_basis64, self.a_mean64)
            self._plain_mm = np.einsum("ad,ad->a", self.a_mean64, self.a_mean64)
        self.layout = [np.asarray(b.positions, dtype=np.float64) for b in hmap.bottom]
        # the nearest training view over all rotations (re-identification of the map's own
        # views, whatever the dimensions of its eigenspaces; LocalizeParams.recognize)
        self.recognize_views = bool(params.recognize)
        self.views = ViewMatcher(self.shape, hmap.global_mean, hmap.global_basis,
                                 self.g_coeffs, [a.mean for a in hmap.aspects],
                                 [a.basis for a in hmap.aspects], self.a_coeffs,
                                 self.members_pos, hmap.own_errors)
        self._train_shift = shift_from_heading(np.asarray(hmap.headings, dtype=np.float64),
                                               self.shape[1])
        # calibrated likelihood of the robust errors (Štivec et al. Sect. 3.2 errors of the
        # training images in every aspect, computed at build time)
        self.lik = None
        if hmap.aspect_errors is not None:
            e = np.asarray(hmap.aspect_errors, dtype=np.float64)
            if e.shape != (n, self.A):
                raise HierlocError(f"map aspect_errors has shape {e.shape}, expected "
                                   f"({n}, {self.A})")
            # rows outside the build's calibration sample are NaN (inf: no inliers)
            nt = self.nontrans[np.isfinite(e[self.nontrans]).all(axis=1)]
            self.lik = ErrorLikelihood.calibrate(e[nt], self.aof[nt],
                                                 outlier=params.filter.outlier,
                                                 prior_width=params.filter.prior_width)
            if al.match_accept is not None and nt.size:
                self.match_level = float(np.quantile(e[nt, self.aof[nt]], al.match_accept))

    # ------------------------------------------------------------------ helpers
    def recognize(self, img: np.ndarray, match=False, compass=None,
                  compass_free: bool = True) -> Recognized | None:
        """The training view the query ``img`` (H, W) is, or None.

        :class:`~hierloc.localize.align.ViewMatcher` finds the rotation and training frame of
        least lower-bound image distance over all rotations and frames; the view is recognized
        when that distance is within half the gap from the frame to its nearest other training
        frame (:attr:`ViewMatch.recognized`) and, unless the view is the training image
        itself (:attr:`ViewMatch.identical`), the compass's rotation lies within a column of
        the recognized one.  A training panorama turned by any whole number of columns is
        recognized as itself, at its training alignment, on any map; a view of a new place,
        or an occluded one, is not, and the methods localize it as before.  The compass
        condition keeps views of new places out: on a map whose eigenspaces hold little of
        its images the bounds are loose, a view of a new place meets some frame at some
        rotation by chance, and only the image itself is certain without the compass.
        ``match``: the view's :meth:`ViewMatcher.recognition` when the caller has it already
        (a ViewMatch or None; the default False: find it).  ``compass``: the compass's
        ``aligner.align(img)`` when the caller has it (else it is computed if needed).
        ``compass_free``: the caller needs that compass anyway (:meth:`recognize_with_compass`)."""
        return self.recognize_with_compass(img, match, compass, compass_free)[0]

    # maps with fewer frames search every rotation for a caller that has no use for the
    # compass (the filter): there the search costs less than the compass does
    NEAR_SEARCH_FRAMES = 2000

    def recognize_with_compass(self, img: np.ndarray, match=False, compass=None,
                               compass_free: bool = True):
        """:meth:`recognize` and the compass's ``aligner.align(img)`` it used (None when it
        needed none: the training image itself, or nothing near the view): ``(Recognized or
        None, compass or None)``.  The search for the match looks only near the compass's
        rotation unless the view is the training image itself
        (:meth:`ViewMatcher.recognition` with ``near``): a match elsewhere is refused
        anyway.  Without ``compass_free`` (a caller with no use for the compass) and on a map
        of fewer than :attr:`NEAR_SEARCH_FRAMES` frames, every rotation is searched and the
        compass asked only to confirm a match; both searches give the same result."""
        if not self.recognize_views:
            return None, compass
        memo = [compass]
        near_search = compass_free or self.n >= self.NEAR_SEARCH_FRAMES

        def near() -> float:
            if memo[0] is None:
                memo[0] = self.aligner.align(img)
            return memo[0][1]
        parts = None
        if match is False:
            parts = self.views.prepare(img)
            vm = self.views.recognition(img, near=near if near_search else None, parts=parts)
        else:
            vm = match
        self.remember_frame(img, parts)
        if vm is None:
            return None, memo[0]
        w = self.shape[1]
        j = vm.frame
        t = float(self._train_shift[j])
        shift = float(wrap_shift(vm.shift + vm.offset + (t - np.round(t)), w))
        aligned = None
        if not vm.identical:
            near()
            al, sh, _ = memo[0]
            if abs(wrap_shift(sh - shift, w)) <= 1.0:
                aligned, shift = al.reshape(-1), float(sh)
        by_compass = aligned is not None
        if not (vm.identical or by_compass):
            # a view that is not the training image itself, at a rotation the compass
            # contradicts: on a map whose eigenspaces hold little of its images the bounds
            # are loose, and a view of a new place meets some frame at some rotation by chance
            return None, memo[0]
        if aligned is None:
            aligned = np.roll(img, vm.shift, axis=1).reshape(-1)
        k = j if self.aof[j] >= 0 else int(self.nontrans[np.argmin(vm.distances[self.nontrans])])
        return Recognized(j, int(self.aof[k]), k, aligned, shift,
                          float(heading_from_shift(shift, w)), vm, by_compass), memo[0]

    def match_member(self, a: int, c: np.ndarray, x: np.ndarray | None, clean: bool,
                     rng=None, projection=None) -> int:
        """The member of aspect ``a`` (local index) nearest to the aligned query ``x`` (D,):
        for a clean view (``clean``) the least lower-bound image distance
        (:meth:`ViewMatcher.member_distances`: the aspect's coefficients and residual norms and
        the global coefficients), otherwise the nearest training projection to the
        coefficients ``c``.  An aspect of dimension 0 has no coefficients to tell its members
        apart; an occluded view is then matched by its robust coefficients in the global
        eigenspace (Štivec et al. Sect. 3.2's bottom level, in the one space every frame has
        coefficients in; ``rng``, ``projection`` for that projection)."""
        if clean and x is not None:
            view = self.view_of(x)
            return int(np.argmin(self.views.member_distances(x, a, view=view)))
        if self.dims[a] == 0 and x is not None and self.g_basis.shape[1] > 0 and \
                self.members_pos[a].size > 1:
            r = robust_project(x, self.g_stack, rng, projection)
            pos = self.members_pos[a]
            k, _ = self.nearest(r.coeffs[0], self.g_coeffs[pos], self.g_sq[pos])
            return k
        k, _ = self.nearest(c, self.a_coeffs[a], self.a_sq[a])
        return k

    def match_coeffs(self, a: int, res, x: np.ndarray | None) -> np.ndarray:
        """Coefficients of the aligned query ``x`` (D,) in aspect ``a`` for the nearest
        training projection: the plain projection when it explains ``x`` as well as the
        aspect explains its own members (``plain_level``, a clean view: every pixel carries
        position information, and the robust coefficients leave out the pixels that carry most
        of it), otherwise the robust ones of ``res``."""
        c = res.coeffs[a, : self.dims[a]]
        if self.plain_level is None or x is None:
            return c
        cp, e = self.plain(a, x)
        return cp if e <= self.plain_level[a] else c

    def plain(self, a: int, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Plain projection of the aligned query ``x`` (D,) into aspect ``a`` and its mean
        squared residual per pixel (needs ``plain_level``)."""
        d = x - self.a_mean64[a]
        cp = self.a_basis64[a, : self.dims[a]] @ d
        return cp, (float(d @ d) - float(cp @ cp)) / self.D

    def plain_errors(self, x: np.ndarray) -> np.ndarray:
        """:meth:`plain`'s mean squared residual per pixel in every aspect at once, (A,)
        (needs ``plain_level``).  Inside :meth:`frame` the errors of a vector already seen,
        or of a whole-column rotation of the frame's image (:meth:`remember_frame`: ``e / D``
        of the recognition's products), are not computed again."""
        seen = self._seen(x)
        if seen is not None and seen[1] is not None:
            return seen[1].copy()
        view = self.view_of(x)
        if view is not None:
            return view.e / self.D
        v64 = np.asarray(x, dtype=np.float64)
        v = self._plain_rows @ v64
        cp = v[self.A:].reshape(self.A, -1) - self._plain_um                # (A, pmax)
        dd = float(v64 @ v64) - 2.0 * v[: self.A] + self._plain_mm         # ||x - m_a||^2
        out = (dd - np.einsum("ap,ap->a", cp, cp)) / self.D
        self._remember(x, errors=out)
        return out

    def plain_errors_many(self, X: np.ndarray) -> np.ndarray:
        """:meth:`plain_errors` of every row of ``X`` (B, D), as one matrix product."""
        X64 = np.asarray(X, dtype=np.float64).reshape(-1, self.D)
        V = X64 @ self._plain_rows.T                                        # (B, A + A pmax)
        cp = V[:, self.A:].reshape(X64.shape[0], self.A, -1) - self._plain_um
        dd = np.einsum("bd,bd->b", X64, X64)[:, None] - 2.0 * V[:, : self.A] + self._plain_mm
        return (dd - np.einsum("bap,bap->ba", cp, cp)) / self.D

    # ------------------------------------------------------------------ one frame's memory
    @contextlib.contextmanager
    def frame(self):
        """The localization of one frame: within it the model remembers what it learns of
        the frame's views (their plain errors; the frame's image and its recognition
        products, :meth:`remember_frame`), since nothing changes them while the frame is
        localized, and forgets it all at the end.  The compass candidates, the filter's
        heading fusion and its report, the member match score the same views."""
        outer = self._memo
        if outer is None:
            self._memo = {}
        try:
            yield
        finally:
            self._memo = outer

    def remember_frame(self, img: np.ndarray, parts, image: int = 0, images: int = 1) -> None:
        """Inside :meth:`frame`: the frame's image ``img`` (H, W) and its projections at
        every rotation (:meth:`ViewMatcher.prepare`; or image ``image`` of the stacked
        parts of ``images`` images, :meth:`ViewMatcher.prepare_many`).  A view of the frame
        that is ``img`` turned by whole columns then has its projections
        (:meth:`view_of`): its plain errors are ``e / D``, its member distances need no
        product with the eigenimages."""
        if self._memo is not None and parts is not None:
            self._memo["frame"] = (np.asarray(img), parts, int(image), int(images))

    def remember_view(self, x: np.ndarray, errors: np.ndarray | None = None,
                      view: ViewProjections | None = None) -> None:
        """Inside :meth:`frame`: ``errors`` are the :meth:`plain_errors` of the aligned view
        ``x`` (D,), e.g. computed for many frames at once (:meth:`plain_errors_many`);
        ``view`` its projections (:meth:`ViewMatcher.view_at`, when the caller knows the
        rotation of the frame's image it is), which :meth:`view_of` then need not find."""
        self._remember(x, errors=errors, view=view)

    def view_of(self, x) -> ViewProjections | None:
        """Inside :meth:`frame`: the projections of ``x`` (D,) when it is the frame's image
        turned by whole columns (:meth:`remember_frame`; the rotation found by comparing
        columns), else None."""
        seen = self._seen(x)
        if seen is not None and seen[2] is not None:
            return seen[2]
        if self._memo is None or "frame" not in self._memo or not isinstance(x, np.ndarray) \
                or x.size != self.D:
            return None
        img, parts, b, B = self._memo["frame"]
        X = x.reshape(self.shape)
        if X.dtype != img.dtype:
            return None
        s = whole_column_turn(X, img)
        if s is None:
            return None
        view = self.views.view_at(parts, s * B + b)
        self._remember(x, view=view)
        return view

    def _seen(self, x):
        """Inside :meth:`frame`: ``[x, plain errors or None, ViewProjections or None]`` known
        for the vector ``x``, or None."""
        if self._memo is None:
            return None
        key = _memo_key(x)
        return None if key is None else self._memo.get(key)

    def _remember(self, x, errors=None, view=None) -> None:
        if self._memo is None:
            return
        key = _memo_key(x)
        if key is None:
            return
        entry = self._memo.setdefault(key, [x, None, None])
        if errors is not None:
            entry[1] = np.array(errors, dtype=np.float64)
        if view is not None:
            entry[2] = view
            if entry[1] is None:
                entry[1] = view.e / self.D

    def is_clean_anywhere(self, x: np.ndarray) -> bool:
        """The best plain error of ``x`` over the aspects is within :attr:`clean_level`, the
        level of the training frames' own errors, transitional frames included (a clean view
        between two aspects is explained like a transitional frame, by neither as well as
        their members)."""
        if self.plain_level is None:
            return False
        return float(self.plain_errors(x).min()) <= self.clean_level

    def is_clean(self, a: int, x: np.ndarray) -> bool:
        """The plain projection explains ``x`` in aspect ``a`` as well as the aspect explains
        its own members (``plain_level``)."""
        return self.plain_level is not None and self.plain(a, x)[1] <= self.plain_level[a]

    def overlap_match(self, a: int, k: int, x: np.ndarray | None,
                      reach: float) -> tuple[int, int] | None:
        """The training frame nearest to a clean query among those co-located with the
        filter's matched frame, across the aspects that overlap there
        (``FilterParams.overlap_reach``).

        ``a``: the filter's aspect, ``k``: its matched frame (position in the map's frame
        list), ``x``: the aligned query (D,).  Distances are between projections into the
        map's global eigenspace (one space for all aspects, so comparable across them, unlike
        the aspects' own coefficients): ``d_j = |g(x) - g_j|``, plain projection ``g(x)``.
        The candidates are the non-transitional frames j with ``|g_j - g_k| <= reach * d_k``
        (co-located with k at the scale of the query's own distance to k; ``reach = 2``
        holds, by the triangle inequality, every frame nearer to the query than k).  Only a
        clean view (:meth:`is_clean` in ``a`` or in the candidate's aspect, or
        :meth:`is_clean_anywhere` for a view between aspects) is re-matched: a
        plain projection is no distance for an occluded view.  Returns ``(aspect, frame
        position)`` of a candidate strictly nearer than k, or None (keep the filter's).
        """
        if reach <= 0 or x is None or self.plain_level is None:
            return None
        g = (x - self.g_mean) @ self.g_basis
        g = g.astype(np.float64)
        gg = float(g @ g)
        dk = float(self.g_sq[k] - 2.0 * (self.g_coeffs[k] @ g) + gg)
        r2 = reach * reach * max(dk, 0.0)
        # only frames near the query or near k can be the answer, found with the
        # recognition's k-d tree over the first global coordinates (a distance there is at
        # most the full one), so no distance is taken for every stored frame: with reach >= 2
        # every frame nearer to the query than k is within reach of k (triangle inequality),
        # so the answer is the query's nearest non-transitional frame when it is nearer than
        # k: it lies within the distance d of the nearest of the query's first-coordinate
        # neighbours (or of k); with a shorter reach, within reach of k
        tree, q, _, _ = self.views._index()
        if tree is None:
            sub = self.nontrans
        else:
            if reach >= 2.0:
                _, nb = tree.query(g[:q], k=min(8, self.n))
                nb = np.atleast_1d(nb)
                nb = nb[(nb < self.n) & (self.aof[np.minimum(nb, self.n - 1)] >= 0)]
                d2n = self.g_sq[nb] - 2.0 * (self.g_coeffs[nb] @ g) + gg
                rad = np.sqrt(max(min(float(d2n.min()) if nb.size else dk, dk), 0.0))
                centre = g[:q]
            else:
                rad, centre = np.sqrt(r2), self.g_coeffs[k, :q]
            sub = np.asarray(tree.query_ball_point(centre, r=rad * (1.0 + 1e-6) + 1e-9),
                             dtype=np.int64)
            sub = np.sort(np.union1d(sub, [k])) if reach >= 2.0 else np.sort(sub)
            sub = sub[self.aof[sub] >= 0]
        near = np.sum((self.g_coeffs[sub] - self.g_coeffs[k]) ** 2, axis=1) <= r2
        cand = sub[near]
        if cand.size == 0:
            return None
        d2 = self.g_sq[cand] - 2.0 * (self.g_coeffs[cand] @ g) + gg
        i = int(np.argmin(d2))
        j = int(cand[i])
        if j == k or not d2[i] < dk:
            return None
        b = int(self.aof[j])
        if not (self.is_clean(a, x) or (b != a and self.is_clean(b, x))
                or self.is_clean_anywhere(x)):
            return None
        return b, j

    def nearest(self, c: np.ndarray, C: np.ndarray, sq: np.ndarray) -> tuple[int, np.ndarray]:
        d2 = sq - 2.0 * (C @ c) + float(c @ c)
        return int(np.argmin(d2)), np.sqrt(np.maximum(d2, 0.0))

    def appearance(self, a: int) -> AppearanceLikelihood:
        c = self.a_coeffs[a]
        if c.shape[0] >= 2 and c.shape[1] >= 1:
            return AppearanceLikelihood.calibrate(c)
        return AppearanceLikelihood(0.0)
