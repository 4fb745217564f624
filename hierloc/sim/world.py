"""2-D floor-plan worlds for the panoramic simulator.

The built-in worlds imitate the environments of Štivec et al. Sec. 3: ``office`` (a
robot making three loops around a table in the centre of an office, ~400 frames),
``outdoor`` (an unstructured path of ~70 m with loops of varying size) and
``campus`` (~170 m around a faculty building with several loops); ``rooms`` is a
small test world of three clearly distinct rooms joined by doors (the indoor
setting of Jogan et al. Sec. 4).  ``get_world("indoor-3")`` and the like build
procedurally generated worlds of three families (``families.py``).  Custom worlds are
built in code::

    World(walls=[Wall((0, 0), (6, 0)), ...], objects=[Box((3, 2), (1, 0.6), 0.75)],
          route=[(1, 1), (5, 1), (5, 3), (1, 3)], closed_route=True)

Geometry is a set of vertical line segments (walls, polygon faces) and vertical
cylinders, each with a height and a procedural texture (``textures.py``).  The
world compiles them once into flat arrays and a mip-mapped texture atlas that the
renderer (``render.py``) samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from hierloc._util import HierlocError, as_generator
from hierloc.sim.textures import TEXTURE_KINDS, make_texture

__all__ = [
    "Camera",
    "Wall",
    "Box",
    "Polygon",
    "Cylinder",
    "World",
    "WORLD_NAMES",
]


def _xy(p, what: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in p)
    except (TypeError, ValueError):
        raise HierlocError(f"{what}: expected a point (x, y), got {p!r}") from None
    if not (np.isfinite(x) and np.isfinite(y)):
        raise HierlocError(f"{what}: expected finite coordinates, got {p!r}")
    return (x, y)


def _check_kind(kind: str, what: str) -> None:
    if kind not in TEXTURE_KINDS:
        raise HierlocError(f"{what}: unknown texture {kind!r}; known: {', '.join(TEXTURE_KINDS)}")


def _check_height(h: float, what: str) -> None:
    if not (np.isfinite(h) and h > 0):
        raise HierlocError(f"{what}: height must be a positive number, got {h!r}")


@dataclass(frozen=True)
class Camera:
    """The panoramic camera on the robot.

    height: camera height above the floor (m), default 1.0.
    elev_top, elev_bottom: elevation of the top and bottom image edges (degrees),
        default +35 / -35; row 0 looks up, rows are evenly spaced in elevation.
    supersample: rays per image column averaged for anti-aliasing (1..8), default 2.
    noise: standard deviation of additive Gaussian sensor noise, default 0.01
        (applied only when a Generator is given to the renderer).
    """

    height: float = 1.0
    elev_top: float = 35.0
    elev_bottom: float = -35.0
    supersample: int = 2
    noise: float = 0.01

    def __post_init__(self):
        if not (np.isfinite(self.height) and self.height > 0):
            raise HierlocError(f"Camera.height must be > 0, got {self.height}")
        if not (-89 < self.elev_bottom < self.elev_top < 89):
            raise HierlocError(
                "Camera needs -89 < elev_bottom < elev_top < 89 degrees, got "
                f"{self.elev_bottom}, {self.elev_top}")
        if not (isinstance(self.supersample, (int, np.integer)) and 1 <= self.supersample <= 8):
            raise HierlocError(f"Camera.supersample must be an int in 1..8, got {self.supersample}")
        if not (np.isfinite(self.noise) and self.noise >= 0):
            raise HierlocError(f"Camera.noise must be >= 0, got {self.noise}")


@dataclass(frozen=True)
class Wall:
    """A vertical wall from ``start`` to ``end`` (m), ``height`` m tall.

    ``one_sided=True`` makes it visible only from its left side (looking from start to
    end), which lets two rooms sharing a wall show different textures on each side.
    """

    start: tuple[float, float]
    end: tuple[float, float]
    height: float = 2.6
    texture: str = "wall"
    one_sided: bool = False

    def __post_init__(self):
        a, b = _xy(self.start, "Wall.start"), _xy(self.end, "Wall.end")
        object.__setattr__(self, "start", a)
        object.__setattr__(self, "end", b)
        if np.hypot(b[0] - a[0], b[1] - a[1]) < 1e-6:
            raise HierlocError(f"Wall has zero length: {a} -> {b}")
        _check_height(self.height, "Wall")
        _check_kind(self.texture, "Wall")


@dataclass(frozen=True)
class Polygon:
    """A solid vertical prism over a simple polygon (vertices in any orientation)."""

    vertices: tuple
    height: float
    texture: str = "box"

    def __post_init__(self):
        v = tuple(_xy(p, "Polygon vertex") for p in self.vertices)
        if len(v) < 3:
            raise HierlocError(f"Polygon needs at least 3 vertices, got {len(v)}")
        arr = np.asarray(v)
        area = 0.5 * np.sum(arr[:, 0] * np.roll(arr[:, 1], -1) - np.roll(arr[:, 0], -1) * arr[:, 1])
        if abs(area) < 1e-9:
            raise HierlocError("Polygon has zero area")
        if area < 0:  # store counterclockwise so outward normals are to the right of edges
            v = v[::-1]
        object.__setattr__(self, "vertices", v)
        _check_height(self.height, "Polygon")
        _check_kind(self.texture, "Polygon")


def Box(center, size, height: float, angle: float = 0.0, texture: str = "box") -> Polygon:
    """A rectangular block: ``center`` (x, y), ``size`` (length along x, depth along y)
    before rotating by ``angle`` radians, ``height`` m tall."""
    cx, cy = _xy(center, "Box.center")
    sx, sy = _xy(size, "Box.size")
    if not (sx > 0 and sy > 0):
        raise HierlocError(f"Box.size must be positive, got {size!r}")
    c, s = np.cos(angle), np.sin(angle)
    pts = []
    for dx, dy in ((-sx / 2, -sy / 2), (sx / 2, -sy / 2), (sx / 2, sy / 2), (-sx / 2, sy / 2)):
        pts.append((cx + c * dx - s * dy, cy + s * dx + c * dy))
    return Polygon(tuple(pts), height, texture)


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder (a tree trunk or crown, plant, pillar, lamp post).

    It spans heights ``[base, height]``; a ``base`` above the camera makes a tree crown
    that the robot can drive under (it then does not count as an obstacle).
    """

    center: tuple[float, float]
    radius: float
    height: float
    texture: str = "pillar"
    base: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "center", _xy(self.center, "Cylinder.center"))
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise HierlocError(f"Cylinder.radius must be > 0, got {self.radius}")
        _check_height(self.height, "Cylinder")
        if not (np.isfinite(self.base) and 0 <= self.base < self.height):
            raise HierlocError(
                f"Cylinder.base must be in [0, height), got {self.base} (height {self.height})")
        _check_kind(self.texture, "Cylinder")


