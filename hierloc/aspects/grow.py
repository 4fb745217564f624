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

Seeds
-----
The ``seed_stride``-th images (a documented regular subset; 1 = every image as in the
paper) seed hypotheses in capture order, but only where the appearance is new: an image
already a member of ``SEED_COVER`` (3) grown hypotheses seeds none.  On a drive that passes a
place again, the hypotheses grown on the first pass already take in the later passes of the
place, so a later pass seeds nothing, and the number of hypotheses grows with the places of
the run, not with its passes (ten laps of outdoor-0, 10,391 frames: 116 seeds grow, the
other 5,080 images of the stride are already encoded; one lap, 1,038 frames: 111).  Three
hypotheses per image leave the MDL selection alternatives at every place: with one, the
selected eigenspaces follow where the seeds happened to fall, and a place passed twice is
more often split between the passes.  A growth state (S, p)
that an earlier hypothesis already passed through leads to the same final hypothesis (growth
is deterministic), so it is looked up instead of grown again.

Cost: growing a hypothesis of m members costs O(m^2 D) for the inner products of its members
and growth front (:class:`_LocalGram`) and, per refit, O(m^2) for the Lanczos iteration of its
top eigenpairs (:func:`_eigh_top`); chunks grow geometrically, so the refits per hypothesis
grow with log m.  The neighbour graph is exact without the n x n distance matrix
(:func:`_exact_knn`).  So the whole stage costs O(n D) per pass over the images and memory
O(n knn) besides them: no (n, n) matrix is ever held.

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

Gram space (default, streamed)
------------------------------
With ``space="gram"`` every step is computed exactly in pixel space from inner products of
the centred images: the PCA of the members from their centred Gram matrix K = V diag(w) V^T,
and the projection of any image onto the eigenimages U = Zc^T V w^(-1/2) from its inner
products with the members.  The inner products are computed when a hypothesis first asks for
them, from the images themselves (:class:`_LocalGram`), so the images are streamed rather
than copied: float32 rows stay float32, each row taken is centred in float64 when it is used
(:func:`stream_workspace`).  The final clusters are fitted and scored from the rows, in
chunks (:class:`_RowModels`).  A step costs O(size^2 + size * candidates), independent of D,
and gives the same hypotheses as ``space="pixels"`` to rounding (tested).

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
import scipy.linalg as sla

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
    "stream_workspace",
]

#: A seed image already encoded by this many grown hypotheses seeds none (the appearance
#: is not new there; module docstring, "Seeds").
SEED_COVER = 3
#: Rows per chunk when the images are streamed (a chunk of 48 x 192 panoramas in float64 is
#: 75 MB).
ROW_CHUNK = 1024
#: Frames (evenly spaced) of the subsample behind the lower-bound basis of the neighbour
#: search and the median distance over pairs.
SUBSAMPLE = 1024
#: Dimension of the lower-bound basis of the exact neighbour search.
BOUND_DIM = 64
#: A neighbour more than this many frames earlier is a frame of an earlier pass
#: (:func:`_route_order`).
ROUTE_WINDOW = 50
#: Member sets of at least this size are fitted by the top-p eigenpairs alone
#: (``scipy.linalg.eigh`` with ``subset_by_index``) instead of the full decomposition.
SUBSET_EIGH = 48
#: Images whose inner products the growth keeps at most (:class:`_LocalGram`; 3,072 rows
#: of 48 x 192 float64 and their Gram matrix: 300 MB).
LOCAL_FRAMES = 3072
#: A final cluster of at most this many images keeps its Gram matrix for the next refit.
GRAM_KEEP = 4096
#: ... and of at least this size by the Lanczos iteration (:func:`_eigh_top`).
LANCZOS_EIGH = 200


# --------------------------------------------------------------------------- input
def _as_matrix(X) -> np.ndarray:
    """The images as a float64 (n, D) array, checked (:func:`_checked_rows`)."""
    return _checked_rows(X, stream=False)


def _as_rows(X) -> np.ndarray:
    """The images as an (n, D) array of floats without a copy when they already are one
    (float32 rows are streamed as they are), checked in chunks (:func:`_checked_rows`)."""
    return _checked_rows(X, stream=True)


