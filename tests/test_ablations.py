"""benchmarks/ablations.py: the grid as data, the report from JSON alone, resume after `kill -9`.

The sweep runs for real in child processes on the 2-step smoke grid (one variant x 3 seeds:
one compilation, the others from the cache): the first is killed with SIGKILL once a cell's
result exists, the second finishes the grid; no finished cell may be rerun or lost.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import _ablation_grid as grid  # noqa: E402
import _ablation_report as report  # noqa: E402
from _ablation_cell import write_json_atomic  # noqa: E402
from _seed_stats import compare, seed_summary  # noqa: E402

SWEEP = ["--smoke", "--cells", "full__*", "--seeds", "3"]
CELLS = ["full__s0", "full__s1", "full__s2"]


# -- the grid as data ---------------------------------------------------------------------------


def test_every_cell_of_the_paper_grid_builds_a_valid_config():
    size = grid.GRIDS["paper"]
    cells = grid.cells(size, 3)
    assert len(cells) == 3 * len(grid.VARIANTS) and len({c.name for c in cells}) == len(cells)
    for cell in cells:
        cfg = grid.cell_config(size, cell)  # the config's own checks run here
        assert cfg.vq_train.seed == cell.seed and cfg.vq_train.num_steps == size.vq_steps
    full = grid.cell_config(size, grid.Cell("full", 0))
    assert full.vq_train.tcc_weight == 0.1 and full.vq.use_kcb and full.vq.num_quantizers > 1
    released = grid.cell_config(size, grid.Cell("tcc_released", 0))
    assert released.vq.official_tcc_channels_as_time and released.vq.official_tcc_on_residual
    assert released.tcc.layout == "all_pairs" and released.tcc.loss_type == "regression_mse"
    capacity = {grid.cell_config(size, grid.Cell(v, 0)).vq.num_codes
                * grid.cell_config(size, grid.Cell(v, 0)).vq.code_dim
                for v in ("full", "codebook_x2", "codebook_x4", "codebook_x8")}
    assert capacity == {full.vq.num_codes * full.vq.code_dim}  # equal capacity, 4 shapes
    for v in ("cycle3", "cycle4", "cycle8"):  # the sampler fills batches with whole cycles
        cfg = grid.cell_config(size, grid.Cell(v, 0))
        assert cfg.vq_train.batch_size % cfg.tcc.cycle_length == 0
        assert cfg.vq_train.batch_size - full.vq_train.batch_size < cfg.tcc.cycle_length


def test_shards_partition_the_selected_cells():
    cells = grid.cells(grid.GRIDS["paper"], 3)
    shards = [grid.select(cells, shard=(i, 4)) for i in range(4)]
    assert sorted(c.name for s in shards for c in s) == sorted(c.name for c in cells)
    chosen = grid.select(cells, pattern="full__*,no_tcc__s1")
    assert [c.name for c in chosen] == ["full__s0", "full__s1", "no_tcc__s1", "full__s2"]
    with pytest.raises(ValueError, match="'nope__\\*' matches no cell"):
        grid.select(cells, pattern="full__*,nope__*")
    with pytest.raises(ValueError, match="expected 0 <= i < n"):
        grid.parse_shard("4/4")


def test_seed_intervals_and_the_verdict_against_the_paper():
    ref = seed_summary([1.0, 1.2, 1.1])
    assert ref["t95"] == pytest.approx(4.302653 * 0.1 / 3 ** 0.5, rel=1e-5)
    worse = seed_summary([2.0, 2.1, 1.9])
    d = compare(worse, ref)
    assert d["exceeds_welch_t95"] and d["difference"] == pytest.approx(0.9)
    assert report.verdict(d, lower_is_better=True, claimed=True) == "agrees"
    assert report.verdict(compare(ref, worse), lower_is_better=True, claimed=True) == "disagrees"
    assert report.verdict(d, lower_is_better=False, claimed=False) == "no paper claim; row better"
    close = compare(seed_summary([1.05, 1.25, 1.0]), ref)
    assert report.verdict(close, lower_is_better=True, claimed=True) == report.NO_DIFF
    one = compare(seed_summary([2.0]), ref)
    assert report.verdict(one, lower_is_better=True, claimed=True).startswith("n/a")


def test_a_folder_of_another_grid_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("TCAT2M_JAX_MALLOC", "system")  # glibc's malloc left as it is here
    import ablations

    size = grid.GRIDS["smoke"]
    ablations.check_manifest(tmp_path, ablations.manifest_of(size, 2))
    grown = ablations.check_manifest(tmp_path, ablations.manifest_of(size, 3))
    assert grown["seeds"] == 3  # seeds may grow
    import dataclasses

    other = dataclasses.replace(size, vq_steps=size.vq_steps + 1)
    with pytest.raises(SystemExit, match="holds another grid"):
        ablations.check_manifest(tmp_path, ablations.manifest_of(other, 3))
    # The base config: a tokenizer setting makes another grid; a generation setting (cells
    # train and measure tokenizers only) or a field added to the schema since does not.
    for section, field, value, refused in (("vq_train", "learning_rate", 1.0, True),
                                           ("generation", "cond_scale", 7.0, False)):
        changed = ablations.manifest_of(size, 3)
        changed["base_config"][section][field] = value
        if refused:
            with pytest.raises(SystemExit, match="base_config differs"):
                ablations.check_manifest(tmp_path, changed)
        else:
            ablations.check_manifest(tmp_path, changed)
    # An override that gives the same base config is the same grid (the paper grid spelling
    # out root_weight 0, the preset's value when its first cells ran).
    spelled = dataclasses.replace(size, base_overrides={
        **size.base_overrides, "vq_train": {**size.base_overrides["vq_train"],
                                            "root_weight": 0.0}})
    assert grid.base_config(size).vq_train.root_weight == 0.0
    ablations.check_manifest(tmp_path, ablations.manifest_of(spelled, 3))
    older = json.loads((tmp_path / "grid.json").read_text())
    del older["base_config"]["generation"]["choice_temperature"]
    write_json_atomic(tmp_path / "grid.json", older)
    ablations.check_manifest(tmp_path, ablations.manifest_of(size, 3))
    # A variant redefined since: refused once one of its cells ran, taken over before.
    stored = json.loads((tmp_path / "grid.json").read_text())
    stored["variants"][0]["overrides"] = {"vq": {"width": 1}}
    write_json_atomic(tmp_path / "grid.json", stored)
    write_json_atomic(tmp_path / "cells" / "full__s1.json", {})
    with pytest.raises(SystemExit, match="variant full was run with .* \\(full__s1.json\\)"):
        ablations.check_manifest(tmp_path, ablations.manifest_of(size, 3))
    (tmp_path / "cells" / "full__s1.json").unlink()
    again = ablations.check_manifest(tmp_path, ablations.manifest_of(size, 3))
    assert again["variants"][0]["overrides"] == {}


def test_a_cell_file_is_never_partly_written(tmp_path, monkeypatch):
    path = tmp_path / "cells" / "a.json"
    write_json_atomic(path, {"v": 1})
    with pytest.raises(ValueError):  # NaN is not JSON: refused before anything is written
        write_json_atomic(path, {"v": 2, "bad": float("nan")})

    def fail(fd):  # a crash after the new text is written, before it is on disk
        raise OSError("disk gone")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError, match="disk gone"):
        write_json_atomic(path, {"v": 3, "long": "x" * 100_000})
    assert json.loads(path.read_text()) == {"v": 1}  # the old file, whole
    assert [p.name for p in path.parent.iterdir()] == ["a.json"]  # no tmp file left


# -- the sweep, killed and resumed ----------------------------------------------------------------


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), TCAT2M_JAX_MALLOC="system")
    cache = os.environ.get("TCAT2M_COMPILATION_CACHE", "off")
    if cache.lower() != "off":  # the tests' compilation cache (tests/conftest.py)
        env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return env


def _stamp(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_ino, st.st_mtime_ns


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """A sweep killed (SIGKILL) once its first cell's result exists, then run to the end."""
    out = tmp_path_factory.mktemp("ablations") / "grid"
    cmd = [sys.executable, str(BENCHMARKS / "ablations.py"), *SWEEP, "--out", str(out)]
    log = out.parent / "first.log"
    with open(log, "w") as f:
        first = subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=f, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 300
        while not (out / "cells" / "full__s0.json").is_file():
            if first.poll() is not None or time.monotonic() > deadline:
                first.kill()
                pytest.fail(f"the first sweep ended or stalled before a cell finished:\n"
                            f"{log.read_text()[-3000:]}")
            time.sleep(0.05)
        os.kill(first.pid, signal.SIGKILL)
        first.wait()
    assert first.returncode == -signal.SIGKILL
    after_kill = {p.stem: _stamp(p) for p in (out / "cells").glob("*.json")}
    texts = {p.stem: p.read_text() for p in (out / "cells").glob("*.json")}
    second = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True,
                            timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    return {"out": out, "first_pid": first.pid, "after_kill": after_kill,
            "texts_after_kill": texts, "second": second}


