"""Online mapping: localize while learning, one frame at a time (Jogan et al., Section 3.3).

Jogan et al., Section 3.3 ("The SLAM Approach"): "from the very first moment of the exploration
(learning) phase, the robot can use the momentary model of the environment, as it is built
incrementally"; images are encoded into incrementally updated eigenspaces whose coefficients
of earlier images are updated too, so that "we can discard the original images immediately";
"by applying a multiple eigenspace growing procedure, it can be segmented into logical
submodels".  Štivec et al. names the same as its future work (Sect. 4: "an incremental method that
would allow to augment existing maps with novel information").  This module is that procedure
on the map of Štivec et al. (Sections 2.1-2.3, Appendix A).  Per frame, in capture order:

1. **Compass** (Štivec et al. Appendix A.1, :mod:`hierloc.compass`): the heading is predicted from
   the previous frame's heading plus the odometry turn (or, without odometry, the
   frame-to-frame increment scored at all rotations against the previous frame), the image is
   scored at every rotation (FFT) against the global incremental eigenspace of the frames
   aligned so far, and the two are fused by the compass's Kalman step (its forward filter; an
   online mapper cannot smooth backwards).  The first frame of a run that extends a map is
   aligned against the map's global eigenspace over all rotations.
2. **Localize** (Štivec et al. Sect. 3.2, Jogan et al. Sect. 3.2): the aligned image's
   coefficients in the global eigenspace (``global_space.dim``) screen the map: the aspects of the
   ``screen_k`` nearest frames, plus the current aspect, are the candidates (at most
   ``n_candidates``); the image is robust-projected into just these
   (:func:`hierloc.subspace.robust_fast.robust_project`), so the cost per frame does not grow
   with the number of aspects.  The *revisit* is the nearest frame in the global coefficient
   space more than ``revisit.gap`` frames older (over the rotations near the compass's),
   accepted only when it is at most as far as the frames of a pass ``revisit.radius`` metres
   apart are, here and at the revisited frame, clipped to between ``revisit.factor`` and
   ``revisit.factor_max`` times the consecutive distance (medians of the last
   ``revisit.window`` frames; :meth:`OnlineMapper._revisit`): Štivec et al. Sect. 2.3, "Loop
   closing", "significantly more similar than consecutive images", read as "as alike as
   nearby images".
3. **Learn** (Štivec et al. Sect. 2.1; growth measures of the batch method,
   :class:`hierloc.aspects.AspectParams`): a recognized revisit joins the revisited frame's
   aspect when that passes the measures below (``theta1`` and ``theta2`` scaled by
   ``revisit.theta_scale``), or is raised into it;
   otherwise the image joins the candidate of least robust error
   among those whose plain error is at most ``theta1 sigma^2`` and whose members' mean error
   would stay at most ``theta2 sigma^2``; it is added to that aspect's
   :class:`~hierloc.subspace.incremental.IncrementalEigenspace` (earlier coefficients updated,
   the image discarded).  Otherwise the best candidate's dimension is raised (p -> p + 1, up
   to ``max_dim``) if then the image passes both measures and the MDL savings of the grown
   aspect (:func:`hierloc.aspects.select.savings`) gain more than a new aspect holding the
   image would save; otherwise the image seeds a new aspect of dimension 0.  ``sigma^2`` is
   half the median per-pixel squared difference of consecutive aligned frames (the batch
   ``"sequence"`` noise estimate), over the last ``noise_window`` frames.
4. **Merge**: at every aspect change (and every ``merge_every`` frames) the current aspect is
   tested against the other candidates: the eigenspace of the union of their members'
   reconstructions (exact in the span of both bases and the difference of the means) at the
   smallest passing dimension; they are merged when every member passes ``theta1``, the mean
   passes ``theta2`` and the MDL savings of the union exceed the sum of the two.
5. **Layouts** (Štivec et al. Sect. 2.3): a node is placed when its frame arrives, one preferred
   edge length along the motion heading from the aspect's previous member (a new pass starts
   at the revisited node, else at the aspect's most similar member); aspects that changed are
   re-annealed with the force model (loop-closing pairs from their coefficients as in the
   batch build, plus the revisits inside the aspect) when the map is written (and every
   ``relayout_every`` frames).  The top-level graph gains or strengthens an edge whenever the
   aspect changes between consecutive frames; its layout is annealed when the map is written.

Memory (the point of Section 3.3): means, bases and coefficients, one scalar row per frame
(heading, motion, residual energy), and the previous image only when there is no odometry
(for the frame-to-frame compass increment); never a buffer of raw images.

Model dimension and guard: every aspect's incremental eigenspace keeps ``guard_dim`` more
eigenimages than the aspect's model dimension p, so the energy the members have in the next
direction (the eigenvalues) is known when p is to be raised; the truncation losses are tracked
(total scatter before + the new image's share - the scatter kept), so the members' summed
residual ``xi`` of the MDL savings is known at every dimension without the images.
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from hierloc._util import HierlocError, as_generator, one_blas_thread
from hierloc.angles import wrap_angle, wrap_shift
from hierloc.aspects.select import savings
from hierloc.compass import (
    RotationScorer,
    ShiftKalman,
    column_weights,
    frame_increment,
    heading_from_shift,
    windowed_shift,
)
from hierloc.online.params import OnlineParams
from hierloc.subspace.eigenspace import fix_signs
from hierloc.subspace.incremental import IncrementalEigenspace
from hierloc.subspace.robust import EigenspaceStack, pad_bases
from hierloc.subspace.robust_fast import inlier_errors, robust_project

__all__ = ["FrameResult", "OnlineMapper"]


@dataclass(frozen=True)
class FrameResult:
    """What the mapper decided for one frame.

    aspect : the aspect (mapper id at that moment; merges may later join it to another)
    revisit_of : the earlier frame (row of its dataset's frames.csv) recognized as the same
        place, -1 if none; revisit_source : that frame's source (index into ``sources``)
    seconds : wall time of :meth:`OnlineMapper.add`;  heading : compass heading (rad)
    action : "join", "raise", "new" (how the frame was learned); merged : aspects merged
        into another one during this frame
    """

    aspect: int
    revisit_of: int
    seconds: float
    heading: float
    revisit_source: int = -1
    action: str = "join"
    merged: tuple = ()


@dataclass
class _Aspect:
    """One visual aspect while mapping (see the module docstring for ``p``/guard/``lost``)."""

    inc: IncrementalEigenspace
    p: int
    lost: float
    members: list = field(default_factory=list)        # mapper frame positions
    pos: list = field(default_factory=list)            # bottom-level node positions
    edges: list = field(default_factory=list)          # (k, l) local member indices
    heads: list = field(default_factory=list)          # preferred edge headings
    loops: list = field(default_factory=list)          # (k, l) revisit pairs inside
    dirty: bool = True
    old: bool = False                                  # from the initial map (extend)
    layout: dict | None = None                         # the last annealed layout

    @property
    def n(self) -> int:
        return len(self.members)

    def energy(self) -> float:
        """Total scatter kept by the eigenspace (sum of its eigenvalues times n)."""
        if self.inc.n_seen_ == 0 or self.inc.eigenvalues_.size == 0:
            return 0.0
        return float(self.inc.eigenvalues_.sum() * self.inc.n_seen_)

    def plain_error(self, x: np.ndarray) -> float:
        """Plain reconstruction error of the image ``x`` (D,) at the model dimension, per
        pixel."""
        d = x - self.inc.mean_
        c = self.inc.basis_[:, :self.p].T @ d
        return max(float(d @ d) - float(c @ c), 0.0) / d.size

    def xi(self, p: int | None = None) -> float:
        """Members' summed squared residual at model dimension ``p`` (default the aspect's)."""
        p = self.p if p is None else p
        if self.inc.n_seen_ == 0:
            return 0.0
        w = self.inc.eigenvalues_ * self.inc.n_seen_
        return float(w[p:].sum() + self.lost)


def _add_tracked(asp: _Aspect, x: np.ndarray) -> np.ndarray:
    """Add ``x`` to the aspect's eigenspace and account for the energy truncation drops."""
    inc = asp.inc
    n = inc.n_seen_
    if n == 0:
        return inc.add(x)
    d = x - inc.mean_
    before = asp.energy() + n / (n + 1.0) * float(d @ d)
    a = inc.add(x)
    asp.lost += max(before - asp.energy(), 0.0)
    return a


