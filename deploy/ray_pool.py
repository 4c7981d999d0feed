"""The labeller pool on Ray: one actor per worker, one CPU each, restarted when it dies.

This is wiring only: :class:`labeler.worker.LabelWorker` becomes a Ray actor
as it is (it never knows), and :class:`RayBackend` gives the dispatcher
(:mod:`labeler.dispatch`) the ``submit``/``wait`` it needs, over ``ray.wait``
rather than ``ray.util.ActorPool`` (which drops a dead actor for good and
queues without bound). Jobs and results cross Ray as wire payloads (bytes),
so no object of ours is pickled.

Workers are spread over the cluster's nodes (``SPREAD``). A worker that dies
is restarted by Ray (``max_restarts``); its in-flight calls fail with an actor
error, which the backend reports as :class:`labeler.dispatch.WorkerLost` so
the dispatcher submits them again.
"""
from __future__ import annotations

import logging
import os
import sys

from labeler.dispatch import WorkerLost
from labeler.worker import LabelWorker, WorkerSpec

log = logging.getLogger(__name__)

AUTH_ENV = "RAY_AUTH_MODE"
NICENESS_ENV = "RAY_worker_niceness"
"""Ray's niceness of its worker processes (read when the node starts; Ray's default is 15)."""
TASK_EVENTS_ENV = "RAY_task_events_report_interval_ms"
"""0 turns off the task events Ray's workers report to its GCS (for its dashboard and state API, which a local Ray
here does not run): kept there, they grew the GCS by about 7 MB a minute at the labeller's 5 calls a second."""


def init_ray(*, address: str | None, num_cpus: int | None, namespace: str = "labyrinth") -> str:
    """Join the cluster at ``address`` (or at ``$RAY_ADDRESS``), or start a local Ray of our own with ``num_cpus`` CPUs.

    Returns the address of the cluster joined or started.

    A local Ray is always a new one (``ray.init(address="local")``): Ray's own
    default with no address joins whatever cluster ``ray start`` last left in
    its session directory, which on a shared machine may be someone else's.
    A cluster is named explicitly, by ``address`` or ``$RAY_ADDRESS``.

    A local Ray runs with Ray's token authentication (``RAY_AUTH_MODE=token``,
    unless the environment says otherwise; Ray's own default for a local Ray
    only since 2.59): its GCS and raylets listen on every interface of the
    machine, not on loopback alone (``ray.init``'s ``_node_ip_address`` does
    not change that, with Ray 2.61), so without a token anyone who can reach
    the machine could run code in the run (tests/deploy/test_ray_outsider.py).
    Ray makes the token, once, in ``~/.ray/auth_token`` (mode 0600) where none
    is given (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``); every process of
    this user on this machine then shares it. Ray reads ``RAY_AUTH_MODE`` once,
    when ``ray`` is first imported; in a process that imported ``ray`` earlier,
    the mode it read stands and the local cluster is started in the same mode
    (a client and a cluster that disagree refuse each other).

    A local Ray's workers run at normal priority (``RAY_worker_niceness=0``,
    unless the environment says otherwise): Ray nices them to 15 by default,
    and on shared cores the expert workers, the pipeline's bottleneck, then
    get only what the learner's training, the actor and any other job leave.
    """
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None:
        _local_environment()
    import ray

    if ray.is_initialized():
        return ray.get_runtime_context().gcs_address
    kwargs = dict(namespace=namespace, log_to_driver=False, configure_logging=False)
    if address is None:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, **kwargs)
    else:
        ray.init(address=address, **kwargs)
    return ray.get_runtime_context().gcs_address


def _local_environment() -> None:
    """The environment a local Ray is started with: workers at normal priority unless the environment says
    otherwise, and one authentication mode for this client and its cluster (token, unless ``RAY_AUTH_MODE``
    names another)."""
    os.environ.setdefault(NICENESS_ENV, "0")
    os.environ.setdefault(TASK_EVENTS_ENV, "0")
    if "ray" not in sys.modules:
        os.environ.setdefault(AUTH_ENV, "token")  # Ray's default for a local Ray only since 2.59
        return
    try:
        from ray._raylet import AuthenticationMode, get_authentication_mode
    except ImportError:  # a Ray before token authentication
        return
    # ray is imported: its mode is fixed in this process; the cluster's processes inherit os.environ
    os.environ[AUTH_ENV] = "token" if get_authentication_mode() == AuthenticationMode.TOKEN else "disabled"


