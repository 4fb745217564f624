"""Parameters of the multiple-eigenspace clustering (Štivec et al., Sections 2.1 and 2.2).

Implements the parameter set of the recover-and-select multiple eigenspaces of Leonardis,
Bischof & Maver (2002) as summarized in Stivec, Jogan & Leonardis (Štivec et al., Section 2.1),
and of the transitional fields of Section 2.2.  Every threshold is a multiple of a noise
variance ``sigma^2`` estimated from the data (never set per world); see
:func:`hierloc.aspects.grow.noise_scale`.
"""

from __future__ import annotations

from dataclasses import dataclass

from hierloc._util import HierlocError

__all__ = ["AspectParams"]

_SPACES = ("gram", "coefficients", "pixels")
_NOISE = ("bounded", "sequence", "neighbours")
_TRUNCATE = ("auto", "always", "never")


@dataclass(frozen=True)
class AspectParams:
    """Parameters of :func:`hierloc.aspects.multiple_eigenspaces` and ``build_aspects``.

    Working space
    -------------
    space : ``"gram"`` (default) grows the hypotheses exactly in pixel space, but computes
        everything (member PCA, errors of candidates) from the n x n Gram matrix of the images,
        so a step costs O(size^2 + size * candidates), independent of D.
        ``"coefficients"`` grows them in the coefficient space of one global eigenspace keeping
        ``energy`` of the variance; the squared distance of an image to the part of the global
        space left out is added to every error, so an error there is the exact pixel-space
        error of the same eigenspace lifted into pixel space (but hypotheses cannot use the
        directions left out).  ``"pixels"`` grows on the centred image vectors (slow; the
        reference the other two are checked against).
    energy : fraction of the variance the global eigenspace keeps (``space="coefficients"``;
        default 0.99).

    Noise scale (all thresholds are multiples of it)
    ------------------------------------------------
    noise : ``"bounded"`` (default): the ``"sequence"`` scale while consecutive frames differ
        by at most ``sequence_fraction`` of what two frames differ by in the median (a
        continuous drive), else the median change of one panorama under a rotation by
        ``rotation_deg`` (measured on every image alone, so sparse captures and unordered
        tours, whose consecutive frames are different places, keep thresholds of the size a
        dense drive gives; :func:`hierloc.aspects.grow.noise_scale`; plain vectors without a
        panorama shape get the ``"sequence"`` scale).  ``"sequence"``: half the
        median per-pixel squared difference of consecutive frames.  ``"neighbours"``: half
        the median per-pixel squared distance of every image to its nearest neighbour.
    noise_sigma : a known per-pixel noise standard deviation instead of the estimate
        (default None: estimate).
    rotation_deg : the rotation of ``"bounded"`` (default 1.875 degrees, one column of a
        192-column panorama: on the simulated office and rooms drives, 0.1 m between frames,
        the change under it is 1.0 and 0.8 times the frame-to-frame change at 48 x 192).
    sequence_fraction : consecutive frames count as views of one place while half their median
        per-pixel squared distance is at most this fraction of the same over all pairs
        (default 0.2: between the largest fraction of a dense drive measured, 0.13, and the
        smallest of a capture a metre apart, 0.31; :func:`hierloc.aspects.grow.noise_scale`).

    Growing (per-pixel mean squared errors, in units of ``sigma^2``)
    ----------------------------------------------------------------
    theta1 : an image may join a hypothesis only if its own error, after the refit, is at most
        ``theta1 * sigma^2`` (default 5.0).
    theta2 : the members' mean error must stay at most ``theta2 * sigma^2`` (default 2.5).
    seed_size : a seed hypothesis is an image and its ``seed_size - 1`` nearest neighbours
        (default 3).
    seed_dim : dimension of the seed eigenspaces, 0 or 1 (default 0).
    seed_stride : every ``seed_stride``-th image seeds a hypothesis (default 2; 1 = every
        image as in the paper).
    knn : candidates for joining a hypothesis are the ``knn`` nearest neighbours of its
        members (the growth front; default 12), so growing costs O(size), not O(n).
    max_dim : largest eigenspace dimension a hypothesis may reach (default 2).
    growth_fraction : at most ``ceil(growth_fraction * size)`` passing candidates are tried at
        once, halved on failure down to one (default 0.5).
    raise_margin : raising the dimension p -> p + 1 is accepted only if the MDL savings of the
        hypothesis, with the images that then pass, exceed the old savings by more than this
        (default 0.0).

    Final clusters (:func:`hierloc.aspects.grow.consistent_clusters`)
    ------------------------------------------------------------------
    assign_knn : every image goes to the eigenspace of least mean squared error over itself
        and its ``assign_knn`` nearest images (pixel distance), the eigenspaces are refit on
        their images, until no image changes (default 12, the growth front's ``knn``; 0 keeps
        the selected eigenspaces and their overlapping members).  Measured on the seed-0
        office / outdoor / campus maps (``hierloc build``): pairs of frames within 0.25 m on
        different passes that share an aspect, of pairs of non-transitional frames, were
        83 / 93 / 86% without it, 89 / 100 / 100% with 6 neighbours, 99 / 100 / 100% with 9
        or 12; the correct aspect of ``hierarchy`` at 0% occlusion 89 / 96 / 95% without,
        92 / 98 / 98% with 6, 96 / 98 / 98% with 12.
    assign_rounds : at most this many rounds (default 30; the seed-0 runs settle in 8 or
        fewer).
    assign_truncate : ``"auto"`` (default): where the frames are not a continuous drive (the
        ``"bounded"`` noise scale is the rotation change) a neighbour's squared error counts at
        most ``theta1 sigma^2``, as an eigenspace that does not encode a neighbour learns
        nothing from it; ``"always"``, ``"never"``.  The neighbours of a sparse capture are
        other places, and uncapped they outweigh the image itself (measured with
        ``build_map`` on every 10th training frame of the seed-0 rooms run, 34 frames in 3
        rooms: 2 aspects of 70% room purity uncapped, 8 of 88% capped); on a continuous
        drive they are views of the same place.

    MDL selection (Štivec et al. Sect. 2.1; maximize m^T Q m)
    ----------------------------------------------------
    Savings of a hypothesis of n_i images, summed squared error xi_i, dimension p_i, with D
    pixels: ``q_ii = K1 n_i - K2 xi_i - K3 N_i``, ``N_i = (p_i + 1) D + p_i n_i`` stored values,
    where K1 = ``k1``, K2 = ``k2 / (D sigma^2)``, K3 = ``k3 / D`` (a stored value costs 1/D of
    a raw image; so one eigenimage costs ``k3`` images).
    k1 : gain per image encoded (default 1.0).
    k2 : weight of the residual (default 0.1).
    k3 : weight of the model cost (default 1.0).
    tabu_iters : maximum tabu-search iterations (single-bit flips) after the greedy start
        (default 200).
    tabu_patience : stop after this many iterations without improvement (default 40).
    tabu_tenure : a flipped bit stays tabu for this many iterations (default 7).
    """

    space: str = "gram"
    energy: float = 0.99
    noise: str = "bounded"
    noise_sigma: float | None = None
    rotation_deg: float = 1.875
    sequence_fraction: float = 0.2
    theta1: float = 5.0
    theta2: float = 2.5
    seed_size: int = 3
    seed_dim: int = 0
    seed_stride: int = 2
    knn: int = 12
    max_dim: int = 2
    growth_fraction: float = 0.5
    raise_margin: float = 0.0
    assign_knn: int = 12
    assign_rounds: int = 30
    assign_truncate: str = "auto"
    k1: float = 1.0
    k2: float = 0.1
    k3: float = 1.0
    tabu_iters: int = 200
    tabu_patience: int = 40
    tabu_tenure: int = 7

    def __post_init__(self):
        def bad(name, want):
            raise HierlocError(f"AspectParams: {name} must be {want}, got "
                               f"{getattr(self, name)!r}")

        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        def is_num(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool)

        if self.space not in _SPACES:
            bad("space", f"one of {_SPACES}")
        if self.noise not in _NOISE:
            bad("noise", f"one of {_NOISE}")
        if not is_num(self.energy) or not 0.0 < self.energy <= 1.0:
            bad("energy", "a number in (0, 1]")
        if self.noise_sigma is not None and (not is_num(self.noise_sigma)
                                             or not self.noise_sigma > 0):
            bad("noise_sigma", "None or a number > 0")
        for name in ("theta1", "theta2", "growth_fraction", "k1", "k2", "k3",
                     "sequence_fraction"):
            v = getattr(self, name)
            if not is_num(v) or not v > 0 or v != v or v == float("inf"):
                bad(name, "a finite number > 0")
        if not is_num(self.rotation_deg) or not 0 < self.rotation_deg < 360:
            bad("rotation_deg", "a number in (0, 360)")
        if self.assign_truncate not in _TRUNCATE:
            bad("assign_truncate", f"one of {_TRUNCATE}")
        if self.growth_fraction > 1:
            bad("growth_fraction", "in (0, 1]")
        for name in ("raise_margin",):
            v = getattr(self, name)
            if not is_num(v) or not 0 <= v < float("inf"):
                bad(name, "a finite number >= 0")
        if not is_int(self.seed_size) or self.seed_size < 1:
            bad("seed_size", "an integer >= 1")
        if not is_int(self.seed_dim) or self.seed_dim not in (0, 1):
            bad("seed_dim", "0 or 1")
        for name, low in (("seed_stride", 1), ("knn", 1), ("max_dim", 0), ("tabu_iters", 0),
                          ("assign_knn", 0), ("assign_rounds", 1),
                          ("tabu_patience", 1), ("tabu_tenure", 0)):
            v = getattr(self, name)
            if not is_int(v) or v < low:
                bad(name, f"an integer >= {low}")
        if self.seed_dim > self.max_dim:
            bad("seed_dim", f"<= max_dim ({self.max_dim})")
