"""DropOldestQueue: bounded, evicts the oldest, counts what it dropped, get blocks without polling."""

from __future__ import annotations

import threading
import time

import pytest

from algorithms.transport.learner_queue import DropOldestQueue


def test_put_never_blocks_and_evicts_oldest():
    q = DropOldestQueue(maxsize=3, size_of=lambda item: item[1])
    for i in range(5):
        q.put((i, 10))
    assert q.qsize() == 3
    assert [q.get()[0] for _ in range(3)] == [2, 3, 4]
    assert q.dropped_items == 2 and q.dropped_steps == 20


def test_get_blocks_until_put():
    q = DropOldestQueue(maxsize=2, size_of=lambda item: 1)
    got = []
    consumer = threading.Thread(target=lambda: got.append(q.get()))
    consumer.start()
    time.sleep(0.1)
    assert not got
    q.put("batch")
    consumer.join(timeout=2)
    assert got == ["batch"]


def test_task_done_accounting_survives_eviction():
    q = DropOldestQueue(maxsize=1, size_of=lambda item: 1)
    q.put("a")
    q.put("b")
    q.get()
    q.task_done()
    q.join()  # returns: the evicted item does not count as unfinished


def test_rejects_bad_size():
    with pytest.raises(ValueError, match="learner_queue_size"):
        DropOldestQueue(maxsize=0, size_of=len)


def test_on_drop_sees_each_evicted_item():
    dropped = []
    q = DropOldestQueue(maxsize=2, size_of=lambda item: 1, on_drop=dropped.append)
    for i in range(5):
        q.put(i)
    assert dropped == [0, 1, 2]
