"""Kidnapping detection: the posterior of a teleport under the filter's own model.

Štivec et al., Section 3.2 evaluates localization as solving the kidnapped robot problem frame by
frame; with the Bayesian layer (Jogan et al.'s "probabilistic function for the momentary
positional estimate", Sections 2 and 3.2) a filter carries its belief from frame to frame and
must notice when that belief has become wrong.

:class:`KidnapPosterior` (used by the ``filter`` method): the aspect filter's transition floor
(a small floor to every aspect, so that a kidnapped robot can be found again) is a model of a
teleport, probability ``k`` per frame to anywhere; splitting the filter's joint mass by whether
it arrived through the floor in the last few frames gives the exact posterior probability of a
recent kidnapping, and a flag when it is more probable than not.  The aspect belief needs no
flattening on a flag: it already is the posterior of the model with teleports (the floor is how
the filter found the new aspect).  Under heavy occlusion the calibrated likelihood is
overconfident; the filter's tempered likelihood and occluded outlier floor
(:class:`~hierloc.localize.params.FilterParams`) and the confirmation by the next frame
(:attr:`KidnapPosterior.confirmed`) keep single odd frames from being reported.  The
augmented-MCL averages of Thrun, Burgard & Fox (Probabilistic Robotics, Sect. 8.3.5) were
measured against it and left out (``evaluation/ablations/removed/kidnap_test/``).
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError
from hierloc.bayes.resample import log_sum_exp

__all__ = ["KidnapPosterior"]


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
    does not: a heavily occluded view that the robust fit happened to explain well in a wrong
    aspect lifts the posterior for one frame, and the next frame, explained by the aspect the
    belief had left, refutes it (``evaluation/ablations/kidnap_confirm/``).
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
