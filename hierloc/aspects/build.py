"""The aspects stage: multiple eigenspaces, then transitional fields, then visual aspects.

Implements Stivec, Jogan & Leonardis (Štivec et al., Sections 2.1 and 2.2): the aligned panoramas
are clustered by recover-and-select multiple eigenspaces (:mod:`hierloc.aspects.grow`), the
ambiguous images between clusters are put into transitional fields
(:mod:`hierloc.aspects.transitional`), and every visual aspect gets the eigenspace of its
non-transitional members.  This is the stage the map builder calls.

After the transitional fields an eigenspace that wins no image is dropped, the aspects are
numbered in order of first appearance along the path, and each aspect's eigenspace is refit
on its own members with the dimension its selected hypothesis had (capped at members - 1).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hierloc._util import HierlocError, one_blas_thread
from hierloc.aspects.grow import MESResult, multiple_eigenspaces
from hierloc.aspects.params import AspectParams
from hierloc.aspects.transitional import (
    aspect_eigenspaces,
    relabel_by_first_appearance,
    transitional_fields,
)

__all__ = ["Aspects", "build_aspects"]


@dataclass(frozen=True, eq=False)
class Aspects:
    """Visual aspects of a path.

    aspect_of_frame : (n,) int, the aspect of every frame, -1 for a transitional field.
    eigenspaces : per aspect a ``hierloc.subspace.Eigenspace`` (mean, basis, eigenvalues,
        coeffs of its members in the order of ``members``).
    members : per aspect, the sorted frame indices (non-transitional) it holds.
    dims : (A,) dimensions of the aspect eigenspaces.
    r : (n,) ratio of the smallest to the second-smallest reconstruction error.
    eta : the transitional threshold mean(r) + 1.5 iqr(r).
    mes : the underlying :class:`MESResult` (eigenspaces before the refit, with overlaps).
    timings : seconds per step.
    """

    aspect_of_frame: np.ndarray
    eigenspaces: list
    members: list
    dims: np.ndarray
    r: np.ndarray
    eta: float
    mes: MESResult
    timings: dict = field(default_factory=dict)

    @property
    def n_aspects(self) -> int:
        return len(self.eigenspaces)


def build_aspects(images, params: AspectParams | None = None, rng=None) -> Aspects:
    """Visual aspects of aligned panoramas ``images`` (n, H, W), in capture order; float32
    panoramas are used as they are (no float64 copy of the whole run)."""
    try:
        arr = np.asarray(images)
        if not np.issubdtype(arr.dtype, np.floating) or arr.dtype.itemsize < 4:
            arr = np.asarray(images, dtype=np.float64)
    except (TypeError, ValueError):
        raise HierlocError(f"build_aspects: expected an (n, H, W) array of aligned panoramas, "
                           f"got {type(images).__name__}") from None
    if arr.ndim != 3:
        raise HierlocError(f"build_aspects: expected an (n, H, W) array of aligned panoramas, "
                           f"got shape {arr.shape}")
    t0 = time.perf_counter()
    X = arr.reshape(arr.shape[0], -1)
    mes = multiple_eigenspaces(X, params, rng, shape=arr.shape[1:])
    if not mes.eigenspaces:
        raise HierlocError("build_aspects: no eigenspace hypothesis could be grown from the "
                           f"{arr.shape[0]} images (noise scale sigma^2 = {mes.sigma2:.3g})")
    t1 = time.perf_counter()
    raw, r, eta = transitional_fields(mes.errors)
    aof, old = relabel_by_first_appearance(raw)
    dims = mes.dims[old]
    with one_blas_thread():
        spaces = aspect_eigenspaces(X, aof, dims)
    members = [np.flatnonzero(aof == j) for j in range(old.size)]
    t = dict(mes.timings)
    t["transitional"] = time.perf_counter() - t1
    t["total"] = time.perf_counter() - t0
    return Aspects(aof, spaces, members, np.array([s.dim for s in spaces], int), r, eta, mes, t)
