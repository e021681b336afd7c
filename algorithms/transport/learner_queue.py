"""The learner's bounded in-queue of train batches: drop-oldest back-pressure, blocking ``get``.

``put`` never blocks the producer (the learner's ``update()``, fed by the env runners): when the
queue holds ``maxsize`` batches the oldest is evicted and its env steps are counted as dropped.
With ``wait_while`` given (``learner_queue_full = "wait"``), a blocking ``put`` first waits until the
consumer has finished every item it was given (``task_done``), as long as ``wait_while()`` holds (the
learner thread is alive): every sampled step is trained on, and the runners sample no faster than the
learner learns (no batch waits in the queue on top of the one in training; the policy lag stays that of
the driver's weight broadcast, as with drop-oldest).
``get`` blocks on a condition variable (no polling), so an idle learner thread costs no CPU.
``on_drop`` is called (under the queue's lock) for each evicted item, so that a consumer that counts
finished items (IMPALA's aggregation counter) can count an evicted one as finished.
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import Any

WAIT_CHECK_S = 1.0  # how often a waiting ``put`` checks ``wait_while`` (a dead consumer never finishes)


class DropOldestQueue(queue.Queue):
    """``queue.Queue`` whose ``put`` evicts the oldest item instead of blocking when full."""

    def __init__(
        self,
        maxsize: int,
        size_of: Callable[[Any], int],
        on_drop: Callable[[Any], None] | None = None,
        wait_while: Callable[[], bool] | None = None,
    ) -> None:
        if maxsize < 1:
            raise ValueError(f"learner_queue_size must be >= 1, got {maxsize}")
        super().__init__(maxsize=maxsize)
        self._size_of = size_of
        self._on_drop = on_drop
        self._wait_while = wait_while
        self.dropped_items = 0
        self.dropped_steps = 0

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        with self.not_full:
            if self._wait_while is not None and block:
                while self.unfinished_tasks > 0 and self._wait_while():
                    self.all_tasks_done.wait(WAIT_CHECK_S)  # the same lock as not_full; task_done notifies
            while self.maxsize > 0 and self._qsize() >= self.maxsize:
                oldest = self._get()
                self.unfinished_tasks -= 1
                self.dropped_items += 1
                self.dropped_steps += self._size_of(oldest)
                if self._on_drop is not None:
                    self._on_drop(oldest)
            self._put(item)
            self.unfinished_tasks += 1
            self.not_empty.notify()
