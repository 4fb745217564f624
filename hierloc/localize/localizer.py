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
    training views reconstructed from the same eigenspace (``Localizer._global_robust``:
    under heavy occlusion the compass, not the robust projection, broke this method first).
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
    ``LocalizeParams.clean_full_error``) is judged by the full error over all pixels instead,
    the formula above: there the truncation only drops the pixels that tell neighbouring
    aspects apart.  A view clean already at the compass's rotation skips the robust
    projection: with no outlying pixels to reject, the least-squares fit over every pixel is the
    estimate (``LocalizeParams.clean_plain``).
``filter``
    the Bayesian tracker (:mod:`hierloc.localize.tracker`): Jogan et al.'s "probabilistic function
    for the momentary positional estimate" from short-range odometry.

Before any of them, a query is looked up among the map's own training views
(:meth:`_MapModel.recognize`, ``LocalizeParams.recognize``): every rotation of the query
against every training frame by lower bounds on the image distance from the projections and
residuals the map stores (:class:`~hierloc.localize.align.ViewMatcher`).  A view within half the
gap from a training frame to its nearest other frame is that frame, reported by every method
at its map heading plus the rotation between the views.  A map's own panorama, turned by any
whole number of columns, is so found again on a sparse capture or a tour too, where the
compasses (which score rotations against the eigenspaces and the aspects' means) miss its
rotation, an aspect of low dimension cannot tell its members apart, and a transitional frame
is no member of any aspect.  ``hierarchy`` matches a clean view that is not recognized to the
member of least lower-bound distance at its rotation (``LocalizeParams.plain_match``).

:class:`Localizer` is the API planners use: ``step(image, odometry)`` per frame,
``reset()``, and ``run(dataset, ...)`` over a dataset.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, as_generator, one_blas_thread
from hierloc.bayes import AppearanceLikelihood, ErrorLikelihood
from hierloc.compass import heading_from_shift, refine_shifts, shift_from_heading, wrap_shift
from hierloc.localize.align import (
    MatchCompass,
    QueryAligner,
    ViewMatch,
    ViewMatcher,
    deepest_minima,
    roll_columns,
)
from hierloc.localize.params import FILLS, METHODS, LocalizeParams
from hierloc.subspace.robust import EigenspaceStack, pad_bases
from hierloc.subspace.robust_fast import (
    AveragedProjection,
    common_inlier_errors,
    plain_project,
    robust_project,
    truncated_errors,
)

__all__ = ["Estimate", "Localizer", "Recognized", "odometry_increments", "check_method",
           "check_occlusion", "check_fill"]


@dataclass(frozen=True, eq=False)
class Estimate:
    """One frame's localization.

    aspect : the visual aspect (top level).
    aspect_posterior : (A,) belief over aspects (``filter``), else None.
    matched_frame : the matched training frame (a row of the map's dataset, frames.csv).
    heading : the robot's heading in the map's reference frame (radians, compass).
    position : (2,) position in the aspect's bottom-level layout (layout units).
    kidnapped : the tracker reports a kidnapping at this frame (``filter``; by default one
        frame after it became probable, once the next frame confirmed it:
        ``LocalizeParams.kidnap_confirm``); always False for the other methods.
    confidence : in [0, 1]; ``filter``: posterior of the reported aspect; ``hierarchy``: the
        calibrated aspect likelihood normalized over aspects (uniform prior); ``global*``:
        ``1 - d1 / d2``, d1 the distance to the matched training projection, d2 to the
        nearest one of another aspect.
    """

    aspect: int
    aspect_posterior: np.ndarray | None
    matched_frame: int
    heading: float
    position: np.ndarray
    kidnapped: bool
    confidence: float


@dataclass(frozen=True, eq=False)
class Recognized:
    """A query recognized as one of the map's training views (:meth:`_MapModel.recognize`).

    frame : the training frame (position in the map's frame list).
    aligned : (D,) the query rolled to the training view's alignment (by the compass's
        rotation when ``by_compass``, else by :attr:`ViewMatch.shift`, ``rotation`` below).
    shift : the query's compass shift.  For the training image itself (turned by whole
        columns, :attr:`ViewMatch.identical`) ``rotation + (t_j - round(t_j))`` with ``t_j``
        the training frame's own shift (its map heading in columns), the training view being
        ``np.roll(image_j, round(t_j))``: the frame's heading plus the turn, exactly.  For
        another view the compass's shift (:class:`~hierloc.localize.align.QueryAligner`),
        which must lie within a column of the frame's heading plus the rotation between the
        views (``rotation + offset``, :attr:`ViewMatch.offset`; the compass's reference is
        the global eigenspace of all frames, the frame's heading carries that frame's own
        compass error), or the view is not recognized.
    heading : ``heading_from_shift(shift, W)``, the frame's map heading plus the turn.
    aspect : the frame's aspect; for a transitional frame (between aspects, Štivec et al.
        Sect. 2.2) that of the nearest non-transitional frame by the view distances.
    member : the position (frame list) of the nearest member of ``aspect`` by the view
        distances: the frame itself unless it is transitional.
    match : the :class:`~hierloc.localize.align.ViewMatch` (distances to every frame).
    by_compass : the rotation is the compass's (every recognized view but the training image
        itself).
    """

    frame: int
    aspect: int
    member: int
    aligned: np.ndarray
    shift: float
    heading: float
    match: ViewMatch
    by_compass: bool


# ---------------------------------------------------------------------------- validation


def check_method(method) -> str:
    if method not in METHODS:
        raise HierlocError(f"unknown localization method {method!r}; expected one of "
                           f"{', '.join(METHODS)}")
    return str(method)


def check_occlusion(occlusion) -> float:
    try:
        f = float(occlusion)
    except (TypeError, ValueError):
        raise HierlocError(f"occlusion: expected a fraction in [0, 1), got {occlusion!r}") \
            from None
    if not (np.isfinite(f) and 0.0 <= f < 1.0):
        raise HierlocError(f"occlusion: expected a fraction in [0, 1), got {occlusion!r}")
    return f


def check_fill(fill) -> str:
    if fill not in FILLS:
        raise HierlocError(f"fill: expected one of {', '.join(FILLS)}, got {fill!r}")
    return str(fill)


def odometry_increments(odometry) -> np.ndarray:
    """(n, 3) increments into every frame in the robot frame of the previous one:
    ``R(-theta[k-1]) (xy[k] - xy[k-1])`` and ``wrap(theta[k] - theta[k-1])``; row 0 is zero."""
    od = np.asarray(odometry, dtype=np.float64)
    if od.ndim != 2 or od.shape[1] != 3:
        raise HierlocError(f"odometry: expected (n, 3) odom_x, odom_y, odom_theta, got shape "
                           f"{od.shape}")
    out = np.zeros_like(od)
    if od.shape[0] < 2:
        return out
    d = np.diff(od[:, :2], axis=0)
    th = od[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    out[1:, 0] = c * d[:, 0] + s * d[:, 1]
    out[1:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[1:, 2] = np.mod(np.diff(od[:, 2]) + np.pi, 2 * np.pi) - np.pi
    return out


# ---------------------------------------------------------------------------- the map model


def global_templates(model, k: int) -> np.ndarray:
    """(min(k, n), H, W) training views for the global MatchCompass of ``global-robust`` and
    ``hierarchy`` (:attr:`Localizer._global_matcher`): the global eigenspace's reconstructions
    ``mean + V g_j`` of the training frames j at regular steps of capture order, first and
    last included (``LocalizeParams.global_templates``)."""
    n = model.g_coeffs.shape[0]
    idx = np.unique(np.linspace(0, n - 1, max(1, min(int(k), n))).round().astype(np.int64))
    rec = model.g_mean.astype(np.float64) + model.g_coeffs[idx] @ \
        model.g_basis.astype(np.float64).T
    return rec.reshape(idx.size, *model.shape)


class _MapModel:
    """Everything derived from the map once, at Localizer construction."""

    def __init__(self, hmap, params: LocalizeParams):
        self.map = hmap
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
        self.aligner = QueryAligner(hmap.global_mean, hmap.global_basis, self.shape,
                                    dim=params.compass_dim, robust=params.align_robust,
                                    n_candidates=params.align_candidates)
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
        if params.match_candidates > 0:
            self.matcher = MatchCompass(self.stack.means.reshape(self.A, *self.shape),
                                        n_bins=params.match_bins)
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
            self.lik = ErrorLikelihood.calibrate(e[nt], self.aof[nt], outlier=params.outlier,
                                                 prior_width=params.prior_width)
            if params.match_accept is not None and nt.size:
                self.match_level = float(np.quantile(e[nt, self.aof[nt]], params.match_accept))

    # ------------------------------------------------------------------ helpers
    def recognize(self, img: np.ndarray) -> Recognized | None:
        """The training view the query ``img`` (H, W) is, or None.

        :class:`~hierloc.localize.align.ViewMatcher` finds the rotation and training frame of
        least lower-bound image distance over all rotations and frames; the view is recognized
        when that distance is within half the gap from the frame to its nearest other training
        frame (:attr:`ViewMatch.recognized`) and, unless the view is the training image
        itself (:attr:`ViewMatch.identical`), the compass's rotation lies within a column of
        the recognized one.  A training panorama turned by any whole number of columns is
        recognized as itself, at its training alignment, on any map; a view of a new place,
        or an occluded one, is not, and the methods localize it as before.  The compass
        condition, measured on the tour maps (one or two aspects, a global eigenspace of two
        dimensions) of 9 tune worlds, 24x96: without it, the test views of new places
        (``hierarchy`` and ``global``) had their heading within 10 degrees for 16% instead of
        26% (median position error 6.0 instead of 4.8 m), training views with sensor noise
        (sigma 0.02) were re-identified for 98% instead of 73%: the bounds of such a map are
        loose, a view of a new place meets some frame at some rotation by chance, and only the
        image itself is certain without the compass.  The compasses score rotations against models
        of the images (eigenspaces, means), which on a map of few, unlike views explain no
        view at any rotation; the stored projections of the views themselves do."""
        if not self.recognize_views:
            return None
        vm = self.views.match(img)
        if not vm.recognized:
            return None
        w = self.shape[1]
        j = vm.frame
        t = float(self._train_shift[j])
        shift = float(wrap_shift(vm.shift + vm.offset + (t - np.round(t)), w))
        aligned = None
        if not vm.identical:
            al, sh, _ = self.aligner.align(img)
            if abs(wrap_shift(sh - shift, w)) <= 1.0:
                aligned, shift = al.reshape(-1), float(sh)
        by_compass = aligned is not None
        if not (vm.identical or by_compass):
            # a view that is not the training image itself, at a rotation the compass
            # contradicts: on a map whose eigenspaces hold little of its images the bounds
            # are loose, and a view of a new place meets some frame at some rotation by chance
            return None
        if aligned is None:
            aligned = np.roll(img, vm.shift, axis=1).reshape(-1)
        k = j if self.aof[j] >= 0 else int(self.nontrans[np.argmin(vm.distances[self.nontrans])])
        return Recognized(j, int(self.aof[k]), k, aligned, shift,
                          float(heading_from_shift(shift, w)), vm, by_compass)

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
            return int(np.argmin(self.views.member_distances(x, a)))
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
        position information, and the robust coefficients leave out the ~13% that carry most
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
        (needs ``plain_level``)."""
        x = np.asarray(x, dtype=np.float64)
        v = self._plain_rows @ x
        cp = v[self.A:].reshape(self.A, -1) - self._plain_um                # (A, pmax)
        dd = float(x @ x) - 2.0 * v[: self.A] + self._plain_mm             # ||x - m_a||^2
        return (dd - np.einsum("ap,ap->a", cp, cp)) / self.D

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
        (``LocalizeParams.overlap_reach``).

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
        d2 = self.g_sq - 2.0 * (self.g_coeffs @ g) + float(g @ g)
        nt = self.nontrans
        near = np.sum((self.g_coeffs[nt] - self.g_coeffs[k]) ** 2, axis=1) \
            <= reach * reach * max(float(d2[k]), 0.0)
        cand = nt[near]
        if cand.size == 0:
            return None
        j = int(cand[np.argmin(d2[cand])])
        if j == k or not d2[j] < d2[k]:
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


# ---------------------------------------------------------------------------- Localizer


class Localizer:
    """Localize query panoramas in a :class:`~hierloc.hmap.HierarchicalMap`.

    Parameters
    ----------
    map : HierarchicalMap
    method : one of ``global``, ``global-robust``, ``hierarchy``, ``filter``.
    rng : seed or numpy Generator (robust hypotheses, particles).  With a seed (or None),
        :meth:`reset` restarts the same stream, so two runs give the same result.
    params : :class:`LocalizeParams`.

    ``warning`` is None or a message (e.g. the filter running without odometry).
    """

    def __init__(self, map, method: str = "hierarchy", rng=None,
                 params: LocalizeParams | None = None):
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
        self.model = _MapModel(map, self.params)
        if self.method == "filter" and self.model.lik is None:
            raise HierlocError("the filter needs the map's aspect_errors (calibration of the "
                               "aspect likelihood); rebuild the map with `hierloc build`")
        self._seed = rng if not isinstance(rng, np.random.Generator) else None
        self._given = rng if isinstance(rng, np.random.Generator) else None
        self.warning: str | None = None
        self._tracker = None
        self.reset()

    @functools.cached_property
    def _global_matcher(self) -> MatchCompass | None:
        """The MatchCompass over the global templates (``LocalizeParams.global_templates``)
        of ``global-robust`` and ``hierarchy``, built on first use (about 0.2 s and 38 MB for
        128 templates, single precision); None for the other methods or without templates."""
        if self.method not in ("global-robust", "hierarchy") or self.params.global_templates < 1:
            return None
        return MatchCompass(global_templates(self.model, self.params.global_templates),
                            n_bins=self.params.match_bins, single=True)

    @property
    def shape(self) -> tuple[int, int]:
        return self.model.shape

    def reset(self) -> None:
        """Forget the state (the filter's beliefs); restart the random stream of a seed."""
        self.rng = self._given if self._given is not None else as_generator(self._seed)
        self.warning = None
        self.last_aligned = None
        if self.method == "filter":
            from hierloc.localize.tracker import Tracker

            self._tracker = Tracker(self.model, self.params, self.rng, self)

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
        if self.method == "filter":
            return self._tracker.step(img, od)
        m = self.model
        rec = m.recognize(img)
        if rec is not None:
            return self._recognized(rec)
        if self.method == "hierarchy":
            return self._hierarchy(img)
        if self.method == "global":
            aligned, _, heading = m.aligner.align(img)
            x = aligned.reshape(-1)
            c = ((x - m.g_mean) @ m.g_basis).astype(np.float64)
        else:
            c, heading = self._global_robust(img)
        return self._global(c, heading)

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
        at that rotation.

        Measured on every other test frame, correct aspect at 30 / 45 / 60% occlusion:
        the compass alone office 88.2 / 43.8 / 22.2%; compass and minima by the query's own
        robust residual 96.5 / 56.2 / 26.4%; by the recognized view's, with the 2 best
        matches of 16 templates among the candidates, office 95.8 / 76.4 / 35.4%, outdoor
        96.7 / 80.8 / 55.5%, campus 87.5 / 72.9 / 36.9%.  Among those candidates the right
        rotation (within 5 columns) was present for 85% of office's frames at 60%, and the
        recognized-view error picked it for 46% of them, the templates' count for 87%.  By
        the templates' count over all rotations, 128 templates: office 94.4 / 84.7 / 46.5%,
        outdoor 95.6 / 84.1 / 64.8%, campus 93.9 / 83.3 / 54.9% (64: office 95.1 / 85.4 /
        47.9%, campus 92.8 / 79.6 / 47.7%; 16: campus 66.6 / 52.5 / 33.7%, too few views for
        a large world).  Given the true heading, office gets 88.9 / 56.2% at 45 / 60%."""
        m = self.model
        w = self.shape[1]
        if self._global_matcher is not None:
            best = self._global_matcher.best_scores(img)                # (W,) compatible pixels
            s = int(np.argmax(best))
            off = float(refine_shifts(-best, s)[0])                      # a maximum: negated
            r = robust_project(np.roll(img, s, axis=1).reshape(-1), m.g_stack, self.rng,
                               self.params.projection)
            return r.coeffs[0], float(heading_from_shift(wrap_shift(s + off, w), w))
        _, shift, heading = m.aligner.align(img)
        base = int(round(shift)) % w
        sc, _ = m.aligner.robust_scores(img, np.arange(w))
        cand = [base] + [int(c) for c in deepest_minima(sc, self.params.global_candidates)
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
        """The estimate of a recognized view (:meth:`_MapModel.recognize`): the matched frame
        is the recognized one and the heading its map heading plus the turn, whatever the
        method, in the frame's aspect (:attr:`Recognized.aspect`) at the layout position of
        :attr:`Recognized.member`.  The confidence is the method's: ``hierarchy`` from the
        plain projection's errors, ``global*`` from the global coefficients' distances."""
        m = self.model
        x = rec.aligned
        self.last_aligned = x
        if self.method == "hierarchy":
            res = plain_project(x, m.stack, self.params.projection)
            return self._hierarchy_estimate(rec.aspect, None, self.result_errors(res),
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

    def aspect_errors(self, x: np.ndarray, init=None):
        """Robust projection of an aligned image vector into every aspect and its errors
        (``LocalizeParams.aspect_error``): ``(ProjectionResult, errors (A,))``.  ``init``:
        extra hypotheses' coefficients (:func:`~hierloc.subspace.robust_fast.robust_project`).
        The filter projects a view that is not clean ``LocalizeParams.error_repeats`` times
        and returns an :class:`~hierloc.subspace.robust_fast.AveragedProjection`."""
        m = self.model
        res = robust_project(x, m.stack, self.rng, self.params.projection, init)
        k = self.params.error_repeats if self.method == "filter" else 1
        if k <= 1 or m.is_clean_anywhere(x):
            return res, self.result_errors(res)
        # the filter, an occluded view: k independent projections, their errors averaged
        # (LocalizeParams.error_repeats)
        more = [res] + [robust_project(x, m.stack, self.rng, self.params.projection, init)
                        for _ in range(k - 1)]
        err = np.mean([self.result_errors(r) for r in more], axis=0)
        return AveragedProjection.of(more), err

    def result_errors(self, res) -> np.ndarray:
        """The errors (A,) of a projection result that the aspects are compared by
        (``LocalizeParams.aspect_error``)."""
        how = self.params.aspect_error
        if how == "common":
            return common_inlier_errors(res.residual, res.thetas)
        if how == "inlier":
            return res.inlier_errors
        return truncated_errors(res.residual, float(res.thetas.min()))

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
        m = self.model
        w = self.shape[1]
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
            more = list(m.matcher.candidates(img, self.params.match_candidates))
            if self.method == "hierarchy" and not m.is_clean_anywhere(x) and \
                    self._global_matcher is not None:
                # hierarchy, a view not explained like a training frame at the compass's
                # rotation: also the rotation of most compatible pixels against a global
                # template (LocalizeParams.global_templates); the view is tested before the
                # templates are asked for, so that clean views never build them
                g = int(np.argmax(self._global_matcher.best_scores(img)))
                more = [g] + [c for c in more if int(c) != g]
            for c in more:
                c = int(c)
                if min((c - base) % w, (base - c) % w) <= 1:
                    continue
                need = 1.0
                if gate is not None and predicted is not None:
                    d = abs(wrap_shift(c - float(predicted), w))
                    if d > gate:
                        need = self.params.match_outside_gate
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

    def _hierarchy(self, img: np.ndarray) -> Estimate:
        m = self.model
        compass = None
        if self.params.clean_plain:
            compass = m.aligner.align(img)
            x = compass[0].reshape(-1)
            if m.is_clean_anywhere(x):
                # a clean view at the compass's rotation: the plain projection and its full
                # reconstruction error, no robust projection (LocalizeParams.clean_plain)
                self.last_aligned = x
                res = plain_project(x, m.stack, self.params.projection)
                a = self._least_full_error(res)
                return self._hierarchy_estimate(a, res.coeffs[a, : m.dims[a]],
                                                self.result_errors(res), compass[2], x=x,
                                                clean=True)
        _, heading, res, err = self.align_and_project(img, compass=compass)
        a = int(np.argmin(err))
        x = self.last_aligned
        if self.params.clean_full_error and m.is_clean_anywhere(x):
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
                            x: np.ndarray | None = None, clean: bool = False) -> Estimate:
        """``hierarchy``'s estimate: aspect ``a``, the member nearest to the aligned view ``x``
        (:meth:`_MapModel.match_member`: by the lower-bound image distance for a ``clean``
        view, else by the coefficients ``c``), the confidence from the errors ``err`` (A,).
        With a recognized view ``frame``: that training frame, at the layout position of
        :attr:`Recognized.member`."""
        m = self.model
        if frame is None:
            loc = m.match_member(a, c, x, clean, self.rng, self.params.projection)
            matched = int(m.map.aspects[a].members[loc])
        else:
            loc = int(m.local[frame.member])
            matched = int(m.map.frames[frame.frame])
        if m.lik is not None:
            ll = m.lik.log_likelihood(err)
            p = np.exp(ll - ll.max())
            conf = float(p[a] / p.sum())
        else:
            s = np.sort(err)
            conf = 1.0 - s[0] / s[1] if s.size > 1 and s[1] > 0 else 1.0
        return Estimate(a, None, matched, heading, m.layout[a][loc].copy(), False,
                        float(np.clip(conf, 0.0, 1.0)))

    # ------------------------------------------------------------------ a dataset
    def run(self, dataset, occlusion: float = 0.0, fill: str = "const", limit: int | None = None,
            progress: bool = False, rng=None) -> list[Estimate]:
        """Localize every frame of ``dataset`` (a :class:`hierloc.data.Dataset` with images) in
        order, after :meth:`reset`.

        Odometry increments come from the dataset's odom_* columns (none: the filter runs on
        appearance alone and sets ``warning``).  ``occlusion`` in [0, 1): that fraction of every
        query is covered by random rectangles (:func:`hierloc.sim.occlude`, ``fill`` "const" or
        "noise") drawn from ``rng`` (seed or Generator).  ``limit``: only the first frames.
        """
        from hierloc.sim import occlude

        occlusion = check_occlusion(occlusion)
        fill = check_fill(fill)
        if getattr(dataset, "images", None) is None:
            raise HierlocError("run: the dataset has no images loaded")
        imgs = dataset.images
        if imgs.ndim != 3 or tuple(imgs.shape[1:]) != self.shape:
            raise HierlocError(f"run: the dataset's panoramas are {tuple(imgs.shape[1:])}, the "
                               f"map's are {self.shape}; read it with size={self.shape}")
        n = len(imgs)
        if limit is not None:
            if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
                raise HierlocError(f"limit: expected a positive number of frames, got {limit!r}")
            n = min(n, int(limit))
        occ_rng = as_generator(rng)
        inc = None if dataset.odometry is None else odometry_increments(dataset.odometry)
        self.reset()
        out = []
        it = range(n)
        if progress:
            it = tqdm(it, desc=f"localize ({self.method})", unit="frame", leave=False)
        with one_blas_thread():
            for k in it:
                img = imgs[k]
                if occlusion > 0:
                    img, _ = occlude(img, occlusion, occ_rng, fill)
                out.append(self.step(img, None if inc is None or k == 0 else inc[k]))
        return out
