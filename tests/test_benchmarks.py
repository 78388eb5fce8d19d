"""The benchmarks' pure bookkeeping: the interleaved comparison's statistics, the reference count.

The benchmarks themselves run in CI with `--smoke` (`./run.sh test`); here only the arithmetic
that turns timings into the reported ratios is checked, on made-up rounds.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture
def bench(monkeypatch):
    """`bench(name)` imports benchmarks/NAME.py (glibc's malloc left as it is in this process)."""
    monkeypatch.setenv("TCAT2M_JAX_MALLOC", "system")
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    return importlib.import_module


ROUNDS = [  # two rounds of three calls per side
    {"torch_s": [2.4, 2.0, 2.2], "ours_s": [1.2, 1.0, 1.1], "torch_matmul": 100.0,
     "ours_matmul": 200.0, "torch_splits": [{"base_s": 1.0}, {"base_s": 2.0}]},
    {"torch_s": [3.0, 3.0, 3.3], "ours_s": [1.0, 1.5, 1.0], "torch_matmul": 50.0,
     "ours_matmul": 100.0, "torch_splits": []},
]


def test_versus_torch_summary_takes_per_round_ratios_and_same_round_matmul(bench):
    versus = bench("versus_torch")
    out = versus.summarise("vq_step_b32_kcb_off", ROUNDS, {"batch": 32, "gflop": 44.0},
                           {"gflop": 66.0, "batch": 32})
    assert out["speedup_per_round"] == pytest.approx([2.2 / 1.1, 3.0 / 1.0])
    assert out["speedup_median"] == pytest.approx((2.0 + 3.0) / 2)
    assert out["speedup_of_minima"] == pytest.approx(2.0 / 1.0)
    assert out["ours_median_s"] == pytest.approx(1.05)  # over all six calls
    assert out["torch_min_s"] == 2.0
    # Each round's share uses that round's own matmul: ours 44/1.1/200 and 44/1.0/100.
    assert out["ours_fraction_of_matmul"] == pytest.approx((0.2 + 0.44) / 2)
    assert out["torch_fraction_of_matmul"] == pytest.approx((66 / 2.2 / 100 + 66 / 3 / 50) / 2)
    # The reference count (torch's FLOPs) over our time and our matmul.
    assert out["reference_fraction_of_matmul"] == pytest.approx((0.3 + 0.66) / 2)
    assert out["torch_split_median_s"] == {"base_s": 1.5}
    assert "gflop" not in out and out["ours_gflop"] == 44.0


def test_versus_torch_summary_without_torch_reports_our_side_only(bench):
    versus = bench("versus_torch")
    out = versus.summarise("generate_b1_196", ROUNDS, {"batch": 1, "gflop": None}, None)
    assert out["ours_min_s"] == 1.0 and out["ours_fraction_of_matmul"] is None
    assert not any(k.startswith(("torch", "speedup", "reference")) for k in out)


def test_reference_utilisation_counts_the_reference_flops_over_our_time(bench):
    common = bench("_common")
    out = common.reference_utilisation(108.0, 0.72, 175.0)
    assert out["reference_gflops"] == pytest.approx(150.0)
    assert out["reference_fraction_of_matmul"] == pytest.approx(150.0 / 175.0)


@pytest.mark.parametrize("args, message", [
    (["--cases", "vq_step_b32_kcb_off,bogus"], r"--cases: unknown \['bogus'\]"),
    (["--rounds", "0"], r"--rounds and --calls: expected >= 1, got 0, 3"),
    (["--torch-reference", "t.json"], r"--torch-reference: versus_torch.py runs the PyTorch"),
    (["--torch-python", sys.executable], r"--torch-python .*: torch is not importable there"),
])
def test_versus_torch_rejects_bad_arguments_with_a_clear_message(bench, capsys, args, message):
    if "--torch-python" in args and importlib.util.find_spec("torch") is not None:
        pytest.skip("torch is importable here: the run would start, not fail")
    assert bench("versus_torch").main(args) == 2  # refused before anything is built
    assert re.search(message, capsys.readouterr().err)


def test_conv_floor_reads_every_convolution_of_the_model_and_restores_the_ops(bench):
    floor = bench("conv_floor")
    from flax import nnx

    import tcat2m_jax.nn.conv as nn_conv
    from tcat2m_jax.config import load_config
    from tcat2m_jax.nn.build import build_tokenizer
    from tcat2m_jax.nn.conv import Conv1d, UpBlock

    saved = nn_conv.conv1d_op, nn_conv.upsample_conv
    config = load_config("humanml3d").replace(vq_train={"batch_size": 2})
    layers = floor.model_layers(config)
    assert (nn_conv.conv1d_op, nn_conv.upsample_conv) == saved
    model = build_tokenizer(config)
    convs = [m for part in (model.encoder, model.decoder)
             for _, m in nnx.iter_modules(part) if isinstance(m, Conv1d)]
    ups = [m for _, m in nnx.iter_modules(model.decoder) if isinstance(m, UpBlock)]
    assert len(layers) == len(convs)  # each Conv1d once; an UpBlock's conv via upsample_conv
    assert sum(name == "upsample_conv" for name, *_ in layers) == len(ups) == 2
    first, last = layers[0], layers[-1]
    assert first[1] == (2, 64, 263) and first[2] == (3, 263, 512)  # encoder's input conv
    assert last[2] == (3, 512, 263) and last[1] == (2, 64, 512)  # decoder's output conv
    dilations = sorted(dict(kw)["dilation"] for name, _, k, kw in layers
                       if name == "conv1d" and k[0] == 3 and dict(kw)["dilation"] > 1)
    assert dilations == [3, 3, 3, 3, 9, 9, 9, 9]  # 4 Resnet1D stacks of dilations 9, 3, 1


@pytest.mark.parametrize("args, message", [
    (["--rounds", "0"], "expected --rounds >= 1 and --batch >= 1, got --rounds 0"),
    (["--batch", "-1"], "expected --rounds >= 1 and --batch >= 1, got --rounds 7 --batch -1"),
    (["--torch-reference", "t.json"], "--torch-reference does not apply"),
])
def test_conv_floor_rejects_bad_arguments_with_a_clear_message(bench, args, message):
    with pytest.raises(SystemExit) as stop:  # refused before anything is built
        bench("conv_floor").main(args)
    assert message in str(stop.value)


def test_quality_summary_compares_arms_against_the_seed_interval(bench):
    quality = bench("quality")

    def run(tcc, fid, tau):
        return {"tcc": tcc, "result": {"generation": {"fid": {"mean": fid}},
                                       "temporal": {"kendalls_tau": tau}}}

    runs = [run("on", 10.0, 0.5), run("on", 12.0, 0.5), run("off", 30.0, 0.4),
            run("off", 32.0, 0.6)]
    rows = {r["metric"]: r for r in quality.summarise(runs)}
    fid = rows["FID"]
    assert fid["on"]["mean"] == 11.0 and fid["difference"] == -20.0
    # sample std sqrt(2) per arm, n = 2: bound 1.96 * sqrt(2/2 + 2/2)
    assert fid["interval_of_difference"] == pytest.approx(1.96 * 2 ** 0.5)
    assert fid["exceeds_interval"] is True
    tau = rows["Kendall's tau (latents)"]
    assert tau["difference"] == pytest.approx(0.0) and tau["exceeds_interval"] is False
    assert rows["Phase accuracy (latents)"]["exceeds_interval"] is None  # no values


def test_fresh_process_passes_back_result_and_error(bench):
    import os

    fresh = bench("_fresh_process")
    assert fresh.in_fresh_process(os.getpid) != os.getpid()
    assert fresh.in_fresh_process(int, "ff", base=16) == 255
    with pytest.raises(ValueError, match="invalid literal"):
        fresh.in_fresh_process(int, "not a number")
    with pytest.raises(RuntimeError, match=r"_exit: its process ended \(exit code 3\)"):
        fresh.in_fresh_process(os._exit, 3)


DRIVER = """
import os, sys, time
sys.path.insert(0, sys.argv[2])
from _fresh_process import in_fresh_process

def pid_then_sleep(path):
    with open(path + ".tmp", "w") as f:
        f.write(str(os.getpid()))
    os.replace(path + ".tmp", path)
    time.sleep(300)

if __name__ == "__main__":
    in_fresh_process(pid_then_sleep, sys.argv[1])
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's reaping is left


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc")
def test_fresh_process_never_outlives_a_killed_parent(tmp_path):
    import os
    import signal
    import subprocess
    import time

    driver, pid_file = tmp_path / "driver.py", tmp_path / "child.pid"
    driver.write_text(DRIVER)
    child = None
    parent = subprocess.Popen([sys.executable, str(driver), str(pid_file), str(BENCHMARKS)],
                              env={**os.environ, "TCAT2M_JAX_MALLOC": "system"})
    try:
        deadline = time.monotonic() + 120
        while not pid_file.is_file():
            assert parent.poll() is None and time.monotonic() < deadline, "no child started"
            time.sleep(0.2)
        child = int(pid_file.read_text())
        assert _alive(child)
        os.kill(parent.pid, signal.SIGKILL)  # no chance to clean up: the child must notice
        parent.wait(30)
        deadline = time.monotonic() + 30
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(child), "the child outlived its killed parent"
    finally:
        parent.kill()
        if child is not None and _alive(child):
            os.kill(child, signal.SIGKILL)


def test_quality_refuses_a_bad_set_before_it_writes_anything(bench, monkeypatch, tmp_path):
    quality = bench("quality")
    work = tmp_path / "work"
    for argv, message in (
            (["--config", "small", "--set", "vq.nope=1"], "vq has no field 'nope'"),
            (["--config", "small", "--set", "vq_train.seed"], "expected section.field=value"),
            (["--set", "vq.width=64"], "--set needs --config")):
        monkeypatch.setattr(sys, "argv", ["quality.py", "--workdir", str(work), *argv])
        with pytest.raises(SystemExit, match=re.escape(message)):
            quality.main()
    assert not work.exists()


def test_caption_ceiling_counts_ties_by_their_expected_share(bench):
    """Row i's true score is scores[i, i]. Row 0: alone on top; row 1: one above and two tied
    with it (ranks 2-4 in random order); row 2: three above."""
    hits = bench("caption_ceiling").expected_hits
    scores = np.array([[0.9, 0.1, 0.1, 0.1],
                       [0.5, 0.2, 0.2, 0.2],
                       [0.6, 0.6, 0.1, 0.6],
                       [0.7, 0.7, 0.7, 0.7]])
    out = hits(scores, 3)
    np.testing.assert_allclose(out[0], [1, 1, 1])
    np.testing.assert_allclose(out[1], [0, 1 / 3, 2 / 3])
    np.testing.assert_allclose(out[2], [0, 0, 0])
    np.testing.assert_allclose(out[3], [1 / 4, 2 / 4, 3 / 4])   # all four tied


def test_whole_clip_error_separates_the_trajectory_from_the_pose(bench):
    wce = bench("whole_clip_error")
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(10, 22, 3))
    assert wce.errors_mm(gt, gt) == (0.0, 0.0)
    # A root path 0.1 m off everywhere: no pose error, 100 mm global.
    aligned, global_ = wce.errors_mm(gt + np.array([0.1, 0.0, 0.0]), gt)
    assert aligned == pytest.approx(0.0, abs=1e-9) and global_ == pytest.approx(100.0)
    assert wce.ROOT_CHANNELS["gt_root"] == slice(0, 3)


def test_the_heading_the_joints_imply_is_the_ground_truth_rotation_velocity(bench, tmp_path):
    """On ground-truth features the joints' heading change is channel 0 itself (so on a
    reconstruction `joint_heading` measures the decoded pose channels, not the formula): at
    all but a few frames (on the benchmark split 35 of 59857, in walks, runs and turns, where
    the stored channel jumps by up to 0.14 between neighbouring frames)."""
    from tcat2m_jax.data.synthetic import write_synthetic_dataset

    wce = bench("whole_clip_error")
    write_synthetic_dataset(tmp_path, clips_per_category=2, seed=3, categories=("turn", "run"))
    for path in sorted((tmp_path / "new_joint_vecs").glob("*.npy")):
        f = np.load(path)
        assert np.abs(f[:-1, 0]).max() > 1e-3  # the clip turns: the check can fail
        error = np.abs(wce.heading_from_joints(f, 22) - f[:-1, 0])
        assert np.mean(error < 2e-5) >= 0.98, np.flatnonzero(error >= 2e-5)
        assert np.mean(np.abs(wce.heading_from_joints(f, 22) + f[:-1, 0]) < 2e-5) < 0.5


def test_gait_rhythm_reports_each_clip_in_order_with_the_summary_it_makes(bench, tmp_path):
    """`per_clip` is one entry per motion of the category, in the order given, its verdicts
    the ones the pass rate counts: ground-truth walks pass, the same walks stuttered fail."""
    from tcat2m_jax.data.synthetic import write_synthetic_dataset
    from tcat2m_jax.eval import gait

    rhythm = bench("gait_rhythm")
    data = tmp_path / "data"
    write_synthetic_dataset(data, clips_per_category=8, seed=3, categories=("walk", "run"))
    train = rhythm.clips(data, "train")
    joints = {c["id"]: np.load(data / "new_joints" / f"{c['id']}.npy") for c in train}
    references = gait.category_references([(c["category"], joints[c["id"]]) for c in train],
                                          fps=20.0)
    walks = [c for c in train if c["category"] == "walk"][:4]
    truth = rhythm.summarise(references, [{"id": c["id"], "category": "walk",
                                           "joints": joints[c["id"]]} for c in walks])["walk"]
    stutter = rhythm.summarise(references, [
        {"id": c["id"], "category": "walk", "joints": gait.stuttered(joints[c["id"]], fps=20.0)}
        for c in walks])["walk"]
    for entry in (truth, stutter):
        assert [c["id"] for c in entry["per_clip"]] == [c["id"] for c in walks]
        assert entry["pass_rate"] == pytest.approx(np.mean([c["pass"] for c in entry["per_clip"]]))
    assert all(c["pass"] for c in truth["per_clip"])
    assert not any(c["pass"] for c in stutter["per_clip"])
    assert all(c["period_cv"] > 0.1 for c in stutter["per_clip"])
