"""One executor for every evaluation sweep: local processes or a Dask cluster.

Štivec et al. Sec. 2.3 stresses that the hierarchy "enables the distribution of the computational
load to a number of smaller subtasks" (the bottom-level layouts); the evaluations of Sec. 3.2
(occlusion levels x trials x methods, kidnapped-robot trials, worlds) are embarrassingly
parallel in the same way.  Every sweep here is a list of independent tasks mapped over ONE
abstraction:

* :class:`LocalExecutor` -- in this process (``workers=1``) or a
  ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes;
* :class:`DaskExecutor` -- a ``distributed.Client`` on a scheduler address, or on a
  ``distributed.LocalCluster`` started for the run (``"local"``).

Results never depend on the executor: every task carries its own seed, derived by
:func:`task_seed` from the user's seed and the task's coordinates (e.g. level, trial,
method) with ``numpy.random.SeedSequence``, so the same task gets the same random stream
wherever and in whatever order it runs.  ``map`` returns results in task order; with
``desc`` it shows a progress bar of the finished tasks on standard error.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from hierloc._util import HierlocError

__all__ = ["Executor", "LocalExecutor", "DaskExecutor", "make_executor", "task_seed",
           "level_key"]


def level_key(level: float) -> int:
    """An occlusion level as an integer key (units of 1e-6) for :func:`task_seed`, so a
    level's stream does not depend on which other levels are swept."""
    return int(round(float(level) * 1_000_000))


def task_seed(seed: int, *keys: int) -> np.random.SeedSequence:
    """The seed sequence of one task: ``SeedSequence(seed, spawn_key=keys)``.

    Distinct key tuples give independent streams; the same tuple always the same stream.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise HierlocError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in keys))


def _task_bar(desc: str | None, total: int):
    """A tqdm bar of finished tasks (disabled when ``desc`` is None)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="task", leave=False, disable=desc is None)


class Executor:
    """Maps a picklable function over tasks; results in task order.  A context manager."""

    name = "executor"

    def map(self, fn: Callable, tasks: Iterable,
            desc: str | None = None) -> list:  # pragma: no cover - interface
        """``[fn(t) for t in tasks]``, in task order; ``desc``: a progress bar's label."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return self.name

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class LocalExecutor(Executor):
    """In-process (``workers=1``) or a pool of ``workers`` local processes."""

    name = "local"

    def __init__(self, workers: int = 1):
        if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) \
                or workers < 1:
            raise HierlocError(f"--workers: expected a positive integer, got {workers!r}")
        self.workers = int(workers)
        self._pool = None

    def map(self, fn, tasks, desc=None):
        tasks = list(tasks)
        with _task_bar(desc, len(tasks)) as bar:
            if self.workers == 1 or len(tasks) <= 1:
                out = []
                for t in tasks:
                    out.append(fn(t))
                    bar.update(1)
                return out
            if self._pool is None:
                self._pool = ProcessPoolExecutor(max_workers=self.workers)
            futures = [self._pool.submit(fn, t) for t in tasks]
            for _ in as_completed(futures):
                bar.update(1)
            return [f.result() for f in futures]

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def describe(self) -> str:
        return "in-process" if self.workers == 1 else f"{self.workers} local processes"


class DaskExecutor(Executor):
    """A ``distributed.Client``: ``address`` of a running scheduler (``tcp://host:8786``) or
    ``"local"`` to start a ``LocalCluster`` (``workers`` worker processes; ``processes=False``
    runs the workers as threads of this process, the light choice for tests).

    The ``LocalCluster``'s workers are started without the ``MALLOC_TRIM_THRESHOLD_=65536``
    that Dask's nanny sets by default (``distributed.nanny.pre-spawn-environ``): with it glibc
    hands every freed block over 64 kB back to the system, so each of the compass's and the
    layouts' large numpy temporaries is mapped and faulted in again, and the reversed compass
    pass runs about 2-3 times slower than in a plain process."""

    name = "dask"

    def __init__(self, address: str, workers: int = 1, processes: bool = True,
                 timeout: float = 10.0):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise HierlocError("--dask needs dask.distributed: pip install hierloc[dask]") \
                from None
        if not isinstance(address, str) or not address.strip():
            raise HierlocError(f"--dask: expected a scheduler address or 'local', got "
                               f"{address!r}")
        self.address = address.strip()
        self._cluster = None
        try:
            if self.address == "local":
                import dask

                env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
                env.pop("MALLOC_TRIM_THRESHOLD_", None)
                with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
                    self._cluster = LocalCluster(n_workers=max(1, int(workers)),
                                                 threads_per_worker=1, processes=processes,
                                                 dashboard_address=None)
                self.client = Client(self._cluster, timeout=timeout)
            else:
                self.client = Client(self.address, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            if self._cluster is not None:
                self._cluster.close()
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise HierlocError(f"--dask: cannot reach a Dask scheduler at {self.address!r} "
                               f"({first})") from None

    def map(self, fn, tasks, desc=None):
        tasks = list(tasks)
        if not tasks:
            return []
        futures = self.client.map(fn, tasks, pure=False)
        if desc is not None:
            from distributed import as_completed as finished

            with _task_bar(desc, len(futures)) as bar:
                for _ in finished(futures):
                    bar.update(1)
        return self.client.gather(futures)

    def close(self):
        try:
            self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()

    def describe(self) -> str:
        return "dask LocalCluster" if self.address == "local" else f"dask {self.address}"


def make_executor(workers: int = 1, dask: str | None = None, **dask_kw) -> Executor:
    """``dask`` None -> :class:`LocalExecutor` (``workers``); else :class:`DaskExecutor`."""
    if dask is None:
        return LocalExecutor(workers)
    return DaskExecutor(dask, workers=workers, **dask_kw)


def default_workers() -> int:
    """Processes to use by default: the machine's cores (at least 1)."""
    return max(1, os.cpu_count() or 1)