@pytest.mark.slow
def test_a_killed_sweep_resumes_and_never_repeats_a_finished_cell(resumed):
    out, after_kill = resumed["out"], resumed["after_kill"]
    assert "full__s0" in after_kill
    assert sorted(p.stem for p in (out / "cells").glob("*.json")) == CELLS  # none lost
    for name, stamp in after_kill.items():  # the same file, untouched by the second run
        assert _stamp(out / "cells" / f"{name}.json") == stamp
        assert json.loads((out / "cells" / f"{name}.json").read_text())["pid"] == \
            resumed["first_pid"]
        assert f"{name}: done before, kept" in resumed["second"].stderr
    rerun = [n for n in CELLS if n not in after_kill]
    assert rerun, "the kill came after the last cell: nothing was resumed"
    for name in rerun:
        assert json.loads((out / "cells" / f"{name}.json").read_text())["pid"] != \
            resumed["first_pid"]


@pytest.mark.slow
def test_cell_results_seen_after_the_kill_are_whole(resumed):
    for name, text in resumed["texts_after_kill"].items():
        doc = json.loads(text)  # never a partial document
        assert doc["cell"] == name and doc["metrics"]["recon_fid"] is not None
        assert isinstance(doc["kcb_windowed"], bool)  # how the whole clips were decoded


