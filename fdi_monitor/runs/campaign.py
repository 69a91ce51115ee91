"""Campaigns: many whole runs (Monte-Carlo runs, soak flights, log replays) spread over workers.

One task is one whole run: a picklable function of one picklable item, returning a picklable result.
:class:`Campaign` runs them

* in this process, one after the other (``jobs=1`` and no scheduler): the serial reference;
* on a Dask cluster (``dask.distributed``, the optional extra ``campaign``): the scheduler at
  ``scheduler`` (``tcp://HOST:8786``), or, without one, a ``LocalCluster`` of ``jobs`` single-threaded
  worker processes started here and stopped at the end;
* or, when Dask is not installed and no scheduler is named, a local pool of ``jobs`` processes (as
  before Dask).

Every task is deterministic in its item (seeds travel with it), so the results are the same whichever
way they ran; :meth:`Campaign.map` returns them in the items' order. An ``init(*init_args)`` is run once
per worker process before its first task (loading the model and configuration once, as a pool
initializer does); on a real cluster every worker must be able to import the task's module and read
the files ``init_args`` name (the same package version installed on every worker, and the
configuration on a shared path or passed as text).
"""

from __future__ import annotations

import functools
import logging
import multiprocessing
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from types import TracebackType
from typing import Any, Literal, Self, TypeVar

from fdi_monitor.errors import ConfigError

__all__ = ["Campaign", "dask_available"]

T = TypeVar("T")
R = TypeVar("R")
Mode = Literal["serial", "dask", "processes"]

_initialised: set[tuple[str, tuple[Any, ...]]] = set()  # per worker process: the inits already run


def dask_available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _distributed() -> Any:
    """``dask.distributed``, imported only when a campaign uses it (untyped: kept as Any)."""
    import importlib

    return importlib.import_module("distributed")


def _importable(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` as its module's importable name: a function of a script run with ``python -m pkg.mod``
    lives in ``__main__``, which a worker would receive by value with globals of its own (an init's
    module state then never reaches the task); ``pkg.mod.fn`` shares one module per worker."""
    if getattr(fn, "__module__", None) != "__main__":
        return fn
    import importlib

    spec = getattr(sys.modules["__main__"], "__spec__", None)
    if spec is None or not spec.name or spec.name == "__main__":
        return fn
    return getattr(importlib.import_module(spec.name), fn.__qualname__, fn)


def _with_init(init: Callable[..., None] | None, init_args: tuple[Any, ...], fn: Callable[[T], R], item: T) -> R:
    """A task on a worker: the worker's ``init`` once, then ``fn(item)``."""
    if init is not None:
        key = (f"{init.__module__}.{init.__qualname__}", init_args)
        if key not in _initialised:
            init(*init_args)
            _initialised.add(key)
    return fn(item)


class Campaign:
    """Where a campaign's tasks run; use as a context manager (a local cluster lives inside it).

    Parameters
    ----------
    scheduler
        A Dask scheduler address (``tcp://host:8786``), or None: a local cluster (or pool) of ``jobs``.
    jobs
        Workers started here when there is no ``scheduler``; 1 means serial, in this process.
    init, init_args
        Run once per worker process before its first task.
    """

    def __init__(self, *, scheduler: str | None = None, jobs: int = 1, init: Callable[..., None] | None = None,
                 init_args: tuple[Any, ...] = ()) -> None:
        if jobs < 1:
            raise ConfigError(f"--jobs: expected an integer >= 1, got {jobs}")
        if scheduler is not None and not dask_available():
            raise ConfigError(f"--scheduler {scheduler}: needs dask.distributed "
                              "(pip install 'eagle-eye-fdi[campaign]')")
        self.scheduler = scheduler
        self.jobs = jobs
        self._init = init
        self._init_args = init_args
        self.mode: Mode = "dask" if scheduler is not None or (jobs > 1 and dask_available()) else (
            "serial" if jobs == 1 else "processes")
        self._client: Any = None
        self._cluster: Any = None

    def __enter__(self) -> Self:
        if self.mode == "dask":
            dd = _distributed()
            if self.scheduler is None:
                self._cluster = dd.LocalCluster(n_workers=self.jobs, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.ERROR)
                self._client = dd.Client(self._cluster)
            else:
                try:
                    self._client = dd.Client(self.scheduler, timeout="10s")
                except (OSError, TimeoutError) as exc:
                    raise ConfigError(f"--scheduler {self.scheduler}: cannot connect ({exc})") from exc
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    @property
    def description(self) -> str:
        if self.mode == "dask":
            where = self.scheduler or f"a local Dask cluster of {self.jobs} worker processes"
            return f"Dask ({where})"
        return "serial, in this process" if self.mode == "serial" else f"a local pool of {self.jobs} processes"

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[int, R]]:
        """``(index, fn(item))`` as each task finishes."""
        init = None if self._init is None else _importable(self._init)
        task = functools.partial(_with_init, init, self._init_args, _importable(fn))
        listed = list(items)
        if self.mode == "serial":
            for i, item in enumerate(listed):
                yield i, task(item)
        elif self.mode == "processes":
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(self.jobs) as pool:
                yield from pool.imap_unordered(_indexed, [(i, task, item) for i, item in enumerate(listed)],
                                               chunksize=1)
        else:
            as_completed = _distributed().as_completed
            if self._client is None:
                raise RuntimeError("Campaign.map_unordered outside its with block")
            futures = self._client.map(task, listed, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                yield index[future.key], future.result()

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        """``fn`` of every item, in the items' order."""
        out: list[Any] = [None] * len(items)
        for i, r in self.map_unordered(fn, items):
            out[i] = r
        return out


def _indexed(job: tuple[int, Callable[[Any], Any], Any]) -> tuple[int, Any]:
    i, task, item = job
    return i, task(item)
