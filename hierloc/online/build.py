"""The online map as a regular model; building a run online and extending a map with a run.

Jogan et al., Section 3.3 (the model is usable and growing from the first frame; images are
discarded once encoded) and Štivec et al., Section 4 (future work: "augment existing maps with
novel information").  :func:`to_map` turns an :class:`~hierloc.online.OnlineMapper` into a
:class:`~hierloc.hmap.HierarchicalMap` with every field the batch build (Štivec et al. Sect. 2)
fills: aspects with their eigenspaces and members, bottom-level layouts (re-annealed only where
they changed), the top-level graph and its layout, the global eigenspace (the baselines of
Sect. 3.2 and the query compass), headings, odometry, and ``aspect_errors`` (the calibration
of the Bayesian layer: robust errors recorded as the frames arrived, in their nearest aspects;
the other aspects get the plain error of the frame's reconstruction from the global
eigenspace plus its recorded residual off that space).

Frames of several datasets (``extend``)
---------------------------------------
A map's ``frames`` are rows of a dataset's frames.csv.  A map extended with another dataset
records ``info["sources"]`` (one entry per dataset: name, root folder, split) and, when there
is more than one, ``info["frame_source"]`` (per frame, the index of its source; absent: every
frame is from source 0), so a frame is the pair (source, row).  Extending with the same dataset
folder (e.g. its other split, or other rows) reuses its source entry; a row already in the map
is then refused.  The map's means and eigenimages are stored with ``params.store_dtype``
(float16 by default), coefficients as float32, calibration errors as float16 when the means
are (else float32).

Robust learning (Jogan et al., Sect. 3.1)
-----------------------------------------
``learning=LearningParams(mode="robust")`` (``hierloc build --online --learning robust``,
``hierloc extend --learning robust``) fills the outlying pixels of the run's frames before the
mapper sees them (:func:`robust_frames`): the run is aligned by the visual compass as the batch
build aligns it, :func:`hierloc.subspace.learning.robust_fill` finds the outlying pixels against
the frames around each one and replaces them by their EM-PCA reconstruction, and the filled
pixels are turned back to the frames' own headings.  The reference of a frame is its
``neighbours`` frames either side, so this is a pass over the whole run before it is mapped,
not frame by frame.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, as_generator
from hierloc.build import map_warnings
from hierloc.hmap import Aspect, BottomLevel, HierarchicalMap
from hierloc.online.mapper import OnlineMapper
from hierloc.online.params import OnlineParams
from hierloc.subspace.eigenspace import fix_signs

__all__ = ["build_online", "extend_map", "to_map", "source_of_dataset", "run_dataset",
           "robust_frames"]


def source_of_dataset(dataset, split: str | None = None) -> dict:
    """The ``info["sources"]`` entry of a dataset."""
    root = Path(dataset.root)
    try:
        root = root.resolve()
    except OSError:  # pragma: no cover
        pass
    return {"name": str(dataset.name), "root": str(root), "split": split}


def _check_dataset(dataset, shape=None):
    if getattr(dataset, "images", None) is None or len(dataset) == 0:
        raise HierlocError(f"{getattr(dataset, 'root', 'dataset')}: no images to map")
    if shape is not None and tuple(dataset.images.shape[1:]) != tuple(shape):
        raise HierlocError(f"{dataset.root}: panoramas are {tuple(dataset.images.shape[1:])}, "
                           f"the model's are {tuple(shape)}; read the dataset at that size")


def run_dataset(mapper: OnlineMapper, dataset, progress: bool = False) -> list:
    """Feed every frame of ``dataset`` to ``mapper`` in capture order; FrameResults."""
    imgs = dataset.images
    od = dataset.odometry
    tr = dataset.poses
    out = []
    it = range(len(dataset))
    if progress:
        it = tqdm(it, desc="online mapping", unit="frame", leave=False)
    from hierloc._util import one_blas_thread

    with one_blas_thread():
        mapper._limited = True
        try:
            for k in it:
                out.append(mapper.add(imgs[k], None if od is None else od[k],
                                      int(dataset.index[k]),
                                      truth=None if tr is None else tr[k]))
        finally:
            mapper._limited = False
    return out


def robust_frames(dataset, learning=None, seed: int = 0):
    """The dataset's frames with their outlying pixels replaced (module docstring): a shallow
    copy of ``dataset`` whose images are a float32 copy with those pixels filled, and the
    share of the pixels replaced.  ``learning``: a
    :class:`~hierloc.subspace.learning.LearningParams` (default robust)."""
    import copy

    from hierloc.build import BuildParams, _align
    from hierloc.subspace.learning import LearningParams, robust_fill

    learning = LearningParams(mode="robust") if learning is None else learning
    imgs = dataset.images
    if len(imgs) < 2:
        raise HierlocError(f"{dataset.root}: robust learning needs at least 2 frames")
    comp = _align(imgs, BuildParams().compass, as_generator(seed), dataset.odometry)
    w = imgs.shape[2]
    rolls = np.round(comp.shifts).astype(np.int64) % w
    fill = robust_fill(comp.aligned, learning, copy=False, return_mask=True)
    out = np.array(imgs, dtype=np.float32)
    for i in np.flatnonzero(fill.replaced > 0):
        back = -int(rolls[i])
        mask = np.roll(fill.mask[i], back, axis=1)
        out[i][mask] = np.roll(fill.images[i], back, axis=1)[mask]
    ds = copy.copy(dataset)
    ds.images = out
    return ds, float(np.mean(fill.replaced))


def _robust_input(dataset, learning, seed: int):
    """``(dataset to map, info entries, seconds)`` for the ``learning`` mode."""
    mode = "plain" if learning is None else learning.mode
    if mode == "plain":
        return dataset, {"learning": "plain"}, None
    t0 = time.perf_counter()
    ds, share = robust_frames(dataset, learning, seed)
    return ds, {"learning": mode, "learning_replaced": share}, time.perf_counter() - t0


def build_online(dataset, params: OnlineParams | None = None, seed: int = 0,
                 progress: bool = False, split: str | None = None, learning=None):
    """Map a dataset's frames online; returns ``(HierarchicalMap, trace rows)``.

    Trace rows: ``(frame row, aspect of the frame in the model, revisit_of row or -1,
    seconds)``, one per frame.  ``learning``: a
    :class:`~hierloc.subspace.learning.LearningParams`; ``robust`` fills the frames' outlying
    pixels first (:func:`robust_frames`)."""
    params = OnlineParams() if params is None else params
    _check_dataset(dataset)
    if len(dataset) < 2:
        raise HierlocError(f"{dataset.root}: {len(dataset)} frame is too few to map (need 2)")
    dataset, learned, secs = _robust_input(dataset, learning, seed)
    rng = as_generator(seed)
    mapper = OnlineMapper(dataset.images.shape[1:], params, rng,
                          source=source_of_dataset(dataset, split))
    res = run_dataset(mapper, dataset, progress)
    hmap, final = to_map(mapper, str(dataset.name), seed=seed)
    hmap.info.update(learned)
    if secs is not None:
        hmap.timings = {**(hmap.timings or {}), "robust learning": secs}
    if getattr(dataset, "raw_shape", None) is not None:
        hmap.info["source"] = {"projection": str(dataset.meta.get("projection", "panoramic")),
                               "image_size": [int(v) for v in dataset.raw_shape]}
    return hmap, _trace(mapper, res, final, 0)


def extend_map(hmap: HierarchicalMap, dataset, params: OnlineParams | None = None,
               seed: int = 0, progress: bool = False, split: str | None = None,
               learning=None):
    """Run ``dataset`` through the mapper started from ``hmap``: frames that match an aspect
    update it, novel places become new aspects linked into the top-level graph; the map's
    frames keep their entries.  Returns ``(HierarchicalMap, trace rows of the new frames)``.
    ``learning``: as :func:`build_online`'s, for the new frames (recorded per extension in
    ``info["extended_learning"]``)."""
    if not isinstance(hmap, HierarchicalMap):
        raise HierlocError(f"extend_map: expected a HierarchicalMap, got {type(hmap).__name__}")
    params = _params_for(hmap) if params is None else params
    _check_dataset(dataset, hmap.image_shape)
    hmap.check_dataset(dataset)
    dataset, learned, _ = _robust_input(dataset, learning, seed)
    rng = as_generator(seed)
    mapper = OnlineMapper(hmap.image_shape, params, rng, init_map=hmap,
                          source=source_of_dataset(dataset, split))
    src = source_of_dataset(dataset, split)
    same = [i for i, s in enumerate(mapper.sources[:-1]) if s.get("root") == src["root"] or (
        s.get("root") is None and s.get("name") == src["name"])]
    if same:
        mapper.sources.pop()
        sid = same[0]
        mine = {r for r, s in zip(mapper.rows, mapper.source_of, strict=True) if s == sid}
        dup = [int(r) for r in dataset.index if int(r) in mine]
        if dup:
            raise HierlocError(f"{dataset.root}: frame {dup[0]} is already in the model "
                               f"(extend with frames the model does not hold)")
        mapper.sources[sid]["split"] = _join_split(mapper.sources[sid].get("split"), split)
        mapper.use_source(sid)
    n0 = mapper.n_frames
    res = run_dataset(mapper, dataset, progress)
    out, final = to_map(mapper, str(hmap.info.get("dataset", dataset.name)), seed=seed)
    out.info["extended_with"] = list(hmap.info.get("extended_with", [])) + [str(dataset.name)]
    out.info["extended_learning"] = list(hmap.info.get("extended_learning", [])) + [learned]
    for key in ("learning", "learning_replaced", "source", "split"):       # the base map's
        if key in hmap.info:
            out.info[key] = hmap.info[key]
    if same:
        # more frames of the map's own dataset: the model now holds both splits
        out.info["split"] = mapper.sources[sid].get("split")
    return out, _trace(mapper, res, final, n0)


def _join_split(a, b):
    if a == b or b is None:
        return a
    if a is None:
        return b
    return f"{a}+{b}"


def _params_for(hmap) -> OnlineParams:
    """Online parameters for extending ``hmap`` (defaults; the map's own online parameters
    when it was built online)."""
    return OnlineParams()


def _trace(mapper, results, final, n0):
    rows = []
    for k, r in enumerate(results):
        t = n0 + k
        rows.append((int(mapper.rows[t]), int(final[t]), int(r.revisit_of), float(r.seconds)))
    return rows


def _global_reconstructions(mapper, R: np.ndarray):
    """(R, D) the frames' reconstructions from the global eigenspace and (R,) the per-pixel
    energy they miss (the plain residual recorded as each frame arrived)."""
    g = mapper.glob
    Xh = g.mean_[None, :] + (g.basis_ @ g.coeffs_[:, R]).T
    return Xh, np.asarray(mapper.resid2, float)[R] / mapper.D


def _plain_errors(Xh: np.ndarray, off: np.ndarray, A, D: int) -> np.ndarray:
    """Plain per-pixel errors in aspect ``A`` of images approximated by ``Xh`` (+ ``off``)."""
    d = Xh - A.inc.mean_[None, :]
    c = d @ A.inc.basis_[:, :A.p]
    e = (np.einsum("ij,ij->i", d, d) - np.einsum("ij,ij->i", c, c)) / D + off
    return np.maximum(e, 0.0)


def _approx_errors(mapper, positions, aspects, D):
    """Plain per-pixel errors of the frames' global reconstructions in every aspect (R, A)."""
    R = np.asarray(positions, dtype=np.int64)
    out = np.zeros((R.size, len(aspects)))
    if R.size == 0:
        return out
    Xh, off = _global_reconstructions(mapper, R)
    for j, A in enumerate(aspects):
        out[:, j] = _plain_errors(Xh, off, A, D)
    return out


