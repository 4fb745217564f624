"""Robot paths, drifting odometry and complete simulated runs.

Imitates the data of Štivec et al. Sec. 3: a training run along a route with loops that
revisit places (office: three loops around the table, ~400 frames; outdoor ~70 m;
campus ~170 m) and a separate test run (Štivec et al. Sec. 3.2 localizes test images
taken on the same path but not in the training set), plus the kidnapped-robot
setting of Sec. 3.2 and Jogan et al. Sec. 4 (the robot put at an arbitrary position).

The test run is a different wander of the same route: a smooth lateral offset of
0.05-0.2 m, a different sampling step and phase, and a different heading wander
(the robot's heading is not always along its motion, so the visual compass has
work to do).  A world with its own ``test_route`` (the generated families) is tested
along that route instead.  Three captures: ``dense`` (frames every ``World.spacing``),
``sparse`` (every 1 m along the same routes, the setting of a map from few images) and
``tour`` (a few panoramas per region at random positions and headings in no order,
like a 360-camera house tour; no odometry).  Odometry integrates the true increments
with noise proportional to distance and turn, plus a small per-run systematic bias, so
it drifts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.angles import wrap_angle
from hierloc.sim.catalog import get_world
from hierloc.sim.render import (
    Catadioptric,
    render_batch,
    render_catadioptric_batch,
    render_equirectangular_batch,
)
from hierloc.sim.world import World

__all__ = ["CAMERAS", "CAPTURES", "OdometryNoise", "PathParams", "SimRun", "cut_and_shuffle",
           "simulate", "route_poses", "tour_positions", "dead_reckon", "wrap_angle"]


@dataclass(frozen=True)
class OdometryNoise:
    """Dead-reckoning noise model.

    dist: std of the translation error per metre travelled (fraction), default 0.02.
    turn: std of the heading error per radian turned, default 0.02.
    drift: std of the heading error per metre travelled (rad/m), default 0.004.
    bias: std of a per-run systematic scale error (fraction) and heading bias
        (rad/m, ``bias / 10``) drawn once per run, default 0.01.
    """

    dist: float = 0.02
    turn: float = 0.02
    drift: float = 0.004
    bias: float = 0.01

    def __post_init__(self):
        for k in ("dist", "turn", "drift", "bias"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise HierlocError(f"OdometryNoise.{k} must be >= 0, got {v}")


@dataclass(frozen=True)
class PathParams:
    """How training and test runs wander along a world's route.

    offset_min, offset_max: range of the test run's smooth lateral offset (m), default
        0.05..0.2.
    offset_wavelength: wavelength of the offset's variation along the route (m), default 8.
    wander_wavelengths: range of the heading wander's wavelengths (m), default 3..15.
    heading_wander: amplitude of the heading wander (degrees); None -> the world's value.
    speed: driving speed (m/s) for the time stamps, default 0.3.
    min_piece: minimal number of frames of a test piece between kidnaps, default 8.
    """

    offset_min: float = 0.05
    offset_max: float = 0.2
    offset_wavelength: float = 8.0
    wander_wavelengths: tuple[float, float] = (3.0, 15.0)
    heading_wander: float | None = None
    speed: float = 0.3
    min_piece: int = 8

    def __post_init__(self):
        if not (0 <= self.offset_min <= self.offset_max < 2.0):
            raise HierlocError(
                f"PathParams needs 0 <= offset_min <= offset_max < 2, got "
                f"{self.offset_min}, {self.offset_max}")
        a, b = self.wander_wavelengths
        if not (0 < a <= b):
            raise HierlocError(f"PathParams.wander_wavelengths must be 0 < a <= b, got {(a, b)}")
        if self.heading_wander is not None and not (0 <= self.heading_wander <= 180):
            raise HierlocError(f"PathParams.heading_wander must be in [0, 180] degrees, "
                               f"got {self.heading_wander}")
        if not (self.speed > 0 and self.offset_wavelength > 0):
            raise HierlocError("PathParams.speed and offset_wavelength must be > 0")
        if not (isinstance(self.min_piece, (int, np.integer)) and self.min_piece >= 1):
            raise HierlocError(f"PathParams.min_piece must be an int >= 1, got {self.min_piece}")


def _arclength(route: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(route, axis=0).T))]


def _smooth_wander(s: np.ndarray, rng, amp: float, wl: tuple[float, float]) -> np.ndarray:
    """A smooth random function of arc length in about [-amp, amp]."""
    out = np.zeros_like(s)
    k = 5
    for _ in range(k):
        lam = rng.uniform(*wl)
        out += rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    m = np.max(np.abs(out)) if len(out) else 1.0
    return amp * out / max(m, 1e-9)


def _lap_route(route: np.ndarray, laps: int) -> np.ndarray:
    """``route`` driven ``laps`` times: the waypoints repeated, each lap joined to the next
    by the straight step from the route's end back to its start (a closed route repeats
    without its duplicated first point)."""
    if np.hypot(*(route[-1] - route[0])) <= 1e-9:
        return np.vstack([route] + [route[1:]] * (laps - 1))
    return np.vstack([route] * laps)


def route_poses(world: World, spacing: float | None = None, n: int | None = None, *,
                phase: float = 0.0, offset=None, heading_amp: float = 0.0,
                rng=None, params: PathParams | None = None,
                which: str = "train", laps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Sample poses along ``world.route`` (``which="test"``: along ``world.test_route``).

    Every ``spacing`` metres from ``phase`` (or ``n`` evenly spaced samples), optionally
    shifted laterally by ``offset(s)`` metres (a callable of arc length; left positive)
    and with heading = direction of motion + a smooth random wander of ``heading_amp``
    radians.  ``laps`` > 1 drives the route that many times in a row (:func:`_lap_route`),
    as a robot that repeats its round.  Returns (poses (n, 3), arc length (n,)).
    """
    if which not in ("train", "test"):
        raise HierlocError(f"route_poses: which must be 'train' or 'test', got {which!r}")
    route = world.route if which == "train" else world.test_route
    closed = world.closed_route if which == "train" else False
    if route is None:
        key = "route" if which == "train" else "test_route"
        raise HierlocError(f"world {world.name!r} has no {key}; pass {key}=... to World")
    if not (isinstance(laps, (int, np.integer)) and laps >= 1):
        raise HierlocError(f"route_poses: laps must be an int >= 1, got {laps!r}")
    if laps > 1:
        route = _lap_route(route, int(laps))
    params = params or PathParams()
    rng = as_generator(rng)
    s_r = _arclength(route)
    L = s_r[-1]
    if n is not None:
        if n < 2:
            raise HierlocError(f"need at least 2 samples, got n={n}")
        s = np.linspace(0, L, int(n), endpoint=not closed) + phase
        s = np.clip(s, 0, L)
    else:
        if not spacing or spacing <= 0:
            raise HierlocError(f"spacing must be > 0, got {spacing}")
        s = np.arange(phase, L, spacing)
    x = np.interp(s, s_r, route[:, 0])
    y = np.interp(s, s_r, route[:, 1])
    # tangent from a centred finite difference on the route itself
    ds = 0.05
    x1, y1 = np.interp(s + ds, s_r, route[:, 0]), np.interp(s + ds, s_r, route[:, 1])
    x0, y0 = np.interp(s - ds, s_r, route[:, 0]), np.interp(s - ds, s_r, route[:, 1])
    tx, ty = x1 - x0, y1 - y0
    nrm = np.hypot(tx, ty)
    nrm[nrm == 0] = 1.0
    tx, ty = tx / nrm, ty / nrm
    if offset is not None:
        o = offset(s)
        x, y = x - ty * o, y + tx * o
    heading = np.arctan2(ty, tx)
    if heading_amp > 0:
        heading = heading + _smooth_wander(s, rng, heading_amp, params.wander_wavelengths)
    return np.c_[x, y, wrap_angle(heading)], s


