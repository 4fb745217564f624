"""The hierarchical map: the model a build produces, its file format, and the planner API.

Štivec et al. Sec. 2 (the two-level hierarchy: visual aspects with their eigenspaces at
the top, capture locations inside each aspect at the bottom, both laid out by the
force model of Sec. 2.3 with headings on the edges) and Sec. 4 (planning on it:
*global route selection* over the top level, *local path planning* inside an
aspect, after Miura & Shirai).

File format (``models/README.md``): one uncompressed NumPy ``.npz`` archive holding
only numeric arrays plus one entry ``__model__.json`` (UTF-8 JSON as a uint8 array)
with the format name and version, the scalar metadata, the graphs and a SHA-256 of
every array.  Loading never unpickles (``allow_pickle=False``), checks the format
version and every checksum, and fails with one message naming the file.  Writing is
atomic (temporary file, then rename).
"""

from __future__ import annotations

import hashlib
import heapq
import io
import json
import tokenize
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hierloc._stored_params import upgrade_params
from hierloc._util import HierlocError, atomic_file, write_json_atomic
from hierloc.angles import wrap_angle
from hierloc.compass.params import upgrade_compass_dict

__all__ = ["FORMAT", "FORMAT_VERSION", "Aspect", "BottomLevel", "HierarchicalMap",
           "connected_components", "shortest_path", "timings_path"]

FORMAT = "hierloc-map"
FORMAT_VERSION = 1


@dataclass
class Aspect:
    """One visual aspect: its eigenspace and member frames (rows of the dataset)."""

    id: int
    members: np.ndarray          # (k,) frame indices (rows of frames.csv), capture order
    mean: np.ndarray             # (D,)
    basis: np.ndarray            # (D, p) orthonormal eigenimages
    eigenvalues: np.ndarray      # (p,)
    coeffs: np.ndarray           # (k, p) coefficients of the members

    @property
    def dim(self) -> int:
        return int(self.basis.shape[1])


@dataclass
class BottomLevel:
    """The bottom-level layout of one aspect: its frames as nodes."""

    positions: np.ndarray        # (k, 2) layout of the members, in the aspect's frame
    edges: np.ndarray            # (m, 2) indices into members (consecutive members)
    headings: np.ndarray         # (m,) preferred edge directions (rad, map frame)
    merged: np.ndarray           # (q, 2) indices into members merged by loop closing
    loop_pairs: np.ndarray       # (r, 2) loop pairs claiming one place (indices into members;
    #                              the layout's longer ties: hierloc.topology.bottom_springs)


