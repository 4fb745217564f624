"""Robot paths, drifting odometry and complete simulated runs.

Imitates the data of Štivec et al. Sec. 3: a training run along a route with loops that
revisit places (office: three loops around the table, ~400 frames; outdoor ~70 m;
campus ~170 m) and a separate test run (Štivec et al. Sec. 3.2 localizes test images
taken on the same path but not in the training set), plus the kidnapped-robot
setting of Sec. 3.2 and Jogan et al. Sec. 4 (the robot put at an arbitrary position).

The test run is a different wander of the same route: a smooth lateral offset of
0.05-0.2 m, a different sampling step and phase, and a different heading wander
(the robot's heading is not always along its motion, so the visual compass has
work to do).  Odometry integrates the true increments with noise proportional to
distance and turn, plus a small per-run systematic bias, so it drifts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.sim.render import Catadioptric, render_batch, render_catadioptric_batch
from hierloc.sim.world import World, get_world

__all__ = ["OdometryNoise", "PathParams", "SimRun", "cut_and_shuffle", "simulate", "route_poses",
           "dead_reckon", "wrap_angle"]


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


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


def route_poses(world: World, spacing: float | None = None, n: int | None = None, *,
                phase: float = 0.0, offset=None, heading_amp: float = 0.0,
                rng=None, params: PathParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sample poses along ``world.route``.

    Every ``spacing`` metres from ``phase`` (or ``n`` evenly spaced samples), optionally
    shifted laterally by ``offset(s)`` metres (a callable of arc length; left positive)
    and with heading = direction of motion + a smooth random wander of ``heading_amp``
    radians.  Returns (poses (n, 3), arc length (n,)).
    """
    if world.route is None:
        raise HierlocError(f"world {world.name!r} has no route; pass route=... to World")
    params = params or PathParams()
    rng = as_generator(rng)
    route = world.route
    s_r = _arclength(route)
    L = s_r[-1]
    if n is not None:
        if n < 2:
            raise HierlocError(f"need at least 2 samples, got n={n}")
        s = np.linspace(0, L, int(n), endpoint=not world.closed_route) + phase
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
    start at their first true pose); split: "train"/"test"; kidnapped: True at the first
    frame after each teleport; t: time stamps (s); regions: region name per frame
    ("" if the world has none); route_s: arc length (m) along the world's route of the
    route point each frame was sampled from (the test run is offset laterally from it);
    meta: what ``write`` puts into dataset.json.
    """

    images: np.ndarray
    poses: np.ndarray
    odometry: np.ndarray
    split: np.ndarray
    kidnapped: np.ndarray
    t: np.ndarray
    world: str
    meta: dict = field(default_factory=dict)
    regions: np.ndarray | None = None
    panoramas: np.ndarray | None = None
    route_s: np.ndarray | None = None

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
                      odometry=self.odometry[idx], split=self.split[idx],
                      kidnapped=self.kidnapped[idx], t=self.t[idx], world=self.world,
                      meta=dict(self.meta), regions=pick(self.regions),
                      panoramas=pick(self.panoramas), route_s=pick(self.route_s))

    def write(self, out_dir: str | Path, image_format: str = "png", bits: int = 8) -> Path:
        """Write the run as a dataset folder (DATASET.md) via ``hierloc.data.write_dataset``.

        Extra columns: ``kidnapped`` (0/1) and, if the world has regions, ``region``.
        """
        from hierloc.data import write_dataset

        extra = {"kidnapped": [int(k) for k in self.kidnapped]}
        if self.route_s is not None:
            extra["route_s"] = [round(float(v), 4) for v in self.route_s]
        if self.regions is not None and any(self.regions):
            extra["region"] = [str(r) for r in self.regions]
        return write_dataset(out_dir, self.images, poses=self.poses, odometry=self.odometry,
                             split=list(self.split), t=self.t, extra_columns=extra,
                             meta=self.meta, image_format=image_format, bits=bits)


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


def simulate(world: World | str, seed=0, size=(48, 192), catadioptric: bool | Catadioptric = False,
             kidnaps: int = 0, n_test: int | None = None, *, n_train: int | None = None,
             noise: bool = True, odometry: OdometryNoise | None = None,
             params: PathParams | None = None) -> SimRun:
    """Simulate a training and a test run in ``world`` (a name or a ``World``).

    seed: paths, heading wander, odometry noise and sensor noise (the world's textures and
    layout depend only on the world, built with its own seed).
    size: panorama (H, W).  catadioptric: True (default geometry) or a ``Catadioptric``
    -> ``images`` are raw mirror images and ``meta`` carries the calibration.
    kidnaps: number of teleports in the test run.  n_test / n_train: number of test /
    training frames evenly spaced over the route (default: the world's sampling steps).
    noise: add sensor noise (the camera's noise level).
    """
    world = get_world(world)
    params = params or PathParams()
    if not isinstance(params, PathParams):
        raise HierlocError(f"params must be a PathParams, got {type(params).__name__}")
    if not (isinstance(kidnaps, (int, np.integer)) and kidnaps >= 0):
        raise HierlocError(f"kidnaps must be an int >= 0, got {kidnaps!r}")
    for nm, v in (("n_test", n_test), ("n_train", n_train)):
        if v is not None and not (isinstance(v, (int, np.integer)) and v >= 2):
            raise HierlocError(f"{nm} must be an int >= 2 or None, got {v!r}")
    rng = as_generator(seed)
    g_train, g_test, g_off, g_cut, g_odo, g_img = rng.spawn(6)
    amp = np.deg2rad(params.heading_wander) if params.heading_wander is not None \
        else world.heading_wander

    tr, s_tr = route_poses(world, world.spacing, n_train, heading_amp=amp, rng=g_train,
                           params=params)
    lo, hi = params.offset_min, params.offset_max
    sign = g_off.choice([-1.0, 1.0])
    ph = g_off.uniform(0, 2 * np.pi)
    lam = params.offset_wavelength

    def offset(s):
        return sign * (lo + (hi - lo) * (0.5 + 0.5 * np.sin(2 * np.pi * s / lam + ph)))

    phase = g_off.uniform(0, world.test_spacing) if n_test is None else 0.0
    te, s_te = route_poses(world, world.test_spacing, n_test, phase=phase, offset=offset,
                           heading_amp=amp, rng=g_test, params=params)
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
    pano = render_batch(world, poses, size, rng=rng_noise)
    meta = {"name": world.name, "world": world.name, "seed": seed if isinstance(seed, int)
            else None, "units": "m", "projection": "panoramic",
            "size": [int(size[0]), int(size[1])], "n_train": int(len(tr)),
            "n_test": int(len(te)), "kidnaps": int(kidnaps),
            "path_length_train": float(s_tr[-1] - s_tr[0]),
            "camera": {"height": world.camera.height, "elev_top": world.camera.elev_top,
                       "elev_bottom": world.camera.elev_bottom},
            "spacing_train": world.spacing if n_train is None else None,
            "spacing_test": world.test_spacing if n_test is None else None,
            "heading_wander_deg": float(np.rad2deg(amp)),
            "simulator": "hierloc.sim"}
    images = pano
    if catadioptric:
        cata = catadioptric if isinstance(catadioptric, Catadioptric) else Catadioptric()
        images = render_catadioptric_batch(world, poses, cata, rng=rng_noise)
        meta["projection"] = "catadioptric"
        meta["calibration"] = cata.to_dict()
    regions = world.region_of(poses[:, :2]) if world.regions else np.full(len(poses), "")
    return SimRun(images=images, poses=poses, odometry=np.vstack([odo_tr, odo_te]),
                  split=np.array(["train"] * len(tr) + ["test"] * len(te)),
                  kidnapped=np.r_[np.zeros(len(tr), bool), kid], t=np.r_[t_tr, t_te],
                  world=world.name, meta=meta, regions=regions, panoramas=pano,
                  route_s=np.r_[s_tr, s_te])
