"""Recover-and-select multiple eigenspaces: growing the hypotheses.

Implements the multiple eigenspace analysis of Leonardis, Bischof & Maver, "Multiple
eigenspaces", Pattern Recognition 35 (2002), as summarized in Stivec, Jogan & Leonardis
(Štivec et al., Section 2.1, Fig. 2): seed hypotheses grow by adding images and raising their
eigenspace dimension, regulated by two error measures; the MDL selection of
:mod:`hierloc.aspects.select` then keeps the subset that encodes the images most compactly.

Errors
------
The error of image x in the eigenspace (m, U) is the per-pixel mean squared residual
``rho = ||x - m - U U^T (x - m)||^2 / D``.  Growth is regulated by (Štivec et al. Sect. 2.1):

* the distance of a newly added image: after the refit its rho must be <= theta1 sigma^2;
* the reconstruction error of the eigenspace: the members' mean rho must be <= theta2 sigma^2.

``sigma^2`` is estimated from the data (:func:`noise_scale`), never set per world.

Growth of one hypothesis (members S, dimension p)
-------------------------------------------------
1. Candidates are the growth front: the ``knn`` nearest neighbours (pixel distance) of the
   members that are not members.  Their errors are computed in one matrix product.
2. The candidates with rho <= theta1 sigma^2, best first, are added in a chunk of at most
   ``ceil(growth_fraction |S|)``; the eigenspace is refit (PCA of the members, top p) and the
   chunk is kept if every added image still passes theta1 and the mean passes theta2; else the
   chunk is halved, down to one image.  If the best single candidate fails, nothing passes.
3. When nothing passes at p, the eigenspace of the current members is refit with p + 1 vectors
   and the candidates that then pass are tried as in 2.  The raise is accepted only if the MDL
   savings (``select.savings``) of the grown hypothesis exceed those before the raise
   (the guard against hypotheses swelling into unions of subspaces: one more eigenvector can
   always absorb one more image, but it costs a whole eigenimage, which one image does not pay
   for).  Otherwise the hypothesis is final.

Cost: every image, or every ``seed_stride``-th (a documented regular subset), seeds a
hypothesis; growing one costs O(size * knn * k * p) (front only, chunks grow geometrically),
so the whole growth is O(n), apart from the O(n^2 D) Gram matrix of the global eigenspace and
the nearest-neighbour graph (one matrix product).  A growth state (S, p) that an earlier
hypothesis already passed through leads to the same final hypothesis (growth is
deterministic), so it is looked up instead of grown again.

Final clusters (the loop closing at the top level)
--------------------------------------------------
Štivec et al. Sect. 2.1: "images at the same place on different passes fall into the same
cluster".  The selected eigenspaces overlap (an image may be encoded by several), and where
a place was passed twice, two eigenspaces grown along the two passes both encode it nearly
equally well; giving every image to its own least-error eigenspace then splits the place
between them image by image.  So the final clusters are found by
:func:`consistent_clusters`: every image goes to the eigenspace of least mean squared error
over itself and its ``assign.knn`` nearest images (pixel distance: on a revisited place
these include the other passes' images), every eigenspace is refit on its images (same
dimension), and this repeats until no image changes (at most ``assign.rounds`` times; an
eigenspace left without images is dropped).  Each round lowers or keeps the smoothed cost
the assignment minimizes, like the k-subspaces iteration it is.  ``assign.knn = 0`` keeps
the selected eigenspaces and their overlapping members as they are.

Where the frames are not a continuous drive (a sparse capture or a tour: the noise scale is
not the frame-to-frame change, :func:`noise_scale`) the nearest images are other places,
and their large errors would outweigh the image itself and pull every image into the one
eigenspace least bad for all of them.  There a neighbour's
squared error counts at most ``theta1 sigma^2``, the growth's own acceptance threshold: an
eigenspace that does not encode a neighbour learns nothing from it.

Gram space (default)
--------------------
With ``space="gram"`` every step is computed exactly in pixel space from the n x n Gram
matrix of the centred images (computed once, O(n^2 D)): the PCA of the members from their
centred Gram matrix K = V diag(w) V^T, and the projection of any image onto the eigenimages
U = Zc^T V w^(-1/2) from its inner products with the members.  A step then costs
O(size^3 + size * candidates), independent of D, and gives the same hypotheses as
``space="pixels"`` to rounding (tested).

Coefficient space
-----------------
With ``space="coefficients"`` the images are represented by their coefficients y in a global
eigenspace (mean g, basis V, keeping ``energy`` of the variance) and their squared distance
e^2 to it.  For a hypothesis (m, U) inside that space, the pixel-space eigenspace
(g + V m, V U) has, for every training image, exactly the error ||(I - U U^T)(y - m)||^2 + e^2.
So errors, thresholds and MDL terms are pixel-space quantities; only the hypotheses are
restricted to the global space.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from hierloc._util import HierlocError, as_generator, one_blas_thread
from hierloc.aspects.noise import rotation_change, sensor_noise
from hierloc.aspects.params import AspectParams
from hierloc.aspects.select import savings, select_hypotheses
from hierloc.subspace import Eigenspace
from hierloc.subspace.eigenspace import complete_basis

__all__ = [
    "Hypothesis",
    "MESResult",
    "WorkSpace",
    "estimate_noise",
    "grow_hypotheses",
    "make_workspace",
    "multiple_eigenspaces",
    "noise_scale",
]


# --------------------------------------------------------------------------- input
def _as_matrix(X) -> np.ndarray:
    try:
        A = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError):
        raise HierlocError(f"multiple_eigenspaces: expected a numeric (n, D) array of image "
                           f"vectors, got {type(X).__name__}") from None
    if A.ndim != 2:
        raise HierlocError(f"multiple_eigenspaces: expected an (n, D) array of image vectors, "
                           f"got shape {A.shape}")
    n, D = A.shape
    if n < 2 or D < 1:
        raise HierlocError(f"multiple_eigenspaces: expected at least 2 images of at least 1 "
                           f"pixel, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise HierlocError(f"multiple_eigenspaces: {int(np.count_nonzero(~np.isfinite(A)))} "
                           f"pixel(s) are NaN or infinite; images must be finite")
    return A


# --------------------------------------------------------------------------- workspace
@dataclass(frozen=True, eq=False)
class WorkSpace:
    """The images as the growth sees them.

    Y : (n, k) coordinates (global-eigenspace coefficients, or centred pixels).
    e2 : (n,) squared distance of each image to the span of Y's coordinates (0 in pixels).
    G : (n, n) Gram matrix of the centred images (``space="gram"``), else None.
    origin : (D,) the global mean.   basis : (D, k) orthonormal, or None (pixel space:
    identity).   dist2 : (n, n) exact squared pixel distances.   D : pixels per image.
    energy : fraction of the variance kept.
    """

    Y: np.ndarray
    e2: np.ndarray
    origin: np.ndarray
    basis: np.ndarray | None
    dist2: np.ndarray
    D: int
    energy: float
    G: np.ndarray | None = None

    def lift(self, mean: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel-space mean (D,) and orthonormal basis (D, p) of a hypothesis (mean, U)."""
        if self.basis is None:
            return self.origin + mean, U.copy()
        return self.origin + self.basis @ mean, self.basis @ U