@dataclass
class HierarchicalMap:
    """A two-level topological map of one training run (Štivec et al. Sec. 2)."""

    image_shape: tuple[int, int]
    frames: np.ndarray                 # (n,) frame rows of the training frames, capture order
    headings: np.ndarray               # (n,) compass heading per training frame (rad)
    aspect_of_frame: np.ndarray        # (n,) aspect id, -1 for transitional
    aspects: list[Aspect]
    top_edges: np.ndarray              # (e, 2) aspect ids
    top_headings: np.ndarray           # (e,) heading from aspect a to b (rad)
    top_positions: np.ndarray          # (A, 2) top-level layout (row = aspect id)
    bottom: list[BottomLevel]          # one per aspect (same order as aspects)
    global_mean: np.ndarray            # (D,) eigenspace of all training images (baselines)
    global_basis: np.ndarray           # (D, P)
    global_coeffs: np.ndarray          # (n, P)
    odometry: np.ndarray | None = None  # (n, 3) training odometry, if the dataset had it
    aspect_errors: np.ndarray | None = None  # (n, A) robust errors in every aspect (NaN: unscored)
    own_errors: np.ndarray | None = None     # (n,) plain error in the own aspect (NaN: none)
    truth: np.ndarray | None = None     # (n, 3) ground-truth poses: display/evaluation only
    params: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)   # dataset name, split, seed, ...
    warnings: list = field(default_factory=list)  # "<cause>; <what to try>" per problem
    # the eigenspace of spinning images (Jogan et al. Sect. 3.1): the "spinning/..." arrays of
    # hierloc.localize.spinning.SpinningModel.to_arrays, None for a map built without it
    spinning: dict | None = None

    # ------------------------------------------------------------------ queries
    @property
    def n_aspects(self) -> int:
        return len(self.aspects)

    @property
    def transitional(self) -> np.ndarray:
        return self.frames[self.aspect_of_frame < 0]

    def aspect(self, aspect_id: int) -> Aspect:
        if not 0 <= int(aspect_id) < len(self.aspects):
            raise HierlocError(f"no aspect {aspect_id}; the map has {len(self.aspects)}")
        return self.aspects[int(aspect_id)]

    def _pos(self, frame: int) -> int:
        pos = np.flatnonzero(self.frames == int(frame))
        if pos.size == 0:
            raise HierlocError(f"frame {frame} is not a training frame of this map")
        return int(pos[0])

    def aspect_of(self, frame: int) -> int | None:
        """The aspect of a training frame (row of frames.csv), None if transitional."""
        a = int(self.aspect_of_frame[self._pos(frame)])
        return None if a < 0 else a

    def heading_of(self, frame: int) -> float:
        return float(self.headings[self._pos(frame)])

    def neighbors(self, aspect_id: int) -> list[dict]:
        """Neighbouring aspects with the heading (rad) to travel from this one to each."""
        self.aspect(aspect_id)
        out = []
        for (a, b), h in zip(self.top_edges, self.top_headings, strict=True):
            if a == aspect_id:
                out.append({"id": int(b), "heading": float(h)})
            elif b == aspect_id:
                out.append({"id": int(a), "heading": float(wrap_angle(h + np.pi))})
        seen, uniq = set(), []
        for d in out:
            if d["id"] not in seen:
                seen.add(d["id"])
                uniq.append(d)
        return uniq

    def route(self, a: int, b: int) -> list[int]:
        """Global route selection: the shortest aspect sequence from ``a`` to ``b``
        over the top-level graph (edge cost = top-level layout distance)."""
        self.aspect(a), self.aspect(b)
        adj: dict[int, list[tuple[int, float]]] = {i: [] for i in range(self.n_aspects)}
        for u, v in self.top_edges:
            w = float(np.linalg.norm(self.top_positions[u] - self.top_positions[v])) or 1.0
            adj[int(u)].append((int(v), w))
            adj[int(v)].append((int(u), w))
        return shortest_path(adj, int(a), int(b), what=f"aspect {a} to aspect {b}")

    def route_headings(self, route: list[int]) -> list[float]:
        """The heading (rad, map frame) to follow on each step of a route."""
        out = []
        for u, v in zip(route[:-1], route[1:], strict=True):
            hs = [n["heading"] for n in self.neighbors(u) if n["id"] == v]
            if not hs:
                raise HierlocError(f"aspects {u} and {v} are not neighbours")
            out.append(hs[0])
        return out

    def local_path(self, aspect_id: int, i: int, j: int) -> list[int]:
        """Local path planning inside an aspect: frames (rows) from frame ``i`` to ``j``.

        The graph holds the bottom level's edges (consecutive members), its merged pairs
        and its loop-closing pairs; passes of the aspect that none of these join are
        bridged where the bottom-level layout puts them closest (the layout is the map's
        claim of where its nodes lie).  Edge cost is the layout distance.
        """
        asp = self.aspect(aspect_id)
        bl = self.bottom[int(aspect_id)]
        idx = {int(f): k for k, f in enumerate(asp.members)}
        if int(i) not in idx or int(j) not in idx:
            raise HierlocError(f"frames {i} and {j} must both belong to aspect {aspect_id}")
        k = asp.members.size
        pos = bl.positions
        links = np.concatenate([np.asarray(a, dtype=int).reshape(-1, 2)
                                for a in (bl.edges, bl.merged, bl.loop_pairs)], axis=0)
        links = np.concatenate([links, _bridges(k, links, pos)], axis=0)
        adj: dict[int, list[tuple[int, float]]] = {u: [] for u in range(k)}
        for u, v in links:
            w = float(np.linalg.norm(pos[u] - pos[v]))
            adj[int(u)].append((int(v), w))
            adj[int(v)].append((int(u), w))
        path = shortest_path(adj, idx[int(i)], idx[int(j)], what=f"frame {i} to frame {j}")
        return [int(asp.members[u]) for u in path]

    def check_dataset(self, ds) -> None:
        """Refuse a dataset whose camera does not match the map's: another projection, or
        image files of another shape (H/W ratio off by more than 2%; a pure change of scale is
        fine, every image is resized to the map's working size anyway).  Maps that do not
        record their source (``info["source"]``) are not checked."""
        src = self.info.get("source") if isinstance(self.info, dict) else None
        if not src or ds.raw_shape is None:
            return
        proj = str(ds.meta.get("projection", "panoramic"))
        if proj != src.get("projection", proj):
            raise HierlocError(f"{ds.root}: {proj} images, but the map was built from "
                               f"{src['projection']} images; build a map from this camera")
        (h, w), (h0, w0) = ds.raw_shape, src["image_size"]
        if abs((h / w) / (h0 / w0) - 1.0) > 0.02:
            raise HierlocError(
                f"{ds.root}: images are {w}x{h} (W x H), the map was built from {w0}x{h0} "
                "images, another shape; build a map from this camera")

    # ------------------------------------------------------------------ summary
    def to_info(self) -> dict:
        """The JSON document of ``hierloc info --json``."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "image_shape": list(self.image_shape),
            "aspects": [
                {"id": a.id, "members": [int(m) for m in a.members], "dim": a.dim,
                 "neighbors": self.neighbors(a.id)}
                for a in self.aspects
            ],
            "transitional": [int(f) for f in self.transitional],
            "frames": [
                {"index": int(f), "aspect": (None if a < 0 else int(a)), "heading": float(h)}
                for f, a, h in zip(self.frames, self.aspect_of_frame, self.headings, strict=True)
            ],
            "merged": [[int(u), int(v)] for u, v in self.merged_frames()],
            "params": self.params,
            "timings": self.timings,
            "info": self.info,
            "warnings": [str(w) for w in self.warnings],
        }

    @property
    def loop_checks(self) -> list[dict]:
        """The loop checks applied to this map (``hierloc check-loops --apply``), oldest
        first: what each changed (``info["loop_checks"]``; empty for a map as built)."""
        info = self.info if isinstance(self.info, dict) else {}
        checks = info.get("loop_checks")
        return list(checks) if isinstance(checks, list) else []

    def record_loop_check(self, record: dict) -> None:
        """Append ``record`` (JSON-ready: the merges undone, the closures added, the aspects
        laid out again) to ``info["loop_checks"]``, which ``hierloc info --json`` shows and
        the model file keeps."""
        if not isinstance(self.info, dict):
            self.info = {}
        self.info["loop_checks"] = self.loop_checks + [dict(record)]

    def merged_frames(self) -> np.ndarray:
        """Merged (loop-closed) bottom-level node pairs as frame rows, (q, 2)."""
        out = [a.members[np.asarray(bl.merged, dtype=int).reshape(-1, 2)]
               for a, bl in zip(self.aspects, self.bottom, strict=True)]
        return np.concatenate(out, axis=0) if out else np.zeros((0, 2), int)

    # ------------------------------------------------------------------ file
    def _arrays(self) -> dict[str, np.ndarray]:
        arr = {
            "frames": self.frames, "headings": self.headings,
            "aspect_of_frame": self.aspect_of_frame, "top_edges": self.top_edges,
            "top_headings": self.top_headings, "top_positions": self.top_positions,
            "global_mean": self.global_mean, "global_basis": self.global_basis,
            "global_coeffs": self.global_coeffs,
        }
        if self.odometry is not None:
            arr["odometry"] = self.odometry
        if self.aspect_errors is not None:
            arr["aspect_errors"] = self.aspect_errors
        if self.own_errors is not None:
            arr["own_errors"] = self.own_errors
        if self.truth is not None:
            arr["truth"] = self.truth
        if self.spinning:
            arr.update(self.spinning)
        for a, bl in zip(self.aspects, self.bottom, strict=True):
            p = f"aspect{a.id:04d}/"
            for k in ("members", "mean", "basis", "eigenvalues", "coeffs"):
                arr[p + k] = getattr(a, k)
            for k in ("positions", "edges", "headings", "merged", "loop_pairs"):
                arr[p + "bottom_" + k] = getattr(bl, k)
        return {k: np.ascontiguousarray(v) for k, v in arr.items()}

    def save(self, path: str | Path) -> Path:
        """Write the map atomically; the same map gives the same bytes.

        The wall-clock timings of the build are the one thing two builds with the same seed
        do not share, so they go to a sidecar ``<model>.timings.json`` (see
        :func:`timings_path`) tied to the model by the SHA-256 of its JSON document; the model
        file itself is byte for byte reproducible."""
        path = Path(path)
        arrays = self._arrays()
        for k, v in arrays.items():
            if v.dtype == object:
                raise HierlocError(f"model array {k} has dtype object (not storable)")
        doc = {
            "format": FORMAT, "version": FORMAT_VERSION,
            "image_shape": list(self.image_shape), "n_aspects": self.n_aspects,
            "params": self.params, "info": self.info,
            "warnings": [str(w) for w in self.warnings],
            "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape),
                           "sha256": hashlib.sha256(v.tobytes()).hexdigest()}
                       for k, v in arrays.items()},
        }
        doc_bytes = json.dumps(doc, indent=1, sort_keys=True).encode()
        with atomic_file(path, "wb") as fh:
            with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED) as zf:
                for name, v in [("__model__.json", np.frombuffer(doc_bytes, np.uint8))] + sorted(
                        arrays.items()):
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, v, allow_pickle=False)
                    info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                    zf.writestr(info, buf.getvalue())
        side = timings_path(path)
        if self.timings:
            write_json_atomic(side, {"model_sha256": hashlib.sha256(doc_bytes).hexdigest(),
                                     "timings": self.timings})
        elif side.exists():
            side.unlink()
        return path

    @classmethod
    def load(cls, path: str | Path) -> HierarchicalMap:
        path = Path(path)
        if not path.is_file():
            raise HierlocError(f"{path}: model file not found")
        _check_container(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                if "__model__.json" not in z.files:
                    raise HierlocError(f"{path}: not a hierloc model (no __model__.json)")
                doc_bytes = bytes(z["__model__.json"])
                doc = json.loads(doc_bytes.decode())
                if not isinstance(doc, dict):
                    raise HierlocError(
                        f"{path}: not a hierloc model (__model__.json is not a JSON object)")
                if doc.get("format") != FORMAT:
                    raise HierlocError(
                        f"{path}: not a hierloc model (format {doc.get('format')!r})")
                if doc.get("version") != FORMAT_VERSION:
                    raise HierlocError(
                        f"{path}: model format version {doc.get('version')}, this hierloc reads "
                        f"version {FORMAT_VERSION}; rebuild the model with `hierloc build`")
                arrays = {}
                for k, spec in doc["arrays"].items():
                    if k not in z.files:
                        raise HierlocError(f"{path}: truncated model: array {k} is missing")
                    v = z[k]
                    if hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest() != spec[
                            "sha256"]:
                        raise HierlocError(f"{path}: corrupt model: array {k} fails its checksum")
                    arrays[k] = v
        except HierlocError:
            raise
        except (zipfile.BadZipFile, ValueError, KeyError, OSError, EOFError, TypeError,
                AttributeError, NotImplementedError, SyntaxError, MemoryError,
                tokenize.TokenError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            # (a damaged .npy header reaches NumPy's header parser: SyntaxError, TokenError)
            what = "corrupt" if "CRC" in str(exc) else "unreadable or truncated"
            raise HierlocError(f"{path}: {what} model file ({exc})") from None
        try:
            m = cls._from_arrays(path, doc, doc_bytes, arrays)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise HierlocError(f"{path}: inconsistent model file ({exc.__class__.__name__}: "
                               f"{exc})") from None
        _check_shapes(path, m)
        return m

    @classmethod
    def _from_arrays(cls, path: Path, doc: dict, doc_bytes: bytes,
                     arrays: dict) -> HierarchicalMap:
        aspects, bottom = [], []
        for i in range(int(doc["n_aspects"])):
            p = f"aspect{i:04d}/"
            aspects.append(Aspect(i, *(arrays[p + k] for k in
                                       ("members", "mean", "basis", "eigenvalues", "coeffs"))))
            bottom.append(BottomLevel(*(arrays[p + "bottom_" + k] for k in
                                        ("positions", "edges", "headings", "merged",
                                         "loop_pairs"))))
        return cls(
            image_shape=tuple(doc["image_shape"]), frames=arrays["frames"],
            headings=arrays["headings"], aspect_of_frame=arrays["aspect_of_frame"],
            aspects=aspects, top_edges=arrays["top_edges"], top_headings=arrays["top_headings"],
            top_positions=arrays["top_positions"], bottom=bottom,
            global_mean=arrays["global_mean"], global_basis=arrays["global_basis"],
            global_coeffs=arrays["global_coeffs"], odometry=arrays.get("odometry"),
            aspect_errors=arrays.get("aspect_errors"), own_errors=arrays.get("own_errors"),
            truth=arrays.get("truth"), params=_current_params(doc["params"]), info=doc["info"],
            timings=_read_timings(path, doc_bytes, doc.get("timings", {})),
            warnings=_read_warnings(doc),
            spinning={k: v for k, v in arrays.items() if k.startswith("spinning/")} or None,
        )


def _check_container(path: Path) -> None:
    """Refuse, before NumPy sees it, a file that is not a zip archive at all (a text file, a
    bare ``.npy``, an empty file); a zip that breaks off is reported as truncated later."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise HierlocError(f"{path}: cannot read the model file ({exc.strerror})") from None
    if not head:
        raise HierlocError(f"{path}: empty model file (0 bytes)")
    if head != b"PK\x03\x04":
        raise HierlocError(f"{path}: not a hierloc model (not a NumPy .npz archive)")