class _RayLabelWorker(LabelWorker):
    """The worker as Ray runs it: the same worker, plus where it runs."""

    def node(self) -> str:
        import ray

        return ray.get_runtime_context().get_node_id()


class RayBackend:
    """``n`` LabelWorker actors on the current Ray cluster."""

    def __init__(self, spec: WorkerSpec, n: int, *, prefix: str = "w", max_restarts: int = -1,
                 num_cpus: float = 1.0):
        import ray

        self.ray = ray
        remote = ray.remote(num_cpus=num_cpus, max_restarts=max_restarts, max_task_retries=0)(_RayLabelWorker)
        self.actors = {
            f"{prefix}{i}": remote.options(scheduling_strategy="SPREAD").remote(spec, name=f"{prefix}{i}")
            for i in range(n)
        }
        self._refs: dict = {}
        self._asked: dict = {}
        """Each worker's figures asked for and not yet back: ref -> worker (:meth:`poll_stats`)."""
        self._figures: dict[str, dict] = {}
        """Each worker's newest figures that came back."""

    @property
    def address(self) -> str:
        """The address of the Ray cluster the workers run on."""
        return self.ray.get_runtime_context().gcs_address

    def workers(self) -> list[str]:
        return list(self.actors)

    def submit(self, worker: str, payload: bytes):
        ref = self.actors[worker].label_payload.remote(payload)
        self._refs[ref] = worker
        return ref

    def submit_many(self, worker: str, payloads: list[bytes]):
        """Several batches in one Ray call (its result: their labels' payloads, in order)."""
        ref = self.actors[worker].label_payloads.remote(payloads)
        self._refs[ref] = worker
        return ref

    def wait(self, handles, timeout):
        """The calls done within ``timeout``: back as soon as one is (waiting for all of them, or for the whole
        timeout, held a finished worker's next call back by up to ``timeout``), with every other one done by then."""
        handles = list(handles)
        ready, rest = self.ray.wait(handles, num_returns=1, timeout=timeout, fetch_local=True)
        if ready and rest:
            more, _ = self.ray.wait(rest, num_returns=len(rest), timeout=0, fetch_local=True)
            ready += more
        out = []
        for ref in ready:
            self._refs.pop(ref, None)
            try:
                out.append((ref, self.ray.get(ref)))
            except (self.ray.exceptions.RayActorError, self.ray.exceptions.ActorUnavailableError) as exc:
                out.append((ref, WorkerLost(type(exc).__name__)))
            except self.ray.exceptions.RayTaskError as exc:  # the worker raised: a bug or a bad job
                log.error("labeller worker call failed: %s", exc)
                out.append((ref, WorkerLost(f"task error: {str(exc)[:200]}")))
        return out

    def pids(self) -> dict[str, int]:
        """Each worker's process id (the integration test kills one)."""
        return {name: self.ray.get(actor.pid.remote()) for name, actor in self.actors.items()}

    def stats(self) -> dict[str, dict]:
        """Each worker's figures (``LabelWorker.stats``), waiting up to 5 s for each: for a pool with nothing in
        flight (a call for figures waits behind the worker's labels)."""
        out = {}
        for name, actor in self.actors.items():
            try:
                out[name] = self.ray.get(actor.stats.remote(), timeout=5)
            except Exception:  # noqa: BLE001 - a dead or restarting worker has no figures
                out[name] = {}
        return out

    def poll_stats(self) -> dict[str, dict]:
        """The workers' newest figures, without waiting: what came back of the last asks, and a new ask of every
        worker not still asked. For the labeller service's own loop while labels flow, where each ask waits behind
        the worker's labels: a read that waited for each worker in turn took a minute for 64 workers of 1 s
        calls, and needed a thread of its own beside the loop that talks to Ray."""
        if self._asked:
            ready, _ = self.ray.wait(list(self._asked), num_returns=len(self._asked), timeout=0, fetch_local=True)
            for ref in ready:
                name = self._asked.pop(ref)
                try:
                    self._figures[name] = self.ray.get(ref, timeout=0)
                except Exception:  # noqa: BLE001 - a dead or restarting worker has no figures; asked again next time
                    pass
        waiting = set(self._asked.values())
        for name, actor in self.actors.items():
            if name not in waiting:
                self._asked[actor.stats.remote()] = name
        return dict(self._figures)

    def close(self) -> None:
        for actor in self.actors.values():
            try:
                self.ray.kill(actor)
            except Exception:  # noqa: BLE001
                pass