def _own_errors(mapper, final: np.ndarray) -> np.ndarray:
    """(n,) every frame's plain error in its aspect's eigenspace just after it was learned
    (the model's ``own_errors``; the frames of a continued map keep what that map recorded);
    NaN where a frame has no aspect."""
    out = np.asarray(mapper.own_err, dtype=np.float64).copy()
    out[np.asarray(final) < 0] = np.nan
    return out


def to_map(mapper: OnlineMapper, dataset_name: str, seed: int = 0, truth=None):
    """The mapper's current model as a :class:`HierarchicalMap`; also returns the final
    aspect id of every mapper frame ((n,) int).  Re-anneals the layouts that changed."""
    from hierloc.topology import layout as anneal

    p = mapper.params
    t0 = time.perf_counter()
    mapper.relayout(final=True)
    t_layout = time.perf_counter() - t0
    live = sorted(mapper.aspects, key=lambda a: (0, a) if mapper.aspects[a].old else
                  (1, min(mapper.aspects[a].members)))
    if not live:
        raise HierlocError("the online map has no aspect (no frame was added)")
    new_id = {a: k for k, a in enumerate(live)}
    n = mapper.n_frames
    final = np.array([-1 if a < 0 else new_id[mapper.resolve(a)] for a in mapper.aspect_of],
                     dtype=np.int64)
    st = np.dtype(p.store_dtype)
    rows = np.asarray(mapper.rows, dtype=np.int64)
    aspects, bottoms = [], []
    for k, a in enumerate(live):
        A = mapper.aspects[a]
        inc = A.inc
        mem = np.asarray(A.members, dtype=np.int64)
        basis, coeffs = fix_signs(inc.basis_[:, :A.p], inc.coeffs_[:A.p])
        aspects.append(Aspect(k, rows[mem], inc.mean_.astype(st),
                              np.ascontiguousarray(basis).astype(st),
                              np.asarray(inc.eigenvalues_[:A.p], np.float64),
                              np.ascontiguousarray(coeffs.T).astype(np.float32)))
        lay = A.layout or {"positions": np.asarray(A.pos, float),
                           "merged": np.zeros((0, 2), np.int64),
                           "loops": np.zeros((0, 2), np.int64)}
        bottoms.append(BottomLevel(np.asarray(lay["positions"], np.float64).reshape(-1, 2),
                                   np.asarray(A.edges, np.int64).reshape(-1, 2),
                                   np.asarray(A.heads, np.float64),
                                   np.asarray(lay["merged"], np.int64).reshape(-1, 2),
                                   np.asarray(lay["loops"], np.int64).reshape(-1, 2)))
    # top level: the transitions recorded as the aspect changed
    tr = {}
    for (u, v), (sx, sy, c) in mapper.transitions.items():
        a, b = mapper.resolve(u), mapper.resolve(v)
        if a == b or a not in new_id or b not in new_id:
            continue
        a, b = new_id[a], new_id[b]
        s = 1.0 if a < b else -1.0
        key = (min(a, b), max(a, b))
        e = tr.setdefault(key, [0.0, 0.0, 0])
        e[0] += s * sx
        e[1] += s * sy
        e[2] += c
    keys = sorted(tr)
    top_edges = np.array(keys, dtype=np.int64).reshape(-1, 2)
    top_head = np.array([math.atan2(tr[k][1], tr[k][0]) for k in keys], dtype=np.float64)
    A_n = len(live)
    rng = np.random.default_rng(np.random.SeedSequence(int(as_generator(seed).integers(
        0, 2**63 - 1)), spawn_key=(0,)))
    t1 = time.perf_counter()
    if A_n > 1:
        top_pos = anneal(A_n, top_edges, top_head, None, p.force, rng).positions
    else:
        top_pos = np.zeros((1, 2))
    t_top = time.perf_counter() - t1
    # calibration of the Bayesian layer
    D = mapper.D
    errs = np.full((n, A_n), np.nan)
    cal = sorted(mapper.calib)
    if cal:
        approx = _approx_errors(mapper, cal, [mapper.aspects[a] for a in live], D)
        for r, t in enumerate(cal):
            row = approx[r].copy()
            measured = {}
            for a, e in mapper.calib[t].items():
                f = mapper.resolve(a)
                if f in new_id and np.isfinite(e):
                    measured[new_id[f]] = min(measured.get(new_id[f], np.inf), float(e))
            for j, e in measured.items():
                row[j] = e
            errs[t] = row
    g = mapper.glob
    k = min(p.global_space.stored_dim, g.dim)
    g_basis, g_coeffs = fix_signs(g.basis_[:, :k], g.coeffs_[:k])
    od = None if any(o is None for o in mapper.odometry) else np.stack(mapper.odometry)
    tru = truth
    if tru is None and mapper.truth and all(v is not None for v in mapper.truth):
        tru = np.stack([np.asarray(v, float)[:3] for v in mapper.truth])
    secs = [s for s in getattr(mapper, "seconds", [])]
    info = {
        "dataset": str(dataset_name), "n_frames": int(n), "seed": int(seed),
        "layout": "online", "online": True, "n_top_edges": int(len(top_edges)),
        "sources": mapper.sources,
        "n_revisits": int(sum(1 for r in mapper.revisit if r >= 0)),
        "n_merged_aspects": int(len(mapper.alias)),
        "noise_sigma2": float(mapper.sigma2()) if math.isfinite(mapper.sigma2()) else None,
    }
    if len(mapper.sources) > 1:
        info["frame_source"] = [int(s) for s in mapper.source_of]
    timings = {"layout": float(t_layout), "top_layout": float(t_top)}
    if secs:
        timings["frames"] = float(np.sum(secs))
    est = np.float16 if st == np.float16 else np.float32      # storage of the error arrays
    hm = HierarchicalMap(
        image_shape=tuple(mapper.shape), frames=rows,
        headings=np.asarray(mapper.headings, np.float64), aspect_of_frame=final,
        aspects=aspects, top_edges=top_edges, top_headings=top_head,
        top_positions=np.asarray(top_pos, np.float64), bottom=bottoms,
        global_mean=g.mean_.astype(st),
        global_basis=np.ascontiguousarray(g_basis).astype(st),
        global_coeffs=np.ascontiguousarray(g_coeffs.T).astype(np.float32),
        odometry=od, aspect_errors=errs.astype(est),
        own_errors=_own_errors(mapper, final).astype(est),
        params={"online": p.to_dict()}, timings=timings, info=info, truth=tru,
    )
    hm.warnings = map_warnings(hm)   # the batch build's checks of a degenerate map
    return hm, final