def _check_shapes(path: Path, m: HierarchicalMap) -> None:
    """Arrays that passed their checksums must also fit together (a foreign or hand-made
    file could pair a checksummed array with the wrong model)."""
    def bad(what):
        raise HierlocError(f"{path}: inconsistent model file ({what})")

    if len(m.image_shape) != 2 or min(m.image_shape) < 1:
        bad(f"image_shape {m.image_shape}")
    d = int(m.image_shape[0]) * int(m.image_shape[1])
    n = m.frames.shape[0] if m.frames.ndim == 1 else bad("frames is not 1-D")
    for name in ("headings", "aspect_of_frame"):
        if getattr(m, name).shape != (n,):
            bad(f"{name} has shape {getattr(m, name).shape}, expected ({n},)")
    if m.global_mean.shape != (d,) or m.global_basis.ndim != 2 or m.global_basis.shape[0] != d:
        bad(f"global eigenspace of shape {m.global_mean.shape}, {m.global_basis.shape} for "
            f"{m.image_shape[0]}x{m.image_shape[1]} images")
    if m.global_coeffs.shape != (n, m.global_basis.shape[1]):
        bad(f"global_coeffs has shape {m.global_coeffs.shape}")
    if m.own_errors is not None and m.own_errors.shape != (n,):
        bad(f"own_errors has shape {m.own_errors.shape}, expected ({n},)")
    if m.aspect_of_frame.size and int(m.aspect_of_frame.max()) >= m.n_aspects:
        bad(f"aspect_of_frame names aspect {int(m.aspect_of_frame.max())} of {m.n_aspects}")
    for a, bl in zip(m.aspects, m.bottom, strict=True):
        k = a.members.shape[0] if a.members.ndim == 1 else bad(f"aspect {a.id} members")
        if (a.mean.shape != (d,) or a.basis.ndim != 2 or a.basis.shape[0] != d
                or a.coeffs.shape != (k, a.basis.shape[1])
                or a.eigenvalues.shape != (a.basis.shape[1],)):
            bad(f"aspect {a.id}: eigenspace arrays do not fit {k} members of {d} pixels")
        if bl.positions.shape != (k, 2):
            bad(f"aspect {a.id}: bottom positions of shape {bl.positions.shape}")
    if m.top_positions.shape != (m.n_aspects, 2):
        bad(f"top_positions has shape {m.top_positions.shape}")


