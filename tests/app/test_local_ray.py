"""The embedded local Ray listens on 127.0.0.1 only (every TCP socket of every process it starts), and its
GCS keeps a bounded number of task events."""

from __future__ import annotations

import base64
import ipaddress
import json
import os
import shutil
import subprocess
import sys
import tempfile

from app.local_ray import TASK_EVENTS_KEPT

PROBE = """
import json, os, psutil, ray
from ray._private import ray_constants
from app.local_ray import SINGLE_MACHINE_VAR, start_local_ray
start_local_ray(1, log_to_driver=False)

@ray.remote
def ping():
    return os.getpid()

ray.get(ping.remote())  # a worker process, with its own gRPC server
listening = []
for proc in [psutil.Process(), *psutil.Process().children(recursive=True)]:
    try:
        conns = proc.net_connections(kind="inet")
    except psutil.Error:
        continue
    listening += [[proc.name(), c.laddr.ip, c.laddr.port] for c in conns if c.status == psutil.CONN_LISTEN]
gcs = [p.cmdline() for p in psutil.Process().children(recursive=True) if p.name() == "gcs_server"]
configs = [a.split("=", 1)[1] for a in gcs[0] if a.startswith("--config_list=")]
restored = ray_constants.ENABLE_RAY_CLUSTER and SINGLE_MACHINE_VAR not in os.environ
ray.shutdown()
print(json.dumps({"listening": listening, "restored": restored, "gcs_config": configs}))
"""


def _loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip)
    mapped = getattr(address, "ipv4_mapped", None)  # ::ffff:127.0.0.1
    return (mapped or address).is_loopback


def test_every_socket_of_the_embedded_ray_is_on_loopback():
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    probe = json.loads(done.stdout.strip().splitlines()[-1])
    names = {name for name, _, _ in probe["listening"]}
    assert {"gcs_server", "raylet"} <= names, probe  # the probe saw Ray's servers
    assert len(probe["listening"]) >= 5, probe
    exposed = [s for s in probe["listening"] if not _loopback(s[1])]
    assert not exposed, exposed
    assert probe["restored"]  # the driver's own setting is back: later `ray start --address` still works
    (config,) = probe["gcs_config"]  # what the GCS was started with (Ray's base64 JSON)
    assert json.loads(base64.b64decode(config))["task_events_max_num_task_in_gcs"] == TASK_EVENTS_KEPT


BESIDE_A_CLUSTER = """
import json, ray
from ray.cluster_utils import Cluster
from app.local_ray import start_local_ray
cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})  # its address in RAY_TMPDIR/ray
try:
    start_local_ray(1, log_to_driver=False)
    own = ray.get_runtime_context().gcs_address
    ray.shutdown()
finally:
    cluster.shutdown()
print(json.dumps({"own": own, "cluster": cluster.address}))
"""


def test_the_embedded_ray_is_a_new_instance_beside_a_running_cluster():
    """A cluster's address left in Ray's temp dir (as ``ray start`` or another test's ``Cluster`` leaves it)
    is not joined: ``ray.init`` without an address would connect there and refuse ``num_cpus``."""
    tmp = tempfile.mkdtemp(prefix="drv-")  # short: Ray's AF_UNIX socket paths stay below 108 bytes
    env = {**os.environ, "RAY_TMPDIR": tmp}
    env.pop("RAY_ADDRESS", None)
    try:
        done = subprocess.run(
            [sys.executable, "-c", BESIDE_A_CLUSTER], capture_output=True, text=True, timeout=180, env=env
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    assert done.returncode == 0, done.stderr[-2000:]
    addresses = json.loads(done.stdout.strip().splitlines()[-1])
    assert addresses["own"] != addresses["cluster"], addresses
