"""Procedurally generated world families: ``indoor-N``, ``outdoor-N``, ``mixed-N``.

The hand-built worlds (``world.py``) imitate the environments of Štivec et al. Sec. 3
and Jogan et al. Sec. 4 one at a time; a family draws unlimited worlds of one kind from
an integer N, so that parameters can be tuned on some worlds and figures reported on
others.  The same N always gives the same world (every draw comes from a generator
seeded by the family and N); different N give different layouts, sizes and textures.

    from hierloc.sim import get_world, simulate
    w = get_world("indoor-3")          # or "outdoor-105", "mixed--2"
    run = simulate("mixed-0", seed=0, capture="dense")

All three families share one plan: a *spine* (a corridor, a street or a yard path)
running west to east, and *places* beside it (rooms, outdoor areas, building
interiors), each reached from the spine by a straight approach and explored by a
closed loop.  The training route drives the spine east visiting every place with a
counterclockwise loop, turns around at the east end, and drives back west on a
parallel line 0.2-0.45 m to the side, looping every place again clockwise and
0.2-0.45 m further inside (so each place is revisited in both directions and at a
lateral offset); outdoors it also drives "curls" (full circles) beside the spine.
The test route starts at the east end, visits the places in a random order with
loops of random direction whose lateral offset wanders smoothly over the band the
training passes cover (plus about 0.12 m), so it stays within ~0.5 m of training
positions almost everywhere without repeating the training route.

* ``indoor``: 3-7 rooms of 3.4-5.4 m on both sides of a 2.0-2.5 m corridor, each room
  with its own wall texture (windows on some far walls), furniture against the walls
  (shelves, cabinets, desks, boxes), plants and lamps in the corners and a table,
  plant or pillar inside its loop; one ceiling (``indoor=True``).  Regions: the rooms
  (``room-1`` ...) and ``corridor``.
* ``outdoor``: a gently curving street of 28-44 m with 2-3 areas beside it (a building
  block, a grove of trees or a plaza with a statue and benches), buildings, parked
  cars, hedges, lamp posts and trees along the street, a far skyline of large
  buildings (``indoor=False``).  Regions: ``area-k`` and street sections ``street-k``.
* ``mixed``: a yard path with 2-3 single-room buildings whose interiors the route
  enters through open doorways, and 1-2 outdoor areas.  The interiors are covered by
  roofs (``World.roofs``: the renderer draws a ceiling above them and the sky
  elsewhere).  Regions: ``hall-k``, ``yard-k`` and path sections ``path-k``.

Every generated route keeps at least 0.4 m from every surface (``World.clearance``);
objects are placed only where they keep that distance (0.45 m indoors, 0.8-3 m
outdoors) from both routes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from hierloc._util import HierlocError, as_generator
from hierloc.sim.world import WORLD_NAMES, Box, Cylinder, Wall, World, _scatter, _tree

__all__ = ["FAMILIES", "family_world", "parse_world_name"]

FAMILIES = ("indoor", "outdoor", "mixed")

_STEP = 0.05          # resolution (m) of generated route polylines
_MIN_CLEAR = 0.4      # required distance (m) of every route point from every surface
_ROOM_KINDS = ("wall", "window_wall", "room_a", "room_b", "room_c", "tiles", "brick", "panel",
               "wallpaper", "concrete")
_NAME_RE = re.compile(r"^([a-z]+)-(-?[0-9]+)$")
# longest training route (m) per family: ~1500 dense frames at the family's spacing
_BUDGET = {"indoor": 160.0, "outdoor": 290.0, "mixed": 225.0}


class _Redraw(Exception):
    """A drawn layout breaks a constraint (route length); draw the next one."""


def _check_length(route: np.ndarray, family: str) -> None:
    if _arclen(route)[-1] > _BUDGET[family]:
        raise _Redraw


def _known() -> str:
    return (f"known worlds: {', '.join(WORLD_NAMES)}; families: "
            f"{', '.join(f + '-N' for f in FAMILIES)} (N any integer, e.g. indoor-3, "
            "mixed--2)")


def parse_world_name(name) -> tuple[str, int | None]:
    """Split a world name into (family, number): ``"indoor-3"`` -> ``("indoor", 3)``,
    ``"mixed--2"`` -> ``("mixed", -2)``; a named world gives ``("office", None)``.

    Raises ``HierlocError`` listing the named worlds and families for anything else.
    """
    if not isinstance(name, str):
        raise HierlocError(f"world name must be a string, got {type(name).__name__}; "
                           + _known())
    if name in WORLD_NAMES:
        return name, None
    m = _NAME_RE.match(name)
    if m is None or m.group(1) not in FAMILIES:
        raise HierlocError(f"unknown world {name!r}; {_known()}")
    return m.group(1), int(m.group(2))


def _seed_of(family: str, n: int) -> int:
    """A 63-bit seed from (family, n) for any Python integer n (negative, huge)."""
    words = [FAMILIES.index(family) + 1, 0 if n >= 0 else 1]
    a = abs(int(n))
    while True:
        words.append(a & 0xFFFFFFFF)
        a >>= 32
        if not a:
            break
    state = np.random.SeedSequence(words).generate_state(2, np.uint32)
    return int(state[0]) | (int(state[1] & 0x7FFFFFFF) << 32)


# ====================================================================== geometry helpers


def _arclen(p: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]


def _resample(p: np.ndarray, step: float = _STEP) -> np.ndarray:
    """The polyline ``p`` resampled every ``step`` metres of arc length (ends kept)."""
    s = _arclen(p)
    keep = np.r_[True, np.diff(s) > 1e-9]
    p, s = p[keep], s[keep]
    ss = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step)) + 1))
    return np.c_[np.interp(ss, s, p[:, 0]), np.interp(ss, s, p[:, 1])]


def _smooth(p: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing (``sigma`` metres of arc length) of an open polyline: rounds the
    corners where straight approaches meet loops, then resamples."""
    p = _resample(p)
    q = gaussian_filter1d(p, sigma / _STEP, axis=0, mode="nearest")
    return _resample(q)


