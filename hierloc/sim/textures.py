"""Procedural, seeded surface textures for the simulated worlds.

Stands in for the real environments of Štivec et al. Sec. 3 (an office around a table,
an unstructured outdoor path, a campus around a faculty building) and the indoor
homing environment of Jogan et al. Sec. 4: every surface gets a grey-level texture with
both low-frequency content (wide patches, doors, windows, posters) and
high-frequency content (books, fence posts, bark, fine stripes), so that
appearance changes fast near objects and slowly in open space.

A texture is an array ``(Nv, Nu)``: row ``i`` covers heights ``[i, i+1) * texel``
metres above the floor, column ``k`` covers ``[k, k+1) * texel`` metres of arc
length along the surface.  Values are in [0, 1].
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError

__all__ = ["TEXTURE_KINDS", "make_texture"]


def _patches(n: int, texel: float, rng, mean_w: float, lo: float, hi: float) -> np.ndarray:
    """Piecewise-constant grey patches along u with widths ~ Exp(mean_w) metres."""
    out = np.empty(n, np.float32)
    k = 0
    while k < n:
        w = max(2, int(rng.exponential(mean_w) / texel) + 1)
        out[k:k + w] = rng.uniform(lo, hi)
        k += w
    return out


def _stripes(n: int, texel: float, rng, min_w: float, max_w: float, amp: float) -> np.ndarray:
    """Zero-mean stripes of random width in [min_w, max_w] metres and random sign."""
    out = np.empty(n, np.float32)
    k = 0
    while k < n:
        w = max(1, int(rng.uniform(min_w, max_w) / texel))
        out[k:k + w] = rng.uniform(-amp, amp)
        k += w
    return out


def _smooth_noise(shape: tuple[int, int], rng, cell: int, amp: float) -> np.ndarray:
    """Bilinearly interpolated random grid noise with cell size ``cell`` texels."""
    nv, nu = shape
    gv, gu = nv // cell + 2, nu // cell + 2
    grid = rng.uniform(-amp, amp, size=(gv, gu)).astype(np.float32)
    v = np.arange(nv) / cell
    u = np.arange(nu) / cell
    v0, u0 = v.astype(int), u.astype(int)
    fv, fu = (v - v0)[:, None], (u - u0)[None, :]
    g00 = grid[v0][:, u0]
    g01 = grid[v0][:, u0 + 1]
    g10 = grid[v0 + 1][:, u0]
    g11 = grid[v0 + 1][:, u0 + 1]
    return (g00 * (1 - fv) * (1 - fu) + g01 * (1 - fv) * fu + g10 * fv * (1 - fu)
            + g11 * fv * fu).astype(np.float32)


def _rect(tex: np.ndarray, texel: float, u0: float, u1: float, z0: float, z1: float, val):
    """Paint ``val`` (scalar or array broadcastable to the block) into a metric rectangle."""
    a, b = int(u0 / texel), int(np.ceil(u1 / texel))
    c, d = int(z0 / texel), int(np.ceil(z1 / texel))
    a, c = max(a, 0), max(c, 0)
    b, d = min(b, tex.shape[1]), min(d, tex.shape[0])
    if a < b and c < d:
        if np.ndim(val) == 0:
            tex[c:d, a:b] = val
        else:
            val = np.asarray(val)
            ri = np.minimum(np.arange(d - c), val.shape[0] - 1)
            ci = np.minimum(np.arange(b - a), val.shape[1] - 1)
            tex[c:d, a:b] = val[ri][:, ci]


def _poster(rng, texel: float, w: float, h: float) -> np.ndarray:
    nv, nu = max(1, int(np.ceil(h / texel))), max(1, int(np.ceil(w / texel)))
    base = rng.uniform(0.1, 0.95)
    p = np.full((nv, nu), base, np.float32)
    p += _smooth_noise((nv, nu), rng, max(2, int(0.15 / texel)), 0.25)
    for _ in range(rng.integers(1, 4)):  # a few blocks of contrasting grey
        bu = rng.uniform(0, w * 0.7)
        bz = rng.uniform(0, h * 0.7)
        _rect(p, texel, bu, bu + rng.uniform(0.1, w * 0.5), bz, bz + rng.uniform(0.05, h * 0.4),
              rng.uniform(0.0, 1.0))
    p += _stripes(nu, texel, rng, 0.01, 0.04, 0.08)[None, :]
    p[:1, :] = p[-1:, :] = p[:, :1] = p[:, -1:] = 0.15  # frame
    return p


def _wall(tex, texel, rng, length, height, windows: bool, doors: bool, posters: bool):
    nv, nu = tex.shape
    tex[:] = _patches(nu, texel, rng, 1.5, 0.45, 0.8)[None, :]
    tex += _smooth_noise(tex.shape, rng, max(2, int(0.5 / texel)), 0.06)
    tex += _stripes(nu, texel, rng, 0.02, 0.08, 0.015)[None, :]
    _rect(tex, texel, 0, length, 0, 0.1, rng.uniform(0.15, 0.3))  # baseboard
    u = rng.uniform(0.2, 1.5)
    while u < length - 0.5:
        r = rng.random()
        if doors and r < 0.15 and u + 1.0 < length:
            _rect(tex, texel, u, u + 0.9, 0, 2.05, rng.uniform(0.15, 0.35))
            _rect(tex, texel, u + 0.75, u + 0.82, 0.95, 1.05, 0.9)  # handle
            u += 0.9
        elif windows and r < 0.55 and u + 1.4 < length:
            w = rng.uniform(0.8, 1.4)
            _rect(tex, texel, u - 0.05, u + w + 0.05, 0.85, 2.25, 0.2)
            glass = 0.92 + _smooth_noise((int(1.3 / texel) + 1, int(w / texel) + 1), rng,
                                         max(2, int(0.2 / texel)), 0.05)
            _rect(tex, texel, u, u + w, 0.9, 2.2, glass)
            _rect(tex, texel, u + w / 2 - 0.03, u + w / 2 + 0.03, 0.9, 2.2, 0.25)
            u += w
        elif posters and r < 0.85:
            w, h = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.9)
            z = rng.uniform(1.0, max(1.05, min(2.2, height - 0.2) - h))
            _rect(tex, texel, u, u + w, z, z + h, _poster(rng, texel, w, h))
            u += w
        u += rng.exponential(1.2) + 0.2


def _shelf(tex, texel, rng, length, height):
    nv, nu = tex.shape
    tex[:] = rng.uniform(0.15, 0.3)
    z = 0.1
    while z < height - 0.1:
        hrow = rng.uniform(0.28, 0.4)
        books = _patches(nu, texel, rng, 0.04, 0.1, 0.95)
        gaps = _patches(nu, texel, rng, 0.5, 0.0, 1.0) < 0.25
        books[gaps] = 0.12
        top = min(z + hrow - 0.03, height)
        _rect(tex, texel, 0, length, z, top, np.broadcast_to(books, (nv, nu)))
        _rect(tex, texel, 0, length, top, top + 0.03, rng.uniform(0.5, 0.7))
        z = top + 0.03
    _rect(tex, texel, 0, 0.04, 0, height, 0.55)
    _rect(tex, texel, length - 0.04, length, 0, height, 0.55)


def _furniture(tex, texel, rng, length, height, kind):
    nv, nu = tex.shape
    base = rng.uniform(0.25, 0.7)
    tex[:] = base + _smooth_noise(tex.shape, rng, max(2, int(0.3 / texel)), 0.05)
    if kind == "table":
        tex[:] = 0.12 + _smooth_noise(tex.shape, rng, max(2, int(0.4 / texel)), 0.04)
        _rect(tex, texel, 0, length, height - 0.05, height, base)  # table top edge
        for u in np.linspace(0.03, length - 0.08, max(2, int(length / 0.8) + 1)):  # legs, chairs
            _rect(tex, texel, u, u + 0.05, 0, height, 0.6)
        u = rng.uniform(0.1, 0.5)
        while u < length - 0.5:
            _rect(tex, texel, u, u + 0.45, 0.0, 0.45, rng.uniform(0.3, 0.8))  # chair backs
            u += rng.uniform(0.6, 1.2)
    elif kind == "cabinet":
        step = rng.uniform(0.35, 0.6)
        for u in np.arange(step, length, step):
            _rect(tex, texel, u - 0.01, u + 0.01, 0.05, height - 0.02, base - 0.2)
            _rect(tex, texel, u - 0.08, u - 0.04, height * 0.55, height * 0.6, 0.9)
        _rect(tex, texel, 0, length, 0, 0.06, 0.1)
    elif kind == "box":
        tex += _stripes(nu, texel, rng, 0.05, 0.3, 0.15)[None, :]


def _tree(tex, texel, rng, height):
    nv, nu = tex.shape
    trunk = min(height, rng.uniform(1.8, 3.0))
    bark = rng.uniform(0.15, 0.35) + _stripes(nu, texel, rng, 0.02, 0.06, 0.08)[None, :]
    bark = bark + _smooth_noise(tex.shape, rng, max(2, int(0.3 / texel)), 0.05)
    crown = rng.uniform(0.3, 0.5) + _smooth_noise(tex.shape, rng, max(2, int(0.25 / texel)),
                                                  0.2)
    crown += _smooth_noise(tex.shape, rng, 1, 0.1)
    zt = int(trunk / texel)
    tex[:zt] = bark[:zt]
    tex[zt:] = crown[zt:]


def _crown(tex, texel, rng):
    """Foliage: clumps of leaves at several scales, darker towards the bottom."""
    nv, nu = tex.shape
    tex[:] = rng.uniform(0.25, 0.45)
    for cell, amp in ((0.8, 0.12), (0.3, 0.1), (0.1, 0.08)):
        tex += _smooth_noise(tex.shape, rng, max(1, int(cell / texel)), amp)
    tex += _smooth_noise(tex.shape, rng, 1, 0.06)


def _building(tex, texel, rng, length, height):
    nv, nu = tex.shape
    tex[:] = _patches(nu, texel, rng, 6.0, 0.45, 0.7)[None, :]
    tex += _smooth_noise(tex.shape, rng, max(2, int(1.0 / texel)), 0.05)
    tex += _stripes(nu, texel, rng, 0.05, 0.2, 0.02)[None, :]
    floor_h = rng.uniform(2.8, 3.6)
    spacing = rng.uniform(2.0, 3.5)
    ww = rng.uniform(0.8, 1.6)
    glass = rng.uniform(0.1, 0.35)
    u = rng.uniform(0.5, spacing)
    while u < length - ww:
        if rng.random() < 0.08:  # an entrance
            _rect(tex, texel, u, u + 2.0, 0, 2.5, 0.1)
            u += 2.0 + spacing
            continue
        if rng.random() < 0.1:  # a drainpipe or column
            _rect(tex, texel, u, u + 0.15, 0, height, 0.3)
        z = 0.9
        while z + 1.5 < height:
            _rect(tex, texel, u, u + ww, z, z + 1.5, glass + rng.uniform(-0.05, 0.25))
            z += floor_h
        u += spacing
    _rect(tex, texel, 0, length, 0, 0.4, rng.uniform(0.3, 0.4))  # plinth
    _rect(tex, texel, 0, length, height - 0.5, height, rng.uniform(0.6, 0.8))  # roof edge


def _car(tex, texel, rng, length, height):
    nv, nu = tex.shape
    body = rng.uniform(0.2, 0.9)
    tex[:] = body + _smooth_noise(tex.shape, rng, max(2, int(0.4 / texel)), 0.05)
    _rect(tex, texel, 0, length, 0, 0.25, 0.08)  # under the car
    _rect(tex, texel, 0, length, 0.95, min(height - 0.08, 1.4), 0.12)  # windows
    _rect(tex, texel, 0, length, 0.6, 0.65, min(body + 0.2, 1.0))  # trim line
    side = length / 2
    for u in (side * 0.18, side * 0.78, side * 1.18, side * 1.78):  # wheels on the long sides
        _rect(tex, texel, u, u + 0.6, 0, 0.6, 0.05)


def _fence(tex, texel, rng, length, height):
    nv, nu = tex.shape
    tex[:] = 0.75  # background seen through (approximation: bright)
    tex += _smooth_noise(tex.shape, rng, max(2, int(1.0 / texel)), 0.1)
    period = rng.uniform(0.12, 0.25)
    for u in np.arange(0, length, period):
        _rect(tex, texel, u, u + 0.04, 0, height, 0.25)
    _rect(tex, texel, 0, length, height - 0.06, height, 0.2)
    _rect(tex, texel, 0, length, 0.15, 0.2, 0.2)


def _hedge(tex, texel, rng):
    tex[:] = rng.uniform(0.2, 0.35)
    tex += _smooth_noise(tex.shape, rng, max(2, int(0.3 / texel)), 0.12)
    tex += _smooth_noise(tex.shape, rng, 1, 0.08)


def _tiles(tex, texel, rng, length, height):
    """Square tiles of side 0.15-0.3 m with dark grout, each tile its own grey."""
    nv, nu = tex.shape
    side = rng.uniform(0.15, 0.3)
    lo = rng.uniform(0.45, 0.7)
    k = max(1, int(round(side / texel)))
    tiles = rng.uniform(lo, lo + 0.25, size=(nv // k + 1, nu // k + 1)).astype(np.float32)
    tex[:] = tiles[np.arange(nv) // k][:, np.arange(nu) // k]
    grout = (np.arange(nu) % k == 0)[None, :] | (np.arange(nv) % k == 0)[:, None]
    tex[grout] = lo - 0.25
    top = rng.uniform(1.2, min(2.0, height))  # tiled up to a band, plain above
    _rect(tex, texel, 0, length, top, height, rng.uniform(0.6, 0.85))
    _rect(tex, texel, 0, length, top, top + 0.06, rng.uniform(0.1, 0.3))


def _brick(tex, texel, rng, length, height):
    """Staggered bricks (0.2-0.3 m x 0.06-0.09 m) with light mortar."""
    nv, nu = tex.shape
    bh = max(2, int(rng.uniform(0.06, 0.09) / texel))
    bw = max(3, int(rng.uniform(0.2, 0.3) / texel))
    base = rng.uniform(0.2, 0.45)
    rows = np.arange(nv) // bh
    u = np.arange(nu)[None, :] + (rows[:, None] % 2) * (bw // 2)
    ids = rows[:, None] * (nu // bw + 2) + u // bw
    vals = base + rng.uniform(-0.08, 0.08, size=int(ids.max()) + 1).astype(np.float32)
    tex[:] = vals[ids]
    mortar = (np.arange(nv) % bh == 0)[:, None] | (u % bw == 0)
    tex[mortar] = base + 0.3


def _panel(tex, texel, rng, length, height):
    """Wainscot: vertical boards up to 0.9-1.2 m, a light plain wall with pictures above."""
    nv, nu = tex.shape
    top = rng.uniform(0.9, 1.2)
    tex[:] = rng.uniform(0.65, 0.85) + _smooth_noise(tex.shape, rng, max(2, int(0.6 / texel)),
                                                     0.04)
    boards = rng.uniform(0.2, 0.4) + _stripes(nu, texel, rng, 0.08, 0.16, 0.06)
    _rect(tex, texel, 0, length, 0, top, np.broadcast_to(boards, (nv, nu)))
    _rect(tex, texel, 0, length, top, top + 0.05, rng.uniform(0.05, 0.2))
    u = rng.uniform(0.3, 1.5)
    while u < length - 0.8:
        w, h = rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.6)
        z = rng.uniform(top + 0.3, max(top + 0.35, min(2.2, height - 0.1) - h))
        _rect(tex, texel, u, u + w, z, z + h, _poster(rng, texel, w, h))
        u += w + rng.exponential(1.5) + 0.4


def _wallpaper(tex, texel, rng, length, height):
    """A periodic vertical pattern (period 0.08-0.3 m) with a repeating motif, and posters."""
    nv, nu = tex.shape
    per = rng.uniform(0.08, 0.3)
    u = np.arange(nu) * texel
    z = np.arange(nv) * texel
    motif = np.sin(2 * np.pi * u / per)[None, :] * np.cos(2 * np.pi * z / (per * 1.5))[:, None]
    tex[:] = rng.uniform(0.4, 0.7) + rng.uniform(0.06, 0.14) * motif
    tex += _stripes(nu, texel, rng, per / 4, per / 2, 0.03)[None, :]
    _rect(tex, texel, 0, length, 0, 0.1, rng.uniform(0.1, 0.25))  # baseboard
    u0 = rng.uniform(0.5, 2.0)
    while u0 < length - 1.0:
        w, h = rng.uniform(0.4, 1.0), rng.uniform(0.4, 0.8)
        zz = rng.uniform(1.0, max(1.05, min(2.2, height - 0.2) - h))
        _rect(tex, texel, u0, u0 + w, zz, zz + h, _poster(rng, texel, w, h))
        u0 += w + rng.exponential(2.0) + 0.5


def _concrete(tex, texel, rng, length, height):
    """Raw concrete: mottled mid grey with formwork joints every 0.9-1.5 m and tie holes."""
    nv, nu = tex.shape
    tex[:] = rng.uniform(0.45, 0.6)
    for cell, amp in ((1.0, 0.06), (0.2, 0.05), (0.05, 0.03)):
        tex += _smooth_noise(tex.shape, rng, max(1, int(cell / texel)), amp)
    pw, ph = rng.uniform(0.9, 1.5), rng.uniform(0.6, 1.2)
    for u in np.arange(pw, length, pw):
        _rect(tex, texel, u, u + 0.02, 0, height, 0.3)
        for zz in np.arange(ph / 2, height, ph):
            _rect(tex, texel, u - pw / 2, u - pw / 2 + 0.03, zz, zz + 0.03, 0.2)
    for zz in np.arange(ph, height, ph):
        _rect(tex, texel, 0, length, zz, zz + 0.02, 0.35)


_WALL_STYLES = {"tiles": _tiles, "brick": _brick, "panel": _panel, "wallpaper": _wallpaper,
                "concrete": _concrete}

TEXTURE_KINDS = ("wall", "window_wall", "plain_wall", "shelf", "table", "cabinet", "box",
                 "plant", "tree", "crown", "building", "car", "fence", "hedge", "pillar", "room_a",
                 "room_b", "room_c", "tiles", "brick", "panel", "wallpaper", "concrete")


def make_texture(kind: str, length: float, height: float, texel: float,
                 rng: np.random.Generator) -> np.ndarray:
    """A ``(ceil(height/texel), ceil(length/texel))`` float32 texture of ``kind`` in [0, 1]."""
    if kind not in TEXTURE_KINDS:
        raise HierlocError(f"unknown texture kind {kind!r}; known: {', '.join(TEXTURE_KINDS)}")
    if not (length > 0 and height > 0 and texel > 0):
        raise HierlocError(
            f"texture needs positive length, height and texel, got {length}, {height}, {texel}")
    nv = max(1, int(np.ceil(height / texel)))
    nu = max(2, int(np.ceil(length / texel)))
    tex = np.zeros((nv, nu), np.float32)
    if kind == "wall":
        _wall(tex, texel, rng, length, height, windows=False, doors=True, posters=True)
    elif kind == "window_wall":
        _wall(tex, texel, rng, length, height, windows=True, doors=False, posters=True)
    elif kind == "plain_wall":
        _wall(tex, texel, rng, length, height, windows=False, doors=False, posters=False)
    elif kind in ("room_a", "room_b", "room_c"):
        # three clearly distinct room styles: bright/wide, dark/stripy, mid/posters
        if kind == "room_a":
            tex[:] = _patches(nu, texel, rng, 2.0, 0.7, 0.9)[None, :]
            tex += _stripes(nu, texel, rng, 0.3, 0.6, 0.08)[None, :]
        elif kind == "room_b":
            tex[:] = _patches(nu, texel, rng, 0.3, 0.15, 0.45)[None, :]
            tex += _stripes(nu, texel, rng, 0.03, 0.1, 0.12)[None, :]
            for z in np.arange(0.3, height, 0.5):
                _rect(tex, texel, 0, length, z, z + 0.05, 0.75)
        else:
            _wall(tex, texel, rng, length, height, windows=False, doors=False, posters=True)
            tex -= 0.1
            tex += _smooth_noise(tex.shape, rng, max(2, int(0.2 / texel)), 0.1)
    elif kind == "shelf":
        _shelf(tex, texel, rng, length, height)
    elif kind in ("table", "cabinet", "box"):
        _furniture(tex, texel, rng, length, height, kind)
    elif kind in ("plant", "tree"):
        _tree(tex, texel, rng, height)
    elif kind == "crown":
        _crown(tex, texel, rng)
    elif kind == "pillar":
        tex[:] = rng.uniform(0.5, 0.8)
        tex += _smooth_noise(tex.shape, rng, max(2, int(0.2 / texel)), 0.05)
        _rect(tex, texel, 0, length, 1.2, 1.6, rng.uniform(0.05, 0.3))  # a sign band
    elif kind == "building":
        _building(tex, texel, rng, length, height)
    elif kind == "car":
        _car(tex, texel, rng, length, height)
    elif kind == "fence":
        _fence(tex, texel, rng, length, height)
    elif kind == "hedge":
        _hedge(tex, texel, rng)
    elif kind in _WALL_STYLES:
        _WALL_STYLES[kind](tex, texel, rng, length, height)
    return np.clip(tex, 0.0, 1.0).astype(np.float32)
