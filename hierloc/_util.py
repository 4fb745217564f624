"""Small shared helpers: the one place a seed becomes a Generator, the
user-facing error type, and atomic writing of files and folders.

Serves every stage of Štivec et al. (Sec. 2-3) and Jogan et al. (Sec. 3) rather than one
section; it carries the project's conventions (DESIGN.md):
randomness only through ``numpy.random.Generator``, outputs written atomically
(temporary file or folder beside the target, then a rename) so that a failed
command leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

__all__ = [
    "HierlocError",
    "as_generator",
    "atomic_dir",
    "atomic_file",
    "write_json_atomic",
    "parse_size",
    "is_positive_number",
]


class HierlocError(ValueError):
    """An error caused by the user's input (a file, a row, an option).

    The message names the problem and, where there is one, the file and row.
    The command line prints it as one line and exits with status 2.
    """


def is_positive_number(v) -> bool:
    """True for a Python int or float (not a bool) that is finite and > 0: the check of the
    settings that must be "a finite number > 0"."""
    return not isinstance(v, bool) and isinstance(v, (int, float)) and bool(np.isfinite(v)) \
        and v > 0


def as_generator(seed: int | np.random.Generator | None = None) -> np.random.Generator:
    """Normalize ``seed`` (int, Generator or None) into a ``numpy.random.Generator``.

    A Generator passes through unchanged (so callers can share a stream); an
    int gives a fresh PCG64 stream; None gives an OS-seeded one.
    """
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or isinstance(seed, (int, np.integer)):
        if seed is not None and int(seed) < 0:
            raise HierlocError(f"seed must be a non-negative integer, got {seed}")
        return np.random.default_rng(None if seed is None else int(seed))
    raise TypeError(f"seed must be an int, a numpy Generator or None, got {type(seed).__name__}")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file beside ``path``; rename it onto ``path`` on success.

    On an exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())      # mkstemp makes 0600; give the usual mode
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    with atomic_file(path, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=False)
        fh.write("\n")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, kind: str) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path``.

    ``kind`` names what the folder holds (``"dataset"``, ``"evaluation"``, ...) and is kept in
    the marker file :data:`OUTPUT_MARKER` inside it.  An existing ``path`` is replaced only if
    it is an empty folder or one that hierloc wrote with the same ``kind`` (its marker says
    so); anything else (a folder of the user's, a dataset where figures are to go) is refused
    before any work starts.  The replacement happens only after the new content is complete.
    On an exception the temporary folder is removed and ``path`` is untouched.
    """
    path = Path(path)
    check_replaceable(path, kind)
    parent = path.parent if str(path.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())      # mkdtemp makes 0700; give the usual mode
        (tmp / OUTPUT_MARKER).write_text(kind + "\n")
        yield tmp
        if path.exists():
            if not path.is_dir():
                raise HierlocError(f"{path}: exists and is not a folder")
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.rmdir(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


OUTPUT_MARKER = ".hierloc-output"


def check_replaceable(path: str | os.PathLike, kind: str) -> None:
    """Raise HierlocError unless :func:`atomic_dir` may replace ``path`` with a ``kind``
    folder: it does not exist, or is an empty folder, or holds hierloc's marker of that
    kind."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise HierlocError(f"{path}: exists and is not a folder")
    marker = path / OUTPUT_MARKER
    if marker.is_file():
        try:
            found = marker.read_text().strip()
        except (OSError, UnicodeDecodeError):
            found = None
        if found == kind:
            return
        raise HierlocError(f"{path}: holds hierloc output of kind {found!r}, not {kind!r}; "
                           "choose another output path")
    try:
        empty = not any(path.iterdir())
    except OSError as exc:
        raise HierlocError(f"{path}: cannot read the folder ({exc.strerror})") from None
    if not empty:
        raise HierlocError(f"{path}: a folder that hierloc did not write is in the way (the "
                           "output replaces the folder as a whole); choose a new or empty "
                           "folder")


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """Parse ``"HxW"`` into ``(H, W)``; both at least 4 and at most 4096."""
    parts = str(text).lower().split("x")
    if len(parts) != 2:
        raise HierlocError(f"{option}: expected HxW such as 48x192, got {text!r}")
    try:
        h, w = int(parts[0]), int(parts[1])
    except ValueError:
        raise HierlocError(f"{option}: expected HxW such as 48x192, got {text!r}") from None
    if not (4 <= h <= 4096 and 4 <= w <= 4096):
        raise HierlocError(f"{option}: height and width must be in [4, 4096], got {text!r}")
    return h, w


def one_blas_thread():
    """A context in which BLAS runs on one thread.  hierloc's matrices are small (a few
    hundred rows, or one image against a basis), and BLAS threads only contend: on a loaded
    2-core machine a localization step took 229 ms multi-threaded against 8.8 ms on one
    thread, with the same result.  Uses threadpoolctl when it is installed (it is a core
    dependency); otherwise does nothing."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - optional
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def params_dict(params) -> dict:
    """A frozen parameter dataclass (nested ones included) as plain JSON-ready values: the
    ``params`` a model stores."""
    from dataclasses import asdict, is_dataclass

    import numpy as np

    def plain(v):
        if is_dataclass(v):
            return {k: plain(x) for k, x in asdict(v).items()}
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v

    return {k: plain(getattr(params, k)) for k in params.__dataclass_fields__}

