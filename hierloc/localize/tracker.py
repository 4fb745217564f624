"""The combined Bayesian tracker (``method="filter"``) over the hierarchical map.

Jogan et al., Sections 2 and 3.2: "short range readings from the odometry ... help us to calculate
a probabilistic function for the momentary positional estimate" (left there as future work);
Štivec et al., Section 3.2: the top level by the robust reconstruction errors in the aspects'
eigenspaces, the bottom level by the nearest training projection inside the aspect.  This
module joins the tested pieces of :mod:`hierloc.bayes`; its parameters are
:class:`~hierloc.localize.params.FilterParams`.  Per frame:

1. heading: the compass alignment of :mod:`hierloc.localize.align`, with the shift predicted
   from the last heading and the odometry turn always among the re-scored rotations, and (while
   tracking) a gate that refuses a compass jump of more than ``heading.gate`` columns; the
   rotations of :class:`~hierloc.localize.align.MatchCompass` compete
   (:meth:`~hierloc.localize.projector.QueryProjector.align_and_project`), while tracking by
   their evidence under the predicted aspect belief, ``log sum_a p'_a exp(-e_a / T)`` (the
   prediction of step 2 is made first), otherwise by their least robust aspect error.  While
   tracking, the compass shift is Kalman-filtered with the odometry turns
   (:class:`~hierloc.bayes.HeadingFilter`, ``heading.kalman``): the gate and window are
   centred on the filter's prediction, and a compass shift the filter takes is replaced, as
   the first candidate, by the filtered shift, the view rotated there by a fraction of a column
   too: under heavy occlusion the compass's shift alone is off by one to two columns per frame.
   The first frames also vote over all rotations (:class:`~hierloc.bayes.HeadingVote`,
   ``heading.vote``); a first heading the vote clearly outvotes restarts the filter at the
   vote's rotation.  While tracking, every robust projection of the frame also starts one
   hypothesis per aspect from the previous frame's coefficients (``track_coefficients``), and
   a view that is not clean is projected ``error_repeats`` times at every rotation, its errors
   the mean;
2. top level: :class:`~hierloc.bayes.AspectFilter` with a
   :class:`~hierloc.bayes.TransitionModel` over the top-level graph (adjacency = the map's top
   edges; aspect extent = training odometry path length inside the aspect per visit), predicted
   with the odometry distance d since the last frame.  The row of the aspect the particles are
   in is made position-aware (:class:`PathTransition`): every particle k (weight q_k) stands
   at path length ``s_k = s_f + o_k`` of the training path, s_f that of its nearest training
   frame f and o_k its offset from f along the path's direction of motion at f, in metres
   (:func:`path_offsets`; a particle that has driven past the last frame of its aspect lies
   beyond it, not at it, so that the particles at the end of an aspect can leave it); the
   robot moving d metres along the training path forwards or backwards (shares from the
   robot's direction of travel against the path's, :func:`forward_share`) lands in the aspect
   of the training frame at path length ``s_k +- d`` (a transitional frame: half in the aspect
   before it on the path, half in the one after); that row is
   ``(1 - mix) sum_k q_k p_k + mix W_row(d)`` (``mix`` = 0.2 of the floor-free graph walk W
   kept for leaving the path), plus the floor like every other row.  The plain graph model
   leaves the aspect at a constant rate wherever the robot is, so it lags one or two frames at
   every aspect boundary; this removes the lag.  Offsets are clipped to two median training
   steps.  The update uses the tempered
   :meth:`~hierloc.bayes.ErrorLikelihood.tempered_log_likelihood` calibrated on the map's
   ``aspect_errors`` (inlier mean squared errors of the training frames in every aspect) and
   the frames' aspect labels, of the query's inlier errors;
3. bottom level: :class:`~hierloc.bayes.ParticleFilter` in the MAP aspect's bottom-level
   layout; odometry steps rotated into the map frame with the compass heading, converted with
   the layout scale (metres per layout unit: median over the aspect's layout edges of training
   odometry distance / layout length); weights from the appearance distances of the query's
   robust coefficients to the members' coefficients (:class:`~hierloc.bayes.AppearanceLikelihood`
   calibrated per aspect) and a penalty on the distance to the nearest frame (``off_path``);
   particles hop to co-located frames of the aspect (``particle_hop``: two passes through a
   place the layout did not merge); systematic resampling at low ESS; reseeded from the aspect's
   training frames (weighted by the frame's appearance likelihood) when the MAP aspect changes;
4. kidnapping (``kidnap``, :class:`~hierloc.localize.params.TeleportParams`):
   :class:`~hierloc.bayes.KidnapPosterior`, the posterior probability that the robot reached
   its aspect through the transition floor (the filter's model of a teleport) within the last
   ``kidnap.window`` frames, run on the same transition matrix and likelihood as the aspect
   filter; a flag when it first exceeds ``kidnap.level``.  The aspect belief is not flattened
   (it already is the posterior of the model with teleports); fresh particles are injected
   only when the flag comes without a new MAP aspect; the compass gate opens for
   ``heading.gate_release`` frames (a teleported robot may face anywhere).  Inside the aspect
   the particles carry their own relocalization mixture (``relocalize``: a uniform arrival
   over the aspect's frames, redrawn where the view matches when it becomes more probable than
   the particles, on frames explained like training images only), which repairs a particle
   cloud that drifted off a distorted layout and a teleport within the aspect without calling
   it a kidnapping;
5. report (``overlap_reach``): aspects overlap in space (a place passed more than once, its
   passes often learned as different aspects, and the boundaries between consecutive aspects),
   and the particles hold frames of the MAP aspect only.  For a clean view the reported aspect
   and matched frame are those of the training frame nearest to the query in the map's global
   eigenspace (one space for all aspects, so the distances compare across them) among the
   frames co-located with the particles' frame
   (:meth:`~hierloc.localize.model.MapModel.overlap_match`); the aspect belief and the
   particles stay as they are.  Occluded views keep the particles' frame.

Without odometry the tracker runs on appearance alone: the transition uses the model's default
step, the particles only diffuse (by the median training step), and ``Tracker.warning`` (and
with it ``Localizer.warning``) says so.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hierloc.bayes import (
    AspectFilter,
    HeadingFilter,
    HeadingVote,
    KidnapPosterior,
    ParticleFilter,
    ParticleParams,
    TransitionModel,
)
from hierloc.bayes.resample import log_sum_exp
from hierloc.compass import turn_columns, wrap_shift
from hierloc.localize.estimate import Estimate, odometry_increments
from hierloc.localize.params import FilterParams

__all__ = ["Tracker", "aspect_extents", "layout_scales", "path_offsets", "map_tables",
           "NO_ODOMETRY_WARNING"]

NO_ODOMETRY_WARNING = ("no odometry: the filter runs on appearance alone (aspect transitions "
                       "by a default step, particles diffuse)")


def _runs(mask: np.ndarray, max_gap: int = 3) -> int:
    """Number of runs of True in ``mask``, gaps of at most ``max_gap`` frames bridged."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return 0
    return int(1 + np.sum(np.diff(idx) > max_gap + 1))