def _superellipse(cx, cy, a, b, p, wobble=None) -> np.ndarray:
    """A closed counterclockwise superellipse |x/a|^p + |y/b|^p = 1 (last point = first),
    optionally with radii scaled by ``wobble(t)``, resampled every ``_STEP`` m."""
    t = np.linspace(0, 2 * np.pi, 2000)
    c, s = np.cos(t), np.sin(t)
    k = 1.0 if wobble is None else wobble(t)
    x = cx + k * a * np.sign(c) * np.abs(c) ** (2 / p)
    y = cy + k * b * np.sign(s) * np.abs(s) ** (2 / p)
    q = _resample(np.c_[x, y])
    q[-1] = q[0]
    return q


def _closed_normals(loop: np.ndarray) -> np.ndarray:
    """Unit left normals of a closed polyline (last point = first)."""
    q = loop[:-1]
    t = np.roll(q, -1, axis=0) - np.roll(q, 1, axis=0)
    t /= np.maximum(np.hypot(*t.T), 1e-12)[:, None]
    nl = np.c_[-t[:, 1], t[:, 0]]
    return np.vstack([nl, nl[:1]])


def _roll_to(loop: np.ndarray, k: int) -> np.ndarray:
    q = np.roll(loop[:-1], -k, axis=0)
    return np.vstack([q, q[:1]])


def _smooth_random(s: np.ndarray, rng, lo: float, hi: float, wavelength: float) -> np.ndarray:
    """A smooth random function of arc length ``s`` with values in [lo, hi]."""
    out = np.zeros_like(s, dtype=np.float64)
    for _ in range(3):
        lam = wavelength * rng.uniform(0.6, 1.6)
        out += rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    span = np.ptp(out) if len(out) > 1 else 0.0
    u = (out - out.min()) / span if span > 1e-9 else np.full_like(out, 0.5)
    return lo + (hi - lo) * u


def _line(a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.hypot(*(b - a)) / _STEP)) + 1)
    return a[None] + np.linspace(0, 1, n)[:, None] * (b - a)[None]


def _dist_to_object(pts: np.ndarray, obj) -> np.ndarray:
    """Distance (m) of points (n, 2) from an object's footprint (negative inside)."""
    if isinstance(obj, Cylinder):
        return np.hypot(*(pts - np.asarray(obj.center)).T) - obj.radius
    v = np.asarray(obj.vertices)
    e = np.roll(v, -1, axis=0) - v
    w = pts[:, None, :] - v[None]
    tt = np.clip(np.sum(w * e[None], -1) / np.sum(e * e, -1)[None], 0, 1)
    d = np.hypot(*(w - tt[..., None] * e[None]).transpose(2, 0, 1)).min(1)
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0, x1, y1 = v[None, :, 0], v[None, :, 1], np.roll(v[:, 0], -1)[None], \
        np.roll(v[:, 1], -1)[None]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    inside = (np.sum(cond & (x < xint), axis=1) % 2) == 1
    return np.where(inside, -d, d)


def _footprint(obj) -> tuple[np.ndarray, float]:
    """Bounding circle (centre, radius) of an object's footprint."""
    if isinstance(obj, Cylinder):
        return np.asarray(obj.center), obj.radius
    v = np.asarray(obj.vertices)
    c = v.mean(0)
    return c, float(np.hypot(*(v - c).T).max())


class _Placer:
    """Accepts objects that keep ``gap`` metres from the route points and do not overlap
    the objects accepted before (bounding circles ``sep`` m apart)."""

    def __init__(self, route_pts: np.ndarray, taken=None):
        self.pts = route_pts
        self.taken = list(taken or [])
        self.objects: list = []

    def fits(self, obj, gap: float, sep: float = 0.1) -> bool:
        c, r = _footprint(obj)
        for q, rq in self.taken:
            if np.hypot(*(c - q)) < r + rq + sep:
                return False
        near = np.hypot(*(self.pts - c).T) < r + gap + 0.5
        return not near.any() or _dist_to_object(self.pts[near], obj).min() >= gap

    def add(self, objs, gap: float, sep: float = 0.1) -> bool:
        """Add all of ``objs`` (a list that belongs together, e.g. a tree) if the first fits."""
        objs = list(objs)
        if not self.fits(objs[0], gap, sep):
            return False
        for o in objs:
            self.taken.append(_footprint(o))
        self.objects += objs
        return True


# ====================================================================== spine and places


@dataclass
class _Place:
    """A place beside the spine: the approach leaves the spine at ``x`` and meets the
    counterclockwise closed ``loop`` at its first point."""

    name: str
    x: float
    loop: np.ndarray
    delta: float          # inward offset (m) of the second training loop


@dataclass
class _Spine:
    """The spine line y = ys(x) for x in [x0, x1], the two training passes at lateral
    offsets o1 < o2 (pass 1 eastward at o1, pass 2 westward at o2) that spread to
    +-turn around the middle over the last ``taper`` m before the U-turn at x1."""

    ys: object
    x0: float
    x1: float
    o1: float
    o2: float
    turn: float
    taper: float
    curls: tuple = ()     # (x, radius, side): full circles tangent to the line

    def off(self, x, which: int) -> np.ndarray:
        mid = 0.5 * (self.o1 + self.o2)
        o = self.o1 if which == 1 else self.o2
        end = mid - self.turn if which == 1 else mid + self.turn
        u = np.clip((np.asarray(x) - (self.x1 - self.taper)) / max(self.taper, 1e-9), 0, 1)
        return o + (end - o) * (3 * u ** 2 - 2 * u ** 3)


