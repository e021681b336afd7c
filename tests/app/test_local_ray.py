"""The embedded local Ray listens on 127.0.0.1 only (every TCP socket of every process it starts), and its
GCS keeps a bounded number of task events."""

from __future__ import annotations

import base64
import ipaddress
import json
import subprocess
import sys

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