def _checked_rows(X, stream: bool) -> np.ndarray:
    """``X`` as an (n, D) array of at least 2 finite images of at least 1 pixel, else one
    :class:`HierlocError` naming the problem; float64 unless ``stream`` keeps a float array
    of 4 or more bytes per value as it is (finiteness then checked chunk by chunk)."""
    try:
        A = np.asarray(X)
        if not stream or not np.issubdtype(A.dtype, np.floating) or A.dtype.itemsize < 4:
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
    if stream:
        bad = sum(int(np.count_nonzero(~np.isfinite(A[idx]))) for idx in _chunks(n))
    else:
        bad = int(np.count_nonzero(~np.isfinite(A)))
    if bad:
        raise HierlocError(f"multiple_eigenspaces: {bad} pixel(s) are NaN or infinite; images "
                           f"must be finite")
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

    A streamed workspace (:func:`stream_workspace`, ``space="gram"`` of
    :func:`multiple_eigenspaces`) holds no (n, n) matrix: ``Y``, ``e2``, ``G`` and ``dist2``
    are None, and it keeps instead ``X`` (n, D) the images themselves (not copied), ``dG``
    (n,) the squared norms of the centred images, ``nn`` (n, k) every image's k nearest other
    images (exact pixel distance, ties to the lower index) with ``nn_d2`` their squared
    distances, ``seq_d2`` (n - 1,) the squared distances of consecutive frames and
    ``pairs_d2`` the median squared distance over the pairs of an evenly spaced subsample of
    at most ``SUBSAMPLE`` frames (all pairs when n <= ``SUBSAMPLE``).
    """

    Y: np.ndarray | None
    e2: np.ndarray | None
    origin: np.ndarray
    basis: np.ndarray | None
    dist2: np.ndarray | None
    D: int
    energy: float
    G: np.ndarray | None = None
    X: np.ndarray | None = None
    dG: np.ndarray | None = None
    nn: np.ndarray | None = None
    nn_d2: np.ndarray | None = None
    seq_d2: np.ndarray | None = None
    pairs_d2: float | None = None

    @property
    def n(self) -> int:
        return int(self.X.shape[0] if self.X is not None else self.dist2.shape[0])

    @property
    def streamed(self) -> bool:
        return self.X is not None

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


# --------------------------------------------------------------------------- streaming
def _chunks(n: int, size: int = ROW_CHUNK):
    for a in range(0, n, size):
        yield np.arange(a, min(n, a + size))


def _rows(X: np.ndarray, origin: np.ndarray, idx) -> np.ndarray:
    """The images ``idx`` centred on ``origin``, float64 (a copy of just those rows)."""
    idx = np.asarray(idx)
    if idx.size and idx.ndim == 1 and idx[-1] - idx[0] == idx.size - 1 and \
            (idx.size < 3 or np.all(np.diff(idx) == 1)):
        Z = X[int(idx[0]):int(idx[-1]) + 1].astype(np.float64)    # a slice: no gather
    else:
        Z = np.asarray(X[idx], dtype=np.float64)
    Z -= origin
    return Z


def _eigh_top(K: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``p`` largest eigenvalues (descending) and their eigenvectors of the symmetric
    positive semi-definite ``K``, to rounding: the full decomposition below ``SUBSET_EIGH``
    rows; only those eigenpairs (``scipy.linalg.eigh`` with ``subset_by_index``) up to
    ``LANCZOS_EIGH`` rows; above, the Lanczos iteration (``scipy.sparse.linalg.eigsh``,
    machine-precision tolerance, the start vector of ones, so deterministic), falling back to
    the subset decomposition if it does not converge.  For the few hundred rows of a
    hypothesis over several passes the Lanczos iteration is ten times faster (800 rows: 3 ms
    against 30 ms)."""
    s = K.shape[0]
    p = int(min(p, s))
    if p <= 0:
        return np.zeros(0), np.zeros((s, 0))
    if s < SUBSET_EIGH:
        w, V = np.linalg.eigh(K)
        return w[::-1][:p], V[:, ::-1][:, :p]
    if s >= LANCZOS_EIGH and 4 * p < s:
        from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, eigsh

        try:
            w, V = eigsh(K, k=p, which="LA", v0=np.ones(s), tol=0)
            order = np.argsort(-w, kind="stable")
            return w[order], V[:, order]
        except (ArpackNoConvergence, ArpackError):
            pass
    w, V = sla.eigh(K, subset_by_index=[s - p, s - 1], driver="evr" if s > 300 else "evx",
                    check_finite=False)
    return w[::-1], V[:, ::-1]