def aspect_extents(aspect_of_frame: np.ndarray, odometry: np.ndarray | None,
                   n_aspects: int) -> tuple[np.ndarray, float]:
    """(A,) path length (m) covered per visit of every aspect by the training run, and the
    median training step; from the odometry, or in frames (step 1) without it."""
    aof = np.asarray(aspect_of_frame)
    n = aof.size
    if odometry is not None and n >= 2:
        step = np.hypot(*np.diff(np.asarray(odometry, float)[:, :2], axis=0).T)
    else:
        step = np.ones(max(n - 1, 0))
    med = float(np.median(step[step > 0])) if np.any(step > 0) else 1.0
    ext = np.empty(n_aspects)
    for a in range(n_aspects):
        length = 0.5 * (step[aof[:-1] == a].sum() + step[aof[1:] == a].sum())
        visits = max(_runs(aof == a), 1)
        ext[a] = max(length / visits, med)
    return ext, med


def layout_scales(model) -> np.ndarray:
    """(A,) metres per layout unit of every aspect's bottom-level layout: the median over its
    layout edges of training odometry distance / layout length (global median as fallback;
    1 without odometry)."""
    hmap = model.map
    A = model.A
    out = np.full(A, np.nan)
    if hmap.odometry is None:
        return np.ones(A)
    xy = np.asarray(hmap.odometry, float)[:, :2]
    ratios_all = []
    for a in range(A):
        e = np.asarray(hmap.bottom[a].edges, dtype=np.int64).reshape(-1, 2)
        if e.size == 0:
            continue
        pos = model.members_pos[a]
        lay = model.layout[a]
        ll = np.linalg.norm(lay[e[:, 1]] - lay[e[:, 0]], axis=1)
        od = np.linalg.norm(xy[pos[e[:, 1]]] - xy[pos[e[:, 0]]], axis=1)
        ok = (ll > 1e-12) & (od > 1e-9)
        if ok.any():
            r = od[ok] / ll[ok]
            out[a] = float(np.median(r))
            ratios_all.append(r)
    fallback = float(np.median(np.concatenate(ratios_all))) if ratios_all else 1.0
    out[~np.isfinite(out)] = fallback
    return out


