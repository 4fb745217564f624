"""Discrete Bayes filter over the visual aspects of the top-level topological map.

Štivec et al., Section 3.2 localizes in the top-level map by the smallest robust reconstruction
error ``||y - E_U w^U(y)||`` over the aspects' eigenspaces, one frame at a time.  Jogan et al.
(Sections 2 and 3.2) adds "short range readings from the odometry, which helps us to calculate
a probabilistic function for the momentary positional estimate" and leaves its design as future
work.  This module is this project's design of that function on the top level:

* :class:`TransitionModel`: the odometry distance travelled since the last frame moves the
  belief along the edges of the top-level graph;
* :class:`ErrorLikelihood`: turns the robust reconstruction errors of one frame in every
  aspect's eigenspace into calibrated log-likelihoods (a softmax of the negated errors with a
  temperature fitted on the training images, not a hand-set constant);
* :class:`AspectFilter`: predict / update, everything in log space, always a proper
  distribution.

Where filterpy fits
-------------------
``filterpy.discrete_bayes`` (2.0.0) implements the same two steps for a 1-D grid:
``predict(pdf, offset, kernel, mode='wrap')`` is a convolution with one shift kernel shared by
every cell, and ``update(likelihood, prior)`` multiplies and normalizes.  Our update is that
update done in log space (it survives likelihoods of ``-inf``, all equal, or ~1e308).  Our
predict cannot be a convolution: a graph has no common shift, every aspect has its own
neighbours and its own extent, so the prediction is ``p'_i = sum_j p_j T[j, i]`` with a
row-stochastic transition matrix ``T``.  On a ring graph with equal extents ``T`` is circulant
and both coincide (the tests hold this).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from hierloc._util import HierlocError
from hierloc.bayes.resample import log_sum_exp

__all__ = ["AspectFilter", "ErrorLikelihood", "TransitionModel"]

#: default no-odometry step as a fraction of the median aspect extent
DEFAULT_STEP_FRACTION = 0.25


def _check_prob(p, n: int, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape != (n,):
        raise HierlocError(f"{name}: expected shape ({n},), got {p.shape}")
    if not np.all(np.isfinite(p)) or (p < 0).any() or not p.sum() > 0:
        raise HierlocError(f"{name}: expected non-negative finite probabilities with a positive "
                           f"sum, got {p}")
    return p / p.sum()


def _check_fraction(x, name: str, hi_open: bool = False) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise HierlocError(f"{name}: expected a number, got {x!r}") from None
    if not (np.isfinite(x) and 0.0 <= x and (x < 1.0 if hi_open else x <= 1.0)):
        raise HierlocError(f"{name}: expected a number in [0, {'1)' if hi_open else '1]'}, "
                           f"got {x}")
    return x


# --------------------------------------------------------------------------- transitions


@dataclass(frozen=True, eq=False)
class TransitionModel:
    """Odometry-driven transitions between the A aspects of the top-level graph.

    Parameters
    ----------
    adjacency : (A, A) bool
        ``adjacency[i, j]``: the robot can pass from aspect i directly into aspect j (the edges
        of the top-level graph; usually symmetric).  The diagonal is ignored.
    extent : (A,) float > 0
        Typical size of each aspect in metres along the path (e.g. the path length covered by
        its training frames).
    floor : float >= 0
        Probability mass added to every entry of every row before the rows are renormalized
        (default 1e-3), so any aspect, adjacent or not, keeps a small chance per frame: a
        kidnapped robot can be found again.  0 gives a pure graph walk.
    default_step : float or None
        Distance in metres assumed when a frame comes without odometry (``distance=None``).
        None (default): ``DEFAULT_STEP_FRACTION`` (0.25) times the median extent, i.e. a
        cautious step that lets about a fifth of the belief of a median aspect leave it.

    Model, for a distance d >= 0 travelled since the last frame::

        stay_i = exp(-d / extent_i)
        B[i, i] = stay_i;  B[i, j] = (1 - stay_i) / deg_i  for each neighbour j of i
        (an aspect without neighbours keeps B[i, i] = 1)
        T[i, :] = (B[i, :] + floor) / (1 + A * floor)

    ``exp(-d / extent)`` is the chance that a walk of length d started at a uniformly random
    place does not yet leave an aspect of that size under a constant leaving rate.
    """

    adjacency: np.ndarray
    extent: np.ndarray
    floor: float = 1e-3
    default_step: float | None = None
    _adj: np.ndarray = field(init=False, repr=False)
    _deg: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        adj = np.asarray(self.adjacency)
        if adj.ndim != 2 or adj.shape[0] != adj.shape[1] or adj.shape[0] < 1:
            raise HierlocError(f"TransitionModel: adjacency must be a square (A, A) matrix, got "
                               f"shape {adj.shape}")
        if adj.dtype != bool:
            if not np.all(np.isin(adj, (0, 1))):
                raise HierlocError("TransitionModel: adjacency must be boolean (or 0/1)")
            adj = adj.astype(bool)
        a = adj.shape[0]
        ext = np.asarray(self.extent, dtype=float)
        if ext.shape != (a,):
            raise HierlocError(f"TransitionModel: extent must have shape ({a},) to match the "
                               f"adjacency, got {ext.shape}")
        if not np.all(np.isfinite(ext)) or (ext <= 0).any():
            raise HierlocError(f"TransitionModel: extent must be positive finite metres, got "
                               f"{ext}")
        fl = float(self.floor)
        if not (np.isfinite(fl) and fl >= 0):
            raise HierlocError(f"TransitionModel: floor must be a non-negative number, got "
                               f"{self.floor}")
        if self.default_step is not None:
            ds = float(self.default_step)
            if not (np.isfinite(ds) and ds >= 0):
                raise HierlocError(f"TransitionModel: default_step must be a non-negative "
                                   f"distance in metres or None, got {self.default_step}")
            object.__setattr__(self, "default_step", ds)
        off = adj.copy()
        np.fill_diagonal(off, False)
        off.setflags(write=False)
        ext = ext.copy()
        ext.setflags(write=False)
        deg = off.sum(axis=1)
        deg.setflags(write=False)
        object.__setattr__(self, "adjacency", off)
        object.__setattr__(self, "extent", ext)
        object.__setattr__(self, "floor", fl)
        object.__setattr__(self, "_adj", off.astype(float))
        object.__setattr__(self, "_deg", deg)

    @property
    def n_aspects(self) -> int:
        return int(self.extent.size)

    @property
    def step_without_odometry(self) -> float:
        """The distance used for ``distance=None``."""
        if self.default_step is not None:
            return self.default_step
        return DEFAULT_STEP_FRACTION * float(np.median(self.extent))

    def _distance(self, distance) -> float:
        if distance is None:
            return self.step_without_odometry
        try:
            d = float(distance)
        except (TypeError, ValueError):
            raise HierlocError(f"distance: expected metres travelled (a number >= 0) or None, "
                               f"got {distance!r}") from None
        if not (np.isfinite(d) and d >= 0):
            raise HierlocError(f"distance: expected metres travelled (a finite number >= 0) or "
                               f"None, got {distance}")
        return d

    def matrix(self, distance=None) -> np.ndarray:
        """Row-stochastic (A, A) transition matrix ``T[from, to]`` for ``distance`` metres."""
        d = self._distance(distance)
        stay = np.exp(-d / self.extent)
        has = self._deg > 0
        move = np.where(has, (1.0 - stay) / np.maximum(self._deg, 1), 0.0)
        b = self._adj * move[:, None]
        b[np.diag_indices_from(b)] = np.where(has, stay, 1.0)
        t = b + self.floor
        return t / t.sum(axis=1, keepdims=True)

    @property
    def kidnap_prior(self) -> float:
        """Probability per frame that the robot arrives through the floor: ``A floor / (1 +
        A floor)``, spread evenly over the A aspects (every row of :meth:`matrix` holds
        ``floor / (1 + A floor)`` in every entry from the floor; its rows before the floor sum
        to one).  :class:`AspectFilter` splits its prediction into this "teleported anywhere"
        part and the graph walk to compute the posterior probability of a kidnapping."""
        a = self.n_aspects
        return a * self.floor / (1.0 + a * self.floor)

    def log_matrix(self, distance=None) -> np.ndarray:
        """``log(matrix(distance))`` (``-inf`` where an entry is 0, possible only at floor 0)."""
        with np.errstate(divide="ignore"):
            return np.log(self.matrix(distance))


# --------------------------------------------------------------------------- likelihood


@dataclass(frozen=True, eq=False)
class ErrorLikelihood:
    """Calibrated likelihood of the aspects given one frame's robust reconstruction errors.

    Model (a multinomial-logit "which aspect explains this view" with an outlier floor)::

        log L_a(e) = log((1 - outlier) * softmax(-e / T)_a + outlier / A),   T = tau * scale

    ``e`` (A,) are the robust reconstruction errors of the frame in every aspect's eigenspace
    (Štivec et al. Sect. 3.2; smaller is better).  The values are normalized over aspects (they are
    the probabilities of each aspect under a uniform prior), which the filter may use as a
    likelihood since only ratios between aspects matter.  The outlier floor bounds how strongly
    one frame (an occluded one, say) can rule an aspect out: a ratio of at most
    ``1 + (1 - outlier) A / outlier``.

    Use :meth:`calibrate`; the fields are its result.

    Fields
    ------
    tau : dimensionless temperature found by calibration.
    scale : error unit: the median over the training images of the margin between the best
        wrong aspect's error and the own aspect's error (fallbacks: the median positive error,
        then 1).
    outlier : probability of the uniform outlier component (default 0.01 in calibrate).
    own_errors : sorted robust errors of the training images in their own aspect, for
        :meth:`surprise`.
    """

    tau: float
    scale: float
    outlier: float
    n_aspects: int
    own_errors: np.ndarray = field(repr=False)

    def __post_init__(self):
        for name in ("tau", "scale"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise HierlocError(f"ErrorLikelihood.{name}: expected a positive number, got {v}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "outlier", _check_fraction(self.outlier, "outlier", True))
        a = self.n_aspects
        if isinstance(a, bool) or not isinstance(a, (int, np.integer)) or a < 1:
            raise HierlocError(f"ErrorLikelihood.n_aspects: expected a positive integer, got "
                               f"{a!r}")
        own = np.sort(np.asarray(self.own_errors, dtype=float).ravel())
        if own.size == 0 or not np.all(np.isfinite(own)):
            raise HierlocError("ErrorLikelihood.own_errors: expected finite training errors")
        own.setflags(write=False)
        object.__setattr__(self, "n_aspects", int(a))
        object.__setattr__(self, "own_errors", own)

    def to_dict(self) -> dict:
        """JSON-ready dict (for a model file); :meth:`from_dict` inverts it."""
        return {"tau": self.tau, "scale": self.scale, "outlier": self.outlier,
                "n_aspects": self.n_aspects, "own_errors": self.own_errors.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> ErrorLikelihood:
        try:
            return cls(float(d["tau"]), float(d["scale"]), float(d["outlier"]),
                       int(d["n_aspects"]), np.asarray(d["own_errors"], dtype=float))
        except (KeyError, TypeError) as exc:
            raise HierlocError(f"ErrorLikelihood.from_dict: missing or bad field ({exc})") \
                from None

    @property
    def temperature(self) -> float:
        """T = tau * scale, in the units of the errors."""
        return self.tau * self.scale

    @classmethod
    def calibrate(cls, errors, labels, outlier: float = 0.01,
                  prior_width: float = 1.0) -> ErrorLikelihood:
        """Fit the temperature on the training images by maximum a posteriori.

        Parameters
        ----------
        errors : (n, A) robust reconstruction errors of the n TRAINING images in every aspect's
            eigenspace (``+inf`` allowed: no fit; NaN or ``-inf`` not).
        labels : (n,) int, the aspect each training image belongs to.
        outlier : the outlier probability of the model (in [0, 1)).
        prior_width : standard deviation of a Gaussian prior on ``log tau`` (default 1).

        ``log tau`` maximizes ``sum_i log L_{label_i}(errors_i) - (log tau)^2 / (2 width^2)``
        (a coarse grid over ``tau`` in [e^-12, e^12], refined by bounded Brent).  The prior is
        needed because training images are usually separable (every image is best explained
        by its own aspect, whose eigenspace was fitted to it), in which case the plain
        likelihood keeps growing as ``tau -> 0``; the prior then stops at the coldest
        temperature the data pays for.  Training errors are optimistic: when held-out frames
        with known aspects exist, calibrate on their errors instead.

        The result scales with the errors: multiplying all errors by c multiplies the
        temperature by c (tau is unchanged).
        """
        e = np.asarray(errors, dtype=float)
        if e.ndim != 2 or e.shape[0] < 1 or e.shape[1] < 1:
            raise HierlocError(f"ErrorLikelihood.calibrate: errors must be (n, A) with n, A >= 1,"
                               f" got shape {e.shape}")
        if np.isnan(e).any() or np.isneginf(e).any():
            raise HierlocError("ErrorLikelihood.calibrate: errors must not hold NaN or -inf")
        n, a = e.shape
        lab = np.asarray(labels)
        if lab.shape != (n,):
            raise HierlocError(f"ErrorLikelihood.calibrate: labels must have shape ({n},), got "
                               f"{lab.shape}")
        if not np.issubdtype(lab.dtype, np.integer):
            if not np.all(np.isfinite(lab.astype(float))) or \
                    not np.all(lab.astype(float) == np.round(lab.astype(float))):
                raise HierlocError("ErrorLikelihood.calibrate: labels must be integers")
            lab = lab.astype(np.int64)
        if (lab < 0).any() or (lab >= a).any():
            raise HierlocError(f"ErrorLikelihood.calibrate: labels must be in [0, {a}), got "
                               f"range [{lab.min()}, {lab.max()}]")
        outlier = _check_fraction(outlier, "outlier", hi_open=True)
        prior_width = float(prior_width)
        if not (np.isfinite(prior_width) and prior_width > 0):
            raise HierlocError(f"prior_width: expected a positive number, got {prior_width}")
        own = e[np.arange(n), lab]
        if not np.all(np.isfinite(own)):
            raise HierlocError("ErrorLikelihood.calibrate: a training image has an infinite "
                               "error in its own aspect")
        scale = cls._scale(e, lab, own)
        if a == 1:
            return cls(1.0, scale, outlier, 1, np.sort(own))

        def objective(s):
            t = np.exp(s) * scale
            ll = cls._log_lik(e, t, outlier)[np.arange(n), lab]
            return -float(ll.sum()) + 0.5 * (s / prior_width) ** 2

        grid = np.arange(-12.0, 12.0 + 1e-9, 0.25)
        vals = np.array([objective(s) for s in grid])
        k = int(np.argmin(vals))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        best_s = grid[k]
        if hi > lo:
            res = minimize_scalar(objective, bounds=(lo, hi), method="bounded",
                                  options={"xatol": 1e-6})
            if res.fun <= vals[k]:
                best_s = float(res.x)
        return cls(float(np.exp(best_s)), scale, outlier, a, np.sort(own))

    @staticmethod
    def _scale(e, lab, own) -> float:
        n, a = e.shape
        if a > 1:
            other = e.copy()
            other[np.arange(n), lab] = np.inf
            margin = np.abs(other.min(axis=1) - own)
            margin = margin[np.isfinite(margin) & (margin > 0)]
            if margin.size:
                return float(np.median(margin))
        pos = e[np.isfinite(e) & (e > 0)]
        return float(np.median(pos)) if pos.size else 1.0

    @staticmethod
    def _log_lik(e: np.ndarray, t: float, outlier: float) -> np.ndarray:
        """Row-wise model log-likelihood for errors (..., A) at temperature t."""
        a = e.shape[-1]
        fin = np.isfinite(e)
        lo = np.min(np.where(fin, e, np.inf), axis=-1, keepdims=True)
        none = ~np.any(fin, axis=-1, keepdims=True)  # every aspect failed: uniform
        with np.errstate(over="ignore", invalid="ignore"):
            # shifted by the best finite error: z <= 0 with a 0, so no overflow to +inf
            z = np.where(none, 0.0, -(e - np.where(none, 0.0, lo)) / t)
        logsm = z - log_sum_exp(z, axis=-1)[..., None]
        if outlier == 0:
            return logsm
        return np.logaddexp(np.log1p(-outlier) + logsm, np.log(outlier / a))

    def _check_errors(self, errors) -> np.ndarray:
        e = np.asarray(errors, dtype=float)
        if e.ndim < 1 or e.shape[-1] != self.n_aspects:
            raise HierlocError(f"errors: expected shape (..., {self.n_aspects}), one robust error "
                               f"per aspect, got {e.shape}")
        if np.isnan(e).any() or np.isneginf(e).any():
            raise HierlocError("errors: robust reconstruction errors must not be NaN or -inf")
        return e

    def log_likelihood(self, errors) -> np.ndarray:
        """(A,) log-likelihoods for one frame's errors (A,) (also (n, A) -> (n, A)).

        Equal errors (an all-black image, say) give a uniform likelihood; ``+inf`` errors the
        outlier floor.  Never NaN.
        """
        e = self._check_errors(errors)
        if self.n_aspects == 1:
            return np.zeros(e.shape)
        return self._log_lik(e, self.temperature, self.outlier)

    def tempered_log_likelihood(self, errors, occluded_outlier: float | None = None,
                                level: float = 0.99) -> np.ndarray:
        """:meth:`log_likelihood` at the temperature ``T * max(1, min(e) / median own error)``.

        The temperature is in the units of the errors and was fitted on training images, which
        their own aspect explains to about the median own error.  A frame explained much worse
        (heavy occlusion: the best aspect's error ten times that) has error differences between
        aspects that grow with its error level, and the calibrated temperature turns them into
        near-certainty: measured on the office test run at 60% occlusion, mean winning
        probability 0.97 for 74% right.  Scaling the temperature with the frame's error level
        (errors in units of the frame's best error, as a training image is in units of its
        own) gave 0.76 for 74% right and halved the log loss of the true aspect; a frame as
        good as a training image keeps the calibrated temperature.  One frame's errors (A,).

        ``occluded_outlier`` (None: the model's ``outlier``): the outlier probability for a
        frame whose :meth:`surprise` exceeds ``level``, i.e. one explained worse than that
        share of the training images by their own aspect.  The outlier floor bounds how far one
        frame can rule an aspect out (at 0.01 and 8 aspects by a factor of about 800); on such
        frames the best aspect is wrong far more often than on training images (office, 60%
        occlusion: 23% of the test frames), and a floor of 0.01 let single frames overturn a
        prior of 0.97 on the right aspect.
        """
        e = self._check_errors(errors)
        if self.n_aspects == 1:
            return np.zeros(e.shape)
        outlier = self.outlier
        if occluded_outlier is not None and self.surprise(e) > level:
            outlier = _check_fraction(occluded_outlier, "occluded_outlier", hi_open=True)
        return self._log_lik(e, self.frame_temperature(e), outlier)

    def frame_temperature(self, errors) -> float:
        """The temperature of :meth:`tempered_log_likelihood` for one frame's errors (A,):
        ``T * max(1, min(e) / median own error)``."""
        e = self._check_errors(errors)
        fin = e[np.isfinite(e)]
        ref = float(np.median(self.own_errors))
        f = max(1.0, float(fin.min()) / ref) if fin.size and ref > 0 else 1.0
        return self.temperature * f

    def surprise(self, errors) -> float:
        """Fraction of training images whose own-aspect error is below this frame's best error.

        Near 1: the frame is explained worse by its best aspect than almost any training image
        was by its own, i.e. the best aspect's likelihood is implausible (heavy occlusion, an
        unmapped place).  The filter uses it to keep such frames from relocalizing the particles
        and to give them a larger outlier probability (``FilterParams.relocalize_surprise``).
        """
        e = self._check_errors(errors)
        if e.ndim != 1:
            raise HierlocError(f"errors: expected one frame ({self.n_aspects},), got {e.shape}")
        best = float(e.min())
        return float(np.searchsorted(self.own_errors, best, side="left") / self.own_errors.size)


# --------------------------------------------------------------------------- the filter


class AspectFilter:
    """Discrete Bayes filter over the A aspects (log space throughout).

    Parameters
    ----------
    model : TransitionModel
    prior : (A,) probabilities or None (uniform).

    ``predict(distance)`` then ``update(log_likelihood)`` once per frame.  The belief is always
    a proper distribution without NaN:

    * likelihoods are shifted by their largest finite value before use, so values of any size
      (1e308) and all-equal values work; equal values leave the belief unchanged;
    * a ``+inf`` entry means "certainly one of these": the belief moves onto the ``+inf``
      entries (weighted by the prior);
    * all ``-inf`` ("no aspect can explain the frame") carries no usable information: the
      belief is kept and the evidence is ``-inf``;
    * if the prior is exactly zero wherever the likelihood is not (possible only with
      ``floor=0``), the belief restarts from the likelihood alone.

    NaN likelihoods raise HierlocError.

    After an update, ``last_log_evidence`` is ``log sum_a prior_a L_a`` (the normalizer) and
    ``last_log_evidence_ratio`` is that minus ``max_a log L_a`` (<= 0: how much worse the
    predicted belief explains the frame than the best aspect would; 0 for an uninformative
    frame), a signal that ignores frames that say nothing.

    ``last_kidnap_posterior`` is the posterior probability that the robot reached its aspect
    through the floor of the last prediction (a teleport to anywhere) rather than by the
    graph walk: the prediction is ``p' = (1 - k) g + k u`` with ``k`` the model's
    :attr:`~TransitionModel.kidnap_prior`, ``u`` uniform and ``g`` the walk, so
    ``P(kidnap | z) = k mean_a L_a / sum_a p'_a L_a`` (in [0, 1]; 0 after an update that had
    no prediction before it, or an uninformative frame).
    """

    def __init__(self, model: TransitionModel, prior=None):
        if not isinstance(model, TransitionModel):
            raise HierlocError(f"AspectFilter: model must be a TransitionModel, got "
                               f"{type(model).__name__}")
        self.model = model
        self.last_log_evidence = 0.0
        self.last_log_evidence_ratio = 0.0
        self.last_kidnap_posterior = 0.0
        self._kidnap_prior = 0.0
        self.reset(prior)

    @property
    def n_aspects(self) -> int:
        return self.model.n_aspects

    def reset(self, prior=None) -> None:
        """Restart from ``prior`` (None: uniform)."""
        a = self.n_aspects
        if prior is None:
            self._log_p = np.full(a, -np.log(a))
        else:
            p = _check_prob(prior, a, "prior")
            with np.errstate(divide="ignore"):
                self._log_p = np.log(p)

    @property
    def log_posterior(self) -> np.ndarray:
        """Current log belief (A,) (a copy; ``-inf`` where a probability is exactly 0)."""
        return self._log_p.copy()

    @property
    def posterior(self) -> np.ndarray:
        """Current belief (A,) as probabilities summing to one."""
        p = np.exp(self._log_p)
        return p / p.sum()

    @property
    def map_estimate(self) -> int:
        """The most probable aspect."""
        return int(np.argmax(self._log_p))

    def _renormalize(self, lp: np.ndarray) -> None:
        self._log_p = lp - log_sum_exp(lp)

    def predict(self, distance=None) -> None:
        """Prior for the next frame: ``p'_i = sum_j p_j T[j, i]`` for ``distance`` metres
        (None: the model's default step)."""
        lt = self.model.log_matrix(distance)
        self._renormalize(log_sum_exp(self._log_p[:, None] + lt, axis=0))
        self._kidnap_prior = self.model.kidnap_prior

    def update(self, log_likelihood) -> float:
        """Multiply the belief by ``exp(log_likelihood)`` (A,) and normalize.

        Returns the log evidence ``log sum_a p_a L_a`` (also kept in ``last_log_evidence``).
        """
        ll = np.asarray(log_likelihood, dtype=float)
        a = self.n_aspects
        if ll.shape != (a,):
            raise HierlocError(f"update: expected ({a},) log-likelihoods, one per aspect, got "
                               f"shape {ll.shape}")
        if np.isnan(ll).any():
            raise HierlocError(f"update: log-likelihoods must not be NaN, got {ll}")
        if np.isposinf(ll).any():
            ll = np.where(np.isposinf(ll), 0.0, -np.inf)
        finite = np.isfinite(ll)
        kp, self._kidnap_prior = self._kidnap_prior, 0.0
        self.last_kidnap_posterior = 0.0
        if not finite.any():
            self.last_log_evidence = -np.inf
            self.last_log_evidence_ratio = 0.0
            return self.last_log_evidence
        m = float(ll[finite].max())
        with np.errstate(over="ignore", invalid="ignore"):
            shifted = ll - m
            joint = self._log_p + shifted
        z = log_sum_exp(joint)
        if z == -np.inf:
            self._renormalize(shifted)
            self.last_log_evidence = -np.inf
            self.last_log_evidence_ratio = -np.inf
            return self.last_log_evidence
        self._renormalize(joint)
        self.last_log_evidence_ratio = min(float(z), 0.0)  # <= 0 up to rounding
        if kp > 0:
            # k mean_a L_a / sum_a p'_a L_a, both shifted by m; <= 1 since p'_a >= k / A
            lk = np.log(kp) + log_sum_exp(shifted) - np.log(a) - float(z)
            self.last_kidnap_posterior = float(min(np.exp(min(lk, 0.0)), 1.0))
        with np.errstate(over="ignore"):
            self.last_log_evidence = float(z + m)
        return self.last_log_evidence

    def flatten(self, fraction: float) -> None:
        """Kidnap recovery: mix the belief toward uniform, ``p <- (1 - f) p + f / A``."""
        f = _check_fraction(fraction, "fraction")
        a = self.n_aspects
        if f == 0:
            return
        with np.errstate(divide="ignore"):
            kept = np.log1p(-f) + self._log_p  # -inf everywhere when f = 1
        self._renormalize(np.logaddexp(kept, np.full(a, np.log(f / a))))

    def entropy(self) -> float:
        """Shannon entropy of the belief in nats."""
        p = self.posterior
        nz = p > 0
        return float(-(p[nz] * np.log(p[nz])).sum())
