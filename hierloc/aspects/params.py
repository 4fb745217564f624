"""Parameters of the multiple-eigenspace clustering (Štivec et al., Sections 2.1 and 2.2).

The parameter set of the recover-and-select multiple eigenspaces of Leonardis, Bischof & Maver
(2002) as summarized by Štivec et al., Section 2.1, grouped by stage: :class:`AspectParams`
holds the working space, the growth thresholds and the MDL weights, and nests
:class:`NoiseScaleParams` (the noise variance ``sigma^2`` every threshold is a multiple of,
estimated from the data and never set per world; :func:`hierloc.aspects.grow.noise_scale`),
:class:`AssignParams` (the neighbourhood-consistent final clusters,
:func:`hierloc.aspects.grow.consistent_clusters`) and :class:`TabuParams` (the search of the
MDL selection, :func:`hierloc.aspects.select.maximize_qubo`).

    from dataclasses import replace
    p = AspectParams()
    p = replace(p, assign=replace(p.assign, knn=6))
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hierloc._validate import Checker

__all__ = ["AspectParams", "AssignParams", "NoiseScaleParams", "TabuParams"]

_SPACES = ("gram", "coefficients", "pixels")
_ESTIMATES = ("bounded", "sequence", "neighbours")


@dataclass(frozen=True)
class NoiseScaleParams:
    """The per-pixel noise variance ``sigma^2`` that scales every threshold
    (:func:`hierloc.aspects.grow.noise_scale`).

    estimate : ``"bounded"`` (default): the ``"sequence"`` scale while consecutive frames are
        views of one place (half their median per-pixel squared distance at most
        ``sequence_fraction`` of the same over all pairs: a continuous drive), else the median
        change of one panorama under a rotation by ``rotation_deg`` (measured on every image
        alone); plain vectors without a panorama shape get the ``"sequence"`` scale.  Sparse
        captures and unordered tours, whose consecutive frames are different places, so keep
        thresholds of the size a dense drive gives.  ``"sequence"``: half the median per-pixel
        squared difference of consecutive frames.  ``"neighbours"``: half the median per-pixel
        squared distance of every image to its nearest neighbour.
    sigma : a known per-pixel noise standard deviation instead of the estimate (default None:
        estimate).
    rotation_deg : the rotation of ``"bounded"`` (default 1.875 degrees, one column of a
        192-column panorama), a change of viewpoint of the size of the frame-to-frame change
        of a dense drive.
    sequence_fraction : the fraction of ``"bounded"`` (default 0.2), between the ratios of
        dense drives and of captures a metre apart.
    """

    estimate: str = "bounded"
    sigma: float | None = None
    rotation_deg: float = 1.875
    sequence_fraction: float = 0.2

    def __post_init__(self):
        c = Checker("NoiseScaleParams", self)
        c.choice("estimate", _ESTIMATES)
        c.number("sigma", 0, lo_open=True, optional=True)
        c.number("rotation_deg", 0, 360, lo_open=True, hi_open=True)
        c.number("sequence_fraction", 0, lo_open=True)


@dataclass(frozen=True)
class AssignParams:
    """The final clusters (:func:`hierloc.aspects.grow.consistent_clusters`; Štivec et al.
    Sect. 2.1: "images at the same place on different passes fall into the same cluster").

    Every image goes to the eigenspace of least mean squared error over itself and its ``knn``
    nearest images (pixel distance), the eigenspaces are refit on their images, until no image
    changes.  Where the frames are not a continuous drive (the ``"bounded"`` noise scale is the
    rotation change) a neighbour's squared error counts at most ``theta1 sigma^2``: the
    neighbours of a sparse capture are other places, and an eigenspace that does not encode a
    neighbour learns nothing from it.

    knn : neighbours of every image (default 12, the growth front's ``knn``; 0 keeps the
        selected eigenspaces and their overlapping members).  A place passed twice is grown
        into two overlapping eigenspaces, one per pass, and the neighbours, which include the
        other pass's images, give it to one of them.  Chosen in
        ``evaluation/ablations/assign_knn/``.
    rounds : at most this many rounds (default 30).
    """

    knn: int = 12
    rounds: int = 30

    def __post_init__(self):
        c = Checker("AssignParams", self)
        c.integer("knn", 0)
        c.integer("rounds", 1)


@dataclass(frozen=True)
class TabuParams:
    """The tabu search of the MDL selection (single-bit flips after the greedy start;
    :func:`hierloc.aspects.select.maximize_qubo`).

    iters : maximum iterations (default 200).
    patience : stop after this many iterations without improvement (default 40).
    tenure : a flipped bit stays tabu for this many iterations (default 7).
    """

    iters: int = 200
    patience: int = 40
    tenure: int = 7

    def __post_init__(self):
        c = Checker("TabuParams", self)
        c.integer("iters", 0)
        c.integer("patience", 1)
        c.integer("tenure", 0)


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
    noise : the noise scale ``sigma^2``, a :class:`NoiseScaleParams`.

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

    Final clusters
    --------------
    assign : the neighbourhood-consistent final clusters, an :class:`AssignParams`.

    MDL selection (Štivec et al. Sect. 2.1; maximize m^T Q m)
    ---------------------------------------------------------
    Savings of a hypothesis of n_i images, summed squared error xi_i, dimension p_i, with D
    pixels: ``q_ii = K1 n_i - K2 xi_i - K3 N_i``, ``N_i = (p_i + 1) D + p_i n_i`` stored values,
    where K1 = ``k1``, K2 = ``k2 / (D sigma^2)``, K3 = ``k3 / D`` (a stored value costs 1/D of
    a raw image; so one eigenimage costs ``k3`` images).
    k1 : gain per image encoded (default 1.0).
    k2 : weight of the residual (default 0.1).
    k3 : weight of the model cost (default 1.0).
    tabu : the search of the selection, a :class:`TabuParams`.
    """

    space: str = "gram"
    energy: float = 0.99
    noise: NoiseScaleParams = field(default_factory=NoiseScaleParams)
    theta1: float = 5.0
    theta2: float = 2.5
    seed_size: int = 3
    seed_dim: int = 0
    seed_stride: int = 2
    knn: int = 12
    max_dim: int = 2
    growth_fraction: float = 0.5
    raise_margin: float = 0.0
    assign: AssignParams = field(default_factory=AssignParams)
    k1: float = 1.0
    k2: float = 0.1
    k3: float = 1.0
    tabu: TabuParams = field(default_factory=TabuParams)

    def __post_init__(self):
        c = Checker("AspectParams", self)
        c.choice("space", _SPACES)
        c.number("energy", 0, 1, lo_open=True)
        c.instance("noise", NoiseScaleParams)
        for name in ("theta1", "theta2", "k1", "k2", "k3"):
            c.number(name, 0, lo_open=True)
        c.number("growth_fraction", 0, 1, lo_open=True)
        c.number("raise_margin", 0)
        c.integer("seed_size", 1)
        c.integer("seed_dim", 0, 1)
        for name, low in (("seed_stride", 1), ("knn", 1), ("max_dim", 0)):
            c.integer(name, low)
        if self.seed_dim > self.max_dim:
            c.fail("seed_dim", f"<= max_dim ({self.max_dim})")
        c.instance("assign", AssignParams)
        c.instance("tabu", TabuParams)
