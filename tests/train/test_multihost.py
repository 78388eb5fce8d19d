"""Two real processes train the tokenizer with `jax.distributed` on loopback (`tcat2m train-vq
--distributed`): they join, agree on the loss of an uninterrupted single-process run step for
step, export one `final/` together, and exit 0. This is the multi-host path of
`train/sharding.host_local_to_global`, `train/loop.py` (process 0 logs) and
`store/final.write_final` (every process saves, process 0 renames), on two CPU processes of
one machine (gloo collectives)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # three training processes (about 2-3 minutes on 2 cores)

ROOT = Path(__file__).resolve().parents[2]
CONFIG = '''from tcat2m_jax.config import Config, DataConfig, TCCConfig, VQConfig, VQTrainConfig


def get_config() -> Config:
    return Config(
        name="micro",
        data=DataConfig(window_size=16, num_categories=4),
        tcc=TCCConfig(cycle_length=2),
        vq=VQConfig(width=16, code_dim=16, depth=1, num_codes=16, num_quantizers=2,
                    use_kcb=False),
        vq_train=VQTrainConfig(batch_size=8, num_steps=4, warmup_steps=2, lr_milestones=(3,),
                               learning_rate=1e-3, log_every=1, checkpoint_every=2,
                               eval_every=100, eval_windows=8),
    )
'''


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _losses(workdir: Path) -> list[tuple[int, float]]:
    records = [json.loads(line) for line in (workdir / "vq" / "metrics.jsonl").read_text()
               .splitlines() if line.strip()]
    return [(r["step"], r["train/loss"]) for r in records if "train/loss" in r]


def test_two_processes_agree_with_one_on_the_loss(tmp_path):
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    data = tmp_path / "data"
    write_synthetic_dataset(data, clips_per_category=4, seed=0,
                            categories=("walk", "jump", "wave"))
    config = tmp_path / "micro.py"
    config.write_text(CONFIG)
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    base = [sys.executable, "-m", "tcat2m_jax.cli", "train-vq", "--config", str(config),
            "--data", str(data)]
    port = _free_port()
    procs = [subprocess.Popen([*base, "--workdir", str(tmp_path / "multi"), "--distributed",
                               "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                               "--process-id", str(i), "--coordinator-timeout", "120"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = []
    for p in procs:
        try:
            outs.append(p.communicate(timeout=500))
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    single = subprocess.run([*base, "--workdir", str(tmp_path / "single")], env=env,
                            capture_output=True, text=True, timeout=500)
    assert single.returncode == 0, single.stderr[-3000:]

    multi, one = _losses(tmp_path / "multi"), _losses(tmp_path / "single")
    assert [s for s, _ in multi] == [s for s, _ in one] == [1, 2, 3, 4]
    for (step, a), (_, b) in zip(multi, one, strict=True):
        assert abs(a - b) <= 1e-5 * abs(b), (step, a, b)
    # stdout: the summary JSON (gloo may print a line of its own before it)
    summaries = [json.loads(out[out.index("{"):]) for out, _ in outs]
    assert summaries[0]["final_step"] == summaries[1]["final_step"] == 4
    from tcat2m_jax.store.run_dir import load_vq

    load_vq(tmp_path / "multi")  # the final/ both processes wrote restores
    assert not (tmp_path / "multi" / "vq" / "final.tmp").exists()
