"""An ordered, fault-tolerant map over Ray actors (the ``[distributed]`` extra).

:class:`RayPool` starts ``workers`` actors of a class on a local Ray instance or on a cluster
(``address``), sends them jobs from an iterator, and yields the results **in job order**, with a
bounded number of jobs in flight. When an actor dies (its process is killed, its node is lost),
the jobs it held are sent again to a fresh actor, so every job's result is yielded exactly once:
a consumer that writes results as they come gets nothing twice and loses nothing. Exceptions
raised by the job itself are not retried; they propagate (as Ray's ``RayTaskError``).

Ray is imported lazily, so kopt-gym works without it; ``pip install 'kopt-gym[distributed]'``
installs it. Jobs must be deterministic in their arguments for a redone job to give the same
result (the collectors derive every random seed from the job).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.optional import require

__all__ = ["RayPool", "import_ray"]


def import_ray():
    """The ``ray`` module, or an error that says how to install it."""
    return require("ray", needed_by="running on Ray", extra="distributed",
                   alternative="; or use the local process pool (the default)")  # fmt: skip


class RayPool:
    """``workers`` Ray actors of ``actor_class(*init_args)``, mapped over jobs in order.

    Args:
        actor_class: a plain class; each actor is ``actor_class(*init_args)`` in its own
            process with ``num_cpus=1``. The method named in :meth:`imap` is called with one job.
        init_args: constructor arguments (picklable).
        workers: number of actors.
        address: None starts a local Ray instance with ``workers`` CPUs (or reuses the one this
            process already started); ``"auto"`` or ``"ray://host:port"`` / ``"host:port"``
            joins a running cluster (its nodes need kopt-gym installed).
        in_flight: jobs queued per actor, so an actor never waits for the driver.
        max_restarts: how many dead actors are replaced before giving up.

    ``restarts`` counts replaced actors; ``worker_pids()`` gives the actors' process ids.
    """

    def __init__(
        self,
        actor_class: type,
        init_args: tuple = (),
        workers: int = 2,
        address: str | None = None,
        in_flight: int = 2,
        max_restarts: int = 100,
    ) -> None:
        if int(workers) < 1 or int(in_flight) < 1:
            raise InvalidArgumentError(f"workers={workers}, in_flight={in_flight}; pass ints >= 1")
        ray = self._ray = import_ray()
        self._started = False
        if not ray.is_initialized():
            # Ray renices its workers by +15 by default; keep the driver's niceness instead (a
            # job started with `nice -n 15` should not end up starved at 19 behind its peers).
            os.environ.setdefault("RAY_worker_niceness", "0")
            kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False)
            if address is None:
                kwargs["num_cpus"] = int(workers)
            ray.init(address=address, **kwargs)
            self._started = True
        self._remote = ray.remote(num_cpus=1, max_restarts=0)(actor_class)
        self._init_args = tuple(init_args)
        self.workers, self.in_flight = int(workers), int(in_flight)
        self.max_restarts = int(max_restarts)
        self.restarts = 0
        self._actors = [self._remote.remote(*self._init_args) for _ in range(self.workers)]
        self._generation = [0] * self.workers

    def worker_pids(self) -> list[int]:
        """Process id of every live actor (waits for actors still starting)."""
        return self._ray.get([a.__ray_call__.remote(lambda _self: os.getpid()) for a in
                              self._actors])  # fmt: skip

    def wait_ready(self) -> None:
        """Block until every actor has been constructed (e.g. before timing)."""
        self.worker_pids()

    def _replace(self, slot: int) -> None:
        if self.restarts >= self.max_restarts:
            raise RuntimeError(
                f"{self.restarts} Ray actors died; giving up (see the Ray logs in /tmp/ray)"
            )
        self._ray.kill(self._actors[slot], no_restart=True)
        self._actors[slot] = self._remote.remote(*self._init_args)
        self._generation[slot] += 1
        self.restarts += 1

    def imap(
        self,
        method: str,
        jobs: Iterable[Any],
        look_ahead: int | None = None,
        on_restart: Callable[[int], None] | None = None,
    ) -> Iterator[Any]:
        """Yield ``actor.method(job)`` for every job, in the jobs' order.

        At most ``look_ahead`` (default ``2 * in_flight * workers``) results are held or in
        flight at a time, so memory stays bounded for an endless job iterator. A job whose
        actor died is run again on a replacement; ``on_restart(restarts)`` is then called.
        """
        ray = self._ray
        lost = (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError)
        limit = look_ahead or 2 * self.in_flight * self.workers
        source = enumerate(jobs)
        pending: dict[Any, tuple[int, int, int, Any]] = {}  # ref -> (index, slot, gen, job)
        load = [0] * self.workers
        done: dict[int, Any] = {}
        next_index, exhausted = 0, False

        def submit(index: int, job: Any, slot: int | None = None) -> None:
            if slot is None:
                slot = min(range(self.workers), key=load.__getitem__)
            ref = getattr(self._actors[slot], method).remote(job)
            pending[ref] = (index, slot, self._generation[slot], job)
            load[slot] += 1

        while True:
            while (
                not exhausted and len(pending) + len(done) < limit and min(load) < (self.in_flight)
            ):
                item = next(source, None)
                if item is None:
                    exhausted = True
                else:
                    submit(*item)
            if next_index in done:
                yield done.pop(next_index)
                next_index += 1
                continue
            if not pending:  # every job was yielded (next_index is always pending or done)
                return
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            index, slot, generation, job = pending.pop(ref)
            load[slot] -= 1
            try:
                done[index] = ray.get(ref)
            except lost:
                if generation == self._generation[slot]:  # first news of this actor's death
                    self._replace(slot)
                    if on_restart is not None:
                        on_restart(self.restarts)
                submit(index, job, slot)

    def close(self) -> None:
        """Kill the actors; shut Ray down if this pool started it."""
        for actor in self._actors:
            self._ray.kill(actor, no_restart=True)
        self._actors = []
        if self._started:
            self._ray.shutdown()
            self._started = False

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
