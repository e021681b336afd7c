"""The Redis transport: trajectories on a bounded list, weights under a versioned key.

Keys (``PREFIX`` defaults to ``drover``):

- ``PREFIX:trajectories`` — a list of ``drover.trajectories`` messages (oldest at the head) with a
  parallel list ``PREFIX:trajectory_steps`` of their env-step counts. A push beyond ``max_len``
  messages drops the oldest ones in the same Lua script and adds their steps to
  ``PREFIX:dropped_steps``: back-pressure never blocks a sender.
- ``PREFIX:weights`` — a hash ``{version, payload}`` replaced atomically by each publication.

A password is required: ``$REDIS_PASSWORD``, the first line of ``redis_password_file``, or the URL's own
(``redis://:PASSWORD@HOST:PORT/DB``); ``rediss://`` connects with TLS. The URL that configs, checkpoints,
Tune's param space and logs hold carries no password (``app.experiment`` moves an inline one into
``$REDIS_PASSWORD``, which the Ray workers get through the runtime environment). Every call is retried with exponential
back-off (0.1 s doubling to 5 s) while the connection is down, up to ``retry_s`` seconds; then an outage
is declared and calls fail at once for ``OUTAGE_RECHECK_S`` before Redis is tried again (the callers send
samples through Ray meanwhile, so an outage does not slow sampling down). Payloads that
are malformed, of another schema version, over ``max_payload_bytes``, too deep, too large once decoded, or
that do not match ``episode_spec`` (shapes, dtypes, finite values) are rejected and counted by reason in
``rejected`` (they are never unpickled: see ``algorithms.transport.trajectory_codec``).
"""

from __future__ import annotations

import logging
import os
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlparse

from algorithms.transport.trajectory_codec import (
    DEFAULT_MAX_BYTES,
    CodecError,
    EpisodeSpec,
    decode_episodes,
    decode_weights,
)

logger = logging.getLogger(__name__)
T = TypeVar("T")

_PUSH = """
local n = redis.call('RPUSH', KEYS[1], ARGV[1])
redis.call('RPUSH', KEYS[2], ARGV[2])
local dropped = 0
while n > tonumber(ARGV[3]) do
  redis.call('LPOP', KEYS[1])
  dropped = dropped + tonumber(redis.call('LPOP', KEYS[2]))
  n = n - 1
end
if dropped > 0 then redis.call('INCRBY', KEYS[3], dropped) end
return dropped
"""

# Pops up to ARGV[1] messages and, in the same round trip, reads the list's depth and the dropped count.
_POP = """
local items = redis.call('LPOP', KEYS[1], ARGV[1])
if items then redis.call('LPOP', KEYS[2], #items) else items = {} end
return {items, redis.call('LLEN', KEYS[1]), tonumber(redis.call('GET', KEYS[3]) or '0')}
"""


PASSWORD_ENV = "REDIS_PASSWORD"
OUTAGE_RECHECK_S = 2.0  # after retry_s of failures, calls fail at once for this long, then Redis is tried again
SCHEMES = ("redis", "rediss")  # rediss: TLS
SHAPE = "redis[s]://HOST:PORT/DB (password in REDIS_PASSWORD or redis_password_file, or redis://:PASSWORD@...)"


def redact(url: str) -> str:
    """``redis://:secret@host:6379/0`` → ``redis://:***@host:6379/0`` (for messages and logs)."""
    parsed = urlparse(url)
    if parsed.password is None:
        return url
    host = parsed.netloc.rsplit("@", 1)[-1]  # host[:port] as written (a bad port must not raise here)
    return parsed._replace(netloc=f"{parsed.username or ''}:***@{host}").geturl()


def split_password(url: str) -> tuple[str, str | None]:
    """``(url without its password, the password or None)``: what configs, checkpoints and logs keep is
    the first."""
    parsed = urlparse(url)
    if parsed.password is None:
        return url, None
    user = f"{parsed.username}@" if parsed.username else ""
    host = parsed.netloc.rsplit("@", 1)[-1]
    return parsed._replace(netloc=f"{user}{host}").geturl(), parsed.password


