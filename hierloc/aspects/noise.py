"""Noise scales of a set of panoramas, measured on every image alone.

The thresholds of the multiple eigenspaces (Štivec et al., Sect. 2.1: theta1, theta2 and the
residual weight of MDL) are multiples of one per-pixel variance ``sigma^2``.  The frame-to-frame
change of a dense drive is a good ``sigma^2`` (it is what one eigenspace must tolerate between
neighbouring views), but it assumes that consecutive frames show the same place: on a sparse
capture or an unordered tour consecutive frames are different places, ``sigma^2`` becomes the
distance between places, and every image fits one 0-dimensional eigenspace.  The two scales
here need no frame order and no sampling density:

* :func:`sensor_noise`: the sensor noise of every image from its own pixels, by the
  Laplacian-difference kernel of Immerkær ("Fast noise variance estimation", Computer Vision
  and Image Understanding 64(2), 1996).  The kernel
  ``N = [[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` (the difference of two Laplacians) cancels
  every image structure that is locally linear, and passes i.i.d. noise of variance s^2 with
  variance ``36 s^2``.  ``method="mad"`` (default) takes ``s = 1.4826 median|I * N| / 6``,
  the median absolute deviation, robust to the edges the kernel does not cancel;
  ``method="immerkaer"`` takes Immerkær's mean ``s = sqrt(pi / 2) mean|I * N| / 6`` (his
  ``sqrt(pi / 2) / (6 (W - 2) (H - 2)) sum |I * N|``).  The kernel wraps around in azimuth
  (the columns of a panorama are circular), so the mean runs over the W (H - 2) responses of
  the interior rows.
* :func:`rotation_change`: the appearance change of every image under a small rotation,
  ``c = ||R_delta I - I||^2 / (2 D)`` with ``R_delta`` a rotation by ``delta`` degrees
  (a sub-column shift by the Fourier shift theorem, so the same angle at every image width).
  It is the change of a small change of viewpoint that each panorama shows on its own, and it
  is of the size of the frame-to-frame change of a dense drive (the simulated office and rooms
  drives, 0.1 m between frames, 48 x 192: 2.5e-3 and 2.6e-3, against frame-to-frame changes
  of 2.4e-3 and 3.2e-3).

Both are per image, so they do not change when the frames are reordered or thinned out.
"""

from __future__ import annotations

import numpy as np

from hierloc._util import HierlocError

__all__ = ["KERNEL", "rotation_change", "sensor_noise"]

KERNEL = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
_METHODS = ("mad", "immerkaer")


def _as_panoramas(images, what: str, min_h: int = 1, min_w: int = 1) -> np.ndarray:
    try:
        arr = np.asarray(images, dtype=np.float64)
    except (TypeError, ValueError):
        raise HierlocError(f"{what}: expected an (n, H, W) array of panoramas, got "
                           f"{type(images).__name__}") from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[0] == 0 or arr.shape[1] < min_h or arr.shape[2] < min_w:
        raise HierlocError(f"{what}: expected an (n, H, W) array of panoramas with n >= 1, "
                           f"H >= {min_h}, W >= {min_w}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise HierlocError(f"{what}: images must be finite (NaN or infinite pixels found)")
    return arr


def sensor_noise(images, method: str = "mad", chunk: int = 256) -> np.ndarray:
    """Sensor noise standard deviation of every panorama, (n,) (module docstring).

    images : (n, H, W) (or one (H, W) image), H >= 3, W >= 3.
    method : ``"mad"`` (default; median absolute deviation of the kernel response) or
        ``"immerkaer"`` (its mean absolute value).
    """
    if method not in _METHODS:
        raise HierlocError(f"sensor_noise: method must be one of {_METHODS}, got {method!r}")
    arr = _as_panoramas(images, "sensor_noise", 3, 3)
    n, h, _ = arr.shape
    out = np.empty(n)
    for s in range(0, n, chunk):
        X = arr[s:s + chunk]
        R = np.zeros((X.shape[0], h - 2, X.shape[2]))
        for di in range(3):
            rows = X[:, di:di + h - 2]
            for dj in range(3):
                R += KERNEL[di, dj] * np.roll(rows, 1 - dj, axis=2)
        A = np.abs(R).reshape(R.shape[0], -1)
        if method == "mad":
            out[s:s + chunk] = 1.482602218505602 * np.median(A, axis=1) / 6.0
        else:
            out[s:s + chunk] = np.sqrt(np.pi / 2.0) * A.mean(axis=1) / 6.0
    return out


def rotation_change(images, degrees: float, chunk: int = 256) -> np.ndarray:
    """Per-pixel change ``||R_delta I - I||^2 / (2 D)`` of every panorama under a rotation by
    ``degrees`` about the vertical axis, (n,) (module docstring).  The half makes it a
    variance in the units of a noise estimate: two views differing by i.i.d. noise of
    variance s^2 give s^2."""
    if not (isinstance(degrees, (int, float)) and not isinstance(degrees, bool)
            and np.isfinite(degrees) and 0 < degrees < 360):
        raise HierlocError(f"rotation_change: degrees must be a number in (0, 360), got "
                           f"{degrees!r}")
    arr = _as_panoramas(images, "rotation_change", 1, 2)
    n, _, w = arr.shape
    k = np.arange(w // 2 + 1)
    phase = np.exp(-2j * np.pi * k * (float(degrees) / 360.0))
    # |exp(-i phi) - 1|^2 per frequency; Parseval over the real FFT (bins counted twice but
    # the DC term and, for even W, the Nyquist term)
    gain = np.abs(phase - 1.0) ** 2
    if w % 2 == 0:  # the Nyquist term of a real signal shifts by its real part only
        gain[-1] = (np.cos(np.pi * float(degrees) / 360.0 * w) - 1.0) ** 2
    mult = np.full(k.size, 2.0)
    mult[0] = 1.0
    if w % 2 == 0:
        mult[-1] = 1.0
    out = np.empty(n)
    for s in range(0, n, chunk):
        F = np.fft.rfft(arr[s:s + chunk], axis=2)
        P = (np.abs(F) ** 2) * (gain * mult)
        out[s:s + chunk] = P.sum(axis=(1, 2)) / (w * arr.shape[1] * w) / 2.0
    return out
