"""Kidnapping detection: the posterior of a teleport under the filter's own model, and the
augmented-MCL averages.

Štivec et al., Section 3.2 evaluates localization as solving the kidnapped robot problem frame by
frame; with the Bayesian layer (this project's design of Jogan et al.'s "probabilistic function
for the momentary positional estimate", Sections 2 and 3.2) a filter carries its belief from
frame to frame and must notice when that belief has become wrong.

:class:`KidnapPosterior` (used by the ``filter`` method): the aspect filter's transition
floor (issue: "a small floor to every aspect so that a kidnapped robot can be found again") is
a model of a teleport, probability ``k`` per frame to anywhere; splitting the filter's joint
mass by whether it arrived through the floor in the last few frames gives the exact posterior
probability of a recent kidnapping, and a flag when it is more probable than not.  Measured on
the simulated office / outdoor / campus test runs (seed-0 maps, no teleports, 0% occlusion) it
stays below 0.19 on every frame, while at each cross-aspect teleport of the ``--kidnaps 4`` runs
it is 0.4 to 0.7 at the first frame and above 0.99 at the second.  Under heavy occlusion the
calibrated likelihood is overconfident (a single 60%-occluded frame can carry the largest
evidence the outlier floor allows for a wrong aspect); the filter's tempered likelihood and
occluded outlier floor (:class:`~hierloc.localize.LocalizeParams`) keep the posterior below
0.5 on all but one frame of 144 runs without teleports at 45 and 60% occlusion, and that
frame's excursion is not reported (:attr:`KidnapPosterior.confirmed`).

:class:`KidnapDetector`: the test of augmented MCL (Thrun, Burgard & Fox, Probabilistic
Robotics, Sect. 8.3.5): two exponential averages of the measurement evidence (the normalizer
``w = sum prior * likelihood``),

    w_slow <- w_slow + alpha_slow (w - w_slow),   w_fast <- w_fast + alpha_fast (w - w_fast)

with ``alpha_slow << alpha_fast``.  A sudden drop makes ``w_fast / w_slow`` fall; augmented MCL
then injects random particles with probability ``max(0, 1 - w_fast / w_slow)``.  Fed with the
filter's evidence (``LocalizeParams(kidnap_test="augmented")``) it flagged 3 / 2 / 11 frames of
the runs without teleports and none of the 12 teleports: every flag came from the particle
evidence of a particle cloud that had drifted off the true place inside the right aspect (the
aspect evidence stayed near 0), the drop of a teleport lasts one frame at the aspect level,
and after a flag the flattened belief itself kept the evidence low (runs of 4 to 7 flags).

Because the averages are of ``w`` itself (not of its log), one frame can lower ``w_fast`` by
at most the factor ``1 - alpha_fast``, and so the ratio by about that factor: from a ratio r0
it takes at least ``log(threshold / r0) / log(1 - alpha_fast)`` consecutive frames of much
lower evidence to flag.  With the defaults (alpha_fast 0.5, threshold 0.1) a drop of 3 nats or
more is flagged 2 to 5 frames after it happens, and isolated bad frames never flag.  This
relies on the evidence being bounded above, as it is for normalized likelihoods (those of
:class:`~hierloc.bayes.ErrorLikelihood` and :class:`~hierloc.bayes.AppearanceLikelihood` are
at most 1, so their log evidence is <= 0): a stream with a heavy upper tail makes ``w_slow``
follow its rare high values and the ratio fluctuate.  Measured on seeded streams
``e = -|N(0, s^2)|`` of 5000 frames (tests/test_bayes_kidnap.py): no flag for s <= 1.5.
Both averages are kept as logs (``logaddexp``), so evidence of any magnitude works.

A second, optional trigger: the caller says a frame is ``implausible`` (e.g.
:meth:`hierloc.bayes.ErrorLikelihood.surprise` above 0.99: the best aspect explains the frame
worse than nearly every training image was explained); ``implausible_patience`` consecutive
implausible frames flag too.

Recovery with :class:`KidnapDetector` (done by the caller with the returned fraction f):
flatten the aspect belief toward uniform by f (:meth:`hierloc.bayes.AspectFilter.flatten`) and
re-inject ``f * N`` particles (:meth:`hierloc.bayes.ParticleFilter.inject`).  With
:class:`KidnapPosterior` the aspect belief needs no flattening: it already is the posterior of
the model with teleports (the floor is how the filter found the new aspect).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError
from hierloc.bayes.resample import log_sum_exp

__all__ = ["KidnapDetector", "KidnapParams", "KidnapPosterior"]


@dataclass(frozen=True)
class KidnapParams:
    """Parameters of :class:`KidnapDetector`.

    alpha_slow : rate of the long-term average (default 0.01, ~100 frames).
    alpha_fast : rate of the short-term average (default 0.5, ~2 frames); > alpha_slow.
    threshold : flag when ``w_fast / w_slow < threshold`` (default 0.1).
    implausible_patience : flag after this many consecutive implausible frames (default 3).
    implausible_inject : the recovery fraction used at least when flagged by implausibility
        (default 0.5).
    patience : flag by the ratio only after it has stayed below ``threshold`` for this many
        consecutive frames (default 1: at once); a sustained drop, not a dip of one frame.
    """

    alpha_slow: float = 0.01
    alpha_fast: float = 0.5
    threshold: float = 0.1
    implausible_patience: int = 3
    implausible_inject: float = 0.5
    patience: int = 1

    def __post_init__(self):
        for name in ("alpha_slow", "alpha_fast", "threshold", "implausible_inject"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise HierlocError(f"KidnapParams.{name}: expected a number, got {v!r}") from None
            lo_open = name != "implausible_inject"
            if not (np.isfinite(v) and (0 < v if lo_open else 0 <= v) and v <= 1):
                raise HierlocError(f"KidnapParams.{name}: expected a number in "
                                   f"{'(0, 1]' if lo_open else '[0, 1]'}, got {v}")
            object.__setattr__(self, name, v)
        if not self.alpha_slow < self.alpha_fast:
            raise HierlocError(f"KidnapParams: alpha_slow ({self.alpha_slow}) must be smaller "
                               f"than alpha_fast ({self.alpha_fast})")
        for name in ("implausible_patience", "patience"):
            p = getattr(self, name)
            if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 1:
                raise HierlocError(f"KidnapParams.{name}: expected a positive integer, got "
                                   f"{p!r}")


class KidnapDetector:
    """Augmented-MCL kidnap test on a stream of log evidences (see the module docstring)."""

    def __init__(self, params: KidnapParams | None = None):
        self.params = KidnapParams() if params is None else params
        if not isinstance(self.params, KidnapParams):
            raise HierlocError("KidnapDetector: params must be a KidnapParams")
        self.reset()

    def reset(self) -> None:
        """Forget the history (the next evidence starts both averages)."""
        self.log_w_slow = None
        self.log_w_fast = None
        self.n_steps = 0
        self._implausible_run = 0
        self._low_run = 0

    @property
    def ratio(self) -> float:
        """``w_fast / w_slow`` (1 before the first step or while both are zero)."""
        if self.log_w_slow is None or self.log_w_slow == -np.inf:
            return 1.0
        return float(np.exp(min(self.log_w_fast - self.log_w_slow, 700.0)))

    def step(self, log_evidence: float, implausible: bool = False) -> tuple[bool, float]:
        """Feed one frame's log evidence; returns ``(flag, inject_fraction)``.

        ``inject_fraction`` is ``max(0, 1 - w_fast / w_slow)`` when flagged (at least
        ``implausible_inject`` when flagged by implausibility), 0 otherwise.  ``-inf`` evidence
        (zero likelihood) is allowed; NaN and ``+inf`` raise HierlocError.
        """
        try:
            e = float(log_evidence)
        except (TypeError, ValueError):
            raise HierlocError(f"log_evidence: expected a number, got {log_evidence!r}") \
                from None
        if np.isnan(e) or e == np.inf:
            raise HierlocError(f"log_evidence: expected a finite number or -inf, got {e}")
        p = self.params
        if self.log_w_slow is None:
            self.log_w_slow = e
            self.log_w_fast = e
        else:
            with np.errstate(divide="ignore"):
                self.log_w_slow = float(np.logaddexp(np.log1p(-p.alpha_slow) + self.log_w_slow,
                                                     np.log(p.alpha_slow) + e))
                self.log_w_fast = float(np.logaddexp(np.log1p(-p.alpha_fast) + self.log_w_fast,
                                                     np.log(p.alpha_fast) + e))
        self.n_steps += 1
        self._implausible_run = self._implausible_run + 1 if implausible else 0
        r = self.ratio
        self._low_run = self._low_run + 1 if r < p.threshold else 0
        by_ratio = self._low_run >= p.patience
        by_plaus = self._implausible_run >= p.implausible_patience
        if not (by_ratio or by_plaus):
            return False, 0.0
        frac = max(0.0, 1.0 - r)
        if by_plaus:
            frac = max(frac, p.implausible_inject)
        return True, float(min(frac, 1.0))


def _probability(value, what: str, closed_low: bool) -> float:
    """``value`` as a float in (0, 1) or, with ``closed_low``, [0, 1); else HierlocError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise HierlocError(f"{what}: expected a probability, got {value!r}") from None
    if not (np.isfinite(v) and (0.0 <= v if closed_low else 0.0 < v) and v < 1.0):
        raise HierlocError(f"{what}: expected a probability in {'[' if closed_low else '('}0, "
                           f"1), got {value!r}")
    return v