def make_workspace(X: np.ndarray, space: str = "coefficients",
                   energy: float = 0.99) -> WorkSpace:
    """Global eigenspace by the Gram matrix (O(n^2 D)); exact pixel distances from it."""
    n, D = X.shape
    origin = X.mean(axis=0)
    C = X - origin
    G = C @ C.T
    diag = np.diag(G).copy()
    dist2 = np.maximum(diag[:, None] + diag[None, :] - 2.0 * G, 0.0)
    np.fill_diagonal(dist2, 0.0)
    if space in ("pixels", "gram"):
        return WorkSpace(C, np.zeros(n), origin, None, dist2, D, 1.0,
                         G if space == "gram" else None)
    w, V = np.linalg.eigh(G)
    w, V = np.clip(w[::-1], 0.0, None), V[:, ::-1]
    total = float(w.sum())
    tol = (w[0] if w.size else 0.0) * max(n, D) * np.finfo(np.float64).eps
    rank = int(np.count_nonzero(w > tol))
    if total <= 0 or rank == 0:
        k = 0
    else:
        cum = np.cumsum(w[:rank]) / total
        k = int(min(np.searchsorted(cum, energy - 1e-12) + 1, rank))
    s = np.sqrt(w[:k])
    Y = V[:, :k] * s  # coefficients C @ basis, exactly, without forming the product
    basis = (C.T @ V[:, :k]) / s if k else np.zeros((D, 0))
    e2 = np.maximum(diag - np.einsum("ij,ij->i", Y, Y), 0.0)
    kept = float(np.sum(w[:k]) / total) if total > 0 else 1.0
    return WorkSpace(Y, e2, origin, basis, dist2, D, kept)