@dataclass
class _Compiled:
    seg_p0: np.ndarray       # (S, 2)
    seg_e: np.ndarray        # (S, 2) end - start
    seg_len: np.ndarray      # (S,)
    seg_h: np.ndarray        # (S,)
    seg_col0: np.ndarray     # (S,) atlas column where this segment's texture starts (float)
    seg_ncol: np.ndarray     # (S,) number of texture columns along the segment
    seg_sided: np.ndarray    # (S,) bool: visible only from the left (walls) / outside
    seg_nrm: np.ndarray      # (S, 2) unit normal on the visible side (left of start->end)
    cyl_c: np.ndarray        # (C, 2)
    cyl_r: np.ndarray        # (C,)
    cyl_h: np.ndarray        # (C,)
    cyl_base: np.ndarray     # (C,) bottom height
    cyl_solid: np.ndarray    # (C,) bool: reaches down to the robot (an obstacle)
    cyl_raised: np.ndarray   # (Cr,) indices of cylinders with base > 0 (crowns)
    cyl_col0: np.ndarray     # (C,)
    cyl_ncol: np.ndarray     # (C,)
    atlas: np.ndarray        # flat mip pyramid of the (Nv, Ntot) texture atlas
    mip_off: np.ndarray      # (L,) offset of each level in ``atlas``
    mip_h: np.ndarray        # (L,) rows of each level
    mip_w: np.ndarray        # (L,) columns of each level
    floor_grid: np.ndarray   # (G, G) floor/ground tile greys
    skyline: np.ndarray      # (A,) skyline elevation (radians) by absolute azimuth
    skyline_grey: np.ndarray  # (A,) skyline grey by absolute azimuth
    clouds: np.ndarray       # (A,) sky brightness modulation by absolute azimuth


