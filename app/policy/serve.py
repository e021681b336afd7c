"""``drover serve``: an exported policy behind a Ray Serve HTTP deployment, with dynamic request batching.

Routes (bound to 127.0.0.1 unless ``--host`` says otherwise):

- ``POST /act``: ``{"observation": OBS}`` → ``{"action": ACTION}``, or ``{"observations": [OBS, ...]}`` →
  ``{"actions": [ACTION, ...]}``; observations as JSON (nested lists; dicts for Dict spaces).
  Concurrent requests are merged into one onnxruntime call by ``@serve.batch`` (up to
  ``max_batch_size`` observations, waiting at most ``batch_wait_timeout_s`` for more). The wait is
  adaptive: a batch waits only while other requests are in flight (being read or parsed), so a lone
  client pays no batching delay and many clients fill the batch.
- ``GET /healthz``: ``{"status": "ok"}``; ``GET /spec``: the exported file's sidecar.

Requests reach the replica directly: Serve's throughput-optimised mode (``RAY_SERVE_THROUGHPUT_OPTIMIZED``:
direct ingress, user code on the replica's event loop) runs the HTTP server inside the replica on ``port``,
so a request costs no proxy hop and no Ray actor call; Serve's own proxy listens on a spare loopback port.

A request that is not valid JSON, names no observation, has the wrong keys, shapes or dtypes,
non-finite numbers, or a body over ``max_body_bytes`` gets HTTP 400 with ``{"error": ONE LINE}``; the
deployment goes on serving.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np
from ray import serve
from starlette.requests import Request
from starlette.responses import JSONResponse

from app.local_ray import start_local_ray
from app.policy.onnx_policy import BadObservation, OnnxPolicy, to_json

DEFAULT_PORT = 8000
MAX_BODY_BYTES = 8 * 2**20


class BadRequest(ValueError):
    """HTTP 400: the message is the response's one-line error."""


@serve.deployment(max_ongoing_requests=256, ray_actor_options={"num_cpus": 0})
class PolicyServer:
    """One replica holding an ``OnnxPolicy``."""

    def __init__(
        self,
        policy_path: str,
        max_batch_size: int = 64,
        batch_wait_timeout_s: float = 0.002,
        max_body_bytes: int = MAX_BODY_BYTES,
    ) -> None:
        self.policy = OnnxPolicy(policy_path)
        self.max_body_bytes = max_body_bytes
        self.rng = np.random.default_rng()
        self.batch_wait_timeout_s = batch_wait_timeout_s
        self.in_flight = 0
        # serve.batch wraps the method in an object with these setters; its type hints do not say so.
        self.act_batch.set_max_batch_size(max_batch_size)  # type: ignore[attr-defined]
        self.act_batch.set_batch_wait_timeout_s(batch_wait_timeout_s)  # type: ignore[attr-defined]

    @serve.batch(max_batch_size=64, batch_wait_timeout_s=0.002)
    async def act_batch(self, requests: list[dict[str, np.ndarray]]) -> list[list[Any]]:
        """One onnxruntime call for the observations of every request in the batch, split back per request."""
        sizes = [len(next(iter(r.values()))) for r in requests]
        feeds = {k: np.concatenate([r[k] for r in requests]) for k in requests[0]}
        actions = self.policy.actions(self.policy.run(feeds, self.rng))
        out, start = [], 0
        for n in sizes:
            out.append(actions[start : start + n])
            start += n
        return out

    async def __call__(self, request: Request) -> JSONResponse:
        path, method = request.url.path.rstrip("/") or "/", request.method
        if path == "/healthz" and method == "GET":
            return JSONResponse({"status": "ok"})
        if path == "/spec" and method == "GET":
            return JSONResponse(self.policy.spec)
        if path != "/act":
            return JSONResponse({"error": f"no route {path}; routes: POST /act, GET /healthz, GET /spec"}, 404)
        if method != "POST":
            return JSONResponse({"error": f"/act takes POST, not {method}"}, 405)
        self.in_flight += 1
        try:
            try:
                single, feeds = await self._parse(request)
            except (BadRequest, BadObservation) as err:
                return JSONResponse({"error": str(err)}, 400)
            # Read by serve.batch when this request opens a batch: wait for others only if others are coming.
            wait_s = self.batch_wait_timeout_s if self.in_flight > 1 else 0.0
            self.act_batch.set_batch_wait_timeout_s(wait_s)  # type: ignore[attr-defined]
            actions = to_json(await self.act_batch(feeds))
        finally:
            self.in_flight -= 1
        return JSONResponse({"action": actions[0]} if single else {"actions": actions})

    async def _parse(self, request: Request) -> tuple[bool, dict[str, np.ndarray]]:
        body = bytearray()
        size = 0
        async for chunk in request.stream():  # read to the end (a client still sending would see a reset), keep
            size += len(chunk)  # at most max_body_bytes
            if size <= self.max_body_bytes:
                body += chunk
        if size > self.max_body_bytes:
            raise BadRequest(f"body of {size} bytes; allowed: at most {self.max_body_bytes}")
        try:
            message = json.loads(body, parse_constant=_reject_constant)
        except (ValueError, RecursionError) as err:
            raise BadRequest(f"body is not JSON ({str(err).splitlines()[0]})") from None
        if not isinstance(message, dict) or ("observation" in message) == ("observations" in message):
            raise BadRequest('expected {"observation": OBS} or {"observations": [OBS, ...]}')
        single = "observation" in message
        observations = [message["observation"]] if single else message["observations"]
        return single, self.policy.batch_inputs(observations)


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name}")