def estimate_noise(ws: WorkSpace, mode: str = "sequence") -> float:
    """Per-pixel noise variance sigma^2 from the distances between the images.

    ``"sequence"``: half the median of ||x_{i+1} - x_i||^2 / D over consecutive frames (the
    frame-to-frame change; for i.i.d. noise of variance s^2 on a slowly changing sequence this
    is s^2).  ``"neighbours"``: half the median over images of the squared distance to the
    nearest other image, per pixel.  Floored at 1e-12 of the per-pixel variance of the set
    (and 1e-30), so identical images do not give zero thresholds.  The default of the
    builder, bounded by the images' own statistics, is :func:`noise_scale`.
    """
    n = ws.dist2.shape[0]
    if mode == "sequence":
        d = ws.dist2[np.arange(n - 1), np.arange(1, n)]
    elif mode == "neighbours":
        big = ws.dist2 + np.diag(np.full(n, np.inf))
        d = big.min(axis=1)
    else:
        raise HierlocError(f"estimate_noise: mode must be 'sequence' or 'neighbours', "
                           f"got {mode!r}")
    s2 = 0.5 * float(np.median(d)) / ws.D
    var = float(ws.dist2.sum() / (2.0 * n * n * ws.D))  # per-pixel variance of the set
    return max(s2, 1e-12 * var, 1e-30)


