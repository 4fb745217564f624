"""Trajectory files (TUM, KITTI) and the standard trajectory metrics (ATE, RPE).

A localization run (``hierloc localize``, Štivec et al., Sect. 3.2) reports per frame the
matched training frame and a heading in the map's compass frame.  As a trajectory, frame
``k``'s *estimate* is the ground-truth position of its matched training frame (the place the
map recognized) with the heading turned into the world frame; its *ground truth* and
*odometry* are the dataset's ``x, y, theta`` and ``odom_x, odom_y, odom_theta`` at the same
frame.  All three share the frames of the results file, pose for pose.

Files (planar poses lifted to 3-D: ``z = 0``, the heading a yaw about ``z``):

* TUM: one line per pose, ``timestamp tx ty tz qx qy qz qw`` separated by single spaces, the
  quaternion ``(0, 0, sin(theta/2), cos(theta/2))``; the timestamp is the dataset's ``t``
  (seconds) when it is strictly increasing over the frames, else the frame's row;
* KITTI: one line per pose, the 12 numbers of the 3x4 pose matrix ``[R | t]`` row by row.

Numbers are written with Python's shortest round-trip repr, so a reader gets the same doubles.

Metrics, with the conventions of the ``evo`` package (Grupp, github.com/MichaelGrupp/evo:
``evo_ape``, ``evo_rpe``) so that its users get the same numbers from our files:

* alignment: Umeyama's least-squares similarity (Umeyama 1991, "Least-squares estimation of
  transformation parameters between two point patterns", eq. 34-43) of the estimated
  positions onto the ground-truth positions, rotation and translation (``se2``; evo ``-a``) or
  also the scale (``sim2``; evo ``-a -s``), applied to the estimated poses (positions
  ``c R p + t``, headings turned by R);
* ATE: the translation error ``|p_gt - p_est|`` per frame after alignment, and its RMSE,
  mean, median, std (population), min, max (``evo_ape -r trans_part``); the heading error
  ``|wrap(theta_gt - theta_est)|`` in degrees (``evo_ape -r angle_deg``);
* RPE: for pose pairs ``(i, j)``, ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with Q the ground truth
  and P the aligned estimate; translation part ``|t(E)|`` (metres, ``-r trans_part``),
  rotation angle of ``R(E)`` (degrees, ``-r angle_deg``).  Pairs come from the ground-truth
  path (``--pairs_from_reference``): with a delta in metres (``--delta_unit m``) consecutive
  pairs join the poses at which the path length travelled since the previous chosen pose
  first reaches the delta, starting at the first pose (evo's ``filter_pairs_by_path``); with
  ``all_pairs`` every pose is paired with the later pose whose path distance is nearest the
  delta, kept when within ``rel_tol * delta`` (``--all_pairs``, ``--delta_tol``); with a delta
  in frames, poses ``0, d, 2d, ...`` (consecutive) or every ``(i, i + d)`` (all pairs).  A
  rigid alignment leaves the RPE unchanged; a scale does not.
* Position-only ground truth (no ``theta``): the estimate's heading cannot be put into the
  world frame and the relative poses of the ground truth have no orientation, so the RPE is
  the point-distance relation ``| |p_gt,j - p_gt,i| - |p_est,j - p_est,i| |`` (``evo_rpe -r
  point_distance``) and heading figures are not measured.

One difference from evo: its 3-D Umeyama may mirror a planar trajectory (a half turn about an
axis in the plane) when that fits better than every turn in the plane; the planar alignment
here never mirrors.  Robot trajectories recorded in one handedness are not affected.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, atomic_file
from hierloc.angles import wrap_angle

__all__ = ["Trajectory", "TrajectorySet", "read_results", "load_trajectories", "umeyama",
           "align", "ALIGNMENTS", "statistics", "ate", "rpe_pairs", "rpe", "tum_text",
           "kitti_text", "write_trajectory", "read_tum", "read_kitti", "FORMATS", "WHICH",
           "parse_deltas", "evaluate_trajectory", "trajectory_sections",
           "write_trajectory_figures", "evo_commands"]

FORMATS = ("tum", "kitti")
WHICH = ("estimate", "ground-truth", "odometry")
ALIGNMENTS = ("none", "se2", "sim2")
DELTA_UNITS = ("m", "f")
RESULT_COLUMNS = ("frame", "matched_frame", "heading")
#: the evo flags of each alignment
EVO_ALIGN = {"none": "", "se2": " -a", "sim2": " -as"}


@dataclass
class Trajectory:
    """Planar poses of one trajectory at the frames of a results file.

    ``xy`` (n, 2) metres; ``theta`` (n,) radians counterclockwise, or None when the
    orientation is unknown; ``frame`` (n,) rows of frames.csv; ``stamps`` (n,) the TUM
    timestamps; ``note`` what the orientation means when it is not the world heading.
    """

    name: str
    xy: np.ndarray
    theta: np.ndarray | None
    frame: np.ndarray
    stamps: np.ndarray
    note: str = ""

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def yaw(self) -> np.ndarray:
        """The orientation to write: theta, or 0 (identity) where it is unknown."""
        return np.zeros(len(self)) if self.theta is None else np.asarray(self.theta)


@dataclass
class TrajectorySet:
    """The estimate, ground truth and odometry of one results file on one dataset (each
    None when the dataset cannot give it), with what was assumed in ``notes``."""

    result: Path
    dataset: Path
    frame: np.ndarray
    stamps: np.ndarray
    stamp_kind: str                       # "t" (seconds) or "frame" (row of frames.csv)
    estimate: Trajectory | None
    ground_truth: Trajectory | None
    odometry: Trajectory | None
    heading_known: bool
    notes: list[str] = field(default_factory=list)

    def get(self, which: str) -> Trajectory:
        if which not in WHICH:
            raise HierlocError(f"--which: expected one of {', '.join(WHICH)}, got {which!r}")
        t = {"estimate": self.estimate, "ground-truth": self.ground_truth,
             "odometry": self.odometry}[which]
        if t is None:
            why = {"estimate": "no ground truth (x, y): the estimated position is the ground-"
                               "truth position of the matched training frame",
                   "ground-truth": "no ground truth (x, y columns)",
                   "odometry": "no odometry (odom_x, odom_y, odom_theta columns)"}[which]
            raise HierlocError(f"{self.dataset}: no {which} trajectory: the dataset has {why}")
        return t


# ---------------------------------------------------------------------------- reading


def read_results(path) -> dict[str, np.ndarray]:
    """The columns ``frame``, ``matched_frame`` (int) and ``heading`` (float, NaN where empty)
    of a ``hierloc localize`` results file; one message naming the file and line on a
    problem."""
    path = Path(path)
    if not path.is_file():
        raise HierlocError(f"{path}: results file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise HierlocError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    try:
        rows = [r for r in csv.reader(io.StringIO(text), strict=True) if r]
    except csv.Error as exc:
        raise HierlocError(f"{path}: malformed CSV ({exc})") from None
    if not rows:
        raise HierlocError(f"{path}: empty file (expected the results of hierloc localize)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in RESULT_COLUMNS if c not in header]
    if missing:
        raise HierlocError(f"{path}: not a hierloc localize results file: no column "
                           f"{', '.join(missing)} in the header {header}")
    if len(rows) < 2:
        raise HierlocError(f"{path}: no localized frames (only a header row)")
    col = {c: header.index(c) for c in RESULT_COLUMNS}
    n = len(rows) - 1
    frame = np.empty(n, np.int64)
    matched = np.empty(n, np.int64)
    heading = np.empty(n, np.float64)
    for i, r in enumerate(rows[1:]):
        where = f"{path}: line {i + 2}"
        if len(r) != len(header):
            raise HierlocError(f"{where} has {len(r)} fields, the header has {len(header)}")
        for name, out in (("frame", frame), ("matched_frame", matched)):
            v = r[col[name]].strip()
            if not v.isdigit():
                raise HierlocError(f"{where}: {name} must be a frame row (an integer >= 0), "
                                   f"got {v!r}")
            out[i] = int(v)
        v = r[col["heading"]].strip()
        try:
            heading[i] = float(v) if v and v.lower() != "nan" else np.nan
        except ValueError:
            raise HierlocError(f"{where}: heading is not a number: {v!r}") from None
        if np.isinf(heading[i]):
            raise HierlocError(f"{where}: heading is {v!r}")
    return {"frame": frame, "matched_frame": matched, "heading": heading}


def _check_frames(path: Path, res: dict, ds, n_rows: int) -> None:
    """The results must name frames of this dataset: rows of its frames.csv, each once, in
    order, all of one split; their matched frames rows of it too."""
    f, m = res["frame"], res["matched_frame"]
    other = "(were the results written for another dataset?)"
    bad = np.flatnonzero(f >= n_rows)
    if bad.size:
        i = int(bad[0])
        raise HierlocError(f"{path}: line {i + 2}: frame {f[i]} is not a row of "
                           f"{ds.root / 'frames.csv'} ({n_rows} frames) {other}")
    bad = np.flatnonzero(m >= n_rows)
    if bad.size:
        i = int(bad[0])
        raise HierlocError(f"{path}: line {i + 2}: matched_frame {m[i]} is not a row of "
                           f"{ds.root / 'frames.csv'} ({n_rows} frames) {other}")
    bad = np.flatnonzero(np.diff(f) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise HierlocError(f"{path}: line {i + 2}: frame {f[i]} follows frame {f[i - 1]} "
                           "(hierloc localize writes every frame once, in the order of "
                           f"frames.csv) {other}")
    splits = np.unique(ds.split[f])
    if splits.size > 1:
        raise HierlocError(f"{path}: its frames belong to the splits {', '.join(splits)} of "
                           f"{ds.root / 'frames.csv'}; hierloc localize writes the frames of "
                           f"one split {other}")


def _stamps(ds, frame: np.ndarray) -> tuple[np.ndarray, str, str]:
    if ds.t is not None:
        t = np.asarray(ds.t, np.float64)[frame]
        if t.size < 2 or np.all(np.diff(t) > 0):
            return t, "t", ""
        return (frame.astype(np.float64), "frame",
                "timestamps: the dataset's t is not strictly increasing over these frames "
                "(TUM readers need ascending times); the frame rows are written instead")
    return frame.astype(np.float64), "frame", "timestamps: the dataset has no t column; " \
                                              "the frame rows are written instead"


def load_trajectories(result, dataset, model=None) -> TrajectorySet:
    """The trajectories of the results file ``result`` on the dataset folder ``dataset``
    (module docstring).

    The estimated heading is the reported map heading turned into the world frame: with the
    map ``model`` (a path or a loaded map), through the matched training frame,
    ``heading - h_map(matched) + theta_gt(matched)``; without it through the compass
    reference, the map's first frame, here the first frame of the dataset's train split,
    ``heading + theta_gt(reference)`` (Štivec et al., Appendix A: the compass aligns every
    panorama to the heading of the first).  Without ``theta`` in the ground truth the map
    heading is kept and marked as such.
    """
    from hierloc.data import read_frames

    result = Path(result)
    ds = read_frames(dataset)
    res = read_results(result)
    n_rows = len(ds)
    _check_frames(result, res, ds, n_rows)
    frame, matched = res["frame"], res["matched_frame"]
    notes: list[str] = []
    hmap = None
    if model is not None:
        from hierloc.hmap import HierarchicalMap

        hmap = HierarchicalMap.load(model) if isinstance(model, (str, Path)) else model
        known = set(np.asarray(hmap.frames).tolist())
        bad = [i for i, v in enumerate(matched.tolist()) if v not in known]
        if bad:
            raise HierlocError(f"{result}: line {bad[0] + 2}: matched_frame {matched[bad[0]]} "
                               "is not a training frame of the map (were the results written "
                               "with another map?)")
    stamps, kind, note = _stamps(ds, frame)
    if note:
        notes.append(note)

    gt = est = odo = None
    heading_known = False
    if ds.poses is not None:
        poses = np.asarray(ds.poses, np.float64)
        heading_known = bool(np.isfinite(poses[:, 2]).all())
        gt = Trajectory("ground-truth", poses[frame, :2].copy(),
                        poses[frame, 2].copy() if heading_known else None, frame, stamps,
                        "" if heading_known else "ground truth has no theta: orientations "
                        "written as identity (only positions are meaningful)")
        h = res["heading"]
        if not np.isfinite(h).all():
            theta, how = None, "the results file has no heading for some frames"
        elif not heading_known:
            theta = wrap_angle(h)
            how = ("ground truth has no theta: the estimated heading is written in the map's "
                   "compass frame, not the world frame")
        elif hmap is not None:
            pos = {int(r): i for i, r in enumerate(np.asarray(hmap.frames).tolist())}
            k = np.array([pos[int(v)] for v in matched], np.int64)
            theta = wrap_angle(h - np.asarray(hmap.headings, np.float64)[k] + poses[matched, 2])
            how = ""
            notes.append("estimated heading: the map heading turned into the world frame "
                         "through each matched training frame (its map heading and true "
                         "heading)")
        else:
            train = np.flatnonzero(ds.split == "train")
            ref = int(train[0]) if train.size else 0
            theta = wrap_angle(h + poses[ref, 2])
            how = ""
            notes.append(f"estimated heading: the map heading plus the true heading of the "
                         f"compass reference, frame {ref} (the first training frame); give "
                         "the map (--model) to turn it through each matched frame instead")
        est = Trajectory("estimate", poses[matched, :2].copy(), theta, frame, stamps, how)
        if how:
            notes.append(how)
        notes.append("estimated position: the ground-truth position of the matched training "
                     "frame")
    else:
        notes.append("the dataset has no ground truth: only its odometry can be exported")
    if ds.odometry is not None:
        od = np.asarray(ds.odometry, np.float64)[frame]
        odo = Trajectory("odometry", od[:, :2].copy(), od[:, 2].copy(), frame, stamps)
    return TrajectorySet(result=result, dataset=Path(dataset), frame=frame, stamps=stamps,
                         stamp_kind=kind, estimate=est, ground_truth=gt, odometry=odo,
                         heading_known=heading_known, notes=notes)


# ---------------------------------------------------------------------------- files


def _r(v) -> str:
    return repr(float(v))


def tum_text(traj: Trajectory) -> str:
    """TUM lines ``timestamp tx ty tz qx qy qz qw`` (module docstring)."""
    th = wrap_angle(traj.yaw())
    qz, qw = np.sin(th / 2), np.cos(th / 2)
    lines = [f"{_r(t)} {_r(x)} {_r(y)} 0 0 0 {_r(z)} {_r(w)}"
             for t, (x, y), z, w in zip(traj.stamps, traj.xy, qz, qw, strict=True)]
    return "\n".join(lines) + "\n"


def kitti_text(traj: Trajectory) -> str:
    """KITTI lines: the 3x4 pose matrix ``[R | t]`` row by row, ``R`` a turn about z."""
    th = traj.yaw()
    c, s = np.cos(th), np.sin(th)
    lines = [f"{_r(ci)} {_r(-si)} 0 {_r(x)} {_r(si)} {_r(ci)} 0 {_r(y)} 0 0 1 0"
             for ci, si, (x, y) in zip(c, s, traj.xy, strict=True)]
    return "\n".join(lines) + "\n"


def write_trajectory(path, traj: Trajectory, fmt: str) -> Path:
    """Write ``traj`` to ``path`` in ``fmt`` (tum or kitti), atomically."""
    if fmt not in FORMATS:
        raise HierlocError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    text = tum_text(traj) if fmt == "tum" else kitti_text(traj)
    path = Path(path)
    with atomic_file(path, "w") as fh:
        fh.write(text)
    return path


def _read_matrix(path, ncol: int, what: str) -> np.ndarray:
    path = Path(path)
    rows = []
    for i, line in enumerate(path.read_text().splitlines()):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != ncol:
            raise HierlocError(f"{path}: line {i + 1} has {len(parts)} numbers, a {what} line "
                               f"has {ncol}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise HierlocError(f"{path}: line {i + 1} is not {ncol} numbers") from None
    if not rows:
        raise HierlocError(f"{path}: no poses")
    return np.array(rows, np.float64)


def read_tum(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stamps, xy, yaw)`` of a TUM file (the yaw of each quaternion about z)."""
    m = _read_matrix(path, 8, "TUM")
    qx, qy, qz, qw = m[:, 4], m[:, 5], m[:, 6], m[:, 7]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return m[:, 0], m[:, 1:3], yaw