def _leg(spine: _Spine, xa: float, xb: float, off, curls_todo: list) -> list[np.ndarray]:
    """Pieces of a drive along the spine from x = xa to xb at lateral offset ``off(x)``,
    with the full circles of ``curls_todo`` that lie on the way (removed from the list)."""
    n = max(2, int(np.ceil(abs(xb - xa) / _STEP)) + 1)
    x = np.linspace(xa, xb, n)
    pts = np.c_[x, spine.ys(x) + off(x)]
    d = 1.0 if xb >= xa else -1.0
    out = []
    last = 0
    for c in sorted(list(curls_todo), key=lambda c: d * c[0]):
        xc, r, side = c
        if not (min(xa, xb) < xc < max(xa, xb)):
            continue
        curls_todo.remove(c)
        k = int(np.argmin(np.abs(x - xc)))
        out.append(pts[last:k + 1])
        p = pts[k]
        rot = side * d
        a = -side * np.pi / 2 + rot * np.linspace(0, 2 * np.pi, max(16, int(2 * np.pi * r / _STEP)))
        out.append(np.c_[p[0] + r * np.cos(a), p[1] + side * r + r * np.sin(a)])
        last = k
    out.append(pts[last:])
    return out


def _visit(spine: _Spine, place: _Place, y_line: float, ccw: bool, inset,
           shift: float = 0.0) -> list[np.ndarray]:
    """Approach from the spine line (leaving it ``shift`` m east of the place's ``x``), one
    loop offset ``inset`` m inward (scalar or per loop point), and back the same way."""
    loop = place.loop + _closed_normals(place.loop) * np.broadcast_to(
        np.asarray(inset, float), (len(place.loop),))[:, None]
    if not ccw:
        loop = loop[::-1]
    start = np.array([place.x + shift, y_line])
    app = _line(start, loop[0])
    return [app, loop, app[::-1]]


def _uturn(spine: _Spine) -> np.ndarray:
    """The semicircle at the east end from pass 1 to pass 2 (counterclockwise)."""
    x1 = spine.x1
    y = spine.ys(np.array([x1]))[0] + 0.5 * (spine.o1 + spine.o2)
    r = spine.turn
    a = np.linspace(-np.pi / 2, np.pi / 2, max(8, int(np.pi * r / _STEP)))
    return np.c_[x1 + r * np.cos(a), y + r * np.sin(a)]


def _train_route(spine: _Spine, places: list[_Place], sigma: float) -> np.ndarray:
    pl = sorted(places, key=lambda p: p.x)
    curls = list(spine.curls)
    pieces: list = []
    x = spine.x0
    off1 = lambda v: spine.off(v, 1)  # noqa: E731
    off2 = lambda v: spine.off(v, 2)  # noqa: E731
    for p in pl:
        pieces += _leg(spine, x, p.x, off1, curls)
        pieces += _visit(spine, p, spine.ys(np.array([p.x]))[0] + off1(p.x), True, 0.0)
        x = p.x
    pieces += _leg(spine, x, spine.x1, off1, curls)
    pieces.append(_uturn(spine))
    x = spine.x1
    for p in pl[::-1]:
        pieces += _leg(spine, x, p.x, off2, [])
        pieces += _visit(spine, p, spine.ys(np.array([p.x]))[0] + off2(p.x), False, p.delta)
        x = p.x
    pieces += _leg(spine, x, spine.x0, off2, [])
    return _smooth(np.vstack(pieces), sigma)


def _test_route(spine: _Spine, places: list[_Place], rng, sigma: float,
                margin: float = 0.2) -> np.ndarray:
    """Start near the east end, visit the places in a random order with loops of random
    direction and a smoothly wandering inset (``margin`` m beyond the band of the two
    training passes on either side), approaches leaving the spine up to 0.2 m from the
    training ones, end at the west end."""
    lo = min(spine.o1, spine.o2) - margin
    hi = max(spine.o1, spine.o2) + margin
    g = _smooth_random(np.linspace(spine.x0, spine.x1, 400), rng, lo, hi, 6.0)
    xs = np.linspace(spine.x0, spine.x1, 400)

    def off(v):
        return np.interp(v, xs, g)

    curls = list(spine.curls)
    order = rng.permutation(len(places))
    x = spine.x1 - spine.taper - 0.3
    pieces: list = []
    for i in order:
        p = places[i]
        shift = float(rng.uniform(-0.2, 0.2))
        pieces += _leg(spine, x, p.x + shift, off, curls)
        s = _arclen(p.loop)
        inset = _smooth_random(s, rng, -margin, p.delta + margin, max(2.0, s[-1] / 3))
        pieces += _visit(spine, p, spine.ys(np.array([p.x + shift]))[0] + off(p.x + shift),
                         bool(rng.random() < 0.5), inset, shift)
        x = p.x + shift
    pieces += _leg(spine, x, spine.x0, off, curls)
    return _smooth(np.vstack(pieces), sigma)


def _loop_place(name, x_door, side, cx, cy, a, b, p, delta, wobble=None) -> _Place:
    """A place whose loop (superellipse at (cx, cy)) starts at the point of its near side
    (towards the spine: south if ``side`` = +1, north if -1) closest to x = x_door."""
    loop = _superellipse(cx, cy, a, b, p, wobble)
    q = loop[:-1]
    near = (q[:, 1] < cy) if side > 0 else (q[:, 1] > cy)
    cand = np.flatnonzero(near)
    k = int(cand[np.argmin(np.abs(q[cand, 0] - x_door))])
    return _Place(name, float(q[k, 0]), _roll_to(loop, k), float(delta))


# ====================================================================== rooms and walls


def _rect_walls(x0, y0, x1, y1, height, kinds, gaps) -> list[Wall]:
    """One-sided walls around the rectangle, visible from inside (counterclockwise), with
    ``gaps``: {edge: [(u0, u1), ...]} openings along edge 0=south, 1=east, 2=north, 3=west
    given in x (south/north) or y (east/west) coordinates."""
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    walls = []
    for e in range(4):
        a, b = np.asarray(corners[e], float), np.asarray(corners[(e + 1) % 4], float)
        ax = 0 if e in (0, 2) else 1
        lo, hi = sorted((a[ax], b[ax]))
        cuts = [(lo, hi)]
        for g0, g1 in sorted(gaps.get(e, [])):
            nxt = []
            for c0, c1 in cuts:
                if g1 <= c0 or g0 >= c1:
                    nxt.append((c0, c1))
                    continue
                if g0 - c0 > 0.05:
                    nxt.append((c0, g0))
                if c1 - g1 > 0.05:
                    nxt.append((g1, c1))
            cuts = nxt
        fwd = b[ax] > a[ax]
        for c0, c1 in cuts:
            pa, pb = a.copy(), a.copy()
            pa[ax], pb[ax] = (c0, c1) if fwd else (c1, c0)
            walls.append(Wall(tuple(pa), tuple(pb), height, kinds[e], True))
    return walls


