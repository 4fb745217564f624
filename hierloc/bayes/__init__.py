"""hierloc.bayes: the Bayesian layer on top of the hierarchical map.

This project's design of the "probabilistic function for the momentary positional estimate"
computed with short-range odometry that Jogan et al. (Sections 2 and 3.2) names as future work,
applied to the two-level localization of Štivec et al. (Section 3.2: the aspect by the least robust
reconstruction error, the position by the nearest training projection):

* :mod:`.aspect_filter`: discrete Bayes filter over the aspects of the top-level graph
  (odometry transitions, calibrated likelihoods of the robust errors);
* :mod:`.particles`: particle filter in the current aspect's bottom-level layout;
* :mod:`.heading`: a Kalman filter of the compass shift with the odometry turns, and the
  vote over all rotations that gives the first frames their heading;
* :mod:`.kidnap`: the posterior of a recent teleport under the aspect filter's own model
  (:class:`KidnapPosterior`);
* :mod:`.resample`: correct, seeded resamplers and log-weight arithmetic.
"""

from hierloc.bayes.aspect_filter import AspectFilter, ErrorLikelihood, TransitionModel
from hierloc.bayes.heading import HeadingFilter, HeadingParams, HeadingVote
from hierloc.bayes.kidnap import KidnapPosterior
from hierloc.bayes.particles import (
    NO_NOISE,
    AppearanceLikelihood,
    MotionNoise,
    ParticleEstimate,
    ParticleFilter,
    ParticleParams,
)
from hierloc.bayes.resample import (
    effective_sample_size,
    inverse_cdf_indices,
    log_sum_exp,
    multinomial_indices,
    multinomial_resample,
    normalize_log,
    residual_count,
    residual_indices,
    residual_resample,
    stratified_indices,
    stratified_resample,
    systematic_indices,
    systematic_resample,
)

__all__ = [
    "NO_NOISE",
    "AppearanceLikelihood",
    "AspectFilter",
    "ErrorLikelihood",
    "HeadingFilter",
    "HeadingParams",
    "HeadingVote",
    "KidnapPosterior",
    "MotionNoise",
    "ParticleEstimate",
    "ParticleFilter",
    "ParticleParams",
    "TransitionModel",
    "effective_sample_size",
    "inverse_cdf_indices",
    "log_sum_exp",
    "multinomial_indices",
    "multinomial_resample",
    "normalize_log",
    "residual_count",
    "residual_indices",
    "residual_resample",
    "stratified_indices",
    "stratified_resample",
    "systematic_indices",
    "systematic_resample",
]
