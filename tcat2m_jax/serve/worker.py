"""One model worker with a bounded queue: the only thread that touches the model.

HTTP handler threads `submit` a job (a no-argument callable) and wait on the returned
`concurrent.futures.Future`. Jobs run one at a time in the order they came; a full queue is
refused at once (`Busy`), so a burst of requests never piles up unbounded memory or latency.
`stop` lets the running job finish and fails the waiting ones with `Busy("shutting down")`.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


class Busy(Exception):
    """The job was not queued: the queue is full, or the worker is stopping."""


class ModelWorker:
    """`submit(fn) -> Future`; at most `max_queue` jobs wait behind the running one."""

    def __init__(self, max_queue: int = 16, *, name: str = "tcat2m-model-worker"):
        if max_queue < 1:
            raise ValueError(f"max_queue: expected >= 1, got {max_queue}")
        self.max_queue = max_queue
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._stopping = threading.Event()
        self._lock = threading.Lock()  # submit vs stop: nothing is queued after stop drains
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def waiting(self) -> int:
        """Jobs queued behind the running one."""
        return self._queue.qsize()

    def submit(self, fn: Callable[[], Any]) -> Future:
        future: Future = Future()
        with self._lock:
            if self._stopping.is_set():
                raise Busy("the server is shutting down")
            try:
                self._queue.put_nowait((fn, future))
            except queue.Full:
                raise Busy(f"the model is busy: {self.max_queue} requests are already waiting; "
                           "retry in a moment") from None
        return future

    def _run(self) -> None:
        while True:
            fn, future = self._queue.get()
            if fn is None:
                return
            if not future.set_running_or_notify_cancel():
                continue  # the client gave up before its job started
            try:
                future.set_result(fn())
            except BaseException as e:  # noqa: BLE001 - handed to the waiting request
                future.set_exception(e)

    def stop(self, timeout: float | None = None) -> None:
        """Refuse new jobs, fail the queued ones, let the running one finish (up to
        `timeout` seconds)."""
        with self._lock:
            self._stopping.set()
            while True:
                try:
                    _, future = self._queue.get_nowait()
                except queue.Empty:
                    break
                if future.set_running_or_notify_cancel():
                    future.set_exception(Busy("the server is shutting down"))
            self._queue.put((None, None))
        self._thread.join(timeout)
