"""Where the shards run: worker processes on this machine, or tasks on a Ray cluster.

A backend only runs ``fn(task)`` for every task and yields the results as they finish;
the job list, the per-shard work and the writing are the collector's, the same for both.
Workers keep their scanned surfaces and compiled cells between shards (a module-level
cache in :mod:`tmskills.data.collect`: forked pool workers and Ray's reused worker
processes alike).

``local``: a fork pool (one process per core by default). Its workers ignore Ctrl-C (the
parent stops them and says "interrupted") and die with the parent, even on SIGKILL.

``ray``: one Ray task per shard (1 CPU each), retried by Ray up to :data:`RAY_RETRIES`
times when its worker process or node dies. Results come back through Ray's object store
to the driver, which alone writes the dataset; at most ``window`` results are in flight.
An address (``--address`` or ``RAY_ADDRESS``) must answer within
:data:`RAY_CONNECT_TIMEOUT_S`, or it is one line saying so (Ray itself retries a dead
address for minutes); the cluster joined is named on the log.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import sys
from collections.abc import Callable, Iterable, Iterator

from tmskills.errors import UserError

BACKENDS = ("local", "ray")
RAY_RETRIES = 3
RAY_INSTALL = 'pip install -e ".[ray]"'
RAY_CONNECT_TIMEOUT_S = 10.0


def local_cpus() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


class LocalPool:
    """``workers`` processes on this machine (1: in this process)."""

    name = "local"

    def __init__(self, workers: int = 0):
        cpus = local_cpus()
        if workers > cpus:
            raise UserError(
                f"--workers {workers}: this machine has {cpus} CPU cores; use at most "
                f"{cpus} (0 = one per core), or --backend ray for more machines"
            )
        self.workers = workers or cpus

    def describe(self) -> str:
        return f"{self.workers} worker{'s' if self.workers > 1 else ''}"

    def run(self, fn: Callable, tasks: Iterable) -> Iterator:
        if self.workers == 1:
            yield from map(fn, tasks)
            return
        ctx = mp.get_context("fork" if hasattr(os, "fork") else "spawn")
        with ctx.Pool(self.workers, initializer=_child_of, initargs=(os.getpid(),)) as pool:
            yield from pool.imap_unordered(fn, tasks)  # leaving the block terminates the pool

    def close(self) -> None:
        pass


def _child_of(parent_pid: int) -> None:
    """Pool worker set-up: Ctrl-C is the parent's to handle; die when the parent dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


class RayBackend:
    """Ray tasks on a cluster (``address``: ``auto``, ``HOST:PORT``) or a new local instance.

    Without an address (and without Ray's ``RAY_ADDRESS``) it starts a local instance with
    ``workers`` CPUs (0: every core) and stops it at the end. If this process is already
    connected (``ray.init`` was called), that connection is used and left open. ``workers``
    > 0 caps the shards in flight; 0 keeps every CPU of the cluster busy.
    """

    name = "ray"

    def __init__(self, workers: int = 0, address: str | None = None, log: Callable[[str], None] | None = None):
        try:
            import ray
        except ImportError:
            raise UserError(f"--backend ray needs Ray, an optional extra: {RAY_INSTALL}") from None
        self._ray = ray
        self._started = False
        source = "--address" if address else "RAY_ADDRESS"
        address = address or os.environ.get("RAY_ADDRESS") or None
        if not ray.is_initialized():
            try:
                if address:
                    check_reachable(address, source)
                    ray.init(address=address)
                    if log is not None:
                        log(f"ray: joined the cluster at {_gcs_address(ray, address)} ({source} {address})")
                else:
                    if workers > local_cpus():
                        raise UserError(
                            f"--workers {workers}: a local Ray instance on this machine "
                            f"has at most {local_cpus()} CPUs; pass --address to join "
                            f"a cluster"
                        )
                    ray.init(address="local", num_cpus=workers or None, include_dashboard=False)
                    self._started = True
            except ConnectionError as exc:
                raise UserError(f"cannot join the Ray cluster at {address}: {exc}") from None
        resources = ray.cluster_resources()
        self.cpus = int(resources.get("CPU", 0))
        self.nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        if self.cpus < 1:
            raise UserError("the Ray cluster has no CPUs to run shards on")
        if workers > self.cpus:
            raise UserError(f"--workers {workers}: the Ray cluster has {self.cpus} CPUs")
        self.workers = workers or self.cpus
        # In flight: a second shard queued behind each running one, so no CPU waits for the
        # driver; an explicit worker count is a hard cap.
        self.window = workers or 2 * self.cpus

    def describe(self) -> str:
        return f"ray: {self.workers} CPUs on {self.nodes} node{'s' if self.nodes != 1 else ''}"

    def run(self, fn: Callable, tasks: Iterable) -> Iterator:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(fn)
        queue = iter(tasks)
        pending: dict = {}

        def submit() -> None:
            for task in queue:
                pending[remote.remote(task)] = task
                if len(pending) >= self.window:
                    return

        submit()
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                ref = ready[0]
                task = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError:
                    raise  # the shard's own code failed: a bug, with the worker's traceback
                except ray.exceptions.RayError as exc:
                    raise UserError(
                        f"{_task_name(task)} failed on the Ray cluster after "
                        f"{RAY_RETRIES} retries ({type(exc).__name__}: "
                        f"{str(exc).splitlines()[0] if str(exc) else ''}); the shards "
                        f"done are kept: run again with --resume"
                    ) from None
                del ref  # the driver holds the only reference: the object store frees it
                submit()
                yield result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            pending.clear()

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


def check_reachable(address: str, source: str = "--address") -> None:
    """Refuse, within :data:`RAY_CONNECT_TIMEOUT_S`, an address that is no HOST:PORT or where
    nothing answers (``auto`` is Ray's to find: it says at once when there is no cluster)."""
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise UserError(f"{source} {address!r}: give auto or HOST:PORT (e.g. 10.0.0.1:6379)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UserError(
            f"no Ray cluster answers at {address} ({source}): {exc.strerror or exc}; "
            f"start one with `ray start --head`, or check the address"
        ) from None


def _gcs_address(ray, fallback: str) -> str:
    """The address of the cluster this process joined (what ``auto`` found)."""
    try:
        return str(ray.get_runtime_context().gcs_address)
    except Exception:  # an older Ray without it: the address as given
        return fallback


def _task_name(task) -> str:
    index = getattr(task, "index", None)
    return f"shard {index}" if index is not None else "a task"


def make_backend(name: str, workers: int = 0, address: str | None = None, log: Callable[[str], None] | None = None):
    """The backend called ``name`` (``local`` or ``ray``); ``log`` hears which cluster it joined."""
    if name == "local":
        if address:
            raise UserError("--address needs --backend ray")
        return LocalPool(workers)
    if name == "ray":
        return RayBackend(workers, address, log)
    raise UserError(f"unknown backend {name!r}; known: {', '.join(BACKENDS)}")