class PathTransition(TransitionModel):
    """A :class:`~hierloc.bayes.TransitionModel` whose row of one aspect can be replaced for
    the next :meth:`matrix` call (the particle-informed row, module docstring)."""

    def set_row(self, aspect: int | None, row: np.ndarray | None) -> None:
        object.__setattr__(self, "_row", None if aspect is None else (int(aspect), row))

    def matrix(self, distance=None) -> np.ndarray:
        t = super().matrix(distance)
        r = getattr(self, "_row", None)
        if r is not None:
            a, row = r
            new = row + self.floor
            t[a] = new / new.sum()
        return t


def path_lengths(odometry: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) cumulative training path length (m; frame counts without odometry)."""
    if odometry is None or n < 2:
        return np.arange(n, dtype=np.float64)
    step = np.hypot(*np.diff(np.asarray(odometry, float)[:, :2], axis=0).T)
    return np.r_[0.0, np.cumsum(step)]


def path_directions(odometry: np.ndarray | None, headings: np.ndarray) -> np.ndarray:
    """(n,) direction of the training robot's motion at every frame in the map frame (radians):
    the compass heading of the frame plus the direction, in the robot frame, of the odometry
    step to the next frame (the last frame: the step into it).  NaN where the step has no
    length or without odometry."""
    h = np.asarray(headings, dtype=np.float64)
    out = np.full(h.size, np.nan)
    if odometry is None or h.size < 2:
        return out
    inc = odometry_increments(odometry)
    step = np.r_[inc[1:], inc[-1:]]            # the step out of frame f (into it, last frame)
    body = np.arctan2(step[:, 1], step[:, 0])
    body[-1] = np.arctan2(inc[-1, 1], inc[-1, 0]) - inc[-1, 2]   # in the last frame's own frame
    moving = np.hypot(step[:, 0], step[:, 1]) > 0
    out[moving] = h[moving] + body[moving]
    return out


def path_offsets(particles: np.ndarray, frame_xy: np.ndarray, path_dir: np.ndarray,
                 scale: float, limit: float) -> np.ndarray:
    """(N,) offset in metres of every particle from its nearest training frame along the
    direction of the training robot's motion there: ``(x_k - l_f) . (cos t_f, sin t_f)``
    times the layout's scale (metres per layout unit), clipped to ``[-limit, limit]``.
    ``particles`` and ``frame_xy`` (N, 2) are layout positions of the particles and of their
    nearest frames (the layout is in the map frame of the compass headings, like ``path_dir``,
    (N,) radians); 0 where the direction is unknown (NaN: no odometry, or no motion)."""
    t = np.asarray(path_dir, dtype=np.float64)
    dx = np.asarray(particles, dtype=np.float64) - np.asarray(frame_xy, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        off = (dx[:, 0] * np.cos(t) + dx[:, 1] * np.sin(t)) * float(scale)
    return np.clip(np.where(np.isfinite(off), off, 0.0), -limit, limit)


def forward_share(direction: float | None, path_dir: np.ndarray, floor: float) -> np.ndarray:
    """Share of the belief in a training frame that moves forwards along the training path,
    from the robot's direction of motion and the path's at the frame (both in the map frame):
    ``0.5 (1 + cos(difference))`` clipped to ``[floor, 1 - floor]``; 0.5 where either
    direction is unknown."""
    if direction is None:
        return np.full(path_dir.shape, 0.5)
    c = np.cos(direction - path_dir)
    f = np.where(np.isfinite(c), 0.5 * (1.0 + c), 0.5)
    return np.clip(f, floor, 1.0 - floor)


def colocated_frames(coeffs: np.ndarray, separation: int = 3,
                     block: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Training frames of other passes that look like every training frame, as CSR arrays
    ``(indptr (n+1,), indices)``: the frames g more than ``separation`` frames away in capture
    order whose global coefficients lie within one step of frame f's (the same place on
    another pass; Štivec et al. Sect. 2.3 closes loops at a far stricter level).  The step is
    the median distance between consecutive frames, but at most the median over the frames
    of the distance to their second-nearest frame in appearance: on a dense drive those are
    the frames before and after and the two agree, while on a sparse capture or a tour
    consecutive frames may be different places, and one step along the capture order would
    make most of the map co-located."""
    c = np.asarray(coeffs, dtype=np.float64)
    n = c.shape[0]
    if n < 2:
        return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    sq = np.einsum("ij,ij->i", c, c)
    idx = np.arange(n)
    if block is None:
        block = max(1, 4_000_000 // n)        # about 32 MB of distances at a time

    def blocks():                             # blocks of rows: memory O(block n), not O(n^2)
        for lo in range(0, n, block):
            hi = min(lo + block, n)
            d2 = sq[lo:hi, None] + sq[None, :] - 2.0 * (c[lo:hi] @ c.T)
            d2[np.arange(hi - lo), idx[lo:hi]] = np.inf
            yield lo, hi, d2

    k = min(1, n - 2)                         # the second-nearest (the nearest of 2 frames)
    second = np.concatenate([np.partition(d2, k, axis=1)[:, k] for _, _, d2 in blocks()])
    step = float(np.median(np.linalg.norm(np.diff(c, axis=0), axis=1)))
    step2 = min(step * step, float(np.median(np.maximum(second, 0.0))))
    rows, cols = [], []
    for lo, hi, d2 in blocks():
        near = (d2 <= step2) & (np.abs(idx[lo:hi, None] - idx[None, :]) > separation)
        r, k = np.nonzero(near)
        rows.append(r + lo)
        cols.append(k)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    indptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=n))].astype(np.int64)
    return indptr, cols.astype(np.int64)


