"""Harsh conditions of a simulated run: passers-by in the training run, other lighting in the
test run.

Jogan et al., Sect. 3.1 (outlying pixels in the training images, learnt around by robust PCA)
and Sect. 3.2 (illumination artifacts, removed by filtered eigenspaces; the homing runs of
Sect. 4 "in the presence of significant occlusions and change in illumination") need runs
in which these happen.  :func:`simulate` is :func:`hierloc.sim.paths.simulate` with two more
options:

``train_occluders=F`` (passers-by)
    a share ``occluder_share`` (default :data:`OCCLUDER_SHARE` = 0.3, the share of Jogan et
    al.'s harsh runs the project measures with) of the training frames shows people walking
    past that cover exactly ``round(F * P)`` of the ``P`` image pixels each.  The occluded
    frames come in episodes of 3-8 consecutive frames (a person stays in view for a while);
    in an episode 1-3 figures keep their grey and walk along the world's azimuth, each a
    band of azimuth from the floor up to 70-100% of the camera's band of elevation, widened
    or narrowed together until they cover exactly the fraction ``F``.  The figures are
    defined by the direction of every pixel's ray, so a mirror or an equirectangular image
    is covered the same way as a panorama (``F`` counts the pixels that see the world).
``relight`` (another time of day, the test run only)
    ``dim``: everything darker, factor ``0.6``; ``side``: a low light from azimuth ``a`` (world
    frame), factor ``1 - 0.35 cos(phi - a)`` on a pixel whose ray points at world azimuth
    ``phi`` (a surface seen looking towards the light faces away from it and is in shadow,
    one seen looking away is lit); ``sunset``: both, factor ``0.7 (1 - 0.4 cos(phi - a))``.
    ``side`` and ``sunset`` also render the test run again with the world's light from ``a``,
    so that every object surface is shaded by its own normal
    (:func:`hierloc.sim.render.render_batch`, ``World.light_azimuth``).  The factors are fixed
    in the world: the same place seen with another heading is lit the same way.  ``a`` is
    drawn from the seed (the same seed, the same light).  Pixels are clipped to [0, 1].

Both are recorded in the run's ``meta["conditions"]`` (dataset.json): the occluded training
frames (rows), the fraction, the light's azimuth and factors.  The datasets are ordinary
dataset folders (docs/DATASET.md).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from hierloc._util import HierlocError
from hierloc.sim import paths as _paths
from hierloc.sim.catalog import get_world

__all__ = ["OCCLUDER_SHARE", "RELIGHTS", "Relight", "relight_factors", "passers_by", "simulate",
           "view_directions"]

OCCLUDER_SHARE = 0.3
"""Share of the training frames with passers-by (``train_occluders``)."""

_KEY_OCCLUDERS = 2801    # SeedSequence keys of the two conditions' own streams
_KEY_RELIGHT = 2802


@dataclass(frozen=True)
class Relight:
    """A lighting change fixed in the world: factor ``gain * (1 - directional * cos(phi -
    azimuth))`` on a pixel whose ray points at world azimuth ``phi``; ``rerender``: the object
    surfaces are shaded again with the world's light from ``azimuth``."""

    name: str
    gain: float
    directional: float
    rerender: bool


RELIGHTS = {
    "none": Relight("none", 1.0, 0.0, False),
    "dim": Relight("dim", 0.6, 0.0, False),
    "side": Relight("side", 1.0, 0.35, True),
    "sunset": Relight("sunset", 0.7, 0.4, True),
}


def _check_fraction(v, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise HierlocError(f"{what} must be a number in [0, 1), got {v!r}") from None
    if not (np.isfinite(f) and 0.0 <= f < 1.0):
        raise HierlocError(f"{what} must be a fraction in [0, 1), got {v!r}")
    return f


def _stream(seed, key: int) -> np.random.Generator:
    """A generator of its own for one condition, from the run's seed (an int) and ``key``."""
    if isinstance(seed, np.random.Generator):
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
            [int(seed.integers(0, 2 ** 31)), key])))
    s = 0 if seed is None else int(seed)
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([s, key])))


