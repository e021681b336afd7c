"""drover serve: a Ray Serve deployment on a loopback port answers /act with the exported policy's actions
(one, a batch, many concurrent requests), refuses bad requests with HTTP 400 and one line, keeps serving."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from app.policy.export import export_policy, sidecar_path
from app.policy.onnx_policy import OnnxPolicy, to_json
from tests.app.policy.conftest import CASES, real_observations
from tests.ray_head import free_port

ROOT = Path(__file__).resolve().parents[3]


def _request(url: str, body: bytes | None = None, method: str = "POST") -> tuple[int, dict]:
    req = urllib.request.Request(url, data=body, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=60) as response:
            status, text = response.status, response.read()
    except urllib.error.HTTPError as err:  # 4xx/5xx: Serve's proxy answers in plain text while it starts
        status, text = err.code, err.read()
    try:
        return status, json.loads(text)
    except ValueError:
        return status, {"text": text.decode(errors="replace")}


@contextlib.contextmanager
def _running_server(policy_file: Path, *flags: str):
    """``drover serve`` in its own process group on a free loopback port; stopped by SIGINT to that group."""
    port = free_port()
    log_path = policy_file.parent / f"serve-{port}.log"
    log = log_path.open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", "serve", "--checkpoint", str(policy_file), "--port", str(port), *flags],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 180
        while True:
            try:
                if _request(f"{url}/healthz", method="GET")[0] == 200:
                    break
            except OSError:
                pass
            if proc.poll() is not None or time.time() > deadline:
                raise RuntimeError("drover serve did not come up: " + log_path.read_text())
            time.sleep(1)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


@pytest.fixture(scope="module")
def policy_file(checkpoints, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("serve") / "policy.onnx"
    export_policy(checkpoints["dict"], "onnx", path)
    return path


@pytest.fixture(scope="module")
def server(policy_file):
    """One server for every test: with a 1 s batch wait, which only requests in flight together pay."""
    with _running_server(policy_file, "--batch-wait-ms", "1000") as url:
        yield url, policy_file


def _observations(n: int) -> list:
    env, env_config, _ = CASES["dict"]
    return real_observations(env, env_config, n)


def test_actions_equal_the_exported_policy(server):
    url, policy_file = server
    observations = _observations(40)
    expected = to_json(OnnxPolicy(policy_file).act(observations))
    status, one = _request(f"{url}/act", json.dumps({"observation": to_json(observations[0])}).encode())
    assert status == 200 and one["action"]["turn_signal"] == expected[0]["turn_signal"]
    assert np.allclose(one["action"]["controls"], expected[0]["controls"], atol=1e-6)
    status, many = _request(f"{url}/act", json.dumps({"observations": to_json(observations)}).encode())
    assert status == 200 and len(many["actions"]) == 40
    for got, want in zip(many["actions"], expected, strict=True):
        assert got["turn_signal"] == want["turn_signal"] and np.allclose(got["controls"], want["controls"], atol=1e-6)


def test_concurrent_requests_are_batched_and_split_back(server):
    """16 clients at once: each gets the action of its own observation."""
    url, policy_file = server
    observations = _observations(16)
    expected = to_json(OnnxPolicy(policy_file).act(observations))

    def one(i: int) -> dict:
        return _request(f"{url}/act", json.dumps({"observation": to_json(observations[i])}).encode())[1]

    with ThreadPoolExecutor(16) as pool:
        answers = list(pool.map(one, range(16)))
    for got, want in zip(answers, expected, strict=True):
        assert np.allclose(got["action"]["controls"], want["controls"], atol=1e-6)


def test_spec_and_health(server):
    url, policy_file = server
    assert _request(f"{url}/healthz", method="GET") == (200, {"status": "ok"})
    status, spec = _request(f"{url}/spec", method="GET")
    assert status == 200 and spec == json.loads(sidecar_path(policy_file).read_text())


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        (b"{not json", "body is not JSON"),
        (b"[1, 2]", 'expected {"observation": OBS}'),
        (b'{"observation": {"ego": [0.0]}}', "missing key"),
        (b'{"observations": []}', "expected a non-empty list"),
        ("shape", "shape"),
        ("nan", "non-finite"),
        ("oversize", "bytes"),
    ],
)
def test_bad_requests_get_400_with_one_line_and_serving_goes_on(server, body, reason):
    url, _ = server
    good = to_json(_observations(1)[0])
    if body == "shape":
        body = json.dumps({"observation": {**good, "ego": good["ego"][:-1]}}).encode()
    elif body == "nan":
        body = json.dumps({"observation": {**good, "ego": [float("nan")] * len(good["ego"])}}).encode()
    elif body == "oversize":
        body = b'{"observation": "' + b"x" * (9 * 2**20) + b'"}'
    status, answer = _request(f"{url}/act", body)
    assert status == 400 and reason in answer["error"] and "\n" not in answer["error"]
    assert _request(f"{url}/act", json.dumps({"observation": good}).encode())[0] == 200


def test_unknown_routes_and_methods(server):
    url, _ = server
    assert _request(f"{url}/nope", method="GET")[0] == 404
    assert _request(f"{url}/act", method="GET")[0] == 405


def test_a_lone_request_pays_no_batch_wait(server):
    """The batch waits for more requests only while others are in flight: with the server's 1 s wait,
    one client's requests still come back at once (a fixed wait would hold each for 1 s)."""
    url, _ = server
    body = json.dumps({"observation": to_json(_observations(1)[0])}).encode()
    times = []
    for _ in range(5):
        start = time.perf_counter()
        assert _request(f"{url}/act", body)[0] == 200
        times.append(time.perf_counter() - start)
    assert max(times) < 0.5, times


def test_a_busy_port_is_refused_before_ray_starts(policy_file):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "app", "serve", "--checkpoint", str(policy_file), "--port", str(port)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and f"--port {port}" in proc.stderr, proc.stderr
    assert "Started a local Ray instance" not in proc.stdout + proc.stderr
