"""Map a function over items on this machine or on a Dask distributed cluster.

:func:`run_map` is the one engine behind ``sweep --scheduler`` and
``build-empc --scheduler``. Without a scheduler it runs the items here: in this
process (``jobs=1``) or in fresh ``spawn`` worker processes. With a scheduler
address (``tcp://host:8786``) it connects to a running ``dask scheduler`` whose
``dask worker`` processes have the same clutch_ros installed, checks that they
do (:func:`worker_identity`), and maps the items there. Either way the results
come back in the order of the items, one per item, so the result does not
depend on where or on how many workers the items ran: a worker that dies
mid-run has its items run again elsewhere, and each item still appears once.

Dask is an optional dependency (the extra ``cluster``); it is imported only
when a scheduler is given.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import multiprocessing
import os
import platform
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from clutch_ros import __version__

__all__ = ["DistributedError", "SchedulerUnreachable", "VersionMismatch", "CLUSTER_EXTRA", "source_digest",
           "worker_identity", "run_map", "connect", "cluster_threads", "check_workers", "LocalProcessCluster"]

T = TypeVar("T")
R = TypeVar("R")

CLUSTER_EXTRA = "cluster"
"""The optional-dependency extra that brings Dask distributed: ``pip install 'clutch_ros[cluster]'``."""

_PACKAGE = Path(__file__).resolve().parents[1]
_NUMERIC = ("numpy", "scipy")


class DistributedError(RuntimeError):
    """A distributed run cannot start or finish; the message names the scheduler, worker or missing package."""


class SchedulerUnreachable(DistributedError):
    """No Dask scheduler answers at the given address, or it has no workers."""

    def __init__(self, address: str, reason: str) -> None:
        super().__init__(f"cannot reach the Dask scheduler at {address!r}: {reason}")
        self.address = address


class VersionMismatch(DistributedError):
    """A worker runs another clutch_ros than this process."""


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of the package's Python sources and data files, by relative path."""
    digest = hashlib.sha256()
    files = sorted(p for p in _PACKAGE.rglob("*") if p.is_file() and (p.suffix == ".py" or p.parent.name == "data"))
    for path in files:
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def worker_identity() -> dict[str, str]:
    """What a process runs: clutch_ros version and source digest, the numeric libraries and Python."""
    import importlib

    identity = {"clutch_ros": __version__, "source": source_digest(), "python": platform.python_version()}
    for name in _NUMERIC:
        identity[name] = str(getattr(importlib.import_module(name), "__version__", ""))
    return identity


def run_map(function: Callable[[T], R], items: Iterable[T], *, scheduler: str | None = None, jobs: int | None = None,
            retries: int = 2, on_result: Callable[[int, R], object] | None = None,
            environment: Mapping[str, str] | None = None, timeout: float = 10.0, name: str = "clutch_ros") -> list[R]:
    """``[function(item) for item in items]``, run here or on a Dask cluster.

    Parameters
    ----------
    function : callable
        A module-level function of one item (the workers import it by name);
        it must be deterministic for the results not to depend on the workers.
    items : iterable
        The arguments, each picklable.
    scheduler : str, optional
        Address of a Dask scheduler, e.g. ``tcp://127.0.0.1:8786``. ``None``
        runs on this machine.
    jobs : int, optional
        Local worker processes (``None``: one per CPU; 1: in this process).
        Ignored with a scheduler, where the cluster's workers run the items.
    retries : int
        On a cluster, how many more times an item that raised is run before
        its error ends the run. An item whose worker died is run again
        whatever this number (up to the scheduler's ``allowed-failures``).
    on_result : callable, optional
        Called as ``on_result(index, result)`` in this process as each item
        finishes, in completion order (a progress bar).
    environment : mapping, optional
        Environment variables of the local worker processes (set while they
        start). Cluster workers keep the environment they were started with.
    timeout : float
        Seconds to wait for the scheduler to answer and for a first worker.
    name : str
        Prefix of the cluster's task keys (shown on the Dask dashboard).

    Returns
    -------
    list
        One result per item, in the order of ``items``.

    Raises
    ------
    DistributedError
        Dask is not installed (the message names the extra ``cluster``).
    SchedulerUnreachable
        Nothing answers at ``scheduler`` within ``timeout``, or it has no worker.
    VersionMismatch
        A worker runs another clutch_ros (version or sources) than this process.
    """
    work = list(items)
    if scheduler is None:
        return _run_local(function, work, jobs, on_result, environment)
    return _run_cluster(function, work, scheduler, retries, on_result, timeout, name)