def aspect_hops(ptr: np.ndarray, idx: np.ndarray, members_pos: np.ndarray, local: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The co-located frames (:func:`colocated_frames`, positions in the map's frame list) of
    one aspect's members that are members too, as CSR over the members' local indices."""
    m = members_pos.size
    cnt = ptr[members_pos + 1] - ptr[members_pos]
    src = np.repeat(np.arange(m), cnt)
    off = np.arange(src.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    g = idx[np.repeat(ptr[members_pos], cnt) + off]
    inside = np.zeros(local.size, dtype=bool)
    inside[members_pos] = True
    keep = inside[g]
    src, g = src[keep], g[keep]
    indptr = np.r_[0, np.cumsum(np.bincount(src, minlength=m))].astype(np.int64)
    return indptr, local[g].astype(np.int64)


def labelled_sides(aspect_of_frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) aspect of the labelled frame at or before, and at or after, every training frame
    in capture order (the other side where there is none)."""
    aof = np.asarray(aspect_of_frame)
    lab = np.flatnonzero(aof >= 0)
    idx = np.arange(aof.size)
    j = np.searchsorted(lab, idx, side="right") - 1
    prev = aof[lab[np.clip(j, 0, lab.size - 1)]]
    k = np.searchsorted(lab, idx, side="left")
    nxt = aof[lab[np.clip(k, 0, lab.size - 1)]]
    prev = np.where(j < 0, nxt, prev)
    return prev, nxt


def map_tables(model) -> dict:
    """What the tracker derives from the map alone, computed once per
    :class:`~hierloc.localize.model.MapModel` (kept in its ``tables``) and shared by every
    :class:`Tracker` on it, so that a reset costs nothing per stored frame: the aspects'
    extents and the median training step (:func:`aspect_extents`), the training path's
    lengths, labelled sides and directions (:func:`path_lengths`, :func:`labelled_sides`,
    :func:`path_directions`), every aspect's particle hops (:func:`colocated_frames`,
    :func:`aspect_hops`), the layout scales (:func:`layout_scales`) and the aspects'
    appearance likelihoods.  The arrays are read-only."""
    t = model.tables.get("tracker")
    if t is None:
        A = model.A
        ext, med = aspect_extents(model.aof, model.map.odometry, A)
        prev, nxt = labelled_sides(model.aof)
        co_ptr, co_idx = colocated_frames(model.g_coeffs)
        t = {"extents": ext, "median_step": med,
             "path_s": path_lengths(model.map.odometry, model.n),
             "path_prev": prev, "path_next": nxt,
             "path_dir": path_directions(model.map.odometry, model.map.headings),
             "hops": [aspect_hops(co_ptr, co_idx, model.members_pos[a], model.local)
                      for a in range(A)],
             "scales": layout_scales(model),
             "appearance": [model.appearance(a) for a in range(A)]}
        for v in (ext, t["path_s"], prev, nxt, t["path_dir"], t["scales"],
                  *(x for h in t["hops"] for x in h)):
            v.setflags(write=False)
        model.tables["tracker"] = t
    return t


class Tracker:
    """State of the combined filter for one :class:`~hierloc.localize.Localizer`."""

    def __init__(self, model, params: FilterParams, rng, projector):
        self.m = model
        self.p = params
        self.rng = rng
        self.projector = projector
        self.warning: str | None = None
        A = model.A
        adj = np.zeros((A, A), dtype=bool)
        te = np.asarray(model.map.top_edges, dtype=np.int64).reshape(-1, 2)
        if te.size:
            adj[te[:, 0], te[:, 1]] = True
            adj[te[:, 1], te[:, 0]] = True
        t = map_tables(model)
        ext, self.median_step = t["extents"], t["median_step"]
        self.transition = PathTransition(adj, ext, floor=params.transition_floor)
        self.walk = TransitionModel(adj, ext, floor=0.0)   # the graph walk without the floor
        self.path_s = t["path_s"]
        self.path_prev, self.path_next = t["path_prev"], t["path_next"]
        self.path_dir = t["path_dir"]
        self.hops = t["hops"]
        self.mix = 0.2
        self.scales = t["scales"]
        self.appearance = t["appearance"]
        self.af = AspectFilter(self.transition)
        self.pf = ParticleFilter(ParticleParams(n_particles=params.n_particles,
                                                hop_rate=params.particle_hop,
                                                off_path=params.off_path))
        self.kidnap = KidnapPosterior(A, window=params.kidnap.window, level=params.kidnap.level,
                                      confirm=params.kidnap.confirm)
        self.kidnap_posterior = 0.0
        self.diffuse = replace(params.motion, position_sigma=max(params.motion.position_sigma,
                                                                 self.median_step))
        self.heading_filter = None if params.heading.kalman is None else \
            HeadingFilter(int(model.shape[1]), params.heading.kalman)
        self._measured = (0.0, 0.0, None)     # the compass's (shift, variance, filtered)
        self.aspect: int | None = None
        self.shift: float | None = None
        self.heading: float | None = None
        self.since_flag = 10 ** 9
        self.n_steps = 0
        self.vote = HeadingVote(int(model.shape[1])) if params.heading.vote > 0 and \
            model.matcher is not None else None
        self.prev_coeffs = None
        self._restart = None

    def _heading_vote(self, img, turn: float, shift) -> float | None:
        """Add the frame to the startup heading vote (its first ``heading.vote`` frames;
        :class:`~hierloc.bayes.HeadingVote`).  Returns the vote's rotation where, from the
        second frame on, it lies outside the heading gate of the frame's committed ``shift``
        and outvotes it by more than any one frame could; else None."""
        v = self.vote
        if v is None or v.frames >= self.p.heading.vote or self.p.heading.gate is None:
            return None
        v.add(self.m.matcher.best_scores(img), turn)
        if v.frames < 2:
            return None
        best = v.best()
        far = abs(wrap_shift(best - float(shift), self.m.shape[1])) > self.p.heading.gate
        return best if far and v.decisive(shift) else None

    def _path_row(self, dist, od=None):
        """The particle-informed transition row of the particles' aspect (or (None, None))."""
        a = self.aspect
        if a is None:
            return None, None
        d = self.transition.step_without_odometry if dist is None else dist
        near = self.pf.nearest_frames
        q = self.pf.weights
        pos = self.m.members_pos[a][near]        # every particle's nearest training frame
        s0 = self.path_s[pos] + path_offsets(self.pf.particles, self.m.layout[a][near],
                                             self.path_dir[pos], self.scales[a],
                                             2.0 * self.median_step)
        s = self.path_s
        direction = None
        if od is not None and self.heading is not None and np.hypot(od[0], od[1]) > 0:
            direction = self.heading + float(np.arctan2(od[1], od[0]))
        fwd = forward_share(direction, self.path_dir[pos], self.p.direction_floor)
        row = np.zeros(self.m.A)
        for target, share in ((s0 + d, fwd), (s0 - d, 1.0 - fwd)):
            j = np.clip(np.searchsorted(s, target), 1, s.size - 1)
            j = np.where(np.abs(s[j - 1] - target) <= np.abs(s[j] - target), j - 1, j)
            # a transitional frame lies between the aspects before and after it on the path
            # (Štivec et al. Sect. 2.2): half to each (a labelled frame gives both halves to its
            # own)
            w = 0.5 * q * share
            row += np.bincount(self.path_prev[j], weights=w, minlength=self.m.A)
            row += np.bincount(self.path_next[j], weights=w, minlength=self.m.A)
        # the graph part without the floor: PathTransition adds the floor once, so that every
        # entry of every row holds exactly the floor's share (the kidnap model of
        # KidnapPosterior); a floored base here hid 0.2 floor of teleport mass in the walk
        base = self.walk.matrix(dist)[a]
        return a, (1.0 - self.mix) * row / max(row.sum(), 1e-300) + self.mix * base

    def _fuse(self, tracking: bool):
        """The ``fuse`` hook of :meth:`QueryProjector.align_and_project` for this frame: the
        compass's shift z and its variance r (clean view or not) go to the heading filter
        without committing; the view is then projected at the shift the filter would give
        (while tracking; None if it would refuse z) or at z itself (otherwise).  The
        measurement is kept in ``self._measured`` for :meth:`_commit_heading`."""
        hf, hp = self.heading_filter, self.p.heading.kalman

        def fuse(z, x):
            r = hp.clean_var if self.m.is_clean_anywhere(x) else hp.noise_var
            h = hf.peek(z, r) if tracking and hf.ready else float(z)
            self._measured = (float(z), r, h)
            return h
        return fuse

    def _commit_heading(self, tracking: bool, shift: float) -> None:
        """Commit the winning rotation ``shift`` of the frame to the heading filter: the
        compass's measurement when its filtered rotation won, the winner otherwise (an outlier
        for the filter, unless it agrees with the prediction)."""
        hf = self.heading_filter
        z, r, h = self._measured
        if not (tracking and hf.ready):
            hf.reset(shift, r)
        else:
            hf.update(z if h is not None and shift == h else shift, r)

    def transition_base(self, dist):
        return TransitionModel.matrix(self.transition, dist)

    def _rotation_evidence(self):
        """Score of a candidate rotation of the query: ``log sum_a p'_a exp(-e_a / T)`` with the
        predicted belief ``p'`` and the errors ``e`` of that rotation in every aspect, at one
        temperature per frame (the tempered one of the first candidate, the compass's).  The
        rotation of least error over all aspects wins wherever the belief is spread; where it
        is concentrated, a rotation that fits only aspects the belief rules out has to fit
        them better by ``T log`` of the belief ratio (module docstring, step 1)."""
        lp = self.af.log_posterior
        temp = []

        def score(res, tq):
            e = res.inlier_errors
            if not temp:
                temp.append(self.m.lik.frame_temperature(e))
            with np.errstate(invalid="ignore"):
                z = np.where(np.isfinite(e), -e / temp[0], -np.inf)
            return float(log_sum_exp(lp + z))
        return score

    # ------------------------------------------------------------------ one frame
    def step(self, img: np.ndarray, od: np.ndarray | None):
        """One frame: ``img`` (H, W) and the odometry increment ``od`` or None.

        The frame may be one of the map's training views
        (:meth:`~hierloc.localize.model.MapModel.recognize`); a recognized view is
        reported as that frame (step 5).  Its rotation: the training image itself is projected
        at the recognized rotation alone (the heading filter fuses it as any other
        measurement); another recognized view, which the compass agrees with, is aligned as
        any other, and if the tracker's prediction and gate then put it more than a column
        from the recognized rotation, the tracker stands and the view is not reported as
        recognized."""
        m, p = self.m, self.p
        hp = p.heading
        w = m.shape[1]
        rec = m.recognize(img, compass_free=False)
        if od is None and self.n_steps > 0:
            self.warning = NO_ODOMETRY_WARNING
        # 1. heading, with the prediction from the last heading and the odometry turn
        predicted = None
        gate = None
        # tracking: odometry, and no kidnap flagged lately (without odometry the turn is
        # unknown; after a flag the robot may face anywhere)
        tracking = self.shift is not None and od is not None and \
            self.since_flag > hp.gate_release
        hf = self.heading_filter
        turn = 0.0 if od is None else float(od[2])
        turned = turn_columns(turn, w)
        if self.shift is not None:
            predicted = self.shift + turned
            if hf is not None and tracking and hf.ready:
                predicted = hf.predict(turn)
            if tracking:
                gate = hp.gate
        restart = self._restart
        self._restart = None
        if restart is not None:
            # the last frame's heading was outvoted by the startup vote: what was built on it
            # (the aspect belief, the particles, the teleport posterior) starts again, at the
            # vote's rotation moved by this frame's turn
            self.af.reset()
            self.kidnap.reset()
            self.aspect = None
            predicted = float(wrap_shift(restart + turned, w))
            if hf is not None:
                hf.reset(predicted, hp.kalman.noise_var)
        # 2. top level: the prediction first, so that the rotations can compete by their
        # evidence under the predicted belief
        dist = None if od is None else float(np.hypot(od[0], od[1]))
        self.transition.set_row(*self._path_row(dist, od))
        t_mat = self.transition.matrix(dist)
        self.af.predict(dist)
        select = self._rotation_evidence() if gate is not None else None
        fuse = None if hf is None else self._fuse(tracking)
        init = self.prev_coeffs if p.track_coefficients and tracking and restart is None \
            else None
        # the training image itself: its recognized rotation alone; a recognized view the
        # compass agrees with is aligned as any other, with the tracker's prediction, gate
        # and candidates
        fix = rec is not None and not rec.by_compass
        compass = None if not fix else (rec.aligned, rec.shift, rec.heading)
        shift, heading, res, _ = self.projector.align_and_project(
            img, predicted, hp.window, gate, hp.gate_margin, select, fuse,
            hf is not None and hp.kalman.subcolumn, init, compass=compass, fixed=fix)
        if rec is not None and abs(wrap_shift(shift - rec.shift, w)) > 1.0:
            # the tracker's own alignment (its prediction and gate) put the view elsewhere:
            # its heading and belief stand, and the view is not reported as recognized
            rec = None
        self.prev_coeffs = res.coeffs
        if hf is not None:
            self._commit_heading(tracking, shift)
        err = res.inlier_errors
        self.last_errors = err
        ll = m.lik.tempered_log_likelihood(err, p.occluded_outlier, p.relocalize_surprise)
        self.af.update(ll)
        a = self.af.map_estimate
        # 3. bottom level inside the MAP aspect
        c = m.match_coeffs(a, res, self.projector.last_aligned)
        _, d_app = m.nearest(c, m.a_coeffs[a], m.a_sq[a])
        fll = self.appearance[a].log_likelihood(d_app)
        fw = np.exp(fll - fll.max())
        reseeded = a != self.aspect
        # only a frame explained like the training images the appearance likelihood was
        # calibrated on (not a heavily occluded one) may relocalize the particles
        plausible = m.lik.surprise(err) <= p.relocalize_surprise
        if reseeded:
            self.pf.seed_from_frames(m.layout[a], self.rng, appearance=self.appearance[a],
                                     frame_weights=fw, frame_ids=m.map.aspects[a].members,
                                     hops=self.hops[a])
            self.aspect = a
        else:
            if od is not None:
                self.pf.predict(od, self.heading, self.scales[a], p.motion, self.rng)
            else:
                self.pf.predict(np.zeros(3), heading, self.scales[a], self.diffuse, self.rng)
            self.pf.update(d_app, self.rng, arrival=p.relocalize if plausible else 0.0,
                           arrival_level=p.relocalize_level)
        # 4. kidnapping: the posterior of a recent arrival through the transition floor
        # (KidnapPosterior); the belief already is the posterior of that model, so nothing is
        # flattened
        flag, frac = self.kidnap.step(t_mat, self.transition.kidnap_prior, ll)
        self.kidnap_posterior = frac
        reported = self.kidnap.confirmed
        if flag and not reseeded:
            self.pf.inject(frac, self.rng, frame_weights=fw)
        self.since_flag = 0 if flag else self.since_flag + 1
        self.shift, self.heading = shift, heading
        self._restart = self._heading_vote(img, turn, shift)
        if rec is not None:
            self._restart = None      # a recognized view's rotation is not outvoted
        self.n_steps += 1
        est = self.pf.estimate()
        post = self.af.posterior
        # 5. what is reported: the particles' frame in the MAP aspect, or where aspects
        # overlap a co-located frame of another aspect nearer to a clean view, or else the
        # recognized training view; the training image itself is always reported as itself
        rep_a, frame_id, position = a, int(est.frame_id), np.asarray(est.position, float)
        pick = None if rec is not None and rec.match.identical else m.overlap_match(
            a, int(m.members_pos[a][est.frame]), self.projector.last_aligned, p.overlap_reach)
        if rec is not None and pick is None:
            # a recognized view is that training frame, in its aspect (a transitional frame:
            # that of the nearest labelled frame by appearance), at that member's position
            rep_a, frame_id = rec.aspect, int(m.map.frames[rec.frame])
            position = m.layout[rep_a][m.local[rec.member]].astype(float)
        elif pick is not None:
            rep_a, j = pick
            frame_id = int(m.map.frames[j])
            position = m.layout[rep_a][m.local[j]].astype(float)
        return Estimate(int(rep_a), post, frame_id, float(heading), position, bool(reported),
                        float(post[rep_a]))