def _exact_knn(X, origin, dG, k: int, basis: np.ndarray, block: int = 64
               ) -> tuple[np.ndarray, np.ndarray]:
    """Every image's ``k`` nearest other images by exact squared pixel distance, ties to the
    lower index (the order of a stable sort of the full distance matrix), without the full
    matrix.

    With ``y = B^T c`` the coordinates in an orthonormal basis ``B`` (D, m) and ``r = ||c -
    B y||`` the norm of the rest, ``||c_i - c_j||^2 >= ||y_i - y_j||^2 + (r_i - r_j)^2``: a lower
    bound from m numbers per image.  Every image first gets its candidates, the ``4 k + 8``
    images of least bound; the images are then taken in blocks of similar ones (sorted by
    the route coordinate of :func:`_route_order` on the candidates, so that a block holds
    one stretch of the route on all its passes and the blocks' candidates coincide), and a
    block gets the exact distances ``dG_i + dG_j - 2 c_i . c_j`` to its candidates (one
    product of the block with the union of its candidates).  A row is done when its k-th
    exact distance is at most the least bound of the images it did not score; otherwise its
    candidates are doubled.  Returns (indices (n, k), squared distances (n, k))."""
    n = dG.size
    k = int(min(k, n - 1))
    nn = np.zeros((n, k), dtype=np.int64)
    d2nn = np.zeros((n, k))
    if k <= 0:
        return nn, d2nn
    Yb = np.zeros((n, basis.shape[1]))
    for idx in _chunks(n):
        Yb[idx] = _rows(X, origin, idx) @ basis
    yy = np.einsum("ij,ij->i", Yb, Yb)
    rn = np.sqrt(np.maximum(dG - yy, 0.0))
    tol = 1e-9 * (float(dG.max()) + 1e-300)
    m0 = int(min(n - 1, 4 * k + 8))

    def bounds(rows):
        lb = yy[rows, None] + yy[None, :] - 2.0 * (Yb[rows] @ Yb.T) \
            + (rn[rows, None] - rn[None, :]) ** 2
        lb[np.arange(rows.size), rows] = np.inf
        return lb

    cand = np.zeros((n, m0), dtype=np.int64)
    nxt = np.full(n, np.inf)
    for b0 in range(0, n, 256):
        rows = np.arange(b0, min(n, b0 + 256))
        lb = bounds(rows)
        if m0 >= n - 1:
            cand[rows] = np.argsort(lb, axis=1, kind="stable")[:, :m0]
        else:
            part = np.argpartition(lb, m0, axis=1)
            c = part[:, :m0]
            o = np.argsort(np.take_along_axis(lb, c, axis=1), axis=1, kind="stable")
            cand[rows] = np.take_along_axis(c, o, axis=1)
            nxt[rows] = lb[np.arange(rows.size), part[:, m0]]
    order = _route_order(cand)
    for b0 in range(0, n, block):
        rows = np.sort(order[b0:b0 + block])
        C, N = cand[rows], nxt[rows]
        m = m0
        pending = np.arange(rows.size)
        while pending.size:
            U = np.unique(C[pending])
            Zr = _rows(X, origin, rows[pending])
            d2 = dG[rows[pending], None] + dG[U][None, :] - 2.0 * (Zr @ _rows(X, origin, U).T)
            np.maximum(d2, 0.0, out=d2)
            cp = C[pending]
            dc = np.take_along_axis(d2, np.searchsorted(U, cp), axis=1)
            dc[cp == rows[pending][:, None]] = np.inf
            o = np.lexsort((cp, dc), axis=1)[:, :k]
            top, dtop = np.take_along_axis(cp, o, axis=1), np.take_along_axis(dc, o, axis=1)
            ok = dtop[:, -1] <= N[pending] - tol
            nn[rows[pending[ok]]] = top[ok]
            d2nn[rows[pending[ok]]] = dtop[ok]
            pending = pending[~ok]
            if pending.size:        # more candidates for the rows not yet certain
                m = min(n - 1, 2 * m)
                lb = bounds(rows[pending])
                if m >= n - 1:
                    C2 = np.argsort(lb, axis=1, kind="stable")[:, : n - 1]
                    N2 = np.full(pending.size, np.inf)
                else:
                    part = np.argpartition(lb, m, axis=1)
                    C2 = part[:, :m]
                    N2 = lb[np.arange(pending.size), part[:, m]]
                C = np.zeros((rows.size, C2.shape[1]), dtype=np.int64)
                C[pending] = C2
                N = np.full(rows.size, np.inf)
                N[pending] = N2
    return nn, d2nn


def _route_order(nn: np.ndarray, window: int | None = None) -> np.ndarray:
    """The frames in the order of their route coordinate, ties by index: a frame with a
    neighbour in ``nn`` (rows sorted by distance) more than ``window`` frames earlier (an
    earlier pass of its place) takes the coordinate of the nearest such neighbour, any other
    frame its own index; so every stretch of the route comes with all its passes together."""
    window = ROUTE_WINDOW if window is None else int(window)
    n = nn.shape[0]
    r = np.arange(n)
    for i in range(n):
        row = nn[i]
        back = row[(row >= 0) & (row < i - window)]
        if back.size:
            r[i] = r[back[0]]
    return np.lexsort((np.arange(n), r))