class World:
    """A floor plan with textured walls and objects, a floor and ceiling or sky, and a route.

    walls: sequence of ``Wall``; objects: sequence of ``Polygon``/``Box``/``Cylinder``.
    indoor: True -> floor and ceiling (at ``ceiling_height``) with lights; False -> ground,
        sky and a distant skyline (a function of absolute azimuth).
    route: waypoints (k, 2) of the training route (smoothed by a cubic spline unless
        ``dense_route``); ``closed_route`` joins its end to its start.
    regions: optional ``{name: (xmin, ymin, xmax, ymax)}`` labelling parts of the plan
        (e.g. rooms); ``region_of`` maps positions to names ("" outside all).
    texel: texture resolution (m); camera: ``Camera``; seed: texture and layout seed.
    spacing / test_spacing: sampling step (m) of training and test paths.
    heading_wander_deg: amplitude of the robot's heading wander around its motion.
    layers: how many nearest surfaces along each ray are considered (a pixel above a
        low object or below a crown sees the next one), default 4.
    test_route: optional waypoints (k, 2) of a separate test route (an open path, smoothed
        like ``route``); ``hierloc.sim.simulate`` then samples the test run from it as it
        is (it carries its own lateral offsets) instead of offsetting the training route.
    roofs: optional rectangles ``(xmin, ymin, xmax, ymax)`` covered by a ceiling at
        ``ceiling_height`` in an outdoor world (building interiors a route enters): a line
        of sight that reaches the ceiling height above a roof sees the ceiling, elsewhere
        the sky.  Ignored indoors, where the ceiling covers everything.
    family, world_number: the procedural family and number a world was generated from
        (``hierloc.sim.families``), None for hand-built worlds.
    """

    def __init__(self, walls=(), objects=(), *, name: str = "custom", indoor: bool = True,
                 ceiling_height: float = 2.6, route=None, closed_route: bool = False,
                 dense_route: bool = False, regions: dict | None = None, texel: float = 0.02,
                 camera: Camera | None = None, seed: int = 0, spacing: float = 0.1,
                 test_spacing: float = 0.13, light_azimuth: float = 0.7,
                 fog_distance: float = 0.0, floor_tile: float = 0.5,
                 floor_contrast: float = 0.05, heading_wander_deg: float = 35.0,
                 layers: int = 4, test_route=None, roofs=(), family: str | None = None,
                 world_number: int | None = None):
        self.name = str(name)
        self.walls = tuple(walls)
        self.objects = tuple(objects)
        for w in self.walls:
            if not isinstance(w, Wall):
                raise HierlocError(f"walls must be Wall instances, got {type(w).__name__}")
        for o in self.objects:
            if not isinstance(o, (Polygon, Cylinder)):
                raise HierlocError(
                    f"objects must be Box/Polygon/Cylinder instances, got {type(o).__name__}")
        if not self.walls and not self.objects:
            raise HierlocError("a World needs at least one wall or object")
        self.indoor = bool(indoor)
        self.ceiling_height = float(ceiling_height)
        self.camera = camera if camera is not None else Camera()
        if not isinstance(self.camera, Camera):
            raise HierlocError(f"camera must be a Camera, got {type(self.camera).__name__}")
        if self.indoor and not self.ceiling_height > self.camera.height:
            raise HierlocError(
                f"ceiling_height {self.ceiling_height} must exceed the camera height "
                f"{self.camera.height}")
        for nm, v in (("texel", texel), ("spacing", spacing), ("test_spacing", test_spacing),
                      ("floor_tile", floor_tile)):
            if not (np.isfinite(v) and v > 0):
                raise HierlocError(f"World.{nm} must be > 0, got {v}")
        if fog_distance < 0:
            raise HierlocError(f"World.fog_distance must be >= 0, got {fog_distance}")
        self.texel = float(texel)
        self.seed = int(seed)
        self.spacing = float(spacing)
        self.test_spacing = float(test_spacing)
        self.light_azimuth = float(light_azimuth)
        self.fog_distance = float(fog_distance)
        self.floor_tile = float(floor_tile)
        self.floor_contrast = float(floor_contrast)
        self.heading_wander = np.deg2rad(float(heading_wander_deg))
        if not (isinstance(layers, (int, np.integer)) and 1 <= layers <= 16):
            raise HierlocError(f"World.layers must be an int in 1..16, got {layers!r}")
        self.layers = int(layers)
        self.regions = dict(regions or {})
        for k, r in self.regions.items():
            if len(r) != 4 or not (r[0] < r[2] and r[1] < r[3]):
                raise HierlocError(f"region {k!r}: expected (xmin, ymin, xmax, ymax), got {r!r}")
        self.closed_route = bool(closed_route)
        self.route = None if route is None else self._make_route(route, dense_route)
        self.test_route = (None if test_route is None
                           else self._make_route(test_route, dense_route, closed=False))
        rf = np.asarray(list(roofs), dtype=np.float64).reshape(-1, 4)
        if not (np.isfinite(rf).all() and (rf[:, 0] < rf[:, 2]).all()
                and (rf[:, 1] < rf[:, 3]).all()):
            raise HierlocError(
                f"roofs: expected rectangles (xmin, ymin, xmax, ymax), got {roofs!r}")
        if len(rf) and not self.ceiling_height > self.camera.height:
            raise HierlocError(
                f"ceiling_height {self.ceiling_height} (of the roofs) must exceed the camera "
                f"height {self.camera.height}")
        self.roofs = rf if not self.indoor else np.zeros((0, 4))
        self.family = None if family is None else str(family)
        self.world_number = None if world_number is None else int(world_number)
        self._c = self._compile()

    # ------------------------------------------------------------------ route
    def _make_route(self, route, dense: bool, closed: bool | None = None) -> np.ndarray:
        closed = self.closed_route if closed is None else closed
        pts = np.asarray(route, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
            raise HierlocError(f"route: expected (k>=2, 2) finite waypoints, got shape {pts.shape}")
        keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-9]
        pts = pts[keep]
        if closed and np.hypot(*(pts[-1] - pts[0])) > 1e-9:
            pts = np.vstack([pts, pts[:1]])
        if dense or len(pts) < 3:
            return pts
        s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
        cs = CubicSpline(s, pts, bc_type="periodic" if closed else "not-a-knot")
        ss = np.linspace(0, s[-1], max(10, int(s[-1] / 0.02)))
        return cs(ss)

    def under_roof(self, x, y) -> np.ndarray:
        """True where the floor-plan point (x, y) (arrays of any one shape) has a ceiling
        above it: everywhere indoors, inside one of ``roofs`` outdoors."""
        x, y = np.asarray(x), np.asarray(y)
        if self.indoor:
            return np.ones(np.broadcast(x, y).shape, bool)
        out = np.zeros(np.broadcast(x, y).shape, bool)
        for x0, y0, x1, y1 in self.roofs:
            out |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        return out

    def region_of(self, xy) -> np.ndarray:
        """Region name for each position (n, 2) (first match; "" if in none)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        out = np.full(len(xy), "", dtype=object)
        for k, (x0, y0, x1, y1) in reversed(list(self.regions.items())):
            inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
            out[inside] = k
        return out.astype(str)

    def clearance(self, xy) -> np.ndarray:
        """Distance (m) from each position (n, 2) to the nearest wall or object surface;
        negative inside a solid object."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        c = self._c
        best = np.full(len(xy), np.inf)
        if len(c.seg_p0):
            w = xy[:, None, :] - c.seg_p0[None]
            tt = np.clip(np.sum(w * c.seg_e[None], -1) / (c.seg_len ** 2)[None], 0, 1)
            d = np.hypot(*(w - tt[..., None] * c.seg_e[None]).transpose(2, 0, 1))
            best = d.min(1)
        if c.cyl_solid.any():
            cc, cr = c.cyl_c[c.cyl_solid], c.cyl_r[c.cyl_solid]
            d = np.hypot(*(xy[:, None, :] - cc[None]).transpose(2, 0, 1)) - cr[None]
            best = np.minimum(best, d.min(1))
            best = np.where((d < 0).any(1), np.minimum(best, d.min(1)), best)
        for o in self.objects:
            if isinstance(o, Polygon):
                inside = _point_in_polygon(xy, np.asarray(o.vertices))
                best = np.where(inside, -np.abs(best), best)
        return best

    # ---------------------------------------------------------------- compile
    def _compile(self) -> _Compiled:
        rng = as_generator(self.seed)
        texel = self.texel
        textures: list[np.ndarray] = []
        col = 0
        p0, e, h, col0, ncol, sided, nrm = [], [], [], [], [], [], []

        def add_tex(kind, length, height):
            nonlocal col
            t = make_texture(kind, length, height, texel, rng)
            textures.append(t)
            start = col
            col += t.shape[1]
            return start, t.shape[1]

        for w in self.walls:
            a, b = np.asarray(w.start), np.asarray(w.end)
            L = float(np.hypot(*(b - a)))
            start, n = add_tex(w.texture, L, w.height)
            p0.append(a)
            e.append(b - a)
            h.append(w.height)
            col0.append(start)
            ncol.append(n)
            sided.append(w.one_sided)
            nrm.append(np.array([-(b - a)[1], (b - a)[0]]) / L)
        cyl = []
        for o in self.objects:
            if isinstance(o, Polygon):
                v = np.asarray(o.vertices)
                edges = np.roll(v, -1, axis=0) - v
                lens = np.hypot(edges[:, 0], edges[:, 1])
                start, n = add_tex(o.texture, float(lens.sum()), o.height)
                u0 = np.r_[0.0, np.cumsum(lens)[:-1]] / texel
                for k in range(len(v)):
                    p0.append(v[k])
                    e.append(edges[k])
                    h.append(o.height)
                    col0.append(start + u0[k])
                    ncol.append(lens[k] / texel)
                    sided.append(True)
                    # CCW polygon: outside is to the right of each edge
                    nrm.append(np.array([edges[k][1], -edges[k][0]]) / lens[k])
            else:
                start, n = add_tex(o.texture, 2 * np.pi * o.radius, o.height)
                cyl.append((o.center[0], o.center[1], o.radius, o.height, start, n, o.base))
        nv = max(t.shape[0] for t in textures)
        atlas0 = np.zeros((nv, col), np.float32)
        c = 0
        for t in textures:
            atlas0[: t.shape[0], c:c + t.shape[1]] = t
            atlas0[t.shape[0]:, c:c + t.shape[1]] = t[-1:]
            c += t.shape[1]
        # mip pyramid (each level half the resolution, Gaussian pre-filtered), stored flat
        levels = [atlas0]
        while len(levels) < 7 and min(levels[-1].shape) >= 4:
            levels.append(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_REPLICATE))
        mip_h = np.array([lv.shape[0] for lv in levels], np.int64)
        mip_w = np.array([lv.shape[1] for lv in levels], np.int64)
        mip_off = np.r_[0, np.cumsum(mip_h * mip_w)[:-1]].astype(np.int64)
        atlas = np.concatenate([lv.ravel() for lv in levels]).astype(np.float32)

        g = 64
        floor_grid = (rng.uniform(-1, 1, size=(g, g)) * self.floor_contrast).astype(np.float32)
        na = 2048
        az = 2 * np.pi * np.arange(na) / na
        sky = np.zeros(na)
        grey = np.zeros(na)
        clouds = np.zeros(na)
        for _ in range(6):
            f = rng.integers(1, 12)
            sky += rng.uniform(0.2, 1.0) / f * np.sin(f * az + rng.uniform(0, 2 * np.pi))
            clouds += rng.uniform(0.0, 0.05) * np.sin(f * az + rng.uniform(0, 2 * np.pi))
        sky = np.deg2rad(1.5 + 3.0 * (sky - sky.min()) / max(np.ptp(sky), 1e-9))
        # treeline / rooftops: blocky steps of varying height and grey
        steps = np.cumsum(rng.integers(8, 80, size=200))
        idx = np.searchsorted(steps, np.arange(na) % steps[-1])
        sky = sky + np.deg2rad(rng.uniform(0.0, 3.0, size=201))[idx]
        grey = 0.25 + rng.uniform(0.0, 0.2, size=201)[idx] + rng.uniform(-0.04, 0.04, size=na)
        return _Compiled(
            seg_p0=np.asarray(p0, np.float64).reshape(-1, 2),
            seg_e=np.asarray(e, np.float64).reshape(-1, 2),
            seg_len=np.hypot(*np.asarray(e, np.float64).reshape(-1, 2).T),
            seg_h=np.asarray(h, np.float64),
            seg_col0=np.asarray(col0, np.float64),
            seg_ncol=np.asarray(ncol, np.float64),
            seg_sided=np.asarray(sided, bool),
            seg_nrm=np.asarray(nrm, np.float64).reshape(-1, 2),
            cyl_c=np.asarray([c[:2] for c in cyl], np.float64).reshape(-1, 2),
            cyl_r=np.asarray([c[2] for c in cyl], np.float64),
            cyl_h=np.asarray([c[3] for c in cyl], np.float64),
            cyl_base=np.asarray([c[6] for c in cyl], np.float64),
            cyl_solid=np.asarray([c[6] < self.camera.height + 0.3 for c in cyl], bool),
            cyl_raised=np.asarray([i for i, c in enumerate(cyl) if c[6] > 0], np.int64),
            cyl_col0=np.asarray([c[4] for c in cyl], np.float64),
            cyl_ncol=np.asarray([c[5] for c in cyl], np.float64),
            atlas=atlas,
            mip_off=mip_off,
            mip_h=mip_h,
            mip_w=mip_w,
            floor_grid=floor_grid,
            skyline=sky.astype(np.float64),
            skyline_grey=np.clip(grey, 0, 1).astype(np.float32),
            clouds=clouds.astype(np.float32),
        )

    @property
    def n_segments(self) -> int:
        return len(self._c.seg_p0)

    @property
    def n_cylinders(self) -> int:
        return len(self._c.cyl_c)

    def __repr__(self) -> str:
        return (f"World({self.name!r}, {len(self.walls)} walls, {len(self.objects)} objects, "
                f"indoor={self.indoor})")