def _jambs(x_gap, y_a, y_b, height, kind="plain_wall") -> list[Wall]:
    """Two-sided walls across a wall's thickness at the edges of a doorway."""
    return [Wall((x, y_a), (x, y_b), height, kind) for x in x_gap]


def _furnish_room(rng, placer: _Placer, x0, y0, x1, y1, door_edge, door, tall: float,
                  inner) -> None:
    """Furniture against the walls, plants and lamps in the corners and a centre piece
    inside the loop, each accepted only if it keeps 0.45 m from the routes."""
    gap = _MIN_CLEAR + 0.05
    # centre piece: a table, a cabinet island, a plant or a pillar
    cx, cy, ai, bi = inner
    for shrink in (1.0, 0.8, 0.6, 0.45):
        hx, hy = ai * shrink, bi * shrink
        if min(hx, hy) < 0.12:
            break
        r = rng.random()
        if min(hx, hy) >= 0.3 and r < 0.6:
            kind, h = ("table", rng.uniform(0.72, 0.78)) if r < 0.45 else \
                ("cabinet", rng.uniform(0.9, 1.1))
            obj = Box((cx, cy), (2 * hx, 2 * hy), h, 0.0, kind)
        elif r < 0.85:
            obj = Cylinder((cx, cy), min(hx, hy, 0.4), rng.uniform(0.8, 1.6), "plant")
        else:
            obj = Cylinder((cx, cy), min(hx, hy, 0.25), tall, "pillar")
        if placer.add([obj], gap):
            break
    # furniture along the walls (edge 0 south, 1 east, 2 north, 3 west)
    for _ in range(int(rng.integers(8, 15))):
        e = int(rng.integers(0, 4))
        kind = str(rng.choice(["shelf", "cabinet", "table", "box", "shelf"]))
        length = {"shelf": rng.uniform(0.8, 2.0), "cabinet": rng.uniform(0.6, 1.6),
                  "table": rng.uniform(1.0, 1.8), "box": rng.uniform(0.4, 0.8)}[kind]
        depth = {"shelf": rng.uniform(0.3, 0.42), "cabinet": rng.uniform(0.35, 0.5),
                 "table": rng.uniform(0.5, 0.7), "box": rng.uniform(0.35, 0.6)}[kind]
        height = {"shelf": rng.uniform(1.5, min(2.2, tall - 0.2)),
                  "cabinet": rng.uniform(0.8, 1.2), "table": rng.uniform(0.72, 0.78),
                  "box": rng.uniform(0.5, 1.1)}[kind]
        span = (x1 - x0) if e in (0, 2) else (y1 - y0)
        if length > span - 0.4:
            continue
        u = rng.uniform(x0 + 0.1 + length / 2, x0 + span - 0.1 - length / 2) if e in (0, 2) \
            else rng.uniform(y0 + 0.1 + length / 2, y0 + span - 0.1 - length / 2)
        if e == door_edge and abs(u - door[0]) < length / 2 + door[1] / 2 + 0.2:
            continue
        if e == 0:
            c, size = (u, y0 + 0.02 + depth / 2), (length, depth)
        elif e == 2:
            c, size = (u, y1 - 0.02 - depth / 2), (length, depth)
        elif e == 1:
            c, size = (x1 - 0.02 - depth / 2, u), (depth, length)
        else:
            c, size = (x0 + 0.02 + depth / 2, u), (depth, length)
        placer.add([Box(c, size, height, 0.0, kind)], gap)
    # plants and lamps in the corners
    for cxr, cyr in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        if rng.random() < 0.6:
            lamp = rng.random() < 0.4
            r = rng.uniform(0.07, 0.12) if lamp else rng.uniform(0.18, 0.35)
            px = cxr + (r + 0.05) * (1 if cxr == x0 else -1)
            py = cyr + (r + 0.05) * (1 if cyr == y0 else -1)
            obj = Cylinder((px, py), r, rng.uniform(1.4, 1.9) if lamp else rng.uniform(0.6, 1.5),
                           "pillar" if lamp else "plant")
            placer.add([obj], gap)


# ====================================================================== families


