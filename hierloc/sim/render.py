"""Ray-casting renderer of cylindrical panoramas and catadioptric mirror images.

Produces the omnidirectional views that Štivec et al. (Sec. 2.1, Sec. 3) and Jogan et al.
(Sec. 2, Sec. 4) take from a panoramic camera, with exact ground truth.  Image
convention (DATASET.md): column ``j`` of a ``W``-wide panorama looks at azimuth
``2*pi*j/W`` counterclockwise from the robot's forward direction ``theta``; row 0
looks up; rows are evenly spaced in elevation between the camera's
``elev_top`` and ``elev_bottom``.

Per pose, every column casts ``supersample`` rays (averaged) and each ray is
intersected with all wall/face segments and cylinders at once (numpy over rays x
primitives).  The nearest ``LAYERS`` hits along each ray are kept, so a pixel
above a low table shows the wall behind it.  For each pixel the first hit whose
vertical extent covers the pixel's line of sight gives the texture sample (from a
mip-mapped atlas chosen by the ray's footprint); otherwise the floor, ceiling
(indoors) or ground, skyline and sky (outdoors).  An outdoor world's ``roofs``
(building interiors) put a ceiling at ``ceiling_height`` over their rectangles: a line
of sight stops at the ceiling plane where it crosses it above a roof, so from inside a
building the view is that of an indoor world and through its doorway that of the yard.

Catadioptric images are made by rendering a high-resolution panorama and mapping
it into the mirror annulus with ``cv2.remap``, the exact inverse of the unwrap
mapping of DATASET.md::

    row r  <-> rho = radius_outer - (r + 0.5)/H * (radius_outer - radius_inner)
    col j  <-> phi = azimuth_zero +/- 2*pi*j/W   (minus if clockwise)
    pixel u = cx + rho*cos(phi), v = cy - rho*sin(phi)
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hierloc._util import HierlocError, as_generator
from hierloc.sim.catalog import get_world
from hierloc.sim.world import Camera, World

__all__ = [
    "LAYERS",
    "Catadioptric",
    "render_panorama",
    "render_batch",
    "render_catadioptric",
    "render_catadioptric_batch",
    "render_equirectangular_batch",
]

LAYERS = 4  # default number of nearest surfaces per ray (World.layers)
_EPS = 1e-6
_CHUNK_RAYS = 6000


def _check_size(size) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise HierlocError(f"size must be (H, W), got {size!r}") from None
    if not (2 <= h <= 4096 and 4 <= w <= 8192):
        raise HierlocError(f"size must have 2 <= H <= 4096 and 4 <= W <= 8192, got {size!r}")
    return h, w


def _check_poses(poses) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim == 1 and p.shape == (3,):
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise HierlocError(f"poses must have shape (n, 3) = x, y, theta; got {p.shape}")
    if not np.isfinite(p).all():
        raise HierlocError("poses contain NaN or infinite values")
    return p


def _elevations(cam: Camera, h: int) -> np.ndarray:
    top, bot = np.deg2rad(cam.elev_top), np.deg2rad(cam.elev_bottom)
    return top - (np.arange(h) + 0.5) / h * (top - bot)


def _render_chunk(world: World, poses: np.ndarray, h: int, w: int, cam: Camera) -> np.ndarray:
    c = world._c
    n = len(poses)
    ss = cam.supersample
    R = w * ss
    rel = 2 * np.pi * ((np.arange(w)[:, None] + (np.arange(ss)[None, :] + 0.5) / ss - 0.5) / w)
    az = poses[:, 2:3] + rel.reshape(1, R)                       # (n, R)
    dx, dy = np.cos(az), np.sin(az)
    ox, oy = poses[:, 0], poses[:, 1]
    S, C = len(c.seg_p0), len(c.cyl_c)

    dists = []
    f32 = np.float32
    dxf, dyf = dx.astype(f32), dy.astype(f32)
    oxf, oyf = ox.astype(f32), oy.astype(f32)
    if S:
        wx = (c.seg_p0[:, 0].astype(f32)[None, :] - oxf[:, None])[:, None, :]   # (n, 1, S)
        wy = (c.seg_p0[:, 1].astype(f32)[None, :] - oyf[:, None])[:, None, :]
        ex, ey = c.seg_e[:, 0].astype(f32), c.seg_e[:, 1].astype(f32)
        dxx, dyy = dxf[..., None], dyf[..., None]                   # (n, R, 1)
        den = dxx * ey - dyy * ex                                   # (n, R, S)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = f32(1.0) / den
            t = (wx * ey - wy * ex) * inv
            s = (wx * dyy - wy * dxx) * inv
        ok = (t > _EPS) & (s >= 0) & (s <= 1)
        if c.seg_sided.any():
            # facing the visible side: D . normal < 0, i.e. the sign of den (see World)
            nl = np.c_[-c.seg_e[:, 1], c.seg_e[:, 0]]
            fs = np.where(np.sum(nl * c.seg_nrm, axis=1) > 0, 1.0, -1.0)
            fs = np.where(c.seg_sided, fs, 0.0).astype(f32)
            ok &= (den * fs > 0) | ~c.seg_sided
        dists.append(np.where(ok, t, np.inf).astype(f32))
    if C:
        wx = (oxf[:, None] - c.cyl_c[:, 0].astype(f32)[None, :])[:, None, :]   # (n, 1, C)
        wy = (oyf[:, None] - c.cyl_c[:, 1].astype(f32)[None, :])[:, None, :]
        b = dxf[..., None] * wx + dyf[..., None] * wy                # (n, R, C)
        cc = wx * wx + wy * wy - (c.cyl_r ** 2).astype(f32)
        disc = b * b - cc
        with np.errstate(invalid="ignore"):
            sq = np.sqrt(disc)
        ok = (disc > 0) & (cc > 0) & (-b - sq > _EPS)
        dists.append(np.where(ok, -b - sq, np.inf).astype(f32))
        if len(c.cyl_raised):
            # the far side of raised crowns: seen from below through the crown's underside
            r_ = c.cyl_raised
            tf = -b[..., r_] + sq[..., r_]
            okf = (disc[..., r_] > 0) & (tf > _EPS)
            dists.append(np.where(okf, tf, np.inf).astype(f32))
    dist = np.concatenate(dists, axis=-1)                        # (n, R, S + C + Cr)
    P = dist.shape[-1]
    M = min(world.layers, P)
    if P > M:
        idx = np.argpartition(dist, M - 1, axis=-1)[..., :M]
    else:
        idx = np.broadcast_to(np.arange(P), dist.shape).copy()
    d = np.take_along_axis(dist, idx, axis=-1)
    order = np.argsort(d, axis=-1)
    idx = np.take_along_axis(idx, order, axis=-1)
    d = np.take_along_axis(d, order, axis=-1).astype(np.float64)   # (n, R, M)
    hit = np.isfinite(d)
    dsafe = np.where(hit, d, 0.0)
    hx = ox[:, None, None] + dsafe * dx[..., None]
    hy = oy[:, None, None] + dsafe * dy[..., None]

    is_cyl = idx >= S
    is_far = idx >= S + C
    ci = np.clip(idx - S, 0, max(C - 1, 0))
    if len(c.cyl_raised):
        ci = np.where(is_far, c.cyl_raised[np.clip(idx - S - C, 0, len(c.cyl_raised) - 1)], ci)
    si = np.minimum(idx, max(S - 1, 0))
    hgt = np.zeros_like(d)
    hbase = np.zeros_like(d)
    col = np.zeros_like(d)
    nx = np.zeros_like(d)
    ny = np.zeros_like(d)
    if S:
        ex, ey = c.seg_e[si, 0], c.seg_e[si, 1]
        s = ((hx - c.seg_p0[si, 0]) * ex + (hy - c.seg_p0[si, 1]) * ey) / c.seg_len[si] ** 2
        col = c.seg_col0[si] + np.clip(s, 0, 1) * c.seg_ncol[si]
        hgt = c.seg_h[si]
        nx, ny = c.seg_nrm[si, 0], c.seg_nrm[si, 1]
    if C:
        px, py = hx - c.cyl_c[ci, 0], hy - c.cyl_c[ci, 1]
        ang = np.mod(np.arctan2(py, px), 2 * np.pi)
        col = np.where(is_cyl, c.cyl_col0[ci] + ang / (2 * np.pi) * c.cyl_ncol[ci], col)
        top = c.cyl_h[ci]
        base = c.cyl_base[ci]
        if is_far.any():
            # a line of sight reaching the far side at height z entered the crown through
            # its underside iff it was below the base at the near side: z_far in
            # [base, hc + (base - hc) * t_far / t_near]; from under the crown: [base, inf)
            wx_ = ox[:, None, None] - c.cyl_c[ci, 0]
            wy_ = oy[:, None, None] - c.cyl_c[ci, 1]
            b_ = dx[..., None] * wx_ + dy[..., None] * wy_
            disc_ = np.maximum(b_ * b_ - (wx_ ** 2 + wy_ ** 2 - c.cyl_r[ci] ** 2), 0)
            tn = -b_ - np.sqrt(disc_)
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(tn > _EPS, cam.height + (base - cam.height) * d / tn, 1e4)
            top = np.where(is_far, np.minimum(np.maximum(lim, base), 1e4), top)
        hgt = np.where(is_cyl, top, hgt)
        hbase = np.where(is_cyl, base, 0.0)
        nx = np.where(is_cyl, px / c.cyl_r[ci], nx)
        ny = np.where(is_cyl, py / c.cyl_r[ci], ny)
    dn = dx[..., None] * nx + dy[..., None] * ny
    flip = np.where(dn > 0, -1.0, 1.0)                   # the normal that faces the camera
    nx, ny = nx * flip, ny * flip
    cosi = np.clip(np.abs(dn), 0.15, 1.0)
    la = world.light_azimuth
    shade = 0.72 + 0.28 * np.clip(nx * np.cos(la) + ny * np.sin(la), 0, 1)

    texel = world.texel
    nl = len(c.mip_off)
    elev = _elevations(cam, h)
    tan_e = np.tan(elev).astype(np.float32)
    d_el = abs(elev[0] - elev[-1]) / max(h - 1, 1)
    fu = dsafe * (2 * np.pi / R) / (cosi * texel)
    fv = dsafe * d_el / texel
    level = np.clip(np.round(np.log2(np.maximum(np.maximum(fu, fv), 1.0))), 0, nl - 1)
    level = level.astype(np.int64)                                 # (n, R, M)
    wl = c.mip_w[level]
    base_idx = c.mip_off[level] + np.minimum(col.astype(np.int64) >> level, wl - 1)
    fog = world.fog_distance
    if fog > 0:
        fa = np.exp(-dsafe / fog)
        fshade, fadd = (shade * fa).astype(np.float32), (0.7 * (1 - fa)).astype(np.float32)
    else:
        fshade, fadd = shade.astype(np.float32), np.zeros(shade.shape, np.float32)
    hc = np.float32(cam.height)
    ceil_h = world.ceiling_height

    # first stopping event along each pixel's line of sight, over the M nearest hits:
    # an object surface (0 <= z <= height), the floor (z < 0) or the ceiling (z > ceiling)
    dd = np.where(hit, d, 1e6).astype(np.float32)[:, None, :, :]          # (n, 1, R, M)
    z = hc + dd * tan_e[None, :, None, None]                               # (n, h, R, M)
    hg = np.where(hit, hgt, -1.0).astype(np.float32)[:, None, :, :]
    hb = hbase.astype(np.float32)[:, None, :, :]
    obj = (z >= hb) & (z <= hg)
    stop = obj | (z < 0)
    if world.indoor:
        stop |= z > ceil_h
    roofed = None
    if not world.indoor and len(world.roofs):
        # a line of sight meets the ceiling plane once, at ground distance g; it stops
        # there if that point lies under a roof (World.roofs)
        up = np.flatnonzero(elev > 0)
        roofed = np.zeros((n, h, R), bool)
        gr = ((ceil_h - cam.height) / np.tan(elev[up])).astype(np.float64)
        roofed[:, up] = world.under_roof(ox[:, None, None] + gr[None, :, None] * dx[:, None, :],
                                         oy[:, None, None] + gr[None, :, None] * dy[:, None, :])
        stop |= (z > ceil_h) & roofed[..., None]
    first = np.argmax(stop, axis=-1)[..., None]                            # (n, h, R, 1)
    is_obj = np.take_along_axis(obj, first, -1)[..., 0]
    zf = np.take_along_axis(z, first, -1)[..., 0]
    # flat index of the chosen hit of every pixel into the (n, R, M) hit arrays
    hsel = ((np.arange(n)[:, None, None] * R + np.arange(R)[None, None, :]) * M
            + first[..., 0])                                                 # (n, h, R)
    lv = level.reshape(-1)[hsel]
    row = (np.maximum(zf, 0) / texel).astype(np.int64) >> lv
    row = np.minimum(row, c.mip_h[lv] - 1)
    tex = c.atlas[base_idx.reshape(-1)[hsel] + row * wl.reshape(-1)[hsel]]
    val = np.where(is_obj, tex * fshade.reshape(-1)[hsel] + fadd.reshape(-1)[hsel], 0.0)
    val = val.astype(np.float32)

    # background: floor / ground below the horizon, ceiling or sky above
    below_rows = np.flatnonzero(elev < 0)
    above_rows = np.flatnonzero(elev >= 0)
    if len(below_rows):
        sub = ~is_obj[:, below_rows]
        g = (cam.height / -np.tan(elev[below_rows])).astype(np.float32)     # (hb,)
        fxp = ox[:, None, None] + g[None, :, None] * dx[:, None, :].astype(np.float32)
        fyp = oy[:, None, None] + g[None, :, None] * dy[:, None, :].astype(np.float32)
        G = c.floor_grid.shape[0]
        ix = np.floor(fxp / world.floor_tile).astype(np.int64) % G
        iy = np.floor(fyp / world.floor_tile).astype(np.int64) % G
        base = 0.36 if world.indoor else 0.42
        if roofed is not None:  # indoor floor under the roofs of an outdoor world
            base = np.where(world.under_roof(fxp, fyp), np.float32(0.36), np.float32(0.42))
        fade = np.exp(-g / (6.0 * world.floor_tile))[None, :, None]
        fl = base + c.floor_grid[ix, iy] * fade - 0.04 * (1 - fade)
        val[:, below_rows] = np.where(sub, fl, val[:, below_rows])
    if len(above_rows):
        sub = ~is_obj[:, above_rows]
        ea = elev[above_rows]
        if roofed is not None:
            ceiling = _ceiling(ceil_h, cam.height, ea, ox, oy, dx, dy)
            A = len(c.skyline)
            ai = (np.mod(az, 2 * np.pi) / (2 * np.pi) * A).astype(np.int64) % A
            el = ea[None, :, None]
            sky = (0.82 + 0.12 * el / max(np.deg2rad(cam.elev_top), 1e-3)
                   + c.clouds[ai][:, None, :])
            sky = np.where(el < c.skyline[ai][:, None, :], c.skyline_grey[ai][:, None, :], sky)
            bg = np.where(roofed[:, above_rows], ceiling, sky)
        elif world.indoor:
            bg = _ceiling(ceil_h, cam.height, ea, ox, oy, dx, dy)
        else:
            A = len(c.skyline)
            ai = (np.mod(az, 2 * np.pi) / (2 * np.pi) * A).astype(np.int64) % A     # (n, R)
            sky_el = c.skyline[ai][:, None, :]
            el = ea[None, :, None]
            sky = (0.82 + 0.12 * el / max(np.deg2rad(cam.elev_top), 1e-3)
                   + c.clouds[ai][:, None, :])
            bg = np.where(el < sky_el, c.skyline_grey[ai][:, None, :], sky)
        val[:, above_rows] = np.where(sub, bg, val[:, above_rows])
    out = val.reshape(n, h, w, ss).mean(axis=-1)
    return np.clip(out, 0.0, 1.0).astype(np.float32)



def _ceiling(ceil_h, cam_h, ea, ox, oy, dx, dy):
    """Grey of the ceiling (``ceil_h`` m) seen at elevations ``ea`` from positions ``ox, oy``
    along directions ``dx, dy``: 0.8, with 0.18 brighter lamps in a 2 m grid, fading with
    distance (8 m)."""
    g = ((ceil_h - cam_h) / np.maximum(np.tan(ea), 1e-6)).astype(np.float32)
    cx_ = ox[:, None, None] + g[None, :, None] * dx[:, None, :]
    cy_ = oy[:, None, None] + g[None, :, None] * dy[:, None, :]
    fx = np.abs(np.mod(cx_ / 2.0, 1.0) - 0.5)
    fy = np.abs(np.mod(cy_ / 2.0, 1.0) - 0.5)
    lamp = (fx < 0.12) & (fy < 0.28)
    fade = np.exp(-g / 8.0)[None, :, None]
    return 0.8 + np.where(lamp, 0.18, 0.0) * fade

def render_batch(world: World | str, poses, size=(48, 192), rng=None,
                 camera: Camera | None = None) -> np.ndarray:
    """Render panoramas for poses (n, 3) = x, y, theta -> float32 (n, H, W) in [0, 1].

    ``rng`` (seed or Generator): when given, adds Gaussian sensor noise of the camera's
    ``noise`` level; without it the rendering is noise-free and deterministic.
    """
    world = get_world(world)
    h, w = _check_size(size)
    poses = _check_poses(poses)
    cam = camera if camera is not None else world.camera
    if not isinstance(cam, Camera):
        raise HierlocError(f"camera must be a Camera, got {type(cam).__name__}")
    per = max(1, _CHUNK_RAYS // (w * cam.supersample))
    out = np.empty((len(poses), h, w), np.float32)
    for i in range(0, len(poses), per):
        out[i:i + per] = _render_chunk(world, poses[i:i + per], h, w, cam)
    if rng is not None and cam.noise > 0:
        g = as_generator(rng)
        out += g.normal(0.0, cam.noise, size=out.shape).astype(np.float32)
        np.clip(out, 0.0, 1.0, out=out)
    return out


def render_panorama(world: World | str, x: float, y: float, theta: float, size=(48, 192),
                    rng=None, camera: Camera | None = None) -> np.ndarray:
    """Render one panorama at pose (x, y, theta) -> float32 (H, W) in [0, 1]."""
    return render_batch(world, [[x, y, theta]], size, rng=rng, camera=camera)[0]


@dataclass(frozen=True)
class Catadioptric:
    """Geometry of a simulated catadioptric (mirror) image, in pixels and radians.

    The keys of ``to_dict`` are DATASET.md's ``calibration``.  Defaults: inner radius 20,
    outer radius 100, a 6-pixel margin (a 212 x 212 image), azimuth_zero = pi/2 (the
    robot's forward direction points up in the image), counterclockwise.
    """

    radius_inner: float = 20.0
    radius_outer: float = 100.0
    margin: int = 6
    azimuth_zero: float = float(np.pi / 2)
    clockwise: bool = False

    def __post_init__(self):
        if not (0 <= self.radius_inner < self.radius_outer <= 2000):
            raise HierlocError(
                "Catadioptric needs 0 <= radius_inner < radius_outer <= 2000, got "
                f"{self.radius_inner}, {self.radius_outer}")
        if not (isinstance(self.margin, (int, np.integer)) and 0 <= self.margin <= 1000):
            raise HierlocError(f"Catadioptric.margin must be an int >= 0, got {self.margin}")

    @property
    def image_size(self) -> int:
        return int(np.ceil(2 * self.radius_outer)) + 2 * self.margin

    @property
    def center(self) -> tuple[float, float]:
        c = (self.image_size - 1) / 2.0
        return (c, c)

    def to_dict(self) -> dict:
        cx, cy = self.center
        return {"center": [cx, cy], "radius_inner": float(self.radius_inner),
                "radius_outer": float(self.radius_outer),
                "azimuth_zero": float(self.azimuth_zero), "clockwise": bool(self.clockwise)}

    def pano_size(self) -> tuple[int, int]:
        """Resolution of the intermediate panorama: the mirror's native resolution."""
        hh = max(8, int(np.ceil(self.radius_outer - self.radius_inner)))
        ww = max(16, int(np.ceil(2 * np.pi * self.radius_outer / 8.0)) * 8)
        return hh, ww

    def ocamcalib_model(self, camera: Camera | None = None):
        """The equivalent OCamCalib model (``hierloc.data.cameras.OCamModel``) of this mirror
        image seen by ``camera`` (default ``Camera()``): the same rays for every pixel.

        The annulus maps elevation linearly to radius, from ``elev_bottom`` at
        ``radius_inner`` to ``elev_top`` at ``radius_outer``, so ``invpol`` is that line
        (``rho = rho_0 + q * t``, ``t`` in radians); ``pol`` is ``f(rho) = rho * tan(t(rho))``
        fitted by least squares over ``[radius_inner, image rim]`` in the form OCamCalib
        writes, ``a0 + a2 rho^2 + ... + a8 rho^8`` (``a1 = 0``; Scaramuzza et al. 2006),
        weighted so that the residuals are ray angles (0.03 degrees at most for the default
        mirror; a lower degree leaves 0.2-1.6 degrees near the inner radius), with the
        centre ``(cy, cx)`` as row and column, identity affine terms, image ``N x N``.  Its
        z axis points up (the image centre looks down), so the azimuth runs
        counterclockwise: a clockwise mirror image has no OCamCalib equivalent and is
        refused.  The panorama's forward direction is ``azimuth_zero`` (dataset.json).
        """
        from hierloc.data.cameras import OCamModel

        if self.clockwise:
            raise HierlocError("a clockwise Catadioptric image is mirrored: OCamCalib's "
                               "right-handed model has no equivalent; use clockwise=False")
        cam = camera if camera is not None else Camera()
        top, bot = np.deg2rad(cam.elev_top), np.deg2rad(cam.elev_bottom)
        r0, r1 = self.radius_inner, self.radius_outer
        q = (r1 - r0) / (top - bot)
        invpol = (r0 - q * bot, q)
        rim = self.image_size / 2.0
        rho = np.linspace(max(r0, 1.0), rim, 400)
        t = bot + (rho - r0) / q
        if np.max(np.abs(t)) >= np.deg2rad(89):
            raise HierlocError("Catadioptric.ocamcalib_model: the rim's elevation reaches 89 "
                               "degrees; use a smaller margin or a narrower camera band")
        powers = np.array([0, 2, 3, 4, 5, 6, 7, 8])
        scale = rim            # fit in rho / rim: a well-conditioned design matrix
        wt = np.cos(t) ** 2 / rho      # d atan2(f, rho) / df: the residuals become angles
        A = (rho[:, None] / scale) ** powers[None, :] * wt[:, None]
        coef = np.linalg.lstsq(A, rho * np.tan(t) * wt, rcond=None)[0] / scale ** powers
        pol = np.zeros(9)
        pol[powers] = coef
        cx, cy = self.center
        return OCamModel(tuple(float(v) for v in pol), tuple(float(v) for v in invpol),
                         float(cy), float(cx), 1.0, 0.0, 0.0, self.image_size, self.image_size)

    def maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Source maps (panorama col, row) for every mirror pixel and the annulus mask."""
        n = self.image_size
        cx, cy = self.center
        hh, ww = self.pano_size()
        v, u = np.mgrid[0:n, 0:n].astype(np.float64)
        du, dv = u - cx, cy - v
        rho = np.hypot(du, dv)
        phi = np.arctan2(dv, du)
        a = (phi - self.azimuth_zero) * (-1.0 if self.clockwise else 1.0)
        col = np.mod(a, 2 * np.pi) / (2 * np.pi) * ww
        row = (self.radius_outer - rho) / (self.radius_outer - self.radius_inner) * hh - 0.5
        mask = (rho >= self.radius_inner) & (rho <= self.radius_outer)
        return col.astype(np.float32), row.astype(np.float32), mask


def render_catadioptric_batch(world: World | str, poses, cata: Catadioptric | None = None,
                              rng=None, camera: Camera | None = None) -> np.ndarray:
    """Render raw mirror images (n, N, N) float32 for poses (n, 3) (see module doc)."""
    world = get_world(world)
    cata = cata if cata is not None else Catadioptric()
    if not isinstance(cata, Catadioptric):
        raise HierlocError(f"cata must be a Catadioptric, got {type(cata).__name__}")
    cam = camera if camera is not None else world.camera
    hi_cam = Camera(cam.height, cam.elev_top, cam.elev_bottom, 1, cam.noise)
    hh, ww = cata.pano_size()
    poses = _check_poses(poses)
    col, row, mask = cata.maps()
    n = cata.image_size
    out = np.empty((len(poses), n, n), np.float32)
    for i in range(len(poses)):
        pano = render_batch(world, poses[i:i + 1], (hh, ww), camera=hi_cam)[0]
        pano = np.concatenate([pano, pano[:, :1]], axis=1)  # wrap for interpolation
        img = cv2.remap(pano, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out[i] = np.where(mask, img, 0.05)
    if rng is not None and cam.noise > 0:
        g = as_generator(rng)
        out += g.normal(0.0, cam.noise, size=out.shape).astype(np.float32)
        np.clip(out, 0.0, 1.0, out=out)
    return out


def render_catadioptric(world: World | str, x: float, y: float, theta: float,
                        cata: Catadioptric | None = None, rng=None,
                        camera: Camera | None = None) -> np.ndarray:
    """Render one raw mirror image (N, N) float32 at pose (x, y, theta)."""
    return render_catadioptric_batch(world, [[x, y, theta]], cata, rng=rng, camera=camera)[0]


EQUIRECT_CAP_DEG = 1.0
"""Rows nearer than this to a pole are filled from the nearest rendered row: the renderer's
camera stops short of +-89 degrees (``hierloc.sim.Camera``)."""


def render_equirectangular_batch(world: World | str, poses, width: int = 384, rng=None,
                                 camera: Camera | None = None) -> np.ndarray:
    """Render 2:1 equirectangular images (n, width / 2, width) float32 of the full sphere.

    The layout of a 360-degree camera's export (DATASET.md, ``equirectangular``): the
    robot's forward direction at the image centre (``forward_column = 0.5``), azimuth
    increasing clockwise to the right, column ``u`` at ``360 * (u + 0.5) / W - 180`` degrees
    clockwise from forward, row ``v`` at elevation ``90 - 180 * (v + 0.5) / H``.  Each image
    is a panorama of the rows within ``90 - EQUIRECT_CAP_DEG`` of the horizon, rendered with
    one ray per pixel at the pose turned by ``pi / W - pi`` and its columns reversed (the
    panorama's column ``j`` looks counterclockwise at ``2*pi*j/W``); the rows nearer the
    poles repeat the nearest rendered row.  ``rng`` adds the camera's sensor noise.
    """
    world = get_world(world)
    if not (isinstance(width, (int, np.integer)) and 8 <= width <= 8192 and width % 2 == 0):
        raise HierlocError(f"equirectangular width must be an even int in [8, 8192], got "
                           f"{width!r}")
    h = int(width) // 2
    cam = camera if camera is not None else world.camera
    if not isinstance(cam, Camera):
        raise HierlocError(f"camera must be a Camera, got {type(cam).__name__}")
    step = 180.0 / h
    cap = int(np.floor(EQUIRECT_CAP_DEG / step)) + 1     # rows skipped at each pole
    top = 90.0 - cap * step
    if h - 2 * cap < 2:
        raise HierlocError(f"equirectangular width {width} is too small")
    sphere = Camera(cam.height, top, -top, 1, cam.noise)
    poses = _check_poses(poses)
    turned = poses.copy()
    turned[:, 2] += np.pi / width - np.pi
    out = np.empty((len(poses), h, width), np.float32)
    band = render_batch(world, turned, (h - 2 * cap, width), camera=sphere)[:, :, ::-1]
    out[:, cap:h - cap] = band
    out[:, :cap] = band[:, :1]
    out[:, h - cap:] = band[:, -1:]
    if rng is not None and cam.noise > 0:
        g = as_generator(rng)
        out += g.normal(0.0, cam.noise, size=out.shape).astype(np.float32)
        np.clip(out, 0.0, 1.0, out=out)
    return out
