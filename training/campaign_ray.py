"""The Ray engine: every campaign mission is one Ray task.

- The task runs :func:`training.campaign.fly_mission` in a Ray worker process. Ray reuses its
  workers, and the in-process env and controllers are cached in the worker's module state, so a
  worker loads each controller's weights once, not once per mission.
- A task whose worker died (killed, out of memory, a lost node) is retried by Ray
  (``max_retries``); a mission that fails for its own reasons comes back as a failed record and
  is not retried.
- The campaign object is put in Ray's object store once and shared by every task.
- A ``--mavlink`` mission starts its SITL and daemon on free 127.0.0.1 ports of the node it runs
  on, inside its task.
"""

from __future__ import annotations

import re
import socket
from collections.abc import Callable
from typing import Any

from simulator.attacks import ScenarioError
from training.campaign import Campaign, MissionJob, fly_mission

MAX_RETRIES = 3  # Ray retries of a mission whose worker died
CONNECT_TIMEOUT_S = 5.0  # how long --address may take to answer before it is refused
_ADDRESS = re.compile(r"^(?:ray://)?(?P<host>[A-Za-z0-9_.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})$")
_initialised_here = False
_worker_ready = False


def require_ray() -> None:
    """A one-line error when Ray is not installed."""
    try:
        import ray  # noqa: F401
    except ModuleNotFoundError:
        raise ScenarioError("ray is not installed: pip install 'armor-mav[ray]'") from None


def check_address(address: str) -> None:
    """Refuse an address that is not ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``, or that nothing answers at
    (Ray itself would wait minutes for a cluster that is not there)."""
    if address == "auto":
        return
    m = _ADDRESS.match(address)
    if not m or not 0 < int(m["port"]) < 65536:
        raise ScenarioError(f"bad --address {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        with socket.create_connection((m["host"].strip("[]"), int(m["port"])), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise ScenarioError(f"no Ray cluster answers at --address {address}: {e.strerror or e}") from None


def connect(address: str | None, workers: int) -> int:
    """Join the cluster at ``address`` (None: start a local Ray with ``workers`` CPUs) unless this process is
    already connected; the cluster's CPU count."""
    global _initialised_here
    import ray

    if not ray.is_initialized():
        try:
            ray.init(address=address, num_cpus=workers if address is None else None, include_dashboard=False,
                     log_to_driver=False, logging_level="ERROR")
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ScenarioError(f"cannot start or join Ray at {address or 'a local Ray'}: {e}") from None
        _initialised_here = True
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _fly_task(c: Campaign, controller: str, k: int, mavlink: bool, keep: bool) -> dict:
    """Body of the Ray task (module level, so workers import it rather than unpickle a copy)."""
    global _worker_ready
    if not _worker_ready:
        from training.campaign_engines import _worker_init

        _worker_init()
        _worker_ready = True
    return fly_mission((c, controller, k, mavlink, keep))


def _lost(job: MissionJob, err: Exception) -> dict:
    first = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return {"controller": job[1], "k": job[2], "status": "failed",
            "error": f"{type(err).__name__} after {MAX_RETRIES} retries: {first}"}


def run_on_ray(jobs: list[MissionJob], on_result: Callable[[dict], Any], address: str | None, workers: int) -> int:
    """Submit every job as a Ray task and hand each record to ``on_result`` as it lands; the cluster's CPUs.

    Interrupted (Ctrl-C), the tasks still queued or running are cancelled; what landed is kept.
    """
    import ray

    cpus = connect(address, workers)
    if not jobs:
        return cpus
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_fly_task)
    c_ref = ray.put(jobs[0][0])
    refs = {task.remote(c_ref, *j[1:]): j for j in jobs}
    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                job = refs.pop(ref)
                try:
                    record = ray.get(ref)
                except ray.exceptions.RayError as e:  # the worker died more often than Ray retries
                    record = _lost(job, e)
                on_result(record)
    finally:
        for ref in refs:
            ray.cancel(ref, force=True)
    return cpus


def shutdown() -> None:
    """Stop the local Ray this module started (a joined cluster is left running)."""
    global _initialised_here
    import ray

    if _initialised_here and ray.is_initialized():
        ray.shutdown()
    _initialised_here = False