def _indoor(n: int, rng) -> World:
    H = float(rng.uniform(2.5, 2.8))
    t = 0.1
    n_rooms = int(rng.integers(3, 7))
    n_south = int(rng.integers(n_rooms // 2, n_rooms - n_rooms // 2 + 1))
    n_south = min(max(n_south, 1), n_rooms - 1)
    cw = float(rng.uniform(2.0, 2.5))
    rows = []
    for side, count in ((-1, n_south), (1, n_rooms - n_south)):
        big = 0.4 * (n_rooms - 3)  # more rooms, smaller rooms: the route stays in budget
        rows.append((side, rng.uniform(3.4, 5.4 - big, size=count),
                     rng.uniform(3.4, 5.0 - big, size=count)))
    row_len = [float(np.sum(ws) + t * (len(ws) - 1)) for _, ws, _ in rows]
    Lc = max(row_len) + float(rng.uniform(0.0, 1.5))
    kinds = list(rng.permutation(_ROOM_KINDS))
    corridor_kind = str(rng.choice(["plain_wall", "wall"]))
    walls: list = []
    rooms = []
    for (side, ws, ds), rl in zip(rows, row_len, strict=True):
        x = float(rng.uniform(0.0, Lc - rl))
        for w, d in zip(ws, ds, strict=True):
            x0, x1 = x, x + float(w)
            y0, y1 = (-t - float(d), -t) if side < 0 else (cw + t, cw + t + float(d))
            rooms.append(dict(side=side, x0=x0, x1=x1, y0=y0, y1=y1))
            x = x1 + t
    rooms.sort(key=lambda r: (r["x0"] + r["x1"]) / 2)
    places = []
    door_gaps = {0: [], 2: []}
    for i, r in enumerate(rooms):
        w, d = r["x1"] - r["x0"], r["y1"] - r["y0"]
        m = float(rng.uniform(0.9, 1.1))
        a, b = w / 2 - m, d / 2 - m
        cx, cy = (r["x0"] + r["x1"]) / 2, (r["y0"] + r["y1"]) / 2
        delta = float(min(rng.uniform(0.2, 0.4), min(a, b) - 0.3))
        x_door = cx + float(rng.uniform(-0.4, 0.4)) * a
        dw = float(rng.uniform(1.5, 1.9))
        kind = str(kinds[i % len(kinds)])
        far = "window_wall" if (rng.random() < 0.5 and kind != "window_wall") else kind
        door_edge = 2 if r["side"] < 0 else 0
        ek = [kind] * 4
        ek[2 if r["side"] > 0 else 0] = far
        gaps = {door_edge: [(x_door - dw / 2, x_door + dw / 2)]}
        walls += _rect_walls(r["x0"], r["y0"], r["x1"], r["y1"], H, ek, gaps)
        yj = (-t, 0.0) if r["side"] < 0 else (cw, cw + t)
        walls += _jambs((x_door - dw / 2, x_door + dw / 2), yj[0], yj[1], H)
        door_gaps[0 if r["side"] < 0 else 2].append((x_door - dw / 2, x_door + dw / 2))
        pl = _loop_place(f"room-{i + 1}", x_door, -r["side"], cx, cy, a, b, 4.0, delta)
        r.update(name=pl.name, door=(x_door, dw), door_edge=door_edge, cx=cx, cy=cy, a=a, b=b,
                 delta=delta)
        places.append(pl)
    walls += _rect_walls(0.0, 0.0, Lc, cw, H, [corridor_kind] * 4, door_gaps)
    o1 = -float(rng.uniform(0.1, 0.22))
    o2 = float(rng.uniform(0.1, 0.22))
    turn = max(0.5 * (o2 - o1), min(0.6, cw / 2 - 0.5))
    spine = _Spine(ys=lambda x: np.full(np.shape(x), cw / 2), x0=0.9, x1=Lc - 0.5 - turn,
                   o1=o1, o2=o2, turn=turn, taper=1.5)
    route = _train_route(spine, places, 0.2)
    _check_length(route, "indoor")
    test = _test_route(spine, places, rng, 0.2)
    placer = _Placer(np.vstack([route, test]))
    for r in rooms:
        m_in = r["delta"] + 0.12 + _MIN_CLEAR + 0.1
        inner = (r["cx"], r["cy"], r["a"] - m_in, r["b"] - m_in)
        _furnish_room(rng, placer, r["x0"], r["y0"], r["x1"], r["y1"], r["door_edge"],
                      r["door"], H, inner)
    for xc in (0.0, Lc):  # plants at the corridor's ends
        for yc in (0.0, cw):
            rad = float(rng.uniform(0.15, 0.25))
            px = xc + (rad + 0.05) * (1 if xc == 0 else -1)
            py = yc + (rad + 0.05) * (1 if yc == 0 else -1)
            placer.add([Cylinder((px, py), rad, float(rng.uniform(0.6, 1.2)), "plant")],
                       _MIN_CLEAR + 0.05)
    regions = {}
    for r in rooms:
        y0 = r["y0"] if r["side"] < 0 else cw
        y1 = 0.0 if r["side"] < 0 else r["y1"]
        regions[r["name"]] = (r["x0"], y0, r["x1"], y1)
    regions["corridor"] = (0.0, 0.0, Lc, cw)
    return World(walls, placer.objects, name=f"indoor-{n}", indoor=True, ceiling_height=H,
                 route=route, dense_route=True, test_route=test, regions=regions, texel=0.02,
                 seed=int(rng.integers(2 ** 31)), spacing=0.1, test_spacing=0.13,
                 heading_wander_deg=30.0, layers=5, family="indoor", world_number=n)


def _street(rng, length: float, amp: float) -> object:
    """A gently curving spine y(x) over [0, length], flat at both ends."""
    ks = (1, 2)
    amps = [float(rng.uniform(-amp, amp)) for _ in ks]

    def ys(x):
        u = np.asarray(x, float) / length
        return sum(A * 0.5 * (1 - np.cos(2 * np.pi * k * u)) for A, k in zip(amps, ks, strict=True))
    return ys


def _area(rng, name, x_c, side, ys, width, kind_pool) -> tuple[_Place, dict]:
    """An outdoor area beside the spine: a loop of half extents (a, b) around a feature."""
    a = width / 2
    b = float(rng.uniform(2.8, 4.5))
    gap = float(rng.uniform(2.0, 3.0))
    xx = np.linspace(x_c - a, x_c + a, 50)
    edge = ys(xx).max() + gap if side > 0 else ys(xx).min() - gap
    cy = edge + side * b
    p = float(rng.uniform(2.4, 4.0))
    ph = rng.uniform(0, 2 * np.pi, 2)

    def wob(t):
        return 1.0 + 0.05 * np.sin(2 * t + ph[0]) + 0.03 * np.sin(3 * t + ph[1])

    delta = float(rng.uniform(0.25, 0.45))
    x_door = x_c + float(rng.uniform(-0.3, 0.3)) * a
    place = _loop_place(name, x_door, side, x_c, cy, a, b, p, delta, wob)
    info = dict(name=name, kind=str(rng.choice(kind_pool)), cx=x_c, cy=cy, a=a, b=b, p=p,
                delta=delta, loop=place.loop)
    return place, info


def _furnish_area(rng, placer: _Placer, info) -> None:
    """The feature inside an area's loop: a building block, a grove or a plaza."""
    cx, cy, a, b = info["cx"], info["cy"], info["a"], info["b"]
    inset = info["delta"] + 0.12
    if info["kind"] == "building":
        for g in (2.0, 2.6, 3.2, 4.0):
            hx, hy = a - inset - g, b - inset - g
            if min(hx, hy) < 0.8:
                break
            obj = Box((cx, cy), (2 * hx, 2 * hy), float(rng.uniform(4.0, 12.0)),
                      float(rng.normal(0, 0.03)), "building")
            if placer.add([obj], 1.5):
                return
        info["kind"] = "grove"
    if info["kind"] == "grove":
        placer.add(_tree(rng, (cx, cy), float(rng.uniform(0.3, 0.45)), 9.0), 1.0)
        bounds = np.array([cx - a, cy - b, cx + a, cy + b])
        for p, r in _scatter(rng, placer.pts, int(rng.integers(3, 7)), 0.15, 0.35, bounds, 1.2,
                             placer.taken):
            placer.objects += _tree(rng, p, r, float(rng.uniform(5.0, 9.0)))
        for p, r in _scatter(rng, placer.pts, int(rng.integers(1, 4)), 0.4, 0.8, bounds, 1.0,
                             placer.taken):
            placer.objects.append(Cylinder(tuple(p), r, float(rng.uniform(0.8, 1.4)), "hedge"))
        return
    # plaza: a statue, benches and lamp posts
    placer.add([Cylinder((cx, cy), float(rng.uniform(0.4, 0.9)), float(rng.uniform(2.0, 4.0)),
                         "pillar")], 1.0)
    for _ in range(int(rng.integers(2, 5))):
        ang = rng.uniform(0, 2 * np.pi)
        rr = rng.uniform(0.3, 0.6)
        p = (cx + rr * (a - inset) * np.cos(ang), cy + rr * (b - inset) * np.sin(ang))
        placer.add([Box(p, (1.6, 0.5), 0.85, float(ang + np.pi / 2), "box")], 0.8)
    for _ in range(int(rng.integers(1, 4))):
        ang = rng.uniform(0, 2 * np.pi)
        p = (cx + 0.5 * (a - inset) * np.cos(ang), cy + 0.5 * (b - inset) * np.sin(ang))
        placer.add([Cylinder(p, 0.08, 4.5, "pillar")], 0.8)


def _streetscape(rng, placer: _Placer, ys, x0: float, x1: float, n_build: int) -> None:
    """Things along the spine: lamp posts, parked cars, hedge rows, buildings set back
    from the street, then scattered trees and shrubs, and a far skyline."""
    tangent = lambda x: float(np.arctan2(ys(np.array([x + 0.1]))[0]  # noqa: E731
                                         - ys(np.array([x - 0.1]))[0], 0.2))
    x = x0 + float(rng.uniform(0, 6))
    while x < x1:
        side = float(rng.choice([-1.0, 1.0]))
        placer.add([Cylinder((x, float(ys(np.array([x]))[0]) + side * rng.uniform(1.6, 2.2)),
                             float(rng.uniform(0.07, 0.11)), float(rng.uniform(4.0, 5.0)),
                             "pillar")], 0.8)
        x += float(rng.uniform(7.0, 13.0))
    want = int(rng.integers(4, 9))
    for _ in range(40):  # parked cars
        if want <= 0:
            break
        x = float(rng.uniform(x0, x1))
        side = float(rng.choice([-1.0, 1.0]))
        c = (x, float(ys(np.array([x]))[0]) + side * rng.uniform(2.6, 3.4))
        want -= placer.add([Box(c, (4.3, 1.8), 1.5, tangent(x) + rng.normal(0, 0.05), "car")],
                           1.0)
    want = int(rng.integers(3, 7))
    for _ in range(40):  # hedge rows along the street
        if want <= 0:
            break
        x = float(rng.uniform(x0, x1))
        side = float(rng.choice([-1.0, 1.0]))
        c = (x, float(ys(np.array([x]))[0]) + side * rng.uniform(1.8, 2.6))
        want -= placer.add([Box(c, (float(rng.uniform(2.0, 6.0)), float(rng.uniform(0.6, 1.0))),
                                float(rng.uniform(0.8, 1.5)), tangent(x), "hedge")], 0.8)
    for _ in range(60):
        if n_build <= 0:
            break
        x = float(rng.uniform(x0 - 5, x1 + 5))
        side = float(rng.choice([-1.0, 1.0]))
        w, d = float(rng.uniform(5.0, 12.0)), float(rng.uniform(5.0, 10.0))
        c = (x, float(ys(np.array([x]))[0]) + side * (rng.uniform(4.0, 7.0) + d / 2))
        if placer.add([Box(c, (w, d), float(rng.uniform(5.0, 15.0)),
                           float(rng.normal(0, 0.05)), "building")], 2.5, 0.5):
            n_build -= 1
    lo = placer.pts.min(0) - 9.0
    hi = placer.pts.max(0) + 9.0
    bounds = np.r_[lo, hi]
    for p, r in _scatter(rng, placer.pts, int(rng.integers(25, 40)), 0.15, 0.35, bounds, 0.9,
                         placer.taken):
        placer.objects += _tree(rng, p, r, float(rng.uniform(4.0, 10.0)))
    for p, r in _scatter(rng, placer.pts, int(rng.integers(6, 12)), 0.4, 0.9, bounds, 0.9,
                         placer.taken):
        placer.objects.append(Cylinder(tuple(p), r, float(rng.uniform(0.8, 1.6)), "hedge"))
    # far skyline: large buildings 30-50 m beyond the route on several sides
    c = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    for ang in rng.permutation(4)[: int(rng.integers(3, 5))] * (np.pi / 2) \
            + rng.uniform(-0.4, 0.4, 4)[:1]:
        dist = float(rng.uniform(20.0, 35.0))
        p = c + (half + dist) * np.array([np.cos(ang), np.sin(ang)])
        size = (float(rng.uniform(20.0, 50.0)), float(rng.uniform(8.0, 14.0)))
        placer.objects.append(Box(tuple(p), size, float(rng.uniform(9.0, 18.0)),
                                  float(ang + np.pi / 2), "building"))


def _slots(rng, n_places: int, width_range, curl_count: int):
    """A west-to-east sequence of slots along the spine: places (width, side) and curls."""
    kinds = ["place"] * n_places + ["curl"] * curl_count
    kinds = [kinds[i] for i in rng.permutation(len(kinds))]
    x = float(rng.uniform(3.0, 5.0))
    out = []
    last_side = float(rng.choice([-1.0, 1.0]))
    for k in kinds:
        if k == "place":
            w = float(rng.uniform(*width_range))
            side = -last_side if rng.random() < 0.75 else last_side
            out.append(("place", x + w / 2, w, side))
            last_side = side
            x += w + float(rng.uniform(1.5, 4.0))
        else:
            r = float(rng.uniform(1.2, 2.0))
            out.append(("curl", x + r, r, float(rng.choice([-1.0, 1.0]))))
            x += 2 * r + float(rng.uniform(2.0, 4.0))
    return out, x + float(rng.uniform(4.0, 7.0))


def _regions_along(ys, x0, x1, prefix, width) -> dict:
    """Sections of about 12 m of the spine, each a region ``prefix-k``."""
    k = max(2, int(round((x1 - x0) / 12.0)))
    out = {}
    edges = np.linspace(x0 - 1.0, x1 + 1.0, k + 1)
    for i in range(k):
        xx = np.linspace(edges[i], edges[i + 1], 50)
        y = ys(xx)
        out[f"{prefix}-{i + 1}"] = (float(edges[i]), float(y.min() - width),
                                    float(edges[i + 1]), float(y.max() + width))
    return out


def _outdoor(n: int, rng) -> World:
    n_areas = int(rng.integers(2, 4))
    slots, length = _slots(rng, n_areas, (7.0, 12.0), int(rng.integers(1, 3)))
    ys = _street(rng, length, 2.0)
    places, infos, curls = [], [], []
    for kind, xc, w, side in slots:
        if kind == "curl":
            curls.append((xc, w, side))
            continue
        pl, info = _area(rng, f"area-{len(places) + 1}", xc, side, ys, w,
                         ["building", "grove", "plaza"])
        places.append(pl)
        infos.append(info)
    o1, o2 = -float(rng.uniform(0.1, 0.22)), float(rng.uniform(0.1, 0.22))
    spine = _Spine(ys=ys, x0=1.0, x1=length - 2.5, o1=o1, o2=o2,
                   turn=float(rng.uniform(1.5, 2.2)), taper=4.0, curls=tuple(curls))
    route = _train_route(spine, places, 0.4)
    _check_length(route, "outdoor")
    test = _test_route(spine, places, rng, 0.4)
    placer = _Placer(np.vstack([route, test]))
    for xc, r, side in curls:  # a tree or a bush inside each curl
        y = float(ys(np.array([xc]))[0] + spine.off(xc, 1)) + side * r
        if rng.random() < 0.6:
            placer.add(_tree(rng, (xc, y), float(rng.uniform(0.25, 0.4)), 8.0), 0.8)
        else:
            placer.add([Cylinder((xc, y), float(min(0.6, r - 1.0)) if r > 1.3 else 0.3,
                                 float(rng.uniform(0.9, 1.4)), "hedge")], 0.8)
    for info in infos:
        _furnish_area(rng, placer, info)
    _streetscape(rng, placer, ys, 0.0, length, int(rng.integers(2, 5)))
    walls = []
    lo, hi = placer.pts.min(0), placer.pts.max(0)
    for _ in range(int(rng.integers(1, 3))):  # fences at the edge of the scene
        side = float(rng.choice([-1.0, 1.0]))
        y = (hi[1] + rng.uniform(8.0, 14.0)) if side > 0 else (lo[1] - rng.uniform(8.0, 14.0))
        xa = float(rng.uniform(lo[0] - 5, hi[0] - 10))
        walls.append(Wall((xa, y), (xa + float(rng.uniform(8.0, 20.0)), y), 1.3, "fence"))
    regions = {}
    for info in infos:
        q = info["loop"]
        regions[info["name"]] = (float(q[:, 0].min() - 1.0), float(q[:, 1].min() - 1.0),
                                 float(q[:, 0].max() + 1.0), float(q[:, 1].max() + 1.0))
    regions.update(_regions_along(ys, 0.0, length, "street", 3.0))
    return World(walls, placer.objects, name=f"outdoor-{n}", indoor=False, route=route,
                 dense_route=True, test_route=test, regions=regions, texel=0.04,
                 seed=int(rng.integers(2 ** 31)), spacing=0.2, test_spacing=0.23,
                 fog_distance=120.0, floor_tile=1.0, floor_contrast=0.06,
                 heading_wander_deg=35.0, layers=6, family="outdoor", world_number=n)


def _mixed(n: int, rng) -> World:
    n_halls, n_yards = ((2, 1), (3, 1), (2, 2))[int(rng.integers(0, 3))]
    slots, length = _slots(rng, n_halls + n_yards, (6.0, 9.0), int(rng.integers(0, 2)))
    ys = _street(rng, length, 0.4)
    H = float(rng.uniform(2.8, 3.2))
    t = 0.2
    place_idx = [i for i, s in enumerate(slots) if s[0] == "place"]
    hall_slots = set(int(i) for i in rng.permutation(place_idx)[:n_halls])
    kinds = list(rng.permutation(_ROOM_KINDS))
    walls, places, halls, infos, curls, roofs = [], [], [], [], [], []
    for i, (kind, xc, w, side) in enumerate(slots):
        if kind == "curl":
            curls.append((xc, w, side))
            continue
        if i in hall_slots:
            # a single-room building: interior x in [xc - w/2, xc + w/2], door towards the path
            d = float(rng.uniform(4.4, 6.0))
            xx = np.linspace(xc - w / 2 - t, xc + w / 2 + t, 50)
            gap = float(rng.uniform(1.6, 2.6))
            if side > 0:
                y0 = float(ys(xx).max()) + gap + t
                y1 = y0 + d
            else:
                y1 = float(ys(xx).min()) - gap - t
                y0 = y1 - d
            x0, x1 = xc - w / 2, xc + w / 2
            m = float(rng.uniform(1.0, 1.2))
            a, b = w / 2 - m, d / 2 - m
            delta = float(min(rng.uniform(0.2, 0.4), min(a, b) - 0.3))
            x_door = xc + float(rng.uniform(-0.35, 0.35)) * a
            dw = float(rng.uniform(1.6, 2.0))
            room_kind = str(kinds[len(halls) % len(kinds)])
            facade = str(rng.choice(["building", "brick", "concrete"]))
            door_edge = 0 if side > 0 else 2
            gaps = {door_edge: [(x_door - dw / 2, x_door + dw / 2)]}
            walls += _rect_walls(x0, y0, x1, y1, H, [room_kind] * 4, gaps)
            # the facade: outward-facing walls around the outer rectangle (clockwise order)
            ox0, oy0, ox1, oy1 = x0 - t, y0 - t, x1 + t, y1 + t
            for wl in _rect_walls(ox0, oy0, ox1, oy1, H, [facade] * 4, gaps):
                walls.append(Wall(wl.end, wl.start, H, facade, True))
            yj = (y0 - t, y0) if side > 0 else (y1, y1 + t)
            walls += _jambs((x_door - dw / 2, x_door + dw / 2), yj[0], yj[1], H)
            name = f"hall-{len(halls) + 1}"
            pl = _loop_place(name, x_door, side, xc, (y0 + y1) / 2, a, b, 4.0, delta)
            places.append(pl)
            halls.append(dict(name=name, x0=x0, y0=y0, x1=x1, y1=y1, cx=xc, cy=(y0 + y1) / 2,
                              a=a, b=b, delta=delta, door=(x_door, dw), door_edge=door_edge))
            roofs.append((ox0, oy0, ox1, oy1))
        else:
            pl, info = _area(rng, f"yard-{len(infos) + 1}", xc, side, ys, w,
                             ["grove", "plaza"])
            places.append(pl)
            infos.append(info)
    o1, o2 = -float(rng.uniform(0.1, 0.22)), float(rng.uniform(0.1, 0.22))
    spine = _Spine(ys=ys, x0=1.0, x1=length - 2.5, o1=o1, o2=o2,
                   turn=float(rng.uniform(1.2, 1.8)), taper=3.0, curls=tuple(curls))
    route = _train_route(spine, places, 0.25)
    _check_length(route, "mixed")
    test = _test_route(spine, places, rng, 0.25)
    placer = _Placer(np.vstack([route, test]))
    for hl in halls:
        placer.taken.append((np.array([hl["cx"], hl["cy"]]),
                             0.5 * float(np.hypot(hl["x1"] - hl["x0"], hl["y1"] - hl["y0"]))
                             + t + 0.3))
    for hl in halls:
        m_in = hl["delta"] + 0.12 + _MIN_CLEAR + 0.1
        inner = (hl["cx"], hl["cy"], hl["a"] - m_in, hl["b"] - m_in)
        sub = _Placer(placer.pts)
        _furnish_room(rng, sub, hl["x0"], hl["y0"], hl["x1"], hl["y1"], hl["door_edge"],
                      hl["door"], H, inner)
        placer.objects += sub.objects
    for xc, r, side in curls:
        y = float(ys(np.array([xc]))[0] + spine.off(xc, 1)) + side * r
        placer.add(_tree(rng, (xc, y), float(rng.uniform(0.25, 0.4)), 8.0), 0.8)
    for info in infos:
        _furnish_area(rng, placer, info)
    _streetscape(rng, placer, ys, 0.0, length, int(rng.integers(1, 3)))
    regions = {}
    for hl in halls:
        y0 = hl["y0"] - (t if hl["door_edge"] == 0 else 0.0)
        y1 = hl["y1"] + (t if hl["door_edge"] == 2 else 0.0)
        regions[hl["name"]] = (hl["x0"], y0, hl["x1"], y1)
    for info in infos:
        q = info["loop"]
        regions[info["name"]] = (float(q[:, 0].min() - 1.0), float(q[:, 1].min() - 1.0),
                                 float(q[:, 0].max() + 1.0), float(q[:, 1].max() + 1.0))
    regions.update(_regions_along(ys, 0.0, length, "path", 3.0))
    return World(walls, placer.objects, name=f"mixed-{n}", indoor=False, ceiling_height=H,
                 roofs=roofs, route=route, dense_route=True, test_route=test, regions=regions,
                 texel=0.03, seed=int(rng.integers(2 ** 31)), spacing=0.15, test_spacing=0.19,
                 fog_distance=120.0, floor_tile=1.0, floor_contrast=0.06,
                 heading_wander_deg=30.0, layers=6, family="mixed", world_number=n)


_FAMILY_BUILDERS = {"indoor": _indoor, "outdoor": _outdoor, "mixed": _mixed}


def _route_ok(w: World) -> bool:
    pts = np.vstack([w.route, w.test_route])
    return bool(w.clearance(pts).min() >= _MIN_CLEAR)


def family_world(family: str, n: int) -> World:
    """World number ``n`` (any integer) of ``family`` (``indoor``, ``outdoor``, ``mixed``).

    Deterministic: every draw comes from one generator seeded by (family, n); a layout
    whose training route is longer than the family's budget (``_BUDGET``: about 1500
    dense frames) or whose routes would pass closer than 0.4 m to a surface is redrawn
    from the same generator's continuation, so the result is still a function of
    (family, n) alone.
    """
    if family not in _FAMILY_BUILDERS:
        raise HierlocError(f"unknown world family {family!r}; {_known()}")
    n = int(n)
    rng = as_generator(_seed_of(family, n))
    for _ in range(40):
        try:
            w = _FAMILY_BUILDERS[family](n, rng)
        except _Redraw:
            continue
        if _route_ok(w):
            return w
    raise HierlocError(f"could not generate {family}-{n} with routes 0.4 m from all surfaces")