class KidnapPosterior:
    """Posterior probability that the robot was teleported within the last ``window`` frames.

    The aspect filter's prediction (:class:`~hierloc.bayes.TransitionModel`) is the mixture
    ``T = (1 - k) W + k / A`` of the graph walk ``W`` (rows sum to one) and the floor, which
    puts the robot anywhere with probability ``k`` per frame (``TransitionModel.kidnap_prior``):
    the floor IS the filter's model of a kidnapping.  This class runs the same filter with its
    joint mass split by how the robot got where it is: ``N`` (no floor arrival in the last
    ``window`` frames) and ``K_1 .. K_window`` (arrived through the floor 1 .. window frames
    ago)::

        predict:  K_1 <- k / A (the whole mass),   K_{j+1} <- (1 - k) K_j W,
                  N   <- (1 - k) (N + K_window) W
        update:   every part times L_a(z), then normalized by the total

    The parts always add up to the aspect filter's own posterior (same ``T``, same
    likelihood; the tests hold this), so ``sum_j K_j`` is an exact posterior probability of
    "kidnapped recently" under the filter's own model, not a statistic with a tuned
    threshold.  On a run without teleports it stays near ``window * k`` (the prior of an
    arrival), since the walk explains every frame at least as well as an arrival from anywhere
    does; a teleport to an aspect the walk cannot reach makes it jump to about 0.5 at the first
    frame after it (the likelihood's outlier floor bounds the evidence of one frame) and close to
    1 at the second (as long as the walk holds no hidden uniform part: it must be the
    floor-free graph walk).  A flag is raised on the frame where the posterior first exceeds
    ``level`` (default 0.5: a kidnapping is then more probable than not), once per excursion.

    With one frame (``window=1``) the posterior is ``k mean_a L_a / sum_a p'_a L_a``
    (:attr:`hierloc.bayes.AspectFilter.last_kidnap_posterior`).

    A teleport inside the aspect the belief is already in cannot show on this level; the
    particle filter's own relocalization mixture (:meth:`hierloc.bayes.ParticleFilter.update`
    with ``arrival``) handles that case.

    What :meth:`step` returns as ``flag`` is the frame to act on (open the compass gate, inject
    particles): the first of an excursion above ``level``.  What to *report* is
    :attr:`confirmed`, which with ``confirm=True`` (the default) waits for the next frame and
    asks the same question with it: the posterior that the robot arrived through the floor in
    the ``window`` frames counted at the flagged frame, given the frames up to the next one
    (a fixed-lag smoother of one frame; one more part ``K_window+1`` keeps that mass, and the
    parts ``K_1 .. K_window`` and the belief are unchanged by it).  It is reported when that
    exceeds ``level`` too.  A teleport keeps it high: the next frame is explained from the new
    place as well as the flagged one was, even where the walk can reach that place within the
    window and the posterior of an arrival in the *next* window falls at once.  One odd frame
    does not: a 60%-occluded view that the robust fit happened to explain well in a wrong
    aspect (campus, seed 10, the only excursion in the runs without teleports at 45 and 60%
    occlusion, 24 seeds on each world) lifted the posterior to 0.73 for one frame, and the
    next frame, explained by the aspect the belief had left, refuted it.
    ``confirm=False`` reports at the first frame.
    """

    def __init__(self, n_aspects: int, window: int = 3, level: float = 0.5, prior=None,
                 confirm: bool = True):
        if not isinstance(confirm, (bool, np.bool_)):
            raise HierlocError(f"KidnapPosterior.confirm: expected True or False, got "
                               f"{confirm!r}")
        for name, v, lo in (("n_aspects", n_aspects, 1), ("window", window, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise HierlocError(f"KidnapPosterior.{name}: expected an integer >= {lo}, got "
                                   f"{v!r}")
        lv = _probability(level, "KidnapPosterior.level", closed_low=False)
        self.n_aspects = int(n_aspects)
        self.window = int(window)
        self.level = lv
        self.confirm = bool(confirm)
        self.reset(prior)

    def reset(self, prior=None) -> None:
        """Restart from ``prior`` (None: uniform), with no recent arrival."""
        a = self.n_aspects
        # rows: N, K_1 .. K_window, and K_window+1 when confirming (merged into N otherwise)
        self._lm = np.full((self.window + 1 + int(self.confirm), a), -np.inf)
        if prior is None:
            self._lm[0] = -np.log(a)
        else:
            p = np.asarray(prior, dtype=float)
            if p.shape != (a,) or not np.all(np.isfinite(p)) or (p < 0).any() or \
                    not p.sum() > 0:
                raise HierlocError(f"KidnapPosterior.prior: expected ({a},) non-negative "
                                   f"probabilities, got {p!r}")
            with np.errstate(divide="ignore"):
                self._lm[0] = np.log(p / p.sum())
        self.posterior = 0.0
        self._above = False
        self._pending = False     # the last frame raised a flag that awaits confirmation
        self.confirmed = False

    @property
    def belief(self) -> np.ndarray:
        """(A,) the total belief over aspects (equals the aspect filter's posterior)."""
        lp = log_sum_exp(self._lm, axis=0)
        p = np.exp(lp - log_sum_exp(lp))
        return p / p.sum()

    @property
    def parts(self) -> np.ndarray:
        """(window + 1, A) the joint masses ``N, K_1, .., K_window`` (sum to one)."""
        lm = self._lm[: self.window + 1].copy()
        if self.confirm:    # an arrival more than ``window`` frames ago counts as N
            lm[0] = np.logaddexp(lm[0], self._lm[-1])
        m = np.exp(lm - log_sum_exp(lm.ravel()))
        return m / m.sum()

    def step(self, matrix, kidnap_prior: float, log_likelihood) -> tuple[bool, float]:
        """Predict with the (A, A) row-stochastic ``matrix`` whose floor share is
        ``kidnap_prior`` (``k``; every entry holds at least ``k / A``), update with the (A,)
        log-likelihoods; returns ``(flag, posterior)`` (the flag at the first frame of an
        excursion above ``level``) and sets :attr:`confirmed` (the frame a kidnapping is
        reported, see the class docstring)."""
        a = self.n_aspects
        t = np.asarray(matrix, dtype=float)
        if t.shape != (a, a) or not np.all(np.isfinite(t)):
            raise HierlocError(f"KidnapPosterior.step: matrix must be a finite ({a}, {a}) "
                               f"array, got shape {t.shape}")
        k = _probability(kidnap_prior, "KidnapPosterior.step: kidnap_prior", closed_low=True)
        ll = np.asarray(log_likelihood, dtype=float)
        if ll.shape != (a,) or np.isnan(ll).any():
            raise HierlocError(f"KidnapPosterior.step: expected ({a},) log-likelihoods without "
                               f"NaN, got shape {ll.shape}")
        walk = np.maximum((t - k / a) / (1.0 - k), 0.0)
        with np.errstate(divide="ignore"):
            lw = np.log(walk)
            l1k = np.log1p(-k)
            lm = self._lm
            moved = log_sum_exp(lm[:, :, None] + lw[None], axis=1)      # (rows, A)
            new = np.empty_like(lm)
            new[0] = l1k + np.logaddexp(moved[0], moved[-1])
            new[2:] = l1k + moved[1:-1]
            new[1] = (np.log(k / a) if k > 0 else -np.inf) + log_sum_exp(lm.ravel())
        # the likelihood, handled as AspectFilter.update does
        if np.isposinf(ll).any():
            ll = np.where(np.isposinf(ll), 0.0, -np.inf)
        fin = np.isfinite(ll)
        if fin.any():
            joint = new + (ll - float(ll[fin].max()))[None]
            if log_sum_exp(joint.ravel()) > -np.inf:
                new = joint
            else:   # the prior is zero wherever the frame is possible (floor 0): restart there
                new = np.full_like(new, -np.inf)
                new[0] = ll - float(ll[fin].max())
        self._lm = new - log_sum_exp(new.ravel())
        w = self.window
        kp = float(np.exp(log_sum_exp(self._lm[1: w + 1].ravel())))
        self.posterior = min(max(kp, 0.0), 1.0)
        above = self.posterior > self.level
        flag = above and not self._above
        self._above = above
        if not self.confirm:
            self.confirmed = flag
        else:
            # the flagged frame's window (arrivals 2 .. window + 1 frames ago), one frame later
            lag = float(np.exp(log_sum_exp(self._lm[2: w + 2].ravel())))
            self.confirmed = self._pending and lag > self.level
            self._pending = flag
        return bool(flag), self.posterior
