"""The model worker: one job at a time, in order, a bounded queue, a clean stop."""

from __future__ import annotations

import threading

import pytest

from tcat2m_jax.serve.worker import Busy, ModelWorker


def test_jobs_run_one_at_a_time_in_order_and_errors_reach_the_caller():
    worker = ModelWorker(max_queue=8)
    seen, running = [], []

    def job(i):
        running.append(i)
        assert len(running) == 1  # never two at once
        seen.append(i)
        running.pop()
        return i * i

    futures = [worker.submit(lambda i=i: job(i)) for i in range(8)]
    assert [f.result(timeout=10) for f in futures] == [i * i for i in range(8)]
    assert seen == list(range(8))
    failing = worker.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        failing.result(timeout=10)
    worker.stop(timeout=10)


def test_a_full_queue_is_refused_at_once_and_stop_fails_the_waiting_jobs():
    worker = ModelWorker(max_queue=2)
    started, release = threading.Event(), threading.Event()
    running = worker.submit(lambda: (started.set(), release.wait(10), "done")[-1])
    assert started.wait(10)
    waiting = [worker.submit(lambda: "late") for _ in range(2)]
    assert worker.waiting() == 2
    with pytest.raises(Busy, match="2 requests are already waiting"):
        worker.submit(lambda: "refused")
    stopper = threading.Thread(target=worker.stop, kwargs={"timeout": 10})
    stopper.start()
    for f in waiting:
        with pytest.raises(Busy, match="shutting down"):
            f.result(timeout=10)
    release.set()
    stopper.join(10)
    assert running.result(timeout=1) == "done"  # the running job finished
    with pytest.raises(Busy, match="shutting down"):
        worker.submit(lambda: "after stop")
