"""Ray for the experiments that outgrow one machine (the ``lgtc[ray]`` extra).

``start_ray(address)``: ``"local"`` (or None) starts a Ray on this machine, bound to
127.0.0.1, without the dashboard; any other address (``"HOST:6379"``, ``"auto"``) joins a
cluster started with ``ray start --head``. Ray's usage statistics are off unless
``RAY_USAGE_STATS_ENABLED`` says otherwise. The runs of a comparison or a sweep write their
files under the output folder: on a cluster it must be a folder every node sees (a shared
file system), as for Ray Tune's ``storage_path``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

from lgtc.validation import require_extra

LOCAL = "local"


def require_ray() -> None:
    """Raise a ``ValueError`` naming the extra when Ray is not installed."""
    require_extra("ray", "ray", "running on Ray (--ray, lgtc sweep)")


def start_ray(address: str | None, num_cpus: int | None = None) -> bool:
    """Connect to Ray (see the module docstring); ``num_cpus`` sizes a local Ray. Returns
    True when this call started it (the caller then shuts it down)."""
    require_ray()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    local = address in (None, "", LOCAL)
    if local:  # Ray takes the loopback address for the node only when told it is not a cluster
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    import ray

    if ray.is_initialized():
        return False
    if local:
        try:  # read when ray.init resolves 127.0.0.1 (ray was perhaps imported before)
            from ray._private import ray_constants

            ray_constants.ENABLE_RAY_CLUSTER = False
        except (ImportError, AttributeError):
            pass
        ray.init(
            num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1",
            object_store_memory=256 * 2**20, configure_logging=False,
        )  # fmt: skip
    else:
        ray.init(address=address, configure_logging=False)
    return True


def stop_ray(started: bool) -> None:
    if started:
        import ray

        ray.shutdown()


def run_tasks(
    fn: Callable[[Any], Any], jobs: list[Any], num_cpus: float = 1.0
) -> Iterator[tuple[Any, Any]]:
    """Run ``fn(job)`` for every job as a Ray task (``num_cpus`` each); yield ``(job,
    result)`` as they finish. A task's exception is raised here."""
    import ray

    remote = ray.remote(num_cpus=num_cpus, max_retries=0)(fn)
    pending = {remote.remote(j): j for j in jobs}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            yield pending.pop(ref), ray.get(ref)
