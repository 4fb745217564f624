"""Image perturbations: occlusion and illumination changes.

Occlusion follows Štivec et al. Sec. 3.2: "randomly generated rectangular areas which were
filled with randomly generated pixel values", at a given fraction of the image area
(0 %, 15 %, ... 75 % in Fig. 15-17).  Illumination changes (global gain, a gradient
across the image, soft shadows) are the nuisances Jogan et al. (Sec. 3, robust and
illumination-insensitive eigenspaces) is built to withstand.

Both are pure functions of the input and a ``numpy.random.Generator``; they return
new arrays and work on one image (H, W) or a batch (n, H, W).
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError, as_generator

__all__ = ["occlude", "illuminate"]


def _as_images(image, what: str) -> tuple[np.ndarray, bool]:
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[-1] < 1 or img.shape[-2] < 1:
        raise HierlocError(f"{what}: expected an image (H, W) or a batch (n, H, W), "
                           f"got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.number):
        raise HierlocError(f"{what}: expected numeric pixels, got dtype {img.dtype}")
    single = img.ndim == 2
    return (img[None] if single else img).astype(np.float32), single


def _occlude_one(img: np.ndarray, fraction: float, rng, fill: str, n_rects: int | None):
    h, w = img.shape
    total = h * w
    target = int(round(fraction * total))
    mask = np.zeros((h, w), bool)
    out = img.copy()
    if target == 0:
        return out, mask
    # typical rectangle side so that about n_rects rectangles cover the target
    k = n_rects if n_rects is not None else int(rng.integers(2, 7))
    covered = 0
    lo = float(np.min(img)) if img.size else 0.0
    hi = float(np.max(img)) if img.size else 1.0
    lo, hi = min(lo, 0.0), max(hi, 1.0)
    tries = 0
    while covered < target:
        tries += 1
        remaining = target - covered
        if tries >= k:  # the k-th rectangle (and any after it) takes what remains
            area = float(remaining)
        else:
            area = min(max(1.0, (target / k) * rng.uniform(0.5, 1.5)), float(remaining))
        aspect = rng.uniform(0.3, 3.0)
        rh = int(np.clip(round(np.sqrt(area / aspect)), 1, h))
        rw = int(np.clip(round(area / max(rh, 1)), 1, w))
        # anchor the rectangle on a random uncovered pixel so every one adds area
        free_r, free_c = np.nonzero(~mask)
        j = int(rng.integers(0, len(free_r)))
        r0 = int(np.clip(free_r[j] - rng.integers(0, rh), 0, h - rh))
        c0 = int(np.clip(free_c[j] - rng.integers(0, rw), 0, w - rw))
        block = mask[r0:r0 + rh, c0:c0 + rw]
        new = int(rh * rw - block.sum())
        if new == 0:
            continue
        if covered + new > target:
            # trim the rectangle column by column/row by row until it fits exactly
            free = ~block
            flat_r, flat_c = np.nonzero(free)
            order = np.lexsort((flat_r, flat_c))  # fill the block in column-major order
            take = target - covered
            rr = flat_r[order[:take]] + r0
            cc = flat_c[order[:take]] + c0
            sel = np.zeros((h, w), bool)
            sel[rr, cc] = True
        else:
            sel = np.zeros((h, w), bool)
            sel[r0:r0 + rh, c0:c0 + rw] = True
            sel &= ~mask
        if fill == "const":
            out[sel] = rng.uniform(lo, hi)
        else:
            out[sel] = rng.uniform(lo, hi, size=int(sel.sum()))
        mask |= sel
        covered = int(mask.sum())
    return out, mask


def occlude(image, fraction: float, rng=None, fill: str = "const",
            n_rects: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cover ``fraction`` of the image area with random rectangles.

    Rectangles are added (and the last one trimmed) until their union covers exactly
    ``round(fraction * H * W)`` pixels.  ``fill="const"``: each rectangle one random grey;
    ``fill="noise"``: random pixel values (Štivec et al. Sec. 3.2).  ``n_rects``: about how
    many rectangles share the area (default 2..6 at random).  Returns (image, mask) with
    the mask True on covered pixels, both shaped like the input; a batch gets
    independent rectangles per image.
    """
    imgs, single = _as_images(image, "occlude")
    try:
        fraction = float(fraction)
    except (TypeError, ValueError):
        raise HierlocError(f"occlude: fraction must be a number in [0, 1), got {fraction!r}") \
            from None
    if not (0.0 <= fraction < 1.0):
        raise HierlocError(f"occlude: fraction must be in [0, 1), got {fraction}")
    if fill not in ("const", "noise"):
        raise HierlocError(f"occlude: fill must be 'const' or 'noise', got {fill!r}")
    if n_rects is not None and not (isinstance(n_rects, (int, np.integer)) and n_rects >= 1):
        raise HierlocError(f"occlude: n_rects must be an int >= 1 or None, got {n_rects!r}")
    rng = as_generator(rng)
    outs, masks = zip(*(_occlude_one(im, fraction, rng, fill, n_rects) for im in imgs),
                      strict=True)
    out, mask = np.stack(outs), np.stack(masks)
    return (out[0], mask[0]) if single else (out, mask)


