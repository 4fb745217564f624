"""Kidnapping detection and the amount of recovery, as augmented Monte Carlo localization.

Seed 000, Section 3.2 evaluates localization as solving the kidnapped robot problem frame by
frame; with the Bayesian layer (this project's design of seed 001's "probabilistic function
for the momentary positional estimate", Sections 2 and 3.2) a filter carries its belief from
frame to frame and must notice when that belief has become wrong.  This is the test of
augmented MCL (Thrun, Burgard & Fox, Probabilistic Robotics, Sect. 8.3.5): two exponential
averages of the measurement evidence (the normalizer ``w = sum prior * likelihood``),

    w_slow <- w_slow + alpha_slow (w - w_slow),   w_fast <- w_fast + alpha_fast (w - w_fast)

with ``alpha_slow << alpha_fast``.  A sudden drop makes ``w_fast / w_slow`` fall; augmented MCL
then injects random particles with probability ``max(0, 1 - w_fast / w_slow)``.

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

Recovery (done by the caller with the returned fraction f): flatten the aspect belief toward
uniform by f (:meth:`hierloc.bayes.AspectFilter.flatten`) and re-inject ``f * N`` particles
(:meth:`hierloc.bayes.ParticleFilter.inject`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError

__all__ = ["KidnapDetector", "KidnapParams"]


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