def stream_workspace(X: np.ndarray, knn: int) -> WorkSpace:
    """The streamed workspace of the images ``X`` (n, D) (:class:`WorkSpace`): the global
    mean and the squared norms of the centred images in chunks of ``ROW_CHUNK`` rows; the
    squared distances of consecutive frames; a lower-bound basis, the top ``BOUND_DIM``
    eigenimages of an evenly spaced subsample of at most ``SUBSAMPLE`` frames, and from it
    the exact ``knn`` nearest neighbours (:func:`_exact_knn`).  Memory O(n D) for the images
    the caller holds plus O(SUBSAMPLE^2 + n knn); time O(n D) plus the neighbour search,
    O(n^2 BOUND_DIM) bounds and exact distances to a few dozen candidates per image."""
    n, D = X.shape
    origin = np.zeros(D)
    for idx in _chunks(n):
        origin += np.asarray(X[idx], dtype=np.float64).sum(axis=0)
    origin /= n
    dG = np.zeros(n)
    seq = np.zeros(max(n - 1, 0))
    last = None
    for idx in _chunks(n):
        Z = _rows(X, origin, idx)
        dG[idx] = np.einsum("ij,ij->i", Z, Z)
        if last is not None:
            seq[idx[0] - 1] = dG[idx[0] - 1] + dG[idx[0]] - 2.0 * float(last @ Z[0])
        if Z.shape[0] > 1:
            seq[idx[:-1]] = dG[idx[:-1]] + dG[idx[1:]] - 2.0 * np.einsum("ij,ij->i", Z[:-1],
                                                                         Z[1:])
        last = Z[-1]
    seq = np.maximum(seq, 0.0)
    sub = np.unique(np.round(np.linspace(0, n - 1, min(n, SUBSAMPLE))).astype(np.int64))
    Zs = _rows(X, origin, sub)
    Gs = Zs @ Zs.T
    ds = np.diag(Gs).copy()
    iu = np.triu_indices(sub.size, 1)
    d2s = np.maximum(ds[:, None] + ds[None, :] - 2.0 * Gs, 0.0)[iu]
    pairs = float(np.median(d2s)) if d2s.size else 0.0
    w, V = np.linalg.eigh(Gs)
    w, V = w[::-1], V[:, ::-1]
    good = w > 1e-10 * max(float(w[0]) if w.size else 0.0, 1e-300)
    m = int(min(BOUND_DIM, np.count_nonzero(good)))
    basis = (Zs.T @ V[:, :m]) / np.sqrt(w[:m]) if m else np.zeros((D, 0))
    if m:
        basis, _ = np.linalg.qr(basis)
    del Zs, Gs
    nn, nn_d2 = _exact_knn(X, origin, dG, knn, basis)
    return WorkSpace(None, None, origin, None, None, D, 1.0, None, X, dG, nn, nn_d2, seq,
                     pairs)


def _sequence_d2(ws: WorkSpace) -> np.ndarray:
    if ws.streamed:
        return ws.seq_d2
    n = ws.dist2.shape[0]
    return ws.dist2[np.arange(n - 1), np.arange(1, n)]


def _set_variance(ws: WorkSpace) -> float:
    """Per-pixel variance of the set, ``sum_ij ||x_i - x_j||^2 / (2 n^2 D)`` (= the mean
    squared norm of the centred images over D)."""
    if ws.streamed:
        return float(ws.dG.sum() / (ws.n * ws.D))
    n = ws.dist2.shape[0]
    return float(ws.dist2.sum() / (2.0 * n * n * ws.D))


def estimate_noise(ws: WorkSpace, mode: str = "sequence") -> float:
    """Per-pixel noise variance sigma^2 from the distances between the images.

    ``"sequence"``: half the median of ||x_{i+1} - x_i||^2 / D over consecutive frames (the
    frame-to-frame change; for i.i.d. noise of variance s^2 on a slowly changing sequence this
    is s^2).  ``"neighbours"``: half the median over images of the squared distance to the
    nearest other image, per pixel.  Floored at 1e-12 of the per-pixel variance of the set
    (and 1e-30), so identical images do not give zero thresholds.  The default of the
    builder, bounded by the images' own statistics, is :func:`noise_scale`.
    """
    if mode == "sequence":
        d = _sequence_d2(ws)
    elif mode == "neighbours":
        if ws.streamed:
            d = ws.nn_d2[:, 0]
        else:
            n = ws.dist2.shape[0]
            d = (ws.dist2 + np.diag(np.full(n, np.inf))).min(axis=1)
    else:
        raise HierlocError(f"estimate_noise: mode must be 'sequence' or 'neighbours', "
                           f"got {mode!r}")
    s2 = 0.5 * float(np.median(d)) / ws.D
    return max(s2, 1e-12 * _set_variance(ws), 1e-30)


