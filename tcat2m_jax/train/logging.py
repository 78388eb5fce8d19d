"""Training logs: a JSONL file and TensorBoard event files (tensorboardX).

`MetricsLogger.write(step, scalars)` appends one JSON line `{"step": s, **scalars}` and the same
scalars to TensorBoard; on resume, lines with `step >` the restored step are dropped first, so a
killed-and-resumed run's log reads like an uninterrupted one. The progress bar is
`runtime/progress.py`'s (shared with the evaluation).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from tcat2m_jax import fs


def _jsonable(value: Any) -> Any:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return value
    return value if math.isfinite(value) else str(value)


class MetricsLogger:
    """JSONL + TensorBoard scalars under `directory` (`metrics.jsonl`, `events.out.tfevents.*`)."""

    def __init__(self, directory: str | Path, *, resume_step: int | None = None,
                 tensorboard: bool = True):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / "metrics.jsonl"
        if resume_step is not None:
            self._truncate_after(resume_step)
        elif self.path.exists():
            self.path.unlink()
        self._file = open(self.path, "a")
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(self.directory / "tensorboard"))

    def _truncate_after(self, step: int) -> None:
        if not self.path.exists():
            return
        kept = []
        for line in self.path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= step:
                    kept.append(line)
            except json.JSONDecodeError:
                break  # a line cut short by a kill: drop it and everything after it
        fs.write_text(self.path, "".join(line + "\n" for line in kept))

    def write(self, step: int, scalars: dict[str, Any], *, prefix: str = "") -> None:
        record = {"step": int(step)}
        record.update({prefix + k: _jsonable(v) for k, v in scalars.items()})
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in record.items():
                if k != "step" and isinstance(v, float):
                    self._tb.add_scalar(k, v, global_step=int(step))
            self._tb.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
