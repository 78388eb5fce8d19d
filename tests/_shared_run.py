"""One small trained run shared by the end-to-end, generation-quality and evaluation tests.

Built once per test session, even under pytest-xdist: the first worker to take the lock trains
it into the session's shared temporary folder, the others wait and reuse it. Every stage of the
tiny config is trained for `STEPS` steps on a synthetic dataset of `CLIPS_PER_CATEGORY` clips per
action (12 actions), which is enough for text conditioning to show (test_generation_quality).
"""

from __future__ import annotations

import fcntl
import json
from pathlib import Path

from tcat2m_jax.config import Config, load_config

STEPS = 200
CLIPS_PER_CATEGORY = 6
# A small evaluation section, so `tcat2m eval` on this run is fast (tests/eval/test_run_eval.py).
EVAL = dict(repeats=2, batch_size=4, diversity_times=5, mm_num_texts=4, mm_repeats=3, mm_times=2)
STAGES = ("vq", "mask", "res", "length")


def shared_config() -> Config:
    every = {"num_steps": STEPS, "checkpoint_every": 100, "eval_every": 100, "log_every": 20}
    return load_config("tiny").replace(vq_train=every, transformer_train=every, eval=EVAL)


def build(root: Path) -> dict:
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.train.transformer_loop import train_length, train_mask, train_res
    from tcat2m_jax.train.vq_loop import train_vq

    data, workdir = root / "data", root / "run"
    done = root / "done.json"
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # other workers wait here until the run exists
        if not done.is_file():
            write_synthetic_dataset(data, clips_per_category=CLIPS_PER_CATEGORY, seed=1,
                                    overwrite=True)  # a build killed earlier
            config = shared_config()
            summaries = {}
            for name, fn in zip(STAGES, (train_vq, train_mask, train_res, train_length),
                                strict=True):
                summaries[name] = fn(config, data_dir=data, workdir=workdir, progress=False)
            done.write_text(json.dumps(summaries, default=str))
    return {"data": data, "workdir": workdir, "config": shared_config(),
            "summaries": json.loads(done.read_text())}