def noise_scale(ws: WorkSpace, params: AspectParams, images: np.ndarray | None = None
                ) -> tuple[float, dict]:
    """The per-pixel variance sigma^2 that scales every threshold, and the scales behind it.

    ``params.noise.sigma`` given: its square.  ``params.noise.estimate`` ``"sequence"`` or
    ``"neighbours"``: :func:`estimate_noise`.  ``"bounded"`` (default) with the panoramas
    ``images`` (n, H, W) first asks whether consecutive frames are views of one place: with
    ``s_seq`` the frame-to-frame change (half the median per-pixel squared distance of
    consecutive frames) and ``s_all`` the same over all pairs of frames (of an evenly spaced
    subsample of ``SUBSAMPLE`` frames on a longer run, :func:`stream_workspace`)::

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
    if ws.streamed:
        st["sigma2_pairs"] = 0.5 * float(ws.pairs_d2) / ws.D
    else:
        iu = np.triu_indices(ws.dist2.shape[0], 1)
        st["sigma2_pairs"] = 0.5 * float(np.median(ws.dist2[iu])) / ws.D
    rot = st.get("sigma2_rotation")
    if rot is not None and s2 > noise.sequence_fraction * st["sigma2_pairs"]:
        s2, st["noise_source"] = max(rot, 1e-12 * _set_variance(ws), 1e-30), "rotation"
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


def _fit_exact(Zc: np.ndarray, p: int, K: np.ndarray | None = None) -> np.ndarray:
    """Top-p principal directions of the centred rows Zc, by the smaller Gram matrix (``K``:
    that Gram matrix ``Zc Zc^T`` when the caller has it already)."""
    s, k = Zc.shape
    if s <= k:
        w, V = _eigh_top(Zc @ Zc.T if K is None else K, p)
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


def _kfit(G: np.ndarray, S: np.ndarray, p: int, Gss: np.ndarray | None = None):
    """Exact pixel-space PCA of the members S from the Gram matrix G alone.

    With the centred member Gram K = H G[S, S] H = V diag(w) V^T, the eigenimages are
    U = Zc^T V w^(-1/2); an image's projection is then V^T w^(-1/2) k with k its centred
    inner products with the members.  Returns the model (S, V w^(-1/2), row means, mean).
    ``Gss``: ``G[S, S]`` when the caller has it.
    """
    if Gss is None:
        Gss = G[np.ix_(S, S)]
    rm = Gss.mean(axis=1)
    tm = float(rm.mean())
    if p == 0:
        return S, np.zeros((S.size, 0)), rm, tm
    K = Gss - rm[:, None] - rm[None, :] + tm
    w, V = _eigh_top(K, p)
    good = w > 1e-12 * max(float(w[0]), 1e-300)
    return S, V[:, good] / np.sqrt(w[good]), rm, tm


def _kerr2(G: np.ndarray, dG: np.ndarray, model, J: np.ndarray,
           Gsj: np.ndarray | None = None) -> np.ndarray:
    """Squared pixel errors of images J in a Gram-space model: one product for all
    (``Gsj``: ``G[S, J]`` when the caller has it)."""
    S, Vs, rm, tm = model
    if Gsj is None:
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


class _LocalGram:
    """Inner products of the centred images, computed when first asked for and kept:
    ``G[np.ix_(S, J)]`` as from the full Gram matrix, at the cost of the rows of ``S`` and
    ``J`` only.  A growing hypothesis asks for its members and its growth front, so one
    hypothesis of m images met costs O(m^2 D); the images stay held for the hypotheses that
    follow (neighbouring seeds grow over the same images) until more than ``LOCAL_FRAMES``
    would be, when all are dropped (:meth:`ensure`), so no (n, n) matrix is ever held."""

    def __init__(self, X: np.ndarray, origin: np.ndarray):
        self.X, self.origin = X, origin
        n, D = X.shape
        self.slot = np.full(n, -1, dtype=np.int64)
        self.frames = np.zeros(0, dtype=np.int64)
        self.Z = np.zeros((0, D))
        self.K = np.zeros((0, 0))
        self.size = 0

    def reset(self) -> None:
        self.slot[self.frames[: self.size]] = -1
        self.size = 0

    def ensure(self, idx: np.ndarray) -> None:
        new = np.unique(idx[self.slot[idx] < 0])
        if new.size == 0:
            return
        if self.size + new.size > LOCAL_FRAMES:       # start again from what is asked for
            self.reset()
            new = np.unique(idx)
        L, m = self.size, new.size
        if L + m > self.Z.shape[0]:
            cap = max(2 * self.Z.shape[0], L + m, 64)
            Z = np.zeros((cap, self.Z.shape[1]))
            Z[:L] = self.Z[:L]
            K = np.zeros((cap, cap))
            K[:L, :L] = self.K[:L, :L]
            fr = np.zeros(cap, dtype=np.int64)
            fr[:L] = self.frames[:L]
            self.Z, self.K, self.frames = Z, K, fr
        self.Z[L:L + m] = _rows(self.X, self.origin, new)
        Kn = self.Z[L:L + m] @ self.Z[:L + m].T
        self.K[L:L + m, :L + m] = Kn
        self.K[:L, L:L + m] = Kn[:, :L].T
        self.frames[L:L + m] = new
        self.slot[new] = np.arange(L, L + m)
        self.size = L + m

    def __getitem__(self, key):
        S, J = (np.asarray(k).reshape(-1) for k in key)
        self.ensure(np.concatenate([S, J]))
        # rows, then columns (the same entries as K[np.ix_(...)], about twice as fast)
        return self.K.take(self.slot[S], axis=0).take(self.slot[J], axis=1)

    def rows(self, S: np.ndarray) -> np.ndarray:
        """The centred image rows of frames ``S`` (all held)."""
        return self.Z[self.slot[S]]


class _Grower:
    def __init__(self, ws: WorkSpace, params: AspectParams, sigma2: float,
                 nn: np.ndarray | None = None):
        self.Y, self.e2, self.D = ws.Y, ws.e2, ws.D
        self.G = ws.G
        self.local = None
        if ws.streamed:
            self.local = self.G = _LocalGram(ws.X, ws.origin)
            self.dG = ws.dG
        elif ws.G is not None:
            self.dG = np.diag(ws.G).copy()
        self.p = params
        self.sigma2 = sigma2
        self.th1 = params.theta1 * sigma2 * ws.D  # thresholds on squared (summed) errors
        self.th2 = params.theta2 * sigma2 * ws.D
        n = ws.n
        self.n = n
        kk = min(params.knn, n - 1)
        if nn is not None:
            self.nn = nn                        # rows may end in -1 (no neighbour)
        elif ws.streamed:
            self.nn = ws.nn[:, :kk]
        else:
            d = ws.dist2 + np.diag(np.full(n, np.inf))
            # stable argsort: ties broken by index, so the graph is deterministic
            self.nn = np.argsort(d, axis=1, kind="stable")[:, :kk]
        self._padded = bool(self.nn.size and self.nn.min() < 0)
        self.memo: dict[bytes, int] = {}
        self.n_fits = 0
        self.n_fits_members = 0
        self.n_failed_fits = 0
        self.n_raises = [0, 0]  # tried, accepted

    def fit(self, S, p):
        if self.local is not None:
            # the members' inner products are kept for their own errors, asked for next
            self._members = (S, self.G[np.ix_(S, S)])
            return _kfit(self.G, S, p, self._members[1])
        if self.G is not None:
            return _kfit(self.G, S, p)
        return _fit(self.Y, S, p)

    def err2(self, model, idx):
        if self.local is not None:
            held = getattr(self, "_members", None)
            same = held is not None and held[0] is model[0] and idx is model[0]
            return _kerr2(self.G, self.dG, model, idx, held[1] if same else None)
        if self.G is not None:
            return _kerr2(self.G, self.dG, model, idx)
        return _err2(self.Y, self.e2, idx, *model)

    def savings(self, S, p, err2) -> float:
        return savings(len(S), p, float(err2.sum()), self.D, self.sigma2, self.p)

    def _front(self, S: np.ndarray) -> np.ndarray:
        mark = np.zeros(self.n, bool)
        nb = self.nn[S].ravel()
        mark[nb[nb >= 0] if self._padded else nb] = True
        mark[S] = False
        return np.flatnonzero(mark)

    def lift(self, model) -> tuple[np.ndarray, np.ndarray]:
        """A local-Gram model (``_kfit``) as (mean, U) of the centred images (the form of
        :class:`_RowModels`), while its members' rows are held."""
        S, Vs, _, _ = model
        Z = self.local.rows(S)
        mc = Z.mean(axis=0)
        return mc, _fix((Z - mc).T @ Vs)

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
        first = self.nn[seed, :prm.seed_size - 1]
        S = np.unique(np.concatenate([[seed], first[first >= 0]]))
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
        if self.local is not None:
            model = self.lift(model)
        h = Hypothesis(S, p, model, err, self.savings(S, p, err), seed)
        self._path = path
        return h, -1