def _read_warnings(doc: dict) -> list[str]:
    """The build's warnings (``"warnings"``: a list of strings; a model written without them
    has none)."""
    w = doc.get("warnings", [])
    if not isinstance(w, list) or not all(isinstance(v, str) for v in w):
        raise TypeError("warnings is not a list of strings")
    return list(w)


def timings_path(model: str | Path) -> Path:
    """The timings sidecar of a model file: ``office.hmap`` -> ``office.hmap.timings.json``."""
    model = Path(model)
    return model.with_name(model.name + ".timings.json")


def _read_timings(model: Path, doc_bytes: bytes, default: dict) -> dict:
    """The build timings from the sidecar, when it belongs to this very model file (a
    sidecar left from an earlier model, or an unreadable one, is ignored: timings are
    informational and never a reason to refuse a sound model)."""
    try:
        side = json.loads(timings_path(model).read_text())
        if (side.get("model_sha256") == hashlib.sha256(doc_bytes).hexdigest()
                and isinstance(side.get("timings"), dict)):
            return dict(side["timings"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    return dict(default)


def _current_params(params):
    """A model's stored parameter record in the current layout of the parameter classes: the
    compass record of a batch map (``params["compass"]``) and of an online map
    (``params["online"]["compass"]``) through :func:`hierloc.compass.upgrade_compass_dict`, the
    aspects, force and online records through :func:`hierloc._stored_params.upgrade_params`."""
    if not isinstance(params, dict):
        return params
    out = dict(params)
    if isinstance(out.get("compass"), dict):
        out["compass"] = upgrade_compass_dict(out["compass"])
    online = out.get("online")
    if isinstance(online, dict) and isinstance(online.get("compass"), dict):
        out["online"] = {**online, "compass": upgrade_compass_dict(online["compass"])}
    return upgrade_params(out)


def connected_components(n: int, links) -> np.ndarray:
    """Component label of each of ``n`` nodes joined by ``links`` (k, 2) (union-find)."""
    parent = np.arange(n)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for u, v in links:
        ru, rv = find(int(u)), find(int(v))
        if ru != rv:
            parent[ru] = rv
    return np.array([find(a) for a in range(n)])


def _bridges(n: int, links: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Links joining the connected components of ``links`` into one: repeatedly the
    closest pair of nodes (in ``pos``) between the component of node 0 and the rest."""
    out = []
    comp = connected_components(n, links)
    while np.unique(comp).size > 1:
        inside = comp == comp[0]
        a, b = np.flatnonzero(inside), np.flatnonzero(~inside)
        d = np.linalg.norm(pos[a][:, None] - pos[b][None], axis=-1)
        u, v = np.unravel_index(int(np.argmin(d)), d.shape)
        out.append((int(a[u]), int(b[v])))
        comp[comp == comp[b[v]]] = comp[0]
    return np.array(out, dtype=int).reshape(-1, 2)


def shortest_path(adj: dict[int, list[tuple[int, float]]], s: int, t: int, what: str,
                  allowed=None) -> list[int]:
    """Dijkstra from ``s`` to ``t`` over ``adj`` (node -> [(neighbour, cost)]), optionally
    only through nodes with ``allowed[node]`` true; HierlocError "no path from <what>"."""
    dist = {s: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, s)]
    while heap:
        d, u = heapq.heappop(heap)
        if u == t:
            break
        if d > dist.get(u, np.inf):
            continue
        for v, w in adj[u]:
            if allowed is not None and not allowed[v]:
                continue
            nd = d + w
            if nd < dist.get(v, np.inf):
                dist[v] = nd
                prev[v] = u
                heapq.heappush(heap, (nd, v))
    if t not in dist:
        raise HierlocError(f"no path from {what}")
    path = [t]
    while path[-1] != s:
        path.append(prev[path[-1]])
    return path[::-1]