def noise_scale(ws: WorkSpace, params: AspectParams, images: np.ndarray | None = None
                ) -> tuple[float, dict]:
    """The per-pixel variance sigma^2 that scales every threshold, and the scales behind it.

    ``params.noise.sigma`` given: its square.  ``params.noise.estimate`` ``"sequence"`` or
    ``"neighbours"``: :func:`estimate_noise`.  ``"bounded"`` (default) with the panoramas
    ``images`` (n, H, W) first asks whether consecutive frames are views of one place: with
    ``s_seq`` the frame-to-frame change (half the median per-pixel squared distance of
    consecutive frames) and ``s_all`` the same over all pairs of frames::

        sigma^2 = s_seq   if s_seq <= sequence_fraction * s_all    (a continuous drive)
                  s_rot   otherwise                                (a sparse capture, a tour)

    with ``s_rot`` the median change of one image under a rotation by
    ``params.noise.rotation_deg``
    (:func:`hierloc.aspects.noise.rotation_change`, measured on every image alone).  On a
    continuous drive consecutive frames differ by a small part of what the run spans, and
    ``s_seq`` is the scale the thresholds were set for; where consecutive frames are
    different places ``s_seq`` is the distance between places, about as large as between any
    two frames, and only ``s_rot`` still measures the change of a small change of viewpoint
    (of the size of the frame-to-frame change of a dense drive).  Measured ``s_seq / s_all``
    (true headings, 48 x 192): 0.07 to 0.13 on the dense drives of the named worlds and of
    indoor-0, indoor-1, outdoor-0 and mixed-0; 0.31 to 0.69 on captures a metre apart (every
    10th frame of the named worlds, ``sparse`` captures of indoor/outdoor/mixed-0 and -1);
    0.9 to 1.1 on tours.  Without ``images`` (plain vectors) ``"bounded"`` is ``"sequence"``.

    The sensor noise (:func:`hierloc.aspects.noise.sensor_noise`) is recorded but scales
    nothing: the thresholds must tolerate the change between neighbouring views, 15 to 20
    times the sensor noise variance on the simulated drives, and the kernel estimate depends
    on the working size (resampling smooths the noise: 1.6e-4 at 48 x 192, 6.7e-5 at
    32 x 128, 5.7e-6 at 64 x 256 on the office run) and counts pixel-scale texture as noise.

    Returns ``(sigma2, stats)``: ``noise_source`` (``"given"``, ``"sequence"``,
    ``"neighbours"`` or ``"rotation"``) and, with ``images``, ``sigma2_rotation`` and
    ``sigma2_sensor`` whatever the mode.
    """
    st: dict = {}
    if images is not None:
        st["sigma2_rotation"] = float(np.median(
            rotation_change(images, params.noise.rotation_deg)))
        if images.shape[1] >= 3 and images.shape[2] >= 3:
            st["sigma2_sensor"] = float(np.median(sensor_noise(images))) ** 2
    noise = params.noise
    if noise.sigma is not None:
        st["noise_source"] = "given"
        return float(noise.sigma) ** 2, st
    if noise.estimate != "bounded":
        st["noise_source"] = noise.estimate
        return estimate_noise(ws, noise.estimate), st
    s2 = st["sigma2_sequence"] = estimate_noise(ws, "sequence")
    st["noise_source"] = "sequence"
    n = ws.dist2.shape[0]
    iu = np.triu_indices(n, 1)
    st["sigma2_pairs"] = 0.5 * float(np.median(ws.dist2[iu])) / ws.D
    rot = st.get("sigma2_rotation")
    if rot is not None and s2 > noise.sequence_fraction * st["sigma2_pairs"]:
        var = float(ws.dist2.sum() / (2.0 * n * n * ws.D))
        s2, st["noise_source"] = max(rot, 1e-12 * var, 1e-30), "rotation"
    return s2, st


# --------------------------------------------------------------------------- hypotheses
@dataclass(frozen=True, eq=False)
class Hypothesis:
    """A grown hypothesis: members (sorted indices), dimension, eigenspace in the working
    coordinates (``model``: (mean, U), or the Gram-space form of ``_kfit``), squared errors
    of its members (pixel units), and its MDL savings."""

    members: np.ndarray
    dim: int
    model: tuple
    member_err2: np.ndarray
    savings: float
    seed: int


def _fix(U: np.ndarray) -> np.ndarray:
    """Sign of each column fixed (largest-magnitude component positive), for determinism."""
    if U.shape[1] == 0:
        return U
    idx = np.argmax(np.abs(U), axis=0)
    sg = np.sign(U[idx, np.arange(U.shape[1])])
    sg[sg == 0] = 1.0
    return U * sg


def _fit_exact(Zc: np.ndarray, p: int) -> np.ndarray:
    """Top-p principal directions of the centred rows Zc, by the smaller Gram matrix."""
    s, k = Zc.shape
    if s <= k:
        w, V = np.linalg.eigh(Zc @ Zc.T)
        w, V = w[::-1][:p], V[:, ::-1][:, :p]
        U = Zc.T @ V
        nrm = np.linalg.norm(U, axis=0)
        good = nrm > 1e-12 * max(1.0, float(nrm.max(initial=0.0)))
        U = U[:, good] / nrm[good]
        if U.shape[1] < p:  # rank-deficient members: complete deterministically
            U = complete_basis(U, p - U.shape[1], rows=range(U.shape[0]))
        else:
            U, _ = np.linalg.qr(U)
    else:
        w, V = np.linalg.eigh(Zc.T @ Zc)
        U = V[:, ::-1][:, :p]
    return _fix(U)