def _grow_seeds(g: _Grower, seeds: np.ndarray) -> tuple[list[Hypothesis], dict]:
    """Grow the ``seeds`` in order; a seed already a member of ``SEED_COVER`` grown
    hypotheses seeds none; identical hypotheses are merged."""
    hyps: list[Hypothesis] = []
    by_members: dict[bytes, int] = {}
    cover = np.zeros(g.n, dtype=np.int64)
    n_invalid = n_memo = n_skip = 0
    for s in seeds:
        if SEED_COVER and cover[s] >= SEED_COVER:
            n_skip += 1
            continue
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
            cover[h.members] += 1
        for k in g._path:
            g.memo[k] = idx
    stats = {"n_seeds": int(len(seeds) - n_skip), "n_seeds_skipped": n_skip,
             "n_invalid_seeds": n_invalid, "n_memo_hits": n_memo, "n_fits": g.n_fits,
             "n_fits_members": g.n_fits_members, "n_failed_fits": g.n_failed_fits,
             "n_raises_tried": g.n_raises[0], "n_raises_accepted": g.n_raises[1]}
    return hyps, stats


def grow_hypotheses(ws: WorkSpace, params: AspectParams, sigma2: float):
    """Grow every ``seed_stride``-th image, where no hypothesis encodes it yet, into a
    hypothesis; identical ones are merged.

    Returns (hypotheses, stats dict).
    """
    g = _Grower(ws, params, sigma2)
    hyps, stats = _grow_seeds(g, np.arange(0, ws.n, params.seed_stride))
    members = stats.pop("n_fits_members", 0)
    stats.update({
        "n_hypotheses": len(hyps),
        "mean_fit_size": members / max(stats.get("n_fits", 0), 1),
        "mean_size": float(np.mean([h.members.size for h in hyps])) if hyps else 0.0,
        "mean_dim": float(np.mean([h.dim for h in hyps])) if hyps else 0.0,
    })
    return hyps, stats