@pytest.mark.slow
def test_the_report_from_the_json_alone_equals_the_sweeps(resumed, tmp_path, monkeypatch):
    monkeypatch.setenv("TCAT2M_JAX_MALLOC", "system")
    import ablations

    out = resumed["out"]
    table = (out / "ablations.md").read_text()
    results = json.loads((out / "results.json").read_text())
    assert results["num_cells"] == 3 and results["expected_cells"] == 9  # 3 of 3 variants
    copy = tmp_path / "grid"  # the JSON files only: no runs, data, evaluator or plots
    (copy / "cells").mkdir(parents=True)
    shutil.copy(out / "grid.json", copy / "grid.json")
    for p in (out / "cells").glob("*.json"):
        shutil.copy(p, copy / "cells" / p.name)
    assert ablations.main(["--report", "--out", str(copy)]) == 0
    assert (copy / "ablations.md").read_text() == table
    assert json.loads((copy / "results.json").read_text()) == results
    assert (copy / "plots" / "tcc_formulation.png").is_file()
    assert "| full model (KCB, TCC, RVQ) (reference) |" in table


def test_a_cell_is_stale_when_its_whole_clips_were_decoded_otherwise():
    from _ablation_cell import is_stale

    size = grid.GRIDS["paper"]
    full = grid.cell_config(size, grid.Cell("full", 0))
    no_kcb = grid.cell_config(size, grid.Cell("no_kcb", 0))
    assert full.vq.use_kcb and full.vq.kcb_windowed and not no_kcb.vq.use_kcb
    before_the_field = {"diverged": None, "metrics": {}}  # decoded whole clips whole
    assert is_stale(before_the_field, full)
    assert not is_stale(before_the_field, no_kcb)  # nothing to window: the same numbers
    assert not is_stale({**before_the_field, "kcb_windowed": True}, full)
    assert is_stale({**before_the_field, "kcb_windowed": True}, no_kcb)
    assert not is_stale({"diverged": "loss nan at step 3", "metrics": {}}, full)