def resolve_password(url: str, password_file: str | None = None) -> str:
    """The Redis password: the URL's own, else the first line of ``password_file``, else ``$REDIS_PASSWORD``;
    ValueError (one line, nothing echoed) when there is none."""
    _, inline = split_password(url)
    if inline:
        return inline
    if password_file:
        try:
            text = Path(password_file).read_text().strip()
        except OSError as err:
            raise ValueError(f"redis_password_file {password_file!r}: {err.strerror}") from None
        if not text:
            raise ValueError(f"redis_password_file {password_file!r} is empty")
        return text.splitlines()[0]
    if os.environ.get(PASSWORD_ENV):
        return os.environ[PASSWORD_ENV]
    raise ValueError(
        f"sample_queue = {redact(url)!r}: a password is required: set {PASSWORD_ENV} or "
        "redis_password_file (--redis-password-file), or put it in the URL"
    )


def check_redis_url(url: str, password_file: str | None = None) -> None:
    """ValueError (one line, password redacted) unless ``url`` is ``redis[s]://HOST:PORT/DB`` with a
    password from the URL, ``password_file`` or ``$REDIS_PASSWORD``."""
    parsed = urlparse(url)
    if parsed.scheme not in SCHEMES or not parsed.hostname:
        raise ValueError(f"sample_queue = {redact(url)!r}; allowed values: 'ray' or {SHAPE}")
    port = parsed.netloc.rsplit("@", 1)[-1].rpartition(":")[2] if ":" in parsed.netloc.rsplit("@", 1)[-1] else ""
    if port and not (port.isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(f"sample_queue = {redact(url)!r}: port {port}; allowed: 1-65535")
    if not (parsed.path.lstrip("/") or "0").isdigit():
        raise ValueError(f"sample_queue = {redact(url)!r}: bad db number; allowed: {SHAPE}")
    resolve_password(url, password_file)


class RedisSampleQueue:
    """Client of one Redis sample queue; see the module docstring for the keys and guarantees."""

    def __init__(
        self,
        url: str,
        *,
        password_file: str | None = None,
        prefix: str = "drover",
        max_len: int = 64,
        max_payload_bytes: int = DEFAULT_MAX_BYTES,
        retry_s: float = 60.0,
    ) -> None:
        import redis

        check_redis_url(url, password_file)
        password = resolve_password(url, password_file)
        bare, _ = split_password(url)
        self.url = bare
        self.max_len = max_len
        self.max_payload_bytes = max_payload_bytes
        self.retry_s = retry_s
        self.keys = {
            name: f"{prefix}:{name}" for name in ("trajectories", "trajectory_steps", "dropped_steps", "weights")
        }
        self.rejected: Counter[str] = Counter()
        # What the learner accepts (set by the algorithm from its spaces); None checks the structure only.
        self.episode_spec: EpisodeSpec | None = None
        self.reconnects = 0
        self._down_until = 0.0  # after an outage is declared, calls fail at once until then
        # The list's depth and the dropped-steps counter as the last pop saw them.
        self.depth_at_last_pop = 0
        self.dropped_steps_at_last_pop = 0
        self._redis = redis.Redis.from_url(bare, password=password, socket_timeout=10, socket_connect_timeout=5)
        self._push = self._redis.register_script(_PUSH)
        self._pop = self._redis.register_script(_POP)
        self._errors = (redis.ConnectionError, redis.TimeoutError)
        self.redis_errors = redis.RedisError  # any other failure of a call (e.g. the server out of memory)
        self._fatal = (redis.AuthenticationError, redis.ResponseError)  # a wrong password is not retried

    @classmethod
    def from_config(cls, config: Any) -> RedisSampleQueue:
        """The queue of a ``VTracePPOConfig`` whose ``sample_queue`` is a Redis URL."""
        return cls(
            config.sample_queue,
            password_file=config.redis_password_file,
            retry_s=config.redis_retry_s,
            prefix=config.redis_key_prefix,
            max_len=config.redis_queue_max_len,
            max_payload_bytes=int(config.redis_max_payload_mb * 2**20),
        )

    # --- retries ------------------------------------------------------------------------------
    def _call(self, fn: Callable[[], T]) -> T:
        if time.monotonic() < self._down_until:  # an outage was declared: fail fast until it is re-checked
            raise ConnectionError(f"Redis at {self.url} unreachable (re-checked every {OUTAGE_RECHECK_S:.0f} s)")
        delay, deadline = 0.1, time.monotonic() + self.retry_s
        while True:
            try:
                return fn()
            except self._fatal:
                raise
            except self._errors as err:
                if time.monotonic() + delay > deadline:
                    self._down_until = time.monotonic() + OUTAGE_RECHECK_S
                    raise ConnectionError(f"Redis at {self.url} unreachable for {self.retry_s:.0f} s: {err}") from err
                logger.warning("Redis at %s: %s; retrying in %.1f s", self.url, err, delay)
                self.reconnects += 1
                time.sleep(delay)
                delay = min(delay * 2, 5.0)

    # --- trajectories -------------------------------------------------------------------------
    def push(self, payload: bytes, num_steps: int) -> int:
        """Append one message; returns the env steps dropped to keep the list at ``max_len``."""
        if len(payload) > self.max_payload_bytes:
            self.rejected["oversized"] += 1
            raise ValueError(f"trajectory message of {len(payload)} bytes > max_payload_bytes {self.max_payload_bytes}")
        keys = [self.keys["trajectories"], self.keys["trajectory_steps"], self.keys["dropped_steps"]]
        return int(self._call(lambda: self._push(keys=keys, args=[payload, int(num_steps), self.max_len])))

    def pop_payloads(self, max_messages: int) -> list[bytes]:
        """Up to ``max_messages`` raw messages, oldest first; also updates ``depth_at_last_pop`` and
        ``dropped_steps_at_last_pop`` (one round trip for the three)."""
        keys = [self.keys["trajectories"], self.keys["trajectory_steps"], self.keys["dropped_steps"]]
        items, depth, dropped = self._call(lambda: self._pop(keys=keys, args=[int(max_messages)]))
        self.depth_at_last_pop, self.dropped_steps_at_last_pop = int(depth), int(dropped)
        return list(items)

    def pop_episodes(self, max_messages: int) -> list[tuple[dict[str, Any], list]]:
        """Up to ``max_messages`` decoded messages ``(header, episodes)``, oldest first; bad ones are
        counted in ``rejected`` and skipped."""
        out = []
        for payload in self.pop_payloads(max_messages):
            try:
                out.append(decode_episodes(payload, self.max_payload_bytes, self.episode_spec))
            except CodecError as err:
                self.rejected[err.reason] += 1
                logger.warning("rejected a trajectory message from %s: %s", self.url, err)
        return out

    def depth(self) -> int:
        return int(self._call(lambda: self._redis.llen(self.keys["trajectories"])))

    def dropped_steps(self) -> int:
        return int(self._call(lambda: self._redis.get(self.keys["dropped_steps"])) or 0)

    # --- weights ------------------------------------------------------------------------------
    def publish_weights(self, version: int, payload: bytes) -> None:
        key = self.keys["weights"]
        self._call(lambda: self._redis.hset(key, mapping={"version": int(version), "payload": payload}))

    def weights_version(self) -> int | None:
        version = self._call(lambda: self._redis.hget(self.keys["weights"], "version"))
        return None if version is None else int(version)

    def fetch_weights(self, newer_than: int | None = None) -> dict[str, Any] | None:
        """The published weights message if its version is above ``newer_than`` (None: any)."""
        version = self.weights_version()
        if version is None or (newer_than is not None and version <= newer_than):
            return None
        payload = self._call(lambda: self._redis.hget(self.keys["weights"], "payload"))
        try:
            return decode_weights(payload, self.max_payload_bytes)
        except CodecError as err:
            self.rejected[err.reason] += 1
            logger.warning("rejected a weights message from %s: %s", self.url, err)
            return None

    def close(self) -> None:
        self._redis.close()