# --------------------------------------------------------------------------- final clusters
class _RowModels:
    """Eigenspaces of the centred images in pixel space, ``(mean (D,), U (D, p))``, fitted
    and scored from the image rows, streamed ``ROW_CHUNK`` rows at a time (the final
    clusters of a streamed workspace).  ``fit``: the exact PCA of the members
    (:func:`_fit_exact`); ``err2_many``: the squared errors of images in several models at
    once, one product of each chunk with the stacked means and bases."""

    def __init__(self, ws: WorkSpace):
        self.X, self.origin, self.dG, self.D, self.n = ws.X, ws.origin, ws.dG, ws.D, ws.n
        self._gram: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def rows(self, idx) -> np.ndarray:
        return _rows(self.X, self.origin, idx)

    def fit(self, S, p, near: np.ndarray | None = None):
        """The exact PCA of the members ``S``; ``near``: the members of an earlier fit
        whose inner products are kept (those of the images in both are reused, only the
        added images' are computed: a final cluster changes by a few images a round)."""
        S = np.asarray(S, dtype=np.int64)
        Z = self.rows(S)
        mean = Z.mean(axis=0)
        if p == 0:
            return mean, np.zeros((self.D, 0))
        old = None if near is None else self._gram.pop(np.asarray(near, np.int64).tobytes(),
                                                        None)
        if old is None:
            K = Z @ Z.T
        else:
            F, Kf = old
            pos = np.searchsorted(F, S)
            pos = np.minimum(pos, F.size - 1)
            kept = F[pos] == S
            K = np.empty((S.size, S.size))
            k = np.flatnonzero(kept)
            K[np.ix_(k, k)] = Kf[np.ix_(pos[k], pos[k])]
            a = np.flatnonzero(~kept)
            if a.size:
                Ka = Z[a] @ Z.T
                K[a, :] = Ka
                K[:, a] = Ka.T
        if S.size <= GRAM_KEEP:
            self._gram[S.tobytes()] = (S, K)
        r = K.mean(axis=1)
        Kc = K - r[:, None] - r[None, :] + float(r.mean())
        return mean, _fit_exact(Z - mean, p, Kc)

    def err2(self, model, idx) -> np.ndarray:
        return self.err2_many([model], idx)[:, 0]

    def err2_many(self, models, idx=None) -> np.ndarray:
        idx = np.arange(self.n) if idx is None else np.asarray(idx, dtype=np.int64)
        out = np.zeros((idx.size, len(models)))
        if not models or idx.size == 0:
            return out
        cols = [np.column_stack([m[0], m[1]]) for m in models]
        off = np.r_[0, np.cumsum([c.shape[1] for c in cols])]
        M = np.concatenate(cols, axis=1)                                  # (D, sum(p + 1))
        mm = np.array([float(m[0] @ m[0]) for m in models])
        um = [m[1].T @ m[0] for m in models]
        oM = self.origin @ M
        for a in range(0, idx.size, ROW_CHUNK):
            sel = idx[a:a + ROW_CHUNK]
            if sel[-1] - sel[0] == sel.size - 1:     # consecutive rows: a slice, uncentred
                P = self.X[int(sel[0]):int(sel[-1]) + 1].astype(np.float64) @ M - oM
            else:
                P = self.rows(sel) @ M
            zz = self.dG[sel]
            for j in range(len(models)):
                r = zz - 2.0 * P[:, off[j]] + mm[j]
                if off[j + 1] - off[j] > 1:
                    q = P[:, off[j] + 1:off[j + 1]] - um[j]
                    r = r - np.einsum("ij,ij->i", q, q)
                out[a:a + sel.size, j] = np.maximum(r, 0.0)
        return out


