"""MDL selection of eigenspace hypotheses (recover-and-select).

Implements the selection step of Leonardis, Bischof & Maver, "Multiple eigenspaces" (2002),
as summarized in Stivec, Jogan & Leonardis (Štivec et al., Section 2.1): among all grown
hypotheses choose the subset m in {0,1}^R that maximizes m^T Q m, where

    q_ii = K1 n_i - K2 xi_i - K3 N_i,      N_i = (p_i + 1) D + p_i n_i
    q_ij = -(K1 |I_i & I_j| - K2 xi_ij) / 2          (i != j)

n_i images encoded, xi_i their summed squared residual, p_i the dimension, D pixels; xi_ij is
the larger of the two hypotheses' residual sums over their shared images.  So a pair counts
each shared image once, with the worse of its two residuals removed.  Weights (see
``AspectParams``): K1 = k1, K2 = k2 / (D sigma^2), K3 = k3 / D.

The optimization is greedy (add the hypothesis with the largest gain while one improves),
then tabu search with single-bit flips (the best non-tabu flip each iteration, even when it
worsens; a tabu flip is allowed when it gives a new best), keeping the best solution seen.
Hypotheses with q_ii <= 0 are dropped first: with the default weights every q_ij <= 0 (a shared
image has error <= theta1 sigma^2 < sigma^2 K1 / K2), so such a hypothesis can never raise the
objective.  Everything is deterministic (ties go to the lowest index).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from hierloc._util import HierlocError

__all__ = ["build_q", "maximize_qubo", "savings", "select_hypotheses"]


def savings(n: int, p: int, xi: float, D: int, sigma2: float, params) -> float:
    """MDL savings q_ii of one hypothesis (module docstring)."""
    K2 = params.k2 / (D * sigma2)
    K3 = params.k3 / D
    return params.k1 * n - K2 * xi - K3 * ((p + 1) * D + p * n)


def build_q(members, err2, dims, n: int, D: int, sigma2: float, params) -> np.ndarray:
    """The dense (R, R) matrix Q for hypotheses given by member index arrays, their squared
    errors and dimensions (sparse products: cost ~ R * size)."""
    R = len(members)
    if R == 0:
        return np.zeros((0, 0))
    rows = np.concatenate([np.full(len(m), i) for i, m in enumerate(members)])
    cols = np.concatenate(members)
    vals = np.concatenate(err2)
    M = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(R, n))
    E = sp.csr_matrix((vals, (rows, cols)), shape=(R, n))
    O = (M @ M.T).toarray()
    Ea = (E @ M.T).toarray()  # Ea[i, j] = sum of i's errors over the images shared with j
    xi = np.maximum(Ea, Ea.T)
    K2 = params.k2 / (D * sigma2)
    Q = -(params.k1 * O - K2 * xi) / 2.0
    q = np.array([savings(len(m), int(p), float(e.sum()), D, sigma2, params)
                  for m, e, p in zip(members, err2, dims, strict=True)])
    np.fill_diagonal(Q, q)
    return Q


def _value(Q, m):
    return float(m @ Q @ m)


def maximize_qubo(Q: np.ndarray, tabu_iters: int = 200, tabu_patience: int = 40,
                  tabu_tenure: int = 7) -> tuple[np.ndarray, dict]:
    """Maximize m^T Q m over binary m: greedy, then tabu search with single-bit flips.

    Returns (m as a bool array, stats with the greedy and final objective values).
    """
    Q = np.asarray(Q, dtype=np.float64)
    if Q.ndim != 2 or Q.shape[0] != Q.shape[1]:
        raise HierlocError(f"maximize_qubo: Q must be square, got shape {Q.shape}")
    R = Q.shape[0]
    m = np.zeros(R)
    if R == 0:
        return m.astype(bool), {"greedy_value": 0.0, "value": 0.0, "tabu_iterations": 0}
    d = np.diag(Q).copy()
    Qo = Q - np.diag(d)
    Qo = (Qo + Qo.T) / 2.0  # objective uses the symmetric part
    g = np.zeros(R)  # g = Qo @ m
    # greedy: gains of switching a bit on
    while True:
        gain = np.where(m == 0, d + 2.0 * g, -np.inf)
        b = int(np.argmax(gain))
        if not gain[b] > 1e-12:
            break
        m[b] = 1.0
        g += Qo[:, b]
    f = float(d @ m + m @ g)
    greedy = f
    best_m, best_f = m.copy(), f
    tabu_until = np.zeros(R, dtype=np.int64)
    since = 0
    it = 0
    for it in range(1, tabu_iters + 1):
        sign = 1.0 - 2.0 * m
        delta = sign * (d + 2.0 * g)
        allowed = (tabu_until < it) | (f + delta > best_f + 1e-12)
        if not allowed.any():
            break
        delta = np.where(allowed, delta, -np.inf)
        b = int(np.argmax(delta))
        f += float(delta[b])
        g += sign[b] * Qo[:, b]
        m[b] = 1.0 - m[b]
        tabu_until[b] = it + tabu_tenure
        if f > best_f + 1e-12:
            best_f, best_m = f, m.copy()
            since = 0
        else:
            since += 1
            if since >= tabu_patience:
                break
    return best_m.astype(bool), {"greedy_value": greedy, "value": best_f,
                                 "tabu_iterations": it}


def select_hypotheses(hyps, n: int, D: int, sigma2: float, params) -> tuple[list[int], dict]:
    """Indices of the selected hypotheses (MDL), and selection statistics."""
    keep = [i for i, h in enumerate(hyps) if h.savings > 0]
    Q = build_q([hyps[i].members for i in keep], [hyps[i].member_err2 for i in keep],
                [hyps[i].dim for i in keep], n, D, sigma2, params)
    m, st = maximize_qubo(Q, params.tabu.iters, params.tabu.patience, params.tabu.tenure)
    sel = [keep[i] for i in np.flatnonzero(m)]
    st = dict(st)
    st["n_candidates"] = len(keep)
    return sel, st