def _point_in_polygon(xy: np.ndarray, v: np.ndarray) -> np.ndarray:
    x, y = xy[:, 0:1], xy[:, 1:2]
    x0, y0 = v[None, :, 0], v[None, :, 1]
    x1, y1 = np.roll(v[:, 0], -1)[None], np.roll(v[:, 1], -1)[None]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (np.sum(cond & (x < xint), axis=1) % 2) == 1


# ====================================================================== routes


def _loop(center, rx, ry, a0, turns, ccw=True, step=0.05, wobble=None):
    """Points of an ellipse traversal starting at angle a0 for ``turns`` turns.
    ``wobble(phi)`` optionally scales the radii along the way."""
    per = np.pi * (3 * (rx + ry) - np.sqrt((3 * rx + ry) * (rx + 3 * ry)))
    n = max(8, int(per * turns / step))
    phi = np.linspace(0, 2 * np.pi * turns, n)
    sc = np.ones_like(phi) if wobble is None else wobble(phi)
    ang = a0 + (phi if ccw else -phi)
    return np.c_[center[0] + sc * rx * np.cos(ang), center[1] + sc * ry * np.sin(ang)]


def _with_curls(main: np.ndarray, curls) -> tuple[np.ndarray, list[np.ndarray]]:
    """Insert full circles ("curls") into a dense polyline.

    curls: list of (fraction of arc length, radius, side) with side +1 = circle on the
    left of the direction of travel (traversed CCW), -1 = on the right (CW).
    Returns the new polyline and the curl centres.
    """
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(main, axis=0).T))]
    out = []
    centres = []
    last = 0
    for frac, r, side in sorted(curls):
        k = int(np.searchsorted(s, frac * s[-1]))
        k = min(max(k, 1), len(main) - 2)
        out.append(main[last:k])
        p = main[k]
        t = main[k + 1] - main[k - 1]
        t = t / np.hypot(*t)
        nl = np.array([-t[1], t[0]])
        c = p + side * r * nl
        centres.append(c)
        phi = np.linspace(0, 2 * np.pi, max(16, int(2 * np.pi * r / 0.05)))[:-1]
        out.append(c[None] + r * (-side * nl[None] * np.cos(phi)[:, None]
                                  + t[None] * np.sin(phi)[:, None]))
        last = k
    out.append(main[last:])
    return np.vstack(out), centres