def _run_local(function: Callable[[T], R], work: list[T], jobs: int | None,
               on_result: Callable[[int, R], object] | None, environment: Mapping[str, str] | None) -> list[R]:
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs!r}")
    jobs = min(jobs or os.cpu_count() or 1, len(work))
    results: list[Any] = [None] * len(work)
    if jobs <= 1:
        for index, item in enumerate(work):
            results[index] = function(item)
            if on_result is not None:
                on_result(index, results[index])
        return results
    context = multiprocessing.get_context("spawn")
    with _environment(environment or {}), context.Pool(processes=jobs) as pool:
        call = functools.partial(_indexed, function)
        for index, result in pool.imap_unordered(call, list(enumerate(work))):
            results[index] = result
            if on_result is not None:
                on_result(index, result)
    return results


def _indexed(function: Callable[[T], R], item: tuple[int, T]) -> tuple[int, R]:
    index, value = item
    return index, function(value)


@contextlib.contextmanager
def _environment(values: Mapping[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise DistributedError(f"--scheduler needs Dask distributed, which is not installed ({exc}); install the "
                               f"extra '{CLUSTER_EXTRA}': pip install 'clutch_ros[{CLUSTER_EXTRA}]'") from None
    return distributed


def connect(scheduler: str, *, timeout: float = 10.0) -> Any:
    """A ``distributed.Client`` of the scheduler at ``scheduler`` with at least one checked worker."""
    distributed = _import_distributed()
    from distributed.comm import parse_address
    from distributed.comm.registry import backends

    scheme, location = parse_address(scheduler)
    if scheme not in backends or not location:
        raise SchedulerUnreachable(scheduler, f"not an address (scheme {scheme!r}, known: {', '.join(backends)}; "
                                              f"e.g. tcp://127.0.0.1:8786)")
    try:
        client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise SchedulerUnreachable(scheduler, str(exc) or type(exc).__name__) from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, OSError) as exc:
            raise SchedulerUnreachable(scheduler, f"no worker joined within {timeout:g} s ({exc})") from None
        check_workers(client, scheduler)
    except BaseException:
        client.close()
        raise
    return client


def cluster_threads(scheduler: str, *, timeout: float = 10.0) -> int:
    """The number of worker threads of the cluster at ``scheduler`` (after the checks of :func:`connect`)."""
    client = connect(scheduler, timeout=timeout)
    try:
        return max(1, sum(client.nthreads().values()))
    finally:
        client.close()


def check_workers(client: Any, scheduler: str) -> dict[str, dict[str, str]]:
    """The :func:`worker_identity` of the scheduler (key ``'the scheduler'``) and of each worker (by address).

    A scheduler or worker that cannot import clutch_ros, or runs another
    version or other sources, is a :class:`VersionMismatch`.
    """
    here = worker_identity()
    try:  # the scheduler unpickles the tasks, so it needs clutch_ros too
        identities: dict[str, dict[str, str]] = {"the scheduler": client.run_on_scheduler(worker_identity)}
    except Exception as exc:
        raise VersionMismatch(f"the scheduler at {scheduler!r} cannot run clutch_ros {here['clutch_ros']} "
                              f"({type(exc).__name__}: {exc}); it unpickles the tasks: install this clutch_ros "
                              f"where the scheduler runs too") from None
    try:
        identities.update(client.run(worker_identity))
    except Exception as exc:
        raise VersionMismatch(f"the workers of {scheduler!r} cannot run clutch_ros {here['clutch_ros']} "
                              f"({type(exc).__name__}: {exc}); install this clutch_ros on every worker") from None
    for address, identity in sorted(identities.items()):
        if (identity["clutch_ros"], identity["source"]) != (here["clutch_ros"], here["source"]):
            raise VersionMismatch(
                f"{_who(address)} of {scheduler!r} runs clutch_ros {identity['clutch_ros']} (sources "
                f"{identity['source']}), this process clutch_ros {here['clutch_ros']} (sources {here['source']}); "
                f"the scheduler and the workers must run the same clutch_ros: install it on each and restart them")
        other = [f"{key} {identity.get(key)} (here {here[key]})" for key in ("python", *_NUMERIC)
                 if identity.get(key) != here[key]]
        if other:
            warnings.warn(f"{_who(address)} of {scheduler!r} runs {', '.join(other)}: its results may differ "
                          f"from this machine's in the last bits", RuntimeWarning, stacklevel=2)
    return identities


def _who(address: str) -> str:
    return address if address == "the scheduler" else f"worker {address}"


def _run_cluster(function: Callable[[T], R], work: list[T], scheduler: str, retries: int,
                 on_result: Callable[[int, R], object] | None, timeout: float, name: str) -> list[R]:
    if not work:
        return []
    distributed = _import_distributed()
    client = connect(scheduler, timeout=timeout)
    token = uuid.uuid4().hex[:12]
    keys = [f"{name}-{token}-{index}" for index in range(len(work))]
    futures: Sequence[Any] = []
    try:
        futures = client.map(function, work, key=keys, retries=retries, pure=False)
        index_of = {future.key: index for index, future in enumerate(futures)}
        results: list[Any] = [None] * len(work)
        for future in distributed.as_completed(futures, loop=client.loop):
            index = index_of[future.key]
            results[index] = future.result()
            if on_result is not None:
                on_result(index, results[index])
        return results
    finally:
        if futures:
            client.cancel(list(futures))
        client.close()


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class LocalProcessCluster:
    """A ``dask scheduler`` and ``workers`` ``dask worker`` processes on 127.0.0.1, for tests and benchmarks.

    Each process runs in its own session (``start_new_session``) on a free
    port, with its dashboard off, one thread and no nanny (so its pid is the
    worker itself), and :meth:`close` ends each by its pid. The workers import
    clutch_ros from ``pythonpath`` (default: the checkout this module is in) and
    use one BLAS thread each. Their logs go to ``log_dir`` (default: a
    temporary folder that :meth:`close` removes).

    Examples
    --------
    >>> with LocalProcessCluster(workers=2) as cluster:          # doctest: +SKIP
    ...     run_map(abs, [-1, 2], scheduler=cluster.address)
    [1, 2]
    """

    def __init__(self, *, workers: int = 2, pythonpath: str | None = None, log_dir: str | Path | None = None,
                 timeout: float = 60.0) -> None:
        import subprocess
        import sys
        import tempfile
        import time

        self._subprocess = subprocess
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self._own_log_dir = log_dir is None  # a temporary folder, removed by close()
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="clutch_ros_dask_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        root = pythonpath or str(_PACKAGE.parent)
        self.environment = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get(
            "PYTHONPATH")])), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self.scheduler: Any = None
        self.workers: list[Any] = []
        self._logs: list[Any] = []
        try:
            self.scheduler = self._start("scheduler", [sys.executable, "-m", "dask", "scheduler", "--host",
                                                       "127.0.0.1", "--port", str(self.port), "--no-dashboard"])
            for k in range(workers):
                self.add_worker(f"worker-{k}")
            deadline = time.monotonic() + timeout
            distributed = _import_distributed()
            with distributed.Client(self.address, timeout=timeout, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
        except BaseException:
            self.close()
            raise

    def _start(self, name: str, command: list[str]) -> Any:
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 (closed in close())
        self._logs.append(log)
        return self._subprocess.Popen(command, stdout=log, stderr=self._subprocess.STDOUT, start_new_session=True,
                                      env=self.environment, cwd=str(self.log_dir))

    def add_worker(self, name: str) -> Any:
        """Start one more worker process; returns its ``Popen``."""
        import sys

        worker = self._start(name, [sys.executable, "-m", "dask", "worker", self.address, "--host", "127.0.0.1",
                                    "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", name,
                                    "--memory-limit", "0", "--death-timeout", "30",
                                    "--local-directory", str(self.log_dir / name)])
        self.workers.append(worker)
        return worker

    def kill_worker(self, index: int) -> None:
        """End worker ``index`` at once (SIGKILL to its pid), as a machine that dies would."""
        import signal

        worker = self.workers[index]
        if worker.poll() is None:
            os.kill(worker.pid, signal.SIGKILL)
        worker.wait(10)

    def close(self) -> None:
        """End the workers, then the scheduler, each by its pid (SIGTERM, SIGKILL after 10 s)."""
        import signal

        for group in (self.workers, [self.scheduler]):
            running = [p for p in group if p is not None and p.poll() is None]
            for process in running:
                os.kill(process.pid, signal.SIGTERM)
            for process in running:
                try:
                    process.wait(10)
                except self._subprocess.TimeoutExpired:
                    os.kill(process.pid, signal.SIGKILL)
                    process.wait(10)
        for log in self._logs:
            log.close()
        self._logs = []
        if self._own_log_dir:
            import shutil

            shutil.rmtree(self.log_dir, ignore_errors=True)

    def __enter__(self) -> LocalProcessCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