def illuminate(image, rng=None, gain: float | tuple[float, float] = (0.7, 1.3),
               gradient: float = 0.3, shadows: int = 2, shadow_depth: float = 0.4,
               shadow_size: float = 0.25, clip: bool = True) -> np.ndarray:
    """Change the illumination of one image or a batch.

    gain: a factor, or a (low, high) range to draw it from per image.
    gradient: peak relative change of a smooth brightness ramp across the image in a
        random direction (0 = none): factor ``1 + g * ramp`` with ramp in [-1, 1].
    shadows: number of soft (Gaussian) shadow blobs per image, each darkening by up to
        ``shadow_depth`` with a width of ``shadow_size`` times the image height
        (blobs wrap around horizontally, the panorama being circular).
    clip: clip the result to [0, 1].
    """
    imgs, single = _as_images(image, "illuminate")
    rng = as_generator(rng)
    if np.ndim(gain) == 0:
        g_lo = g_hi = float(gain)
    else:
        try:
            g_lo, g_hi = (float(v) for v in gain)
        except (TypeError, ValueError):
            raise HierlocError(f"illuminate: gain must be a number or (low, high), got {gain!r}") \
                from None
    if not (0 < g_lo <= g_hi):
        raise HierlocError(f"illuminate: gain must be positive with low <= high, got {gain!r}")
    if not (0 <= gradient < 1):
        raise HierlocError(f"illuminate: gradient must be in [0, 1), got {gradient}")
    if not (isinstance(shadows, (int, np.integer)) and shadows >= 0):
        raise HierlocError(f"illuminate: shadows must be an int >= 0, got {shadows!r}")
    if not (0 <= shadow_depth <= 1 and shadow_size > 0):
        raise HierlocError("illuminate: shadow_depth must be in [0, 1] and shadow_size > 0, "
                           f"got {shadow_depth}, {shadow_size}")
    n, h, w = imgs.shape
    yy = (np.arange(h) + 0.5)[:, None] / h - 0.5          # (h, 1) in [-0.5, 0.5]
    xx = (np.arange(w) + 0.5)[None, :] / w - 0.5          # (1, w)
    gains = rng.uniform(g_lo, g_hi, size=n) if g_hi > g_lo else np.full(n, g_lo)
    ang = rng.uniform(0, 2 * np.pi, size=n)
    factor = gains[:, None, None] * np.ones((n, h, w))
    if gradient > 0:
        ramp = np.cos(ang)[:, None, None] * yy[None] + np.sin(ang)[:, None, None] * xx[None]
        ramp = ramp / np.maximum(np.abs(ramp).max(axis=(1, 2), keepdims=True), 1e-12)
        factor = factor * (1 + gradient * ramp)
    for _ in range(shadows):
        cy = rng.uniform(0, h, size=n)[:, None, None]
        cx = rng.uniform(0, w, size=n)[:, None, None]
        sig = shadow_size * h * rng.uniform(0.5, 1.5, size=n)[:, None, None]
        depth = shadow_depth * rng.uniform(0.3, 1.0, size=n)[:, None, None]
        r = np.arange(h)[None, :, None] + 0.5
        c = np.arange(w)[None, None, :] + 0.5
        dc = np.abs(c - cx)
        dc = np.minimum(dc, w - dc)                         # circular in azimuth
        blob = np.exp(-((r - cy) ** 2 + dc ** 2) / (2 * sig ** 2))
        factor = factor * (1 - depth * blob)
    out = imgs * factor.astype(np.float32)
    if clip:
        out = np.clip(out, 0.0, 1.0)
    out = out.astype(np.float32)
    return out[0] if single else out