def _superellipse(center, a, b, p=4.0, step=0.05, turns=1.0, a0=-np.pi / 2):
    n = int(2 * np.pi * max(a, b) * turns / step)
    t = a0 + np.linspace(0, 2 * np.pi * turns, n)
    c, s = np.cos(t), np.sin(t)
    x = center[0] + a * np.sign(c) * np.abs(c) ** (2 / p)
    y = center[1] + b * np.sign(s) * np.abs(s) ** (2 / p)
    return np.c_[x, y]


def _scatter(rng, route, n, rmin, rmax, bounds, clearance, taken, extra_gap=0.3):
    """Random circle-footprint placements away from the route and from each other."""
    tree = cKDTree(route)
    out = []
    tries = 0
    while len(out) < n and tries < 200 * n:
        tries += 1
        r = rng.uniform(rmin, rmax)
        p = rng.uniform(bounds[:2], bounds[2:])
        if tree.query(p)[0] < r + clearance:
            continue
        if any(np.hypot(*(p - q)) < r + rq + extra_gap for q, rq in taken):
            continue
        taken.append((p, r))
        out.append((p, r))
    return out


# ====================================================================== worlds


def _tree(rng, p, r, height: float) -> list:
    """A trunk of radius ``r`` and a wider crown above the robot, ``height`` m tall."""
    base = rng.uniform(2.2, 3.2)
    crown = rng.uniform(1.0, 2.2)
    return [Cylinder(tuple(p), r, base + 0.6, "tree"),
            Cylinder(tuple(p), crown, max(height, base + 1.5), "crown", base=base)]


