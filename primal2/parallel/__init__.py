"""Where parallel work runs: the one home of Ray in primal2.

- :class:`RayConfig` (``ray.*``): a local cluster of ``ray.num_cpus`` CPUs, or the cluster at
  ``ray.address``.
- :func:`ray_session`: Ray for the duration of a block; ``ray.init`` is called here and nowhere
  else.
- :func:`task_map`: stateless tasks (record an episode, evaluate a scenario), a bounded number in
  flight, results as they finish, a project error raised in a task raised again here.
- :class:`ActorPool`: stateful workers (training), each busy with one job at a time, restarted by
  Ray when they die, their lost job given to the next free actor.

Record, evaluate, a3c and dagger all go through these.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Optional, TypeVar

from primal2.errors import ConfigError, Primal2Error

T = TypeVar("T")


@dataclass
class RayConfig:
    """Where parallel work runs: a local Ray cluster, or an existing one at `address`."""

    enabled: bool = True
    """run on Ray workers (false: one at a time in this process)"""
    address: Optional[str] = None
    """join this cluster (HOST:PORT, ray://HOST:10001 or auto) instead of starting a local one"""
    num_cpus: int = 2
    """CPUs (parallel workers) of the local cluster"""
    object_store_memory: int = 1_000_000_000
    """bytes of the local cluster's object store"""

    def __post_init__(self) -> None:
        if self.num_cpus < 1:
            raise ConfigError(f"ray.num_cpus={self.num_cpus} must be >= 1")
        if self.object_store_memory < 78_643_200:  # Ray's own minimum, 75 MiB
            raise ConfigError(
                f"ray.object_store_memory={self.object_store_memory} must be >= 78643200 bytes"
            )


class TaskFailed(Primal2Error):
    """A Ray task or actor died of something other than a project error (a killed worker, a
    lost node); ``item`` is the input it was given."""

    def __init__(self, message: str, item: Any = None):
        super().__init__(message)
        self.item = item


# ----------------------------------------------------------------------------------- sessions
@contextlib.contextmanager
def ray_session(cfg: RayConfig) -> Iterator[int]:
    """Ray for the duration of a block: start a local cluster (``ray.num_cpus`` CPUs,
    ``ray.object_store_memory`` bytes, no dashboard) or join ``ray.address``; shut it down at the
    end unless it was already running. Yields the number of CPUs available to tasks.

    An address that nothing answers is a :class:`ConfigError` within seconds, not minutes of
    Ray's retries. A local cluster ends with the driver, even one killed with SIGKILL (see
    :mod:`primal2.parallel.guard`).

    Ray's core installs its own SIGTERM handler, which aborts the process; the Python handlers
    of SIGINT and SIGTERM in place before ``ray.init`` (a training session's, which stop the run
    and checkpoint it) are put back after it."""
    import ray

    from primal2.parallel.guard import Reaper, probe_address, short_join_timeouts

    owned = not ray.is_initialized()
    main = threading.current_thread() is threading.main_thread()
    handlers = (
        {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if main else {}
    )
    reaper = None
    if owned:
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "logging_level": logging.WARNING,
            "configure_logging": True,
        }
        address = cfg.address if cfg.address != "local" else None
        if address:
            probe_address(address)
            kwargs["address"] = address
            timeouts = short_join_timeouts()
        else:
            # "local": a cluster of its own, even where another one on this machine is
            # recorded (ray start, another user's job), which Ray would otherwise join.
            kwargs.update(
                address="local",
                num_cpus=int(cfg.num_cpus),
                object_store_memory=int(cfg.object_store_memory),
            )
            timeouts = contextlib.nullcontext()
            # The reaper reads /proc to find the session's processes.
            reaper = Reaper() if sys.platform.startswith("linux") else None
        try:
            with timeouts:
                context = ray.init(**kwargs)
        except BaseException as e:
            if reaper is not None:
                reaper.close()
            if not isinstance(e, (ConnectionError, ValueError, RuntimeError)):
                raise
            where = address or "a local cluster"
            raise ConfigError(f"ray: cannot start or join {where} ({e})") from None
        if reaper is not None:
            reaper.watch(context.address_info["session_dir"])
        for sig, handler in handlers.items():
            if handler is not None:
                signal.signal(sig, handler)
    try:
        yield max(1, int(ray.cluster_resources().get("CPU", 1)))
    finally:
        try:
            if owned:
                ray.shutdown()
        finally:
            if reaper is not None:
                reaper.close()


def node_id() -> str:
    """The Ray node this process runs on ("" outside Ray)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
    except Exception:  # pragma: no cover - a Ray without a runtime context
        return ""


def _reraise(error: Exception, item: Any) -> None:
    """A task's failure as this process's error: a project error as itself, anything else as
    :class:`TaskFailed` naming its first line."""
    from ray.exceptions import RayTaskError

    cause = getattr(error, "cause", None) if isinstance(error, RayTaskError) else None
    if isinstance(cause, Primal2Error):
        raise type(cause)(str(cause)) from None
    first = str(error).strip().splitlines()[0] if str(error).strip() else ""
    raise TaskFailed(f"its Ray worker failed ({type(error).__name__}: {first})", item) from None


# ----------------------------------------------------------------------------------- tasks
def _one_cpu(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on a worker that holds one CPU: compiled parallel kernels (observations,
    distance fields) run single-threaded there, since concurrent workers would oversubscribe the
    cores."""
    import numba

    numba.set_num_threads(1)
    return fn(*args)


#: Times a task lost with its worker or node is run again (Ray's retries of system failures; a
#: task that raises is never retried).
TASK_RETRIES = 3


def task_map(
    fn: Callable[..., Any],
    items: Iterable[T],
    shared: tuple = (),
    *,
    cpus: int,
    retries: int = TASK_RETRIES,
) -> Iterator[tuple[T, Any]]:
    """``fn(item, *shared)`` for every item, as Ray tasks of one CPU, inside a :func:`ray_session`;
    yields ``(item, result)`` in the order they finish.

    At most ``2 * cpus`` tasks are in flight, so that a long list costs no memory up front and
    every worker has its next task waiting. ``shared`` values go to the object store once. Tasks
    still running when the consumer stops (an error, a ``break``) are cancelled. A task whose
    worker process or node is lost (a node leaves the cluster, a worker is killed) runs again,
    up to ``retries`` times, wherever the cluster has room; a task that raises does not.

    Raises:
        Primal2Error: the project error a task raised, as itself.
        TaskFailed: a task whose worker died more than ``retries`` times; its ``item`` says
            which.
    """
    import ray
    from ray.exceptions import RayError

    # max_retries counts system failures only (retry_exceptions stays off): a project error
    # is an answer, not a loss.
    remote = ray.remote(num_cpus=1, max_retries=int(retries))(_one_cpu)
    refs = [ray.put(v) for v in shared]
    todo = iter(items)
    in_flight: dict[Any, T] = {}
    try:
        while True:
            while len(in_flight) < 2 * cpus:
                item = next(todo, _END)
                if item is _END:
                    break
                in_flight[remote.remote(fn, item, *refs)] = item
            if not in_flight:
                return
            done, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in done:
                item = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except RayError as e:
                    _reraise(e, item)
                yield item, result
    finally:
        for ref in in_flight:
            ray.cancel(ref, force=True)


_END: Any = object()
#: What a job function of :meth:`ActorPool.run` returns when it has no more jobs.
END: Any = _END


def cluster_cpus() -> int:
    """The CPUs of the Ray cluster this process is connected to (all its nodes)."""
    import ray

    return int(ray.cluster_resources().get("CPU", 0))


def check_workers(count: int, key: str) -> None:
    """Raise a :class:`ConfigError` naming ``key`` when ``count`` one-CPU workers exceed the
    CPUs of the connected cluster (the extra ones would never start)."""
    cpus = cluster_cpus()
    if count > cpus:
        raise ConfigError(
            f"{key}={count}: more workers than the {cpus} CPUs of the Ray cluster (raise "
            "ray.num_cpus for a local cluster, add nodes to the one at ray.address, or use "
            "fewer workers)"
        )


# ----------------------------------------------------------------------------------- actors
class ActorPool:
    """Ray actors of one class, each busy with one job at a time, for a learner's workers.

    Each actor holds one CPU (plus ``resources``) and is spread over the cluster's nodes. An actor
    that dies is restarted by Ray (``max_restarts=-1``); :meth:`run` reports the death once
    (``on_restart``), gives the job it lost to the next actor that is free (the restarted one
    included, once it answers ``pid()`` again: actor classes therefore define ``pid()``), so
    that a job lost with a node that never comes back is done elsewhere.

    Args:
        cls: the actor class.
        args: one tuple of constructor arguments per actor.
        resources: extra Ray resources per actor (e.g. ``{"GPU": 1}``).
        key: the config key that sets the number of actors, for the error below.

    Raises:
        ConfigError: more actors than the cluster has CPUs (they would wait forever for one).
    """

    def __init__(
        self,
        cls: type,
        args: list[tuple],
        resources: dict | None = None,
        key: str = "workers",
    ):
        import ray

        check_workers(len(args), key)
        options: dict[str, Any] = {
            "num_cpus": 1,
            "max_restarts": -1,
            "max_task_retries": 0,
            "scheduling_strategy": "SPREAD",
        }
        if resources:
            options["resources"] = dict(resources)
        actor = ray.remote(**options)(cls)
        self.actors = [actor.remote(*a) for a in args]

    def run(
        self,
        jobs: Iterator[Any] | Callable[[int], Any],
        call: Callable[[Any, Any], Any],
        on_result: Callable[[Any, Any], None],
        stop: Callable[[], bool],
        on_restart: Callable[[int], None] = lambda index: None,
        idle: Callable[[], bool] | None = None,
    ) -> None:
        """Keep every actor busy until ``jobs`` runs out or ``stop()`` is true.

        Args:
            jobs: the jobs, handed out one at a time as actors come free; or a function of
                the actor's index that returns its next job (:data:`END` when there is none).
            call: ``call(actor, job)`` submits a job and returns its object ref.
            on_result: ``on_result(job, result)`` takes each finished job (not called once
                ``stop()`` is true: results past the budget are dropped).
            stop: whether to hand out no more jobs and return.
            on_restart: called once per actor death, with the actor's index.
            idle: run whenever nothing has finished; returns whether it did any work (if not,
                the pool waits up to a second).
        """
        import ray

        died = (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError)
        # ref -> (actor index, its job, whether the ref is a probe of a restarting actor)
        pending: dict[Any, tuple[int, Any, bool]] = {}
        # Jobs of actors that died, for the next actor that is free: a restarting actor may
        # never come back (its node left and no other has room), and its job must not wait.
        lost: deque = deque()
        free: set[int] = set()  # live actors with nothing to do (the jobs ran out)

        def submit(index: int) -> None:
            if stop():
                return
            if lost:
                job = lost.popleft()
            else:
                job = jobs(index) if callable(jobs) else next(jobs, _END)
            if job is _END:
                free.add(index)
                return
            free.discard(index)
            pending[call(self.actors[index], job)] = (index, job, False)

        for index in range(len(self.actors)):
            submit(index)
        while pending and not stop():
            done, _ = ray.wait(list(pending), num_returns=1, timeout=0)
            if not done and (idle is None or not idle()):
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            if not done:
                continue
            index, job, probing = pending.pop(done[0])
            actor = self.actors[index]
            try:
                result = ray.get(done[0])
            except died:
                free.discard(index)
                if not probing:
                    on_restart(index)
                    lost.append(job)
                    while lost and free:
                        submit(free.pop())
                pending[actor.pid.remote()] = (index, None, True)
                continue
            if probing:
                # Restarted: the next job (a lost one first), unless the budget ran out.
                submit(index)
                continue
            if stop():
                continue
            on_result(job, result)
            submit(index)

    def kill(self) -> None:
        """End every actor (and any job still running on it)."""
        import ray

        for actor in self.actors:
            ray.kill(actor)
