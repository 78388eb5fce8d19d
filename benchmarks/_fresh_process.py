"""Run one call in a new Python process: how the benchmarks time a training stage as its own
`tcat2m train-*` command runs it.

    in_fresh_process(fn, *args, **kwargs) -> fn's result (its exception re-raised here)

Why: a training stage run after another in one long process steps slower than the same stage
in a process of its own (measured on 2 cores: the masked transformer 25.0 steps/s after a
tokenizer stage against 30.3 alone; docs/quality.md, "The CPU quality config").

The process is spawned, never forked (JAX runs threads), with the parent's persistent
compilation cache. It never outlives its parent: Ctrl-C reaches both (one process group) and the
parent waits for the child's own clean stop; if the parent is killed, the child notices within
a second and sends itself SIGTERM, which a training loop answers by stopping at the next step
with its checkpoints written (`train/loop.py`).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from typing import Any

# How long the parent, interrupted, waits for the child to stop cleanly before terminating it.
STOP_GRACE_S = 120.0
_ORPHAN_POLL_S = 1.0


def _stop_when_orphaned(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(_ORPHAN_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)


def _child(conn, parent: int, cache_dir: str | None, fn, args: tuple, kwargs: dict) -> None:
    threading.Thread(target=_stop_when_orphaned, args=(parent,), daemon=True).start()
    if cache_dir:
        from tcat2m_jax.runtime.compile_cache import enable_compilation_cache

        enable_compilation_cache(cache_dir)
    try:
        outcome = ("result", fn(*args, **kwargs))
    except BaseException as e:  # noqa: BLE001 - every failure goes back to the parent
        traceback.print_exc(file=sys.stderr)
        outcome = ("error", e)
    try:
        conn.send(outcome)
    except BrokenPipeError:  # the parent is gone: nobody to tell
        pass
    except Exception as e:  # noqa: BLE001 - a result or exception that does not pickle
        conn.send(("error", RuntimeError(f"{fn.__name__}: {outcome[0]} could not be sent back "
                                         f"from its process: {e}")))


def in_fresh_process(fn, *args, **kwargs) -> Any:
    """`fn(*args, **kwargs)` in a new spawned process; returns its result or raises its
    exception (the child's traceback is on stderr). `fn` and the arguments must pickle."""
    import jax

    ctx = multiprocessing.get_context("spawn")
    receiver, sender = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(sender, os.getpid(),
                                             jax.config.jax_compilation_cache_dir, fn, args,
                                             kwargs))
    child.start()
    sender.close()
    try:
        kind, value = receiver.recv()
    except EOFError:
        child.join()
        raise RuntimeError(f"{getattr(fn, '__name__', fn)}: its process ended (exit code "
                           f"{child.exitcode}) without returning") from None
    except BaseException:  # Ctrl-C here reached the child too: let it stop cleanly
        child.join(STOP_GRACE_S)
        if child.is_alive():
            child.terminate()
        raise
    finally:
        receiver.close()
    child.join()
    if kind == "error":
        raise value
    return value