def _fit(Y: np.ndarray, S: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the exact top-p principal directions of the members S."""
    Z = Y[S]
    mean = Z.mean(axis=0)
    if p == 0:
        return mean, np.zeros((Y.shape[1], 0))
    return mean, _fit_exact(Z - mean, p)


def _err2(Y, e2, idx, mean, U) -> np.ndarray:
    """Squared pixel errors of images ``idx`` in (mean, U): one product for all of them."""
    Z = Y[idx] - mean
    r = np.einsum("ij,ij->i", Z, Z)
    if U.shape[1]:
        P = Z @ U
        r = r - np.einsum("ij,ij->i", P, P)
    return np.maximum(r, 0.0) + e2[idx]


def _kfit(G: np.ndarray, S: np.ndarray, p: int):
    """Exact pixel-space PCA of the members S from the Gram matrix G alone.

    With the centred member Gram K = H G[S, S] H = V diag(w) V^T, the eigenimages are
    U = Zc^T V w^(-1/2); an image's projection is then V^T w^(-1/2) k with k its centred
    inner products with the members.  Returns the model (S, V w^(-1/2), row means, mean).
    """
    Gss = G[np.ix_(S, S)]
    rm = Gss.mean(axis=1)
    tm = float(rm.mean())
    if p == 0:
        return S, np.zeros((S.size, 0)), rm, tm
    K = Gss - rm[:, None] - rm[None, :] + tm
    w, V = np.linalg.eigh(K)
    w, V = w[::-1][:p], V[:, ::-1][:, :p]
    good = w > 1e-12 * max(float(w[0]), 1e-300)
    return S, V[:, good] / np.sqrt(w[good]), rm, tm


def _kerr2(G: np.ndarray, dG: np.ndarray, model, J: np.ndarray) -> np.ndarray:
    """Squared pixel errors of images J in a Gram-space model: one product for all."""
    S, Vs, rm, tm = model
    Gsj = G[np.ix_(S, J)]
    cm = Gsj.mean(axis=0)
    r = dG[J] - 2.0 * cm + tm
    if Vs.shape[1]:
        P = Vs.T @ (Gsj - rm[:, None] - cm[None, :] + tm)
        r = r - np.einsum("ij,ij->j", P, P)
    return np.maximum(r, 0.0)


def _lift_kernel(ws: WorkSpace, model):
    """Pixel-space mean and orthonormal basis of a Gram-space model."""
    S, Vs, _, _ = model
    Z = ws.Y[S]
    mc = Z.mean(axis=0)
    U = (Z - mc).T @ Vs
    return ws.origin + mc, _fix(U)


class _Grower:
    def __init__(self, ws: WorkSpace, params: AspectParams, sigma2: float):
        self.Y, self.e2, self.D = ws.Y, ws.e2, ws.D
        self.G = ws.G
        if ws.G is not None:
            self.dG = np.diag(ws.G).copy()
        self.p = params
        self.sigma2 = sigma2
        self.th1 = params.theta1 * sigma2 * ws.D  # thresholds on squared (summed) errors
        self.th2 = params.theta2 * sigma2 * ws.D
        n = ws.Y.shape[0]
        kk = min(params.knn, n - 1)
        d = ws.dist2 + np.diag(np.full(n, np.inf))
        # stable argsort: ties broken by index, so the graph is deterministic
        self.nn = np.argsort(d, axis=1, kind="stable")[:, :kk]
        self.memo: dict[bytes, int] = {}
        self.n_fits = 0
        self.n_fits_members = 0
        self.n_failed_fits = 0
        self.n_raises = [0, 0]  # tried, accepted

    def fit(self, S, p):
        if self.G is not None:
            return _kfit(self.G, S, p)
        return _fit(self.Y, S, p)

    def err2(self, model, idx):
        if self.G is not None:
            return _kerr2(self.G, self.dG, model, idx)
        return _err2(self.Y, self.e2, idx, *model)

    def savings(self, S, p, err2) -> float:
        return savings(len(S), p, float(err2.sum()), self.D, self.sigma2, self.p)

    def _front(self, S: np.ndarray) -> np.ndarray:
        n = self.Y.shape[0]
        mark = np.zeros(n, bool)
        mark[self.nn[S].ravel()] = True
        mark[S] = False
        return np.flatnonzero(mark)

    def _try_chunks(self, S, p, passing):
        """Add the best chunk of ``passing`` (sorted best first) that keeps the tests."""
        b = min(passing.size, max(1, math.ceil(self.p.growth_fraction * S.size)))
        while b >= 1:
            T = np.union1d(S, passing[:b])
            model = self.fit(T, p)
            self.n_fits += 1
            self.n_fits_members += T.size
            err = self.err2(model, T)
            new = np.isin(T, passing[:b], assume_unique=True)
            if err[new].max() <= self.th1 and err.mean() <= self.th2:
                return T, model, err
            self.n_failed_fits += 1
            if b == 1:
                return None
            b //= 2
        return None

    def _passing(self, S, model):
        F = self._front(S)
        if F.size == 0:
            return F
        eF = self.err2(model, F)
        order = np.argsort(eF, kind="stable")
        F, eF = F[order], eF[order]
        return F[eF <= self.th1]

    def grow(self, seed: int) -> tuple[Hypothesis | None, int]:
        """Grow from ``seed``; returns (hypothesis or None, index of an identical earlier
        hypothesis or -1)."""
        prm = self.p
        S = np.unique(np.concatenate([[seed], self.nn[seed, :prm.seed_size - 1]]))
        p = min(prm.seed_dim, S.size - 1)
        model = self.fit(S, p)
        err = self.err2(model, S)
        while err.mean() > self.th2 or err.max() > self.th1:
            # a seed that its own eigenspace does not encode: raise p while possible
            if p + 1 > min(prm.max_dim, S.size - 1):
                return None, -1
            p += 1
            model = self.fit(S, p)
            err = self.err2(model, S)
        path = []
        while True:
            key = S.tobytes() + p.to_bytes(2, "little")
            hit = self.memo.get(key)
            if hit is not None:
                return None, hit
            path.append(key)
            passing = self._passing(S, model)
            got = self._try_chunks(S, p, passing) if passing.size else None
            if got is not None:
                S, model, err = got
                continue
            # nothing passes at p: try p + 1, guarded by the MDL savings
            if p + 1 > min(prm.max_dim, S.size - 1):
                break
            model1 = self.fit(S, p + 1)
            self.n_fits += 1
            self.n_raises[0] += 1
            passing = self._passing(S, model1)
            if passing.size == 0:
                break
            got = self._try_chunks(S, p + 1, passing)
            if got is None:
                break
            T, model2, err2 = got
            if self.savings(T, p + 1, err2) <= self.savings(S, p, err) + prm.raise_margin:
                break
            S, p, model, err = T, p + 1, model2, err2
            self.n_raises[1] += 1
        h = Hypothesis(S, p, model, err, self.savings(S, p, err), seed)
        self._path = path
        return h, -1


def grow_hypotheses(ws: WorkSpace, params: AspectParams, sigma2: float):
    """Grow every ``seed_stride``-th image into a hypothesis; identical ones are merged.

    Returns (hypotheses, stats dict).
    """
    g = _Grower(ws, params, sigma2)
    n = ws.Y.shape[0]
    seeds = np.arange(0, n, params.seed_stride)
    hyps: list[Hypothesis] = []
    by_members: dict[bytes, int] = {}
    n_invalid = n_memo = 0
    for s in seeds:
        h, hit = g.grow(int(s))
        if hit >= 0:
            n_memo += 1
            continue
        if h is None:
            n_invalid += 1
            continue
        key = h.members.tobytes() + h.dim.to_bytes(2, "little")
        idx = by_members.get(key)
        if idx is None:
            idx = len(hyps)
            by_members[key] = idx
            hyps.append(h)
        for k in g._path:
            g.memo[k] = idx
    stats = {
        "n_seeds": int(seeds.size),
        "n_hypotheses": len(hyps),
        "n_invalid_seeds": n_invalid,
        "n_memo_hits": n_memo,
        "n_fits": g.n_fits,
        "mean_fit_size": g.n_fits_members / max(g.n_fits, 1),
        "n_failed_fits": g.n_failed_fits,
        "n_raises_tried": g.n_raises[0],
        "n_raises_accepted": g.n_raises[1],
        "mean_size": float(np.mean([h.members.size for h in hyps])) if hyps else 0.0,
        "mean_dim": float(np.mean([h.dim for h in hyps])) if hyps else 0.0,
    }
    return hyps, stats


# --------------------------------------------------------------------------- final clusters
def consistent_clusters(g: _Grower, models: list, dims: np.ndarray, dist2: np.ndarray,
                        k: int, rounds: int, cap: float | None = None
                        ) -> tuple[list, np.ndarray, np.ndarray, int, np.ndarray]:
    """Neighbourhood-consistent final clusters (module docstring).

    ``g``: the grower (its exact fit / error in the working space), ``models`` and ``dims``:
    the selected eigenspaces, ``dist2``: (n, n) squared pixel distances, ``k`` neighbours,
    ``cap``: largest squared (summed) error a neighbour contributes (None: no cap).
    Returns ``(models, dims, labels (n,) into them, rounds run, (n, A) squared errors of
    every image in the returned models)``.
    """
    n = dist2.shape[0]
    everyone = np.arange(n)
    k = int(min(k, n - 1))
    nb = np.argsort(dist2 + np.diag(np.full(n, np.inf)), axis=1, kind="stable")[:, :k]
    E2 = np.column_stack([g.err2(m, everyone) for m in models])
    dims = np.asarray(dims, dtype=np.int64)
    labels = None
    done = 0
    while done < rounds:
        done += 1
        En = E2 if cap is None else np.minimum(E2, cap)
        cost = (E2 + En[nb].sum(axis=1)) / (k + 1)
        lab = np.argmin(cost, axis=1)
        used = np.unique(lab)
        lab = np.searchsorted(used, lab)
        if labels is not None and used.size == len(models) and np.array_equal(lab, labels):
            break
        dims = dims[used]
        models = []
        for j in range(used.size):
            S = np.flatnonzero(lab == j)
            models.append(g.fit(S, int(min(dims[j], S.size - 1))))
        dims = np.array([m[1].shape[1] for m in models], dtype=np.int64)
        E2 = np.column_stack([g.err2(m, everyone) for m in models])
        labels = lab
    return models, dims, labels, done, E2


# --------------------------------------------------------------------------- driver
@dataclass(frozen=True, eq=False)
class MESResult:
    """Result of :func:`multiple_eigenspaces`.

    eigenspaces : selected eigenspaces in pixel space (``hierloc.subspace.Eigenspace``:
        mean (D,), orthonormal basis (D, p), eigenvalues (p,), coeffs (p, n_members)).
    members : per eigenspace, the sorted indices of the images it encodes (disjoint after the
        consistent final clusters; with ``assign.knn = 0`` they may overlap, and the
        transitional fields resolve that).
    errors : (n, A) reconstruction error ``e_ij = ||x_i - xhat_ij||`` (not squared) of every
        image in every selected eigenspace.
    dims : (A,) eigenspace dimensions.
    sigma2 : the per-pixel noise variance the thresholds were scaled by.
    stats : growth and selection statistics.   timings : seconds per step.
    """

    eigenspaces: list
    members: list
    errors: np.ndarray
    dims: np.ndarray
    sigma2: float
    stats: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def multiple_eigenspaces(X, params: AspectParams | None = None, rng=None,
                         shape: tuple[int, int] | None = None) -> MESResult:
    """Recover-and-select multiple eigenspaces of the images ``X`` (n, D).

    The number of eigenspaces emerges from the data (MDL selection).  ``shape`` (H, W) with
    ``H * W = D`` says that the rows are panoramas, which the default noise scale
    (:func:`noise_scale`) measures one by one.  When no hypothesis pays for itself (MDL
    would encode no image: every image is far from every other at the noise scale) the one
    of largest savings is kept (``stats["selection_fallback"]``), so that there is an
    eigenspace to assign the images to.  ``rng`` (seed or Generator) is accepted for the
    common interface; the algorithm itself is deterministic, so the same input gives the
    same result bit for bit.
    """
    params = AspectParams() if params is None else params
    if not isinstance(params, AspectParams):
        raise HierlocError(f"multiple_eigenspaces: params must be AspectParams, got "
                           f"{type(params).__name__}")
    as_generator(rng)
    A = _as_matrix(X)
    images = None
    if shape is not None:
        h, w = (int(v) for v in shape)
        if h < 1 or w < 1 or h * w != A.shape[1]:
            raise HierlocError(f"multiple_eigenspaces: shape {tuple(shape)} does not hold "
                               f"{A.shape[1]} pixels per image")
        images = A.reshape(A.shape[0], h, w)
    t = {}
    t0 = time.perf_counter()
    ws = make_workspace(A, params.space, params.energy)
    t["workspace"] = time.perf_counter() - t0
    sigma2, noise_stats = noise_scale(ws, params, images)
    t1 = time.perf_counter()
    n = A.shape[0]
    with one_blas_thread():
        hyps, stats = grow_hypotheses(ws, params, sigma2)
        stats.update(noise_stats)
        t["grow"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        sel, sel_stats = select_hypotheses(hyps, n, ws.D, sigma2, params)
        stats.update(sel_stats)
        stats["selection_fallback"] = not sel and bool(hyps)
        if not sel and hyps:
            sel = [int(np.argmax([h.savings for h in hyps]))]
        t["select"] = time.perf_counter() - t2
        t3 = time.perf_counter()
        chosen = [hyps[i] for i in sel]
        # order the eigenspaces by their first member (capture order)
        chosen.sort(key=lambda h: (int(h.members[0]), -h.members.size))
        g = _Grower.__new__(_Grower)  # only for its fit/err dispatch
        g.Y, g.e2, g.G = ws.Y, ws.e2, ws.G
        if ws.G is not None:
            g.dG = np.diag(ws.G).copy()
        everyone = np.arange(n)
        final = [(h.model, h.members.copy()) for h in chosen]
        E2 = None
        if params.assign.knn > 0 and len(chosen) > 1:
            truncate = noise_stats.get("noise_source") == "rotation"
            cap = params.theta1 * sigma2 * ws.D if truncate else None
            stats["assign_truncated"] = truncate
            models, _, lab, rounds, E2 = consistent_clusters(
                g, [h.model for h in chosen], np.array([h.dim for h in chosen]), ws.dist2,
                params.assign.knn, params.assign.rounds, cap)
            final = [(m, np.flatnonzero(lab == j)) for j, m in enumerate(models)]
            stats["assign_rounds"] = rounds
            stats["n_selected"] = len(chosen)
        spaces, members, cols = [], [], []
        for i, (model, mem) in enumerate(final):
            if ws.G is not None:
                mean, U = _lift_kernel(ws, model)
            else:
                mean, U = ws.lift(*model)
            co = U.T @ (A[mem] - mean).T
            ev = np.sum(co * co, axis=1) / mem.size
            spaces.append(Eigenspace(mean, U, ev, co))
            members.append(mem)
            cols.append(np.sqrt(g.err2(model, everyone) if E2 is None else E2[:, i]))
        errors = np.column_stack(cols) if cols else np.zeros((n, 0))
        covered = np.zeros(n, bool)
        for m in members:
            covered[m] = True
        stats.update({
            "n_aspects": len(final),
            "global_dim": int(ws.Y.shape[1]) if ws.basis is not None else ws.D,
            "global_energy": ws.energy,
            "n_uncovered": int(n - covered.sum()),
            "n_multiple": int(np.sum(np.bincount(np.concatenate(members), minlength=n) > 1))
            if members else 0,
        })
    t["finish"] = time.perf_counter() - t3
    t["total"] = time.perf_counter() - t0
    return MESResult(spaces, members, errors, np.array([e.dim for e in spaces], int), sigma2,
                     stats, t)
