"""A ``ray start --head --block`` on loopback, in its own process group, stopped by that group."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RayHead:
    """``with RayHead(num_cpus=2) as head:`` → ``head.dashboard_url``, ``head.metrics_url``, ``head.address``."""

    def __init__(self, num_cpus: int, resources: str | None = None) -> None:
        self.num_cpus = num_cpus
        # Short: Ray's AF_UNIX socket paths under the temp dir must stay below 108 bytes.
        self.root = Path(tempfile.mkdtemp(prefix="drv-"))
        self.temp_dir = self.root / "ray"
        self.log_path = self.root / "ray_head.log"
        self.resources = resources
        self.gcs_port, self.dashboard_port, self.metrics_port = free_port(), free_port(), free_port()
        self.address = f"127.0.0.1:{self.gcs_port}"
        self.dashboard_url = f"http://127.0.0.1:{self.dashboard_port}"
        self.metrics_url = f"http://127.0.0.1:{self.metrics_port}/metrics"
        # `python` inside jobs is this interpreter, as on a machine where Drover's venv is active.
        self.env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
        self.env.pop("RAY_ADDRESS", None)
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> RayHead:
        cmd = [
            str(Path(sys.executable).parent / "ray"),
            "start",
            "--head",
            "--block",
            "--node-ip-address",
            "127.0.0.1",
            "--port",
            str(self.gcs_port),
            "--dashboard-host",
            "127.0.0.1",
            "--dashboard-port",
            str(self.dashboard_port),
            "--metrics-export-port",
            str(self.metrics_port),
            "--num-cpus",
            str(self.num_cpus),
            "--temp-dir",
            str(self.temp_dir),
            "--disable-usage-stats",
            # Fixed defaults (52365, 10001) collide with any other Ray on the machine.
            "--dashboard-agent-listen-port",
            str(free_port()),
            "--ray-client-server-port",
            str(free_port()),
        ]
        if self.resources:
            cmd += ["--resources", self.resources]
        self.log = open(self.log_path, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            cmd, env=self.env, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True
        )
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                with urllib.request.urlopen(f"{self.dashboard_url}/api/version", timeout=2):
                    return self
            except urllib.error.HTTPError:  # up, and asking for Ray's auth token
                return self
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"ray start exited: {self.log_path.read_text()}") from None
                time.sleep(1)
        self.__exit__()
        raise TimeoutError("the Ray head's dashboard did not come up within 120 s")

    def auth_header(self) -> dict[str, str]:
        """The header Ray's token authentication (on by default in Ray 2.61) asks for."""
        token = (
            subprocess.run(
                [str(Path(sys.executable).parent / "ray"), "get-auth-token"],
                env=self.env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            .stdout.strip()
            .splitlines()
        )
        return {"Authorization": f"Bearer {token[-1]}"} if token else {}

    def __exit__(self, *exc) -> None:
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)  # raylet, workers and dashboard stop on SIGTERM
            self.proc.wait(timeout=15)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.log.close()
        self.proc = None
        shutil.rmtree(self.root, ignore_errors=True)