# ----------------------------------------------------------------------------- geometry
def view_directions(shape, meta: dict, camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pixel's ray in the robot frame: azimuth (radians counterclockwise from forward),
    elevation (radians) and whether it sees the world, each (H, W), for the images of a
    simulated run (``meta["projection"]``: ``panoramic``, ``equirectangular``, or the mirror
    images of ``catadioptric`` / ``ocamcalib``, ``meta["calibration"]`` or
    ``meta["mirror"]``); ``camera`` the world's :class:`~hierloc.sim.world.Camera`."""
    h, w = (int(v) for v in shape)
    top, bot = np.deg2rad(camera.elev_top), np.deg2rad(camera.elev_bottom)
    proj = str(meta.get("projection", "panoramic"))
    if proj == "panoramic":
        az = np.broadcast_to(2 * np.pi * np.arange(w)[None, :] / w, (h, w))
        el = np.broadcast_to((top - (np.arange(h) + 0.5) / h * (top - bot))[:, None], (h, w))
        return az.copy(), el.copy(), np.ones((h, w), bool)
    if proj == "equirectangular":
        az = -np.deg2rad(360.0 * (np.arange(w) + 0.5) / w - 180.0)
        el = np.deg2rad(90.0 - 180.0 * (np.arange(h) + 0.5) / h)
        return (np.broadcast_to(az[None, :], (h, w)).copy(),
                np.broadcast_to(el[:, None], (h, w)).copy(), np.ones((h, w), bool))
    cal = meta.get("mirror") or meta.get("calibration")
    if proj not in ("catadioptric", "ocamcalib") or not isinstance(cal, dict) \
            or "radius_outer" not in cal:
        raise HierlocError(f"conditions: no pixel directions for {proj!r} images")
    cx, cy = cal["center"]
    r0, r1 = float(cal["radius_inner"]), float(cal["radius_outer"])
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    du, dv = u - cx, cy - v
    rho = np.hypot(du, dv)
    az = (np.arctan2(dv, du) - float(cal["azimuth_zero"])) * (-1.0 if cal.get("clockwise")
                                                              else 1.0)
    el = top - (r1 - rho) / (r1 - r0) * (top - bot)
    return np.mod(az, 2 * np.pi), el, (rho >= r0) & (rho <= r1)


def _wrap(a):
    return np.mod(np.asarray(a) + np.pi, 2 * np.pi) - np.pi


# ----------------------------------------------------------------------------- passers-by
def _episodes(n: int, total: int, rng) -> list[np.ndarray]:
    """``total`` of ``range(n)`` as runs of 3-8 consecutive frames (the last one shorter if
    need be), separated by at least one free frame where there is room."""
    if total == 0:
        return []
    lengths = []
    while sum(lengths) < total:
        lengths.append(int(rng.integers(3, 9)))
    lengths[-1] -= sum(lengths) - total
    free = n - total
    k = len(lengths)
    inner = min(k - 1, free)                       # one free frame between episodes
    gaps = np.zeros(k + 1, np.int64)
    gaps[1:k][:inner] = 1
    extra = free - inner
    gaps += np.bincount(rng.integers(0, k + 1, size=extra), minlength=k + 1) if extra else 0
    order = rng.permutation(k)
    out, at = [], int(gaps[0])
    for i, j in enumerate(order):
        out.append(np.arange(at, at + lengths[j]))
        at += lengths[j] + int(gaps[i + 1])
    return out


def passers_by(images, headings, fraction: float, share: float, rng, directions) -> tuple:
    """Cover ``fraction`` of the world-seeing pixels of a ``share`` of ``images`` (n, H, W)
    with passers-by (module docstring); ``headings`` (n,) the robot's world heading per
    frame, ``directions`` :func:`view_directions`.  Returns (images, frames (k,) occluded,
    mask (n, H, W) True on covered pixels)."""
    imgs = np.array(images, dtype=np.float32, copy=True)
    n = imgs.shape[0]
    az, el, valid = directions
    P = int(valid.sum())
    target = int(round(fraction * P))
    mask = np.zeros(imgs.shape, bool)
    if target == 0 or share == 0:
        return imgs, np.zeros(0, np.int64), mask
    total = int(round(share * n))
    ep = _episodes(n, total, rng)
    vflat = np.flatnonzero(valid.reshape(-1))
    azv, elv = az.reshape(-1)[vflat], el.reshape(-1)[vflat]
    lo, hi = float(elv.min()), float(elv.max())
    for frames in ep:
        m = int(rng.integers(1, 4))
        centre = rng.uniform(-np.pi, np.pi, size=m)          # world azimuth at the start
        speed = rng.uniform(-0.12, 0.12, size=m)              # radians per frame
        width = rng.uniform(0.5, 1.5, size=m)                 # relative widths
        tops = lo + rng.uniform(0.7, 1.0, size=m) * (hi - lo)
        grey = rng.uniform(0.05, 0.9, size=m).astype(np.float32)
        for t, f in enumerate(frames):
            rel = _wrap(azv[:, None] - (centre + speed * t - headings[f])[None, :])
            key = np.abs(rel) / width[None, :]                   # (P, m)
            above = elv[:, None] > tops[None, :]
            key = np.where(above, 10.0 * np.pi + key + (elv[:, None] - tops[None, :]), key)
            who = np.argmin(key, axis=1)
            kmin = key[np.arange(key.shape[0]), who]
            # lowest key first, the pixels nearer the floor first on ties
            take = np.lexsort((elv, kmin))[:target]
            pix = vflat[take]
            flat = imgs[f].reshape(-1)
            noise = rng.normal(0.0, 0.02, size=pix.size).astype(np.float32)
            flat[pix] = np.clip(grey[who[take]] + noise, 0.0, 1.0)
            mask[f].reshape(-1)[pix] = True
    return imgs, np.sort(np.concatenate(ep)).astype(np.int64), mask


# ----------------------------------------------------------------------------- lighting
def relight_factors(headings, light_azimuth: float, relight: Relight, directions) -> np.ndarray:
    """The factors (n, H, W) of ``relight`` for frames of world headings ``headings`` (n,)."""
    az, _, valid = directions
    phi = np.asarray(headings, np.float64)[:, None, None] + az[None]
    f = relight.gain * (1.0 - relight.directional * np.cos(phi - light_azimuth))
    return np.where(valid[None], f, 1.0).astype(np.float32)


def _check_relight(relight) -> Relight:
    if not isinstance(relight, str) or relight not in RELIGHTS:
        raise HierlocError(f"relight must be one of {', '.join(RELIGHTS)}, got {relight!r}")
    return RELIGHTS[relight]


# ----------------------------------------------------------------------------- simulate
def simulate(world, seed=0, size=(48, 192), catadioptric=False, kidnaps: int = 0,
             n_test: int | None = None, *, train_occluders: float = 0.0,
             occluder_share: float = OCCLUDER_SHARE, relight: str = "none", **kwargs):
    """:func:`hierloc.sim.paths.simulate` (the same arguments) with passers-by in the
    training run (``train_occluders``: the fraction each occluded frame is covered, 0 = none;
    ``occluder_share``: the share of training frames occluded) and the test run under other
    lighting (``relight``: ``none``, ``dim``, ``side`` or ``sunset``); see the module
    docstring.  Without either, the very run of :func:`hierloc.sim.paths.simulate`."""
    frac = _check_fraction(train_occluders, "train_occluders")
    share = float(occluder_share) if isinstance(occluder_share, (int, float)) else None
    if share is None or isinstance(occluder_share, bool) or not 0.0 < share <= 1.0:
        raise HierlocError(f"occluder_share must be a fraction in (0, 1], got "
                           f"{occluder_share!r}")
    light = _check_relight(relight)
    run = _paths.simulate(world, seed, size, catadioptric, kidnaps, n_test, **kwargs)
    if frac == 0.0 and light.name == "none":
        return run
    w = get_world(world)
    conditions: dict = {}
    kind, cata = _paths._camera(kwargs.get("camera", "panoramic"), catadioptric)
    meta = dict(run.meta)
    if cata is not None and "radius_outer" not in meta.get("calibration", {}):
        meta["mirror"] = cata.to_dict()          # ocamcalib: the mirror's own geometry
    directions = view_directions(run.images.shape[1:], meta, w.camera)
    images = run.images.copy()
    train = np.flatnonzero(run.split == "train")
    test = np.flatnonzero(run.split == "test")
    if frac > 0.0:
        imgs, frames, _ = passers_by(images[train], run.poses[train, 2], frac, share,
                                     _stream(seed, _KEY_OCCLUDERS), directions)
        images[train] = imgs
        conditions["train_occluders"] = {
            "fraction": frac, "share": share, "frames": [int(train[f]) for f in frames]}
    if light.name != "none":
        rng = _stream(seed, _KEY_RELIGHT)
        la = float(rng.uniform(-np.pi, np.pi))
        base = images[test]
        if light.rerender and len(test):
            lit = copy.copy(w)
            lit.light_azimuth = la
            noise = rng if kwargs.get("noise", True) else None
            base, _, _ = _paths._render(lit, run.poses[test], size, (kind, cata), noise, {})
        fac = relight_factors(run.poses[test, 2], la, light, directions)
        images[test] = np.clip(base * fac, 0.0, 1.0)
        conditions["relight"] = {"mode": light.name, "gain": light.gain,
                                 "directional": light.directional, "light_azimuth": la,
                                 "rerendered": bool(light.rerender)}
    run.meta = {**run.meta, "conditions": conditions}
    run.images = images
    if kind == "panoramic":
        run.panoramas = images
    return run