def throughput_optimized_env(port: int) -> dict[str, str]:
    """Environment for Serve's throughput-optimised mode with the replica's HTTP server on ``port`` alone.

    Read by the Serve controller and replica processes when they start (Ray workers inherit the driver's
    environment). No drain period on shutdown: there is no external load balancer to drain from.
    """
    return {
        "RAY_SERVE_THROUGHPUT_OPTIMIZED": "1",
        "RAY_SERVE_ENABLE_DIRECT_INGRESS": "1",
        "RAY_SERVE_DIRECT_INGRESS_MIN_HTTP_PORT": str(port),
        "RAY_SERVE_DIRECT_INGRESS_MAX_HTTP_PORT": str(port + 1),
        "RAY_SERVE_DIRECT_INGRESS_PORT_RETRY_COUNT": "1",
        "RAY_SERVE_DIRECT_INGRESS_MIN_DRAINING_PERIOD_S": "0",
    }


def check_port_free(host: str, port: int) -> None:
    """UsageError (one line) unless ``host:port`` can be bound: checked before Ray starts."""
    from app.experiment import UsageError

    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError as err:
            raise UsageError(
                f"--port {port}: {host}:{port} cannot be bound ({err.strerror}); allowed: a free port on --host"
            ) from None


def _spare_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def serve_policy(
    source: Path,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    max_batch_size: int = 64,
    batch_wait_timeout_s: float = 0.002,
    ready: threading.Event | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Export ``source`` if it is a checkpoint, start Ray Serve on ``host:port`` and serve until SIGINT/SIGTERM
    (or ``stop``)."""
    import ray

    with tempfile.TemporaryDirectory(prefix="drover-serve-") as tmp:
        if source.suffix == ".onnx":
            policy_path = source
        else:
            from app.policy.export import export_policy

            policy_path = Path(tmp) / "policy.onnx"
            export_policy(source, "onnx", policy_path)
        OnnxPolicy(policy_path)  # fail here, before Ray starts, on a bad file
        check_port_free(host, port)
        stop = stop or threading.Event()
        previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        saved_env = dict(os.environ)
        os.environ.update(throughput_optimized_env(port))
        start_local_ray(2, log_to_driver=False)
        try:
            serve.start(
                http_options={"host": host, "port": _spare_port(host)}, logging_config={"enable_access_log": False}
            )
            # serve.deployment turns the class into a Deployment (with .bind); its type hints do not say so.
            app = PolicyServer.bind(str(policy_path.resolve()), max_batch_size, batch_wait_timeout_s)  # type: ignore[attr-defined]
            serve.run(app, name="drover-policy", route_prefix="/")
            print(f"serving {policy_path.name} at http://{host}:{port}/act (GET /healthz, GET /spec)", flush=True)
            if ready is not None:
                ready.set()
            stop.wait()
        finally:
            serve.shutdown()
            ray.shutdown()
            os.environ.clear()
            os.environ.update(saved_env)
            for s, handler in previous.items():
                signal.signal(s, handler)