def _office(seed: int) -> World:
    rng = as_generator(seed + 1000)
    W, D, H = 9.0, 7.0, 2.6
    walls = [
        Wall((0, 0), (W, 0), H, "window_wall"),
        Wall((W, 0), (W, D), H, "wall"),
        Wall((W, D), (0, D), H, "wall"),
        Wall((0, D), (0, 0), H, "plain_wall"),
    ]
    objects = [
        Box((4.5, 3.5), (1.8, 1.0), 0.75, 0.0, "table"),
        Box((2.2, 6.75), (2.6, 0.45), 2.0, 0.0, "shelf"),
        Box((5.6, 6.8), (1.4, 0.4), 1.2, 0.0, "cabinet"),
        Box((0.25, 4.6), (0.45, 2.2), 1.8, 0.0, "shelf"),
        Box((8.7, 2.2), (0.5, 1.6), 1.1, 0.0, "cabinet"),
        Box((6.6, 0.55), (1.6, 0.75), 0.75, 0.0, "table"),
        Box((1.0, 0.8), (0.7, 0.6), 1.0, 0.3, "box"),
        Box((8.5, 5.0), (0.6, 0.6), 1.4, -0.2, "box"),
        Cylinder((7.9, 6.3), 0.3, 1.5, "plant"),
        Cylinder((1.2, 2.6), 0.15, 1.8, "pillar"),
        Cylinder((3.4, 0.5), 0.25, 0.9, "plant"),
    ]

    def wob(k):
        return lambda ph: 1.0 + 0.05 * np.sin(2 * ph + k)

    route = np.vstack([
        _loop((4.5, 3.5), 2.25, 1.6, -np.pi / 2, 1.0, wobble=wob(rng.uniform(0, 6))),
        _loop((4.55, 3.45), 2.5, 1.8, -np.pi / 2, 1.0, wobble=wob(rng.uniform(0, 6)))[1:],
        _loop((4.45, 3.55), 2.05, 1.45, -np.pi / 2, 1.0, wobble=wob(rng.uniform(0, 6)))[1:],
    ])
    return World(walls, objects, name="office", indoor=True, ceiling_height=H, route=route,
                 dense_route=True, texel=0.02, seed=seed, spacing=0.1, test_spacing=0.13,
                 regions={"office": (0, 0, W, D)})


