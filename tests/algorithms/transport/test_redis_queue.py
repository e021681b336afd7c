"""The Redis sample queue against a real redis-server on loopback with a password."""

from __future__ import annotations

import threading
import time

import pytest
import redis

from algorithms.transport.redis_queue import (
    PASSWORD_ENV,
    RedisSampleQueue,
    check_redis_url,
    redact,
    resolve_password,
    split_password,
)
from algorithms.transport.trajectory_codec import TRAJECTORIES, pack
from tests.redis_server import RedisServer


@pytest.fixture()
def server():
    with RedisServer() as s:
        yield s


def _message(i: int) -> bytes:
    return pack(TRAJECTORIES, {"weights_version": i, "source": "test", "episodes": []})


def test_urls_need_a_password_and_are_redacted(monkeypatch, tmp_path):
    monkeypatch.delenv(PASSWORD_ENV, raising=False)
    with pytest.raises(ValueError, match="a password is required: set REDIS_PASSWORD"):
        check_redis_url("redis://127.0.0.1:6379/0")
    with pytest.raises(ValueError, match=r"allowed values: 'ray' or redis\[s\]://"):
        check_redis_url("rediss//x")
    with pytest.raises(ValueError, match="port 70000; allowed: 1-65535"):
        check_redis_url("redis://:pw@127.0.0.1:70000/0")
    assert redact("redis://:hunter2@127.0.0.1:6379/0") == "redis://:***@127.0.0.1:6379/0"
    assert split_password("rediss://:hunter2@10.0.0.1:6380/1") == ("rediss://10.0.0.1:6380/1", "hunter2")
    # the password from a file, or the environment; an inline one wins
    secret = tmp_path / "pw"
    secret.write_text("from-file\n")
    assert resolve_password("redis://127.0.0.1:6379/0", str(secret)) == "from-file"
    monkeypatch.setenv(PASSWORD_ENV, "from-env")
    assert resolve_password("redis://127.0.0.1:6379/0") == "from-env"
    assert resolve_password("redis://:inline@127.0.0.1:6379/0", str(secret)) == "inline"
    with pytest.raises(ValueError, match="redis_password_file '/nonexistent'"):
        resolve_password("redis://127.0.0.1:6379/0", "/nonexistent")


def test_password_from_the_environment_or_a_file_connects(server, monkeypatch, tmp_path):
    bare, password = split_password(server.url)
    monkeypatch.setenv(PASSWORD_ENV, password)
    assert RedisSampleQueue(bare).depth() == 0
    monkeypatch.delenv(PASSWORD_ENV)
    secret = tmp_path / "pw"
    secret.write_text(password + "\n")
    queue = RedisSampleQueue(bare, password_file=str(secret))
    assert queue.depth() == 0 and password not in queue.url


def test_wrong_password_fails_at_once(server):
    queue = RedisSampleQueue(server.url.replace(server.password, "wrong"), retry_s=30)
    start = time.monotonic()
    with pytest.raises(redis.AuthenticationError):
        queue.depth()
    assert time.monotonic() - start < 5  # not retried like a lost connection


def test_fifo_bounded_drop_oldest_counted(server):
    queue = RedisSampleQueue(server.url, max_len=3)
    dropped = [queue.push(_message(i), num_steps=10 + i) for i in range(5)]
    assert dropped == [0, 0, 0, 10, 11]  # the two oldest messages' steps
    assert queue.depth() == 3 and queue.dropped_steps() == 21
    popped = queue.pop_episodes(max_messages=2)
    assert [h["weights_version"] for h, _ in popped] == [2, 3]
    assert (queue.depth_at_last_pop, queue.dropped_steps_at_last_pop) == (1, 21)  # read in the same round trip
    assert [h["weights_version"] for h, _ in queue.pop_episodes(10)] == [4] and queue.pop_episodes(10) == []
    assert (queue.depth_at_last_pop, queue.dropped_steps_at_last_pop) == (0, 21)


def test_bad_messages_are_counted_and_skipped(server):
    queue = RedisSampleQueue(server.url, max_payload_bytes=10_000)
    queue.push(b"not msgpack", 1)
    queue.push(pack(TRAJECTORIES, {"episodes": []}).replace(b"\x01", b"\x02", 1), 1)
    queue.push(pack(TRAJECTORIES, {"episodes": [], "weights_version": 1, "source": "ok"}), 1)
    raw = redis.Redis.from_url(server.url)
    raw.rpush(queue.keys["trajectories"], b"\x00" * 20_000)  # oversized, pushed past the client's check
    raw.rpush(queue.keys["trajectory_steps"], 1)
    good = queue.pop_episodes(10)
    assert [h["source"] for h, _ in good] == ["ok"]
    assert queue.rejected["malformed"] + queue.rejected["wrong_version"] == 2 and queue.rejected["oversized"] == 1
    with pytest.raises(ValueError, match="max_payload_bytes"):
        queue.push(b"\x00" * 20_000, 1)


def test_weights_are_versioned(server):
    from algorithms.transport.runner_spec import runner_spec
    from algorithms.transport.trajectory_codec import encode_weights
    from app.experiment import Experiment

    queue = RedisSampleQueue(server.url)
    assert queue.fetch_weights() is None
    experiment = runner_spec(Experiment(env="CartPole-v1").build_config())
    queue.publish_weights(5, encode_weights(5, {}, {}, experiment))
    assert queue.fetch_weights()["weights_version"] == 5
    assert queue.fetch_weights(newer_than=5) is None and queue.fetch_weights(newer_than=4) is not None


def test_connection_loss_is_retried_with_backoff(server):
    queue = RedisSampleQueue(server.url, retry_s=30)
    queue.push(_message(0), 1)
    server.stop()
    restart = threading.Timer(1.5, server.start)
    restart.start()
    try:
        queue.push(_message(1), 1)  # blocks in back-off until the server is back
    finally:
        restart.join()
    assert queue.reconnects >= 1 and queue.depth() == 1  # the restarted server lost the old list (no persistence)
    server.stop()
    short = RedisSampleQueue(server.url, retry_s=0.5)
    with pytest.raises(ConnectionError, match="unreachable"):
        short.depth()