def dead_reckon(poses: np.ndarray, rng, noise: OdometryNoise | None = None,
                breaks=None) -> np.ndarray:
    """Integrate noisy odometry increments of a true pose sequence (n, 3).

    The increment into frame ``i`` is the true motion in the robot's frame plus noise;
    at indices in ``breaks`` (teleports) the odometry sees nothing (zero increment).
    The estimate starts at the first true pose.
    """
    noise = noise or OdometryNoise()
    rng = as_generator(rng)
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    out = np.empty((n, 3))
    if n == 0:
        return out
    out[0] = poses[0]
    brk = np.zeros(n, bool)
    if breaks is not None:
        brk[np.asarray(breaks, dtype=int)] = True
    scale = 1.0 + rng.normal(0, noise.bias)
    hbias = rng.normal(0, noise.bias / 10)
    d = np.diff(poses[:, :2], axis=0)
    th0 = poses[:-1, 2]
    c, s = np.cos(th0), np.sin(th0)
    fwd = c * d[:, 0] + s * d[:, 1]           # motion in the robot frame
    lat = -s * d[:, 0] + c * d[:, 1]
    dth = wrap_angle(np.diff(poses[:, 2]))
    dist = np.hypot(fwd, lat)
    fwd_n = scale * fwd + rng.normal(0, 1, n - 1) * noise.dist * dist
    lat_n = scale * lat + rng.normal(0, 1, n - 1) * noise.dist * dist
    dth_n = (dth + hbias * dist
             + rng.normal(0, 1, n - 1) * (noise.turn * np.abs(dth) + noise.drift * dist))
    zero = brk[1:]
    fwd_n[zero] = lat_n[zero] = dth_n[zero] = 0.0
    th = out[0, 2] + np.r_[0.0, np.cumsum(dth_n)]
    ths = th[:-1]
    gx = np.cos(ths) * fwd_n - np.sin(ths) * lat_n
    gy = np.sin(ths) * fwd_n + np.cos(ths) * lat_n
    out[:, 0] = out[0, 0] + np.r_[0.0, np.cumsum(gx)]
    out[:, 1] = out[0, 1] + np.r_[0.0, np.cumsum(gy)]
    out[:, 2] = wrap_angle(th)
    return out


