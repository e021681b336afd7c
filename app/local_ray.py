"""The embedded local Ray that ``drover train`` / ``tune`` / ``serve`` start when no ``RAY_ADDRESS`` is
given: every socket on the loopback interface.

Ray binds each of its gRPC servers (GCS, raylet, object manager, every worker) and its agents' ports
to loopback only when the node's IP is ``127.0.0.1``; on Linux ``ray.init(_node_ip_address="127.0.0.1")``
is rewritten to the machine's routable IP unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (Ray's
single-machine mode, the default on macOS and Windows). That setting holds for the processes this
``ray.init`` starts and for the driver while it connects, then the driver's own setting is restored, so
a later ``ray start --address`` or ``ray.cluster_utils.Cluster`` in the same process still works. To
listen on other interfaces, start a cluster (``ray start --head``, ``cluster.yaml``) and set
``RAY_ADDRESS``.

The embedded Ray is always a new instance (``address="local"``): with no address ``ray.init`` would join
the cluster whose address the last ``ray start`` or ``ray.cluster_utils.Cluster`` on the machine left in
``/tmp/ray/ray_current_cluster``, and refuse the ``num_cpus`` it was given.

The GCS keeps the events of the last ``task_events_max_num_task_in_gcs`` tasks for the dashboard's task
view; at Ray's default (100,000) a long run's GCS grows by the events of every sample request, weight
broadcast and metrics call until that many have run (days at IMPALA's call rate). The local Ray keeps
:data:`TASK_EVENTS_KEPT`; a cluster sets ``RAY_task_events_max_num_task_in_gcs`` on its head node
(``cluster.yaml``).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

LOOPBACK = "127.0.0.1"
TASK_EVENTS_KEPT = 10_000
SINGLE_MACHINE_VAR = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextlib.contextmanager
def _single_machine() -> Iterator[None]:
    from ray._private import ray_constants

    saved_env, saved_flag = os.environ.get(SINGLE_MACHINE_VAR), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[SINGLE_MACHINE_VAR] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_flag
        if saved_env is None:
            os.environ.pop(SINGLE_MACHINE_VAR, None)
        else:
            os.environ[SINGLE_MACHINE_VAR] = saved_env


def start_local_ray(num_cpus: int, **kwargs: Any) -> None:
    """``ray.init`` of a new single-machine Ray bound to 127.0.0.1 (``kwargs`` go to ``ray.init``)."""
    import ray

    system_config = {"task_events_max_num_task_in_gcs": TASK_EVENTS_KEPT, **kwargs.pop("_system_config", {})}
    with _single_machine():
        ray.init(
            address="local",  # a new instance, even where a `ray start` or Cluster left its address in /tmp/ray
            num_cpus=num_cpus,
            include_dashboard=False,
            _node_ip_address=LOOPBACK,
            _system_config=system_config,
            **kwargs,
        )
