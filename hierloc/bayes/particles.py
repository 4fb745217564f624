"""Particle filter for the position inside the current visual aspect.

Štivec et al., Section 3.2 localizes at the bottom level by "comparing the projection w^U to
projections of training images belonging to the corresponding visual aspect"; Jogan et al.,
Sections 2 and 3.2, adds short-range odometry for "a probabilistic function for the momentary
positional estimate" (this project's design of that future work).  Here that estimate is a
particle filter in the aspect's bottom-level layout frame:

* state: N particles, positions (N, 2) in layout units, each with its nearest training frame
  (an index into the aspect's frames) and a log weight;
* predict: the odometry step (dx, dy) in the robot frame is rotated into the map frame by the
  robot's compass heading (the layouts are drawn in the compass-aligned map frame), converted
  to layout units by ``scale`` (metres per layout unit), applied to all particles at once, with
  per-particle noise on length and direction and an isotropic jitter;
* update: the distances from the query's projection to every training frame's projection are
  turned into per-frame log-likelihoods (:class:`AppearanceLikelihood`), and each particle
  takes that of its nearest training frame (or a kernel interpolation over its nearest
  frames); systematic resampling when the effective sample size drops below
  ``ess_fraction * N``; optionally a relocalization mixture (``update(..., arrival=eps)``):
  with probability eps per frame the robot is anywhere among the aspect's frames, and when
  that part's posterior beats the particles they are redrawn where the view matches (mixture /
  sensor-resetting MCL);
* estimate: weighted mean position, the training frame holding the most weight, spread.

The odometry heading change ``dtheta`` is not needed for the translation (the compass gives
the heading); it is accepted with the step for completeness and widens the direction noise by
``|dtheta| * noise.turn_sigma``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from hierloc._util import HierlocError, as_generator
from hierloc.bayes.resample import (
    effective_sample_size,
    log_sum_exp,
    systematic_resample,
)

__all__ = [
    "NO_NOISE",
    "AppearanceLikelihood",
    "MotionNoise",
    "ParticleEstimate",
    "ParticleFilter",
    "ParticleParams",
]


def _pos_float(x, name: str, allow_zero: bool = True) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise HierlocError(f"{name}: expected a number, got {x!r}") from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise HierlocError(f"{name}: expected a {'non-negative' if allow_zero else 'positive'} "
                           f"finite number, got {x!r}")
    return v


@dataclass(frozen=True)
class MotionNoise:
    """Odometry noise of one predict step (per particle, independent Gaussians).

    length_sigma : relative standard deviation of the travelled length (default 0.1).
    heading_sigma : standard deviation of the direction of travel in radians, compass error
        included (default 0.05).
    turn_sigma : extra direction standard deviation per radian of odometry turn (default 0.1).
    position_sigma : isotropic jitter in metres added every step (default 0.02), which also
        keeps resampled copies apart.
    """

    length_sigma: float = 0.1
    heading_sigma: float = 0.05
    turn_sigma: float = 0.1
    position_sigma: float = 0.02

    def __post_init__(self):
        for name in ("length_sigma", "heading_sigma", "turn_sigma", "position_sigma"):
            object.__setattr__(self, name, _pos_float(getattr(self, name), f"MotionNoise.{name}"))


#: no noise at all (for oracles and replay)
NO_NOISE = MotionNoise(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ParticleParams:
    """Parameters of :class:`ParticleFilter`.

    n_particles : number of particles N (default 500).
    ess_fraction : resample (systematic) when ESS < ess_fraction * N (default 0.5).
    interpolation : ``"nearest"`` (default): a particle takes the log-likelihood of its nearest
        training frame; ``"kernel"``: a Gaussian-kernel average (in likelihood, over its
        ``kernel_neighbours`` nearest frames, bandwidth = the median nearest-neighbour spacing
        of the frames in the layout) of the frames' likelihoods.
    kernel_neighbours : frames used by the kernel (default 4).
    hop_rate : probability per :meth:`ParticleFilter.predict` that a particle whose nearest
        frame has co-located frames (``hops`` of :meth:`ParticleFilter.seed_from_frames`: the
        same place on another pass, which the layout may hold apart when the force model did
        not close that loop) moves to one of them, keeping its offset (default 0: off).
    off_path : standard deviation, in units of the frames' median layout spacing, of a
        Gaussian penalty on a particle's distance to its nearest frame (default None: off).
        The training frames lie on the paths the robot drives; a particle that odometry moved
        off every mapped path (past the end of a pass whose layout turns away) keeps the
        likelihood of the last frame it passed without it.
    """

    n_particles: int = 500
    ess_fraction: float = 0.5
    interpolation: str = "nearest"
    kernel_neighbours: int = 4
    hop_rate: float = 0.0
    off_path: float | None = None

    def __post_init__(self):
        n = self.n_particles
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise HierlocError(f"ParticleParams.n_particles: expected a positive integer, got "
                               f"{n!r}")
        f = _pos_float(self.ess_fraction, "ParticleParams.ess_fraction")
        if f > 1:
            raise HierlocError(f"ParticleParams.ess_fraction: expected a number in [0, 1], got "
                               f"{f}")
        object.__setattr__(self, "ess_fraction", f)
        if self.interpolation not in ("nearest", "kernel"):
            raise HierlocError(f"ParticleParams.interpolation: expected 'nearest' or 'kernel', "
                               f"got {self.interpolation!r}")
        k = self.kernel_neighbours
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise HierlocError(f"ParticleParams.kernel_neighbours: expected a positive integer, "
                               f"got {k!r}")
        h = _pos_float(self.hop_rate, "ParticleParams.hop_rate")
        if h > 1:
            raise HierlocError(f"ParticleParams.hop_rate: expected a probability in [0, 1], got "
                               f"{h}")
        object.__setattr__(self, "hop_rate", h)
        if self.off_path is not None:
            object.__setattr__(self, "off_path",
                               _pos_float(self.off_path, "ParticleParams.off_path", False))


@dataclass(frozen=True)
class AppearanceLikelihood:
    """Per-frame log-likelihood from appearance distances.

    For distances d_k (m,) from the query's projection to the projections of the aspect's m
    training frames::

        log l_k = -(d_k^2 - d_min^2) / (2 s^2),   s^2 = sigma^2 + d_min^2

    ``sigma`` (:meth:`calibrate`) is the median distance of a training projection to its
    nearest other training projection, i.e. how far apart neighbouring places look; a query
    between two frames is about sigma/2 from both.  ``d_min`` (the best match's distance)
    widens the kernel for a query that matches nothing well (occlusion, illumination), so a
    poor frame cannot make the particles overconfident.  sigma = 0 gives a purely self-scaled
    kernel.
    """

    sigma: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "sigma", _pos_float(self.sigma, "AppearanceLikelihood.sigma"))

    @classmethod
    def calibrate(cls, train_projections) -> AppearanceLikelihood:
        """sigma = median nearest-neighbour distance among the training projections (m, k)."""
        x = np.asarray(train_projections, dtype=float)
        if x.ndim == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[0] < 2 or not np.all(np.isfinite(x)):
            raise HierlocError(f"AppearanceLikelihood.calibrate: expected finite (m, k) "
                               f"projections with m >= 2, got shape {x.shape}")
        d, _ = cKDTree(x).query(x, k=2)
        return cls(float(np.median(d[:, 1])))

    def log_likelihood(self, distances) -> np.ndarray:
        """(m,) per-frame log-likelihoods (maximum 0 at the best match)."""
        d = np.asarray(distances, dtype=float)
        if d.ndim != 1 or d.size == 0 or not np.all(np.isfinite(d)) or (d < 0).any():
            raise HierlocError(f"appearance_distances: expected non-negative finite distances "
                               f"(m,), got shape {d.shape}")
        dmin = float(d.min())
        s2 = self.sigma ** 2 + dmin ** 2
        if s2 == 0:  # an exact match and no calibration: that frame only
            return np.where(d == 0, 0.0, -np.inf)
        return -(d ** 2 - dmin ** 2) / (2.0 * s2)


@dataclass(frozen=True)
class ParticleEstimate:
    """Result of :meth:`ParticleFilter.estimate`.

    position : (2,) weighted mean in layout units.
    frame : local index (into the aspect's frames) of the training frame whose particles hold
        the most weight; ``frame_id`` its id (``frame_ids[frame]`` if given, else ``frame``).
    frame_weight : that weight.
    spread : ``sqrt(trace(weighted covariance))`` in layout units.
    ess : effective sample size.
    """

    position: np.ndarray
    frame: int
    frame_id: int
    frame_weight: float
    spread: float
    ess: float


class ParticleFilter:
    """Particles inside one aspect's bottom-level layout (see the module docstring).

    Use: ``seed_from_frames`` (or ``reseed`` when the aspect changes), then per frame
    ``predict`` and ``update``; ``estimate`` at any time; ``inject`` for kidnap recovery.
    """

    def __init__(self, params: ParticleParams | None = None):
        self.params = ParticleParams() if params is None else params
        if not isinstance(self.params, ParticleParams):
            raise HierlocError("ParticleFilter: params must be a ParticleParams")
        self._frames_xy = None
        self.last_log_evidence = 0.0
        self.last_arrival_posterior = 0.0

    # ------------------------------------------------------------------ state

    def _need_seed(self):
        if self._frames_xy is None:
            raise HierlocError("ParticleFilter: call seed_from_frames() first")

    @property
    def particles(self) -> np.ndarray:
        """(N, 2) positions in layout units (a copy)."""
        self._need_seed()
        return self._x.copy()

    @property
    def nearest_frames(self) -> np.ndarray:
        """(N,) local index of each particle's nearest training frame."""
        self._need_seed()
        return self._near.copy()

    @property
    def log_weights(self) -> np.ndarray:
        """(N,) normalized log weights."""
        self._need_seed()
        return self._lw.copy()

    @property
    def weights(self) -> np.ndarray:
        self._need_seed()
        w = np.exp(self._lw)
        return w / w.sum()

    @property
    def ess(self) -> float:
        self._need_seed()
        return effective_sample_size(self._lw)

    @property
    def frame_positions(self) -> np.ndarray:
        self._need_seed()
        return self._frames_xy.copy()

    def _assign(self) -> None:
        self._dist, self._near = self._tree.query(self._x, k=1)
        self._near = np.asarray(self._near, dtype=np.intp)

    # ------------------------------------------------------------------ seeding

    def seed_from_frames(self, layout_positions, rng, spread: float | None = None, *,
                         appearance: AppearanceLikelihood | None = None,
                         frame_weights=None, frame_ids=None, hops=None) -> None:
        """Place N particles around the aspect's training frames.

        layout_positions : (m, 2) layout positions of the aspect's training frames.
        rng : numpy Generator (or seed).
        spread : standard deviation (layout units) of the Gaussian scatter around each chosen
            frame; None: half the median nearest-neighbour spacing of the frames (0 if m = 1).
        appearance : the aspect's calibrated :class:`AppearanceLikelihood` (None: sigma = 0).
        frame_weights : (m,) non-negative weights for choosing frames (None: uniform); e.g. the
            appearance likelihood of the current frame, to reseed where the view matches.
        frame_ids : (m,) ids reported by :meth:`estimate` (e.g. dataset frame indices).
        hops : None, or ``(indptr (m+1,), indices)`` in CSR form: the frames co-located with
            every frame (local indices), for ``ParticleParams.hop_rate``.
        """
        rng = as_generator(rng)
        xy = np.asarray(layout_positions, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1 or not np.all(np.isfinite(xy)):
            raise HierlocError(f"layout_positions: expected finite (m, 2) positions, got shape "
                               f"{xy.shape}")
        m = xy.shape[0]
        tree = cKDTree(xy)
        if m > 1:
            dnn, _ = tree.query(xy, k=2)
            spacing = float(np.median(dnn[:, 1]))
        else:
            spacing = 0.0
        spread = 0.5 * spacing if spread is None else _pos_float(spread, "spread")
        if appearance is None:
            appearance = AppearanceLikelihood()
        if not isinstance(appearance, AppearanceLikelihood):
            raise HierlocError("appearance: expected an AppearanceLikelihood or None")
        if frame_ids is None:
            ids = np.arange(m)
        else:
            ids = np.asarray(frame_ids)
            if ids.shape != (m,) or not np.issubdtype(ids.dtype, np.integer):
                raise HierlocError(f"frame_ids: expected ({m},) integers, got {ids.shape} "
                                   f"{ids.dtype}")
        self._hops = None if hops is None else self._check_hops(hops, m)
        self._frames_xy = xy.copy()
        self._tree = tree
        self._spacing = spacing if spacing > 0 else 1.0
        self._spread = spread
        self._appearance = appearance
        self._ids = ids.copy()
        self._x = self._draw(self.params.n_particles, rng, frame_weights)
        self._lw = np.full(self.params.n_particles, -np.log(self.params.n_particles))
        self._assign()

    @staticmethod
    def _check_hops(hops, m: int):
        try:
            ptr, idx = (np.asarray(h) for h in hops)
        except (TypeError, ValueError):
            raise HierlocError("hops: expected (indptr, indices)") from None
        if ptr.shape != (m + 1,) or idx.ndim != 1 or not np.issubdtype(ptr.dtype, np.integer) \
                or not np.issubdtype(idx.dtype, np.integer) or ptr[0] != 0 \
                or (np.diff(ptr) < 0).any() or ptr[-1] != idx.size \
                or (idx.size and (idx.min() < 0 or idx.max() >= m)):
            raise HierlocError(f"hops: expected CSR (indptr ({m + 1},), indices in [0, {m})) "
                               f"over the {m} frames")
        return ptr.astype(np.intp), idx.astype(np.intp)

    def _hop(self, rng) -> None:
        """Move particles to co-located frames (``ParticleParams.hop_rate``)."""
        ptr, idx = self._hops
        f = self._near
        cnt = ptr[f + 1] - ptr[f]
        jump = np.flatnonzero((cnt > 0) & (rng.random(f.size) < self.params.hop_rate))
        if jump.size == 0:
            return
        k = np.minimum((rng.random(jump.size) * cnt[jump]).astype(np.intp), cnt[jump] - 1)
        g = idx[ptr[f[jump]] + k]
        self._x[jump] += self._frames_xy[g] - self._frames_xy[f[jump]]

    def reseed(self, layout_positions, rng, spread: float | None = None, **kw) -> None:
        """Start over in another aspect (same arguments as :meth:`seed_from_frames`)."""
        self.seed_from_frames(layout_positions, rng, spread, **kw)

    def _draw(self, n: int, rng, frame_weights) -> np.ndarray:
        m = self._frames_xy.shape[0]
        if frame_weights is None:
            pick = rng.integers(0, m, size=n)
        else:
            fw = np.asarray(frame_weights, dtype=float)
            if fw.shape != (m,):
                raise HierlocError(f"frame_weights: expected ({m},), got {fw.shape}")
            pick = systematic_resample(fw, rng, n)  # validates the weights
            pick = rng.permutation(pick)
        return self._frames_xy[pick] + rng.normal(0.0, 1.0, size=(n, 2)) * self._spread

    # ------------------------------------------------------------------ filter steps

    def predict(self, odom_delta, heading: float, scale: float,
                noise: MotionNoise | None = None, rng=None) -> None:
        """Move every particle by the odometry step.

        odom_delta : (dx, dy, dtheta): metres (and radians) in the robot frame at the start of
            the step (dx forward, dy left), e.g. ``R(-odom_theta[t-1]) (odom_xy[t] -
            odom_xy[t-1])``.
        heading : compass heading of the robot in the map frame at the start of the step
            (radians, counterclockwise).
        scale : metres per layout unit (> 0).
        noise : :class:`MotionNoise` (None: the defaults); ``NO_NOISE`` for none.
        rng : numpy Generator (or seed); required unless the noise is all zero.

        Displacement in layout units: ``R(heading + dphi) (1 + dl) (dx, dy) / scale + j``
        with per-particle ``dphi ~ N(0, heading_sigma^2 + (turn_sigma dtheta)^2)``,
        ``dl ~ N(0, length_sigma^2)``, ``j ~ N(0, (position_sigma / scale)^2 I)``.
        """
        self._need_seed()
        od = np.asarray(odom_delta, dtype=float)
        if od.shape != (3,) or not np.all(np.isfinite(od)):
            raise HierlocError(f"odom_delta: expected finite (dx, dy, dtheta), got {odom_delta!r}")
        try:
            heading = float(heading)
        except (TypeError, ValueError):
            raise HierlocError(f"heading: expected radians, got {heading!r}") from None
        if not np.isfinite(heading):
            raise HierlocError(f"heading: expected finite radians, got {heading}")
        scale = _pos_float(scale, "scale", allow_zero=False)
        noise = MotionNoise() if noise is None else noise
        if not isinstance(noise, MotionNoise):
            raise HierlocError("noise: expected a MotionNoise or None")
        n = self._x.shape[0]
        dx, dy, dth = od
        sig_phi = float(np.hypot(noise.heading_sigma, noise.turn_sigma * dth))
        noisy = sig_phi > 0 or noise.length_sigma > 0 or noise.position_sigma > 0
        if rng is not None:
            rng = as_generator(rng)
        if noisy:
            if rng is None:
                raise HierlocError("predict: rng is required when the motion noise is not zero")
            phi = heading + rng.normal(0.0, 1.0, n) * sig_phi
            length = 1.0 + rng.normal(0.0, 1.0, n) * noise.length_sigma
            jitter = rng.normal(0.0, 1.0, (n, 2)) * (noise.position_sigma / scale)
        else:
            phi = np.full(n, heading)
            length = np.ones(n)
            jitter = 0.0
        c, s = np.cos(phi), np.sin(phi)
        step = np.stack([c * dx - s * dy, s * dx + c * dy], axis=1) * (length / scale)[:, None]
        if self._hops is not None and self.params.hop_rate > 0:
            if rng is None:
                raise HierlocError("predict: rng is required when particles hop")
            self._hop(rng)
        self._x = self._x + step + jitter
        self._assign()

    def frame_log_likelihood(self, appearance_distances) -> np.ndarray:
        """(m,) per-frame log-likelihoods of the aspect's training frames."""
        self._need_seed()
        d = np.asarray(appearance_distances, dtype=float)
        m = self._frames_xy.shape[0]
        if d.shape != (m,):
            raise HierlocError(f"appearance_distances: expected ({m},), one per training frame of"
                               f" the aspect, got {d.shape}")
        return self._appearance.log_likelihood(d)

    def _particle_log_likelihood(self, frame_ll: np.ndarray) -> np.ndarray:
        off = 0.0
        if self.params.off_path is not None:
            off = -0.5 * (self._dist / (self.params.off_path * self._spacing)) ** 2
        return self._appearance_ll(frame_ll) + off

    def _appearance_ll(self, frame_ll: np.ndarray) -> np.ndarray:
        if self.params.interpolation == "nearest" or frame_ll.size == 1:
            return frame_ll[self._near]
        k = min(self.params.kernel_neighbours, frame_ll.size)
        dist, idx = self._tree.query(self._x, k=k)
        dist = dist.reshape(len(self._x), k)
        idx = idx.reshape(len(self._x), k)
        logk = -0.5 * (dist / self._spacing) ** 2
        logk = logk - log_sum_exp(logk, axis=1)[:, None]
        return log_sum_exp(logk + frame_ll[idx], axis=1)

    def update(self, appearance_distances, rng, arrival: float = 0.0,
               arrival_level: float = 0.0) -> float:
        """Weight the particles by the appearance of the current frame; resample if needed.

        appearance_distances : (m,) distances from the query's projection to each training
            frame's projection (Štivec et al. Sect. 3.2, bottom level).
        rng : numpy Generator (or seed) for the systematic resampling.
        arrival : probability ``eps`` per frame that the robot has come to an unpredicted
            place of the aspect (default 0: off).  The prediction is then the mixture
            ``(1 - eps) particles + eps uniform over the aspect's frames``, whose posterior
            weight of the second part is

                P = eps mean_f l_f / ((1 - eps) sum_p w_p l_p + eps mean_f l_f)

            (``last_arrival_posterior``); when ``P > arrival_level``, ``round(P N)`` of the
            particles are drawn from that part's posterior (around the frames, by their
            likelihood ``l_f``) and the rest resampled from the particles: the posterior
            mixture, sampled (as mixture / sensor-resetting MCL).  While the particles explain
            the frame, P is about ``eps`` times a small ratio; once they have lost the place
            the view shows (drifted off a distorted layout, or a teleport inside the aspect),
            P goes to 1 within a frame or two.
        arrival_level : redraw only when P exceeds this (default 0: whenever ``round(P N)``
            is at least one particle, i.e. plain mixture MCL; 0.5: only when the arrival is
            more probable than the particles).

        Returns the log evidence ``log sum_p w_p l_p`` (the weighted mean likelihood, relative
        to the best frame's likelihood 1).
        """
        self._need_seed()
        eps = _pos_float(arrival, "arrival")
        level = _pos_float(arrival_level, "arrival_level")
        if eps >= 1 or level >= 1:
            raise HierlocError(f"arrival, arrival_level: expected probabilities in [0, 1), got "
                               f"{arrival!r}, {arrival_level!r}")
        fll = self.frame_log_likelihood(appearance_distances)
        pll = self._particle_log_likelihood(fll)
        joint = self._lw + pll
        z = log_sum_exp(joint)
        self.last_arrival_posterior = 0.0
        if z == -np.inf:  # every particle sits where the frame rules it out: restart there
            self._x = self._draw(self._x.shape[0], as_generator(rng), np.exp(fll))
            self._lw = np.full(self._x.shape[0], -np.log(self._x.shape[0]))
            self._assign()
            self.last_arrival_posterior = 1.0 if eps > 0 else 0.0
        else:
            self._lw = joint - z
            if eps > 0:
                lu = np.log(eps) + log_sum_exp(fll) - np.log(fll.size)
                lt = np.log1p(-eps) + float(z)
                self.last_arrival_posterior = float(np.exp(lu - np.logaddexp(lu, lt)))
        self.last_log_evidence = float(z)
        n = self._x.shape[0]
        if round(self.last_arrival_posterior * n) >= 1 and z > -np.inf and \
                self.last_arrival_posterior > level:
            self.inject(self.last_arrival_posterior, rng, frame_weights=np.exp(fll))
        elif self.ess < self.params.ess_fraction * n:
            self.resample(rng)
        return self.last_log_evidence

    def resample(self, rng) -> None:
        """Systematic resampling now; weights become uniform."""
        self._need_seed()
        idx = systematic_resample(np.exp(self._lw - self._lw.max()), as_generator(rng))
        self._x = self._x[idx]
        self._near = self._near[idx]
        self._dist = self._dist[idx]
        self._lw = np.full(self._x.shape[0], -np.log(self._x.shape[0]))

    def inject(self, fraction: float, rng, frame_weights=None) -> int:
        """Kidnap recovery: resample to ``N - k`` particles, add ``k = round(fraction N)`` fresh
        ones drawn around frames (by ``frame_weights``, e.g. ``exp(frame_log_likelihood(d))``;
        None: uniform); weights become uniform.  Returns k."""
        self._need_seed()
        try:
            f = float(fraction)
        except (TypeError, ValueError):
            raise HierlocError(f"fraction: expected a number in [0, 1], got {fraction!r}") \
                from None
        if not (np.isfinite(f) and 0 <= f <= 1):
            raise HierlocError(f"fraction: expected a number in [0, 1], got {fraction}")
        rng = as_generator(rng)
        n = self._x.shape[0]
        k = int(round(f * n))
        if k == 0:
            return 0
        fresh = self._draw(k, rng, frame_weights)
        if k < n:
            keep = systematic_resample(np.exp(self._lw - self._lw.max()), rng, n - k)
            self._x = np.concatenate([self._x[keep], fresh])
        else:
            self._x = fresh
        self._lw = np.full(n, -np.log(n))
        self._assign()
        return k

    def estimate(self) -> ParticleEstimate:
        """Weighted mean position, best training frame, spread (see :class:`ParticleEstimate`)."""
        self._need_seed()
        w = self.weights
        mean = w @ self._x
        dev = self._x - mean
        spread = float(np.sqrt(max(float(w @ np.sum(dev * dev, axis=1)), 0.0)))
        per_frame = np.bincount(self._near, weights=w, minlength=self._frames_xy.shape[0])
        best = int(np.argmax(per_frame))
        return ParticleEstimate(position=mean, frame=best, frame_id=int(self._ids[best]),
                                frame_weight=float(per_frame[best]), spread=spread,
                                ess=self.ess)