def consistent_clusters(g: _Grower, models: list, dims: np.ndarray, dist2: np.ndarray | None,
                        k: int, rounds: int, cap: float | None = None,
                        nb: np.ndarray | None = None, members: list | None = None,
                        trace: list | None = None
                        ) -> tuple[list, np.ndarray, np.ndarray, int, np.ndarray]:
    """Neighbourhood-consistent final clusters (module docstring).

    ``g``: the grower, or :class:`_RowModels` (its exact fit / error in the working space),
    ``models`` and ``dims``: the selected eigenspaces, ``dist2``: (n, n) squared pixel
    distances, or None with ``nb`` (n, >= k) every image's nearest other images in order of
    distance, ``k`` neighbours, ``cap``: largest squared (summed) error a neighbour
    contributes (None: no cap).  An eigenspace whose images did not change is not refitted
    (a fit is a function of its images and dimension); ``members``: the images of the given
    models, which a :class:`_RowModels` refit starts from.  ``trace``: a list that gets the
    number of images that changed cluster in every round.  Returns ``(models, dims, labels
    (n,) into them, rounds run, (n, A) squared errors of every image in the returned
    models)``.
    """
    if nb is None:
        n = dist2.shape[0]
        k = int(min(k, n - 1))
        nb = np.argsort(dist2 + np.diag(np.full(n, np.inf)), axis=1, kind="stable")[:, :k]
    else:
        n = nb.shape[0]
        k = int(min(k, n - 1, nb.shape[1]))
        nb = nb[:, :k]
    everyone = np.arange(n)

    def errors(ms):
        if hasattr(g, "err2_many"):
            return g.err2_many(ms, everyone)
        return np.column_stack([g.err2(m, everyone) for m in ms]) if ms else np.zeros((n, 0))

    E2 = errors(models)
    dims = np.asarray(dims, dtype=np.int64)
    labels = None
    done = 0
    fitted: dict[bytes, tuple] = {}
    near = getattr(g, "_gram", None) is not None
    sets = list(members) if members is not None else [None] * len(models)
    while done < rounds:
        done += 1
        En = E2 if cap is None else np.minimum(E2, cap)
        cost = (E2 + En[nb].sum(axis=1)) / (k + 1)
        raw = np.argmin(cost, axis=1)
        if trace is not None:
            trace.append(int(n if labels is None else np.count_nonzero(raw != labels)))
        used = np.unique(raw)
        lab = np.searchsorted(used, raw)
        if labels is not None and used.size == len(models) and np.array_equal(lab, labels):
            break
        dims = dims[used]
        prev = [sets[u] for u in used]
        models, cols, todo, sets = [], [None] * used.size, [], []
        for j in range(used.size):
            S = np.flatnonzero(lab == j)
            sets.append(S)
            p = int(min(dims[j], S.size - 1))
            key = S.tobytes() + p.to_bytes(2, "little")
            hit = fitted.get(key)
            if hit is None:
                hit = (g.fit(S, p, near=prev[j]) if near else g.fit(S, p), None)
                todo.append(j)
            models.append(hit[0])
            cols[j] = hit[1]
            fitted[key] = hit
        new = errors([models[j] for j in todo])
        for c, j in enumerate(todo):
            cols[j] = new[:, c]
            S = np.flatnonzero(lab == j)
            p = int(min(dims[j], S.size - 1))
            fitted[S.tobytes() + p.to_bytes(2, "little")] = (models[j], cols[j])
        E2 = np.column_stack(cols) if cols else np.zeros((n, 0))
        dims = np.array([m[1].shape[1] for m in models], dtype=np.int64)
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
    same result bit for bit.  With ``space="gram"`` (default) the images are streamed
    (:func:`stream_workspace`; float32 rows are used as they are, never copied whole into
    float64).
    """
    params = AspectParams() if params is None else params
    if not isinstance(params, AspectParams):
        raise HierlocError(f"multiple_eigenspaces: params must be AspectParams, got "
                           f"{type(params).__name__}")
    as_generator(rng)
    streamed = params.space == "gram"
    A = _as_rows(X) if streamed else _as_matrix(X)
    images = None
    if shape is not None:
        h, w = (int(v) for v in shape)
        if h < 1 or w < 1 or h * w != A.shape[1]:
            raise HierlocError(f"multiple_eigenspaces: shape {tuple(shape)} does not hold "
                               f"{A.shape[1]} pixels per image")
        images = A.reshape(A.shape[0], h, w)
    t = {}
    t0 = time.perf_counter()
    if streamed:
        ws = stream_workspace(A, max(params.knn, params.assign.knn, 1))
    else:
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
        if streamed:
            g = _RowModels(ws)
        else:
            g = _Grower.__new__(_Grower)  # only for its fit/err dispatch
            g.Y, g.e2, g.G, g.local = ws.Y, ws.e2, ws.G, None
            if ws.G is not None:
                g.dG = np.diag(ws.G).copy()
        everyone = np.arange(n)
        final = [(h.model, h.members.copy()) for h in chosen]
        E2 = None
        if params.assign.knn > 0 and len(chosen) > 1:
            truncate = noise_stats.get("noise_source") == "rotation"
            cap = params.theta1 * sigma2 * ws.D if truncate else None
            stats["assign_truncated"] = truncate
            changes: list[int] = []
            models, _, lab, rounds, E2 = consistent_clusters(
                g, [h.model for h in chosen], np.array([h.dim for h in chosen]), ws.dist2,
                params.assign.knn, params.assign.rounds, cap, nb=ws.nn,
                members=[h.members for h in chosen], trace=changes)
            stats["assign_changes"] = changes
            final = [(m, np.flatnonzero(lab == j)) for j, m in enumerate(models)]
            stats["assign_rounds"] = rounds
            stats["n_selected"] = len(chosen)
        if E2 is None and streamed:
            E2 = g.err2_many([m for m, _ in final], everyone)
        spaces, members, cols = [], [], []
        for i, (model, mem) in enumerate(final):
            if streamed:
                mean, U = ws.origin + model[0], model[1]
                co = U.T @ (g.rows(mem) - model[0]).T
            else:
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