@dataclass
class SimRun:
    """A simulated run: training rows first, then test rows.

    images: (n, H, W) float32 in [0, 1] (raw mirror images if catadioptric);
    panoramas: the directly rendered panoramas (same as images unless catadioptric);
    poses: true (n, 3) x, y, theta; odometry: (n, 3) dead reckoning (train and test each
    start at their first true pose; None for a tour); split: "train"/"test"; kidnapped:
    True at the first frame after each teleport; t: time stamps (s; None for a tour);
    regions: region name per frame ("" if the world has none); route_s: arc length (m)
    along the route each frame was sampled from (the training route for training frames;
    for test frames the world's test route if it has one, else the training route, from
    which the test run is offset laterally; None for a tour); meta: what ``write`` puts
    into dataset.json; files: other files ``write`` puts into the folder, name -> text (the
    ``calib_results.txt`` of an ``ocamcalib`` run).
    """

    images: np.ndarray
    poses: np.ndarray
    odometry: np.ndarray | None
    split: np.ndarray
    kidnapped: np.ndarray
    t: np.ndarray | None
    world: str
    meta: dict = field(default_factory=dict)
    regions: np.ndarray | None = None
    panoramas: np.ndarray | None = None
    route_s: np.ndarray | None = None
    files: dict[str, str] | None = None

    def __len__(self) -> int:
        return len(self.images)

    @property
    def train(self) -> np.ndarray:
        return self.split == "train"

    @property
    def test(self) -> np.ndarray:
        return self.split == "test"

    def select(self, which) -> SimRun:
        """A new run with the rows picked by a boolean mask, index array or split name."""
        if isinstance(which, str):
            if which not in ("train", "test"):
                raise HierlocError(f"select: split must be 'train' or 'test', got {which!r}")
            which = self.split == which
        idx = np.arange(len(self))[np.asarray(which)]

        def pick(a):
            return None if a is None else np.asarray(a)[idx]

        return SimRun(images=self.images[idx], poses=self.poses[idx],
                      odometry=pick(self.odometry), split=self.split[idx],
                      kidnapped=self.kidnapped[idx], t=pick(self.t), world=self.world,
                      meta=dict(self.meta), regions=pick(self.regions),
                      panoramas=pick(self.panoramas), route_s=pick(self.route_s),
                      files=None if self.files is None else dict(self.files))

    def write(self, out_dir: str | Path, image_format: str = "png", bits: int = 8) -> Path:
        """Write the run as a dataset folder (DATASET.md) via ``hierloc.data.write_dataset``.

        Extra columns: ``kidnapped`` (0/1), ``route_s`` (unless a tour) and, if the world
        has regions, ``region``.  A tour has no odometry and no time columns.  ``files`` go
        into the folder too, which appears only when all of it is written.
        """
        from hierloc.data import write_dataset

        extra = {"kidnapped": [int(k) for k in self.kidnapped]}
        if self.route_s is not None:
            extra["route_s"] = [round(float(v), 4) for v in self.route_s]
        if self.regions is not None and any(self.regions):
            extra["region"] = [str(r) for r in self.regions]
        kw = dict(poses=self.poses, odometry=self.odometry, split=list(self.split), t=self.t,
                  extra_columns=extra, meta=self.meta, image_format=image_format, bits=bits)
        if not self.files:
            return write_dataset(out_dir, self.images, **kw)
        import os

        from hierloc._util import atomic_dir

        out = Path(out_dir)
        kw["meta"] = {"name": out.name, **self.meta}
        with atomic_dir(out, "dataset") as tmp:
            inner = write_dataset(tmp / "dataset", self.images, **kw)
            for name, text in self.files.items():
                if Path(name).name != name:
                    raise HierlocError(f"SimRun.files: {name!r} is not a plain file name")
                (inner / name).write_text(text, encoding="utf-8")
            for p in inner.iterdir():
                os.replace(p, tmp / p.name)
            inner.rmdir()
        return out