def read_kitti(path) -> tuple[np.ndarray, np.ndarray]:
    """``(xy, yaw)`` of a KITTI file."""
    m = _read_matrix(path, 12, "KITTI")
    return m[:, [3, 7]], np.arctan2(m[:, 4], m[:, 0])


# ---------------------------------------------------------------------------- alignment


def umeyama(x, y, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R, t, c)`` with ``y_i ~ c R x_i + t`` for points ``x``, ``y`` (n, m)
    (Umeyama 1991, eq. 34-43): centroids, the covariance ``S_xy = 1/n sum (y - my)(x - mx)^T``
    and its SVD ``U D V^T``; ``R = U S V^T`` with ``S = diag(1, ..., 1, det(U) det(V))`` so
    that R is a rotation, never a reflection; ``c = trace(D S) / sigma_x^2`` (1 without
    scale); ``t = my - c R mx``."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise HierlocError(f"alignment: point sets of shapes {x.shape} and {y.shape}")
    n, m = x.shape
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    sigma_x = float((xc * xc).sum()) / n
    cov = yc.T @ xc / n
    u, d, vt = np.linalg.svd(cov)
    if n < 2 or d[0] <= 0 or np.count_nonzero(d > d[0] * 1e-12) < m - 1 or sigma_x <= 0:
        raise HierlocError("alignment: the positions do not span enough directions (all at "
                           "one point, or fewer than 2 poses); use --align none")
    s = np.ones(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[-1] = -1.0
    rot = (u * s) @ vt
    c = float((d * s).sum() / sigma_x) if with_scale else 1.0
    t = my - c * rot @ mx
    return rot, t, c


def align(est: Trajectory, ref: Trajectory, mode: str) -> tuple[Trajectory, dict]:
    """``est`` moved onto ``ref`` by the alignment ``mode`` (none, se2, sim2) of its
    positions: ``(aligned trajectory, {"mode", "rotation_deg", "translation", "scale"})``."""
    if mode not in ALIGNMENTS:
        raise HierlocError(f"--align: expected one of {', '.join(ALIGNMENTS)}, got {mode!r}")
    if mode == "none":
        rot, t, c = np.eye(2), np.zeros(2), 1.0
    else:
        rot, t, c = umeyama(est.xy, ref.xy, with_scale=mode == "sim2")
    ang = math.atan2(rot[1, 0], rot[0, 0])
    xy = c * est.xy @ rot.T + t
    theta = None if est.theta is None else wrap_angle(est.theta + ang)
    out = Trajectory(est.name, xy, theta, est.frame, est.stamps, est.note)
    return out, {"mode": mode, "rotation_deg": math.degrees(ang),
                 "translation": [float(t[0]), float(t[1])], "scale": float(c)}


# ---------------------------------------------------------------------------- metrics


def statistics(err) -> dict:
    """``n, rmse, mean, median, std, min, max, sse`` of an error array (evo's statistics;
    std is the population one); the values are None for an empty array."""
    e = np.asarray(err, np.float64)
    if e.size == 0:
        return {"n": 0, **{k: None for k in ("rmse", "mean", "median", "std", "min", "max",
                                             "sse")}}
    return {"n": int(e.size), "rmse": math.sqrt(float(np.mean(e ** 2))),
            "mean": float(np.mean(e)), "median": float(np.median(e)), "std": float(np.std(e)),
            "min": float(e.min()), "max": float(e.max()), "sse": float(np.sum(e ** 2))}


def ate(est: Trajectory, ref: Trajectory, mode: str = "sim2") -> dict:
    """Absolute trajectory error after the alignment ``mode``: ``{"alignment", "errors"
    (per frame, m), "translation_m" (statistics), "heading_errors_deg", "heading_deg"
    (statistics, None without headings on both sides), "aligned" (the trajectory)}``."""
    _same_frames(est, ref)
    al, info = align(est, ref, mode)
    d = ref.xy - al.xy
    err = np.sqrt((d * d).sum(axis=1))
    out = {"alignment": info, "errors": err, "translation_m": statistics(err),
           "heading_errors_deg": None, "heading_deg": None, "aligned": al}
    if al.theta is not None and ref.theta is not None:
        he = np.degrees(np.abs(wrap_angle(ref.theta - al.theta)))
        out["heading_errors_deg"] = he
        out["heading_deg"] = statistics(he)
    return out


def _same_frames(a: Trajectory, b: Trajectory) -> None:
    if len(a) != len(b) or not np.array_equal(a.frame, b.frame):
        raise HierlocError(f"the {a.name} and {b.name} trajectories are not of the same frames")


def _path(xy: np.ndarray) -> np.ndarray:
    d = np.diff(xy, axis=0)
    return np.sqrt((d * d).sum(axis=1))


def rpe_pairs(ref_xy, delta: float, unit: str = "m", all_pairs: bool = False,
              rel_tol: float = 0.1) -> np.ndarray:
    """(k, 2) index pairs ``(i, j)`` of the poses ``ref_xy`` (n, 2) ``delta`` apart (module
    docstring; evo's ``filter_pairs_by_path`` and ``filter_pairs_by_index``)."""
    xy = np.asarray(ref_xy, np.float64)
    n = xy.shape[0]
    if unit == "f":
        d = int(delta)
        if d != delta or d < 1:
            raise HierlocError(f"--delta: a delta in frames must be an integer >= 1, got "
                               f"{delta:g}")
        if all_pairs:
            i = np.arange(max(n - d, 0))
            return np.stack([i, i + d], axis=1)
        ids = np.arange(0, n, d)
        return np.stack([ids[:-1], ids[1:]], axis=1)
    if unit != "m":
        raise HierlocError(f"--delta-unit: expected m or f, got {unit!r}")
    if not (delta > 0 and math.isfinite(delta)):
        raise HierlocError(f"--delta: a delta in metres must be > 0, got {delta:g}")
    steps = _path(xy)
    if all_pairs:
        dist = np.concatenate([[0.0], np.cumsum(steps)])
        tol = delta * rel_tol
        pairs = []
        for lo in range(0, n - 1, 256):      # rows i of |d_j - d_i - delta| for j > i
            i = np.arange(lo, min(lo + 256, n - 1))
            a = np.abs(dist[None, :] - dist[i, None] - delta)
            a[np.arange(n)[None, :] <= i[:, None]] = np.inf
            j = np.argmin(a, axis=1)
            ok = a[np.arange(i.size), j] <= tol
            pairs.append(np.stack([i[ok], j[ok]], axis=1))
        return np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    ids = [0]
    run = 0.0
    for k, s in enumerate(steps.tolist(), start=1):   # a running sum, reset at each pose
        run += s
        if run >= delta:
            ids.append(k)
            run = 0.0
    ids = np.asarray(ids, np.int64)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def rpe(est: Trajectory, ref: Trajectory, delta: float, unit: str = "m", *,
        all_pairs: bool = False, rel_tol: float = 0.1) -> dict:
    """Relative pose error of ``est`` (already aligned) against ``ref`` over pairs ``delta``
    apart along ``ref`` (module docstring): ``{"delta", "unit", "pairs", "relation",
    "translation_m", "rotation_deg"}`` (or ``"point_distance_m"`` when either side lacks
    headings), the per-pair errors under ``"errors"`` (and ``"rotation_errors_deg"``) and
    the second frame of every pair under ``"pair_end"``."""
    _same_frames(est, ref)
    pairs = rpe_pairs(ref.xy, delta, unit, all_pairs, rel_tol)
    i, j = pairs[:, 0], pairs[:, 1]
    out = {"delta": float(delta), "unit": unit, "all_pairs": bool(all_pairs),
           "pairs": int(pairs.shape[0]), "pair_end": j}
    if est.theta is None or ref.theta is None:
        dq = ref.xy[j] - ref.xy[i]
        dp = est.xy[j] - est.xy[i]
        err = np.abs(np.sqrt((dq * dq).sum(axis=1)) - np.sqrt((dp * dp).sum(axis=1)))
        out.update(relation="point_distance", errors=err, point_distance_m=statistics(err))
        return out

    def rel(tr):                             # t(T_i^-1 T_j) = R_i^T (p_j - p_i)
        d = tr.xy[j] - tr.xy[i]
        c, s = np.cos(tr.theta[i]), np.sin(tr.theta[i])
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    dt = rel(est) - rel(ref)                 # |t(E)| = |R_Q^T (t_P - t_Q)| = |t_P - t_Q|
    terr = np.sqrt((dt * dt).sum(axis=1))
    rerr = np.degrees(np.abs(wrap_angle((est.theta[j] - est.theta[i]) - (ref.theta[j] -
                                                                    ref.theta[i]))))
    out.update(relation="trans_part", errors=terr, rotation_errors_deg=rerr,
               translation_m=statistics(terr), rotation_deg=statistics(rerr))
    return out


def parse_deltas(text, unit: str) -> tuple[float, ...]:
    """``"1,2,5"`` -> (1.0, 2.0, 5.0): positive, distinct; integers for frames."""
    if unit not in DELTA_UNITS:
        raise HierlocError(f"--delta-unit: expected m or f, got {unit!r}")
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise HierlocError(f"--delta: expected comma-separated numbers such as 1,2,5, got "
                           f"{text!r}") from None
    if not vals:
        raise HierlocError("--delta: the list is empty")
    for v in vals:
        if not (math.isfinite(v) and v > 0):
            raise HierlocError(f"--delta: every delta must be > 0, got {v:g}")
        if unit == "f" and v != int(v):
            raise HierlocError(f"--delta: a delta in frames must be an integer, got {v:g}")
    if len(set(vals)) != len(vals):
        raise HierlocError(f"--delta: repeated delta in {text!r}")
    return tuple(sorted(vals))


# ---------------------------------------------------------------------------- evaluation


def evo_commands(rep: dict, names=None) -> list[str]:
    """The shell lines that export our files and give the same numbers with evo."""
    p = rep["params"]
    names = names or {"estimate": "est.tum", "ground-truth": "gt.tum", "odometry": "odom.tum"}
    model = f" --model {p['model']}" if p.get("model") else ""
    lines = [f"hierloc export-trajectory {p['result']} {p['dataset']} --format tum "
             f"--which {w} -o {names[w]}{model if w == 'estimate' else ''}"
             for w in rep["trajectories"]]
    fl = EVO_ALIGN[p["align"]]
    for w, r in rep["results"].items():
        lines.append(f"evo_ape tum {names['ground-truth']} {names[w]}{fl} -r trans_part")
        if r["ate"]["heading_deg"] is not None:
            lines.append(f"evo_ape tum {names['ground-truth']} {names[w]}{fl} -r angle_deg")
        for d in r["rpe"]:
            base = (f"evo_rpe tum {names['ground-truth']} {names[w]}{fl} --delta "
                    f"{d['delta']:g} --delta_unit {p['delta_unit']} --pairs_from_reference"
                    f"{' --all_pairs' if p['all_pairs'] else ''}")
            if d["relation"] == "trans_part":
                lines += [f"{base} -r trans_part", f"{base} -r angle_deg"]
            else:
                lines.append(f"{base} -r point_distance")
    return lines


def evaluate_trajectory(result, dataset, *, align_mode: str = "sim2", deltas=(1.0, 2.0, 5.0),
                        delta_unit: str = "m", all_pairs: bool = False, model=None) -> dict:
    """ATE and RPE of the estimate of ``result`` (and of the dataset's odometry) against the
    dataset's ground truth (module docstring).  The report: ``params``, ``frames``,
    ``heading_known``, ``notes``, per trajectory ``results[name]`` = ``{"ate", "rpe" (one
    per delta), "ate_by_alignment" (translation RMSE under none / se2 / sim2)}``, the
    per-frame ``series`` drawn in the figure, and ``evo`` (the equivalent command lines)."""
    if align_mode not in ALIGNMENTS:
        raise HierlocError(f"--align: expected one of {', '.join(ALIGNMENTS)}, got "
                           f"{align_mode!r}")
    if delta_unit not in DELTA_UNITS:
        raise HierlocError(f"--delta-unit: expected m or f, got {delta_unit!r}")
    deltas = parse_deltas(",".join(f"{float(d)!r}" for d in deltas), delta_unit)
    ts = load_trajectories(result, dataset, model)
    if ts.ground_truth is None:
        raise HierlocError(f"{ts.dataset}: the dataset has no ground truth (x, y columns): "
                           "a trajectory needs it to be evaluated against")
    gt = ts.ground_truth
    along = np.concatenate([[0.0], np.cumsum(_path(gt.xy))])
    rep = {
        "kind": "trajectory",
        "params": {"result": str(result), "dataset": str(dataset), "align": align_mode,
                   "deltas": list(deltas), "delta_unit": delta_unit,
                   "all_pairs": bool(all_pairs), "rel_delta_tol": 0.1,
                   "model": None if model is None or not isinstance(model, (str, Path))
                   else str(model)},
        "frames": len(gt), "timestamps": ts.stamp_kind, "heading_known": ts.heading_known,
        "path_length_m": float(along[-1]), "notes": list(ts.notes),
        "trajectories": ["estimate", "ground-truth"] + (
            ["odometry"] if ts.odometry is not None else []),
        "results": {}, "series": {"along_m": along, "gt_xy": gt.xy},
    }
    if not ts.heading_known:
        rep["notes"].append("heading: not measured (ground truth has no theta); the RPE is "
                            "the point-distance relation")
    for name, tr in (("estimate", ts.estimate), ("odometry", ts.odometry)):
        if tr is None:
            continue
        by = {}
        for mode in ALIGNMENTS:
            try:
                by[mode] = ate(tr, gt, mode)["translation_m"]["rmse"]
            except HierlocError:
                by[mode] = None
        a = ate(tr, gt, align_mode)
        al = a.pop("aligned")
        rp = []
        for d in deltas:
            r = rpe(al, gt, d, delta_unit, all_pairs=all_pairs)
            rep["series"][f"rpe_{name}_{d:g}"] = r.pop("errors")
            rep["series"][f"rpe_end_{name}_{d:g}"] = r.pop("pair_end")
            r.pop("rotation_errors_deg", None)
            rp.append(r)
        rep["series"][f"ate_{name}"] = a.pop("errors")
        he = a.pop("heading_errors_deg")
        if he is not None:
            rep["series"][f"heading_{name}"] = he
        rep["series"][f"xy_{name}"] = al.xy
        rep["results"][name] = {"ate": a, "rpe": rp, "ate_by_alignment": by}
    rep["evo"] = evo_commands(rep)
    from hierloc.evaluate.common import jsonable

    return jsonable(rep)


def _f(v, digits=3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def trajectory_sections(rep: dict) -> list:
    """The sections of report.md / report.html."""
    from hierloc.evaluate.report import Section

    p = rep["params"]
    how = {"none": "no alignment", "se2": "a rigid (SE(2) Umeyama) alignment",
           "sim2": "a similarity (Sim(2) Umeyama) alignment"}[p["align"]]
    secs = [Section("Trajectory", [
        f"{rep['frames']} frames of `{p['result']}` on `{p['dataset']}`, ground-truth path "
        f"{rep['path_length_m']:.1f} m; absolute trajectory error (ATE) after {how}, "
        f"relative pose error (RPE) over {', '.join(f'{d:g}' for d in p['deltas'])} "
        f"{'m' if p['delta_unit'] == 'm' else 'frames'} along the ground truth "
        f"({'all pairs' if p['all_pairs'] else 'consecutive pairs'}), as evo computes them.",
        "\n".join(f"- {n}" for n in rep["notes"])])]
    rows = []
    for name, r in rep["results"].items():
        s = r["ate"]["translation_m"]
        h = r["ate"]["heading_deg"]
        rows.append([name, _f(s["rmse"]), _f(s["mean"]), _f(s["median"]), _f(s["std"]),
                     _f(s["min"]), _f(s["max"]),
                     _f(h["rmse"], 2) if h else "not measured",
                     f"{r['ate']['alignment']['scale']:.4f}"])
    secs.append(Section("Absolute trajectory error (m)", [
        "Translation error after alignment (evo_ape -r trans_part); heading: RMSE of the "
        "heading error in degrees (evo_ape -r angle_deg)."],
        (["trajectory", "RMSE", "mean", "median", "std", "min", "max", "heading RMSE (deg)",
          "scale"], rows)))
    rows = [[name] + [_f(r["ate_by_alignment"][m]) for m in ALIGNMENTS]
            for name, r in rep["results"].items()]
    secs.append(Section("ATE RMSE (m) by alignment", [], (["trajectory", *ALIGNMENTS], rows)))
    rows = []
    for name, r in rep["results"].items():
        for d in r["rpe"]:
            if d["relation"] == "trans_part":
                t, ro = d["translation_m"], d["rotation_deg"]
                rows.append([name, f"{d['delta']:g}", d["pairs"], _f(t["rmse"]),
                             _f(t["median"]), _f(t["max"]), _f(ro["rmse"], 2),
                             _f(ro["median"], 2)])
            else:
                t = d["point_distance_m"]
                rows.append([name, f"{d['delta']:g}", d["pairs"], _f(t["rmse"]),
                             _f(t["median"]), _f(t["max"]), "not measured", "not measured"])
    unit = "m" if p["delta_unit"] == "m" else "frames"
    secs.append(Section("Relative pose error", [
        "Translation part in metres (evo_rpe -r trans_part; -r point_distance for a "
        "position-only ground truth) and rotation angle in degrees (-r angle_deg); a delta "
        "without pairs (a path shorter than it) has none."],
        (["trajectory", f"delta ({unit})", "pairs", "trans RMSE", "trans median", "trans max",
          "rot RMSE (deg)", "rot median (deg)"], rows),
        figures=[("trajectory.png", "Trajectories after alignment over the ground truth, "
                  "the translation error along the path, and the RPE per delta")]))
    secs.append(Section("Same numbers with evo", [
        "The files these commands write, read by evo, give the RMSE of the tables above "
        "(evo prints every statistic)."], (["command"], [[c] for c in rep["evo"]])))
    return secs


def plot_trajectory(rep: dict):
    """The figure: aligned trajectories over the ground truth, the ATE along the ground-truth
    path, and the RPE translation RMSE per delta."""
    import matplotlib.pyplot as plt

    import hierloc.plots  # noqa: F401  (selects the Agg backend)

    s = rep["series"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    ax = axes[0]
    gt = np.asarray(s["gt_xy"])
    ax.plot(gt[:, 0], gt[:, 1], "-", color="k", lw=1.2, label="ground truth")
    styles = {"estimate": dict(ls="none", marker=".", ms=3, color="tab:blue"),
              "odometry": dict(ls="-", lw=1.0, color="tab:orange")}
    for name in rep["results"]:
        xy = np.asarray(s[f"xy_{name}"])
        ax.plot(xy[:, 0], xy[:, 1], label=f"{name} ({rep['params']['align']})",
                **styles[name])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("trajectories after alignment")
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    for name in rep["results"]:
        ax.plot(s["along_m"], s[f"ate_{name}"], label=name, color=styles[name]["color"],
                lw=0.8)
    ax.set_xlabel("distance along the ground-truth path (m)")
    ax.set_ylabel("translation error (m)")
    ax.set_title("ATE along the path")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    d = rep["params"]["deltas"]
    for name, r in rep["results"].items():
        key = "translation_m" if r["rpe"][0]["relation"] == "trans_part" else "point_distance_m"
        ax.plot(d, [x[key]["rmse"] if x[key]["rmse"] is not None else np.nan for x in r["rpe"]],
                "o-", label=f"{name} RMSE", color=styles[name]["color"])
        ax.plot(d, [x[key]["median"] if x[key]["median"] is not None else np.nan
                    for x in r["rpe"]], "s--", label=f"{name} median",
                color=styles[name]["color"], alpha=0.6)
    ax.set_xlabel(f"delta ({'m' if rep['params']['delta_unit'] == 'm' else 'frames'})")
    ax.set_ylabel("relative translation error (m)")
    ax.set_title("RPE per delta")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def write_trajectory_figures(rep: dict, out_dir) -> dict:
    """Write trajectory.png into ``out_dir``; the report keeps the plotted numbers under
    ``plotted`` and the series become plain lists."""
    from hierloc.evaluate.common import figure_data, jsonable
    from hierloc.plots import save_figure

    fig = plot_trajectory(rep)
    rep["plotted"] = {"trajectory.png": figure_data(fig)}
    save_figure(fig, Path(out_dir) / "trajectory.png")
    rep["figures"] = {"trajectory.png": "trajectory.png"}
    rep["plotted"] = jsonable(rep["plotted"])
    return rep["figures"]