def _outdoor(seed: int) -> World:
    rng = as_generator(seed + 2000)
    main = _loop((0.0, 0.0), 6.0, 4.0, -np.pi / 2, 1.4)
    route, centres = _with_curls(main, [(0.2, 2.5, +1), (0.55, 1.5, -1)])
    objects: list = []
    taken: list = []
    # a tree in the middle of the main loop, a tree and a bush inside the curls
    for p, r, h, kind in ((np.array([0.0, 0.0]), 0.3, 7.0, "tree"),
                          (centres[0], 0.35, 8.0, "tree"), (centres[1], 0.45, 1.2, "hedge")):
        taken.append((p, r))
        objects += _tree(rng, p, r, h) if kind == "tree" else [Cylinder(tuple(p), r, h, kind)]
    bounds = np.array([-16.0, -13.0, 16.0, 13.0])
    for p, r in _scatter(rng, route, 22, 0.15, 0.35, bounds, 0.9, taken):
        objects += _tree(rng, p, r, rng.uniform(4.0, 9.0))
    for p, r in _scatter(rng, route, 10, 0.4, 0.9, bounds, 0.9, taken):
        objects.append(Cylinder(tuple(p), r, rng.uniform(0.8, 1.6), "hedge"))
    for p, _r in _scatter(rng, route, 4, 2.3, 2.3, bounds, 0.8, taken):
        objects.append(Box(tuple(p), (4.3, 1.8), 1.5, rng.uniform(0, np.pi), "car"))
    for p, _r in _scatter(rng, route, 3, 1.0, 1.0, bounds, 0.8, taken):
        objects.append(Box(tuple(p), (1.7, 0.5), 0.85, rng.uniform(0, np.pi), "box"))
    objects.append(Box((-12.0, 9.0), (5.0, 3.5), 3.0, 0.2, "building"))  # a shed
    objects.append(Box((0.0, -30.0), (40.0, 10.0), 12.0, 0.0, "building"))
    objects.append(Box((32.0, 5.0), (10.0, 30.0), 9.0, 0.1, "building"))
    objects.append(Box((-5.0, 11.5), (14.0, 1.0), 1.4, 0.0, "hedge"))
    walls = [Wall((-18.0, -9.0), (-18.0, 9.0), 1.3, "fence"),
             Wall((18.0, -9.0), (8.0, -12.0), 1.3, "fence")]
    return World(walls, objects, name="outdoor", indoor=False, route=route, dense_route=True,
                 texel=0.04, seed=seed, spacing=0.15, test_spacing=0.19, fog_distance=120.0,
                 floor_tile=1.0, floor_contrast=0.06, layers=6)