def cut_and_shuffle(n: int, k: int, rng, xy: np.ndarray, min_piece: int,
                    min_jump: float = 1.0, tries: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Cut ``range(n)`` into ``k + 1`` pieces of >= ``min_piece`` frames and shuffle them so
    that no cut joins consecutive pieces: each cut is a real teleport.  Among ``tries`` draws
    keep the first whose every jump (between positions ``xy[:, :2]``) is >= ``min_jump`` m,
    else the one with the largest smallest jump.

    Returns (order (n,), teleport (n,) bool, True at the first frame after each cut).
    """
    if k == 0:
        return np.arange(n), np.zeros(n, bool)
    if n < (k + 1) * min_piece:
        raise HierlocError(
            f"kidnaps={k} needs at least {(k + 1) * min_piece} test frames, got {n}")
    xy = np.asarray(xy)[:, :2]
    best, best_jump = None, -1.0
    for _ in range(tries):
        free = n - (k + 1) * min_piece
        cuts = np.sort(rng.integers(0, free + 1, size=k)) + min_piece * np.arange(1, k + 1)
        bounds = np.r_[0, cuts, n]
        pieces = [np.arange(bounds[i], bounds[i + 1]) for i in range(k + 1)]
        perm = rng.permutation(k + 1)
        if any(perm[i + 1] == perm[i] + 1 for i in range(k)):
            continue
        order = np.concatenate([pieces[p] for p in perm])
        starts = np.cumsum([0] + [len(pieces[p]) for p in perm])[1:-1]
        jumps = np.hypot(*(xy[order[starts]] - xy[order[starts - 1]]).T)
        if jumps.min() > best_jump:
            best, best_jump = (order, starts), jumps.min()
        if best_jump >= min_jump:
            break
    if best is None:
        raise HierlocError(f"could not shuffle {k + 1} pieces of the run without joining "
                           "consecutive ones")
    order, starts = best
    flags = np.zeros(n, bool)
    flags[starts] = True
    return order, flags


CAPTURES = ("dense", "sparse", "tour")
SPARSE_SPACING = 1.0  # training frame spacing (m) of capture="sparse"
CAMERAS = ("panoramic", "catadioptric", "equirectangular", "ocamcalib")
OCAMCALIB_FILE = "calib_results.txt"


def _camera(camera: str, catadioptric) -> tuple[str, Catadioptric | None]:
    """The camera kind and mirror geometry of ``simulate(camera=..., catadioptric=...)``."""
    if camera not in CAMERAS:
        raise HierlocError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
    if not (isinstance(catadioptric, Catadioptric) or catadioptric in (True, False, None)):
        raise HierlocError(f"catadioptric must be True, False or a Catadioptric, got "
                           f"{type(catadioptric).__name__}")
    if catadioptric:
        if camera == "equirectangular":
            raise HierlocError("catadioptric and camera='equirectangular' exclude each other")
        if camera == "panoramic":
            camera = "catadioptric"
    if camera in ("catadioptric", "ocamcalib"):
        return camera, catadioptric if isinstance(catadioptric, Catadioptric) else Catadioptric()
    return camera, None


def _render(world: World, poses: np.ndarray, size, camera, rng_noise, meta: dict):
    """Panoramas of ``poses`` and the images of ``camera = (kind, Catadioptric or None)``:
    the same panoramas, raw mirror images (``catadioptric``: their circular calibration;
    ``ocamcalib``: the equivalent OCamCalib file, :meth:`Catadioptric.ocamcalib_model`) or
    2:1 equirectangular images twice the panorama's width wide; fills ``meta`` and returns
    (images, panoramas, files)."""
    kind, cata = camera
    pano = render_batch(world, poses, size, rng=rng_noise)
    images, files = pano, None
    band = [float(world.camera.elev_bottom), float(world.camera.elev_top)]
    if kind in ("catadioptric", "ocamcalib"):
        images = render_catadioptric_batch(world, poses, cata, rng=rng_noise)
        meta["projection"] = kind
        if kind == "catadioptric":
            meta["calibration"] = cata.to_dict()
        else:
            model = cata.ocamcalib_model(world.camera)
            meta["calibration"] = {"file": OCAMCALIB_FILE,
                                   "azimuth_zero": float(cata.azimuth_zero)}
            meta["elevation"] = band
            files = {OCAMCALIB_FILE: model.to_text()}
    elif kind == "equirectangular":
        images = render_equirectangular_batch(world, poses, 2 * int(size[1]), rng=rng_noise)
        meta["projection"] = "equirectangular"
        meta["elevation"] = band
    return images, pano, files


def _base_meta(world: World, seed, size, capture: str) -> dict:
    return {"name": world.name, "world": world.name, "seed": seed if isinstance(seed, int)
            else None, "units": "m", "projection": "panoramic",
            "size": [int(size[0]), int(size[1])], "capture": capture,
            "family": world.family, "world_number": world.world_number}


def _allocate(weights: np.ndarray, total: int) -> np.ndarray:
    """Split ``total`` into integers proportional to ``weights`` (largest remainders)."""
    w = np.asarray(weights, float)
    q = total * w / w.sum()
    out = np.floor(q).astype(int)
    rest = total - out.sum()
    out[np.argsort(-(q - out), kind="stable")[:rest]] += 1
    return out


def tour_positions(world: World, rng, n_train: int | None = None,
                   n_test: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions of a panorama tour of ``world``: a few per region, in no order.

    Each region (``World.regions``; without regions, cells of ``50 * spacing`` m over the
    route) that the training route passes gets ``clip(round(k / 50), 1, 4)`` training
    positions, k being the number of dense training frames in it, and half as many
    (at least 1) test positions; ``n_train`` / ``n_test`` instead fix the totals, split
    over the regions in the same proportions.  Positions are uniform in the region, at
    least 0.4 m from every surface, within ``12 * spacing`` m of the training route (so
    they are in the part of the world the robot can reach) and ``6 * spacing`` m from
    each other.  Returns (train xy (a, 2), test xy (b, 2)), each randomly permuted.
    """
    rng = as_generator(rng)
    sp = world.spacing
    pts = route_poses(world, sp)[0][:, :2]
    if world.regions:
        labels = world.region_of(pts)
        boxes = dict(world.regions)
    else:
        cell = 50 * sp
        ij = np.floor(pts / cell).astype(int)
        labels = np.array([f"{i},{j}" for i, j in ij])
        boxes = {f"{i},{j}": (i * cell, j * cell, (i + 1) * cell, (j + 1) * cell)
                 for i, j in set(map(tuple, ij))}
    names = [k for k in boxes if np.any(labels == k)]
    counts = np.array([np.sum(labels == k) for k in names])
    n_tr = np.clip(np.round(counts / 50), 1, 4).astype(int)
    n_te = np.maximum(1, (n_tr + 1) // 2)
    if n_train is not None:
        n_tr = _allocate(n_tr, int(n_train))
    if n_test is not None:
        n_te = _allocate(n_te, int(n_test))
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    reach, sep = 12 * sp, 6 * sp
    chosen: list = []
    out_tr, out_te = [], []
    for k, a, b in zip(names, n_tr, n_te, strict=True):
        x0, y0, x1, y1 = boxes[k]
        cand = rng.uniform((x0, y0), (x1, y1), size=(3000, 2))
        if world.regions:
            cand = cand[world.region_of(cand) == k]
        cand = cand[tree.query(cand)[0] <= reach]
        cand = cand[world.clearance(cand) >= 0.4] if len(cand) else cand
        picked = []
        for c in cand:
            if len(picked) == a + b:
                break
            if all(np.hypot(*(c - q)) >= sep for q in chosen):
                picked.append(c)
                chosen.append(c)
        out_tr += picked[:a]
        out_te += picked[a:]
    if not out_tr or not out_te:
        raise HierlocError(f"world {world.name!r}: found no free positions for a tour")
    tr = np.asarray(out_tr)[rng.permutation(len(out_tr))]
    te = np.asarray(out_te)[rng.permutation(len(out_te))]
    return tr, te


def _simulate_tour(world: World, seed, size, camera, n_test, n_train, noise) -> SimRun:
    """A panorama tour: random positions and headings per region, no odometry, no order."""
    rng = as_generator(seed)
    g_pos, g_head, g_img = rng.spawn(3)
    tr, te = tour_positions(world, g_pos, n_train, n_test)
    xy = np.vstack([tr, te])
    poses = np.c_[xy, wrap_angle(g_head.uniform(-np.pi, np.pi, len(xy)))]
    meta = _base_meta(world, seed, size, "tour")
    meta.update({"n_train": int(len(tr)), "n_test": int(len(te)), "kidnaps": 0,
                 "path_length_train": None,
                 "camera": {"height": world.camera.height, "elev_top": world.camera.elev_top,
                            "elev_bottom": world.camera.elev_bottom},
                 "spacing_train": None, "spacing_test": None, "heading_wander_deg": None,
                 "simulator": "hierloc.sim"})
    images, pano, files = _render(world, poses, size, camera, g_img if noise else None, meta)
    regions = world.region_of(xy) if world.regions else np.full(len(xy), "")
    n = len(xy)
    return SimRun(images=images, poses=poses, odometry=None,
                  split=np.array(["train"] * len(tr) + ["test"] * len(te)),
                  kidnapped=np.zeros(n, bool), t=None, world=world.name, meta=meta,
                  regions=regions, panoramas=pano, route_s=None, files=files)


LAP_OFFSET = 0.1   # m: the largest lateral offset of one lap of a several-lap run


def _lap_offsets(world: World, laps: int, rng):
    """Lateral offset (m, a callable of the arc length of the lapped route) of a
    several-lap run: on every lap a smooth random wander of amplitude ``LAP_OFFSET`` (five
    sines of wavelengths 4-20 m), continuous across the joins between laps."""
    L = float(_arclength(world.route)[-1]) if world.route is not None else 1.0
    s = np.linspace(0.0, L * laps, max(2, int(L * laps / 0.05)))
    wander = _smooth_wander(s, rng, LAP_OFFSET, (4.0, 20.0))

    def offset(q):
        return np.interp(q, s, wander)

    return offset


def simulate(world: World | str, seed=0, size=(48, 192), catadioptric: bool | Catadioptric = False,
             kidnaps: int = 0, n_test: int | None = None, *, n_train: int | None = None,
             noise: bool = True, odometry: OdometryNoise | None = None,
             params: PathParams | None = None, capture: str = "dense",
             camera: str = "panoramic", laps: int = 1) -> SimRun:
    """Simulate a training and a test run in ``world`` (a name, ``FAMILY-N`` or a ``World``).

    seed: paths, heading wander, odometry noise and sensor noise (the world's textures and
    layout depend only on the world, built with its own seed).
    size: panorama (H, W).  catadioptric: True (default geometry) or a ``Catadioptric``
    -> ``images`` are raw mirror images and ``meta`` carries the calibration.
    camera: ``panoramic`` (default), ``catadioptric`` (as ``catadioptric=True``),
    ``ocamcalib`` (the same mirror images described by an OCamCalib ``calib_results.txt``
    that ``write`` puts beside them) or ``equirectangular`` (2:1 images of the full
    sphere, ``2 * W`` wide, ``render_equirectangular_batch``); both keep the camera's band
    as ``elevation``.  ``panoramas`` are the same in every case (same seed, same draws).
    kidnaps: number of teleports in the test run.  n_test / n_train: number of test /
    training frames evenly spaced over the route (default: the world's sampling steps).
    noise: add sensor noise (the camera's noise level).
    capture: ``dense`` (default; frames every ``World.spacing`` m along the routes),
    ``sparse`` (every ``SPARSE_SPACING`` = 1 m, test frames ``test_spacing / spacing``
    times that) or ``tour`` (a few panoramas per region at random positions and headings
    in no order, ``tour_positions``; no odometry, so ``odometry`` and ``t`` are None and
    kidnaps are refused).

    The test run follows ``world.test_route`` as it is when the world has one (the
    generated families do: it carries its own lateral offsets); otherwise it is the
    training route offset sideways by ``params.offset_min..offset_max``.

    laps: the training run drives the route this many times in a row (default 1), every
    lap at its own smooth lateral offset of at most ``LAP_OFFSET`` m (a robot repeating
    its round never retraces it exactly); the test run is one pass.  ``n_train`` then
    counts the frames of all laps.
    """
    world = get_world(world)
    camera = _camera(camera, catadioptric)
    params = params or PathParams()
    if not isinstance(params, PathParams):
        raise HierlocError(f"params must be a PathParams, got {type(params).__name__}")
    if not (isinstance(kidnaps, (int, np.integer)) and kidnaps >= 0):
        raise HierlocError(f"kidnaps must be an int >= 0, got {kidnaps!r}")
    for nm, v in (("n_test", n_test), ("n_train", n_train)):
        if v is not None and not (isinstance(v, (int, np.integer)) and v >= 2):
            raise HierlocError(f"{nm} must be an int >= 2 or None, got {v!r}")
    if capture not in CAPTURES:
        raise HierlocError(f"capture must be one of {', '.join(CAPTURES)}, got {capture!r}")
    if capture == "tour":
        if kidnaps:
            raise HierlocError(
                f"kidnaps={kidnaps}: a tour's frames are in no particular order, so there is "
                "no path to teleport away from; use capture='dense' or 'sparse' for kidnaps")
        return _simulate_tour(world, seed, size, camera, n_test, n_train, noise)
    rng = as_generator(seed)
    g_train, g_test, g_off, g_cut, g_odo, g_img = rng.spawn(6)
    amp = np.deg2rad(params.heading_wander) if params.heading_wander is not None \
        else world.heading_wander
    if capture == "dense":
        sp_tr, sp_te = world.spacing, world.test_spacing
    else:
        sp_tr = SPARSE_SPACING
        sp_te = SPARSE_SPACING * world.test_spacing / world.spacing

    if not (isinstance(laps, (int, np.integer)) and laps >= 1):
        raise HierlocError(f"laps must be an int >= 1, got {laps!r}")
    lap_offset = None
    if laps > 1:
        (g_lap,) = rng.spawn(1)
        lap_offset = _lap_offsets(world, int(laps), g_lap)
    tr, s_tr = route_poses(world, sp_tr, n_train, heading_amp=amp, rng=g_train,
                           params=params, laps=int(laps), offset=lap_offset)
    lo, hi = params.offset_min, params.offset_max
    sign = g_off.choice([-1.0, 1.0])
    ph = g_off.uniform(0, 2 * np.pi)
    lam = params.offset_wavelength

    def offset(s):
        return sign * (lo + (hi - lo) * (0.5 + 0.5 * np.sin(2 * np.pi * s / lam + ph)))

    phase = g_off.uniform(0, sp_te) if n_test is None else 0.0
    if world.test_route is None:
        te, s_te = route_poses(world, sp_te, n_test, phase=phase, offset=offset,
                               heading_amp=amp, rng=g_test, params=params)
    else:
        te, s_te = route_poses(world, sp_te, n_test, phase=phase, heading_amp=amp,
                               rng=g_test, params=params, which="test")
    clear = world.clearance(np.vstack([tr[:, :2], te[:, :2]]))
    if clear.min() < 0.1:
        i = int(np.argmin(clear))
        raise HierlocError(
            f"world {world.name!r}: the route passes {clear[i]:.2f} m from a surface at "
            f"({np.vstack([tr, te])[i, 0]:.2f}, {np.vstack([tr, te])[i, 1]:.2f}); keep it "
            "at least 0.1 m (better 0.4 m) away from walls and objects")
    order, kid = cut_and_shuffle(len(te), int(kidnaps), g_cut, te, params.min_piece)
    te = te[order]
    s_te = s_te[order]
    g_o1, g_o2 = g_odo.spawn(2)
    odo_tr = dead_reckon(tr, g_o1, odometry)
    odo_te = dead_reckon(te, g_o2, odometry, breaks=np.flatnonzero(kid))

    t_tr = s_tr / params.speed
    step = np.abs(np.diff(s_te)) / params.speed
    step[kid[1:]] = 1.0
    t_te = t_tr[-1] + 10.0 + np.r_[0.0, np.cumsum(step)]

    poses = np.vstack([tr, te])
    rng_noise = g_img if noise else None
    meta = _base_meta(world, seed, size, capture)
    meta.update({"n_train": int(len(tr)),
                 "n_test": int(len(te)), "kidnaps": int(kidnaps),
                 **({"laps": int(laps)} if laps > 1 else {}),
                 "path_length_train": float(s_tr[-1] - s_tr[0]),
                 "camera": {"height": world.camera.height, "elev_top": world.camera.elev_top,
                            "elev_bottom": world.camera.elev_bottom},
                 "spacing_train": sp_tr if n_train is None else None,
                 "spacing_test": sp_te if n_test is None else None,
                 "heading_wander_deg": float(np.rad2deg(amp)),
                 "simulator": "hierloc.sim"})
    images, pano, files = _render(world, poses, size, camera, rng_noise, meta)
    regions = world.region_of(poses[:, :2]) if world.regions else np.full(len(poses), "")
    return SimRun(images=images, poses=poses, odometry=np.vstack([odo_tr, odo_te]),
                  split=np.array(["train"] * len(tr) + ["test"] * len(te)),
                  kidnapped=np.r_[np.zeros(len(tr), bool), kid], t=np.r_[t_tr, t_te],
                  world=world.name, meta=meta, regions=regions, panoramas=pano,
                  route_s=np.r_[s_tr, s_te], files=files)