class OnlineMapper:
    """Builds a hierarchical map one frame at a time (module docstring).

    Parameters
    ----------
    image_shape : (H, W) of the panoramas.
    params : :class:`OnlineParams` (None: defaults).
    rng : seed or numpy Generator (robust projections, layouts).
    init_map : a :class:`~hierloc.hmap.HierarchicalMap` to extend (its aspects, frames,
        headings, layouts and global eigenspace are the start; its frames stay as they are).
    source : description of the dataset the frames come from (recorded in the model's
        ``info["sources"]``); call :meth:`new_source` before the frames of another dataset.
    """

    def __init__(self, image_shape, params: OnlineParams | None = None, rng=None,
                 init_map=None, source: dict | None = None):
        try:
            h, w = (int(v) for v in image_shape)
        except (TypeError, ValueError):
            raise HierlocError(f"OnlineMapper: image_shape must be (H, W), got "
                               f"{image_shape!r}") from None
        if h < 1 or w < 3:
            raise HierlocError(f"OnlineMapper: image_shape must be (H >= 1, W >= 3), got "
                               f"{image_shape!r}")
        self.params = OnlineParams() if params is None else params
        if not isinstance(self.params, OnlineParams):
            raise HierlocError(f"OnlineMapper: params must be OnlineParams, got "
                               f"{type(self.params).__name__}")
        self.shape = (h, w)
        self.D = h * w
        self.rng = as_generator(rng)
        p = self.params
        self.glob = IncrementalEigenspace(max_dim=p.global_space.dim, n_pixels=self.D)
        self.aspects: dict[int, _Aspect] = {}
        self._next_id = 0
        self.alias: dict[int, int] = {}                 # merged id -> the id it went into
        # one row of scalars per frame (mapper position = index into these lists)
        self.rows: list[int] = []
        self.source_of: list[int] = []
        self.headings: list[float] = []
        self.aspect_of: list[int] = []
        self.motion: list[float] = []                   # motion heading frame t -> t+1
        self.resid2: list[float] = []                   # squared residual off the global space
        self.own_err: list[float] = []                  # plain error in its aspect, as learned
        self.revisit: list[int] = []                    # mapper position of the revisit, -1
        self.ref_level: list[float] = []                # reference distance of the revisit
        #                                                 test at the frame (NaN: none)
        self.odometry: list = []
        self.truth: list = []
        self._cs = [0.0]                                # cumulative cos/sin of the motions
        self._sn = [0.0]
        self.transitions: dict[tuple[int, int], list] = {}
        self.calib: dict[int, dict[int, float]] = {}    # position -> {aspect: robust error}
        self.seconds: list[float] = []                  # wall time per frame (this mapper)
        # position -> (nearest old frame, its distance over the consecutive and over the
        # reference distance of the revisit test)
        self.revisit_score: dict[int, tuple] = {}
        self.sources: list[dict] = []
        self._diffs: deque = deque(maxlen=p.noise_window)
        self._cons: deque = deque(maxlen=p.noise_window)
        self._since_merge = 0
        self._since_layout = 0
        self._reset_run()
        self.n_old = 0
        if init_map is not None:
            self._load(init_map)
        self.new_source(source or {"name": "run"})

    # ------------------------------------------------------------------ state
    def _reset_run(self):
        self._prev_aligned: np.ndarray | None = None    # (D,) one image: noise estimate
        self._prev_raw: np.ndarray | None = None        # (H, W) one image, no odometry only
        self._prev_odom: np.ndarray | None = None
        self._kf = ShiftKalman(self.shape[1], circular=False)   # compass shift (columns)
        self._kf.reset(0.0, 0.0)
        self._run_start = len(self.rows)
        self._travel: deque = deque(maxlen=self.params.revisit.gap + 1)   # (position, metres)
        self._refs: deque = deque(maxlen=self.params.revisit.window)
        self._ref_now = math.nan
        self._cur: int | None = None
        self._sc = None
        self._sc_age = 0
        self._limited = getattr(self, "_limited", False)

    def new_source(self, source: dict) -> int:
        """Start the frames of another dataset (a new run): returns its source id."""
        self.sources.append(dict(source))
        return self.use_source(len(self.sources) - 1)

    def use_source(self, sid: int) -> int:
        """Start a new run of frames from the known source ``sid`` (e.g. another split)."""
        if not 0 <= int(sid) < len(self.sources):
            raise HierlocError(f"OnlineMapper: no source {sid}; there are {len(self.sources)}")
        self._source = int(sid)
        self._reset_run()
        return self._source

    @property
    def n_frames(self) -> int:
        return len(self.rows)

    def _new_aspect(self, old: bool = False) -> int:
        a = self._next_id
        self._next_id += 1
        self.aspects[a] = _Aspect(IncrementalEigenspace(
            max_dim=self.params.guard_dim, n_pixels=self.D), 0, 0.0, old=old)
        return a

    def resolve(self, a: int) -> int:
        """The aspect id that ``a`` lives on in (after merges)."""
        while a in self.alias:
            a = self.alias[a]
        return a

    def sigma2(self) -> float:
        """Noise variance: half the median per-pixel squared consecutive difference."""
        if not self._diffs:
            return math.inf
        return max(0.5 * float(np.median(self._diffs)), 1e-12)

    def _load(self, hmap):
        """Start from an existing map: its aspects, frames and global eigenspace."""
        if tuple(hmap.image_shape) != self.shape:
            raise HierlocError(f"the model's panoramas are {tuple(hmap.image_shape)}, the "
                               f"frames are {self.shape}")
        p = self.params
        n = int(hmap.frames.size)
        info_src = hmap.info.get("frame_source")
        srcs = hmap.info.get("sources") or [{"name": hmap.info.get("dataset", "model"),
                                              "root": None, "split": hmap.info.get("split")}]
        self.sources = [dict(s) for s in srcs]
        fsrc = (np.asarray(info_src, dtype=np.int64) if info_src is not None
                else np.zeros(n, np.int64))
        if fsrc.shape != (n,):
            raise HierlocError(f"model info frame_source has {fsrc.size} entries for {n} frames")
        od = hmap.odometry
        tr = hmap.truth
        for k in range(n):
            self.rows.append(int(hmap.frames[k]))
            self.source_of.append(int(fsrc[k]))
            self.headings.append(float(hmap.headings[k]))
            self.aspect_of.append(int(hmap.aspect_of_frame[k]))
            self.motion.append(float("nan"))
            self.resid2.append(0.0)
            self.own_err.append(float("nan"))
            self.revisit.append(-1)
            self.ref_level.append(math.nan)
            self.odometry.append(None if od is None else np.asarray(od[k], float))
            self.truth.append(None if tr is None else np.asarray(tr[k], float))
            self._cs.append(self._cs[-1])
            self._sn.append(self._sn[-1])
        # global eigenspace (its stored training coefficients continue incrementally)
        gb = np.asarray(hmap.global_basis, np.float64)[:, :p.global_space.dim]
        gc = np.asarray(hmap.global_coeffs, np.float64)[:, :gb.shape[1]]
        self.glob.mean_ = np.asarray(hmap.global_mean, np.float64).copy()
        self.glob.basis_ = gb.copy()
        self.glob.coeffs_ = gc.T.copy()
        self.glob.eigenvalues_ = (gc ** 2).mean(axis=0) if n else np.zeros(gb.shape[1])
        self.glob.n_seen_ = n
        for asp, bl in zip(hmap.aspects, hmap.bottom, strict=True):
            a = self._new_aspect(old=True)
            A = self.aspects[a]
            c = np.asarray(asp.coeffs, np.float64).reshape(asp.members.size, -1)
            A.inc.mean_ = np.asarray(asp.mean, np.float64).copy()
            A.inc.basis_ = np.asarray(asp.basis, np.float64).copy()
            A.inc.coeffs_ = c.T.copy()
            A.inc.eigenvalues_ = (c ** 2).mean(axis=0) if c.size else np.zeros(c.shape[1])
            A.inc.n_seen_ = int(asp.members.size)
            A.p = int(asp.dim)
            A.inc.max_dim = A.p + p.guard_dim
            A.members = [int(k) for k in np.flatnonzero(
                np.asarray(hmap.aspect_of_frame) == asp.id)]
            if len(A.members) != asp.members.size:
                raise HierlocError(f"model aspect {asp.id}: {asp.members.size} members but "
                                   f"{len(A.members)} frames labelled with it")
            A.pos = [list(map(float, q)) for q in np.asarray(bl.positions)]
            A.edges = [tuple(map(int, e)) for e in np.asarray(bl.edges).reshape(-1, 2)]
            A.heads = [float(v) for v in np.asarray(bl.headings)]
            A.dirty = False
            A.layout = {"positions": np.asarray(bl.positions, float),
                        "merged": np.asarray(bl.merged, np.int64).reshape(-1, 2),
                        "loops": np.asarray(bl.loop_pairs, np.int64).reshape(-1, 2)}
        for (a, b), hd in zip(np.asarray(hmap.top_edges).reshape(-1, 2),
                              np.asarray(hmap.top_headings), strict=True):
            key = (int(min(a, b)), int(max(a, b)))
            s = 1.0 if a <= b else -1.0
            t = self.transitions.setdefault(key, [0.0, 0.0, 0])
            t[0] += s * math.cos(hd)
            t[1] += s * math.sin(hd)
            t[2] += 1
        if n and gb.shape[1] < p.global_space.dim:
            self._global_from_reconstructions(hmap, gb, gc)
        # the old frames' own-aspect errors as the map recorded them (NaN: not recorded)
        if hmap.own_errors is not None:
            self.own_err[:n] = [float(v) for v in np.asarray(hmap.own_errors, np.float64)]
        self.n_old = n
        self._diffs.extend([])

    def _global_from_reconstructions(self, hmap, gb, gc):
        """A global eigenspace of up to ``global_space.dim`` dimensions for a loaded map that stores
        fewer (an online map keeps ``global_space.stored_dim``): the PCA of every old frame's
        reconstruction by its aspect (mean plus eigenimages; by the stored global eigenimages
        when it has none).  The reconstructions span at most the global eigenimages and the
        aspects' means and eigenimages, so the PCA runs in that span's coordinates."""
        gm = self.glob.mean_
        aspects = list(self.aspects.values())
        M = np.column_stack([gb] + [np.column_stack([A.inc.mean_ - gm, A.inc.basis_[:, :A.p]])
                                    for A in aspects])
        Q, Rq = np.linalg.qr(M)
        dq = np.abs(np.diag(Rq))
        Q = Q[:, dq > 1e-10 * max(1.0, float(dq.max(initial=0.0)))]
        n = len(self.rows)
        Z = (gc @ (gb.T @ Q))                                        # global reconstructions
        for A in aspects:
            if A.members:
                c = A.inc.coeffs_[:A.p]
                Z[A.members] = (Q.T @ (A.inc.mean_ - gm)) + (Q.T @ A.inc.basis_[:, :A.p] @ c).T
        mu = Z.mean(axis=0)
        B = Z - mu
        w, V = np.linalg.eigh(B.T @ B)
        w, V = np.clip(w[::-1], 0.0, None), V[:, ::-1]
        k = min(self.params.global_space.dim,
                int(np.count_nonzero(w > w[0] * 1e-12)) if w.size else 0)
        g = self.glob
        g.mean_ = gm + Q @ mu
        g.basis_ = Q @ V[:, :k]
        g.coeffs_ = (B @ V[:, :k]).T
        g.eigenvalues_ = w[:k] / n
        g.n_seen_ = n

    # ------------------------------------------------------------------ checks
    def _check(self, image, odom_row, index):
        img = np.asarray(image)
        if img.ndim != 2 or tuple(img.shape) != self.shape:
            raise HierlocError(f"OnlineMapper.add: expected a {self.shape[0]}x{self.shape[1]} "
                               f"panorama, got shape {tuple(img.shape)}")
        if not np.issubdtype(img.dtype, np.number) or np.iscomplexobj(img):
            raise HierlocError(f"OnlineMapper.add: expected real pixels, got dtype {img.dtype}")
        img = img.astype(np.float32, copy=False)
        if not np.all(np.isfinite(img)):
            raise HierlocError("OnlineMapper.add: the image has NaN or infinite pixels")
        od = None
        if odom_row is not None:
            od = np.asarray(odom_row, dtype=np.float64).reshape(-1)
            if od.shape != (3,) or not np.all(np.isfinite(od)):
                raise HierlocError(f"OnlineMapper.add: odometry must be a finite (x, y, theta) "
                                   f"pose, got {odom_row!r}")
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise HierlocError(f"OnlineMapper.add: index must be a frame row >= 0, got "
                               f"{index!r}")
        return img, od

    # ------------------------------------------------------------------ compass
    def _compass(self, img: np.ndarray, od: np.ndarray | None) -> int:
        """Integer shift aligning ``img`` (the heading is kept in the Kalman state)."""
        p = self.params
        cp = p.compass
        w = self.shape[1]
        col_per_rad = w / (2.0 * np.pi)
        col = 0
        if od is not None and self._prev_odom is not None:
            step = od[:2] - self._prev_odom[:2]
            if np.hypot(*step) > 0:
                col = int(round(wrap_angle(math.atan2(step[1], step[0]) - od[2])
                                * col_per_rad)) % w
        params = cp if cp.weight_power == cp.travel_weight_power or od is None else \
            _with_power(cp)
        g = self.glob
        kf = self._kf
        if g.n_seen_ == 0:
            kf.reset(0.0, 0.0)
            return 0
        sc = self._scorer(params)
        tp = cp.tracking
        r_meas = (tp.measurement_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
        half = tp.max_turn_deg * np.pi / 180.0 * col_per_rad
        if len(self.rows) == self._run_start:
            # first frame of a run extending a map: all rotations against the map
            kf.reset(self._choose(sc, img, col, None), r_meas)
            return int(round(kf.mean)) % w
        q = (tp.step_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
        if od is not None and self._prev_odom is not None:
            d = float(wrap_angle(od[2] - self._prev_odom[2])) * col_per_rad
        elif self._prev_raw is not None:
            d, inside = frame_increment(self._prev_raw, img, params, col, half)
            if not inside:
                q = half * half
        else:
            d = 0.0
            q = half * half
        x_p, _ = kf.predict(d, q)
        z = self._choose(sc, img, col, (x_p, half))
        if np.isfinite(z):  # else a rejected measurement: the prediction is kept
            z = x_p + wrap_shift(z - x_p, w)
            kf.update(z - x_p, r_meas)
        return int(np.round(kf.mean)) % w

    def _scorer(self, params) -> RotationScorer:
        """The compass's rotation scorer of the global eigenspace, rebuilt every
        ``global_space.compass_refresh`` frames (and whenever its dimension changed)."""
        g = self.glob
        k = min(self.params.global_space.compass_dim, g.dim)
        sc = self._sc
        if sc is None or self._sc_age >= self.params.global_space.compass_refresh or sc.dim != k:
            wts = column_weights(self.shape[1], params.weighting, params.weight_floor,
                                 params.weight_power)
            sc = RotationScorer(g.mean_, g.leading_basis(k), self.shape, False, wts)
            self._sc, self._sc_age = sc, 0
        self._sc_age += 1
        return sc

    def _choose(self, sc: RotationScorer, img, col, prior) -> float:
        """Best float shift of ``img`` (A.1 residual of every rotation by FFT), restricted to
        ``prior = (predicted shift, half-width)``; NaN if the best lies on the window's edge
        (:func:`hierloc.compass.windowed_shift`, as :func:`hierloc.compass.align_sequence`
        does)."""
        cols = None if sc._weights is None else np.array([int(col)])
        r = sc._score(img[None].astype(np.float64), cols)[0]
        return windowed_shift(r, prior, self.params.compass.refine)[0]

    # ------------------------------------------------------------------ one frame
    def add(self, image, odom_row=None, index: int | None = None, truth=None) -> FrameResult:
        """Map one panorama ``(H, W)`` (capture order).

        ``odom_row``: the dataset's dead-reckoning pose ``(x, y, theta)`` of this frame (only
        differences to the previous frame are used), or None.  ``index``: the frame's row in
        its dataset's frames.csv (default: the next row).  ``truth``: the frame's true pose,
        kept for figures and evaluation only (never read by the mapper).
        """
        t0 = time.perf_counter()
        if index is None:
            index = 0 if len(self.rows) == self._run_start else self.rows[-1] + 1
        img, od = self._check(image, odom_row, index)
        if self._limited:
            return self._add(img, od, index, truth, t0)
        with one_blas_thread():
            return self._add(img, od, index, truth, t0)

    def _add(self, img, od, index, truth, t0) -> FrameResult:
        p = self.params
        ap = p.aspects
        D = self.D
        w = self.shape[1]
        shift = self._compass(img, od)
        t = len(self.rows)
        first_of_run = t == self._run_start
        rev, shift = self._revisit(img, shift, t, od)
        heading = float(heading_from_shift(wrap_shift(self._kf.mean, w), w))
        x = np.roll(img, shift, axis=1).reshape(-1).astype(np.float64)
        # motion heading of the previous frame (now that this one's odometry is known)
        if not first_of_run:
            prev_h = self.headings[-1]
            m_prev = prev_h
            if od is not None and self._prev_odom is not None:
                step = od[:2] - self._prev_odom[:2]
                if np.hypot(*step) > 1e-9:
                    m_prev = float(wrap_angle(prev_h + math.atan2(step[1], step[0])
                                              - self._prev_odom[2]))
            self.motion[-1] = m_prev
            self._cs[-1] = self._cs[-2] + math.cos(m_prev)
            self._sn[-1] = self._sn[-2] + math.sin(m_prev)
            if self._prev_aligned is not None:
                dd = x - self._prev_aligned
                self._diffs.append(float(dd @ dd) / D)
        sig2 = self.sigma2()

        # ---- screening and revisit in the global coefficient space
        g = self.glob
        cand: list[int] = []
        dist = None
        if g.n_seen_ > 0:
            dg = x - g.mean_
            y = g.project(x)
            e2 = max(float(dg @ dg) - float(y @ y), 0.0)
            dist = np.sqrt(g.sq_distances(y)[0])
            if not first_of_run:
                self._cons.append(float(dist[-1]))
            cand = self._near_aspects(dist, p.screen_k)
        else:
            e2 = 0.0
        if self._cur is not None:
            cur = self.resolve(self._cur)
            if cur in cand:
                cand.remove(cur)
            cand.insert(0, cur)
        # the revisited frame's aspect is always a candidate (the place seen before)
        rev_a = self.resolve(self.aspect_of[rev]) if rev >= 0 else -1
        if rev_a >= 0 and rev_a in cand:
            cand.remove(rev_a)
        cand = cand[: p.n_candidates - (1 if rev_a >= 0 else 0)]
        if rev_a >= 0:
            cand.insert(0, rev_a)

        # ---- localize among the candidates (robust errors), plain errors for growth
        rho = {}
        for a in cand:
            rho[a] = self.aspects[a].plain_error(x)
        robust_err = {}
        calib_now = (t - self._run_start) % p.calibration_every == 0
        if cand:
            pool = list(cand)
            if calib_now:
                for a in self._calib_pool(dist):
                    if a not in pool:
                        pool.append(a)
            errs = self._robust(x, pool)
            robust_err = dict(zip(pool, errs, strict=True))
            if calib_now:
                self.calib[t] = dict(robust_err)

        # ---- learn
        action = "join"
        passing = [a for a in cand if rho[a] <= ap.theta1 * sig2 and
                   (self.aspects[a].xi() + rho[a] * D) / ((self.aspects[a].n + 1) * D)
                   <= ap.theta2 * sig2]
        target = None
        if rev_a >= 0:
            # a recognized revisit is learned into the revisited place's aspect when that
            # explains it (or can grow to), before the current aspect is considered
            f = p.revisit.theta_scale
            R = self.aspects[rev_a]
            if rev_a in passing or (rho[rev_a] <= f * ap.theta1 * sig2 and (
                    R.xi() + rho[rev_a] * D) / ((R.n + 1) * D) <= f * ap.theta2 * sig2):
                target = rev_a
                _add_tracked(self.aspects[target], x)
            elif self._try_raise(rev_a, x, sig2):
                target, action = rev_a, "raise"
        if target is not None:
            pass
        elif passing:
            target = min(passing, key=lambda a: robust_err[a])
            _add_tracked(self.aspects[target], x)
        else:
            if cand:
                best = min(cand, key=lambda a: rho[a])
                if self._try_raise(best, x, sig2):
                    target, action = best, "raise"
            if target is None:
                target = self._new_aspect()
                _add_tracked(self.aspects[target], x)
                action = "new"
        A = self.aspects[target]
        rev_ok = rev if rev >= 0 else -1
        self._place(target, t, rev_ok)
        # ---- frame rows
        self.rows.append(int(index))
        self.source_of.append(self._source)
        self.headings.append(heading)
        self.aspect_of.append(target)
        self.motion.append(float("nan"))
        self.resid2.append(e2)
        self.own_err.append(A.plain_error(x))
        self.revisit.append(rev_ok)
        self.ref_level.append(self._ref_now)
        self.odometry.append(od)
        self.truth.append(None if truth is None else np.asarray(truth, float).reshape(-1))
        self._cs.append(self._cs[-1])
        self._sn.append(self._sn[-1])
        g.add(x)
        # ---- top-level transitions
        prev = None if first_of_run or self.aspect_of[t - 1] < 0 else \
            self.resolve(self.aspect_of[t - 1])
        if prev is not None and prev != target:
            self._transition(prev, target, self.motion[t - 1])
        # ---- merges
        merged = []
        self._since_merge += 1
        if (prev is not None and prev != target) or self._since_merge >= p.merge_every:
            self._since_merge = 0
            for b in cand:
                b = self.resolve(b)
                a = self.resolve(target)
                if b != a and b in self.aspects:
                    m = self._try_merge(a, b, sig2)
                    if m is not None:
                        merged.append(m)
        self._cur = self.resolve(target)
        if p.relayout_every:
            self._since_layout += 1
            if self._since_layout >= p.relayout_every:
                self._since_layout = 0
                self.relayout()
        # ---- keep only what the next frame needs
        self._prev_aligned = x.astype(np.float32)
        self._prev_raw = img.copy() if od is None else None
        self._prev_odom = od
        rev_row = -1 if rev_ok < 0 else self.rows[rev_ok]
        rev_src = -1 if rev_ok < 0 else self.source_of[rev_ok]
        secs = time.perf_counter() - t0
        self.seconds.append(secs)
        return FrameResult(self._cur, rev_row, secs, heading, rev_src, action, tuple(merged))

    # ------------------------------------------------------------------ pieces
    def _ref_frames(self, od: np.ndarray | None) -> tuple[int, int, float]:
        """Where a frame ``revisit.radius`` metres back along this run's track is: frames
        ``(k, k + 1, a)`` with the point at ``(1 - a) k + a (k + 1)`` by odometric path
        length (``k`` the latest frame at least that far back; ``a = 0`` when ``k + 1`` is
        this frame), or ``(t - revisit.lag, ., 0)`` without odometry; the run's oldest kept
        frame (``revisit.gap`` back) when the run is not that long yet; ``k = -1`` on the
        run's first frame.  Records this frame's path length."""
        p = self.params
        trav = self._travel
        t = len(self.rows)
        if not trav:
            trav.append((t, 0.0))
            return -1, -1, 0.0
        if od is not None and self._prev_odom is not None:
            s = trav[-1][1] + float(np.hypot(*(od[:2] - self._prev_odom[:2])))
            target = s - p.revisit.radius
            k, a = trav[0][0], 0.0
            nxt = None
            for pos, sk in reversed(trav):
                if sk <= target:
                    k = pos
                    if nxt is not None and nxt[1] > sk:
                        a = min(max((target - sk) / (nxt[1] - sk), 0.0), 1.0)
                    break
                nxt = (pos, sk)
        else:
            s = trav[-1][1]
            k, a = trav[max(len(trav) - p.revisit.lag, 0)][0], 0.0
        trav.append((t, s))
        return k, min(k + 1, t - 1), a

    def _revisit(self, img: np.ndarray, shift: int, t: int,
                 od: np.ndarray | None = None) -> tuple[int, int]:
        """The revisited frame (mapper position, -1) and the frame's (corrected) shift.

        The image is rotated by every shift within ``revisit.shift_window`` columns of the
        compass's and projected into the global eigenspace; the nearest (rotation, older
        frame ``j``) pair, at distance ``d`` in coefficients plus the excess of that
        rotation's residual off the space over the best rotation's (what the coefficients of
        a rotation the space explains badly cannot see), is the revisit if

            d <= clip(min(median_w(d_ref), ref_j), revisit.factor * median_w(d_cons),
                      revisit.factor_max * median_w(d_cons)),

        ``d_cons`` a frame's distance to the previous frame and ``d_ref`` its distance to the
        point ``revisit.radius`` metres back along the track (interpolated between the two
        frames around it, :meth:`_ref_frames`), both at the compass's shift, medians over the
        last ``revisit.window`` frames; ``ref_j`` is ``median_w(d_ref)`` as it was at frame
        ``j``.  The reference calibrates the test on the data at hand: a revisit is accepted
        when it looks as alike as the frames of a pass ``revisit.radius`` apart do, both here
        and at the revisited place, whatever the frame spacing and however quickly the view
        changes there (a pass in the opposite direction at a lateral offset is farther than
        consecutive frames are); the clip keeps it between "as alike as consecutive frames"
        and a strict cap where the view changes so quickly that frames ``revisit.radius``
        apart look unrelated.  Štivec et al. Sect. 2.3, "Loop closing": "significantly more
        similar than consecutive images", read as "as alike as nearby images".  The rotation
        of the match is a heading measurement against the revisited frame (a loop closure of
        the compass): fused into the compass state with ``revisit.heading_sigma_deg``.
        """
        p = self.params
        g = self.glob
        self._ref_now = math.nan
        k0, k1, a = self._ref_frames(od)
        if g.n_seen_ == 0 or g.dim == 0 or k0 < 0:
            return -1, shift
        lim = max(self._run_start, t - p.revisit.gap)
        w = self.shape[1]
        r = p.revisit.shift_window if lim > 0 else 0
        offs = np.arange(-r, r + 1)
        shifts = (shift + offs) % w
        cols = (np.arange(w)[None, :] - shifts[:, None]) % w                 # roll by s
        Xs = img[:, cols].transpose(1, 0, 2).reshape(offs.size, -1).astype(np.float64)
        Ys = g.project_many(Xs)                                              # (S, k)
        d2 = g.sq_distances(Ys, upto=t)                                      # (S, t)
        dk = np.sqrt(np.maximum(d2[r, [k0, k1]], 0.0))
        self._refs.append(float((1.0 - a) * dk[0] + a * dk[1]))
        ref = max(float(np.median(self._refs)), 1e-300)
        self._ref_now = ref
        if lim <= 0 or not self._cons:
            return -1, shift
        # a rotation the global eigenspace explains worse than the best one leaves part of
        # the image off the space, where its coefficients cannot see it: that excess residual
        # counts towards the distance (the true distance is at least as large)
        Xc = Xs - g.mean_
        e2 = np.einsum("ij,ij->i", Xc, Xc) - np.einsum("ij,ij->i", Ys, Ys)
        d2 = d2[:, :lim] + (e2 - e2.min())[:, None]
        si, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
        dist = math.sqrt(max(float(d2[si, j]), 0.0))
        cons = max(float(np.median(list(self._cons)[-p.revisit.window:])), 1e-300)
        ref_j = self.ref_level[j]
        both = ref if not ref_j < ref else ref_j          # NaN (a loaded map's frame): ref
        thr = min(max(both, p.revisit.factor * cons), p.revisit.factor_max * cons)
        self.revisit_score[t] = (int(j), dist / cons, dist / thr)
        if dist > thr:
            return -1, shift
        col_per_rad = w / (2.0 * np.pi)
        r_rev = (p.revisit.heading_sigma_deg * np.pi / 180.0 * col_per_rad) ** 2
        self._kf.update(float(offs[si]), r_rev)
        shift = int(np.round(self._kf.mean)) % w
        return int(j), shift

    def _calib_pool(self, dist) -> list[int]:
        """The aspects of the frames nearest in the global space (calibration sample), from
        the frame's distances ``dist`` to all earlier frames (None: none yet)."""
        if dist is None or dist.size == 0:
            return []
        want = self.params.calibration_aspects
        return self._near_aspects(dist, 40 * want, limit=want)

    def _near_aspects(self, dist: np.ndarray, k: int, limit: int | None = None) -> list[int]:
        """The distinct (resolved) aspects of the ``k`` frames nearest by ``dist`` (distances
        to all earlier frames), nearest first, at most ``limit`` of them."""
        k = min(k, dist.size)
        near = np.argpartition(dist, k - 1)[:k]
        out: list[int] = []
        for j in near[np.argsort(dist[near], kind="stable")]:
            a = self.resolve(self.aspect_of[int(j)])
            if a >= 0 and a not in out:
                out.append(a)
                if limit is not None and len(out) >= limit:
                    break
        return out

    def _robust(self, x: np.ndarray, aspects: list[int]) -> np.ndarray:
        """Robust inlier errors of ``x`` in the given aspects (Jogan et al. Sect. 3.2)."""
        As = [self.aspects[a] for a in aspects]
        B, dims = pad_bases([A.inc.basis_[:, :A.p] for A in As])
        if B.shape[2] == 0:
            B = np.zeros((len(As), self.D, 1), np.float32)
        stack = EigenspaceStack(np.stack([A.inc.mean_ for A in As]), B, dims)
        res = robust_project(x, stack, self.rng, self.params.projection)
        return inlier_errors(res.residual, res.thetas)

    def _try_raise(self, a: int, x: np.ndarray, sig2: float) -> bool:
        """Raise aspect ``a`` to p + 1 with ``x`` if the growth measures and MDL allow it."""
        p = self.params
        ap = p.aspects
        A = self.aspects[a]
        if A.p >= ap.max_dim or not math.isfinite(sig2):
            return False
        D = self.D
        trial = _Aspect(copy.deepcopy(A.inc), A.p + 1, A.lost)
        trial.inc.max_dim = A.p + 1 + p.guard_dim
        _add_tracked(trial, x)
        if trial.inc.dim < trial.p:
            return False
        own = trial.plain_error(x)
        n1 = A.n + 1
        xi1 = trial.xi()
        if own > ap.theta1 * sig2 or xi1 / (n1 * D) > ap.theta2 * sig2:
            return False
        gain = savings(n1, trial.p, xi1, D, sig2, ap) - savings(A.n, A.p, A.xi(), D, sig2, ap)
        if gain <= savings(1, 0, 0.0, D, sig2, ap):
            return False
        A.inc, A.p, A.lost = trial.inc, trial.p, trial.lost
        return True

    def _place(self, a: int, t: int, rev: int):
        """Bottom-level node of frame ``t`` joining aspect ``a`` (before its row is stored)."""
        A = self.aspects[a]
        kappa = self.params.force.kappa
        k = len(A.pos)
        A.dirty = True
        last = A.members[-1] if A.members else None
        if last is not None and self.source_of[last] == self._source \
                and last >= self._run_start and t - last <= self.params.max_gap:
            sx = self._cs[t] - self._cs[last]
            sy = self._sn[t] - self._sn[last]
            h = math.atan2(sy, sx)
            A.edges.append((k - 1, k))
            A.heads.append(h)
            q = A.pos[-1]
            A.pos.append([q[0] + kappa * math.cos(h), q[1] + kappa * math.sin(h)])
        elif k:
            where = None
            if rev >= 0 and self.resolve(self.aspect_of[rev]) == a:
                where = A.members.index(rev)
                A.loops.append((where, k))
            else:
                c = A.inc.coeffs_
                if c.shape[1] == k + 1 and c.shape[0]:
                    dd = ((c[:, :k] - c[:, k:k + 1]) ** 2).sum(axis=0)
                    where = int(np.argmin(dd))
            if where is None:
                where = k - 1
            A.pos.append(list(A.pos[where]))
        else:
            A.pos.append([0.0, 0.0])
        A.members.append(t)

    def _transition(self, a: int, b: int, motion: float):
        lo, hi = min(a, b), max(a, b)
        s = 1.0 if a < b else -1.0
        tr = self.transitions.setdefault((lo, hi), [0.0, 0.0, 0])
        tr[0] += s * math.cos(motion)
        tr[1] += s * math.sin(motion)
        tr[2] += 1

    def _try_merge(self, a: int, b: int, sig2: float) -> int | None:
        """Merge aspects ``a`` and ``b`` if one eigenspace explains both (module docstring).
        Returns the id merged away, or None."""
        if self.aspects[b].old and not self.aspects[a].old or (
                b < a and self.aspects[a].old == self.aspects[b].old):
            a, b = b, a                                  # keep the map's / the older id
        A, B = self.aspects[a], self.aspects[b]
        if (A.old and B.old) or not math.isfinite(sig2) or A.n == 0 or B.n == 0:
            return None
        p = self.params
        ap = p.aspects
        D = self.D
        ia, ib = A.inc, B.inc
        M = np.column_stack([ia.basis_, ib.basis_, (ib.mean_ - ia.mean_)[:, None]])
        Q, R = np.linalg.qr(M)
        keep = np.abs(np.diag(R)) > 1e-10 * max(1.0, float(np.abs(np.diag(R)).max()))
        Q = Q[:, keep]
        Za = (Q.T @ ia.basis_) @ ia.coeffs_
        Zb = (Q.T @ ib.basis_) @ ib.coeffs_ + (Q.T @ (ib.mean_ - ia.mean_))[:, None]
        Z = np.concatenate([Za, Zb], axis=1)
        N = Z.shape[1]
        mu = Z.mean(axis=1)
        Bc = Z - mu[:, None]
        wv, V = np.linalg.eigh(Bc @ Bc.T)
        wv, V = np.clip(wv[::-1], 0.0, None), V[:, ::-1]
        lost = A.lost + B.lost
        base = savings(A.n, A.p, A.xi(), D, sig2, ap) + savings(B.n, B.p, B.xi(), D, sig2, ap)
        best = None
        for q in range(max(A.p, B.p), ap.max_dim + 1):
            if q > wv.size:
                break
            xi = float(wv[q:].sum()) + lost
            if xi / (N * D) > ap.theta2 * sig2:
                continue
            coef = V[:, :q].T @ Bc
            own = (Bc ** 2).sum(axis=0) - (coef ** 2).sum(axis=0)
            if own.max(initial=0.0) / D > ap.theta1 * sig2:
                continue
            s = savings(N, q, xi, D, sig2, ap)
            if s > base and (best is None or s > best[0]):
                best = (s, q)
        if best is None:
            return None
        q = best[1]
        keep_dim = min(q + p.guard_dim, wv.size)
        Vk = V[:, :keep_dim]
        basis = Q @ Vk
        coeffs = Vk.T @ Bc
        basis, coeffs = fix_signs(basis, coeffs)
        members = list(A.members) + list(B.members)
        perm = np.argsort(np.asarray(members), kind="stable")
        inc = IncrementalEigenspace(max_dim=keep_dim, n_pixels=D)
        inc.mean_ = ia.mean_ + Q @ mu
        inc.basis_ = np.ascontiguousarray(basis)
        inc.coeffs_ = np.ascontiguousarray(coeffs[:, perm])
        inc.eigenvalues_ = wv[:keep_dim] / N
        inc.n_seen_ = N
        # bottom level: b's nodes moved onto a's at their most similar pair
        na = A.n
        ca, cb = coeffs[:, :na], coeffs[:, na:]
        sub_a = np.arange(na)[:: max(1, na // 200)]
        sub_b = np.arange(B.n)[:: max(1, B.n // 200)]
        dd = ((ca[:, sub_a, None] - cb[:, None, sub_b]) ** 2).sum(axis=0)
        i, j = np.unravel_index(int(np.argmin(dd)), dd.shape)
        i, j = int(sub_a[i]), int(sub_b[j])
        pa, pb = np.asarray(A.pos, float), np.asarray(B.pos, float)
        pb = pb + (pa[i] - pb[j])
        pos = np.concatenate([pa, pb])[perm]
        inv = np.empty(N, np.int64)
        inv[perm] = np.arange(N)
        edges = [(int(inv[u]), int(inv[v])) for u, v in A.edges] + \
            [(int(inv[na + u]), int(inv[na + v])) for u, v in B.edges]
        loops = [(int(inv[u]), int(inv[v])) for u, v in A.loops] + \
            [(int(inv[na + u]), int(inv[na + v])) for u, v in B.loops] + \
            [(int(inv[i]), int(inv[na + j]))]
        A.inc = inc
        A.p = q
        A.lost = lost + float(wv[keep_dim:].sum())
        A.members = [members[k] for k in perm]
        A.pos = pos.tolist()
        A.edges = edges
        A.heads = A.heads + B.heads
        A.loops = loops
        A.dirty = True
        A.old = A.old or B.old
        del self.aspects[b]
        self.alias[b] = a
        for t in B.members:
            self.aspect_of[t] = a
        for (lo, hi), tr in list(self.transitions.items()):
            if b in (lo, hi):
                del self.transitions[(lo, hi)]
                u, v = (a if lo == b else lo), (a if hi == b else hi)
                if u == v:
                    continue
                s = 1.0 if u < v else -1.0
                if lo == b and hi != b:
                    pass
                nt = self.transitions.setdefault((min(u, v), max(u, v)), [0.0, 0.0, 0])
                nt[0] += s * tr[0]
                nt[1] += s * tr[1]
                nt[2] += tr[2]
        if self._cur == b:
            self._cur = a
        return b

    # ------------------------------------------------------------------ layouts
    def relayout(self, final: bool = False):
        """Re-anneal the bottom-level layouts of the aspects that changed."""
        from hierloc.topology import layout as anneal
        from hierloc.topology.hierarchy import loops_and_lengths

        p = self.params
        for a in sorted(self.aspects):
            A = self.aspects[a]
            if not A.dirty:
                continue
            n = A.n
            e = np.asarray(A.edges, np.int64).reshape(-1, 2)
            h = np.asarray(A.heads, float)
            app = A.inc.coeffs_[:A.p].T if A.p else None
            lp, ll = loops_and_lengths(app, e, np.asarray(A.members), p.loop)
            extra = np.asarray(A.loops, np.int64).reshape(-1, 2)
            loops, lengths = _with_revisits(lp, ll, extra, app, e)
            rng = np.random.default_rng(np.random.SeedSequence(
                int(self.rng.integers(0, 2**63 - 1)), spawn_key=(1, int(a))))
            if n == 1:
                A.layout = {"positions": np.zeros((1, 2)), "merged": np.zeros((0, 2), np.int64),
                            "loops": np.zeros((0, 2), np.int64)}
            else:
                lay = anneal(n, e, h, loops, p.force, rng, initial=np.asarray(A.pos, float),
                             loop_lengths=lengths)
                A.layout = {"positions": lay.positions, "merged": lay.merged, "loops": loops}
                A.pos = lay.positions.tolist()
            A.dirty = False


def _with_revisits(pairs, lengths, extra, app, edges):
    """The loop-closing springs of one online layout: the batch build's candidates
    ``pairs`` with their rest ``lengths`` (:func:`hierloc.topology.hierarchy.loops_and_lengths`;
    None: no rest lengths) and the revisits the mapper recognized, ``extra`` (k, 2), whose
    rest length is the one appearance suggests (:func:`~hierloc.topology.anneal.pair_lengths`),
    as for the candidates.  Pairs are sorted, de-duplicated (the shortest length kept) and
    self-pairs dropped.  Returns (pairs (m, 2), lengths (m,) or None)."""
    from hierloc.topology.anneal import pair_lengths, shortest_per_pair

    pr = np.asarray(pairs, np.int64).reshape(-1, 2)
    ln = None if lengths is None else np.asarray(lengths, float).reshape(-1)
    if len(extra):
        pr = np.concatenate([pr, extra])
        if ln is not None:
            ex = pair_lengths(app, edges, extra) if app is not None else np.zeros(len(extra))
            ln = np.concatenate([ln, ex])
    if len(pr) == 0:
        return pr, None
    uniq, out = shortest_per_pair(pr, np.zeros(len(pr)) if ln is None else ln)
    return uniq, (None if ln is None else out)


def _with_power(cp):
    return replace(cp, weight_power=cp.travel_weight_power)