def _campus(seed: int) -> World:
    rng = as_generator(seed + 3000)
    main = _superellipse((0.0, 0.0), 20.0, 13.0, p=4.0, turns=1.05)
    route, centres = _with_curls(main, [(0.3, 4.5, -1), (0.7, 2.8, -1)])
    building = [Box((0.0, 0.0), (30.0, 16.0), 12.0, 0.0, "building"),
                Box((-9.0, 9.0), (8.0, 4.0), 8.0, 0.0, "building")]
    objects: list = list(building)
    taken = [(np.array([0.0, 0.0]), 17.0), (np.array([-9.0, 9.0]), 4.5)]
    for c, r, h in ((centres[0], 0.4, 9.0), (centres[1], 0.3, 7.0)):
        objects += _tree(rng, c, r, h)
        taken.append((c, r))
    bounds = np.array([-40.0, -30.0, 40.0, 30.0])
    for p, r in _scatter(rng, route, 50, 0.15, 0.4, bounds, 1.2, taken):
        objects += _tree(rng, p, r, rng.uniform(5.0, 11.0))
    for p, r in _scatter(rng, route, 16, 0.06, 0.1, bounds, 1.0, taken):
        objects.append(Cylinder(tuple(p), r, 4.5, "pillar"))  # lamp posts
    for p, r in _scatter(rng, route, 14, 0.5, 1.0, bounds, 1.0, taken):
        objects.append(Cylinder(tuple(p), r, rng.uniform(0.8, 1.5), "hedge"))
    # a parking lot east of the building
    for i in range(6):
        for j in range(2):
            p = np.array([30.0 + 2.6 * j * 2.2, -9.0 + 2.6 * i])
            if cKDTree(route).query(p)[0] > 3.0:
                objects.append(Box(tuple(p), (4.3, 1.8), 1.5,
                                   rng.normal(0, 0.05), "car"))
    for p, _r in _scatter(rng, route, 6, 2.3, 2.3, bounds, 1.0, taken):
        objects.append(Box(tuple(p), (4.3, 1.8), 1.5, rng.uniform(0, np.pi), "car"))
    objects += [Box((0.0, 38.0), (50.0, 12.0), 14.0, 0.0, "building"),
                Box((-52.0, 0.0), (12.0, 40.0), 10.0, 0.0, "building"),
                Box((5.0, -40.0), (36.0, 10.0), 16.0, 0.05, "building")]
    walls = [Wall((40.0, -20.0), (40.0, 20.0), 1.2, "fence")]
    return World(walls, objects, name="campus", indoor=False, route=route, dense_route=True,
                 texel=0.06, seed=seed, spacing=0.2, test_spacing=0.23, fog_distance=150.0,
                 floor_tile=2.0, floor_contrast=0.05, heading_wander_deg=40.0, layers=6)


def _rooms(seed: int) -> World:
    """Three 5 x 6 m rooms in a row (x in [0, 15]) joined by 1.6 m doors at y = 3."""
    H = 2.5
    t = 0.05  # half wall thickness of the shared walls
    walls = []
    kinds = ("room_a", "room_b", "room_c")
    for i, kind in enumerate(kinds):
        x0, x1 = 5.0 * i, 5.0 * (i + 1)
        xa = x0 + (t if i > 0 else 0.0)
        xb = x1 - (t if i < 2 else 0.0)
        # walls visible from inside the room (left side when walking counterclockwise)
        walls.append(Wall((xa, 0.0), (xb, 0.0), H, kind, True))
        walls.append(Wall((xb, 6.0), (xa, 6.0), H, kind, True))
        for x, south_to_north in ((xb, True), (xa, False)):
            has_door = (i < 2) if south_to_north else (i > 0)
            segs = [(0.0, 2.2), (3.8, 6.0)] if has_door else [(0.0, 6.0)]
            for y0, y1 in segs:
                a, b = ((x, y0), (x, y1)) if south_to_north else ((x, y1), (x, y0))
                walls.append(Wall(a, b, H, kind, True))
        if i < 2:  # door jambs
            walls.append(Wall((xb, 2.2), (xb + 2 * t, 2.2), H, "plain_wall"))
            walls.append(Wall((xb, 3.8), (xb + 2 * t, 3.8), H, "plain_wall"))
    objects = [
        Box((0.35, 4.6), (0.5, 1.8), 1.9, 0.0, "shelf"),
        Box((2.5, 1.0), (1.2, 0.7), 0.75, 0.0, "table"),
        Cylinder((4.3, 5.3), 0.3, 1.3, "plant"),
        Box((7.5, 5.4), (2.5, 0.8), 0.9, 0.0, "cabinet"),
        Box((5.8, 0.6), (0.8, 0.8), 1.2, 0.4, "box"),
        Cylinder((9.3, 1.0), 0.2, 2.5, "pillar"),
        Box((14.65, 4.7), (0.6, 2.0), 2.1, 0.0, "shelf"),
        Box((14.3, 1.5), (0.8, 2.0), 0.75, 0.0, "table"),
        Box((11.0, 0.7), (1.0, 0.8), 1.0, 0.0, "box"),
    ]
    main = np.c_[np.linspace(0.8, 13.8, 700), np.full(700, 3.0)]
    route, centres = _with_curls(main, [(0.12, 1.1, +1), (0.5, 1.1, -1), (0.88, 1.1, +1)])
    objects += [Cylinder(tuple(centres[0]), 0.25, 1.0, "plant"),
                Cylinder(tuple(centres[2]), 0.15, 2.5, "pillar")]
    regions = {"A": (0.0, 0.0, 5.0, 6.0), "B": (5.0, 0.0, 10.0, 6.0), "C": (10.0, 0.0, 15.0, 6.0)}
    return World(walls, objects, name="rooms", indoor=True, ceiling_height=H, route=route,
                 dense_route=True, texel=0.02, seed=seed, spacing=0.1, test_spacing=0.13,
                 regions=regions, heading_wander_deg=30.0)


_BUILDERS = {"office": _office, "outdoor": _outdoor, "campus": _campus, "rooms": _rooms}
WORLD_NAMES = tuple(_BUILDERS)
