"""DropOldestQueue: bounded, evicts the oldest, counts what it dropped, get blocks without polling.

Nothing here can hang: a call that might block runs in a daemon thread with a deadline (or with
``get(timeout=...)``), and every test has a 10 s timeout besides.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from algorithms.transport.learner_queue import DropOldestQueue

pytestmark = pytest.mark.timeout(10)

DEADLINE_S = 2.0


def finishes_within(fn: Callable[[], Any], seconds: float = DEADLINE_S) -> tuple[bool, Any]:
    """Run ``fn`` in a daemon thread: (whether it returned within ``seconds``, what it returned)."""
    out: list[Any] = []
    worker = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    worker.start()
    worker.join(timeout=seconds)
    return not worker.is_alive(), out[0] if out else None


def test_put_never_blocks_and_evicts_oldest():
    q = DropOldestQueue(maxsize=3, size_of=lambda item: item[1])

    def fill():
        for i in range(5):
            q.put((i, 10))

    finished, _ = finishes_within(fill)
    assert finished, "put() blocked on a full queue instead of evicting the oldest item"
    assert q.qsize() == 3
    assert [q.get(timeout=1)[0] for _ in range(3)] == [2, 3, 4]
    assert q.empty()
    assert q.dropped_items == 2 and q.dropped_steps == 20


def test_get_blocks_until_put():
    q = DropOldestQueue(maxsize=2, size_of=lambda item: 1)
    got = []
    consumer = threading.Thread(target=lambda: got.append(q.get(timeout=5)), daemon=True)
    consumer.start()
    time.sleep(0.1)
    assert not got and consumer.is_alive()  # get() waits for an item
    q.put("batch")
    consumer.join(timeout=DEADLINE_S)
    assert not consumer.is_alive(), "get() did not wake up when an item was put"
    assert got == ["batch"]


def test_get_with_timeout_on_an_empty_queue_raises_empty():
    q = DropOldestQueue(maxsize=2, size_of=lambda item: 1)
    start = time.monotonic()
    with pytest.raises(queue.Empty):
        q.get(timeout=0.2)
    assert 0.15 <= time.monotonic() - start < DEADLINE_S


def test_task_done_accounting_survives_eviction():
    q = DropOldestQueue(maxsize=1, size_of=lambda item: 1)
    q.put("a")
    q.put("b")  # evicts "a"
    assert q.get(timeout=1) == "b"
    q.task_done()
    assert q.unfinished_tasks == 0
    finished, _ = finishes_within(q.join)
    assert finished, "join() blocked: the evicted item was still counted as unfinished"
    with pytest.raises(ValueError, match="task_done"):  # and no task is left to finish
        q.task_done()


def test_rejects_bad_size():
    with pytest.raises(ValueError, match="learner_queue_size"):
        DropOldestQueue(maxsize=0, size_of=len)


def test_on_drop_sees_each_evicted_item():
    dropped = []
    q = DropOldestQueue(maxsize=2, size_of=lambda item: 1, on_drop=dropped.append)
    for i in range(5):
        q.put(i)
    assert dropped == [0, 1, 2]
    assert q.dropped_items == 3 and q.dropped_steps == 3
    assert [q.get(timeout=1) for _ in range(2)] == [3, 4]


def test_wait_mode_put_waits_until_the_consumer_finished_and_drops_nothing():
    q = DropOldestQueue(maxsize=4, size_of=lambda item: 1, wait_while=lambda: True)
    q.put("first")
    finished, _ = finishes_within(lambda: q.put("second"), seconds=0.3)
    assert not finished, "put() did not wait for the consumer in wait mode (room in the queue is not enough)"
    assert q.get(timeout=1) == "first"
    time.sleep(0.1)
    assert q.empty(), "put() went on before the consumer had finished its item"
    q.task_done()  # the learner finished "first": the waiting put goes in
    assert q.get(timeout=DEADLINE_S) == "second"
    assert q.dropped_items == 0
    finished, _ = finishes_within(lambda: q.put("stop", block=False))  # IMPALA's stop: put_nowait
    assert finished, "a non-blocking put waited"


def test_wait_mode_drops_the_oldest_once_the_consumer_is_gone():
    alive = {"thread": True}
    q = DropOldestQueue(maxsize=1, size_of=lambda item: 1, wait_while=lambda: alive["thread"])
    q.put("first")
    worker = threading.Thread(target=lambda: q.put("second"), daemon=True)
    worker.start()
    time.sleep(0.2)
    assert worker.is_alive()
    alive["thread"] = False  # the learner thread died: waiting would hang the driver
    worker.join(timeout=DEADLINE_S + 1.0)
    assert not worker.is_alive(), "put() kept waiting for a consumer that is gone"
    assert q.dropped_items == 1 and q.get(timeout=1) == "second"