@pytest.mark.slow
def test_remeasure_rewrites_only_stale_cells_and_keeps_their_training(resumed, tmp_path):
    copy = tmp_path / "grid"  # the whole folder: runs (their vq/final), data, evaluator
    shutil.copytree(resumed["out"], copy)
    stale = copy / "cells" / "full__s1.json"
    original = json.loads(stale.read_text())
    doc = json.loads(json.dumps(original))
    doc["kcb_windowed"] = not original["kcb_windowed"]  # as if measured with the other decoding
    doc["metrics"]["recon_fid"] = 999.0
    write_json_atomic(stale, doc)
    others = {n: _stamp(copy / "cells" / f"{n}.json") for n in ("full__s0", "full__s2")}
    cmd = [sys.executable, str(BENCHMARKS / "ablations.py"), *SWEEP, "--out", str(copy)]

    kept = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert kept.returncode == 0, kept.stderr[-3000:]
    assert (f"full__s1: done before, kept; its whole test clips were decoded with "
            f"kcb_windowed={doc['kcb_windowed']}, its config now gives "
            f"{original['kcb_windowed']}") in kept.stderr
    assert json.loads(stale.read_text()) == doc  # not without --remeasure

    again = subprocess.run([*cmd, "--remeasure"], cwd=ROOT, env=_env(), capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    new = json.loads(stale.read_text())
    assert new["kcb_windowed"] == original["kcb_windowed"]
    assert new["remeasured"]["was_kcb_windowed"] == doc["kcb_windowed"]
    assert new["remeasured"]["was_metrics"]["recon_fid"] == 999.0
    # the same tokenizer measured the same way again gives the first numbers back
    for key in ("recon_fid", "recon_top3", "mpjpe_mm", "mpjpe_global_mm"):
        assert new["metrics"][key] == pytest.approx(original["metrics"][key], rel=1e-5), key
    for key in ("train_s", "val_curve", "pid", "finished_unix", "steps"):
        assert new[key] == original[key], key  # training is not rerun
    for name, stamp in others.items():
        assert _stamp(copy / "cells" / f"{name}.json") == stamp


def test_remeasure_refuses_another_evaluator_before_measuring(tmp_path, monkeypatch):
    monkeypatch.setenv("TCAT2M_JAX_MALLOC", "system")
    import argparse

    import ablations

    size = grid.GRIDS["smoke"]
    cell = grid.Cell("full", 0)
    measured_with = {"path": "/a/evaluator/final", "weights_sha256": "aaaa", "word_vectors": "w"}
    write_json_atomic(tmp_path / "cells" / "full__s0.json",
                      {"cell": "full__s0", "diverged": None, "metrics": {},
                       "kcb_windowed": True, "evaluator": measured_with})  # stale: no KCB now

    class Other:  # another evaluator's weights, in another folder
        identity = {**measured_with, "path": "/b/evaluator/final", "weights_sha256": "bbbb"}

    args = argparse.Namespace(remeasure=True)
    with pytest.raises(SystemExit, match=r"--remeasure .*full__s0.json: full__s0: measured with "
                                         r"evaluator .*'aaaa'.*, this sweep has .*'bbbb'.*"
                                         r"pass the cell's evaluator \(--evaluator\)"):
        # runs/ and data/ do not exist: the refusal comes before any measurement
        ablations.finished_cell(args, tmp_path, size, cell, tmp_path / "data", Other(), "1/1")
