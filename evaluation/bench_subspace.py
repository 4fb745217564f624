"""Benchmark of hierloc.subspace: incremental update cost and robust multi-space coefficients.

* Incremental eigenspace (Artac, Jogan & Leonardis 2002; Jogan et al. Sect. 3.3): cost per image
  of ``IncrementalEigenspace.add`` with a cap of k eigenimages, against scikit-learn's
  ``IncrementalPCA.partial_fit`` on the same stream of 48x192 panoramas.  partial_fit needs
  at least k images per batch, so it is fed batches of k and its per-image cost is the batch
  time / k.  Reconstruction errors of both are reported next to the batch eigenspace's.
* Robust coefficients (Leonardis & Bischof 2000; Štivec et al. Sect. 3.2): microseconds per query
  of ``robust_coefficients_multi`` for A = 30 eigenspaces of p = 3, D = 9216, with a prepared
  ``EigenspaceStack`` and with raw arrays (re-laid out on every call), and of the
  single-space ``robust_coefficients``.

Run: ``.venv/bin/python evaluation/bench_subspace.py [--quick]`` (prints JSON).  Wall and
CPU (process) times are both given: on a shared machine the wall time includes waiting.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hierloc.sim.planted import smooth_patterns
from hierloc.subspace import (
    EigenspaceStack,
    IncrementalEigenspace,
    fit_eigenspace,
    robust_coefficients,
    robust_coefficients_multi,
)

H, W = 48, 192


def _stream(n, rng):
    """Smooth structured panoramas with a decaying spectrum."""
    q = 25
    pats = smooth_patterns(rng, q + 1, (H, W), terms=6, max_freq=6)
    a = rng.normal(size=(n, q)) * 0.75 ** np.arange(q)
    X = pats[0] + a @ (pats[1:] - pats[0]) + rng.normal(0, 0.005, (n, H * W))
    return X.astype(np.float32)


def bench_incremental(n, k, rng):
    X = _stream(n, rng)
    inc = IncrementalEigenspace(max_dim=k)
    t0, c0 = time.perf_counter(), time.process_time()
    for x in X:
        inc.add(x)
    t_inc = (time.perf_counter() - t0) / n
    c_inc = (time.process_time() - c0) / n
    out = {"n_images": n, "max_dim": k, "D": H * W,
           "hierloc_us_per_image": round(t_inc * 1e6, 1),
           "hierloc_cpu_us_per_image": round(c_inc * 1e6, 1)}
    Xd = X.astype(np.float64)
    batch_err = float(fit_eigenspace(Xd, dim=k).errors(Xd).sum())
    out["batch_error"] = batch_err
    # stored coefficients (the images are gone) and re-projection of the images
    out["hierloc_error_ratio"] = float(((inc.reconstruct_training() - Xd) ** 2).sum()
                                       / batch_err)
    out["hierloc_reproject_error_ratio"] = float(inc.to_eigenspace().errors(Xd).sum()
                                                 / batch_err)
    try:
        from sklearn.decomposition import IncrementalPCA
    except ImportError:  # pragma: no cover
        out["sklearn"] = "not installed"
        return out
    ipca = IncrementalPCA(n_components=k)
    nb = n // k
    t0, c0 = time.perf_counter(), time.process_time()
    for b in range(nb):
        ipca.partial_fit(X[b * k:(b + 1) * k])
    t_sk = (time.perf_counter() - t0) / (nb * k)
    c_sk = (time.process_time() - c0) / (nb * k)
    Xs = X[: nb * k].astype(np.float64)
    rec = ipca.inverse_transform(ipca.transform(X[: nb * k])).astype(np.float64)
    out["sklearn_batch_size"] = k
    out["sklearn_us_per_image"] = round(t_sk * 1e6, 1)
    out["sklearn_cpu_us_per_image"] = round(c_sk * 1e6, 1)
    out["sklearn_error_ratio"] = float(((rec - Xs) ** 2).sum()
                                       / fit_eigenspace(Xs, dim=k).errors(Xs).sum())
    return out


def bench_robust(n_queries, rng, A=30, p=3):
    D = H * W
    X = _stream(40 * A, rng).reshape(A, 40, D)
    spaces = [fit_eigenspace(X[a], dim=p) for a in range(A)]
    st = EigenspaceStack.from_eigenspaces(spaces)
    means = st.means
    B = np.ascontiguousarray(st.bases_t.transpose(0, 2, 1))
    dims = st.dims
    queries = X[rng.integers(A, size=n_queries), rng.integers(40, size=n_queries)]
    occ = queries.copy()
    occ[:, : D // 3] = rng.uniform(0, 1, (n_queries, 1))    # top third occluded
    st.robust(occ[0], rng)                                  # warm-up (caches)
    t0, c0 = time.perf_counter(), time.process_time()
    for q in occ:
        st.robust(q, rng)
    t_stack = (time.perf_counter() - t0) / n_queries
    c_stack = (time.process_time() - c0) / n_queries
    m = max(3, n_queries // 5)
    t0 = time.perf_counter()
    for q in occ[:m]:
        robust_coefficients_multi(q, means, B, dims, rng)
    t_arr = (time.perf_counter() - t0) / m
    sp = spaces[0]
    t0 = time.perf_counter()
    for q in occ[:m]:
        robust_coefficients(q, sp.mean, sp.basis, rng)
    t_single = (time.perf_counter() - t0) / m
    return {"A": A, "p": p, "D": D, "n_queries": n_queries,
            "multi_stack_us_per_query": round(t_stack * 1e6, 1),
            "multi_stack_queries_per_s": round(1.0 / t_stack, 1),
            "multi_stack_cpu_us_per_query": round(c_stack * 1e6, 1),
            "multi_arrays_us_per_query": round(t_arr * 1e6, 1),
            "single_space_us_per_call": round(t_single * 1e6, 1)}


def run(quick: bool) -> dict:
    """Run the benchmark (``quick``: < 20 s) and return the figures as a dict."""
    rng = np.random.default_rng(0)
    n, nq = (60, 30) if quick else (400, 300)
    return {"quick": bool(quick),
            "incremental": bench_incremental(n, 10, rng),
            "robust_multi": bench_robust(nq, rng)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small run, under 20 s")
    args = ap.parse_args(argv)
    print(json.dumps(run(args.quick), indent=2))


if __name__ == "__main__":
    main()
